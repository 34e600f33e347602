<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>atrias_control</name>
  <version>0.1.0</version>
  <description>Planar ATRIAS model (single parameter source), 2-step periodic HZD gait library, input-output linearizing controller, rigid hybrid reference simulator, and the controller node.</description>
  <maintainer email="atrias-walking@example.org">ATRIAS walking maintainers</maintainer>
  <license>Apache-2.0</license>

  <exec_depend>rclpy</exec_depend>
  <exec_depend>atrias_description</exec_depend>
  <exec_depend>atrias_interfaces</exec_depend>
  <exec_depend>sensor_msgs</exec_depend>
  <exec_depend>atrias_msgs</exec_depend>
  <exec_depend>python3-numpy</exec_depend>
  <exec_depend>python3-casadi</exec_depend>

  <exec_depend>std_msgs</exec_depend>
  <exec_depend>builtin_interfaces</exec_depend>
  <exec_depend>python3-tqdm</exec_depend>
  <test_depend>python3-pytest</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>

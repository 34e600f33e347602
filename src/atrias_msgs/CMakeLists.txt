cmake_minimum_required(VERSION 3.16)
project(atrias_msgs)

find_package(ament_cmake REQUIRED)
find_package(rosidl_default_generators REQUIRED)
find_package(std_msgs REQUIRED)
find_package(geometry_msgs REQUIRED)
find_package(builtin_interfaces REQUIRED)

rosidl_generate_interfaces(${PROJECT_NAME}
  "msg/StepLengthEstimate.msg"
  "msg/JointTorqueCommand.msg"
  "msg/ImpactEvent.msg"
  "msg/GroundTruthStep.msg"
  "msg/NodeReady.msg"
  "msg/ControllerRequest.msg"
  DEPENDENCIES std_msgs geometry_msgs builtin_interfaces
)

# The PyPI ROS wheels export <pkg>__rosidl_generator_py targets whose include directory is the
# build machine's Python (/opt/python/...). Point them at this interpreter's headers instead.
find_package(Python3 REQUIRED COMPONENTS Interpreter Development)
foreach(dep std_msgs geometry_msgs builtin_interfaces)
  if(TARGET ${dep}::${dep}__rosidl_generator_py)
    set_target_properties(${dep}::${dep}__rosidl_generator_py PROPERTIES
      INTERFACE_INCLUDE_DIRECTORIES "${Python3_INCLUDE_DIRS}")
  endif()
endforeach()

ament_export_dependencies(rosidl_default_runtime)
ament_package()

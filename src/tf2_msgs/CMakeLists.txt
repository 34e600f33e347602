cmake_minimum_required(VERSION 3.16)
project(tf2_msgs)

# The standard tf2_msgs/msg/TFMessage (geometry2, Jazzy), built here because the ROS wheels on
# PyPI do not ship tf2_msgs: /tf and /tf_static need it, and viewers (RViz, Foxglove) decode it
# by this name. Only the message: tf2's services and actions are not used.
find_package(ament_cmake REQUIRED)
find_package(rosidl_default_generators REQUIRED)
find_package(geometry_msgs REQUIRED)

rosidl_generate_interfaces(${PROJECT_NAME}
  "msg/TFMessage.msg"
  DEPENDENCIES geometry_msgs
)

# As in atrias_msgs: the PyPI wheels' <pkg>__rosidl_generator_py targets name the build
# machine's Python headers (/opt/python/...); point them at this interpreter's.
find_package(Python3 REQUIRED COMPONENTS Interpreter Development)
foreach(dep geometry_msgs std_msgs builtin_interfaces)
  if(TARGET ${dep}::${dep}__rosidl_generator_py)
    set_target_properties(${dep}::${dep}__rosidl_generator_py PROPERTIES
      INTERFACE_INCLUDE_DIRECTORIES "${Python3_INCLUDE_DIRS}")
  endif()
endforeach()

ament_export_dependencies(rosidl_default_runtime)
ament_package()

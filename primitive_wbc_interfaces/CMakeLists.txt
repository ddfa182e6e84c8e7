cmake_minimum_required(VERSION 3.16)
project(primitive_wbc_interfaces)

find_package(ament_cmake REQUIRED)
find_package(rosidl_default_generators REQUIRED)
find_package(builtin_interfaces REQUIRED)
find_package(std_msgs REQUIRED)
find_package(geometry_msgs REQUIRED)
find_package(trajectory_msgs REQUIRED)
find_package(sensor_msgs REQUIRED)
find_package(nav_msgs REQUIRED)

rosidl_generate_interfaces(${PROJECT_NAME}
  "msg/Goal.msg"
  "msg/ContactDiagnostics.msg"
  "msg/ControllerDiagnostics.msg"
  "msg/ContactWrenches.msg"
  "msg/LoopStatus.msg"
  "msg/RobotState.msg"
  "srv/Synthesize.srv"
  "srv/Recognize.srv"
  "srv/ListPrimitives.srv"
  DEPENDENCIES builtin_interfaces std_msgs geometry_msgs trajectory_msgs sensor_msgs nav_msgs
)

# The PyPI ROS 2 wheels export CMake targets whose include paths name their build
# machine (/opt/python/cp311-cp311/...). CMake refuses imported targets with
# non-existent include directories, so drop those entries here.
get_directory_property(_imported_targets IMPORTED_TARGETS)
foreach(_target IN LISTS _imported_targets)
  get_target_property(_dirs ${_target} INTERFACE_INCLUDE_DIRECTORIES)
  if(_dirs)
    list(FILTER _dirs EXCLUDE REGEX "^/opt/python/")
    set_target_properties(${_target} PROPERTIES INTERFACE_INCLUDE_DIRECTORIES "${_dirs}")
  endif()
endforeach()

ament_export_dependencies(rosidl_default_runtime)
ament_package()

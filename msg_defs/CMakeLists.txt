cmake_minimum_required(VERSION 3.8)
project(aist_selfdiag_msgs)

# Built by scripts/build_interfaces.py against the PyPI ROS 2 Jazzy wheels installed
# in the project's venv (CMAKE_PREFIX_PATH = the venv); see DESIGN.md section 1.

find_package(ament_cmake REQUIRED)
find_package(rosidl_default_generators REQUIRED)
find_package(std_msgs REQUIRED)
find_package(geometry_msgs REQUIRED)

# Every msg/*.msg (and srv/*.srv, should services be added); CONFIGURE_DEPENDS makes a
# new file re-run the configure step.
file(GLOB _interface_files RELATIVE "${CMAKE_CURRENT_SOURCE_DIR}" CONFIGURE_DEPENDS
  "${CMAKE_CURRENT_SOURCE_DIR}/msg/*.msg"
  "${CMAKE_CURRENT_SOURCE_DIR}/srv/*.srv")
list(SORT _interface_files)

rosidl_generate_interfaces(${PROJECT_NAME}
  ${_interface_files}
  DEPENDENCIES std_msgs geometry_msgs
)

ament_export_dependencies(rosidl_default_runtime)
ament_package()

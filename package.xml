<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>aist_selfdiag</name>
  <version>0.1.0</version>
  <description>Spacecraft gyro self-diagnosis simulator: in-flight calibration of the
    AIST-2D fiber-optic gyros against the star tracker, noise estimation and removal,
    run as a ROS 2 graph.</description>
  <maintainer email="aist_selfdiag@example.com">aist_selfdiag maintainers</maintainer>
  <license>Apache-2.0</license>

  <depend>rclpy</depend>
  <depend>sensor_msgs</depend>
  <depend>geometry_msgs</depend>
  <depend>rosgraph_msgs</depend>
  <depend>diagnostic_msgs</depend>
  <depend>aist_selfdiag_msgs</depend>
  <depend>python3-numpy</depend>
  <depend>python3-scipy</depend>

  <test_depend>python3-pytest</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>

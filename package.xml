<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>primitive_wbc</name>
  <version>0.1.0</version>
  <description>Goal-directed, force-controlled humanoid motion from human demonstrations
    (after Takano and Nakamura 2017): motion primitives (left-to-right HMMs) learned from
    motion capture, goal-conditioned synthesis, a 1 kHz whole-body QP torque controller and
    a PyBullet simulation bridge.</description>
  <maintainer email="dev@primitive-wbc.org">primitive_wbc developers</maintainer>
  <license>Apache-2.0</license>

  <depend>primitive_wbc_interfaces</depend>

  <exec_depend>rclpy</exec_depend>
  <exec_depend>builtin_interfaces</exec_depend>
  <exec_depend>rosgraph_msgs</exec_depend>
  <exec_depend>std_msgs</exec_depend>
  <exec_depend>std_srvs</exec_depend>
  <exec_depend>sensor_msgs</exec_depend>
  <exec_depend>geometry_msgs</exec_depend>
  <exec_depend>nav_msgs</exec_depend>
  <exec_depend>trajectory_msgs</exec_depend>
  <exec_depend>python3-numpy</exec_depend>
  <exec_depend>python3-scipy</exec_depend>
  <exec_depend>python3-yaml</exec_depend>
  <exec_depend>python3-matplotlib</exec_depend>
  <exec_depend>pinocchio</exec_depend>
  <exec_depend>proxsuite</exec_depend>
  <exec_depend>example-robot-data</exec_depend>
  <exec_depend>python3-pybullet-pip</exec_depend>
  <exec_depend>python3-mcap-pip</exec_depend>
  <exec_depend>python3-mcap-ros2-support-pip</exec_depend>
  <exec_depend>python3-hmmlearn-pip</exec_depend>

  <test_depend>python3-pytest</test_depend>
  <test_depend>ament_ruff</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>

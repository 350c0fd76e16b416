<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>cdpr_control</name>
  <version>0.3.2</version>
  <description>Force control for cable-driven parallel robots: puncture and nearest corner force distribution at 2 kHz, a platform simulator with cable breaks, an MCAP recorder and replay tools.</description>
  <maintainer email="dev@example.com">CDPR force-control developers</maintainer>
  <license>Apache-2.0</license>

  <!-- headers and libraries of the real-time I/O extension (cdpr_ros_common/csrc/rt_io.c) -->
  <build_depend>rcl</build_depend>
  <build_depend>std_msgs</build_depend>
  <build_depend>cdpr_msgs</build_depend>
  <exec_depend>rclpy</exec_depend>
  <exec_depend>std_msgs</exec_depend>
  <exec_depend>geometry_msgs</exec_depend>
  <exec_depend>diagnostic_msgs</exec_depend>
  <exec_depend>sensor_msgs</exec_depend>
  <exec_depend>visualization_msgs</exec_depend>
  <exec_depend>rcl_interfaces</exec_depend>
  <exec_depend>cdpr_msgs</exec_depend>
  <exec_depend>python3-numpy</exec_depend>
  <exec_depend>python3-yaml</exec_depend>
  <exec_depend>python3-matplotlib</exec_depend>
  <exec_depend>python3-osqp-pip</exec_depend>
  <exec_depend>python3-mcap-pip</exec_depend>
  <exec_depend>launch</exec_depend>
  <exec_depend>launch_ros</exec_depend>

  <test_depend>python3-pytest</test_depend>
  <test_depend>python3-hypothesis</test_depend>
  <test_depend>python3-scipy</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>

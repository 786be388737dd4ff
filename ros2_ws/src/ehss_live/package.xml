<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>ehss_live</name>
  <version>0.1.0</version>
  <description>Live view of an ehss-hil rig: Foxglove WebSocket bridge (ros2msg schemas, CDR payloads,
    decimated per channel), a self-contained dashboard page, and a protocol client for tests and
    benchmarks.</description>
  <maintainer email="dev@ehss-hil.invalid">ehss-hil developers</maintainer>
  <license>Apache-2.0</license>
  <exec_depend>rclpy</exec_depend>
  <exec_depend>rcl_interfaces</exec_depend>
  <exec_depend>std_srvs</exec_depend>
  <exec_depend>diagnostic_msgs</exec_depend>
  <exec_depend>ehss_msgs</exec_depend>
  <exec_depend>ehss_common</exec_depend>
  <exec_depend>ehss_record</exec_depend>
  <exec_depend>ament_index_python</exec_depend>
  <!-- PyPI: foxglove-sdk (server), websockets (client); pinned in requirements.txt -->
  <exec_depend>python3-foxglove-sdk-pip</exec_depend>
  <exec_depend>python3-websockets</exec_depend>
  <test_depend>python3-pytest</test_depend>
  <export>
    <build_type>ament_python</build_type>
  </export>
</package>

<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>ehss_record</name>
  <version>0.1.0</version>
  <description>Recording of ehss-hil runs to rosbag2/MCAP, timed replay and re-simulation of bags.</description>
  <maintainer email="dev@ehss-hil.invalid">ehss-hil developers</maintainer>
  <license>Apache-2.0</license>
  <exec_depend>rclpy</exec_depend>
  <exec_depend>ehss_msgs</exec_depend>
  <exec_depend>ehss_common</exec_depend>
  <exec_depend>ehss_plant</exec_depend>
  <exec_depend>ehss_controller</exec_depend>
  <exec_depend>python3-numpy</exec_depend>
  <exec_depend>python3-mcap</exec_depend>
  <exec_depend>rcl_interfaces</exec_depend>
  <exec_depend>ament_index_python</exec_depend>
  <exec_depend>python3-yaml</exec_depend>
  <exec_depend>python3-mcap-ros2-support</exec_depend>
  <exec_depend>python3-zstandard</exec_depend>
  <exec_depend>python3-lz4</exec_depend>
  <exec_depend>rosgraph_msgs</exec_depend>
  <exec_depend>sensor_msgs</exec_depend>
  <test_depend>python3-pytest</test_depend>
  <export>
    <build_type>ament_python</build_type>
  </export>
</package>

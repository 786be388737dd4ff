<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>ehss_lab</name>
  <version>0.1.0</version>
  <description>The runtime of the ehss-hil tools and tests: contained ROS environment, ROS_DOMAIN_ID reservation, managed processes, machine description, benchmark helpers, run orchestration and the reproduction pipeline.</description>
  <maintainer email="dev@ehss-hil.invalid">ehss-hil developers</maintainer>
  <license>Apache-2.0</license>
  <exec_depend>rclpy</exec_depend>
  <exec_depend>rcl_interfaces</exec_depend>
  <exec_depend>std_srvs</exec_depend>
  <exec_depend>diagnostic_msgs</exec_depend>
  <exec_depend>ehss_msgs</exec_depend>
  <exec_depend>ehss_common</exec_depend>
  <exec_depend>ehss_plant</exec_depend>
  <exec_depend>ehss_controller</exec_depend>
  <exec_depend>ehss_tuner</exec_depend>
  <exec_depend>ehss_record</exec_depend>
  <exec_depend>python3-numpy</exec_depend>
  <exec_depend>python3-numba</exec_depend>
  <!-- reproduce.py / runs.py: runs on a Dask cluster (tools/ehss reproduce, option dask) -->
  <exec_depend>python3-distributed</exec_depend>
  <!-- launch/hil.launch.py (for a full ROS 2 installation; not on PyPI, not used by the lab here) -->
  <exec_depend>launch</exec_depend>
  <exec_depend>launch_ros</exec_depend>
  <exec_depend>ament_index_python</exec_depend>
  <!-- launch/ros2_control.launch.py (full ROS 2 installation only; docs/fmu.md) -->
  <exec_depend>robot_state_publisher</exec_depend>
  <exec_depend>controller_manager</exec_depend>
  <exec_depend>joint_state_topic_hardware_interface</exec_depend>
  <exec_depend>joint_state_broadcaster</exec_depend>
  <exec_depend>pid_controller</exec_depend>
  <exec_depend>ros2topic</exec_depend>
  <exec_depend>python3-psutil</exec_depend>
  <exec_depend>python3-distributed</exec_depend>
  <test_depend>python3-pytest</test_depend>
  <test_depend>python3-yaml</test_depend>
  <export>
    <build_type>ament_python</build_type>
  </export>
</package>

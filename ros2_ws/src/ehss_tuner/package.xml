<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>ehss_tuner</name>
  <version>0.1.0</version>
  <description>ABC optimiser, objective, model and HIL evaluators and the tuner node.</description>
  <maintainer email="dev@ehss-hil.invalid">ehss-hil developers</maintainer>
  <license>Apache-2.0</license>
  <!-- every import of ehss_tuner (ros2_ws/src/ehss_tuner/test/test_tuner_requests.py checks the list against the code) -->
  <exec_depend>rclpy</exec_depend>
  <exec_depend>rcl_interfaces</exec_depend>
  <exec_depend>std_srvs</exec_depend>
  <exec_depend>diagnostic_msgs</exec_depend>
  <exec_depend>ehss_msgs</exec_depend>
  <exec_depend>ehss_common</exec_depend>
  <exec_depend>ehss_plant</exec_depend>
  <exec_depend>ehss_controller</exec_depend>
  <exec_depend>ehss_record</exec_depend>
  <exec_depend>python3-numpy</exec_depend>
  <exec_depend>python3-numba</exec_depend>
  <!-- the model evaluator on a Dask cluster (parameter dask_address, the tune CLI option dask) -->
  <exec_depend>python3-distributed</exec_depend>
  <test_depend>python3-pytest</test_depend>
  <test_depend>python3-yaml</test_depend>
  <test_depend>python3-hypothesis</test_depend>
  <test_depend>ehss_live</test_depend>
  <export>
    <build_type>ament_python</build_type>
  </export>
</package>

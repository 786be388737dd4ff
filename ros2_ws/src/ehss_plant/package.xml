<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>ehss_plant</name>
  <version>0.1.0</version>
  <description>EHSS plant model (servo valve, double-rod cylinder, vibrator-ground load) and the plant node.</description>
  <maintainer email="dev@ehss-hil.invalid">ehss-hil developers</maintainer>
  <license>Apache-2.0</license>
  <exec_depend>rclpy</exec_depend>
  <exec_depend>std_msgs</exec_depend>
  <exec_depend>sensor_msgs</exec_depend>
  <exec_depend>rosgraph_msgs</exec_depend>
  <exec_depend>diagnostic_msgs</exec_depend>
  <exec_depend>rcl_interfaces</exec_depend>
  <exec_depend>ehss_msgs</exec_depend>
  <exec_depend>ehss_common</exec_depend>
  <exec_depend>python3-numpy</exec_depend>
  <exec_depend>python3-numba</exec_depend>
  <exec_depend>python3-scipy</exec_depend>
  <!-- model:=fmu (fmpy) and tools/ehss fmu export / the example FMUs (pythonfmu, pythonfmu3): pip keys -->
  <exec_depend>python3-fmpy-pip</exec_depend>
  <exec_depend>python3-pythonfmu-pip</exec_depend>
  <exec_depend>python3-pythonfmu3-pip</exec_depend>
  <test_depend>python3-pytest</test_depend>
  <test_depend>python3-hypothesis</test_depend>
  <export>
    <build_type>ament_python</build_type>
  </export>
</package>

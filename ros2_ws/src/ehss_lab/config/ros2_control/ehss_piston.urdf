<?xml version="1.0"?>
<!-- The EHSS piston for ros2_control (a full ROS 2 installation; NOT RUN in this repository: docs/fmu.md,
     "ros2_control on the loop"). One prismatic joint, `piston`, driven through
     joint_state_topic_hardware_interface/JointStateTopicSystem: ros2_control publishes the command on
     joint_commands_topic and reads the state from joint_states_topic; the ehss plant node speaks the same
     protocol (-p joint_state_topic:=true, the same topic names and joint name).
     Units: the `effort` COMMAND is the servo-valve current [A] (|u| <= rated_current = 0.05 A); the `effort`
     STATE is the hydraulic force S x1 [N]; position [m], velocity [m/s].
     ros2_ws/src/ehss_lab/test/test_lab_ros2_control.py checks this file against the plant and the
     controller YAML. -->
<robot name="ehss_piston">
  <link name="world"/>
  <link name="cylinder">
    <visual><geometry><cylinder radius="0.05" length="0.6"/></geometry></visual>
  </link>
  <link name="rod">
    <inertial><mass value="70.0"/><inertia ixx="0.1" iyy="0.1" izz="0.1" ixy="0" ixz="0" iyz="0"/></inertial>
    <visual><geometry><cylinder radius="0.02" length="0.6"/></geometry></visual>
  </link>
  <joint name="cylinder_mount" type="fixed">
    <parent link="world"/>
    <child link="cylinder"/>
  </joint>
  <joint name="piston" type="prismatic">
    <parent link="cylinder"/>
    <child link="rod"/>
    <axis xyz="0 0 1"/>
    <limit lower="-0.3" upper="0.3" effort="0.05" velocity="1.0"/>
  </joint>

  <ros2_control name="ehss_piston" type="system">
    <hardware>
      <plugin>joint_state_topic_hardware_interface/JointStateTopicSystem</plugin>
      <param name="joint_commands_topic">/robot_joint_commands</param>
      <param name="joint_states_topic">/robot_joint_states</param>
      <!-- write() skips a command while |position state - position command| <= this threshold; with an
           effort-only joint the position command stays 0, so at x = 0 (the start) nothing would ever be
           sent: a negative threshold sends every command -->
      <param name="trigger_joint_command_threshold">-1.0</param>
    </hardware>
    <joint name="piston">
      <command_interface name="effort">
        <param name="min">-0.05</param>
        <param name="max">0.05</param>
      </command_interface>
      <state_interface name="position"/>
      <state_interface name="velocity"/>
      <state_interface name="effort"/>
    </joint>
  </ros2_control>
</robot>

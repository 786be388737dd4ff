"""The ehss plant under ros2_control, for users with a full ROS 2 installation (ros2_control,
ros2_controllers, topic_based_hardware_interfaces).

NOT RUN in this repository: ``launch``, ``controller_manager`` and the hardware plugin are not on PyPI.
The suite checks the example for consistency without them (ros2_ws/src/ehss_lab/test/test_lab_ros2_control.py)
and tests the topic protocol itself with an rclpy client that behaves as the hardware interface does
(tests/test_ros2_control_protocol.py). docs/fmu.md, "ros2_control on the loop".

    ros2 launch ehss_lab ros2_control.launch.py                   # built-in plant, realtime 1 kHz
    ros2 launch ehss_lab ros2_control.launch.py fmu_path:=ehss_plant.fmu   # an FMU plant

What runs: the plant node (``joint_state_topic:=true``: joint states on /robot_joint_states, the valve
current from the effort of JointState commands on /robot_joint_commands), robot_state_publisher with
config/ros2_control/ehss_piston.urdf (its ``<ros2_control>`` block names
joint_state_topic_hardware_interface/JointStateTopicSystem), the controller manager at 1 kHz with
config/ros2_control/ehss_piston_controllers.yaml (joint_state_broadcaster, pid_controller ``piston_pid`` on
the piston's effort), the two spawners, and a 0.2 m reference for piston_pid at 10 Hz.
"""

import os

from ament_index_python.packages import get_package_share_directory
from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument, ExecuteProcess
from launch.conditions import IfCondition, UnlessCondition
from launch.substitutions import LaunchConfiguration, PythonExpression
from launch_ros.actions import Node

JOINT = 'piston'
STATES_TOPIC = '/robot_joint_states'
COMMANDS_TOPIC = '/robot_joint_commands'


def _example(name: str) -> str:
    return os.path.join(get_package_share_directory('ehss_lab'), 'config', 'ros2_control', name)


def generate_launch_description() -> LaunchDescription:
    with open(_example('ehss_piston.urdf')) as f:
        robot_description = f.read()
    fmu_path = LaunchConfiguration('fmu_path')
    return LaunchDescription([
        DeclareLaunchArgument('fmu_path', default_value='',
                              description='an FMU to run as the plant (model:=fmu); empty = the built-in '
                                          'plant'),
        DeclareLaunchArgument('reference', default_value='0.2', description='piston reference [m]'),
        Node(package='ehss_plant', executable='plant', name='ehss_plant', namespace='/ehss', output='screen',
             parameters=[{'mode': 'realtime', 'joint_state_topic': True, 'joint_states_topic': STATES_TOPIC,
                          'joint_commands_topic': COMMANDS_TOPIC, 'joint_name': JOINT,
                          'model': 'fmu', 'fmu_path': fmu_path}],
             condition=_if_fmu(True)),
        Node(package='ehss_plant', executable='plant', name='ehss_plant', namespace='/ehss', output='screen',
             parameters=[{'mode': 'realtime', 'joint_state_topic': True, 'joint_states_topic': STATES_TOPIC,
                          'joint_commands_topic': COMMANDS_TOPIC, 'joint_name': JOINT}],
             condition=_if_fmu(False)),
        Node(package='robot_state_publisher', executable='robot_state_publisher', output='screen',
             parameters=[{'robot_description': robot_description}]),
        Node(package='controller_manager', executable='ros2_control_node', output='screen',
             parameters=[_example('ehss_piston_controllers.yaml')]),
        Node(package='controller_manager', executable='spawner', arguments=['joint_state_broadcaster']),
        Node(package='controller_manager', executable='spawner', arguments=['piston_pid']),
        ExecuteProcess(cmd=['ros2', 'topic', 'pub', '-r', '10', '/piston_pid/reference',
                            'control_msgs/msg/MultiDOFCommand',
                            ['{dof_names: [', JOINT, '], values: [', LaunchConfiguration('reference'),
                             '], values_dot: [0.0]}']],
                       output='screen'),
    ])


def _if_fmu(wanted: bool):
    """The plant with model:=fmu when fmu_path is given, the built-in plant otherwise."""
    expr = PythonExpression(["'", LaunchConfiguration('fmu_path'), "' != ''"])
    return IfCondition(expr) if wanted else UnlessCondition(expr)

"""A HIL rig for users with a full ROS 2 installation: plant + controller (+ recorder) in one namespace.

NOT RUN in this repository: ``launch`` and ``launch_ros`` are not on PyPI, so the lab here starts the same
processes with ``tools/ehss demo`` (and the tests with ``ehss_lab.runtime``). The suite checks what it can
without ``launch``: that this file parses, that every node names an installed executable and every
params file exists (ros2_ws/src/ehss_lab/test/test_lab_launch.py).

    ros2 launch ehss_lab hil.launch.py                          # realtime, backstepping, /ehss
    ros2 launch ehss_lab hil.launch.py mode:=lockstep controller:=smc record:=true bag:=runs/b1
    ros2 launch ehss_lab hil.launch.py namespace:=/rig2 controller_params:=runs/tune/params.yaml

Parameters come from the packages' params files (``share/<pkg>/config/*.yaml``, overridable by the
``*_params`` arguments), then from the arguments below. In lockstep mode the controller runs on the
plant's ``/clock`` (``use_sim_time``) and the plant starts the exchange once the controller is matched.
The nodes read the lab's Fast DDS profile (``share/ehss_lab/config/fastdds_profile.xml``, as
``tools/ehss`` pins it; ``fastdds_profile:=''`` for Fast DDS's defaults, docs/plant.md "Fast DDS profile").
"""

import os

from ament_index_python.packages import get_package_share_directory
from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument, SetEnvironmentVariable
from launch.conditions import IfCondition
from launch.substitutions import LaunchConfiguration, PythonExpression
from launch_ros.actions import Node


def _config(pkg: str, name: str) -> str:
    return os.path.join(get_package_share_directory(pkg), 'config', name)


def generate_launch_description() -> LaunchDescription:
    namespace = LaunchConfiguration('namespace')
    mode = LaunchConfiguration('mode')
    lockstep = PythonExpression(["'", mode, "' == 'lockstep'"])
    return LaunchDescription([
        DeclareLaunchArgument('namespace', default_value='/ehss', description='namespace of the rig'),
        DeclareLaunchArgument('mode', default_value='realtime', choices=['realtime', 'lockstep'],
                              description='plant time: 1 kHz wall clock, or lockstep on /clock'),
        DeclareLaunchArgument('controller', default_value='backstepping',
                              description='control law of the controller node (its parameter controller)'),
        DeclareLaunchArgument('record', default_value='false', choices=['true', 'false'],
                              description='also run the recorder (rosbag2/MCAP of the lab topics)'),
        DeclareLaunchArgument('bag', default_value='',
                              description='bag folder of the recorder (default bags/rec_<UTC time>)'),
        DeclareLaunchArgument('plant_params', default_value=_config('ehss_plant', 'plant.yaml'),
                              description='params file of the plant node'),
        DeclareLaunchArgument('controller_params',
                              default_value=_config('ehss_controller', 'controller.yaml'),
                              description='params file of the controller node (e.g. a tune\'s params.yaml)'),
        DeclareLaunchArgument('fastdds_profile', default_value=_config('ehss_lab', 'fastdds_profile.xml'),
                              description="Fast DDS profile of the nodes ('' = Fast DDS's defaults)"),
        SetEnvironmentVariable('FASTDDS_DEFAULT_PROFILES_FILE', LaunchConfiguration('fastdds_profile')),
        Node(package='ehss_plant', executable='plant', name='ehss_plant', namespace=namespace,
             parameters=[LaunchConfiguration('plant_params'), {'mode': mode}], output='screen'),
        Node(package='ehss_controller', executable='controller', name='ehss_controller', namespace=namespace,
             parameters=[LaunchConfiguration('controller_params'),
                         {'controller': LaunchConfiguration('controller'), 'use_sim_time': lockstep}],
             output='screen'),
        Node(package='ehss_record', executable='recorder', name='ehss_recorder', namespace=namespace,
             parameters=[{'output': LaunchConfiguration('bag')}], output='screen',
             condition=IfCondition(LaunchConfiguration('record'))),
    ])

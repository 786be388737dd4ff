"""Foundation: interfaces, ament layout of executables, real DDS exchange, set-up idempotence."""

from __future__ import annotations

import math
import os
import subprocess
import time
from pathlib import Path

import pytest

from rosutil import INSTALL, ROOT, executable_path, spin_until, start_python, wait_for_match

EXECUTABLES = [
    ('ehss_plant', 'plant'),
    ('ehss_controller', 'controller'),
    ('ehss_tuner', 'tuner'),
    ('ehss_record', 'recorder'),
    ('ehss_record', 'replay'),
]
PACKAGES = ['ehss_msgs', 'ehss_plant', 'ehss_controller', 'ehss_tuner', 'ehss_record']


def _all_interfaces():
    import ehss_msgs.action as a
    import ehss_msgs.msg as m
    import ehss_msgs.srv as s

    msgs = [m.Result, m.ValveCommand, m.PlantState, m.Reference, m.ControllerState]
    srvs = [s.ResetPlant, s.StepPlant, s.SetPlantState, s.GetPlantState, s.RunEpisode]
    return msgs, srvs, [a.Tune]


def _fill(msg, seed: int):
    """Give every primitive field of `msg` a distinct non-default value (recursively)."""

    for i, (name, typ) in enumerate(msg.get_fields_and_field_types().items()):
        v = getattr(msg, name)
        if typ in ('double', 'float'):
            setattr(msg, name, seed + i + 0.25)
        elif typ.startswith(('uint', 'int', 'octet')):
            setattr(msg, name, (seed + i + 1) % 100 + 1)
        elif typ == 'boolean':
            setattr(msg, name, True)
        elif typ == 'string':
            setattr(msg, name, f'{name}-{seed}')
        elif typ.startswith('sequence<double'):
            setattr(msg, name, [seed + 0.5, -1.5, math.pi])
        elif typ.startswith('sequence<string'):
            setattr(msg, name, ['a', f'b{seed}'])
        elif typ.startswith('sequence<boolean'):
            setattr(msg, name, [True, False])
        elif hasattr(v, 'get_fields_and_field_types'):
            _fill(v, seed + 100 * (i + 1))
    return msg


def test_interfaces_round_trip_through_cdr():
    from rclpy.serialization import deserialize_message, serialize_message

    msgs, srvs, actions = _all_interfaces()
    types = list(msgs)
    for s in srvs:
        types += [s.Request, s.Response]
    for a in actions:
        types += [a.Goal, a.Result, a.Feedback]
    assert len(types) == 5 + 2 * 5 + 3
    for k, t in enumerate(types):
        original = _fill(t(), 10 * k)
        data = serialize_message(original)
        back = deserialize_message(data, t)
        assert back == original, t.__name__
        if t().get_fields_and_field_types():
            assert back != t(), f'{t.__name__} round trip compares equal to an empty message'


def test_result_codes_match_simulation_interfaces():
    from ehss_msgs.msg import Result

    assert (Result.RESULT_FEATURE_UNSUPPORTED, Result.RESULT_OK, Result.RESULT_NOT_FOUND,
            Result.RESULT_INCORRECT_STATE, Result.RESULT_OPERATION_FAILED) == (0, 1, 2, 3, 4)


def test_public_fields_exist_with_their_types():
    from ehss_msgs.msg import PlantState, ValveCommand

    vc = ValveCommand.get_fields_and_field_types()
    # the public fields (DESIGN.md: add freely, rename none) and what the command carries for the score
    assert list(vc)[:3] == ['header', 'step', 'current']
    assert vc == {'header': 'std_msgs/Header', 'step': 'uint64', 'current': 'double', 'reference': 'double',
                  'saturated': 'boolean'}
    ps = PlantState.get_fields_and_field_types()
    for name, typ in {'header': 'std_msgs/Header', 'step': 'uint64', 'position': 'double',
                      'velocity': 'double', 'load_pressure': 'double', 'current': 'double'}.items():
        assert ps[name] == typ


@pytest.mark.parametrize('pkg,exe', EXECUTABLES)
def test_executables_in_ament_layout(pkg: str, exe: str):
    path = executable_path(pkg, exe)
    assert path.is_file() and os.access(path, os.X_OK), path
    first = path.read_text().splitlines()[0]
    assert first.startswith('#!') and 'python' in first
    interpreter = Path(first[2:].strip())
    assert interpreter.exists(), f'{path} points at a missing interpreter {interpreter}'


@pytest.mark.parametrize('pkg', PACKAGES)
def test_packages_registered_in_ament_index(pkg: str):
    from ament_index_python.packages import get_package_share_directory

    marker = INSTALL / pkg / 'share' / 'ament_index' / 'resource_index' / 'packages' / pkg
    assert marker.exists()
    share = Path(get_package_share_directory(pkg))
    assert (share / 'package.xml').read_text().count('<package format="3">') == 1


def test_msg_definitions_installed():
    from ament_index_python.packages import get_package_share_directory

    share = Path(get_package_share_directory('ehss_msgs'))
    for name in ['msg/PlantState.msg', 'msg/ValveCommand.msg', 'srv/RunEpisode.srv', 'action/Tune.action']:
        assert (share / name).read_text() == (ROOT / 'ros2_ws/src/ehss_msgs' / name).read_text()


def test_plant_state_exchange_in_process(ros_context):
    from ehss_msgs.msg import PlantState

    context, executor = ros_context
    import rclpy

    pub_node = rclpy.create_node('fnd_pub', context=context, namespace='/ehss')
    sub_node = rclpy.create_node('fnd_sub', context=context, namespace='/ehss')
    executor.add_node(pub_node)
    executor.add_node(sub_node)
    got: list[PlantState] = []
    sub_node.create_subscription(PlantState, 'plant_state', got.append, 50)
    pub = pub_node.create_publisher(PlantState, 'plant_state', 50)
    assert wait_for_match(executor, pub)
    for k in range(20):
        pub.publish(PlantState(step=k, position=0.01 * k, load_pressure=1e5 * k))
    assert spin_until(executor, lambda: len(got) == 20, 10.0)
    assert [m.step for m in got] == list(range(20))
    assert got[7].position == pytest.approx(0.07) and got[7].load_pressure == pytest.approx(7e5)


PUBLISHER_CODE = r'''
import time, rclpy
from ehss_msgs.msg import PlantState
rclpy.init()
node = rclpy.create_node("fnd_remote_pub", namespace="/ehss")
pub = node.create_publisher(PlantState, "plant_state", 100)
t0 = time.monotonic()
while pub.get_subscription_count() == 0 and time.monotonic() - t0 < 20:
    rclpy.spin_once(node, timeout_sec=0.01)
for k in range(100):
    pub.publish(PlantState(step=k, position=k * 1e-3, velocity=-k * 1e-3))
    rclpy.spin_once(node, timeout_sec=0.001)
t1 = time.monotonic()
while pub.get_subscription_count() > 0 and time.monotonic() - t1 < 20:
    rclpy.spin_once(node, timeout_sec=0.01)
node.destroy_node()
rclpy.shutdown()
'''


def test_plant_state_exchange_across_processes(ros_context):
    """A real DDS exchange between two processes on the reserved domain."""
    from ehss_msgs.msg import PlantState

    context, executor = ros_context
    import rclpy

    node = rclpy.create_node('fnd_remote_sub', context=context, namespace='/ehss')
    executor.add_node(node)
    got: list[PlantState] = []
    sub = node.create_subscription(PlantState, 'plant_state', got.append, 100)
    proc = start_python(PUBLISHER_CODE, lifetime=60)
    try:
        assert wait_for_match(executor, sub, timeout=20)
        assert spin_until(executor, lambda: len(got) == 100, 20.0), proc.output()
    finally:
        node.destroy_subscription(sub)
        executor.spin_once(timeout_sec=0.05)
        proc.wait(timeout=20)  # the publisher exits by itself once it sees the subscription gone
        rc = proc.stop()
    assert [m.step for m in got] == list(range(100))
    assert got[42].velocity == pytest.approx(-0.042)
    assert rc == 0, proc.output()


def test_containment_environment():
    assert os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] == 'LOCALHOST'
    assert os.environ['ROS_LOCALHOST_ONLY'] == '1'
    assert 0 <= int(os.environ['ROS_DOMAIN_ID']) <= 232
    env_script = (ROOT / 'ehss-env.sh').read_text()
    assert 'ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST' in env_script


def test_setup_rerun_is_a_no_op():
    """Re-running the set-up when nothing changed rebuilds nothing and succeeds."""
    t0 = time.monotonic()
    out = subprocess.run([str(ROOT / 'tools' / 'setup.sh')], capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, out.stderr
    assert 'colcon build' not in out.stderr and 'installing' not in out.stderr, out.stderr
    assert 'ready' in out.stderr
    assert time.monotonic() - t0 < 300


def test_cli_help_lists_subcommands():
    out = subprocess.run([str(ROOT / 'tools' / 'ehss'), '--help'], capture_output=True, text=True, timeout=60)
    assert out.returncode == 0
    for sub in ['setup', 'test']:
        assert sub in out.stdout

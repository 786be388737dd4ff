"""ros2_control on the loop: the plant node speaks JointStateTopicSystem's topic protocol
(``joint_state_topic:=true``), over real DDS, against a client process that behaves as that hardware
interface and pid_controller do (tests/ros2_control_client.py: latest state wins, a QoS depth 1 command
publisher, no stamps looked at). In realtime at 1 kHz the PID of the ros2_control example
(config/ros2_control/ehss_piston_controllers.yaml: its gains) holds the 0.2 m step; commands are accounted
by their arrival (on time + late + missing = ticks); position commands, another joint's commands and NaN
efforts are refused or rejected and counted; when the client stops, the watchdog closes the valve; the
same holds on an FMU plant (the exported lab plant, model:=fmu); in lockstep the path is the built-in plant
bit for bit. No timing assertions: the figures are the nodes' own counters."""
from __future__ import annotations

import json
import signal
import time
from pathlib import Path

import numpy as np
import pytest
import yaml

from rosutil import ROOT, spin_until, start_executable, start_python

pytestmark = pytest.mark.ros

EXAMPLE = ROOT / 'ros2_ws' / 'src' / 'ehss_lab' / 'config' / 'ros2_control'


def _gains() -> dict:
    cfg = yaml.safe_load((EXAMPLE / 'ehss_piston_controllers.yaml').read_text())
    return cfg['piston_pid']['ros__parameters']['gains']['piston']


def _run(tmp_path: Path, *, states: str, commands: str, joint: str, duration: float, extra=(), client=()):
    summary = tmp_path / 'plant_summary.json'
    out = tmp_path / 'client.json'
    plant = start_executable('ehss_plant', 'plant', [
        '--ros-args', '-r', '__ns:=/r2c', '-p', 'mode:=realtime', '-p', 'joint_state_topic:=true',
        '-p', f'joint_states_topic:={states}', '-p', f'joint_commands_topic:={commands}',
        '-p', f'joint_name:={joint}', '-p', f'summary_path:={summary}', '-p', 'watchdog_timeout:=0.05',
        *extra], lifetime=240.0, name='r2c_plant')
    g = _gains()
    try:
        cli = start_python([str(ROOT / 'tests' / 'ros2_control_client.py'), '--states-topic', states,
                            '--commands-topic', commands, '--joint', joint, '--p', str(g['p']), '--i',
                            str(g['i']), '--d', str(g['d']), '--u-max', str(g['u_clamp_max']), '--u-min',
                            str(g['u_clamp_min']), '--duration', str(duration), '--out', str(out), *client],
                           lifetime=240.0, name='r2c_client')
        rc_cli = cli.wait(200.0)
        cli.stop()
        assert rc_cli == 0, cli.output()[-3000:]
        # the client has stopped: the watchdog closes the valve within watchdog_timeout
        time.sleep(0.5)
        plant.send_signal(signal.SIGINT)
        rc = plant.wait(30.0)
    finally:
        plant.stop()
    assert rc == 0, plant.output()[-3000:]
    return json.loads(summary.read_text()), json.loads(out.read_text()), plant.output()


def test_pid_through_the_joint_state_topics_holds_the_step_at_1khz(tmp_path: Path):
    s, c, log = _run(tmp_path, states='/robot_joint_states', commands='/robot_joint_commands', joint='piston',
                     duration=8.0, client=['--send-bad'])
    x = np.array(c['position'])
    # the step is held: the last second within 2 mm of 0.2 m, and it got there from 0
    last = x[-1000:]
    assert np.max(np.abs(last - 0.2)) < 2e-3, (last.min(), last.max())
    assert x[0] < 0.05 and np.max(x) > 0.2
    assert c['sent'] == len(x) and c['skipped'] == 0 and c['states_received'] > 0.5 * len(x)
    # accounted by arrival: every ended tick is exactly one of on time / late / missing
    assert s['accounting_consistent'] is True
    assert s['on_time_commands'] + s['late_commands'] + s['missing_commands'] == s['ticks']
    # QoS depth 1 on both ends: a command overwritten before the plant's tick took it is lost, latest wins
    assert s['on_time_commands'] > 0 and 0 < s['joint_commands'] <= c['sent'] + 3
    print(f"ticks {s['ticks']}: on time {s['on_time_commands']}, late {s['late_commands']}, missing "
          f"{s['missing_commands']}; commands sent {c['sent']}, taken {s['joint_commands']}")
    # refused with their reason, counted; the NaN effort is rejected by the valve_command guard
    assert s['joint_commands_refused'] == {'wrong_joint': 1, 'position_or_velocity': 1, 'no_effort': 0}
    assert 'position/velocity commands are not supported' in log
    assert "do not include the joint 'piston'" in log
    assert s['bad_commands'] >= 1
    # the client stopped before the plant: the watchdog closed the valve
    assert s['valve_closed_by_watchdog'] is True and s['watchdog_trips'] >= 1



def test_the_same_pid_holds_the_step_on_an_fmu_plant_in_realtime(tmp_path: Path):
    """model:=fmu (the exported lab plant) in realtime at 1 kHz behind the same protocol: one doStep a
    tick, the same accounting, the step held."""
    from ehss_plant.fmu_export import export
    fmu = export(tmp_path / 'ehss_plant.fmu')
    s, c, _log = _run(tmp_path, states='/fmu_rt/states', commands='/fmu_rt/commands', joint='piston',
                      duration=8.0, extra=['-p', 'model:=fmu', '-p', f'fmu_path:={fmu}'])
    x = np.array(c['position'])
    assert np.max(np.abs(x[-1000:] - 0.2)) < 2e-3, (x[-1000:].min(), x[-1000:].max())
    assert s['model'] == 'fmu' and s['fmu_failed_steps'] == 0 and s['mode'] == 'realtime'
    assert s['accounting_consistent'] is True and s['on_time_commands'] > 0
    print(f"FMU plant, ticks {s['ticks']}: on time {s['on_time_commands']}, late {s['late_commands']}, "
          f"missing {s['missing_commands']}, {s['cpu_us_per_tick']:.1f} us CPU a tick")

def test_other_topics_and_joint_name_and_the_interfaces_threshold(tmp_path: Path):
    """Other names work as configured; with the interface's default trigger threshold (1e-5) an
    effort-only joint at x = 0 never gets a command (why the example sets it negative)."""
    s, c, _log = _run(tmp_path, states='/rig7/js', commands='/rig7/jc', joint='ram', duration=1.0,
                      client=['--trigger-threshold', '1e-5'])
    assert c['sent'] == 0 and c['skipped'] == len(c['position']) and c['states_received'] > 0
    assert s['joint_commands'] == 0 and s['on_time_commands'] == 0 and s['missing_commands'] == s['ticks']
    assert max(abs(v) for v in c['position']) == 0.0   # the valve stayed closed: the piston did not move


def test_lockstep_through_the_joint_state_topics_is_the_built_in_plant(ros_context):
    """Lockstep on this path: each JointState command answers the state that is out, so a client that
    answers every state steps the plant deterministically: the positions equal PlantSession's for the
    same commands, bit for bit; the exchange starts by itself once both topics are matched."""
    from rclpy.node import Node
    from rclpy.parameter import Parameter
    from rclpy.qos import qos_profile_sensor_data
    from sensor_msgs.msg import JointState

    from ehss_plant.model import PlantParams
    from ehss_plant.plant_node import PlantNode
    from ehss_plant.session import PlantSession

    context, executor = ros_context
    n = 400
    us = 0.004 * np.sin(np.arange(n + 1) * 0.02) + 0.002
    over = dict(mode='lockstep', max_steps=n, joint_state_topic=True, joint_states_topic='/lsjt/states',
                joint_commands_topic='/lsjt/commands', joint_name='ram', lockstep_timeout=5.0)
    plant = PlantNode(context=context, namespace='/lsjt',
                      parameter_overrides=[Parameter(k, value=v) for k, v in over.items()])
    executor.add_node(plant)
    client = Node('lsjt_client', context=context)
    executor.add_node(client)
    pub = client.create_publisher(JointState, '/lsjt/commands', 1)
    states: list[JointState] = []

    def answer(msg: JointState) -> None:
        states.append(msg)
        pub.publish(JointState(name=['ram'], effort=[float(us[min(len(states) - 1, n)])]))
    client.create_subscription(JointState, '/lsjt/states', answer, qos_profile_sensor_data)
    s = plant.session
    t_end = time.monotonic() + 60.0
    plant.spin_lockstep_in(executor, context, should_stop=lambda: (s.k >= n and not s.waiting)
                           or time.monotonic() > t_end)
    assert s.k == n and s.c['lockstep_timeouts'] == 0
    assert spin_until(executor, lambda: len(states) > n, 5.0)   # the last state's message
    ref = PlantSession(PlantParams(), mode='lockstep')
    want = [ref.sample()[2]]
    for k in range(n):
        ref.integrate(float(us[k]))
        want.append(ref.sample()[2])
    got = [m.position[0] for m in states[:n + 1]]
    assert list(states[0].name) == ['ram'] and got == want and max(got) > 1e-4

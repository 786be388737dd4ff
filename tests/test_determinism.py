"""Determinism: the same seeded lockstep HIL episode twice gives identical bags.

Real nodes over DDS: plant (lockstep, random disturbance and sensor noise from its seed), controller,
tuner (``run_episode``, evaluator ``hil``, which records the episode itself) and the recorder executable
recording everything the lab publishes during the episode. Bags are compared message by message with
the ehss_record bag reader (raw CDR payloads; for the tuner's bags also the log times, which are plant
time). A third episode with another seed must differ, so the comparison can fail.
"""
from __future__ import annotations

import json
import signal
import time
from pathlib import Path

import pytest

from rosutil import call_service, spin_until, start_executable

pytestmark = pytest.mark.ros

NS = '/ehss'
SCENARIO = ['-p', 'mode:=lockstep', '-p', 'paused:=true', '-p', 'disturbance:=random', '-p',
            'dist_amplitude:=0.02', '-p', 'dist_freq:=100.0', '-p', 'noise_position:=1e-5', '-p',
            'noise_velocity:=1e-4', '-p', 'noise_pressure:=1000.0', '-p', 'seed:=5', '-p', 'qos_depth:=2000']
N_STEPS = 300
LAB = [f'{NS}/plant_state', f'{NS}/valve_command', f'{NS}/joint_states', f'{NS}/reference',
       f'{NS}/controller_state', '/clock']


@pytest.fixture(scope='module')
def rig():
    procs = [start_executable('ehss_plant', 'plant', ['--ros-args', *SCENARIO], lifetime=170),
             start_executable('ehss_controller', 'controller', ['--ros-args', '-p', 'qos_depth:=2000'],
                              lifetime=170),
             start_executable('ehss_tuner', 'tuner', ['--ros-args', '-p', 'progress:=false'], lifetime=170)]
    yield procs
    for p in procs:
        p.stop()


def _wait_output(proc, needle: str, timeout: float) -> bool:
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if needle in proc.output() or proc.poll() is not None:
            break
        time.sleep(0.05)
    return needle in proc.output()


def _episode(executor, node, client, seed: int, tuner_bag: Path, rec_bag: Path) -> dict:
    """Start a recorder, run one seeded HIL episode through the tuner, stop the recorder."""
    from ehss_msgs.srv import RunEpisode
    rec = start_executable('ehss_record', 'recorder', ['--ros-args', '-p', f'output:={rec_bag}',
                                                       '-p', "plant_node:=''", '-p', 'chunk_interval:=0.2'],
                           lifetime=120)
    try:
        assert _wait_output(rec, 'recorder_ready', 30), rec.output()

        def subscribed() -> bool:
            return all(any(i.node_name == 'ehss_recorder' for i in node.get_subscriptions_info_by_topic(t))
                       for t in LAB)
        assert spin_until(executor, subscribed, 30), rec.output()
        spin_until(executor, lambda: False, 0.5)  # the recorder's subscriptions match the publishers
        req = RunEpisode.Request(controller='backstepping', gain_names=['lambda'], gain_values=[12.0],
                                 duration=N_STEPS * 1e-3, seed=seed, evaluator='hil',
                                 record_path=str(tuner_bag))
        res = call_service(executor, client, req, timeout=120)
        assert res.result.result == 1, res.result.error_message
        time.sleep(1.0)  # the recorder drains its queues
        rec.send_signal(signal.SIGINT)
        assert rec.wait(30) == 0, rec.output()
    finally:
        rec.stop()
    stats = [json.loads(ln)['recorder'] for ln in rec.output().splitlines() if ln.startswith('{"recorder":')]
    assert stats and stats[-1]['error'] is None
    return {'objective': res.objective, 'recorder': stats[-1]}


def _payloads(bag: Path, with_times: bool) -> dict[str, list]:
    from ehss_record.bag import BagReader
    out: dict[str, list] = {}
    for m in BagReader(bag).messages():
        out.setdefault(m.topic, []).append((m.log_time, m.data) if with_times else m.data)
    return out


def test_same_seeded_lockstep_episode_gives_identical_bags(rig, ros_context, tmp_path: Path) -> None:
    from rclpy.node import Node

    from ehss_msgs.srv import RunEpisode
    from ehss_record.bag import BagReader
    context, executor = ros_context
    node = Node('test_determinism', context=context)
    executor.add_node(node)
    client = node.create_client(RunEpisode, f'{NS}/ehss_tuner/run_episode')
    runs = {name: _episode(executor, node, client, seed, tmp_path / f'tuner_{name}', tmp_path / f'rec_{name}')
            for name, seed in (('a', 3), ('b', 3), ('c', 4))}
    # the tuner's own bags: plant_state + valve_command of steps 0..N, log time = plant time
    ta, tb, tc = (_payloads(tmp_path / f'tuner_{n}', True) for n in 'abc')
    assert {t: len(v) for t, v in ta.items()} == {f'{NS}/plant_state': N_STEPS + 1,
                                                   f'{NS}/valve_command': N_STEPS + 1}
    assert ta == tb
    assert ta[f'{NS}/plant_state'] != tc[f'{NS}/plant_state']  # another seed: other noise/disturbance
    assert runs['a']['objective'] == runs['b']['objective'] != runs['c']['objective']
    # the recorder's bags: every lab topic, payloads equal message for message
    ra, rb, rc = (_payloads(tmp_path / f'rec_{n}', False) for n in 'abc')
    for run in runs.values():
        gaps = {t: s['step_gaps'] for t, s in run['recorder']['topics'].items()}
        assert gaps[f'{NS}/plant_state'] == 0 and gaps[f'{NS}/valve_command'] == 0, gaps
    assert set(ra) == set(LAB) == set(rb)
    for topic in LAB:
        assert ra[topic] == rb[topic], topic
    assert len(ra[f'{NS}/plant_state']) == N_STEPS + 1
    # ... and they carry the very states the tuner saw
    assert ra[f'{NS}/plant_state'] == [d for _t, d in ta[f'{NS}/plant_state']]
    assert ra[f'{NS}/plant_state'] != rc[f'{NS}/plant_state']
    decoded = [m for _r, m in BagReader(tmp_path / 'rec_a').decoded([f'{NS}/plant_state'])]
    assert [m.step for m in decoded] == list(range(N_STEPS + 1))
    assert decoded[-1].true_position > 0.0 and decoded[-1].position != decoded[-1].true_position

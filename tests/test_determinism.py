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

from rosutil import MODULE_LIFETIME, call_service, spin_until, start_executable

pytestmark = pytest.mark.ros

NS = '/ehss'
SCENARIO = ['-p', 'mode:=lockstep', '-p', 'paused:=true', '-p', 'disturbance:=random', '-p',
            'dist_amplitude:=0.02', '-p', 'dist_freq:=100.0', '-p', 'noise_position:=1e-5', '-p',
            'noise_velocity:=1e-4', '-p', 'noise_pressure:=1000.0', '-p', 'seed:=5', '-p', 'qos_depth:=2000',
            # a state is republished after lockstep_timeout without an answer (the recorder would then
            # hold it twice): on this loaded machine a first answer can take over a second
            '-p', 'lockstep_timeout:=60.0']
N_STEPS = 300
LAB = [f'{NS}/plant_state', f'{NS}/valve_command', f'{NS}/joint_states', f'{NS}/reference',
       f'{NS}/controller_state', '/clock']


@pytest.fixture(scope='module')
def rig():
    procs = [start_executable('ehss_plant', 'plant', ['--ros-args', *SCENARIO], lifetime=MODULE_LIFETIME),
             start_executable('ehss_controller', 'controller', ['--ros-args', '-p', 'qos_depth:=2000'],
                              lifetime=MODULE_LIFETIME),
             start_executable('ehss_tuner', 'tuner', ['--ros-args', '-p', 'progress:=false'],
                              lifetime=MODULE_LIFETIME)]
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
        # stop the recorder once its bag on disk holds the episode's last message on every topic: under
        # load a reliable DDS reader may get a lost burst re-sent only after the writer's next heartbeat
        assert _wait_recorded(rec_bag, (0, N_STEPS * 1_000_000), 60.0), rec.output()[-2000:]
        rec.send_signal(signal.SIGINT)
        assert rec.wait(30) == 0, rec.output()
    finally:
        rec.stop()
    stats = [json.loads(ln)['recorder'] for ln in rec.output().splitlines() if ln.startswith('{"recorder":')]
    assert stats and stats[-1]['error'] is None
    return {'objective': res.objective, 'recorder': stats[-1]}


def _wait_recorded(bag: Path, stamp: tuple[int, int], timeout: float) -> bool:
    """Until the (unfinished) bag holds a message stamped ``stamp`` on every lab topic."""
    from ehss_record.bag import BagError, BagReader
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        try:
            have = {m.topic for m, msg in BagReader(bag).decoded(LAB) if _stamp(_plain(msg)) == stamp}
        except (BagError, OSError):
            have = set()
        if have == set(LAB):
            return True
        time.sleep(0.25)
    return False


def _plain(v):
    """A decoded (mcap_ros2 dynamic) message as nested plain Python values."""
    if hasattr(v, '__slots__'):
        return {k: _plain(getattr(v, k)) for k in v.__slots__}
    if isinstance(v, list | tuple):
        return [_plain(x) for x in v]
    return v


def _read(bag: Path) -> tuple[dict[str, list], dict[str, list]]:
    """(topic -> [(log time, raw CDR bytes)], topic -> [decoded message as plain values])."""
    from ehss_record.bag import BagReader
    raw: dict[str, list] = {}
    dec: dict[str, list] = {}
    for m, msg in BagReader(bag).decoded():
        raw.setdefault(m.topic, []).append((m.log_time, m.data))
        dec.setdefault(m.topic, []).append(_plain(msg))
    return raw, dec


def _episode_part(msgs: list[dict]) -> list[dict]:
    """The messages from the last plant time 0 on: the episode after the tuner's last reset (the HIL
    evaluator's resets may let a state of the previous episode through to the recorder)."""
    starts = [i for i, m in enumerate(msgs) if _stamp(m) == (0, 0)]
    return msgs[starts[-1]:] if starts else []


def _stamp(m: dict) -> tuple[int, int]:
    st = m['clock'] if 'clock' in m else m['header']['stamp']
    return st['sec'], st['nanosec']


def _same_outside_padding(a: bytes, b: bytes) -> bool:
    """Equal except bytes 17..19: the CDR alignment after header.frame_id ('' -> 1 byte) before the
    uint64 step, which Fast DDS leaves uninitialised (so raw payloads of equal messages may differ)."""
    return len(a) == len(b) and a[:17] == b[:17] and a[20:] == b[20:]


def test_same_seeded_lockstep_episode_gives_identical_bags(rig, ros_context, tmp_path: Path) -> None:
    from rclpy.node import Node

    from ehss_msgs.srv import RunEpisode
    context, executor = ros_context
    node = Node('test_determinism', context=context)
    executor.add_node(node)
    client = node.create_client(RunEpisode, f'{NS}/ehss_tuner/run_episode')
    runs = {name: _episode(executor, node, client, seed, tmp_path / f'tuner_{name}', tmp_path / f'rec_{name}')
            for name, seed in (('a', 3), ('b', 3), ('c', 4))}
    ps, vc = f'{NS}/plant_state', f'{NS}/valve_command'
    # the tuner's own bags: the four lab topics of steps 0..N, log time = plant time
    (ta_raw, ta), (tb_raw, tb), (_, tc) = (_read(tmp_path / f'tuner_{n}') for n in 'abc')
    # plant_state and valve_command every step; reference and controller_state every publish_divider-th
    # (the controller's default 10)
    every = {ps: N_STEPS + 1, vc: N_STEPS + 1, f'{NS}/reference': N_STEPS // 10 + 1,
             f'{NS}/controller_state': N_STEPS // 10 + 1}
    assert {t: len(v) for t, v in ta.items()} == every
    assert ta == tb  # every field of every message
    for topic in (ps, vc):
        assert [t for t, _ in ta_raw[topic]] == [t for t, _ in tb_raw[topic]]  # log times
        assert all(_same_outside_padding(x, y) for (_, x), (_, y) in zip(ta_raw[topic], tb_raw[topic],
                                                                          strict=True)), topic
    assert ta[ps] != tc[ps]  # another seed: other noise and disturbance
    assert runs['a']['objective'] == runs['b']['objective'] != runs['c']['objective']
    # the recorder's bags: every lab topic, message for message
    (ra_raw, ra), (_, rb), (_, rc) = (_read(tmp_path / f'rec_{n}') for n in 'abc')
    for run in runs.values():
        gaps = {t: s['step_gaps'] for t, s in run['recorder']['topics'].items()}
        assert gaps[ps] == 0 and gaps[vc] == 0, gaps
    assert set(ra) == set(LAB) == set(rb)
    ra, rb, rc = ({t: _episode_part(v) for t, v in r.items()} for r in (ra, rb, rc))
    for topic in LAB:  # every publisher has qos_depth 2000: complete, equal message for message
        n = N_STEPS if topic in (ps, vc) else N_STEPS // 10      # joint_states too: every 10th step
        assert len(ra[topic]) >= n and ra[topic] == rb[topic], (
            topic, len(ra[topic]), len(rb[topic]), runs['a']['recorder'], runs['b']['recorder'])
    assert [m['step'] for m in ra[ps]] == list(range(N_STEPS + 1))
    assert ra[ps] == ta[ps]  # the very states the tuner saw
    assert ra[ps] != rc[ps]
    last = ra[ps][-1]
    assert last['true_position'] > 0.0 and last['position'] != last['true_position']  # noise is on

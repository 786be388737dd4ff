"""Timed replay over real DDS (order, timing within tolerance, topic filter, loop, /clock) and
re-simulation of bags against the plant model."""

from __future__ import annotations

import json
import signal
import time
from pathlib import Path

import numpy as np
import pytest
from test_bag import make_message

from ehss_record.bag import BagWriter, CdrSizer, message_class
from ehss_record.replay_node import schedule
from rosutil import spin_until, start_executable

PS, VC, REF = '/ehss/plant_state', '/ehss/valve_command', '/ehss/reference'


def test_schedule_divides_log_time_by_rate() -> None:
    off = schedule([5_000_000_000, 5_010_000_000, 5_030_000_000], 2.0)
    assert np.allclose(off, [0.0, 0.005, 0.015])
    with pytest.raises(ValueError):
        schedule([0], 0.0)


def _bag(path: Path, n: int, spacing_ms) -> list[tuple[str, int, bytes]]:
    """A bag alternating plant_state/valve_command/reference with the given log-time spacing;
    returns (topic, log time, stored bytes) as an independent read of the file gives them."""
    from mcap.reader import make_reader

    topics = {PS: ('ehss_msgs/msg/PlantState', None), VC: ('ehss_msgs/msg/ValveCommand', None),
              REF: ('ehss_msgs/msg/Reference', None)}
    out = []
    t = 1_700_000_000_000_000_000
    with BagWriter(path, topics) as bag:
        for k in range(n):
            topic = (PS, VC, REF)[k % 3]
            m = make_message(topics[topic][0], k)
            bag.write(topic, m, t)
            t += int(spacing_ms(k) * 1e6)
    with open(path / f'{path.name}_0.mcap', 'rb') as fh:
        for _s, ch, msg in make_reader(fh).iter_messages(log_time_order=False):
            out.append((ch.topic, msg.log_time, bytes(msg.data)))
    assert len(out) == n
    return out


def _subscribe(node, topics: list[str], got: list) -> list:
    from rclpy.qos import QoSProfile

    subs = []
    for topic in topics:
        ty = {PS: 'ehss_msgs/msg/PlantState', VC: 'ehss_msgs/msg/ValveCommand',
              REF: 'ehss_msgs/msg/Reference', '/clock': 'rosgraph_msgs/msg/Clock'}[topic]
        subs.append(node.create_subscription(
            message_class(ty), topic, lambda data, topic=topic: got.append((topic, bytes(data),
                                                                            time.perf_counter())),
            QoSProfile(depth=1000), raw=True))
    return subs


@pytest.mark.ros
def test_replay_reproduces_order_and_timing(ros_context, tmp_bag_dir: Path) -> None:
    from rclpy.node import Node

    context, executor = ros_context
    bag = tmp_bag_dir / 'timed'
    n = 240
    recorded = _bag(bag, n, lambda k: 10 + 20 * (k % 2))  # 10 / 30 ms spacing, ~4.8 s of log
    expected = [(t, d) for t, _ts, d in recorded if t != REF]  # the filter drops reference
    node = Node('replay_listener', namespace='/ehss', context=context)
    executor.add_node(node)
    got: list = []
    _subscribe(node, [PS, VC, REF], got)
    rate = 2.0
    proc = start_executable('ehss_record', 'replay', [
        '--ros-args', '-p', f'bag:={bag}', '-p', f'rate:={rate}', '-p', f'topics:=[{PS},{VC}]',
        '-p', 'wait_for_subscribers:=1', '-p', 'wait_timeout:=20.0'], lifetime=90)
    try:
        assert spin_until(executor, lambda: len(got) >= len(expected) or proc.poll() is not None, 60)
        spin_until(executor, lambda: len(got) >= len(expected), 5)
        assert proc.wait(20) == 0, proc.output()
    finally:
        proc.stop()
    # DDS pads received payloads to 4 bytes: trimmed, they are the stored bytes, in the stored order
    sizer = CdrSizer()
    types = {PS: 'ehss_msgs/msg/PlantState', VC: 'ehss_msgs/msg/ValveCommand'}
    assert [(t, sizer.trim(types[t], d)) for t, d, _ in got] == expected
    summary = json.loads([ln for ln in proc.output().splitlines() if ln.startswith('{"replay":')][-1])
    assert summary['replay']['published'] == {PS: n // 3, VC: n // 3}
    # timing: arrival offsets against the recorded offsets / rate
    log_t = np.array([ts for t, ts, _ in recorded if t != REF], dtype=np.int64)
    target = (log_t - log_t[0]) * 1e-9 / rate
    arrival = np.array([a for _, _, a in got]) - got[0][2]
    err = np.abs(arrival - target)
    assert np.percentile(err, 90) < 0.1, (np.percentile(err, 90), summary)
    assert 0.8 * target[-1] < arrival[-1] < 1.5 * target[-1]


@pytest.mark.ros
def test_replay_loops_and_publishes_clock_from_the_log(ros_context, tmp_bag_dir: Path) -> None:
    from rclpy.node import Node
    from rclpy.serialization import deserialize_message
    from rosgraph_msgs.msg import Clock

    context, executor = ros_context
    bag = tmp_bag_dir / 'loop'
    recorded = _bag(bag, 30, lambda k: 10)  # 0.29 s of log
    t_first, t_last = recorded[0][1], recorded[-1][1]
    node = Node('loop_listener', namespace='/ehss', context=context)
    executor.add_node(node)
    got: list = []
    _subscribe(node, [VC, '/clock'], got)
    proc = start_executable('ehss_record', 'replay', [
        '--ros-args', '-p', f'bag:={bag}', '-p', 'loop:=true', '-p', 'clock_rate:=100.0',
        '-p', 'wait_for_subscribers:=1'], lifetime=90)
    try:
        assert spin_until(executor, lambda: sum(t == VC for t, _, _ in got) >= 30, 60), proc.output()
        proc.send_signal(signal.SIGINT)
        assert proc.wait(20) == 0, proc.output()
    finally:
        proc.stop()
    summary = json.loads([ln for ln in proc.output().splitlines() if ln.startswith('{"replay":')][-1])
    assert summary['replay']['loops'] >= 2
    vc = [CdrSizer().trim('ehss_msgs/msg/ValveCommand', d) for t, d, _ in got if t == VC]
    one_loop = [d for t, _ts, d in recorded if t == VC]
    assert vc[:len(one_loop)] == one_loop and vc[len(one_loop):2 * len(one_loop)] == one_loop
    clocks = [deserialize_message(d, Clock).clock for t, d, _ in got if t == '/clock']
    ns = [c.sec * 1_000_000_000 + c.nanosec for c in clocks]
    assert len(ns) >= 20
    assert all(t_first <= v <= t_last for v in ns)
    assert ns[:10] == sorted(ns[:10])  # the first loop's clock runs forward


# ------------------------------------------------------------------------------ re-simulation


def _model_bag(path: Path, params, n: int, custom: dict | None) -> None:
    """A bag of what a lockstep plant would publish: states from run_ticks, commands per step."""
    from ehss_msgs.msg import PlantState, ValveCommand
    from ehss_plant.model import run_ticks
    from ehss_plant.scenario import draw_streams

    rng = np.random.default_rng(3)
    U = np.clip(np.cumsum(rng.normal(0, 2e-4, n)), -0.01, 0.01)
    X = run_ticks(params.initial_state(), U, 0.0, params.pack(), draw_streams(params, n, params.seed).d_rand)
    with BagWriter(path, {PS: ('ehss_msgs/msg/PlantState', None), VC: ('ehss_msgs/msg/ValveCommand', None)},
                   custom_data=custom) as bag:
        for k in range(n + 1):
            ps = PlantState(step=k, time=k * params.dt, true_load_pressure=X[k, 0], true_velocity=X[k, 1],
                            true_position=X[k, 2], current=X[k, 3], position=X[k, 2])
            bag.write(PS, ps, k * 1_000_000)
            if k < n:
                bag.write(VC, ValveCommand(step=k, current=U[k]), k * 1_000_000 + 1)


def test_resim_of_a_lockstep_bag_is_exact_and_detects_a_wrong_model(tmp_bag_dir: Path) -> None:
    from ehss_plant.model import PlantParams
    from ehss_record.resim import PLANT_PARAMS_KEY, resimulate

    params = PlantParams(disturbance='random', dist_amplitude=0.01, dist_freq=50.0, seed=11,
                         current_limit=0.008)
    custom = {PLANT_PARAMS_KEY: json.dumps({k: (list(v) if isinstance(v, tuple) else v)
                                            for k, v in params.to_dict().items()})}
    _model_bag(tmp_bag_dir / 'ls', params, 2000, custom)
    res = resimulate(tmp_bag_dir / 'ls')
    assert res.params_source == 'bag metadata' and res.steps == 2000 and res.missing_commands == 0
    assert res.exact and max(res.max_abs.values()) == 0.0
    wrong = resimulate(tmp_bag_dir / 'ls', params.replace(B=params.B * 1.01))
    assert not wrong.exact and wrong.max_rel['true_position'] > 1e-6
    other_seed = resimulate(tmp_bag_dir / 'ls', params.replace(seed=12))
    assert other_seed.max_abs['true_position'] > 1e-6

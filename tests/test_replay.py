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

from ehss_record.bag import BagWriter, CdrSizer, QosSpec, message_class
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

    lab = QosSpec(depth=1000)  # what the recorder stores for the lab's publishers (lab_qos)
    topics = {PS: ('ehss_msgs/msg/PlantState', lab), VC: ('ehss_msgs/msg/ValveCommand', lab),
              REF: ('ehss_msgs/msg/Reference', lab)}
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
    """Raw subscriptions appending (topic, bytes, the publisher's source timestamp, arrival time) to
    ``got``; both times in ns of the system clock (the source timestamp from the MessageInfo)."""
    from rclpy.qos import QoSProfile

    subs = []
    for topic in topics:
        ty = {PS: 'ehss_msgs/msg/PlantState', VC: 'ehss_msgs/msg/ValveCommand',
              REF: 'ehss_msgs/msg/Reference', '/clock': 'rosgraph_msgs/msg/Clock'}[topic]

        def cb(data, info, topic=topic):
            got.append((topic, bytes(data), info['source_timestamp'], time.time_ns()))
        subs.append(node.create_subscription(message_class(ty), topic, cb, QoSProfile(depth=1000), raw=True))
    return subs


@pytest.mark.ros
def test_replay_reproduces_order_and_timing(ros_context, tmp_bag_dir: Path) -> None:
    """What a replay guarantees, checked exactly: every topic's messages arrive complete, bit for bit and
    in recorded order, none before it was published; the publications, ordered by the publisher's own
    source timestamps, are the bag's global log-time order, at the bag's spacing / rate. Not asserted:
    the order in which one subscriber's executor hands over messages of different topics (each topic is
    its own DDS reader; no executor promises an order across them)."""
    from rclpy.node import Node

    context, executor = ros_context
    bag = tmp_bag_dir / 'timed'
    n = 240
    recorded = _bag(bag, n, lambda k: 10 + 20 * (k % 2))  # 10 / 30 ms spacing, ~4.8 s of log
    kept = [(t, ts, d) for t, ts, d in recorded if t != REF]  # the filter drops reference
    node = Node('replay_listener', namespace='/ehss', context=context)
    executor.add_node(node)
    got: list = []
    _subscribe(node, [PS, VC, REF], got)
    rate = 2.0
    proc = start_executable('ehss_record', 'replay', [
        '--ros-args', '-p', f'bag:={bag}', '-p', f'rate:={rate}', '-p', f'topics:=[{PS},{VC}]',
        '-p', 'wait_for_subscribers:=1', '-p', 'wait_timeout:=20.0'], lifetime=90)
    try:
        assert spin_until(executor, lambda: len(got) >= len(kept) or proc.poll() is not None, 60)
        spin_until(executor, lambda: len(got) >= len(kept), 5)
        assert proc.wait(20) == 0, proc.output()
    finally:
        proc.stop()
    summary = json.loads([ln for ln in proc.output().splitlines() if ln.startswith('{"replay":')][-1])
    assert summary['replay']['published'] == {PS: n // 3, VC: n // 3}
    # DDS pads received payloads to 4 bytes: trimmed, they are the stored bytes
    sizer = CdrSizer()
    types = {PS: 'ehss_msgs/msg/PlantState', VC: 'ehss_msgs/msg/ValveCommand'}
    received = [(t, sizer.trim(types[t], d), src, arr) for t, d, src, arr in got]
    assert len(received) == len(kept) and not any(t == REF for t, *_ in received)
    for topic in types:  # per topic: complete, in order, bit for bit, none before its publication
        mine = [r for r in received if r[0] == topic]
        assert [d for _, d, _, _ in mine] == [d for t, _ts, d in kept if t == topic], topic
        assert all(arr >= src for _, _, src, arr in mine), topic
        assert [src for _, _, src, _ in mine] == sorted(src for _, _, src, _ in mine), topic
    # globally: the publisher's source timestamps order the publications as the bag's log times do
    by_source = sorted(received, key=lambda r: r[2])
    assert len({r[2] for r in received}) == len(received)  # one distinct stamp per publication
    assert [(t, d) for t, d, _, _ in by_source] == [(t, d) for t, _ts, d in kept]
    # ... at the bag's spacing / rate. Medians: robust to the multi-ms stalls of a loaded 2-vCPU machine,
    # yet a replay that ignored the rate (2x too slow) or the spacing (everything at once) misses by seconds
    src = np.array([r[2] for r in by_source], dtype=np.int64)
    log = np.array([ts for _t, ts, _d in kept], dtype=np.int64)
    offset_error = np.abs((src - src[0]) * 1e-9 - (log - log[0]) * 1e-9 / rate)
    assert np.median(offset_error) < 0.02, (np.median(offset_error), summary)
    span, want = (src[-1] - src[0]) * 1e-9, (log[-1] - log[0]) * 1e-9 / rate
    assert 0.9 * want < span < 1.2 * want, (span, want)
    # the receiver got them at that pace: its delay after publication is typically small
    delay = np.array([arr - s for _, _, s, arr in received]) * 1e-9
    assert np.median(delay) < 0.1, (np.median(delay), summary)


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
        assert spin_until(executor, lambda: sum(t == VC for t, *_ in got) >= 30, 60), proc.output()
        proc.send_signal(signal.SIGINT)
        assert proc.wait(20) == 0, proc.output()
    finally:
        proc.stop()
    summary = json.loads([ln for ln in proc.output().splitlines() if ln.startswith('{"replay":')][-1])
    assert summary['replay']['loops'] >= 2
    vc = [CdrSizer().trim('ehss_msgs/msg/ValveCommand', d) for t, d, *_ in got if t == VC]
    one_loop = [d for t, _ts, d in recorded if t == VC]
    assert vc[:len(one_loop)] == one_loop and vc[len(one_loop):2 * len(one_loop)] == one_loop
    clocks = [deserialize_message(d, Clock).clock for t, d, *_ in got if t == '/clock']
    ns = [c.sec * 1_000_000_000 + c.nanosec for c in clocks]
    assert len(ns) >= 20
    assert all(t_first <= v <= t_last for v in ns)
    assert ns[:10] == sorted(ns[:10])  # the first loop's clock runs forward


# ------------------------------------------------------------------------------ re-simulation


def _model_bag(path: Path, params, n: int, custom: dict | None, nan_from: int | None = None) -> None:
    """A bag of what a lockstep plant would publish: states from run_ticks, commands per step."""
    from ehss_msgs.msg import PlantState, ValveCommand
    from ehss_plant.model import run_ticks
    from ehss_plant.scenario import draw_streams

    rng = np.random.default_rng(3)
    U = np.clip(np.cumsum(rng.normal(0, 2e-4, n)), -0.01, 0.01)
    X = run_ticks(params.initial_state(), U, 0.0, params.pack(), draw_streams(params, n, params.seed).d_rand)
    if nan_from is not None:
        X[nan_from:, :3] = np.nan  # a plant that diverged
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
                         rated_current=0.008)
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
    # a recorded plant that diverged is compared up to its last finite state, and says where
    _model_bag(tmp_bag_dir / 'nan', params, 2000, custom, nan_from=1500)
    res = resimulate(tmp_bag_dir / 'nan')
    assert res.exact and res.steps == 1499 and res.nonfinite_from_step == 1500


@pytest.mark.ros
def test_demo_lockstep_runs_the_real_nodes_and_resimulates_exactly(tmp_bag_dir: Path) -> None:
    """The README's main job, short: `tools/ehss demo --lockstep` runs plant, controller and recorder
    as processes over DDS (here with a seeded random disturbance); its bag re-simulates exactly with
    the parameters the recorder snapshotted, and its score is eq. (5.1) computed from an independent
    read of the bag."""
    from rosbags.highlevel import AnyReader

    from ehss_record.resim import resimulate
    from rosutil import ROOT, start_python

    out = tmp_bag_dir / 'demo'
    proc = start_python([str(ROOT / 'tools' / 'ehss_cli' / 'main.py'), 'demo', '--lockstep',
                         '--duration', '0.3', '--out', str(out), '--plant-param', 'disturbance:=random',
                         '--plant-param', 'dist_freq:=100.0', '--plant-param', 'seed:=7'], lifetime=170)
    try:
        assert proc.wait(160) == 0, proc.output()
    finally:
        proc.stop()
    text = proc.output()
    assert 'objective (eq. 5.1)' in text and 'exact' in text and str(out / 'demo.png') in text, text
    summary = json.loads((out / 'summary.json').read_text())
    assert summary['score']['steps'] == 301
    assert (out / 'demo.png').stat().st_size > 10_000
    res = resimulate(out / 'bag')
    assert res.params_source == 'bag metadata' and res.steps == 300 and res.missing_commands == 0
    assert res.exact, res.table()
    x3, r, u = {}, {}, {}
    with AnyReader([out / 'bag']) as reader:
        for conn, _t, raw in reader.messages():
            m = reader.deserialize(raw, conn.msgtype)
            if conn.topic == '/ehss/plant_state':
                x3[m.step] = m.true_position
            elif conn.topic == '/ehss/reference':
                r[m.step] = m.r
            elif conn.topic == '/ehss/valve_command':
                u[m.step] = m.current
    held, last = {}, r[min(r)]
    for k in range(301):  # a lost reference message is held by the scorer (the reference is a step)
        last = held[k] = r.get(k, last)
    expected = sum((x3[k] - held[k]) ** 2 + u[k] ** 2 for k in range(10, 301, 10))
    assert summary['score']['objective'] == pytest.approx(expected, rel=1e-9)


@pytest.mark.ros
def test_demo_realtime_reports_loop_timing_and_resimulates_with_applied_commands(tmp_bag_dir: Path) -> None:
    """`tools/ehss demo` in realtime (1 s here): the summary carries the plant's loop figures, its score
    covers exactly the steps the controller answered (from an independent read of the bag: on a loaded
    2-vCPU machine a realtime controller may fall behind and stop answering before the plant's last
    step, which the demo reports rather than hides), and the bag re-simulates exactly when fed the
    currents the plant applied (what differs with the controller's commands is command timing only)."""
    from rosbags.highlevel import AnyReader

    from ehss_record.resim import resimulate
    from ehss_record.steps import last_episode
    from rosutil import ROOT, start_python

    out = tmp_bag_dir / 'rt'
    proc = start_python([str(ROOT / 'tools' / 'ehss_cli' / 'main.py'), 'demo', '--duration', '1.0',
                         '--out', str(out)], lifetime=170)
    try:
        assert proc.wait(160) == 0, proc.output()
    finally:
        proc.stop()
    text = proc.output()
    assert 'plant loop' in text and 'period error p50' in text and 'late commands' in text, text
    summary = json.loads((out / 'summary.json').read_text())
    assert summary['plant']['mode'] == 'realtime' and summary['plant']['ticks'] >= 1000
    steps: dict[str, list[int]] = {'/ehss/plant_state': [], '/ehss/valve_command': []}
    with AnyReader([out / 'bag']) as reader:
        conns = [c for c in reader.connections if c.topic in steps]
        for conn, _t, raw in reader.messages(connections=conns):
            steps[conn.topic].append(reader.deserialize(raw, conn.msgtype).step)
    ps, vc = (np.asarray(steps[t]) for t in ('/ehss/plant_state', '/ehss/valve_command'))
    ps, vc = ps[last_episode(ps):], vc[last_episode(vc):]  # after the demo's reset
    assert ps.max() >= 1000  # the plant ran the whole second
    answered = np.intersect1d(ps, vc)
    assert answered.size > 0
    assert summary['mode'] == 'realtime'
    # the score: from the first to the last answered step, at most the demo's 1 s (1001 steps at 1 kHz)
    first, last = int(answered.min()), int(answered.max())
    assert summary['score']['steps'] == min(last, first + 1000) - first + 1, (summary['score'], text)
    res = resimulate(out / 'bag', command_source='applied')
    assert res.exact and res.steps >= 1000, res.table()


def test_resim_command_line(tmp_bag_dir: Path, capsys) -> None:
    """`tools/ehss resim` exits 0 on an exact bag and 1 (with --require-exact) on a wrong model."""
    import sys

    from ehss_plant.model import PlantParams
    from ehss_record.resim import PLANT_PARAMS_KEY
    from rosutil import ROOT

    sys.path.insert(0, str(ROOT / 'tools'))
    from ehss_cli.main import main

    params = PlantParams(disturbance='constant', dist_amplitude=0.1)
    custom = {PLANT_PARAMS_KEY: json.dumps({k: (list(v) if isinstance(v, tuple) else v)
                                            for k, v in params.to_dict().items()})}
    _model_bag(tmp_bag_dir / 'a', params, 500, custom)
    assert main(['resim', str(tmp_bag_dir / 'a'), '--require-exact',
                 '--json', str(tmp_bag_dir / 'r.json')]) == 0
    assert json.loads((tmp_bag_dir / 'r.json').read_text())['exact'] is True
    assert main(['resim', str(tmp_bag_dir / 'a'), '--require-exact', '--param', 'mt=80.0']) == 1
    assert 'NOT exact' in capsys.readouterr().out


def test_record_info_and_recover_command_lines(tmp_bag_dir: Path, capsys) -> None:
    import sys

    from rosbags.highlevel import AnyReader

    from ehss_msgs.msg import ValveCommand
    from ehss_record.bag import read_metadata
    from rosutil import ROOT

    sys.path.insert(0, str(ROOT / 'tools'))
    from ehss_cli.main import main

    bag = tmp_bag_dir / 'i'
    n = 300
    with BagWriter(bag, {VC: ('ehss_msgs/msg/ValveCommand', None)}, chunk_size=1024) as w:
        for k in range(n):
            w.write(VC, ValveCommand(step=k, current=k * 1e-4), k * 1_000_000)
    assert main(['record', '--info', str(bag)]) == 0
    out = capsys.readouterr().out
    assert VC in out and 'ehss_msgs/msg/ValveCommand' in out and f'{n}  reliable/volatile' in out
    # cut the file in the middle of its chunks, as a SIGKILL leaves it; --recover finalises it
    f = bag / 'i_0.mcap'
    data = f.read_bytes()
    f.write_bytes(data[:len(data) * 6 // 10])
    assert main(['record', '--info', str(bag)]) == 3  # a damaged or cut bag: exit 3 and a warning
    err = capsys.readouterr().err
    assert 'truncated' in err and 'corrupt' not in err and f'{n} messages' not in err
    assert main(['record', '--recover', str(bag)]) == 0
    kept = read_metadata(bag)['message_count']
    assert n // 3 < kept < n
    with AnyReader([bag]) as reader:
        steps = [reader.deserialize(raw, c.msgtype).step for c, _t, raw in reader.messages()]
    assert steps == list(range(kept))

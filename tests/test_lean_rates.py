"""The lean 1 kHz loop (issue 25): decimated auxiliary topics by default, the command carrying what the
score needs, the recorder counting gaps on each topic's stride, and the per-thread breakdown from /proc."""

from __future__ import annotations

import json
import os
import threading
import time
from pathlib import Path

import numpy as np
import pytest

from ehss_lab import procstat
from ehss_record.recorder_node import TopicStats


def test_recorder_counts_gaps_on_the_topic_stride() -> None:
    every = TopicStats(type='ehss_msgs/msg/Reference')
    for k in (0, 1, 2, 4, 5):
        every.add_step(k)
    assert (every.stride, every.step_gaps, every.repeats) == (1, 1, 0)
    tenth = TopicStats(type='ehss_msgs/msg/Reference')
    for k in (0, 10, 20, 30, 50, 60):          # step 40 lost
        tenth.add_step(k)
    assert (tenth.stride, tenth.step_gaps) == (10, 1)
    late = TopicStats(type='ehss_msgs/msg/Reference')
    for k in (0, 20, 30, 40):                   # a loss in the first increment: found once the stride shows
        late.add_step(k)
    assert (late.stride, late.step_gaps) == (10, 1)
    reset = TopicStats(type='ehss_msgs/msg/Reference')
    for k in (0, 10, 20, 0, 10, 20):            # a reset restarts the steps: repeats, no gap
        reset.add_step(k)
    assert (reset.stride, reset.step_gaps, reset.repeats) == (10, 0, 1)


def test_procstat_counts_a_threads_cpu_and_its_wake_ups() -> None:
    """Real /proc counters of this process: a thread that sleeps N times shows >= N wake-ups, a thread
    that spins shows CPU; both are found by their names."""
    import ctypes
    libc = ctypes.CDLL(None)
    n_sleeps = 50
    stop = threading.Event()

    def named(name: str) -> None:
        libc.prctl(15, name.encode(), 0, 0, 0)   # PR_SET_NAME: the thread's comm, as Fast DDS names its own

    def sleeper() -> None:
        named('ehss-sleeper')
        for _ in range(n_sleeps):
            time.sleep(0.001)
        stop.wait()

    def spinner() -> None:
        named('ehss-spinner')
        x = 0
        t_end = time.thread_time() + 0.2
        while time.thread_time() < t_end:
            x += 1
        stop.wait()

    threads = [threading.Thread(target=sleeper), threading.Thread(target=spinner)]
    before = procstat.snapshot(os.getpid())
    t0 = time.monotonic()
    for t in threads:
        t.start()
    time.sleep(0.5)   # both have done their work and now wait on the event
    after = procstat.snapshot(os.getpid())
    wall = time.monotonic() - t0
    stop.set()
    for t in threads:
        t.join()
    b = procstat.breakdown(before, after, wall, ticks=n_sleeps)
    rows = b['threads']
    assert 'ehss-sleeper' in rows and 'ehss-spinner' in rows, rows
    assert rows['ehss-sleeper']['wakeups_per_tick'] >= 1.0          # >= 50 voluntary switches over 50 ticks
    assert rows['ehss-spinner']['cpu_us_per_tick'] * n_sleeps >= 0.1e6   # >= 0.1 s on the CPU
    assert b['total']['cpu_us_per_tick'] >= rows['ehss-spinner']['cpu_us_per_tick']
    text = procstat.table({'test': b})
    assert 'ehss-spinner' in text and '**total**' in text


@pytest.mark.ros
def test_default_rate_bag_resims_exactly_scores_as_the_model_and_plots(tmp_path: Path) -> None:
    """`tools/ehss demo --lockstep` with the default rates (reference, controller_state and joint_states
    every 10th step) on a sine reference, where a held reference would be wrong between two samples: an
    independent read of the bag (rosbags) finds the decimated topics on their stride and the command's
    own reference at every step; the objective computed from that read equals the demo's score and the
    in-process model's (lockstep_objective); `resim --require-exact` and `plot` accept the bag."""
    from rosbags.highlevel import AnyReader

    from ehss_controller.lockstep_reference import lockstep_objective
    from ehss_controller.objective import metrics
    from ehss_controller.reference import ReferenceSpec, evaluate
    from ehss_record.steps import last_episode
    from rosutil import ROOT, start_python

    out = tmp_path / 'demo'
    ref = 'sine:0.05,3'
    main = str(ROOT / 'tools' / 'ehss_cli' / 'main.py')
    proc = start_python([main, 'demo', '--lockstep', '--duration', '0.5', '--out', str(out),
                         '--controller', 'smc', '--reference', ref], lifetime=170)
    try:
        assert proc.wait(160) == 0, proc.output()
    finally:
        proc.stop()
    summary = json.loads((out / 'summary.json').read_text())
    rec = summary['recorder']
    assert rec['step_gaps'] == 0, rec
    strides = {t.rsplit('/', 1)[-1]: s.get('stride') for t, s in rec['topics'].items()}
    assert strides['plant_state'] == 1 and strides['valve_command'] == 1, strides
    assert strides['reference'] == 10 and strides['controller_state'] == 10, strides

    per: dict[str, dict[int, object]] = {t: {} for t in ('plant_state', 'valve_command', 'reference',
                                                         'controller_state', 'joint_states')}
    order: dict[str, list[int]] = {t: [] for t in per}
    with AnyReader([out / 'bag']) as reader:
        for conn, _t, raw in reader.messages():
            name = conn.topic.rsplit('/', 1)[-1]
            if name not in per:
                continue
            m = reader.deserialize(raw, conn.msgtype)
            if name == 'joint_states':
                order[name].append(len(order[name]))
                continue
            order[name].append(int(m.step))
            per[name][int(m.step)] = m
    for name in ('plant_state', 'valve_command', 'reference', 'controller_state'):
        s = np.asarray(order[name])
        order[name] = s[last_episode(s):].tolist()
    n = 500
    assert set(range(n + 1)) <= set(order['plant_state']) and set(range(n + 1)) <= set(order['valve_command'])
    assert order['reference'] == list(range(0, n + 1, 10)), order['reference']
    assert order['controller_state'] == list(range(0, n + 1, 10))
    assert 0 < len(order['joint_states']) < len(order['plant_state']) / 5
    # the command carries the reference of its step (the controller's spec, evaluated independently here)
    spec = ReferenceSpec.parse(ref)
    r_cmd = np.array([per['valve_command'][k].reference for k in range(n + 1)])
    t = np.arange(n + 1) * 1e-3
    assert np.allclose(r_cmd, evaluate(spec, t)[0], rtol=0, atol=1e-15)
    assert all(per['valve_command'][k].reference == per['reference'][k].r for k in range(0, n + 1, 10))
    assert all(per['valve_command'][k].saturated == per['controller_state'][k].saturated
               for k in range(0, n + 1, 10))
    # a held reference would differ from the true one between its samples: the score must not use it
    held = np.repeat(r_cmd[::10], 10)[:n + 1]
    assert np.max(np.abs(held - r_cmd)) > 1e-3
    x3 = np.array([per['plant_state'][k].true_position for k in range(n + 1)])
    u = np.array([per['valve_command'][k].current for k in range(n + 1)])
    independent = metrics(t, x3 - r_cmd, u, r=r_cmd)
    score = summary['score']
    assert score['steps'] == n + 1
    assert score['objective'] == pytest.approx(float(independent['objective']), rel=1e-12)
    assert score['rms_error'] == pytest.approx(float(independent['rms_error']), rel=1e-12)
    model = lockstep_objective('smc', {'disturbance': 'constant', 'dist_amplitude': 0.1}, {'reference': ref},
                               n * 1e-3)
    assert score['objective'] == pytest.approx(model, rel=1e-12)
    assert summary['lockstep_objective'] == pytest.approx(model, rel=1e-12)

    resim = start_python([main, 'resim', str(out / 'bag'), '--require-exact'], lifetime=120)
    try:
        assert resim.wait(110) == 0, resim.output()
    finally:
        resim.stop()
    png = tmp_path / 'plot.png'
    plot = start_python([main, 'plot', str(out / 'bag'), '-o', str(png)], lifetime=120)
    try:
        assert plot.wait(110) == 0, plot.output()
    finally:
        plot.stop()
    assert png.stat().st_size > 10_000
    row = json.loads(png.with_suffix('.json').read_text())[0]
    assert row['score']['objective'] == pytest.approx(model, rel=1e-12), row
    assert row['info']['references_from_commands'] == n + 1 - len(order['reference']), row['info']

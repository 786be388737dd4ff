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


def _demo(tmp_path: Path, name: str, args: list[str], lifetime: float = 200) -> tuple[Path, dict]:
    from rosutil import ROOT, start_python
    out = tmp_path / name
    proc = start_python([str(ROOT / 'tools' / 'ehss_cli' / 'main.py'), 'demo', '--out', str(out), *args],
                        lifetime=lifetime)
    try:
        assert proc.wait(lifetime - 10) == 0, proc.output()
    finally:
        proc.stop()
    return out, json.loads((out / 'summary.json').read_text())


def _bag_steps(bag: Path, dt_ns: int | None = None) -> dict[str, list[int]]:
    """Per topic of an independent read (rosbags) of the bag: the steps of its messages in order, for
    joint_states (no step field) the step of its header stamp (lockstep: stamp = k * dt)."""
    from rosbags.highlevel import AnyReader
    out: dict[str, list[int]] = {}
    with AnyReader([bag]) as reader:
        for conn, _t, raw in reader.messages():
            name = conn.topic.rsplit('/', 1)[-1]
            m = reader.deserialize(raw, conn.msgtype)
            if name == 'joint_states':
                if dt_ns:
                    ns = m.header.stamp.sec * 1_000_000_000 + m.header.stamp.nanosec
                    assert ns % dt_ns == 0, ns
                    out.setdefault(name, []).append(ns // dt_ns)
                else:
                    out.setdefault(name, []).append(-1)
            elif hasattr(m, 'step'):
                out.setdefault(name, []).append(int(m.step))
    return out


def _episode(steps: list[int]) -> list[int]:
    from ehss_record.steps import last_episode
    s = np.asarray(steps)
    return s[last_episode(s):].tolist()


@pytest.mark.ros
@pytest.mark.parametrize('ctrl_div,joint_div', [(3, 7), (1, 1)])
def test_demo_bag_holds_each_topic_at_its_divider_and_the_loop_topics_at_full_rate(
        tmp_path: Path, ctrl_div: int, joint_div: int) -> None:
    """Real plant, controller and recorder processes (`tools/ehss demo --lockstep`) with the dividers set
    from the command line: an independent read of the MCAP bag finds plant_state and valve_command at
    every step, reference and controller_state at the steps k % publish_divider == 0, joint_states at the
    steps k % joint_states_divider == 0 (1, 1: every topic every tick, the full-rate request), and the
    recorder's own figures (stride, no gaps) agree."""
    n = 300
    out, summary = _demo(tmp_path, f'div_{ctrl_div}_{joint_div}', [
        '--lockstep', '--duration', str(n * 1e-3), '--controller', 'smc',
        '--controller-param', f'publish_divider:={ctrl_div}',
        '--plant-param', f'joint_states_divider:={joint_div}'])
    got = _bag_steps(out / 'bag', dt_ns=1_000_000)
    for name in ('plant_state', 'valve_command', 'reference', 'controller_state'):
        got[name] = _episode(got[name])
    every = list(range(n + 1))
    assert set(every) <= set(got['plant_state']) and set(every) <= set(got['valve_command'])
    assert sorted(set(got['plant_state']) - set(every)) in ([], [n + 1]), got['plant_state'][-3:]
    assert got['reference'] == list(range(0, n + 1, ctrl_div)), got['reference'][:12]
    assert got['controller_state'] == list(range(0, n + 1, ctrl_div))
    js = [k for k in got['joint_states'] if 0 <= k <= n]
    assert js[-(n // joint_div + 1):] == list(range(0, n + 1, joint_div)), js[-12:]
    rec = summary['recorder']
    assert rec['step_gaps'] == 0, rec
    strides = {t.rsplit('/', 1)[-1]: s.get('stride') for t, s in rec['topics'].items()}
    assert strides['plant_state'] == 1 and strides['valve_command'] == 1, strides
    assert strides['reference'] == ctrl_div and strides['controller_state'] == ctrl_div, strides
    assert summary['score']['steps'] == n + 1


@pytest.mark.ros
def test_realtime_demo_bag_keeps_the_loop_at_full_rate_and_decimates_by_default(tmp_path: Path) -> None:
    """The default realtime demo (separate processes, the lab's Fast DDS profile, default dividers): the
    bag holds plant_state and valve_command at every tick the plant ran, reference / controller_state
    on the 10-step stride, joint_states at a tenth of the plant states, and the recorder saw no gap."""
    out, summary = _demo(tmp_path, 'rt', ['--duration', '2', '--controller', 'smc'])
    got = _bag_steps(out / 'bag')
    ps, cmd = _episode(got['plant_state']), _episode(got['valve_command'])
    assert len(ps) >= 2000 and ps == list(range(ps[0], ps[0] + len(ps))), (len(ps), ps[:3])
    # every command answers a recorded state (the state of the very last tick may end after the recorder)
    assert set(cmd) <= set(ps) | {ps[-1] + 1} and len(cmd) >= len(ps) - 20, (len(cmd), len(ps))
    ref = _episode(got['reference'])
    assert ref and all(k % 10 == 0 for k in ref) and np.all(np.diff(ref) == 10), ref[:5]
    assert abs(len(ref) - len(ps) / 10) <= 2, (len(ref), len(ps))
    assert abs(len(got['joint_states']) / len(got['plant_state']) - 0.1) < 0.01
    assert summary['recorder']['step_gaps'] == 0, summary['recorder']
    threads = summary['threads']
    assert {'plant', 'controller', 'recorder'} <= set(threads), threads.keys()
    for proc in ('plant', 'controller', 'recorder'):
        tot = threads[proc]['total']
        assert tot['cpu_us_per_tick'] > 0 and tot['wakeups_per_tick'] > 0, (proc, tot)


@pytest.mark.ros
def test_dividers_are_declared_with_descriptors_validated_and_settable_at_run_time(ros_context) -> None:
    """The controller process, driven by this test as a lockstep plant: publish_divider and the plant's
    joint_states_divider carry their range in the descriptor; 0, a negative and a double are refused
    with a reason (the old value kept: reference still every 10th step); 4 is accepted and reference and
    controller_state follow it from the next step on, while valve_command answers every step."""
    import rclpy
    from rcl_interfaces.srv import DescribeParameters, SetParameters
    from rclpy.parameter import Parameter
    from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy

    from ehss_msgs.msg import ControllerState, PlantState, Reference, ValveCommand
    from ehss_plant.plant_node import PlantNode
    from rosutil import call_service, param_msg, spin_until, start_executable, wait_for_match

    context, executor = ros_context
    proc = start_executable('ehss_controller', 'controller', ['--ros-args', '-p', 'use_sim_time:=true'],
                            lifetime=150.0)
    try:
        node = rclpy.create_node('test_divider_plant', namespace='/ehss', context=context)
        executor.add_node(node)
        qos = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=100, reliability=ReliabilityPolicy.RELIABLE)
        pub = node.create_publisher(PlantState, 'plant_state', qos)
        cmds: dict[int, ValveCommand] = {}
        refs: list[int] = []
        cstates: list[int] = []
        subs = [node.create_subscription(ValveCommand, 'valve_command',
                                         lambda m: cmds.__setitem__(m.step, m), qos),
                node.create_subscription(Reference, 'reference', lambda m: refs.append(m.step), qos),
                node.create_subscription(ControllerState, 'controller_state',
                                         lambda m: cstates.append(m.step), qos)]
        set_cli = node.create_client(SetParameters, 'ehss_controller/set_parameters')
        desc_cli = node.create_client(DescribeParameters, 'ehss_controller/describe_parameters')
        for e in (pub, *subs):
            assert wait_for_match(executor, e, 30.0), proc.output()

        def step(k: int) -> None:
            msg = PlantState(step=k, time=k * 1e-3, position=0.0)
            msg.header.stamp.sec, msg.header.stamp.nanosec = divmod(k * 1_000_000, 1_000_000_000)
            for _ in range(30):
                pub.publish(msg)
                if spin_until(executor, lambda: k in cmds, 2.0):
                    return
            raise AssertionError(f'no command for step {k}\n{proc.output()}')

        req = DescribeParameters.Request(names=['publish_divider'])
        d = call_service(executor, desc_cli, req).descriptors[0]
        assert d.integer_range and (d.integer_range[0].from_value, d.integer_range[0].to_value) == (1, 100000)
        assert 'reference' in d.description and 'controller_state' in d.description
        for k in range(0, 40):
            step(k)
        for bad in (0, -3, 2.5):
            res = call_service(executor, set_cli, SetParameters.Request(
                parameters=[param_msg('publish_divider', bad)])).results[0]
            assert not res.successful and res.reason, (bad, res)
        for k in range(40, 80):
            step(k)
        res = call_service(executor, set_cli, SetParameters.Request(
            parameters=[param_msg('publish_divider', 4)])).results[0]
        assert res.successful, res.reason
        for k in range(80, 121):
            step(k)
        assert spin_until(executor, lambda: 120 in refs and 120 in cstates, 5.0), (refs[-3:], cstates[-3:])
        assert sorted(cmds) == list(range(121))
        expect = list(range(0, 80, 10)) + list(range(80, 121, 4))
        assert refs == expect and cstates == expect, (refs, cstates)
        # the command carries r (0.2 m step) and the saturated flag at every step, decimated or not
        from ehss_controller.reference import ReferenceSpec, evaluate
        r = evaluate(ReferenceSpec.parse('step:0.2'), np.arange(121) * 1e-3)[0]   # the default reference
        assert [cmds[k].reference for k in range(121)] == pytest.approx(list(r), abs=1e-15)
        assert all(isinstance(cmds[k].saturated, bool) for k in range(121))
    finally:
        rc = proc.stop()
    assert rc in (0, -2, 130), proc.output()

    plant = PlantNode(context=context, parameter_overrides=[Parameter('mode', value='lockstep')])
    try:
        d = plant.describe_parameter('joint_states_divider')
        assert d.integer_range and d.integer_range[0].from_value == 1
        for bad in (0, -1):
            r = plant.set_parameters([Parameter('joint_states_divider', value=bad)])[0]
            assert not r.successful and r.reason
        assert plant.get_parameter('joint_states_divider').value == 10
        assert plant.set_parameters([Parameter('joint_states_divider', value=1)])[0].successful
        assert plant.joint_states_due(7) and plant.joint_states_due(8)
        assert plant.set_parameters([Parameter('joint_states_divider', value=5)])[0].successful
        assert plant.joint_states_due(10) and not plant.joint_states_due(12)
    finally:
        plant.destroy_node()


def _shm_segments(pid: int) -> dict[str, int]:
    """Fast DDS shared-memory segments a process maps (``/proc/PID/maps``): name -> mapped bytes (the
    participant segments, not the per-port queues)."""
    seg: dict[str, int] = {}
    for line in Path(f'/proc/{pid}/maps').read_text().splitlines():
        name = line.split()[-1]
        if '/dev/shm/fastdds_' in name and '_port' not in name:
            a, b = (int(x, 16) for x in line.split()[0].split('-'))
            seg[name] = seg.get(name, 0) + b - a
    return seg


@pytest.mark.ros
@pytest.mark.parametrize('choice', ['default', 'none'])
def test_lab_processes_run_on_the_shipped_fast_dds_profile(choice: str) -> None:
    """A node started the lab's way (ehss_lab.runtime) reads the shipped profile: Fast DDS maps its
    shared-memory segment at the profile's segment_size (2 MiB, 4 x the default); with
    EHSS_FASTDDS_PROFILE=none it gets Fast DDS's default (512 KiB) and no profile variable."""
    from ehss_lab import runtime
    from rosutil import start_executable
    proc = start_executable('ehss_controller', 'controller', env={'EHSS_FASTDDS_PROFILE': choice},
                            lifetime=60)
    try:
        deadline = time.monotonic() + 30
        seg: dict[str, int] = {}
        while time.monotonic() < deadline and not seg:
            time.sleep(0.5)
            seg = _shm_segments(proc.pid)
        env = dict(kv.split('=', 1) for kv in Path(f'/proc/{proc.pid}/environ').read_text().split('\0')
                   if '=' in kv)
    finally:
        proc.stop()
    assert seg, proc.output()
    if choice == 'default':
        assert env[runtime.FASTDDS_PROFILE_VAR] == str(runtime.default_fastdds_profile())
        assert max(seg.values()) >= 2 * 1024 * 1024, seg
    else:
        assert runtime.FASTDDS_PROFILE_VAR not in env
        assert max(seg.values()) < 1024 * 1024, seg


def test_bench_realtime_compares_every_configuration_with_the_old_loop_of_the_same_run() -> None:
    """benchmarks/bench_realtime.py: the built-in `old` configuration is the loop before issue 25 (full
    rates, reliable subscriptions, no profile), a NAME=FLAGS spec cannot shadow a built-in name, and the
    comparison takes medians of each configuration's own runs against the baseline's."""
    import importlib.util

    from rosutil import ROOT
    spec = importlib.util.spec_from_file_location('bench_realtime', ROOT / 'benchmarks' / 'bench_realtime.py')
    br = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(br)
    name, flags = br._config_flags('old')
    assert name == 'old' and flags[0] == 'EHSS_FASTDDS_PROFILE=none'
    for want in ('joint_states_divider:=1', 'publish_divider:=1', 'qos_subscription_reliability:=reliable',
                 'reliability:=match'):
        assert want in flags, want
    assert br._config_flags('x=--rt') == ('x', ['--rt'])
    with pytest.raises(SystemExit):
        br._config_flags('old=--rt')

    def row(cfg: str, on: float, cpu: float, wakes: float) -> dict:
        return {'config': cfg, 'on_time_fraction': on, 'late': 1, 'missing': 0,
                'messages_per_tick': {'total': 2.3 if cfg == 'default' else 5.0},
                'cpu_percent': {'plant': cpu}, 'threads': {'plant': {'total': {
                    'cpu_us_per_tick': cpu * 10, 'wakeups_per_tick': wakes}}}}
    rows = [row('default', 0.999, 12.0, 1.0), row('old', 0.99, 30.0, 4.0),
            row('default', 0.998, 14.0, 1.2), row('old', 0.98, 26.0, 4.4), row('default', 0.5, 99, 9)]
    rows[-1]['error'] = 'failed'     # a failed run is left out
    figs = {f['figure']: f for f in br.versus_baseline(rows, 'default', 'old')}
    on = figs['default: on-time fraction']
    assert on['value'] == pytest.approx(0.9985) and on['baseline_value'] == pytest.approx(0.985)
    cpu = figs['default: plant CPU']
    assert cpu['value'] == 13.0 and cpu['baseline_value'] == 28.0 and cpu['pass'] is True
    w = figs['default: plant wakeups per tick']
    assert w['ratio'] == pytest.approx(1.1 / 4.2)
    assert figs['default: messages per tick (recorder)']['ratio'] == pytest.approx(2.3 / 5.0)

"""Bad input, with real nodes over DDS: each case gets a clear error, nothing crashes, no state changes.

Cases the owners' node tests already cover are not repeated here (docs/reliability.md lists them all
with where they are tested). Here: wrong-typed, unknown and out-of-range parameters on every node (run
time and start-up), stale/future/duplicate lockstep commands, set_state while driven, non-finite
measurements reaching the controller, malformed RunEpisode/Tune requests, tune/run_episode while a tune
runs, and unreadable, truncated and wrong-profile bags given to the ehss_record library, `tools/ehss
resim|plot|record --info` and the replay executable (`tools/ehss replay` runs it).
"""
from __future__ import annotations

import json
import math
import os
import shutil
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from rosutil import (
    MODULE_LIFETIME,
    ROOT,
    call_service,
    param_msg,
    spin_until,
    start_executable,
    wait_for_match,
)

NS = '/ehss'
PS, VC, REF = f'{NS}/plant_state', f'{NS}/valve_command', f'{NS}/reference'


# ------------------------------------------------------------------------------------------ the rig
@pytest.fixture(scope='module')
def rig(tmp_path_factory):
    bag = tmp_path_factory.mktemp('rel_input') / 'rec'
    procs = {
        'plant': start_executable('ehss_plant', 'plant', ['--ros-args', '-p', 'mode:=lockstep', '-p',
                                                          'paused:=true'], lifetime=MODULE_LIFETIME),
        'controller': start_executable('ehss_controller', 'controller', lifetime=MODULE_LIFETIME),
        'tuner': start_executable('ehss_tuner', 'tuner', ['--ros-args', '-p', 'progress:=false'],
                                  lifetime=MODULE_LIFETIME),
        'recorder': start_executable('ehss_record', 'recorder', ['--ros-args', '-p', f'output:={bag}'],
                                     lifetime=MODULE_LIFETIME),
    }
    yield procs
    for p in procs.values():
        p.stop()


def _params(executor, node, target: str, names: list[str]) -> list:
    from rcl_interfaces.srv import GetParameters
    from rclpy.parameter import parameter_value_to_python
    cli = node.create_client(GetParameters, f'{NS}/{target}/get_parameters')
    res = call_service(executor, cli, GetParameters.Request(names=names), timeout=30)
    return [parameter_value_to_python(v) for v in res.values]


def test_parameters_wrong_type_unknown_and_out_of_range_on_every_node(rig, ros_context) -> None:
    """Run-time set_parameters on plant, controller, tuner and recorder: refused with a reason, old
    value kept (14 cases)."""
    from rcl_interfaces.srv import SetParameters
    from rclpy.node import Node
    context, executor = ros_context
    node = Node('test_rel_params', context=context)
    executor.add_node(node)
    cases = {
        'ehss_plant': [('B', 'abc'), ('no_such_parameter', 1.0), ('command_limit', -1.0), ('mode', 3)],
        'ehss_controller': [('backstepping.lambda', 'abc'), ('no_such_parameter', 1.0),
                            ('current_limit', 99.0), ('controller', 5)],
        'ehss_tuner': [('gamma1', 'abc'), ('no_such_parameter', 1.0), ('episode_timeout', -1.0),
                       ('model_parallel', 'gpu')],
        'ehss_recorder': [('chunk_size', 'abc'), ('no_such_parameter', 1.0)],
    }
    for target, items in cases.items():
        known = [n for n, _ in items if n != 'no_such_parameter']
        before = _params(executor, node, target, known)
        cli = node.create_client(SetParameters, f'{NS}/{target}/set_parameters')
        for name, value in items:
            res = call_service(executor, cli, SetParameters.Request(parameters=[param_msg(name, value)]),
                               timeout=30).results[0]
            assert not res.successful and res.reason, (target, name, value)
            if name == 'no_such_parameter':
                assert 'not declared' in res.reason or 'undeclared' in res.reason.lower(), res.reason
        assert _params(executor, node, target, known) == before, target
    for p in rig.values():
        assert p.poll() is None, p.output()[-2000:]  # nothing crashed


def test_bad_startup_parameters_refuse_to_start_with_a_reason(tmp_path: Path) -> None:
    """Wrong-typed / invalid start-up parameters: the node exits non-zero naming the parameter (7 cases,
    started together). Every node exits 2 with a one-line reason, no traceback."""
    cases = [('ehss_plant', 'plant', 'B:=abc', "parameter 'B'"),
             ('ehss_controller', 'controller', 'backstepping.lambda:=abc', "parameter 'backstepping.lambda'"),
             ('ehss_controller', 'controller', 'controller:=lqr', "unknown controller 'lqr'"),
             ('ehss_tuner', 'tuner', 'gamma1:=abc', "parameter 'gamma1'"),
             ('ehss_tuner', 'tuner', 'episode_timeout:=-1.0', 'episode_timeout out of range'),
             ('ehss_record', 'recorder', 'chunk_size:=abc', "parameter 'chunk_size'"),
             ('ehss_record', 'recorder', 'compression:=bogus', "unknown compression 'bogus'"),
             ]
    procs = [(start_executable(pkg, exe, ['--ros-args', '-p', arg], lifetime=90), pkg, arg, why)
             for pkg, exe, arg, why in cases]
    for proc, pkg, arg, why in procs:
        rc = proc.wait(80)
        proc.stop()
        out = proc.output()
        assert rc == 2 and why in out and 'Traceback' not in out, (pkg, arg, rc, out[-1500:])


# --------------------------------------------------------------------- lockstep plant: stale commands
def test_lockstep_stale_future_and_duplicate_commands_are_not_integrated(ros_context) -> None:
    """A private lockstep plant in /rel2 waiting for step k: commands for k-1, k+5, 2^63 and a second
    answer for an integrated step are counted as stale and change nothing; set_state while the
    exchange waits is refused; the right answer then advances exactly one step."""
    from rclpy.node import Node
    from rclpy.qos import QoSProfile

    from ehss_msgs.msg import PlantState, ValveCommand
    from ehss_msgs.srv import GetPlantState, SetPlantState
    context, executor = ros_context
    plant = start_executable('ehss_plant', 'plant', ['--ros-args', '-r', '__ns:=/rel2', '-p',
                                                     'mode:=lockstep', '-p', 'lockstep_timeout:=60.0'],
                             lifetime=120)
    try:
        node = Node('test_rel_stale', namespace='/rel2', context=context)
        executor.add_node(node)
        states: list[PlantState] = []
        node.create_subscription(PlantState, 'plant_state', states.append, QoSProfile(depth=100))
        pub = node.create_publisher(ValveCommand, 'valve_command', QoSProfile(depth=10))
        get = node.create_client(GetPlantState, 'ehss_plant/get_state')
        setc = node.create_client(SetPlantState, 'ehss_plant/set_state')
        assert wait_for_match(executor, pub, 30)
        assert spin_until(executor, lambda: any(s.step == 0 for s in states), 30), plant.output()
        # answer 0..2 properly
        for k in range(3):
            pub.publish(ValveCommand(step=k, current=2e-3))
            assert spin_until(executor, lambda k=k: any(s.step == k + 1 for s in states), 20)
        k = 3
        g0 = call_service(executor, get, GetPlantState.Request())
        assert g0.waiting_for_command and g0.state.step == k
        for step in (k - 1, k + 5, 2**63, 0):
            pub.publish(ValveCommand(step=step, current=5e-3))
        spin_until(executor, lambda: False, 1.0)
        g1 = call_service(executor, get, GetPlantState.Request())
        assert g1.waiting_for_command and g1.state.step == k
        assert g1.state.true_position == g0.state.true_position and g1.state.current_commanded == 2e-3
        assert max(s.step for s in states) == k
        r = call_service(executor, setc, SetPlantState.Request(position=0.1, velocity=0.0, load_pressure=0.0))
        assert r.result.result == 3 and 'paused' in r.result.error_message  # INCORRECT_STATE
        pub.publish(ValveCommand(step=k, current=2e-3))
        assert spin_until(executor, lambda: any(s.step == k + 1 for s in states), 20)
        spin_until(executor, lambda: False, 0.3)
        assert max(s.step for s in states) == k + 1  # exactly one step, not five
    finally:
        plant.stop()
    summary = [ln for ln in plant.output().splitlines() if 'ehss_plant summary' in ln]
    s = json.loads(summary[-1].split('summary: ', 1)[1])
    assert s['stale_commands'] >= 4 and s['bad_commands'] == 0


def test_controller_holds_on_non_finite_measurements(ros_context) -> None:
    """plant_state with NaN/inf/1e300 fields reaches the controller (e.g. a bad bag replayed): each is
    answered with the last output, the law does not advance, its adaptive state stays finite."""
    from rclpy.node import Node
    from rclpy.qos import QoSProfile

    from ehss_msgs.msg import ControllerState, PlantState, ValveCommand
    context, executor = ros_context
    ctl = start_executable('ehss_controller', 'controller', ['--ros-args', '-r', '__ns:=/rel3',
                                                             '-p', 'publish_divider:=1'], lifetime=90)
    try:
        node = Node('test_rel_nan', namespace='/rel3', context=context)
        executor.add_node(node)
        cmds: dict[int, float] = {}
        est: dict[int, list] = {}
        pub = node.create_publisher(PlantState, 'plant_state', QoSProfile(depth=10))
        sub_cmd = node.create_subscription(ValveCommand, 'valve_command',
                                           lambda m: cmds.__setitem__(m.step, m.current),
                                           QoSProfile(depth=100))
        sub_est = node.create_subscription(ControllerState, 'controller_state',
                                           lambda m: est.__setitem__(m.step, list(m.estimates)),
                                           QoSProfile(depth=100))
        # all three matched before the first state (a controller_state sent before its reader matched is
        # gone: seen once for step 0 on a fresh clone)
        assert wait_for_match(executor, pub, 30)
        assert wait_for_match(executor, sub_cmd, 30) and wait_for_match(executor, sub_est, 30)
        bad = {3: dict(position=math.nan), 4: dict(velocity=math.inf), 5: dict(position=1e300),
               6: dict(load_pressure=-math.inf), 7: dict(position=1e200, velocity=-1e200)}
        for k in range(12):
            f = dict(position=0.01 * k / 12, velocity=0.0, load_pressure=1e5)
            f.update(bad.get(k, {}))
            pub.publish(PlantState(step=k, time=k * 1e-3, **f))
            # the first state may cross before the controller's reader matched (loaded VM): send it again;
            # a republished state is answered with the same command, the law not advanced
            for _ in range(10 if k == 0 else 0):
                if spin_until(executor, lambda: 0 in cmds, 2.0):
                    break
                pub.publish(PlantState(step=0, time=0.0, **f))
            assert spin_until(executor, lambda k=k: k in cmds, 20), (k, ctl.output())
        spin_until(executor, lambda: 11 in est, 10)
    finally:
        ctl.stop()
    assert sorted(cmds) == list(range(12)) and all(math.isfinite(u) for u in cmds.values())
    for k in bad:
        assert cmds[k] == cmds[2]  # held: the last output before the bad run
    assert all(np.isfinite(v).all() for v in est.values()) and set(est) == set(range(12)) - set(bad)
    assert ctl.output().count('holding u') == 5


# ------------------------------------------------------------------------------ tuner requests
def test_malformed_run_episode_and_tune_requests(rig, ros_context, tmp_path: Path) -> None:
    """Requests the owners' tuner test does not try (13 cases): refused with a reason, nothing written."""
    from rclpy.action import ActionClient
    from rclpy.node import Node

    from ehss_msgs.action import Tune
    from ehss_msgs.srv import RunEpisode
    context, executor = ros_context
    node = Node('test_rel_requests', context=context)
    executor.add_node(node)
    run = node.create_client(RunEpisode, f'{NS}/ehss_tuner/run_episode')
    action = ActionClient(node, Tune, f'{NS}/ehss_tuner/tune')
    before = _params(executor, node, 'ehss_controller', ['backstepping.lambda', 'controller', 'reference'])
    exists = tmp_path / 'exists'
    exists.mkdir()
    base = dict(controller='backstepping', gain_names=['lambda'], gain_values=[12.0], duration=0.2,
                evaluator='hil')
    bad_runs = [
        (dict(gain_names=['lambda', 'gamma1'], gain_values=[12.0]), '2 gain names but 1 values'),
        (dict(gain_values=[math.nan]), 'lambda'),
        (dict(duration=math.inf), 'duration'),
        (dict(duration=math.nan), 'duration'),
        (dict(gain_names=['lambda', 'lambda'], gain_values=[12.0, 12.0]), 'duplicate'),
        (dict(reference='zigzag'), 'reference'),
        (dict(record_path=str(exists)), 'exists'),
    ]
    for change, why in bad_runs:
        r = call_service(executor, run, RunEpisode.Request(**{**base, **change}), timeout=60)
        assert r.result.result != 1 and why in r.result.error_message, (change, r.result.error_message)
        assert math.isnan(r.objective)
    out = tmp_path / 'tune_out'
    goal = dict(controller='backstepping', gain_names=['lambda'], lower=[9.0], upper=[16.0], duration=0.2,
                colony_size=4, max_cycles=2, seed=0, evaluator='model', output_dir=str(out))
    bad_goals = [
        (dict(colony_size=2), 'colony_size'),
        (dict(log_scale=[True, False]), 'log_scale'),
        (dict(variant='pso'), 'variant'),
        (dict(lower=[math.nan]), 'bounds must be finite'),
        (dict(gain_names=[], lower=[], upper=[]), 'no gains'),
        (dict(upper=[1e12]), 'bounds of lambda'),
    ]
    assert action.wait_for_server(timeout_sec=30)
    for change, why in bad_goals:
        fut = action.send_goal_async(Tune.Goal(**{**goal, **change}))
        assert spin_until(executor, fut.done, 30)
        rf = fut.result().get_result_async()
        assert spin_until(executor, rf.done, 60)
        res = rf.result().result
        assert rf.result().status == 6 and why in res.result.error_message, (change, res.result.error_message)
    assert not out.exists() and list(exists.iterdir()) == []
    assert _params(executor, node, 'ehss_controller', ['backstepping.lambda', 'controller', 'reference']) \
        == before


def test_tune_and_run_episode_while_tuning_are_refused(rig, ros_context, tmp_path: Path) -> None:
    from rclpy.action import ActionClient
    from rclpy.node import Node

    from ehss_msgs.action import Tune
    from ehss_msgs.srv import RunEpisode
    context, executor = ros_context
    node = Node('test_rel_busy', context=context)
    executor.add_node(node)
    run = node.create_client(RunEpisode, f'{NS}/ehss_tuner/run_episode')
    action = ActionClient(node, Tune, f'{NS}/ehss_tuner/tune')
    assert action.wait_for_server(timeout_sec=30)
    long = Tune.Goal(controller='pid', gain_names=['Kp'], lower=[0.001], upper=[0.1], duration=1.0,
                     colony_size=4, max_cycles=100000, seed=0, evaluator='model',
                     output_dir=str(tmp_path / 'a'))
    feedback = []
    fut = action.send_goal_async(long, feedback_callback=lambda m: feedback.append(m.feedback))
    assert spin_until(executor, fut.done, 30) and fut.result().accepted
    assert spin_until(executor, lambda: len(feedback) >= 1, 120)  # it is running
    second = action.send_goal_async(Tune.Goal(**{**{k: getattr(long, k) for k in
                                                   long.get_fields_and_field_types()},
                                                'output_dir': str(tmp_path / 'b')}))
    assert spin_until(executor, second.done, 30)
    rf2 = second.result().get_result_async()
    assert spin_until(executor, rf2.done, 60)
    assert rf2.result().status == 6 and rf2.result().result.result.result == 3  # ABORTED, INCORRECT_STATE
    assert 'busy' in rf2.result().result.result.error_message
    r = call_service(executor, run, RunEpisode.Request(controller='pid', duration=0.2, evaluator='model'),
                     timeout=60)
    assert r.result.result == 3 and 'busy' in r.result.error_message
    cf = fut.result().cancel_goal_async()
    assert spin_until(executor, cf.done, 30)
    rf = fut.result().get_result_async()
    assert spin_until(executor, rf.done, 120)
    assert rf.result().status == 5  # CANCELED, and the tuner is free again:
    r = call_service(executor, run, RunEpisode.Request(controller='pid', duration=0.2, evaluator='model'),
                     timeout=60)
    assert r.result.result == 1 and math.isfinite(r.objective)
    assert not (tmp_path / 'b').exists()


# ----------------------------------------------------------------------------------------- bad bags
def _good_bag(path: Path, n: int = 3000) -> None:
    from ehss_msgs.msg import PlantState, Reference, ValveCommand
    from ehss_plant.model import PlantParams, run_ticks
    from ehss_plant.scenario import draw_streams
    from ehss_record.bag import BagWriter
    from ehss_record.resim import PLANT_PARAMS_KEY
    params = PlantParams()
    custom = {PLANT_PARAMS_KEY: json.dumps({k: (list(v) if isinstance(v, tuple) else v)
                                            for k, v in params.to_dict().items()})}
    U = np.full(n, 1e-3)
    X = run_ticks(params.initial_state(), U, 0.0, params.pack(), draw_streams(params, n, params.seed).d_rand)
    topics = {PS: ('ehss_msgs/msg/PlantState', None), VC: ('ehss_msgs/msg/ValveCommand', None),
              REF: ('ehss_msgs/msg/Reference', None)}
    with BagWriter(path, topics, chunk_size=4096, custom_data=custom) as bag:
        for k in range(n + 1):
            t = k * 1_000_000
            s = PlantState(step=k, time=k * 1e-3, true_position=X[k, 2], position=X[k, 2],
                           true_velocity=X[k, 1], velocity=X[k, 1], true_load_pressure=X[k, 0],
                           load_pressure=X[k, 0], current=X[k, 3])
            s.header.stamp.sec, s.header.stamp.nanosec = t // 10**9, t % 10**9
            bag.write(PS, s, t)
            if k < n:
                bag.write(VC, ValveCommand(step=k, current=U[k]), t + 1)
                bag.write(REF, Reference(step=k, r=0.2, profile='step'), t + 2)


@pytest.fixture(scope='module')
def bags(tmp_path_factory) -> dict[str, Path]:
    from mcap.writer import Writer
    from std_msgs.msg import String

    from ehss_record.bag import BagWriter
    root = tmp_path_factory.mktemp('badbags')
    _good_bag(root / 'good')
    data = next((root / 'good').glob('*.mcap')).read_bytes()
    shutil.copytree(root / 'good', root / 'truncated')
    next((root / 'truncated').glob('*.mcap')).write_bytes(data[:len(data) // 2])
    for name, content in (('magic_only', data[:10]), ('empty_file', b''),
                          ('garbage', np.random.default_rng(0).bytes(5000))):
        (root / name).mkdir()
        (root / name / 'x.mcap').write_bytes(content)
    (root / 'no_mcap').mkdir()
    shutil.copytree(root / 'good', root / 'bad_metadata')
    (root / 'bad_metadata' / 'metadata.yaml').write_text(':::: [ not yaml')
    (root / 'wrong_profile').mkdir()  # MCAP, but profile ros1 and JSON channels on the lab's topics
    with open(root / 'wrong_profile' / 'x.mcap', 'wb') as fh:
        w = Writer(fh)
        w.start(profile='ros1', library='test')
        sid = w.register_schema(name='ehss_msgs/PlantState', encoding='jsonschema', data=b'{}')
        chans = [w.register_channel(topic=t, message_encoding='json', schema_id=sid) for t in (PS, VC)]
        for k in range(100):
            for c in chans:
                w.add_message(channel_id=c, log_time=k * 10**6, publish_time=k * 10**6,
                              data=json.dumps({'step': k}).encode())
        w.finish()
    with BagWriter(root / 'other_topics', {'/chatter': ('std_msgs/msg/String', None)}) as b:
        for k in range(10):
            b.write('/chatter', String(data=f'hi {k}'), k * 1000)
    return {p.name: p for p in root.iterdir()} | {'missing': root / 'missing'}


#: case -> (messages the reader yields or None for a BagError, truncated flag, tools/ehss resim and plot
#: succeed? (3: they do on what could be read, warn and exit 3), replay executable exit code)
EXPECTED = {
    'good': (9001, False, True, 0),
    'truncated': ('partial', True, 3, 3),  # replayed / re-simulated as far as read, said, exit 3
    'magic_only': (0, True, False, 2),
    'empty_file': (None, None, False, 2),  # "the file is empty (0 bytes)"
    'garbage': (None, None, False, 2),  # not MCAP (bad magic): said so, not read as an empty bag
    'no_mcap': (None, None, False, 2),
    'bad_metadata': (9001, False, True, 0),  # the MCAP file is read on its own; a note says why
    'wrong_profile': (None, None, False, 2),
    'other_topics': (10, False, False, 0),
    'missing': (None, None, False, 2),
}


def test_bad_bags_library(bags: dict[str, Path]) -> None:
    """BagReader, load_traces and resimulate on every bag case: data or a BagError, never a crash."""
    from ehss_record.bag import BagError, BagReader
    from ehss_record.resim import resimulate
    from ehss_record.traces import load_traces
    good_n = None
    for case, (n, truncated, usable, _) in EXPECTED.items():
        path = bags[case]
        if n is None:
            with pytest.raises(BagError, match='not an MCAP file' if case == 'garbage' else None):
                list(BagReader(path).messages())
        else:
            r = BagReader(path)
            got = sum(1 for _ in r.messages())
            assert r.truncated is truncated, case
            if n == 'partial':
                assert 0 < got < good_n, (case, got)
            else:
                assert got == n, (case, got)
            good_n = good_n or got
        if usable:
            tr = load_traces(path)
            res = resimulate(path)
            assert res.exact and res.steps > 0 and tr.t.size > 0, case
        else:
            for fn in (load_traces, resimulate):
                with pytest.raises(BagError):
                    fn(path)


def test_bad_bags_command_lines(bags: dict[str, Path], tmp_path: Path, capsys) -> None:
    """`tools/ehss resim`, `plot` and `record --info` on every bag case: exit 0 with output, or 1 with a
    one-line reason (no traceback)."""
    sys.path.insert(0, str(ROOT / 'tools'))
    from ehss_cli.main import main
    for case, (_n, _t, usable, _) in EXPECTED.items():
        path = str(bags[case])
        for argv in (['resim', path], ['plot', path, '-o', str(tmp_path / f'{case}.png')]):
            rc = main(argv)
            cap = capsys.readouterr()
            if usable:
                assert rc == (3 if usable == 3 else 0), (case, argv[0], cap.err)
                assert usable != 3 or 'WARNING' in cap.err, (case, argv[0], cap.err)
            else:
                assert rc == 1 and cap.err.startswith(f'tools/ehss {argv[0]}: '), (case, argv[0], cap.err)
                assert 'Traceback' not in cap.err
        assert (tmp_path / 'good.png').exists() or case != 'good'
        rc = main(['record', '--info', path])
        cap = capsys.readouterr()
        assert rc in (0, 1, 3) and 'Traceback' not in cap.err, (case, rc)
        if case == 'truncated':
            assert rc == 3 and 'truncated' in cap.err


@pytest.mark.ros
def test_bad_bags_replay_executable(bags: dict[str, Path]) -> None:
    """The replay node (what `tools/ehss replay` runs) on every case, all started together: a bag it
    cannot read exits 2 with one line `ehss_replay: <reason>` (no summary); a readable one is replayed and
    exits 0 (3 when damaged, with `bag_warning` in its JSON lines)."""
    procs = {case: start_executable('ehss_record', 'replay', ['--ros-args', '-p', f'bag:={bags[case]}',
                                                              '-p', 'rate:=100.0'], lifetime=120)
             for case in EXPECTED}
    t_end = time.monotonic() + 100
    for case, proc in procs.items():
        rc = proc.wait(max(1.0, t_end - time.monotonic()))
        proc.stop()
        out = proc.output()
        assert rc == EXPECTED[case][3], (case, rc, out[-1500:])
        lines = [json.loads(ln)['replay'] for ln in out.splitlines() if ln.startswith('{"replay":')]
        assert 'Traceback' not in out, (case, out[-1500:])
        if rc == 2:
            reasons = [ln for ln in out.splitlines() if ln.startswith('ehss_replay: ')]
            assert len(reasons) == 1 and not lines, (case, out[-1500:])
        else:
            assert lines and sum(lines[-1]['published'].values()) > 0, (case, out[-1500:])
    assert os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] == 'LOCALHOST'

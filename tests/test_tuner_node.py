"""Tuner node end to end over ROS: plant (lockstep) + controller + tuner as installed executables."""

from __future__ import annotations

import math
import os
from pathlib import Path

import numpy as np
import pytest

from rosutil import MODULE_LIFETIME, call_service, spin_until, start_executable

pytestmark = pytest.mark.ros

NS = '/ehss'


@pytest.fixture(scope='module')
def rig():
    """Plant in lockstep with the paper's d = 0.1 m/s, controller, tuner: started once for this module."""
    procs = [
        start_executable('ehss_plant', 'plant', ['--ros-args', '-p', 'mode:=lockstep', '-p',
                                                 'disturbance:=constant', '-p', 'dist_amplitude:=0.1'],
                         lifetime=MODULE_LIFETIME),
        start_executable('ehss_controller', 'controller', lifetime=MODULE_LIFETIME),
        start_executable('ehss_tuner', 'tuner', ['--ros-args', '-p', 'progress:=false'],
                         lifetime=MODULE_LIFETIME),
    ]
    yield procs
    for p in procs:
        p.stop()


def _clients(node):
    from rcl_interfaces.srv import GetParameters
    from rclpy.action import ActionClient

    from ehss_msgs.action import Tune
    from ehss_msgs.srv import RunEpisode
    return (node.create_client(RunEpisode, f'{NS}/ehss_tuner/run_episode'),
            ActionClient(node, Tune, f'{NS}/ehss_tuner/tune'),
            node.create_client(GetParameters, f'{NS}/ehss_controller/get_parameters'))


def _controller_params(executor, client, names, ns=NS):
    from rcl_interfaces.srv import GetParameters
    from rclpy.parameter import parameter_value_to_python
    res = call_service(executor, client, GetParameters.Request(names=names), timeout=20)
    return [parameter_value_to_python(v) for v in res.values]


def _episode(executor, client, **kw):
    from ehss_msgs.srv import RunEpisode
    return call_service(executor, client, RunEpisode.Request(**kw), timeout=120)


def _tune(executor, action, goal, timeout=180, cancel_after_feedback=False):
    feedback = []
    assert action.wait_for_server(timeout_sec=20)
    fut = action.send_goal_async(goal, feedback_callback=lambda m: feedback.append(m.feedback))
    assert spin_until(executor, fut.done, 20)
    gh = fut.result()
    assert gh.accepted
    if cancel_after_feedback:
        assert spin_until(executor, lambda: len(feedback) >= 1, timeout)
        cf = gh.cancel_goal_async()
        assert spin_until(executor, cf.done, 20)
    rf = gh.get_result_async()
    assert spin_until(executor, rf.done, timeout)
    res = rf.result().result
    # feedback of the last cycle may arrive after the result: wait for one message per finished cycle
    spin_until(executor, lambda: sum(f.cycle_end for f in feedback) >= res.cycles, 10.0)
    return rf.result().status, res, feedback


def test_run_episode_model_equals_hil_and_records_a_bag(rig, ros_context, tmp_path):
    from rclpy.node import Node
    context, executor = ros_context
    node = Node('test_tuner_client', context=context)
    executor.add_node(node)
    run, _, _ = _clients(node)
    kw = dict(controller='backstepping', gain_names=['lambda', 'gamma1'], gain_values=[12.0, 1e-9],
              duration=0.5, seed=0)
    m = _episode(executor, run, evaluator='model', **kw)
    assert m.result.result == 1, m.result.error_message
    bag = tmp_path / 'episode'
    h = _episode(executor, run, evaluator='hil', record_path=str(bag), **kw)
    assert h.result.result == 1, h.result.error_message
    assert m.steps == h.steps == 500
    assert math.isfinite(h.objective) and h.objective > 0
    assert h.objective == pytest.approx(m.objective, rel=1e-9)  # same kernels on both sides
    assert list(h.metric_names)[:3] == ['rms_error', 'max_error', 'steady_state_error']
    e = _episode(executor, run, evaluator='', **{**kw, 'controller': ''})  # hil, the node's present law
    assert e.result.result == 1 and e.objective == h.objective
    from ehss_record.bag import BagReader
    counts: dict[str, int] = {}
    for msg in BagReader(bag).messages():
        counts[msg.topic] = counts.get(msg.topic, 0) + 1
    # every step: plant_state, valve_command; every 10th (the controller's publish_divider): the others
    assert counts == {f'{NS}/plant_state': 501, f'{NS}/valve_command': 501, f'{NS}/reference': 51,
                      f'{NS}/controller_state': 51}
    # the bag is a complete record of the episode: its score is the HIL objective, and it re-simulates
    # exactly from the plant parameters (and the episode's seed) stored in its metadata
    from ehss_record.resim import resimulate
    from ehss_record.traces import load_traces, score
    assert score(load_traces(bag))['objective'] == pytest.approx(h.objective, rel=1e-12)
    rs = resimulate(bag)
    assert rs.params_source == 'bag metadata' and rs.steps == 500 and rs.exact, rs


def _set_tuner(executor, node, **values):
    from rcl_interfaces.srv import SetParameters
    from rclpy.parameter import Parameter
    cli = node.create_client(SetParameters, f'{NS}/ehss_tuner/set_parameters')
    req = SetParameters.Request(parameters=[Parameter(k, value=v).to_parameter_msg()
                                            for k, v in values.items()])
    return [r.successful for r in call_service(executor, cli, req, timeout=20).results]


def test_in_process_rig_gives_the_dds_rig_episode_and_tune_bit_for_bit(rig, ros_context, tmp_path):
    """hil_rig: in_process composes a plant and a controller node inside the tuner (its model plant: here
    the plant node's, d = 0.1 m/s): the same episode as the DDS rig (and the model), a bag that rosbags reads
    with every step, the same tune history as on the DDS rig; the DDS rig is left as it was."""
    from rclpy.node import Node
    from rosbags.highlevel import AnyReader
    from rosbags.typesys import Stores, get_typestore

    from ehss_msgs.action import Tune
    context, executor = ros_context
    node = Node('test_tuner_in_process', context=context)
    executor.add_node(node)
    run, action, getp = _clients(node)
    before = _controller_params(executor, getp, ['controller', 'smc.lambda'])
    kw = dict(controller='smc', gain_names=['lambda'], gain_values=[40.0], duration=0.4, seed=2)
    dds = _episode(executor, run, evaluator='hil', **kw)
    model = _episode(executor, run, evaluator='model', **kw)
    goal = dict(controller='smc', gain_names=['lambda'], lower=[20.0], upper=[80.0], log_scale=[False],
                duration=0.3, colony_size=4, max_cycles=2, seed=5)
    st_d, res_d, _ = _tune(executor, action, Tune.Goal(evaluator='hil', output_dir=str(tmp_path / 'd'),
                                                       **goal))
    assert st_d == 4 and res_d.result.result == 1, res_d.result.error_message
    assert _set_tuner(executor, node, hil_rig='in_process') == [True]
    assert _set_tuner(executor, node, hil_rig='shared_memory') == [False]
    try:
        bag = tmp_path / 'in_process_episode'
        inp = _episode(executor, run, evaluator='hil', record_path=str(bag), **kw)
        assert inp.result.result == 1, inp.result.error_message
        assert inp.steps == dds.steps == 400
        assert inp.objective == dds.objective, (inp.objective, dds.objective)  # same nodes, no transport
        assert np.array_equal(inp.metric_values, dds.metric_values, equal_nan=True)
        assert inp.objective == pytest.approx(model.objective, rel=1e-12)
        with AnyReader([bag], default_typestore=get_typestore(Stores.EMPTY)) as reader:
            counts = {c.topic: c.msgcount for c in reader.connections}
            steps = sorted(reader.deserialize(raw, c.msgtype).step for c, _, raw in reader.messages()
                           if c.topic.endswith('/plant_state'))
        ns = f'{NS}/ehss_tuner_in_process'
        assert counts == {f'{ns}/plant_state': 401, f'{ns}/valve_command': 401, f'{ns}/reference': 41,
                          f'{ns}/controller_state': 41}
        assert steps == list(range(401))
        st_i, res_i, fb = _tune(executor, action, Tune.Goal(evaluator='hil', output_dir=str(tmp_path / 'i'),
                                                            **goal))
        assert st_i == 4 and res_i.result.result == 1, res_i.result.error_message
        assert any('(in process)' in name for f in fb for name in f.rig_names), [f.rig_names for f in fb][:1]
    finally:
        assert _set_tuner(executor, node, hil_rig='dds') == [True]
    assert res_i.best_objective == res_d.best_objective and list(res_i.best_gains) == list(res_d.best_gains)
    import json
    hist = [json.loads(Path(r.history_file).read_text())['history'] for r in (res_i, res_d)]
    assert [h['best_f'] for h in hist[0]] == [h['best_f'] for h in hist[1]]
    assert res_i.evaluations == res_d.evaluations
    # the DDS rig was not touched by the in-process runs
    assert _controller_params(executor, getp, ['controller', 'smc.lambda']) == before


def test_bad_requests_are_refused_and_change_nothing(rig, ros_context, tmp_path):
    from rclpy.node import Node

    from ehss_msgs.action import Tune
    context, executor = ros_context
    node = Node('test_tuner_bad', context=context)
    executor.add_node(node)
    run, action, getp = _clients(node)
    before = _controller_params(executor, getp, ['backstepping.lambda', 'controller'])
    bad = [
        (dict(controller='lqr', gain_names=['lambda'], gain_values=[10.0], duration=1.0),
         'unknown controller'),
        (dict(controller='backstepping', gain_names=['kp'], gain_values=[1.0], duration=1.0), 'unknown gain'),
        (dict(controller='backstepping', gain_names=['lambda'], gain_values=[10.0], duration=0.0),
         'duration'),
        (dict(controller='backstepping', gain_names=['lambda'], gain_values=[1e9], duration=1.0), 'lambda'),
        (dict(controller='backstepping', gain_names=['lambda'], gain_values=[10.0], duration=1.0,
              evaluator='magic'), 'evaluator'),
    ]
    for kw, msg in bad:
        r = _episode(executor, run, **{'evaluator': 'hil', **kw})
        assert r.result.result != 1 and msg in r.result.error_message, (kw, r.result.error_message)
    base = dict(controller='backstepping', gain_names=['lambda'], lower=[9.0], upper=[16.0], duration=1.0,
                colony_size=6, max_cycles=2, seed=0, evaluator='hil', output_dir=str(tmp_path / 'bad'))
    for change, msg in [(dict(lower=[16.0], upper=[9.0]), 'empty or inverted'),
                        (dict(lower=[9.0], upper=[9.0]), 'empty or inverted'),
                        (dict(max_cycles=0), 'max_cycles must be >= 1'),
                        (dict(gain_names=['nope']), 'unknown gain'),
                        (dict(duration=-1.0), 'duration'),
                        (dict(lower=[9.0, 1.0]), 'bounds')]:
        status, res, fb = _tune(executor, action, Tune.Goal(**{**base, **change}))
        assert res.result.result != 1 and msg in res.result.error_message, (change, res.result.error_message)
        assert fb == [] and status == 6  # ABORTED, no cycle ran
    assert not (tmp_path / 'bad').exists()
    assert _controller_params(executor, getp, ['backstepping.lambda', 'controller']) == before


def test_tune_over_hil_with_feedback_writes_loadable_params(rig, ros_context, tmp_path):
    from rclpy.node import Node

    from ehss_msgs.action import Tune
    context, executor = ros_context
    node = Node('test_tuner_hil', context=context)
    executor.add_node(node)
    _, action, _ = _clients(node)
    out = tmp_path / 'hil_run'
    goal = Tune.Goal(controller='backstepping', gain_names=['lambda', 'gamma1'], lower=[9.0, 1e-10],
                     upper=[16.0, 1e-7], log_scale=[False, True], duration=0.2, colony_size=4, max_cycles=2,
                     seed=3, evaluator='hil', output_dir=str(out))
    status, res, fb = _tune(executor, action, goal)
    assert status == 4 and res.result.result == 1, res.result.error_message  # SUCCEEDED
    assert res.cycles == 2 and 0 < res.evaluations <= 2 * (2 * 2 + 1) + 2
    ends = [f for f in fb if f.cycle_end]  # one message closes each cycle; the others are progress
    assert [f.cycle for f in ends] == [1, 2]
    assert fb[-1].best_objective == res.best_objective and list(fb[-1].best_gains) == list(res.best_gains)
    assert all(f.evaluations <= res.evaluations for f in fb)
    assert 9.0 <= res.best_gains[0] <= 16.0 and 1e-10 <= res.best_gains[1] <= 1e-7
    assert math.isnan(res.confirmed_objective)  # hil runs need no confirmation
    hist = Path(res.history_file)
    assert hist.exists() and (out / 'history.csv').exists()
    # the params file loads into a controller node (another namespace) with the tuned gains
    params = Path(res.params_file)
    from rcl_interfaces.srv import GetParameters
    checker = start_executable('ehss_controller', 'controller',
                               ['--ros-args', '-r', '__ns:=/paramcheck', '--params-file', str(params)],
                               lifetime=60)
    try:
        getp = node.create_client(GetParameters, '/paramcheck/ehss_controller/get_parameters')
        vals = _controller_params(executor, getp, ['backstepping.lambda', 'backstepping.gamma1'])
    finally:
        checker.stop()
    assert vals == pytest.approx(list(res.best_gains), rel=1e-12)


def test_tune_on_model_confirms_with_hil_and_cancel_works(rig, ros_context, tmp_path):
    from rclpy.node import Node

    from ehss_msgs.action import Tune
    context, executor = ros_context
    node = Node('test_tuner_model', context=context)
    executor.add_node(node)
    _, action, _ = _clients(node)
    goal = Tune.Goal(controller='backstepping', gain_names=['lambda', 'gamma1'], lower=[9.0, 1e-10],
                     upper=[16.0, 1e-7], log_scale=[False, True], duration=0.5, colony_size=8, max_cycles=3,
                     seed=1, evaluator='model', variant='gabc', output_dir=str(tmp_path / 'model_run'))
    status, res, fb = _tune(executor, action, goal)
    assert status == 4 and res.result.result == 1, res.result.error_message
    assert [f.cycle for f in fb if f.cycle_end] == [1, 2, 3] and all(f.cycle_end for f in fb)  # model
    assert res.confirmed_objective == pytest.approx(res.best_objective, rel=1e-9)  # HIL == model
    assert os.path.isdir(res.record_path) and (Path(res.record_path) / 'metadata.yaml').exists()
    # a long run cancelled after its first cycle ends promptly as CANCELED, with its best so far
    long_goal = Tune.Goal(**{**{k: getattr(goal, k) for k in goal.get_fields_and_field_types()},
                             'duration': 2.0, 'max_cycles': 1000, 'output_dir': str(tmp_path / 'cancel')})
    status, res, fb = _tune(executor, action, long_goal, cancel_after_feedback=True)
    # CANCELED, with the best found so far (issue 24: a cancelled tune reports its best so far)
    assert status == 5 and res.result.error_message.startswith('cancelled: best so far '), res.result
    assert 1 <= res.cycles < 1000 and math.isfinite(res.best_objective)

"""Real time that holds: the nodes' own reports over real DDS (no timing assertions).

- A first run after clearing the numba cache: plant and controller compile everything before they say
  ready (latched ``ready`` reports) and nothing after (their shutdown summaries' JIT ledgers); their
  realtime counters are consistent (on time + late + missing = ticks).
- The composed rig: in process, a lockstep episode equals the model bit for bit and every topic's
  messages reach the sink; as an executable in realtime every answer is on time (no transport between
  plant and controller) and both nodes still publish their topics.
"""
from __future__ import annotations

import json
import signal
import time
from pathlib import Path

import pytest

from rosutil import spin_until, start_executable

pytestmark = pytest.mark.ros


def _ready_listener(node, namespace: str = '/ehss'):
    from diagnostic_msgs.msg import DiagnosticStatus

    from ehss_common.qos import LATCHED_READER_DEPTH, latched_qos

    ready: dict[str, dict] = {}
    node.create_subscription(DiagnosticStatus, f'{namespace}/ready',
                             lambda st: ready.__setitem__(st.name, {kv.key: kv.value for kv in st.values}),
                             latched_qos(LATCHED_READER_DEPTH))
    return ready


def _summary(proc, prefix: str) -> dict:
    for line in reversed(proc.output().splitlines()):
        if prefix in line:
            return json.loads(line.split(prefix, 1)[1])
    raise AssertionError(f'no {prefix!r} in\n{proc.output()[-3000:]}')


def test_cold_numba_cache_compiles_nothing_after_ready_and_counters_add_up(ros_context, tmp_path: Path):
    """~60 s on the loaded 2-vCPU VM: both nodes compile their kernels from an empty cache."""
    from rclpy.node import Node

    from ehss_msgs.msg import PlantState
    context, executor = ros_context
    env = {'NUMBA_CACHE_DIR': str(tmp_path / 'empty-numba-cache')}
    ns = '/cold'
    plant_args = ['--ros-args', '-r', '__ns:=' + ns, '-p', 'mode:=realtime', '-p', 'disturbance:=constant',
                  '-p', 'dist_amplitude:=0.1']
    plant = start_executable('ehss_plant', 'plant', plant_args, env=env, lifetime=300)
    ctrl = start_executable('ehss_controller', 'controller', ['--ros-args', '-r', '__ns:=' + ns,
                                                              '-p', 'controller:=pid'], env=env, lifetime=300)
    try:
        node = Node('test_cold_observer', namespace=ns, context=context)
        executor.add_node(node)
        ready = _ready_listener(node, ns)
        states: list = []
        node.create_subscription(PlantState, 'plant_state', lambda m: states.append(m.step), 10)
        both = {f'{ns}/ehss_plant', f'{ns}/ehss_controller'}
        assert spin_until(executor, lambda: both <= set(ready), 240), \
            f'{plant.output()[-2000:]}\n{ctrl.output()[-2000:]}'
        # they compiled before saying ready: the ledger holds signatures from this empty cache
        assert int(ready[f'{ns}/ehss_controller']['jit_signatures']) > 0
        assert int(ready[f'{ns}/ehss_plant']['jit_signatures']) > 0
        assert float(ready[f'{ns}/ehss_controller']['warmup_s']) > 0
        n0 = len(states)
        assert spin_until(executor, lambda: len(states) > n0 + 1500, 60)   # the loop runs, answered
    finally:
        for p in (plant, ctrl):
            p.send_signal(signal.SIGINT)
        rc = (plant.wait(30), ctrl.wait(30))
        plant.stop()
        ctrl.stop()
    assert rc == (0, 0), f'{plant.output()[-2000:]}\n{ctrl.output()[-2000:]}'
    ps, cs = _summary(plant, 'ehss_plant summary: '), _summary(ctrl, 'ehss_controller summary: ')
    assert ps['jit_compiled_after_ready'] == {} and cs['jit_compiled_after_ready'] == {}
    assert ps['accounting_consistent'] is True
    assert ps['on_time_commands'] + ps['late_commands'] + ps['missing_commands'] == ps['ticks'] > 1000
    assert cs['answered'] > 1000 and ps['on_time_commands'] > 0
    assert ps['latency_us']['round_trip']['n'] > 0 and cs['latency_us']['compute']['n'] > 0


def test_composed_rig_in_process_equals_the_model_and_feeds_every_topic(ros_context):
    from rclpy.parameter import Parameter

    from ehss_controller.lockstep_reference import lockstep_objective
    from ehss_controller.objective import objective
    from ehss_controller.rig import ComposedRig

    context, _ = ros_context
    plant = [Parameter('mode', value='lockstep'), Parameter('disturbance', value='constant'),
             Parameter('dist_amplitude', value=0.1)]
    rig = ComposedRig(context=context, namespace='/composed_test', plant_overrides=plant)
    try:
        got: dict[str, int] = {}

        def sink(topic: str, data: bytes, t_ns: int) -> None:
            got[topic] = got.get(topic, 0) + 1
        n = 800
        r = rig.run_episode(n, law='smc', gains={'lambda': 50.0}, sink=sink)
        obj = objective(r['time'], r['position'] - r['r'], r['u'])
        ref = lockstep_objective('smc', {'disturbance': 'constant', 'dist_amplitude': 0.1},
                                 {'smc.lambda': 50.0}, n * 1e-3)
        assert obj == ref     # bit for bit: same sessions, same kernels, no transport in between
        # every step: plant_state and valve_command; every 10th (the default dividers): the others
        assert got == {**{f'/composed_test/{t}': n + 1 for t in ('plant_state', 'valve_command')},
                       **{f'/composed_test/{t}': n // 10 + 1 for t in ('joint_states', 'reference',
                                                                       'controller_state')}}
        # a second episode starts from the same clean state (reset leaves nothing pending)
        r2 = rig.run_episode(n, law='smc', gains={'lambda': 50.0})
        assert (r2['u'] == r['u']).all()
        with pytest.raises(ValueError, match='lambda'):
            rig.run_episode(10, law='smc', gains={'lambda': -1.0})
    finally:
        rig.destroy_node()


def test_composed_rig_executable_realtime_every_answer_on_time(ros_context, tmp_path: Path):
    from rclpy.node import Node

    from ehss_msgs.msg import ControllerState, PlantState, ValveCommand
    context, executor = ros_context
    params = tmp_path / 'rig.yaml'
    params.write_text('/**/ehss_plant:\n  ros__parameters:\n    mode: realtime\n    current_limit: 0.0\n'
                      '/**/ehss_controller:\n  ros__parameters:\n    controller: pid\n'
                      '    current_limit: 0.008\n')
    ns = '/rigtest'
    rig = start_executable('ehss_controller', 'rig', ['--ros-args', '-r', '__ns:=' + ns, '--params-file',
                                                      str(params)], lifetime=120)
    try:
        node = Node('test_rig_observer', namespace=ns, context=context)
        executor.add_node(node)
        seen = {'plant_state': 0, 'valve_command': 0, 'controller_state': 0}
        for name, typ in (('plant_state', PlantState), ('valve_command', ValveCommand),
                          ('controller_state', ControllerState)):
            node.create_subscription(typ, name, lambda m, k=name: seen.__setitem__(k, seen[k] + 1), 100)
        assert spin_until(executor, lambda: min(seen.values()) > 500, 60), rig.output()[-2000:]
        time.sleep(0.5)
    finally:
        rig.send_signal(signal.SIGINT)
        rc = rig.wait(30)
        rig.stop()
    assert rc == 0, rig.output()[-2000:]
    ps, cs = _summary(rig, 'ehss_plant summary: '), _summary(rig, 'ehss_controller summary: ')
    assert ps['mode'] == 'realtime' and ps['ticks'] > 500 and ps['accounting_consistent']
    assert ps['on_time_commands'] == ps['ticks'] and ps['late_commands'] == ps['missing_commands'] == 0
    assert ps['on_time_fraction'] == 1.0 and cs['law'] == 'pid' and cs['answered'] >= ps['ticks']
    assert ps['jit_compiled_after_ready'] == {} and cs['jit_compiled_after_ready'] == {}


def test_in_process_rig_takes_the_spec_plant_scores_refusals_inf_and_checks_the_bag_path(ros_context):
    """ehss_tuner.inprocess: the nodes get the spec's plant; a gain the controller refuses scores +inf with
    the node's reason (the batch goes on); an unwritable bag path is the request's error."""
    import math

    import numpy as np

    from ehss_controller.experiments import paper_step_plant
    from ehss_tuner.episodes import EpisodeError, EpisodeSpec
    from ehss_tuner.hil import HilEvaluator
    context, _ = ros_context
    plant = paper_step_plant(dist_amplitude=0.05, seed=7)
    ev = HilEvaluator(['lambda'], EpisodeSpec(law='smc', duration=0.2, plant=plant), rigs=['/inproc_test'],
                      context=context, in_process=True)
    try:
        ev.open()
        pp = ev.rigs[0].plant_parameters()
        assert pp['dist_amplitude'] == 0.05 and pp['seed'] == 7 and pp['mode'] == 'lockstep'
        obj = ev(np.array([[-1.0], [50.0]]))
        assert math.isinf(obj[0]) and math.isfinite(obj[1])
        assert len(ev.errors) == 1 and 'smc.lambda out of range' in ev.errors[0], ev.errors
        with pytest.raises(EpisodeError, match='cannot record'):
            ev.run_episode([50.0], record_path='/proc/no_bag_here')
        assert ev.run_episode([50.0])['objective'] == obj[1]   # the refused request changed nothing
    finally:
        assert ev.close() == ''


def test_plant_values_from_params_inverts_params_from_values():
    from ehss_controller.experiments import paper_step_plant
    from ehss_plant.model import PlantParams
    from ehss_plant.param_specs import ALL_SPECS, params_from_values, validate_plant, values_from_params
    for p in (PlantParams(), paper_step_plant(), PlantParams(theta=(0.1, 0.2, 0.3), max_substeps=64,
                                                             disturbance='sine', seed=3)):
        v = values_from_params(p)
        assert params_from_values(v) == p and validate_plant(v) == ''
        for name, value in v.items():   # typed as the node declares them (no int where a double is declared)
            default = ALL_SPECS[name].default
            assert type(value) is (list if name == 'theta' else type(default)), (name, value)

"""The plant node running FMUs (``model:=fmu``) over real DDS: lockstep outputs equal
``fmpy.simulate_fmu(fmi_type='CoSimulation', output_interval=dt)`` of the same FMU (FMI 2.0 and 3.0, built
here with pythonfmu / pythonfmu3), every output on ``fmu_outputs``, FMU parameters as ROS parameters,
reset repeats an episode bit for bit, a failing doStep is counted and reported, bad FMUs are refused with
exit 2 and the reason."""
from __future__ import annotations

import math
import time

import fmpy
import numpy as np
import pytest
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.qos import QoSProfile

from ehss_msgs.msg import FmuOutputs, PlantState, Result, ValveCommand
from ehss_msgs.srv import ResetPlant, SetPlantState
from ehss_plant import fmu_examples as F
from rosutil import call_service, spin_until, start_executable

pytestmark = pytest.mark.ros

DT = 1e-3


@pytest.fixture(scope='module')
def fmus(tmp_path_factory):
    d = tmp_path_factory.mktemp('fmus')
    return {name: F.build(name, d) for name in F.SOURCES} | {'dir': d}


class Rig:
    """An in-process plant node (model fmu, lockstep) and a test node that answers each state with
    ``law(step)`` and records plant_state, fmu_outputs and /diagnostics."""

    def __init__(self, context, executor, fmu, n: int, law, **params) -> None:
        from ehss_plant.plant_node import PlantNode
        self.n = n
        over = dict(mode='lockstep', max_steps=n, model='fmu', fmu_path=str(fmu), **params)
        self.plant = PlantNode(context=context, parameter_overrides=[Parameter(k, value=v)
                                                                    for k, v in over.items()])
        executor.add_node(self.plant)
        self.executor = executor
        self.node = Node('test_fmu_ctl', namespace='/ehss', context=context)
        executor.add_node(self.node)
        qos = QoSProfile(depth=10)
        self.pub = self.node.create_publisher(ValveCommand, 'valve_command', qos)
        self.states: list[PlantState] = []
        self.outputs: list[FmuOutputs] = []
        self.diags: list[DiagnosticStatus] = []
        self.law = law

        def answer(msg: PlantState) -> None:
            self.states.append(msg)
            self.pub.publish(ValveCommand(step=msg.step, current=float(self.law(msg.step))))
        self.node.create_subscription(PlantState, 'plant_state', answer, qos)
        self.node.create_subscription(FmuOutputs, 'fmu_outputs', self.outputs.append, QoSProfile(depth=5000))
        self.node.create_subscription(DiagnosticArray, '/diagnostics', lambda a: self.diags.extend(
            s for s in a.status if 'plant loop' in s.name), 10)
        self.reset_cli = self.node.create_client(ResetPlant, 'ehss_plant/reset')

    def run(self) -> None:
        s = self.plant.session
        t_end = time.monotonic() + 60.0

        def done() -> bool:
            return (s.k >= self.n and not s.waiting) or time.monotonic() > t_end
        self.plant.spin_lockstep_in(self.executor, self.plant.context, should_stop=done)
        assert s.k == self.n
        assert spin_until(self.executor, lambda: any(o.step == self.n for o in self.outputs), 5.0)

    def table(self) -> np.ndarray:
        """fmu_outputs values of steps 0..n (the last episode)."""
        rows = {o.step: np.array(o.values) for o in self.outputs}
        return np.array([rows[k] for k in range(self.n + 1)])

    def reset(self) -> None:
        self.outputs.clear()
        self.states.clear()
        r = call_service(self.executor, self.reset_cli, ResetPlant.Request())
        assert r.result.result == Result.RESULT_OK
        self.plant.set_parameters([Parameter('paused', value=False)])


def _fmpy(path, n: int, names, us=None, input_name='u') -> np.ndarray:
    sig = None
    if us is not None:
        sig = np.array([(k * DT, us[min(k, n - 1)]) for k in range(n + 1)],
                       dtype=[('time', np.float64), (input_name, np.float64)])
    r = fmpy.simulate_fmu(str(path), fmi_type='CoSimulation', output_interval=DT, stop_time=n * DT, input=sig,
                          output=list(names))
    return np.column_stack([r[c] for c in names])


def test_fmi2_no_input_oscillator_matches_fmpy_and_analytic(ros_context, fmus):
    context, executor = ros_context
    n = 600
    rig = Rig(context, executor, fmus['Oscillator'], n, lambda k: 0.0, fmu_input='', fmu_position='x',
              fmu_velocity='v', fmu_load_pressure='')
    rig.run()
    names = list(rig.outputs[0].names)
    assert names == ['x', 'v']
    got = rig.table()
    assert np.array_equal(got, _fmpy(fmus['Oscillator'], n, names))
    t = np.arange(n + 1) * DT
    assert np.max(np.abs(got[:, 0] - 0.1 * np.cos(2 * math.pi * t))) < 1e-12
    # plant_state carries the mapped outputs; the unmapped pressure is NaN, plant time is /clock's
    st = {s.step: s for s in rig.states}
    assert st[n].position == got[n, 0] and st[n].velocity == got[n, 1] and math.isnan(st[n].load_pressure)
    assert st[n].time == n * DT
    # FMU parameters are ROS parameters, declared from modelDescription (descriptor with the unit/description)
    d = rig.plant.describe_parameter('fmu.w')
    assert 'angular frequency' in d.description and 'tunable' in d.description
    assert rig.plant.get_parameter('fmu.amplitude').value == 0.1


def test_fmi2_feedthrough_input_matches_fmpy_and_reset_repeats(ros_context, fmus):
    context, executor = ros_context
    n = 300
    us = 0.005 * np.sin(np.arange(n + 1) * 0.03)
    rig = Rig(context, executor, fmus['Feedthrough'], n, lambda k: us[k], fmu_input='u',
              fmu_position='position', fmu_velocity='y', fmu_load_pressure='load_pressure')
    rig.run()
    names = list(rig.outputs[0].names)
    first = rig.table()
    assert np.array_equal(first, _fmpy(fmus['Feedthrough'], n, names, us[:n]))
    assert np.array_equal(first[1:, names.index('y')], 3.0 * us[:n])   # feed-through of u_k at step k+1
    # an episode after ehss_plant/reset is the same bit for bit
    rig.reset()
    rig.run()
    assert np.array_equal(rig.table(), first)
    # a tunable FMU parameter set over ROS applies from the next step
    r = rig.plant.set_parameters([Parameter('fmu.gain', value=2.0)])
    assert r[0].successful
    rig.reset()
    rig.run()
    assert np.array_equal(rig.table()[1:, names.index('y')], 2.0 * us[:n])
    # the FMU has no settable state: set_state is refused with the reason
    cli = rig.node.create_client(SetPlantState, 'ehss_plant/set_state')
    resp = call_service(executor, cli, SetPlantState.Request(position=0.1))
    assert resp.result.result == Result.RESULT_FEATURE_UNSUPPORTED
    assert 'no settable state' in resp.result.error_message


@pytest.mark.parametrize('name,out', [('Stair', 'level'), ('Decay', 'x'), ('BouncingBall', 'h')])
def test_fmi3_fmus_match_fmpy(ros_context, fmus, name, out):
    context, executor = ros_context
    n = 400
    rig = Rig(context, executor, fmus[name], n, lambda k: 0.0, fmu_input='', fmu_position=out,
              fmu_velocity='', fmu_load_pressure='')
    rig.run()
    names = list(rig.outputs[0].names)
    got = rig.table()
    assert np.array_equal(got, _fmpy(fmus[name], n, names))
    t = np.arange(n + 1) * DT
    if name == 'Decay':
        assert np.max(np.abs(got[:, 0] - 0.2 * np.exp(-3.0 * t))) < 1e-14
    elif name == 'Stair':     # time events
        assert np.array_equal(got[:, names.index('counter')], np.floor(t / 0.1 + 1e-9))
    else:                     # a state event: the first impact at sqrt(2 h0 / g)
        assert np.array_equal(got[:, names.index('bounces')], (t > math.sqrt(2 / 9.81)).astype(float))


def test_failing_dostep_is_counted_and_reported(ros_context, fmus):
    context, executor = ros_context
    n = 100
    rig = Rig(context, executor, fmus['Feedthrough'], n, lambda k: 0.01, fmu_input='u',
              fmu_position='position', fmu_velocity='y', fmu_load_pressure='load_pressure',
              diagnostics_period=0.05, **{'fmu.fail_after': 0.05})
    rig.run()
    s = rig.plant.session
    assert s.c['fmu_failed_steps'] == 1 and s.failed_at == 50
    pos = [o.values[1] for o in sorted(rig.outputs, key=lambda o: o.step)]
    assert pos[50] == pos[n] and pos[50] > 0   # frozen from the failed step on
    assert rig.outputs[-1].failed_steps == 1
    st = {x.step: x for x in rig.states}
    assert st[n].current == 0.0                # the valve input is held at 0 A
    # /diagnostics comes from the plant's loop: keep it running (paused at max_steps) until the ERROR arrives
    # (the 50 steps after the failure can take less than one diagnostics period)
    t_end = time.monotonic() + 5.0

    def reported() -> bool:
        return any(d.level == DiagnosticStatus.ERROR and 'doStep failed' in d.message for d in rig.diags)
    rig.plant.spin_lockstep_in(executor, context, should_stop=lambda: reported() or time.monotonic() > t_end)
    assert reported()
    summary = rig.plant.summary()
    assert summary['fmu_failed_steps'] == 1 and 'discard' in summary['fmu_failure']


def _refused(args: list[str]) -> str:
    proc = start_executable('ehss_plant', 'plant', ['--ros-args', '-p', 'model:=fmu', *args], lifetime=60.0)
    rc = proc.wait(45.0)
    proc.stop()
    out = proc.output()
    assert rc == 2, out
    assert 'Traceback' not in out
    return out


def test_bad_fmus_exit_2_with_the_reason(fmus):
    d, feed = fmus['dir'], fmus['Feedthrough']
    me = F.model_exchange_only(feed, d / 'node_me.fmu')
    nobin = F.rewrite(feed, d / 'node_nobin.fmu', drop_prefix='binaries/linux64')
    broken = F.truncated(feed, d / 'node_trunc.fmu')
    assert 'does not exist' in _refused(['-p', f'fmu_path:={d / "nope.fmu"}'])
    assert 'not an FMU' in _refused(['-p', f'fmu_path:={broken}'])
    assert 'no co-simulation interface (only model exchange)' in _refused(['-p', f'fmu_path:={me}'])
    assert 'no binary for this platform' in _refused(['-p', f'fmu_path:={nobin}'])
    fmi1 = F.fmi_version(feed, d / 'node_fmi1.fmu', '1.0')
    assert 'is an FMI 1.0 FMU: only FMI 2.0 and 3.0' in _refused(['-p', f'fmu_path:={fmi1}'])
    out = _refused(['-p', f'fmu_path:={feed}'])   # the default mapping names the lab FMU's variables
    assert "fmu_input = 'valve_current': the FMU has no variable of that name (its inputs: u" in out
    out = _refused(['-p', f'fmu_path:={feed}', '-p', 'fmu_input:=u', '-p', 'fmu_velocity:=speed'])
    assert "fmu_velocity = 'speed': the FMU has no variable of that name (its outputs: y, position" in out
    # every doStep fails: refused at start-up by the probe step, nothing started
    out = _refused(['-p', f'fmu_path:={fmus["Stubborn"]}', '-p', 'fmu_velocity:=position',
                    '-p', 'fmu_load_pressure:=position'])
    assert 'the first doStep of 0.001 s fails' in out
    # a fixed parameter given at start-up that makes the first step fail: refused the same way
    out = _refused(['-p', f'fmu_path:={feed}', '-p', 'fmu_input:=u', '-p', 'fmu_velocity:=position',
                    '-p', 'fmu.fail_after:=0.0'])
    assert 'the first doStep of 0.001 s fails' in out


def test_fmu_outputs_are_recorded_and_read_back_by_rosbags(ros_context, fmus, tmp_path):
    """The recorder's default topics hold fmu_outputs: a lockstep FMU episode recorded by the lab's
    BagRecorder, read back by rosbags with the types from the bag only, equals what was published."""
    from rosbags.highlevel import AnyReader
    from rosbags.typesys import Stores, get_typestore

    from ehss_record.recorder_node import BagRecorder
    context, executor = ros_context
    rec_node = Node('fmu_rec', namespace='/ehss', context=context)
    executor.add_node(rec_node)
    rec = BagRecorder(rec_node, tmp_path / 'bag', chunk_interval=0.2)
    n = 200
    us = 0.004 * np.cos(np.arange(n + 1) * 0.05)
    rig = Rig(context, executor, fmus['Feedthrough'], n, lambda k: us[k], fmu_input='u',
              fmu_position='position', fmu_velocity='y', fmu_load_pressure='load_pressure')
    assert spin_until(executor, lambda: (rec.poll(), '/ehss/fmu_outputs' in rec.stats)[1], 20)
    rig.run()
    published = rig.table()
    assert spin_until(executor, lambda: rec.stats['/ehss/fmu_outputs'].received >= n + 1, 20)
    rec.close()
    got = {}
    with AnyReader([tmp_path / 'bag'], default_typestore=get_typestore(Stores.EMPTY)) as reader:
        conns = [c for c in reader.connections if c.topic == '/ehss/fmu_outputs']
        assert conns and conns[0].msgtype == 'ehss_msgs/msg/FmuOutputs'
        for conn, _t, raw in reader.messages(connections=conns):
            m = reader.deserialize(raw, conn.msgtype)
            got[int(m.step)] = (list(m.names), np.asarray(m.values))
    assert sorted(got) == list(range(n + 1))
    assert all(got[k][0] == list(rig.outputs[0].names) for k in got)
    assert np.array_equal(np.array([got[k][1] for k in range(n + 1)]), published)

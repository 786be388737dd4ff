"""The plant node over real DDS: lockstep exchange, determinism, services, bad commands, watchdog,
parameter rejection. The node runs as the installed executable (the `ros2 run ehss_plant plant` layout);
the answering controller is a tiny rclpy node in this process."""
from __future__ import annotations

import json
import math
import os
import signal
import time
from pathlib import Path

import numpy as np
import pytest
import rclpy
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
from rcl_interfaces.msg import Parameter as ParameterMsg
from rcl_interfaces.msg import ParameterType, ParameterValue
from rcl_interfaces.srv import SetParameters
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from rclpy.qos import QoSProfile
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import JointState

from ehss_msgs.msg import PlantState, Result, ValveCommand
from ehss_msgs.srv import GetPlantState, ResetPlant, SetPlantState, StepPlant
from ehss_plant import model as m
from ehss_plant.model import PlantParams
from ehss_plant.scenario import draw_streams
from rosutil import INSTALL, MODULE_LIFETIME, call_service, spin_until, start_executable, wait_for_match

pytestmark = pytest.mark.ros

LOCKSTEP_SCENARIO = dict(disturbance='random', dist_amplitude=0.01, dist_freq=100.0,
                         noise_position=1e-4, noise_velocity=1e-3, noise_pressure=1e4, seed=42)


def _pval(value) -> ParameterValue:
    if isinstance(value, bool):
        return ParameterValue(type=ParameterType.PARAMETER_BOOL, bool_value=value)
    if isinstance(value, int):
        return ParameterValue(type=ParameterType.PARAMETER_INTEGER, integer_value=value)
    if isinstance(value, float):
        return ParameterValue(type=ParameterType.PARAMETER_DOUBLE, double_value=value)
    if isinstance(value, str):
        return ParameterValue(type=ParameterType.PARAMETER_STRING, string_value=value)
    return ParameterValue(type=ParameterType.PARAMETER_DOUBLE_ARRAY, double_array_value=list(value))


def _ros_arg(name: str, value) -> list[str]:
    if isinstance(value, bool):
        v = 'true' if value else 'false'
    elif isinstance(value, float):
        v = repr(value)
    else:
        v = str(value)
    return ['-p', f'{name}:={v}']


class Harness:
    """Test-side node: answers plant_state with valve_command, records everything, calls services."""

    def __init__(self, context, name: str, namespace: str = '/ehss') -> None:
        self.context = context
        self.executor = SingleThreadedExecutor(context=context)
        self.node = Node(name, namespace=namespace, context=context)
        self.executor.add_node(self.node)
        qos = QoSProfile(depth=10)
        self.pub = self.node.create_publisher(ValveCommand, 'valve_command', qos)
        self.states: list[PlantState] = []
        self.joints: list[JointState] = []
        self.clocks: list[int] = []
        self.diags: list[dict] = []
        self.sent: dict[int, float] = {}
        self.law = None          # callable(PlantState) -> float, or None (do not answer)
        self.answer_below = None  # only answer steps < this
        self.node.create_subscription(PlantState, 'plant_state', self._on_state, qos)
        self.node.create_subscription(JointState, 'joint_states', self.joints.append, qos)
        self.node.create_subscription(Clock, '/clock', lambda c: self.clocks.append(
            c.clock.sec * 1_000_000_000 + c.clock.nanosec), 10)
        self.node.create_subscription(DiagnosticArray, '/diagnostics', self._on_diag, 10)
        self.cli = {n: self.node.create_client(t, f'ehss_plant/{n}') for n, t in
                    (('reset', ResetPlant), ('step', StepPlant), ('set_state', SetPlantState),
                     ('get_state', GetPlantState))}
        self.cli_params = self.node.create_client(SetParameters, 'ehss_plant/set_parameters')

    def _on_state(self, msg: PlantState) -> None:
        self.states.append(msg)
        if self.law is not None and (self.answer_below is None or msg.step < self.answer_below):
            u = float(self.law(msg))
            self.sent[msg.step] = u
            self.pub.publish(ValveCommand(step=msg.step, current=u))

    def _on_diag(self, arr: DiagnosticArray) -> None:
        for st in arr.status:
            if 'plant loop' in st.name:
                self.diags.append({kv.key: kv.value for kv in st.values} | {'_level': st.level,
                                                                             '_message': st.message})

    def spin_until(self, pred, timeout: float = 10.0) -> bool:
        return spin_until(self.executor, pred, timeout)

    def call(self, name: str, **fields):
        cli = self.cli[name]
        req = cli.srv_type.Request()
        for k, v in fields.items():
            setattr(req, k, v)
        return call_service(self.executor, cli, req, timeout=10.0)

    def set_params(self, **values) -> list:
        req = SetParameters.Request(parameters=[ParameterMsg(name=k, value=_pval(v))
                                                for k, v in values.items()])
        return call_service(self.executor, self.cli_params, req, timeout=10.0).results

    def wait_connected(self) -> None:
        assert wait_for_match(self.executor, self.pub, timeout=15.0)
        assert self.cli['get_state'].wait_for_service(timeout_sec=15.0)
        assert self.spin_until(lambda: self.node.count_publishers('plant_state') > 0, 15.0)

    def episode(self, n: int, law, seed_offset: int = 0, timeout: float = 30.0) -> list[PlantState]:
        """Paused -> reset -> run exactly n lockstep steps (the node pauses itself at max_steps)."""
        assert all(r.successful for r in self.set_params(paused=True))
        self.spin_until(lambda: False, 0.05)
        assert self.call('reset', scope=0, seed_offset=seed_offset).result.result == Result.RESULT_OK
        self.states.clear()
        self.sent.clear()
        self.law, self.answer_below = law, n
        assert all(r.successful for r in self.set_params(max_steps=n, paused=False))
        ok = self.spin_until(lambda: any(s.step == n for s in self.states), timeout)
        self.law = None
        assert ok, f'episode stalled at {self.states[-1].step if self.states else None}'
        return [s for s in self.states if s.step <= n]

    def close(self) -> None:
        self.executor.remove_node(self.node)
        self.node.destroy_node()
        self.executor.shutdown()


@pytest.fixture(scope='module')
def context():
    ctx = rclpy.Context()
    rclpy.init(context=ctx)
    yield ctx
    rclpy.try_shutdown(context=ctx)


@pytest.fixture(scope='module')
def lockstep(context, tmp_path_factory):
    args = ['--ros-args', *_ros_arg('mode', 'lockstep'), *_ros_arg('paused', True),
            *_ros_arg('lockstep_timeout', 0.3), *_ros_arg('diagnostics_period', 0.2)]
    for k, v in LOCKSTEP_SCENARIO.items():
        args += _ros_arg(k, v)
    summary = tmp_path_factory.mktemp('plant') / 'lockstep_summary.json'
    args += _ros_arg('summary_path', str(summary))
    proc = start_executable('ehss_plant', 'plant', args, lifetime=MODULE_LIFETIME)
    h = Harness(context, 'test_lockstep_answerer')
    try:
        h.wait_connected()
        yield h, proc, summary
    finally:
        h.close()
        proc.stop()


def _pd_law(kp: float = 0.02, r: float = 0.2):
    return lambda s: kp * (r - s.position)


def _replay(params: PlantParams, sent: dict[int, float], n: int, seed: int) -> np.ndarray:
    """The model kernel run offline with the commands the test node sent."""
    U = np.array([sent[k] for k in range(n)])
    D = draw_streams(params, n, seed).d_rand
    return m.run_ticks(params.initial_state(), U, 0.0, params.pack(), D)


def test_lockstep_exchange_matches_model_bit_for_bit(lockstep):
    h, _, _ = lockstep
    n = 400
    states = h.episode(n, _pd_law())
    assert [s.step for s in states] == list(range(n + 1))  # every step once, in order
    X = _replay(PlantParams(**LOCKSTEP_SCENARIO), h.sent, n, LOCKSTEP_SCENARIO['seed'])
    for s in states:
        x = X[s.step]
        assert (s.true_load_pressure, s.true_velocity, s.true_position) == (x[0], x[1], x[2])
        assert s.time == s.step * 1e-3
        assert s.header.stamp.sec * 10**9 + s.header.stamp.nanosec == s.step * 1_000_000
    last = states[-1]
    assert last.true_position > 0.01  # the loop moved the piston toward 0.2 m
    assert last.current == h.sent[n - 1] and last.current_commanded == h.sent[n - 1]
    assert last.position != last.true_position  # sensor noise is on
    assert abs(last.position - last.true_position) < 1e-3
    assert last.load_stiffness > 15000.0 and abs(last.damping - 590.0) <= 10.0
    assert last.bulk_modulus == 2.2e9 and abs(last.disturbance) <= 0.01
    # /clock and joint_states carry the same steps
    # (keep-last 10: a busy test process may miss some, never the last one before the pause)
    assert h.spin_until(lambda: n * 1_000_000 in h.clocks, 5.0)
    assert all(c % 1_000_000 == 0 for c in h.clocks) and h.clocks == sorted(h.clocks)
    def js_n():
        return [j for j in h.joints if j.header.stamp.sec * 10**9 + j.header.stamp.nanosec == n * 1_000_000]
    assert h.spin_until(lambda: bool(js_n()), 5.0)
    js = js_n()
    assert js and js[-1].name == ['piston'] and js[-1].position[0] == last.position
    assert js[-1].effort[0] == pytest.approx(1.5e-3 * last.load_pressure)


def test_command_delay_ticks_applies_the_answer_to_k_at_tick_k_plus_delay(lockstep):
    h, _, _ = lockstep
    n, d = 120, 3
    assert all(r.successful for r in h.set_params(command_delay_ticks=d))
    try:
        states = h.episode(n, _pd_law())
    finally:
        assert all(r.successful for r in h.set_params(command_delay_ticks=0))
    assert [s.step for s in states] == list(range(n + 1))
    held = {k: (h.sent[k - d] if k >= d else 0.0) for k in range(n)}   # ticks before the first answer: 0 A
    X = _replay(PlantParams(**LOCKSTEP_SCENARIO), held, n, LOCKSTEP_SCENARIO['seed'])
    assert all(s.true_position == X[s.step, 2] for s in states)
    assert states[-1].current == h.sent[n - 1 - d] and states[-1].current_commanded == h.sent[n - 1]
    assert not h.set_params(command_delay_ticks=-1)[0].successful


def test_lockstep_same_seed_identical_and_offset_differs(lockstep):
    h, _, _ = lockstep
    n = 150
    a = [(s.position, s.velocity, s.load_pressure, s.true_position) for s in h.episode(n, _pd_law())]
    b = [(s.position, s.velocity, s.load_pressure, s.true_position) for s in h.episode(n, _pd_law())]
    c = [(s.position, s.velocity, s.load_pressure, s.true_position)
         for s in h.episode(n, _pd_law(), seed_offset=1)]
    assert a == b
    assert a != c
    # the offset seeds streams with seed + offset, exactly as the model-side helper does
    X = _replay(PlantParams(**LOCKSTEP_SCENARIO), h.sent, n, LOCKSTEP_SCENARIO['seed'] + 1)
    assert c[-1][3] == X[n, 2]


def test_bad_commands_counted_and_not_applied(lockstep):
    h, _, _ = lockstep
    n = 60
    bad = {20: math.nan, 21: math.inf, 22: -5.0}  # -5 A exceeds command_limit (1 A)

    def law(s):
        return bad.get(s.step, 0.01 if s.step < 20 else 0.002)
    h.diags.clear()
    states = h.episode(n, law)
    assert states[-1].step == n
    held = dict(h.sent)
    for k in bad:
        held[k] = 0.01  # policy: the last good command is held
    X = _replay(PlantParams(**LOCKSTEP_SCENARIO), held, n, LOCKSTEP_SCENARIO['seed'])
    assert states[-1].true_position == X[n, 2]
    assert all(math.isfinite(s.true_load_pressure) for s in states)
    assert h.spin_until(lambda: any(int(d.get('bad_commands', 0)) >= 3 for d in h.diags), 5.0)
    d = [d for d in h.diags if int(d['bad_commands']) >= 3][0]
    assert d['_level'] == DiagnosticStatus.WARN and 'bad commands' in d['_message']


def test_lockstep_timeout_reported_and_republished(lockstep):
    h, _, _ = lockstep
    assert all(r.successful for r in h.set_params(paused=True))
    assert h.call('reset', scope=0, seed_offset=0).result.result == Result.RESULT_OK
    h.states.clear()
    h.diags.clear()
    h.law = None  # nobody answers
    assert all(r.successful for r in h.set_params(max_steps=0, paused=False))
    # state 0 is published, then republished after each 0.3 s timeout
    assert h.spin_until(lambda: sum(s.step == 0 for s in h.states) >= 3, 10.0)
    assert h.spin_until(lambda: any(int(d['lockstep_timeouts']) >= 2 for d in h.diags), 5.0)
    assert any(d['_level'] == DiagnosticStatus.WARN and 'timeout' in d['_message'] for d in h.diags)
    got = h.call('get_state')
    assert got.mode == 'lockstep' and got.waiting_for_command and got.state.step == 0
    # answering resumes the exchange cleanly
    h.law, h.answer_below = (lambda s: 0.001), 5
    assert h.spin_until(lambda: any(s.step == 5 for s in h.states), 10.0)
    h.law = None
    assert all(r.successful for r in h.set_params(paused=True))


def test_lockstep_without_autostart_starts_only_when_unpaused(context):
    args = ['--ros-args', '-r', '__ns:=/noauto', *_ros_arg('mode', 'lockstep'), *_ros_arg('autostart', False)]
    proc = start_executable('ehss_plant', 'plant', args, lifetime=60.0)
    h = Harness(context, 'test_no_autostart', namespace='/noauto')
    try:
        h.law = lambda s: 0.001
        h.wait_connected()
        h.spin_until(lambda: False, 1.0)
        assert h.states == [] and h.call('get_state').state.step == 0  # matched, but not started
        assert all(r.successful for r in h.set_params(max_steps=20, paused=False))
        assert h.spin_until(lambda: any(s.step == 20 for s in h.states), 15.0)
        assert [s.step for s in h.states][:21] == list(range(21))
    finally:
        h.close()
        proc.stop()


def test_services_step_set_get_and_wrong_state(lockstep):
    h, _, _ = lockstep
    assert all(r.successful for r in h.set_params(paused=True))
    assert h.call('reset', scope=0, seed_offset=0).result.result == Result.RESULT_OK
    assert h.call('reset', scope=9, seed_offset=0).result.result == Result.RESULT_FEATURE_UNSUPPORTED
    r = h.call('set_state', position=0.05, velocity=0.0, load_pressure=2e6, reset_step=True)
    assert r.result.result == Result.RESULT_OK and r.state.true_position == 0.05
    r = h.call('set_state', position=0.0, velocity=0.0, load_pressure=5e7, reset_step=False)
    assert r.result.result == Result.RESULT_OPERATION_FAILED and 'Pd' in r.result.error_message
    r = h.call('set_state', position=math.nan, velocity=0.0, load_pressure=0.0, reset_step=False)
    assert r.result.result == Result.RESULT_OPERATION_FAILED
    r = h.call('step', steps=25, use_current=True, current=1e-3)
    assert r.result.result == Result.RESULT_OK and r.step == 25
    params = PlantParams(**LOCKSTEP_SCENARIO)
    X = m.run_ticks(np.array([2e6, 0.0, 0.05, 0.0]), np.full(25, 1e-3), 0.0, params.pack(),
                    draw_streams(params, 25, LOCKSTEP_SCENARIO['seed']).d_rand)
    assert r.state.true_position == X[25, 2] and r.state.current == 1e-3
    g = h.call('get_state')
    assert g.result.result == Result.RESULT_OK and g.state.step == 25 and not g.waiting_for_command
    assert h.call('step', steps=0, use_current=False, current=0.0).result.result == \
        Result.RESULT_OPERATION_FAILED
    assert h.call('step', steps=1, use_current=True, current=math.nan).result.result == \
        Result.RESULT_OPERATION_FAILED
    # while a controller drives the unpaused plant, step is refused
    assert all(r.successful for r in h.set_params(paused=False, max_steps=0))
    r = h.call('step', steps=1, use_current=False, current=0.0)
    assert r.result.result == Result.RESULT_INCORRECT_STATE and r.result.error_message
    assert all(r.successful for r in h.set_params(paused=True))


def test_step_requests_are_bounded_by_max_step_request(lockstep):
    """steps: 100000000 (46 min of blocked services before), 2^64-1, default limit + 1: refused at once
    with the limit and the way out in the reason, nothing integrated; the limit is a run-time parameter;
    a request at the limit runs and the services answer right after it."""
    h, _, _ = lockstep
    assert all(r.successful for r in h.set_params(paused=True))
    k0 = h.call('get_state').state.step
    for steps in (100_000_000, 2**64 - 1, 600_001):
        r = h.call('step', steps=steps, use_current=True, current=1e-3)
        assert r.result.result == Result.RESULT_OPERATION_FAILED and r.step == k0, (steps, r.result)
        assert f'steps {steps} exceeds max_step_request = 600000' in r.result.error_message
        assert 'split it into several calls' in r.result.error_message
    res = h.set_params(max_step_request=0)
    assert not res[0].successful and 'max_step_request' in res[0].reason
    assert all(r.successful for r in h.set_params(max_step_request=2000))
    r = h.call('step', steps=2001, use_current=True, current=1e-3)
    assert r.result.result == Result.RESULT_OPERATION_FAILED and 'max_step_request = 2000' in \
        r.result.error_message and r.step == k0
    t0 = time.monotonic()
    r = h.call('step', steps=2000, use_current=True, current=0.0)
    wall = time.monotonic() - t0
    assert r.result.result == Result.RESULT_OK and r.step == k0 + 2000
    assert h.call('get_state').state.step == k0 + 2000
    assert all(r.successful for r in h.set_params(max_step_request=600_000))
    print(f'\nstep service: 2000 steps in {wall:.3f} s ({1e6 * wall / 2000:.1f} us a step, call included; '
          f'load {os.getloadavg()[0]:.2f})')


def test_parameter_validation(lockstep):
    h, _, _ = lockstep
    res = h.set_params(Pr=4e7)  # above Ps: Pd would be negative
    assert not res[0].successful and 'must exceed Pr' in res[0].reason
    res = h.set_params(init_pressure=3e7)  # |x1(0)| >= Pd
    assert not res[0].successful and 'Pd' in res[0].reason
    res = h.set_params(disturbance='bogus')
    assert not res[0].successful and 'disturbance' in res[0].reason
    res = h.set_params(theta=[1.0, 2.0])
    assert not res[0].successful and 'theta' in res[0].reason
    res = h.set_params(B=-1.0)  # outside the declared range
    assert not res[0].successful and 'out of range' in res[0].reason
    res = h.set_params(dt=2e-3)  # start-up only
    assert not res[0].successful and res[0].reason
    res = h.set_params(mode='realtime')
    assert not res[0].successful
    res = h.set_params(max_substeps=64, noise_pressure=0.0)
    assert all(r.successful for r in res)
    assert all(r.successful for r in h.set_params(max_substeps=96, noise_pressure=1e4))


def test_shutdown_summary_lockstep(lockstep):
    h, proc, summary = lockstep
    h.episode(20, _pd_law())
    proc.send_signal(signal.SIGINT)
    assert proc.wait(15.0) == 0
    out = proc.output()
    assert 'ehss_plant summary' in out
    s = json.loads(Path(summary).read_text())
    # counters since the last reset (the episode), and totals since start (the earlier tests' episodes)
    assert s['mode'] == 'lockstep' and s['ticks'] == 20 and s['bad_commands'] == 0 and s['resets'] >= 5
    tot = s['totals']
    assert tot['ticks'] > 20 and tot['bad_commands'] >= 3 and tot['lockstep_timeouts'] >= 2


def test_realtime_watchdog_resume_and_summary(context, tmp_path):
    summary = tmp_path / 'rt_summary.json'
    params_file = INSTALL / 'ehss_plant' / 'share' / 'ehss_plant' / 'config' / 'plant.yaml'
    assert params_file.is_file()
    args = ['--ros-args', '--params-file', str(params_file), *_ros_arg('watchdog_timeout', 0.1),
            *_ros_arg('diagnostics_period', 0.2), *_ros_arg('summary_path', str(summary))]
    proc = start_executable('ehss_plant', 'plant', args, lifetime=60.0)
    h = Harness(context, 'test_realtime_commander')
    try:
        h.wait_connected()
        # no command yet: the valve is held closed
        assert h.spin_until(lambda: len(h.states) > 50, 10.0)
        assert h.states[-1].valve_closed_by_watchdog and h.states[-1].current == 0.0
        # commands flow: valve follows them. Each state is answered as it arrives (as a controller does): a
        # command built from an older state would be refused as stale, and a stall of this test process
        # longer than the watchdog timeout closes the valve again, as it should
        n0 = len(h.states)
        h.law = lambda st: 1e-3
        assert h.spin_until(lambda: any(not st.valve_closed_by_watchdog and st.current == 1e-3
                                        and st.current_commanded == 1e-3 for st in h.states[n0:]), 5.0)
        # commands stop: after the timeout the valve closes and it is reported
        h.law = None
        h.states.clear()
        assert h.spin_until(lambda: h.states and h.states[-1].valve_closed_by_watchdog, 3.0)
        assert h.spin_until(lambda: h.states[-1].current == 0.0, 1.0)
        assert h.spin_until(lambda: any(int(d['watchdog_trips']) >= 1 and d['_level'] == DiagnosticStatus.WARN
                                        for d in h.diags), 3.0)
        # resume cleanly
        h.law = lambda st: -2e-3
        assert h.spin_until(lambda: not h.states[-1].valve_closed_by_watchdog
                            and h.states[-1].current == -2e-3, 5.0)
        # the watchdog timeout is a run-time parameter: 0 turns it off (last good command held) and back on
        assert all(r.successful for r in h.set_params(watchdog_timeout=0.0))
        h.law = None
        h.spin_until(lambda: False, 0.3)  # no commands for 3 timeouts
        assert not h.states[-1].valve_closed_by_watchdog and h.states[-1].current == -2e-3
        assert all(r.successful for r in h.set_params(watchdog_timeout=0.1))
        assert h.spin_until(lambda: h.states[-1].valve_closed_by_watchdog
                            and h.states[-1].current == 0.0, 3.0)
        # realtime rejects lockstep-only service calls with a reason
        r = h.call('step', steps=1, use_current=False, current=0.0)
        assert r.result.result == Result.RESULT_INCORRECT_STATE and 'lockstep' in r.result.error_message
        assert h.call('get_state').mode == 'realtime'
        # steps arrive in order without repeats (keep-last 10 may drop some while this process is busy)
        steps = [s.step for s in h.states]
        assert all(b > a for a, b in zip(steps, steps[1:], strict=False))
        d = h.diags[-1]
        assert float(d['achieved_rate_hz']) > 0 and math.isfinite(float(d['period_err_p99_us']))
    finally:
        h.close()
        proc.send_signal(signal.SIGINT)
        rc = proc.wait(15.0)
        proc.stop()
    assert rc == 0
    s = json.loads(summary.read_text())
    assert s['mode'] == 'realtime' and s['watchdog_trips'] >= 1 and s['ticks'] > 100
    assert s['period_err_p99_us'] is not None and s['period_err_max_us'] >= s['period_err_p50_us']


def test_invalid_startup_parameters_exit_with_reason(tmp_path):
    proc = start_executable('ehss_plant', 'plant', ['--ros-args', *_ros_arg('Pr', 4e7)], lifetime=30.0)
    rc = proc.wait(20.0)
    proc.stop()
    assert rc == 2 and 'must exceed Pr' in proc.output()
    proc = start_executable('ehss_plant', 'plant', ['--ros-args', *_ros_arg('B', -1.0)], lifetime=30.0)
    rc = proc.wait(20.0)
    proc.stop()
    assert rc == 2 and 'B' in proc.output()
    assert os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] == 'LOCALHOST'


def test_in_process_composition_matches_model(ros_context):
    """Plant + controller as two nodes in one process on one executor (PlantNode.spin_lockstep_in)."""
    from rclpy.parameter import Parameter

    from ehss_plant.plant_node import PlantNode
    context, executor = ros_context
    n = 200
    plant = PlantNode(context=context, parameter_overrides=[
        Parameter('mode', value='lockstep'), Parameter('max_steps', value=n),
        Parameter('disturbance', value='sine'), Parameter('dist_amplitude', value=0.01)])
    executor.add_node(plant)
    ctl = Node('test_inproc_ctl', namespace='/ehss', context=context)
    executor.add_node(ctl)
    pub = ctl.create_publisher(ValveCommand, 'valve_command', QoSProfile(depth=10))
    sent: dict[int, float] = {}
    states: list[PlantState] = []

    def answer(msg: PlantState) -> None:
        states.append(msg)
        u = 0.02 * (0.2 - msg.position)
        sent[msg.step] = u
        pub.publish(ValveCommand(step=msg.step, current=u))
    ctl.create_subscription(PlantState, 'plant_state', answer, QoSProfile(depth=10))
    t_end = time.monotonic() + 30.0
    def done() -> bool:
        return (plant.session.k >= n and not plant.session.waiting) or time.monotonic() > t_end
    plant.spin_lockstep_in(executor, context, should_stop=done)
    assert plant.session.k == n and plant.get_parameter('paused').value  # paused itself at max_steps
    spin_until(executor, lambda: any(s.step == n for s in states), 5.0)
    assert [s.step for s in states] == list(range(n + 1))
    params = PlantParams(disturbance='sine', dist_amplitude=0.01)
    X = m.run_ticks(params.initial_state(), np.array([sent[k] for k in range(n)]), 0.0, params.pack(),
                    np.zeros(n))
    assert states[-1].true_position == X[n, 2] and states[-1].true_position > 0.01
    # the answer to the final step n arrives while paused: counted as stale, not integrated
    assert spin_until(executor, lambda: plant.session.c['stale_commands'] >= 1, 5.0) and plant.session.k == n


def test_docs_parameter_tables_are_the_spec_tables():
    """docs/plant.md holds the parameter tables as ``TABLE.markdown()`` prints them."""
    from ehss_common.params import ParamTable
    from ehss_plant.param_specs import JOINT_TOPIC_SPECS, MODEL_SPECS, NODE_SPECS, PLANT_SPECS
    text = (Path(__file__).resolve().parents[1] / 'docs' / 'plant.md').read_text()
    assert ParamTable(PLANT_SPECS).markdown() in text, 'docs/plant.md: plant-model table is stale'
    assert ParamTable(NODE_SPECS).markdown() in text, 'docs/plant.md: node table is stale'
    assert ParamTable(MODEL_SPECS).markdown() in text, 'docs/plant.md: model table is stale'
    assert ParamTable(JOINT_TOPIC_SPECS).markdown() in text, 'docs/plant.md: joint-topic table is stale'

"""The plant node: ``ros2 run ehss_plant plant`` (node ``ehss_plant``, namespace ``/ehss``).

Thin wrapper around ``ehss_plant.model``: every tick calls ``model.plant_tick`` (the same kernel the
batch evaluator runs). Two modes (parameter ``mode``, start-up only):

- ``realtime``: absolute-deadline loop at 1/dt on the monotonic clock (sleep, optional final busy-wait,
  optional SCHED_FIFO / timer slack / CPU pinning); tick k -> k+1 is integrated at deadline k+1 holding
  the latest good command, which is the answer to state k when it arrived within the tick (computation
  delay neglected, as in the sampled-data model; a later answer is counted late); command watchdog;
  period-error, late/missing-command and CPU statistics on ``/diagnostics``.
- ``lockstep``: publishes ``/clock``, ``plant_state`` and ``joint_states`` of step k, integrates step k
  only after the ``valve_command`` with ``step == k`` arrives; timeouts are counted and reported.

The loop is hand-written on an rcl wait set (subscription + services); service and parameter requests
are dispatched through a SingleThreadedExecutor ``spin_once(0)`` from the same thread, so no locking is
needed. Bad commands (NaN/inf or ``|u| > command_limit``) are counted and not applied: the last good
command is held (in lockstep the bad command still answers step k). See docs/plant.md.
"""
from __future__ import annotations

import contextlib
import ctypes
import gc
import json
import math
import os
import sys
import time

import numpy as np
import rclpy
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from rcl_interfaces.msg import FloatingPointRange, IntegerRange, ParameterDescriptor, SetParametersResult
from rclpy.exceptions import ParameterException
from rclpy.executors import SingleThreadedExecutor
from rclpy.impl.implementation_singleton import rclpy_implementation as _rclpy
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import JointState

from ehss_msgs.msg import PlantState, Result, ValveCommand
from ehss_msgs.srv import GetPlantState, ResetPlant, SetPlantState, StepPlant

from . import model as m
from .param_specs import (
    ALL_SPECS,
    NODE_SPECS,
    PLANT_NAMES,
    PLANT_SPECS,
    Spec,
    check_value,
    params_from_values,
    validate_plant,
)
from .scenario import StreamCursor

_PR_SET_TIMERSLACK = 29
_STATS_RING = 600_000  # period errors kept for percentiles (10 min at 1 kHz)
# While running, services (ours + parameter services, ~10 entities) are polled this often instead of being
# in every wait: an rcl wait on them costs ~100 us here, more than the rest of a tick.
_SERVICE_POLL_NS = 5_000_000


def _descriptor(spec: Spec) -> ParameterDescriptor:
    d = ParameterDescriptor(description=spec.description, read_only=spec.read_only)
    if spec.choices:
        d.additional_constraints = 'one of: ' + ', '.join(spec.choices)
    elif isinstance(spec.default, bool) or spec.name == 'theta':
        pass
    elif isinstance(spec.default, int):
        d.integer_range = [IntegerRange(from_value=int(spec.lo), to_value=int(spec.hi), step=0)]
    elif isinstance(spec.default, float):
        d.floating_point_range = [FloatingPointRange(from_value=float(spec.lo), to_value=float(spec.hi),
                                                     step=0.0)]
    if spec.read_only:
        d.additional_constraints = (d.additional_constraints + '; ' if d.additional_constraints else '') + \
            'start-up only'
    return d


class _Stats:
    """Period-error ring buffer and counters."""

    def __init__(self) -> None:
        # written through once here, so its 4.8 MB are resident from the start (np.zeros maps pages lazily:
        # RSS then grew by 0.4 MB a minute for the first 10 minutes, which looks like a leak in a soak)
        self.err = np.full(_STATS_RING, 0.0)
        self.n = 0
        self.max_err = 0.0
        self.mark = 0  # n at the previous diagnostics report

    def add(self, e_s: float) -> None:
        self.err[self.n % _STATS_RING] = e_s
        self.n += 1
        if e_s > self.max_err:
            self.max_err = e_s

    def percentiles(self, since: int = 0) -> tuple[float, float, float]:
        lo = max(since, self.n - _STATS_RING)
        if self.n - lo <= 0:
            return (math.nan, math.nan, math.nan)
        idx = np.arange(lo, self.n) % _STATS_RING
        a = np.abs(self.err[idx])
        p50, p99 = np.percentile(a, [50, 99])
        return float(p50), float(p99), float(a.max())


class PlantNode(Node):
    """EHSS plant node (see module docstring)."""

    def __init__(self, **kwargs) -> None:
        kwargs.setdefault('namespace', '/ehss')
        super().__init__('ehss_plant', **kwargs)
        self._declare_all()
        values = {s.name: self._value(s.name) for s in PLANT_SPECS}
        node_values = {s.name: self._value(s.name) for s in NODE_SPECS}
        reason = validate_plant(values) or self._validate_node(node_values)
        if reason:
            raise ValueError(f'invalid ehss_plant parameters: {reason}')
        self.mode: str = self._value('mode')
        self.params = params_from_values(values)
        self.p = self.params.pack()
        self.dt_ns = int(round(self.params.dt * 1e9))
        self._cfg = {s.name: self._value(s.name) for s in NODE_SPECS}
        self.add_on_set_parameters_callback(self._on_set_parameters)
        self.add_post_set_parameters_callback(self._on_parameters_set)

        depth = int(self._cfg['qos_depth'])
        rel = ReliabilityPolicy.RELIABLE if self._cfg['qos_reliability'] == 'reliable' \
            else ReliabilityPolicy.BEST_EFFORT
        qos = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=depth, reliability=rel)
        self.pub_state = self.create_publisher(PlantState, 'plant_state', qos)
        self.pub_joint = self.create_publisher(JointState, 'joint_states', qos)
        self.pub_clock = self.create_publisher(Clock, '/clock', qos) if self.mode == 'lockstep' else None
        self.pub_diag = self.create_publisher(DiagnosticArray, '/diagnostics', 10)
        self.sub_cmd = self.create_subscription(ValveCommand, 'valve_command', self._on_command_msg, qos)
        self.create_service(ResetPlant, 'ehss_plant/reset', self._srv_reset)
        self.create_service(StepPlant, 'ehss_plant/step', self._srv_step)
        self.create_service(SetPlantState, 'ehss_plant/set_state', self._srv_set_state)
        self.create_service(GetPlantState, 'ehss_plant/get_state', self._srv_get_state)

        self._state_msg = PlantState()
        self._joint_msg = JointState(name=['piston'], position=[0.0], velocity=[0.0], effort=[0.0])
        self._clock_msg = Clock()
        self._seed_offset = 0
        self._reset_counters()
        self._reset_state()
        self._need_publish = True
        self._waiting = False
        self._wait_start = 0
        self._exchange = False
        self._chunk_future = None
        self._chunk_deadline = 0
        self._started = False
        self._sched = 'SCHED_OTHER'
        self.get_logger().info(
            f'mode={self.mode} dt={self.params.dt} n_sub={self.params.n_sub} seed={self.params.seed}')

    # ------------------------------------------------------------------ parameters
    def _declare_all(self) -> None:
        for spec in PLANT_SPECS + NODE_SPECS:
            self.declare_parameter(spec.name, spec.default, _descriptor(spec))

    def _value(self, name: str):
        v = self.get_parameter(name).value
        if name == 'theta' and v is not None:
            v = [float(a) for a in v]
        return v

    @staticmethod
    def _validate_node(values: dict) -> str:
        for name, v in values.items():
            reason = check_value(ALL_SPECS[name], v)
            if reason:
                return reason
        return ''

    def _on_set_parameters(self, params: list[Parameter]) -> SetParametersResult:
        changes = {}
        for prm in params:
            spec = ALL_SPECS.get(prm.name)
            if spec is None:
                continue
            if spec.read_only:
                return SetParametersResult(
                    successful=False, reason=f'{prm.name} can only be set at start-up (restart the node)')
            v = prm.value
            if spec.name == 'theta' and v is not None:
                v = list(v)
            if isinstance(spec.default, float) and isinstance(v, int) and not isinstance(v, bool):
                v = float(v)
            reason = check_value(spec, v)
            if reason:
                return SetParametersResult(successful=False, reason=reason)
            changes[prm.name] = v
        values = {n: self._value(n) for n in PLANT_NAMES}
        values.update({k: v for k, v in changes.items() if k in values})
        reason = validate_plant(values)
        if reason:
            return SetParametersResult(successful=False, reason=reason)
        return SetParametersResult(successful=True)

    def _on_parameters_set(self, params: list[Parameter]) -> None:
        names = {p.name for p in params}
        if names & set(PLANT_NAMES):
            self.params = params_from_values({n: self._value(n) for n in PLANT_NAMES})
            self.p = self.params.pack()
            self._streams = StreamCursor(self.params, self.params.seed + self._seed_offset)
        for n in names:
            if n in self._cfg:
                self._cfg[n] = self._value(n)
        if 'paused' in names and not self._cfg['paused']:
            self._need_publish = True
            if not self._cfg['autostart']:
                self._exchange = True  # without autostart, unpausing is what starts the exchange

    # ------------------------------------------------------------------ state
    def _reset_counters(self) -> None:
        self.stats = _Stats()
        self.c = dict(ticks=0, commands=0, bad_commands=0, late_commands=0, missing_commands=0,
                      stale_commands=0, watchdog_trips=0, lockstep_timeouts=0, overruns=0, skipped_ticks=0)

    def _reset_state(self) -> None:
        self.x = self.params.initial_state()
        self.k = 0
        self._streams = StreamCursor(self.params, self.params.seed + self._seed_offset)
        self.u_good = 0.0            # last accepted command [A]
        self.u_applied = 0.0
        self._last_good_ns = None    # monotonic time of the last good command (realtime watchdog)
        self._answered = -1          # highest step answered so far
        self._rt_published = False   # realtime: state k already published (then the next tick integrates)
        self._watchdog_closed = self.mode == 'realtime' and self._cfg['watchdog_timeout'] > 0.0

    def _fill_state(self) -> PlantState:
        x, k = self.x, self.k
        t = k * self.params.dt
        pos, vel, prs, acc, d, beta, b, bm = m.observe(t, x, self.p, self._streams.noise(k),
                                                       self._streams.d_rand(k))
        s = self._state_msg
        ns = k * self.dt_ns
        s.header.stamp.sec, s.header.stamp.nanosec = ns // 1_000_000_000, ns % 1_000_000_000
        s.step = k
        s.time = t
        s.position, s.velocity, s.load_pressure, s.acceleration = pos, vel, prs, acc
        s.current = float(x[3])
        s.current_commanded = self.u_good
        s.true_position, s.true_velocity, s.true_load_pressure = float(x[2]), float(x[1]), float(x[0])
        s.disturbance, s.load_stiffness, s.damping, s.bulk_modulus = d, beta, b, bm
        s.valve_closed_by_watchdog = self._watchdog_closed
        return s

    def _publish_state(self) -> None:
        """Publish plant_state first (the controller's critical path), then /clock and joint_states."""
        s = self._fill_state()
        self.pub_state.publish(s)
        if self.pub_clock is not None and self._cfg['publish_clock']:
            c = self._clock_msg.clock
            c.sec, c.nanosec = s.header.stamp.sec, s.header.stamp.nanosec
            self.pub_clock.publish(self._clock_msg)
        if self._cfg['publish_joint_states']:
            j = self._joint_msg
            j.header.stamp.sec, j.header.stamp.nanosec = s.header.stamp.sec, s.header.stamp.nanosec
            j.position[0] = s.position
            j.velocity[0] = s.velocity
            j.effort[0] = self.params.S * s.load_pressure
            self.pub_joint.publish(j)

    def _integrate(self, u: float) -> None:
        """Advance step k -> k+1 holding u (the jitted kernel; current limit inside)."""
        k = self.k
        self.x = m.plant_tick(self.x, u, k * self.params.dt, self.p, self._streams.d_rand(k))
        self.u_applied = u
        self.k = k + 1
        self.c['ticks'] += 1

    # ------------------------------------------------------------------ commands
    def _good(self, u: float) -> bool:
        return math.isfinite(u) and abs(u) <= self._cfg['command_limit']

    def _on_command_msg(self, msg: ValveCommand) -> None:
        self.c['commands'] += 1
        u = float(msg.current)
        good = self._good(u)
        if not good:
            self.c['bad_commands'] += 1
            if self.c['bad_commands'] <= 5 or self.c['bad_commands'] % 1000 == 0:
                self.get_logger().warning(f'bad command {u!r} for step {msg.step} rejected '
                                          f'(#{self.c["bad_commands"]}; holding {self.u_good})')
        if self.mode == 'lockstep':
            if self._waiting and msg.step == self.k:
                self._lockstep_answer(u, good)
            else:
                self.c['stale_commands'] += 1
            return
        # realtime: commands are taken at the deadline after state k was published; the answer to k is
        # on time, answers to earlier steps are late
        if msg.step < self.k:
            self.c['late_commands'] += 1
        if msg.step > self._answered:
            self._answered = int(msg.step)
        if good:
            self.u_good = u
            self._last_good_ns = time.monotonic_ns()
            if self._watchdog_closed:
                self._watchdog_closed = False
                if self.c['watchdog_trips'] > 0:
                    self.get_logger().info('commands resumed: valve reopened')

    # ------------------------------------------------------------------ services
    @staticmethod
    def _result(code: int, msg: str = '') -> Result:
        return Result(result=code, error_message=msg)

    def _controller_driving(self) -> bool:
        return (self.mode == 'lockstep' and not self._cfg['paused']
                and self.sub_cmd.get_publisher_count() > 0)

    def _srv_reset(self, req, resp):
        if req.scope not in (ResetPlant.Request.SCOPE_DEFAULT, ResetPlant.Request.SCOPE_STATE):
            resp.result = self._result(Result.RESULT_FEATURE_UNSUPPORTED, f'unknown scope {req.scope}')
            return resp
        self._seed_offset = int(req.seed_offset)
        self._reset_state()
        self._need_publish = True
        self._waiting = False
        self.get_logger().info(f'reset (seed {self.params.seed} + {self._seed_offset})')
        resp.result = self._result(Result.RESULT_OK)
        return resp

    def _srv_step(self, req, resp):
        if self.mode != 'lockstep':
            resp.result = self._result(Result.RESULT_INCORRECT_STATE,
                                       'step is only available in lockstep mode')
        elif self._controller_driving():
            resp.result = self._result(Result.RESULT_INCORRECT_STATE,
                                       'a controller drives the plant; set paused:=true first')
        elif req.steps < 1:
            resp.result = self._result(Result.RESULT_OPERATION_FAILED, 'steps must be >= 1')
        elif req.use_current and not self._good(float(req.current)):
            resp.result = self._result(Result.RESULT_OPERATION_FAILED,
                                       f'current {req.current} is not finite or exceeds command_limit')
        else:
            if req.use_current:
                self.u_good = float(req.current)
            for _ in range(int(req.steps)):
                self._integrate(self.u_good)
                self._publish_state()
            self._need_publish = True  # the exchange (if resumed) answers the present state
            self._waiting = False
            resp.result = self._result(Result.RESULT_OK)
        resp.step = self.k
        resp.state = self._fill_state()
        return resp

    def _srv_set_state(self, req, resp):
        pd = self.params.Pd
        vals = (req.position, req.velocity, req.load_pressure)
        if not all(math.isfinite(v) for v in vals):
            resp.result = self._result(Result.RESULT_OPERATION_FAILED, 'state values must be finite')
        elif abs(req.load_pressure) >= pd:
            resp.result = self._result(Result.RESULT_OPERATION_FAILED,
                                       f'|load_pressure| must be below Pd = {pd} Pa')
        elif self._controller_driving() and self._waiting:
            resp.result = self._result(Result.RESULT_INCORRECT_STATE,
                                       'a controller drives the plant; set paused:=true first')
        else:
            self.x = np.array([req.load_pressure, req.velocity, req.position, self.x[3]], dtype=np.float64)
            if req.reset_step:
                self.k = 0
            self._need_publish = True
            self._waiting = False
            resp.result = self._result(Result.RESULT_OK)
        resp.state = self._fill_state()
        return resp

    def _srv_get_state(self, req, resp):
        resp.result = self._result(Result.RESULT_OK)
        resp.state = self._fill_state()
        resp.mode = self.mode
        resp.waiting_for_command = bool(self.mode == 'lockstep' and self._waiting)
        return resp

    # ------------------------------------------------------------------ diagnostics / summary
    def summary(self) -> dict:
        """Statistics since start (period errors in microseconds)."""
        wall = time.monotonic() - self._t_start if self._started else 0.0
        cpu = time.process_time() - self._cpu_start if self._started else 0.0
        p50, p99, mx = self.stats.percentiles()
        return dict(mode=self.mode, step=self.k, wall_s=wall,
                    achieved_rate_hz=self.c['ticks'] / wall if wall else 0.0,
                    period_err_p50_us=p50 * 1e6, period_err_p99_us=p99 * 1e6, period_err_max_us=mx * 1e6,
                    cpu_percent=100.0 * cpu / wall if wall else 0.0, sched=self._sched,
                    valve_closed_by_watchdog=bool(self._watchdog_closed), **self.c)

    def _diagnostics(self) -> None:
        now = time.monotonic()
        cpu = time.process_time()
        dwall = now - self._diag_t
        p50, p99, mx = self.stats.percentiles(self.stats.mark)
        ticks = self.c['ticks'] - self._diag_ticks
        vals = {
            'mode': self.mode, 'step': self.k,
            'achieved_rate_hz': ticks / dwall if dwall > 0 else 0.0,
            'period_err_p50_us': p50 * 1e6, 'period_err_p99_us': p99 * 1e6, 'period_err_max_us': mx * 1e6,
            'cpu_percent': 100.0 * (cpu - self._diag_cpu) / dwall if dwall > 0 else 0.0,
            'sched': self._sched, 'valve_closed_by_watchdog': self._watchdog_closed,
            'waiting_for_command': self._waiting, **self.c,
        }
        problems = []
        if self._watchdog_closed and self.mode == 'realtime':
            problems.append('valve closed by watchdog (no commands)')
        if self.c['lockstep_timeouts'] > self._diag_timeouts:
            problems.append('lockstep command timeout')
        if self.c['bad_commands'] > self._diag_bad:
            problems.append('bad commands rejected')
        st = DiagnosticStatus(name=f'{self.get_name()}: plant loop',
                              hardware_id=self.get_fully_qualified_name(),
                              level=DiagnosticStatus.WARN if problems else DiagnosticStatus.OK,
                              message='; '.join(problems) if problems else f'{self.mode} ok')
        st.values = [KeyValue(key=k, value=(f'{v:.3f}' if isinstance(v, float) else str(v)))
                     for k, v in vals.items()]
        arr = DiagnosticArray(status=[st])
        arr.header.stamp = self.get_clock().now().to_msg()
        self.pub_diag.publish(arr)
        self.stats.mark = self.stats.n
        self._diag_t, self._diag_cpu, self._diag_ticks = now, cpu, self.c['ticks']
        self._diag_timeouts, self._diag_bad = self.c['lockstep_timeouts'], self.c['bad_commands']

    # ------------------------------------------------------------------ loop plumbing
    def _make_waitset(self, stack: contextlib.ExitStack, context) -> None:
        stack.enter_context(self.sub_cmd.handle)
        self._srv_handles = []
        for srv in self.services:
            stack.enter_context(srv.handle)
            self._srv_handles.append(srv.handle)
        stack.enter_context(context.handle)
        self._ws = _rclpy.WaitSet(1, 0, 0, 0, len(self._srv_handles), 0, context.handle)
        self._ws_srv = _rclpy.WaitSet(0, 0, 0, 0, len(self._srv_handles), 0, context.handle)
        self._ws_sub = _rclpy.WaitSet(1, 0, 0, 0, 0, 0, context.handle)

    def _wait(self, timeout_ns: int) -> tuple[bool, bool]:
        ws = self._ws
        ws.clear_entities()
        ws.add_subscription(self.sub_cmd.handle)
        for h in self._srv_handles:
            ws.add_service(h)
        ws.wait(timeout_ns)
        return bool(ws.get_ready_entities('subscription')), bool(ws.get_ready_entities('service'))

    def _wait_sub(self, timeout_ns: int) -> bool:
        ws = self._ws_sub
        ws.clear_entities()
        ws.add_subscription(self.sub_cmd.handle)
        ws.wait(timeout_ns)
        return bool(ws.get_ready_entities('subscription'))

    def _services_ready(self) -> bool:
        ws = self._ws_srv
        ws.clear_entities()
        for h in self._srv_handles:
            ws.add_service(h)
        ws.wait(0)
        return bool(ws.get_ready_entities('service'))

    def _take_commands(self) -> None:
        h, t, raw = self.sub_cmd.handle, self.sub_cmd.msg_type, self.sub_cmd.raw
        while True:
            r = h.take_message(t, raw)
            if r is None:
                return
            self._on_command_msg(r[0])

    def _dispatch_services(self, executor) -> None:
        for _ in range(20):
            executor.spin_once(timeout_sec=0.0)
            if not self._services_ready():
                return

    def warm_up(self) -> None:
        """Load/compile the jitted kernels before the first deadline (no state change), then move every
        object alive now (numba, numpy, rclpy: ~10^5 objects) out of the garbage collector's reach, so a
        full collection during the loop costs microseconds, not tens of milliseconds."""
        m.plant_tick(self.x, 0.0, 0.0, self.p, 0.0)
        self._fill_state()
        gc.collect()
        gc.freeze()

    def _start_clock(self) -> None:
        self._started = True
        self._t_start = time.monotonic()
        self._cpu_start = time.process_time()
        self._diag_t, self._diag_cpu, self._diag_ticks = self._t_start, self._cpu_start, 0
        self._diag_timeouts = self._diag_bad = 0

    def _apply_realtime_settings(self) -> None:
        cpu = int(self._cfg['rt_cpu'])
        if cpu >= 0:
            try:
                os.sched_setaffinity(0, {cpu})
            except OSError as e:
                self.get_logger().warning(f'cannot pin to CPU {cpu}: {e}')
        slack = int(self._cfg['rt_timer_slack_ns'])
        if slack > 0:
            libc = ctypes.CDLL(None, use_errno=True)
            if libc.prctl(_PR_SET_TIMERSLACK, ctypes.c_ulong(slack), 0, 0, 0) != 0:
                self.get_logger().warning('cannot set timer slack')
        if self._cfg['rt_sched_fifo']:
            try:
                os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(int(self._cfg['rt_priority'])))
                self._sched = f'SCHED_FIFO:{int(self._cfg["rt_priority"])}'
            except (OSError, PermissionError) as e:
                self.get_logger().warning(f'SCHED_FIFO refused ({e}); running SCHED_OTHER')

    # ------------------------------------------------------------------ loops
    def run(self, executor, context=None) -> None:
        """Run the selected loop until the context shuts down."""
        context = context or self.context
        self.warm_up()
        with contextlib.ExitStack() as stack:
            self._make_waitset(stack, context)
            self._start_clock()
            try:
                if self.mode == 'realtime':
                    self._run_realtime(executor, context)
                else:
                    self._run_lockstep(executor, context)
            except Exception as e:  # noqa: BLE001 - shutdown races surface as rcl errors
                if context.ok():
                    raise
                self.get_logger().debug(f'loop ended by shutdown: {e}')

    def _run_realtime(self, executor, context) -> None:
        self._apply_realtime_settings()
        period = self.dt_ns
        busy = int(self._cfg['rt_busy_wait_us']) * 1000
        diag_ns = int(self._cfg['diagnostics_period'] * 1e9)
        mono = time.monotonic_ns
        deadline = mono() + period
        next_diag = deadline + diag_ns
        next_srv = deadline
        stats_from = deadline + int(self._cfg['stats_warmup'] * 1e9)
        self._rt_published = False
        while context.ok():
            now = mono()
            wait = deadline - now
            if wait > busy:
                time.sleep((wait - busy) * 1e-9)
            while mono() < deadline:
                pass
            wake = mono()
            if wake >= stats_from:
                self.stats.add((wake - deadline) * 1e-9)
            if wake - deadline > period:
                self.c['overruns'] += 1
            # commands that arrived since state k was published (the answer to k, if in time)
            self._take_commands()
            published = self._rt_published  # False after start or reset: state k not yet published
            if published and self._answered < self.k:
                self.c['missing_commands'] += 1
            # watchdog (timeout may be changed at run time)
            wd = self._cfg['watchdog_timeout']
            if wd > 0.0:
                stale = self._last_good_ns is None or (wake - self._last_good_ns) > wd * 1e9
                if stale and not self._watchdog_closed:
                    self._watchdog_closed = True
                    self.c['watchdog_trips'] += 1
                    self.get_logger().warning(f'no good command for {wd} s: valve closed (u = 0)')
            elif self._watchdog_closed:
                self._watchdog_closed = False  # watchdog switched off: hold the last good command again
            u = 0.0 if self._watchdog_closed else self.u_good
            # tick k -> k+1 is integrated at its end, with the answer to state k when it arrived within
            # the tick (computation delay neglected, as in the sampled-data model); then publish k+1
            if published:
                self._integrate(u)
            self._publish_state()
            self._rt_published = True
            if wake >= next_srv:
                next_srv = wake + _SERVICE_POLL_NS
                if self._services_ready():
                    self._dispatch_services(executor)
            if wake >= next_diag:
                self._diagnostics()
                next_diag = wake + diag_ns
                busy = int(self._cfg['rt_busy_wait_us']) * 1000
            deadline += period
            behind = (mono() - deadline) // period
            if behind > self._cfg['max_catch_up']:
                deadline += (behind + 1) * period
                self.c['skipped_ticks'] += int(behind + 1)

    def _publish_next(self) -> None:
        """Lockstep: publish the present step k and start waiting for its command."""
        self._need_publish = False
        self._exchange = True
        self._publish_state()
        if self._cfg['max_steps'] and self.k >= self._cfg['max_steps']:
            self._waiting = False
            self.set_parameters([Parameter('paused', Parameter.Type.BOOL, True)])
            self.get_logger().info(f'reached max_steps = {self.k}: paused')
            return
        self._waiting = True
        self._wait_start = time.monotonic_ns()
        fut = self._chunk_future
        if fut is not None and self._wait_start >= self._chunk_deadline and not fut.done():
            fut.set_result(None)  # spin_lockstep_in: end this executor chunk

    def _lockstep_answer(self, u: float, good: bool) -> None:
        """Lockstep: the command answering step k arrived: integrate k -> k+1 and publish k+1."""
        if good:
            self.u_good = u
        self._waiting = False
        self._integrate(self.u_good)
        if not self._cfg['paused']:
            self._publish_next()
        else:
            self._need_publish = True

    def _lockstep_idle(self) -> bool:
        return self._cfg['paused'] or (not getattr(self, '_exchange', False) and not self._matched())

    def _lockstep_housekeeping(self, now: int) -> int:
        """Start/republish/timeout handling; returns ns until the next timeout check is due."""
        if self._lockstep_idle():
            self._waiting = False
            return 50_000_000
        if self._need_publish:
            self._publish_next()
            if not self._waiting:
                return 50_000_000
        if not self._waiting:
            return 50_000_000
        timeout_ns = int(self._cfg['lockstep_timeout'] * 1e9)
        remaining = self._wait_start + timeout_ns - now
        if remaining > 0:
            return min(remaining, 100_000_000)
        self.c['lockstep_timeouts'] += 1
        n = self.c['lockstep_timeouts']
        action = self._cfg['lockstep_on_timeout']
        if n <= 5 or n % 100 == 0:
            self.get_logger().warning(f'lockstep: no command for step {self.k} within '
                                      f'{self._cfg["lockstep_timeout"]} s (#{n}; {action})')
        if action == 'hold':
            self._lockstep_answer(self.u_good, True)
        else:
            self._publish_next()
        return min(timeout_ns, 100_000_000)

    def _run_lockstep(self, executor, context) -> None:
        diag_ns = int(self._cfg['diagnostics_period'] * 1e9)
        mono = time.monotonic_ns
        next_diag = mono() + diag_ns
        next_srv = 0
        while context.ok():
            now = mono()
            if now >= next_diag:
                self._diagnostics()
                next_diag = now + diag_ns
            wait_ns = self._lockstep_housekeeping(now)
            if not self._waiting:
                # idle (paused / no controller yet): services are answered at once
                sub_ready, srv_ready = self._wait(wait_ns)
                if sub_ready:
                    self._take_commands()
                if srv_ready:
                    self._dispatch_services(executor)
                continue
            if now >= next_srv:
                next_srv = now + _SERVICE_POLL_NS
                if self._services_ready():
                    self._dispatch_services(executor)
                    continue
            if self._wait_sub(min(wait_ns, max(next_srv - now, 0))):
                self._take_commands()

    def spin_lockstep_in(self, executor, context=None, should_stop=None, chunk_s: float = 0.02) -> None:
        """Lockstep driven by an executor that also spins other nodes (e.g. a controller in this process).

        Same callbacks and step logic as ``run``: the command callback integrates and publishes the next
        step, so the executor runs whole exchanges by itself. It is spun in chunks of at most ``chunk_s``
        with ``spin_until_future_complete`` (an EventsExecutor then handles every event in C++; its
        ``spin()`` would never return, and ``spin_once`` per event halves the rate); start-up, timeouts,
        diagnostics and ``should_stop()`` are checked between chunks.
        """
        if self.mode != 'lockstep':
            raise RuntimeError('spin_lockstep_in needs mode lockstep')
        from rclpy.task import Future
        context = context or self.context
        self.warm_up()
        self._start_clock()
        chunk_ns = int(chunk_s * 1e9)
        diag_ns = int(self._cfg['diagnostics_period'] * 1e9)
        mono = time.monotonic_ns
        next_diag = mono() + diag_ns
        while context.ok() and not (should_stop and should_stop()):
            now = mono()
            if now >= next_diag:
                self._diagnostics()
                next_diag = now + diag_ns
            wait_ns = self._lockstep_housekeeping(now)
            timeout_ns = max(min(wait_ns, chunk_ns), 100_000)
            # an EventsExecutor busy with events never times out: the step path completes the future
            self._chunk_future, self._chunk_deadline = Future(), now + timeout_ns
            executor.spin_until_future_complete(self._chunk_future, timeout_sec=timeout_ns * 1e-9)
            self._chunk_future = None

    def _matched(self) -> bool:
        return (self._cfg['autostart'] and self.sub_cmd.get_publisher_count() > 0
                and self.pub_state.get_subscription_count() > 0)


def main(argv: list[str] | None = None) -> int:
    """Start the node and run its loop until SIGINT/SIGTERM; print (and optionally save) a summary."""
    rclpy.init(args=argv if argv is not None else sys.argv)
    node = None
    try:
        node = PlantNode()
        executor = SingleThreadedExecutor()
        executor.add_node(node)
        node.run(executor)
    except KeyboardInterrupt:
        pass
    except (ValueError, ParameterException) as e:  # bad start-up parameters (range, type): say why
        print(f'ehss_plant: {e}', file=sys.stderr, flush=True)
        return 2
    finally:
        if node is not None:
            summ = {k: (None if isinstance(v, float) and not math.isfinite(v) else v)
                    for k, v in node.summary().items()}
            print('ehss_plant summary: ' + json.dumps(summ), flush=True)
            path = node._cfg.get('summary_path')
            if path:
                with open(path, 'w') as fh:
                    json.dump(summ, fh, indent=1)
            node.destroy_node()
        rclpy.try_shutdown()
    return 0


if __name__ == '__main__':
    sys.exit(main())

"""The plant node: ``ros2 run ehss_plant plant`` (node ``ehss_plant``, namespace ``/ehss``).

A thin wrapper around ``PlantSession`` (``session.py``: state, streams, command rules, watchdog, lockstep
flags, delay queue, counters), which calls the same jitted kernels as the batch evaluator. This file owns
the loop, the messages, the services and the reports. Two modes (parameter ``mode``, start-up only):

- ``realtime``: an absolute-deadline loop at 1/dt on CLOCK_MONOTONIC (sleep, optional final busy-wait,
  optional SCHED_FIFO / timer slack / CPU pinning). At deadline k+1 it takes the commands that arrived,
  ends tick k (on time / late / missing accounting, watchdog), integrates k -> k+1 and publishes state
  k+1 first thing after. Statistics on ``/diagnostics`` and in the shutdown summary.
- ``lockstep``: publishes ``plant_state`` (then ``/clock`` and ``joint_states``) of step k and integrates
  k -> k+1 when the command answering k arrives; timeouts are counted and reported.

The per-tick path publishes pre-serialized CDR (``ehss_common.wire`` layouts, ``publish_raw``) and takes
the commands as raw bytes; the loop waits on its own rcl wait set (``ehss_common.rcl``) and dispatches
service and parameter requests through an executor ``spin_once(0)`` from the same thread every 5 ms while
running (at once while idle), so no locking is needed.

``header.stamp``: lockstep = plant time k*dt (the same instant as ``/clock``: sim time); realtime = the
ROS system-clock time of the deadline at which the state was sampled (``time`` keeps the plant time
k*dt). ``attach_controller`` runs a controller in this process (the composed rig): each published state
is answered by a direct call instead of over DDS. See docs/plant.md.
"""
from __future__ import annotations

import contextlib
import math
import os
import sys
import time

import numpy as np
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from rclpy.node import Node
from rclpy.parameter import Parameter
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import JointState

from ehss_common import wire
from ehss_common.graph import PublisherWatch
from ehss_common.node_main import run_node
from ehss_common.parameters import declare, watch
from ehss_common.qos import lab_qos_from, lab_sub_qos_from, latched_qos
from ehss_common.rcl import RawPublisher, WaitSet
from ehss_common.realtime import JitLedger, apply_settings, freeze_heap, sleep_until
from ehss_common.stats import Ring
from ehss_common.throttle import Throttle
from ehss_msgs.msg import PlantState, Result, ValveCommand
from ehss_msgs.srv import GetPlantState, ResetPlant, SetPlantState, StepPlant

from . import model as m
from .param_specs import NODE_SPECS, PLANT_NAMES, TABLE, params_from_values
from .session import ANSWER, APPLY_REALTIME, BAD_ANSWER, FUTURE, PlantSession

_SERVICE_POLL_NS = 5_000_000   # services while running: an rcl wait on ~10 services costs ~100 us here
_PUB_RING = 8192               # publish times of the last states (for the round-trip latency)


class PlantNode(Node):
    """EHSS plant node (see module docstring)."""

    def __init__(self, composed: bool = False, **kwargs) -> None:
        """``composed``: the controller runs in this process (``attach_controller``); no valve_command
        subscription (the rig's own commands would come back over DDS as stale answers)."""
        kwargs.setdefault('namespace', '/ehss')
        super().__init__('ehss_plant', **kwargs)
        values = declare(self, TABLE)
        self.mode: str = values['mode']
        self._plant_values = {n: values[n] for n in PLANT_NAMES}
        self._cfg = {s.name: values[s.name] for s in NODE_SPECS}
        cfg = self._cfg
        # plant model and command paths beyond the built-in ones (model:=fmu: fmu_node.py; joint_state_topic:
        # joint_state_topic.py): each is called at the hooks below (published, take, after_tick, reports)
        self.extensions: list = []
        self.fmu = None
        make_session = PlantSession
        if values['model'] == 'fmu':
            from .fmu_node import FmuIO
            self.fmu = FmuIO(self, values)   # refused: StartupError with the reason (exit 2)
            self.extensions.append(self.fmu)
            make_session = self.fmu.make_session
        self.session = make_session(params_from_values(self._plant_values), mode=self.mode,
                                    command_limit=cfg['command_limit'],
                                    delay_ticks=cfg['command_delay_ticks'], timing=cfg['command_timing'],
                                    watchdog_timeout=cfg['watchdog_timeout'],
                                    max_command_age=cfg['max_command_age'])
        self.summary_path = cfg['summary_path']
        watch(self, TABLE, on_change=self._on_parameters_set)
        qos = lab_qos_from(cfg)
        self.pub_state = self.create_publisher(PlantState, 'plant_state', qos)
        self.pub_joint = self.create_publisher(JointState, 'joint_states', qos)
        self.pub_clock = self.create_publisher(Clock, '/clock', qos) if self.mode == 'lockstep' else None
        self.pub_diag = self.create_publisher(DiagnosticArray, '/diagnostics', 10)
        self.pub_ready = self.create_publisher(DiagnosticStatus, 'ready', latched_qos())
        self.sub_cmd = None if composed else self.create_subscription(
            ValveCommand, 'valve_command', self._on_command_bytes, lab_sub_qos_from(cfg), raw=True)
        self._subs = [] if composed else [self.sub_cmd]
        if values['joint_state_topic'] and not composed:
            from .joint_state_topic import JointStateTopic
            self.extensions.append(JointStateTopic(self, values, qos))
        self.create_service(ResetPlant, 'ehss_plant/reset', self._srv_reset)
        self.create_service(StepPlant, 'ehss_plant/step', self._srv_step)
        self.create_service(SetPlantState, 'ehss_plant/set_state', self._srv_set_state)
        self.create_service(GetPlantState, 'ehss_plant/get_state', self._srv_get_state)
        self._answer = None            # composed rig: callable(step, t, pos, vel, prs, sec, nsec) -> u
        self._extra_services: list = []
        self._raw: dict[str, RawPublisher] = {}
        self.loop = LoopStats()
        self.jit = JitLedger([m])
        self._started = False
        self.stop_requested = False   # SIGINT/SIGTERM: the loop ends after the tick it is in
        self.resets = 0
        self._sched = 'SCHED_OTHER'
        self._refused: list[str] = []
        self._wall_offset = time.time_ns() - time.monotonic_ns()
        self._deadline_ns = time.monotonic_ns()   # realtime: deadline of the tick running now
        self._last_obs: tuple = ()
        self._ready_msg = None
        self.ready_hooks: list = []
        self._chunk_future = None
        # other publishers of this plant's own topics, checked every diagnostics period
        self.pub_watch = PublisherWatch(self, (self.pub_state, self.pub_joint),
                                        'a second plant (or a replay) in this namespace? its states '
                                        'interleave with these')
        self.get_logger().info(f'mode={self.mode} dt={self.session.dt} '
                               f'tolerance={self.session.params.tolerance:g} seed={self.session.params.seed}')

    # ------------------------------------------------------------------ parameters
    def _on_parameters_set(self, changed: dict) -> None:
        s = self.session
        if set(changed) & set(PLANT_NAMES):
            self._plant_values.update({n: v for n, v in changed.items() if n in self._plant_values})
            s.set_params(params_from_values(self._plant_values))
        self._cfg.update({n: v for n, v in changed.items() if n in self._cfg})
        cfg = self._cfg
        s.command_limit = float(cfg['command_limit'])
        s.watchdog_timeout = float(cfg['watchdog_timeout'])
        s.max_command_age = int(cfg['max_command_age'])
        s.timing = cfg['command_timing']
        if 'command_delay_ticks' in changed:
            s.set_delay(cfg['command_delay_ticks'])
        self.summary_path = cfg['summary_path']
        if 'paused' in changed and not cfg['paused']:
            s.need_publish = True
            if not cfg['autostart']:
                s.exchange = True  # without autostart, unpausing is what starts the exchange

    # ------------------------------------------------------------------ messages
    def _stamp(self) -> tuple[int, int]:
        s = self.session
        if self.mode == 'lockstep':
            return wire.stamp(s.k * s.dt_ns)
        return wire.stamp(self._deadline_ns + self._wall_offset)

    def publish_state(self) -> tuple:
        """Publish plant_state first (the controller's critical path), then /clock and joint_states.
        Returns the sample (``PlantSession.sample``) and its stamp."""
        s = self.session
        sample = s.sample()
        self._last_obs = sample
        sec, nsec = self._stamp()
        self.loop.published(s.k, self._deadline_ns + s.dt_ns + self._wall_offset)
        self._pub('state', self.pub_state)(wire.PLANT_STATE.pack(sec, nsec, *sample))
        cfg = self._cfg
        if self.pub_clock is not None and cfg['publish_clock']:
            self._pub('clock', self.pub_clock)(wire.CLOCK.pack(sec, nsec))
        if cfg['publish_joint_states'] and s.k % cfg['joint_states_divider'] == 0:
            self._pub('joint', self.pub_joint)(wire.JOINT_STATE.pack(sec, nsec, sample[2], sample[3],
                                                                     s.params.S * sample[4]))
        for ext in self.extensions:
            ext.published(sample, sec, nsec)
        return sample, sec, nsec

    def joint_states_due(self, k: int) -> bool:
        """joint_states goes out with state ``k`` (``publish_joint_states``, every ``joint_states_divider``-th
        step)."""
        return bool(self._cfg['publish_joint_states']) and k % self._cfg['joint_states_divider'] == 0

    def _pub(self, key: str, publisher):
        raw = self._raw.get(key)
        if raw is None:   # outside the loop (services before the loop starts): rclpy's publish
            return publisher.publish
        return raw.publish

    def _on_command_bytes(self, data: bytes) -> None:
        """Executor path (``spin_lockstep_in``): a command arrived as raw CDR."""
        self._command(data, None)

    def _command(self, data: bytes, info: dict | None) -> None:
        _sec, _nsec, step, u, _r, _sat = wire.VALVE_COMMAND.unpack_any(data)
        s = self.session
        if info is not None:
            self.loop.command_info(step, info, self.mode == 'realtime')
        if self.mode == 'lockstep':
            bad0 = s.c['bad_commands']
            kind = s.ls_command(step, u)
            if s.c['bad_commands'] != bad0:
                self._log_bad(step, u)
            if kind in (ANSWER, BAD_ANSWER):
                self._after_answer()
            return
        arrival = time.monotonic_ns() if info is None else info['received_timestamp'] - self._wall_offset
        was_closed = s.watchdog_closed
        kind, good = s.rt_command(step, u, arrival)
        if not APPLY_REALTIME[kind]:
            self._log_refused(kind, step)
        if not good:
            self._log_bad(step, u)
        elif was_closed and not s.watchdog_closed and s.c['watchdog_trips'] > 0:
            note = self._throttle('resumed')
            if note is not None:
                self.get_logger().info(f'commands resumed: valve reopened by the answer to step {step} at '
                                       f'step {s.k} ({s.k - step} ticks old, u = {u:.6g} A){note}')

    def _throttle(self, key: str) -> str | None:
        """One ``Throttle`` per repeated message (first 5, then one line a second with a count)."""
        t = self.__dict__.setdefault('_throttles', {}).get(key)
        if t is None:
            t = self._throttles[key] = Throttle()
        return t()

    def _log_bad(self, step: int, u: float) -> None:
        n = self.session.c['bad_commands']
        note = self._throttle('bad')
        if note is not None:
            self.get_logger().warning(f'bad command {u!r} for step {step} rejected '
                                      f'(#{n}; holding {self.session.u_good}){note}')

    def _log_refused(self, kind: str, step: int) -> None:
        s = self.session
        n = s.c['refused_commands']
        note = self._throttle('refused')
        if note is not None:
            age = (f'{step - s.k} ticks ahead' if kind == FUTURE else
                   f'{s.k - step} ticks old, max_command_age = {s.max_command_age}')
            self.get_logger().warning(f'refused {kind} command for step {step} at step {s.k} ({age}): not '
                                      f'applied (#{n}; holding {s.u_good}){note}')

    # ------------------------------------------------------------------ services
    @staticmethod
    def _result(code: int, msg: str = '') -> Result:
        return Result(result=code, error_message=msg)

    def _state_msg(self) -> PlantState:
        from rclpy.serialization import deserialize_message
        sec, nsec = self._stamp()
        return deserialize_message(wire.PLANT_STATE.pack(sec, nsec, *self.session.sample()), PlantState)

    def _controller_driving(self) -> bool:
        return (self.mode == 'lockstep' and not self._cfg['paused']
                and (self._answer is not None or self._publishers_of_commands() > 0))

    def _srv_reset(self, req, resp):
        if req.scope not in (ResetPlant.Request.SCOPE_DEFAULT, ResetPlant.Request.SCOPE_STATE):
            resp.result = self._result(Result.RESULT_FEATURE_UNSUPPORTED, f'unknown scope {req.scope}')
            return resp
        self.session.reset(int(req.seed_offset))
        self.session.reset_counters()   # statistics are per episode: from this reset on
        self.loop.clear()
        self.resets += 1
        if self._started:
            self._start_clock()
        self.get_logger().info(f'reset (seed {self.session.params.seed} + {self.session.seed_offset})')
        resp.result = self._result(Result.RESULT_OK)
        return resp

    def _srv_step(self, req, resp):
        s = self.session
        if self.mode != 'lockstep':
            resp.result = self._result(Result.RESULT_INCORRECT_STATE,
                                       'step is only available in lockstep mode')
        elif self._controller_driving():
            resp.result = self._result(Result.RESULT_INCORRECT_STATE,
                                       'a controller drives the plant; set paused:=true first')
        elif req.steps < 1:
            resp.result = self._result(Result.RESULT_OPERATION_FAILED, 'steps must be >= 1')
        elif req.steps > self._cfg['max_step_request']:
            resp.result = self._result(
                Result.RESULT_OPERATION_FAILED,
                f'steps {req.steps} exceeds max_step_request = {self._cfg["max_step_request"]} (a call '
                "blocks the plant's services while it runs): split it into several calls or raise "
                'max_step_request')
        elif req.use_current and not s.good(float(req.current)):
            resp.result = self._result(Result.RESULT_OPERATION_FAILED,
                                       f'current {req.current} is not finite or exceeds command_limit')
        else:
            if req.use_current:
                s.u_good = float(req.current)
            for _ in range(int(req.steps)):
                s.integrate(s.u_good)
                self.publish_state()
            s.need_publish = True  # the exchange (if resumed) answers the present state
            s.waiting = False
            resp.result = self._result(Result.RESULT_OK)
        resp.step = s.k
        resp.state = self._state_msg()
        return resp

    def _srv_set_state(self, req, resp):
        s = self.session
        pd = s.params.Pd
        if not all(math.isfinite(v) for v in (req.position, req.velocity, req.load_pressure)):
            resp.result = self._result(Result.RESULT_OPERATION_FAILED, 'state values must be finite')
        elif abs(req.load_pressure) >= pd:
            resp.result = self._result(Result.RESULT_OPERATION_FAILED,
                                       f'|load_pressure| must be below Pd = {pd} Pa')
        elif self._controller_driving() and s.waiting:
            resp.result = self._result(Result.RESULT_INCORRECT_STATE,
                                       'a controller drives the plant; set paused:=true first')
        elif getattr(s, 'set_state_refusal', ''):
            resp.result = self._result(Result.RESULT_FEATURE_UNSUPPORTED, s.set_state_refusal)
        else:
            s.set_state(req.position, req.velocity, req.load_pressure, req.reset_step)
            resp.result = self._result(Result.RESULT_OK)
        resp.state = self._state_msg()
        return resp

    def _srv_get_state(self, req, resp):
        resp.result = self._result(Result.RESULT_OK)
        resp.state = self._state_msg()
        resp.mode = self.mode
        resp.waiting_for_command = bool(self.mode == 'lockstep' and self.session.waiting)
        return resp

    # ------------------------------------------------------------------ reports
    def summary(self) -> dict:
        """Statistics since the last reset (or the loop's start); period errors, latencies in us."""
        s = self.session
        wall = time.monotonic() - self._t_start if self._started else 0.0
        cpu = time.process_time() - self._cpu_start if self._started else 0.0
        c = s.c
        pe = self.loop.period.summary(1e6, absolute=True)
        out = dict(mode=self.mode, step=s.k, wall_s=wall, achieved_rate_hz=c['ticks'] / wall if wall else 0.0,
                   period_err_p50_us=pe['p50'], period_err_p99_us=pe['p99'], period_err_max_us=pe['max'],
                   cpu_percent=100.0 * cpu / wall if wall else 0.0,
                   cpu_us_per_tick=1e6 * cpu / c['ticks'] if c['ticks'] else None, sched=self._sched,
                   rt_refused=self._refused, command_timing=s.timing, command_delay_ticks=s.delay_ticks,
                   resets=self.resets, totals=s.totals(), publisher_conflicts=self.pub_watch.conflicts,
                   other_publishers=PublisherWatch.lines(self.pub_watch.found),
                   valve_closed_by_watchdog=bool(s.watchdog_closed), **c)
        if self.mode == 'realtime':
            out['on_time_fraction'] = c['on_time_commands'] / c['ticks'] if c['ticks'] else None
            out['accounting_consistent'] = s.consistent()
        out['latency_us'] = self.loop.latency_summary()
        for ext in self.extensions:
            out.update(ext.summary())
        out['jit_compiled_after_ready'] = self.jit.compiled_since() if self._started else {}
        return out

    def _diagnostics(self) -> None:
        s = self.session
        now = time.monotonic()
        cpu = time.process_time()
        dwall = now - self._diag_t
        c = s.c
        pe = self.loop.period.summary(1e6, since=self.loop.period.mark, absolute=True)
        vals = {
            'mode': self.mode, 'step': s.k,
            'achieved_rate_hz': (c['ticks'] - self._diag_ticks) / dwall if dwall > 0 else 0.0,
            'period_err_p50_us': pe['p50'], 'period_err_p99_us': pe['p99'], 'period_err_max_us': pe['max'],
            'cpu_percent': 100.0 * (cpu - self._diag_cpu) / dwall if dwall > 0 else 0.0,
            'sched': self._sched, 'valve_closed_by_watchdog': s.watchdog_closed,
            'waiting_for_command': s.waiting, **c,
        }
        conflicts = PublisherWatch.lines(self.pub_watch.check())   # ERROR on /diagnostics while any
        vals['publisher_conflicts'] = self.pub_watch.conflicts
        ext_warnings: list[str] = []
        for ext in self.extensions:   # FMU / joint-state topic: their errors count as ERROR
            errors, warnings = ext.problems()
            conflicts, ext_warnings = conflicts + errors, ext_warnings + warnings
            vals.update(ext.summary())
        problems = conflicts + self._warnings(c) + ext_warnings
        level = (DiagnosticStatus.ERROR if conflicts else DiagnosticStatus.WARN if problems
                 else DiagnosticStatus.OK)
        st = DiagnosticStatus(name=f'{self.get_name()}: plant loop',
                              hardware_id=self.get_fully_qualified_name(), level=level,
                              message='; '.join(problems) if problems else f'{self.mode} ok')
        st.values = [KeyValue(key=k, value=(f'{v:.3f}' if isinstance(v, float) else str(v)))
                     for k, v in vals.items()]
        arr = DiagnosticArray(status=[st])
        arr.header.stamp = self.get_clock().now().to_msg()
        self.pub_diag.publish(arr)
        if self._ready_msg is not None:   # latched, and repeated: a late or lossy subscriber still gets it
            self.pub_ready.publish(self._ready_msg)
        for hook in self.ready_hooks:     # composed rig: the controller's report too
            hook()
        self.loop.period.mark = self.loop.period.n
        self._diag_t, self._diag_cpu, self._diag_ticks = now, cpu, c['ticks']
        self._diag_timeouts, self._diag_bad = c['lockstep_timeouts'], c['bad_commands']
        self._diag_refused = c['refused_commands']

    def _warnings(self, c: dict) -> list[str]:
        """The WARN reasons of this diagnostics window."""
        out = []
        realtime = self.mode == 'realtime'
        if self.session.watchdog_closed and realtime:
            out.append('valve closed by watchdog (no commands)')
        if c['lockstep_timeouts'] > self._diag_timeouts:
            out.append('lockstep command timeout')
        if c['bad_commands'] > self._diag_bad:
            out.append('bad commands rejected')
        if realtime and c['refused_commands'] > self._diag_refused:
            out.append(f'stale/future commands refused ({c["refused_commands"] - self._diag_refused}: '
                       f'{c["stale_commands"]} stale, {c["future_commands"]} future since the reset)')
        return out

    def _say_ready(self, warmup_s: float) -> None:
        sig = self.jit.mark()
        info = {'pid': os.getpid(), 'mode': self.mode, 'warmup_s': round(warmup_s, 3),
                'jit_signatures': sum(sig.values()), 'sched': self._sched}
        self._ready_msg = DiagnosticStatus(name=self.get_fully_qualified_name(), message='ready',
                                           level=DiagnosticStatus.OK,
                                           values=[KeyValue(key=k, value=str(v)) for k, v in info.items()])
        self.pub_ready.publish(self._ready_msg)
        self.get_logger().info(f'ready: {info}')

    # ------------------------------------------------------------------ loop plumbing
    def warm_up(self) -> float:
        """Compile / load every kernel and touch every per-tick path before the first deadline (no state
        change), then freeze the heap (``realtime.freeze_heap``). Returns the seconds it took."""
        t0 = time.monotonic()
        s = self.session
        x = s.x.copy()
        m.plant_tick_carry(x, 0.0, 0.0, s.p, 0.0, 0.0)
        m.plant_advance_carry(x, 0.0, 0.0, 0.5 * s.dt, s.p, 0.0, 0.0)
        s.sample()
        wire.PLANT_STATE.pack(0, 0, *s.sample())
        wire.VALVE_COMMAND.unpack(wire.VALVE_COMMAND.pack(0, 0, 0, 0.0, 0.0, False))
        freeze_heap()
        return time.monotonic() - t0

    def _start_clock(self) -> None:
        self._started = True
        self._t_start = time.monotonic()
        self._cpu_start = time.process_time()
        self._diag_t, self._diag_cpu, self._diag_ticks = self._t_start, self._cpu_start, 0
        self._diag_timeouts = self._diag_bad = self._diag_refused = 0

    def _enter_loop(self, stack: contextlib.ExitStack, context) -> None:
        services = list(self.services) + list(self._extra_services)
        self._ws = stack.enter_context(WaitSet(context, subscriptions=self._subs, services=services))
        self._ws_srv = stack.enter_context(WaitSet(context, services=services))
        self._ws_sub = stack.enter_context(WaitSet(context, subscriptions=self._subs))
        self._enter_publishers(stack)

    def _enter_publishers(self, stack: contextlib.ExitStack) -> None:
        """Hold raw publishers for the per-tick topics while ``stack`` lives."""
        for key, pub in (('state', self.pub_state), ('joint', self.pub_joint), ('clock', self.pub_clock)):
            if pub is not None:
                self._raw[key] = stack.enter_context(RawPublisher(pub))
        stack.callback(self._raw.clear)

    def _take_commands(self) -> None:
        for ext in self.extensions:
            ext.take(self._deadline_ns)
        if self.sub_cmd is None:
            return
        h, t = self.sub_cmd.handle, self.sub_cmd.msg_type
        while True:
            r = h.take_message(t, True)
            if r is None:
                return
            self._command(r[0], r[1])

    def _services_ready(self) -> bool:
        return bool(self._ws_srv.wait(0)[1])

    def _dispatch_services(self, executor) -> None:
        for _ in range(20):
            executor.spin_once(timeout_sec=0.0)
            if not self._services_ready():
                return

    def _apply_realtime_settings(self) -> None:
        cfg = self._cfg
        applied, refused = apply_settings(cpus=[cfg['rt_cpu']] if cfg['rt_cpu'] >= 0 else None,
                                          fifo=cfg['rt_sched_fifo'], priority=cfg['rt_priority'],
                                          timer_slack_ns=cfg['rt_timer_slack_ns'])
        self._sched = applied['sched']
        self._refused = refused
        for r in refused:
            self.get_logger().warning(r)

    # ------------------------------------------------------------------ loops
    def attach_controller(self, answer, services=()) -> None:
        """Composed rig: ``answer(step, t, pos, vel, prs, sec, nsec) -> u`` answers every published state
        in this process (it also publishes the controller's messages); the loop also waits on and
        dispatches the controller node's ``services`` (its reset and parameter services)."""
        self._answer = answer
        self._extra_services = list(services)

    def destroy_node(self) -> None:
        """Release the extensions (an FMU instance and its extracted files), then the node."""
        for ext in getattr(self, 'extensions', ()):
            ext.close()
        self.extensions = []
        super().destroy_node()

    def run(self, executor, context=None) -> None:
        """Run the selected loop until the context shuts down."""
        context = context or self.context
        if self.mode == 'realtime':
            self._apply_realtime_settings()
        warm = self.warm_up()
        with contextlib.ExitStack() as stack:
            self._enter_loop(stack, context)
            self._say_ready(warm)
            self._start_clock()
            try:
                if self.mode == 'realtime':
                    RealtimeLoop(self, executor).run(context)
                else:
                    self._run_lockstep(executor, context)
            except Exception as e:  # noqa: BLE001 - shutdown races surface as rcl errors
                if context.ok():
                    raise
                self.get_logger().debug(f'loop ended by shutdown: {e}')

    # -- lockstep
    def _publish_next(self) -> None:
        """Lockstep: publish the present step k and start waiting for its command (or answer it here)."""
        s = self.session
        sample, sec, nsec = self.publish_state()
        if self._cfg['max_steps'] and s.k >= self._cfg['max_steps']:
            s.need_publish = False
            s.exchange = True
            s.waiting = False
            self.set_parameters([Parameter('paused', Parameter.Type.BOOL, True)])
            self.get_logger().info(f'reached max_steps = {s.k}: paused')
            if self._answer is not None:
                # composed: the controller answers this last state too, as a separate controller does (an
                # episode's command n exists); the plant counts it as stale, as it would over DDS
                u = self._answer(s.k, sample[1], sample[2], sample[3], sample[4], sec, nsec)
                s.ls_command(s.k, u)
            return
        s.ls_published(time.monotonic_ns())
        fut = self._chunk_future
        if fut is not None and s.wait_start_ns >= self._chunk_deadline and not fut.done():
            fut.set_result(None)  # spin_lockstep_in: end this executor chunk

    def _after_answer(self) -> None:
        if not self._cfg['paused']:
            self._publish_next()
        else:
            self.session.need_publish = True

    def _lockstep_idle(self) -> bool:
        return self._cfg['paused'] or (not self.session.exchange and not self._matched())

    def _lockstep_housekeeping(self, now: int) -> int:
        """Start/republish/timeout handling; returns ns until the next timeout check is due."""
        s = self.session
        if self._lockstep_idle():
            s.waiting = False
            return 50_000_000
        if s.need_publish:
            self._publish_next()
        if not s.waiting:
            return 50_000_000
        remaining = s.ls_timeout_left(now, self._cfg['lockstep_timeout'])
        if remaining > 0:
            return min(remaining, 100_000_000)
        action = self._cfg['lockstep_on_timeout']
        k = s.k
        n = s.ls_timeout(action)
        note = self._throttle('lockstep_timeout')
        if note is not None:
            self.get_logger().warning(f'lockstep: no command for step {k} within '
                                      f'{self._cfg["lockstep_timeout"]} s (#{n}; {action}){note}')
        if action == 'hold':
            self._after_answer()
        else:
            self._publish_next()
        return min(int(self._cfg['lockstep_timeout'] * 1e9), 100_000_000)

    def _run_lockstep(self, executor, context) -> None:
        self._chunk_future = None
        diag_ns = int(self._cfg['diagnostics_period'] * 1e9)
        mono = time.monotonic_ns
        next_diag = mono() + diag_ns
        self._next_srv = 0
        while context.ok() and not self.stop_requested:
            now = mono()
            if now >= next_diag:
                self._diagnostics()
                next_diag = now + diag_ns
            wait_ns = self._lockstep_housekeeping(now)
            if not self.session.waiting:
                # idle (paused / no controller yet): services are answered at once
                subs, srvs, _ = self._ws.wait(wait_ns)
                if subs:
                    self._take_commands()
                if srvs:
                    self._dispatch_services(executor)
            else:
                self._lockstep_wait(executor, now, wait_ns)

    def _lockstep_wait(self, executor, now: int, wait_ns: int) -> None:
        """Waiting for the answer to k: poll services every 5 ms, else wait for (or compute) the answer."""
        if now >= self._next_srv:
            self._next_srv = now + _SERVICE_POLL_NS
            if self._services_ready():
                self._dispatch_services(executor)
                return
        if self._answer is not None:
            self._composed_lockstep(now)
        elif self._ws_sub.wait(min(wait_ns, max(self._next_srv - now, 0)))[0]:
            self._take_commands()

    def _composed_lockstep(self, now: int) -> None:
        """Composed rig: run lockstep exchanges with the in-process controller for up to 5 ms."""
        s = self.session
        answer = self._answer
        end = now + _SERVICE_POLL_NS
        mono = time.monotonic_ns
        while s.waiting:
            sec, nsec = self._stamp()
            x_obs = self._last_obs
            u = answer(s.k, s.k * s.dt, x_obs[2], x_obs[3], x_obs[4], sec, nsec)
            if s.ls_command(s.k, u) == BAD_ANSWER:
                self._log_bad(s.k, u)
            self._after_answer()
            if mono() >= end:
                return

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
        self._chunk_future = None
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

    def _publishers_of_commands(self) -> int:
        n = 0 if self.sub_cmd is None else self.sub_cmd.get_publisher_count()
        return n + sum(ext.command_publishers() for ext in self.extensions)

    def _matched(self) -> bool:
        if self._answer is not None:
            return self._cfg['autostart']
        valve = (self.sub_cmd is not None and self.sub_cmd.get_publisher_count() > 0
                 and self.pub_state.get_subscription_count() > 0)
        return self._cfg['autostart'] and (valve or any(ext.matched() for ext in self.extensions))


class LoopStats:
    """Loop timing of a node: period errors (wake - deadline) and the per-tick latency breakdown.

    Latencies come from DDS's own timestamps of each command (``source_timestamp`` when the controller
    published it, ``received_timestamp`` when this process's DDS reader got it; both CLOCK_REALTIME, as the
    plant's publish times): round trip = command received - state published; controller = command
    published - state published (transport there + the controller's work); back = command received -
    command published; slack = deadline of the tick - command received (negative: late)."""

    def __init__(self) -> None:
        self.period = Ring()
        self.round_trip = Ring(200_000)
        self.controller = Ring(200_000)
        self.back = Ring(200_000)
        self.slack = Ring(200_000)
        self._pub_ns = np.zeros(_PUB_RING, dtype=np.int64)
        self._due_ns = np.zeros(_PUB_RING, dtype=np.int64)
        self._pub_step = np.full(_PUB_RING, -1, dtype=np.int64)

    def published(self, step: int, tick_end_wall_ns: int) -> None:
        """State ``step`` is being published now; its answer is due at ``tick_end_wall_ns``."""
        i = step % _PUB_RING
        self._pub_ns[i] = time.time_ns()
        self._due_ns[i] = tick_end_wall_ns
        self._pub_step[i] = step

    def command_info(self, step: int, info: dict, realtime: bool) -> None:
        src, recv = info['source_timestamp'], info['received_timestamp']
        self.back.add(recv - src)
        i = step % _PUB_RING
        if 0 <= step and self._pub_step[i] == step:
            pub = int(self._pub_ns[i])
            self.round_trip.add(recv - pub)
            self.controller.add(src - pub)
            if realtime:
                self.slack.add(int(self._due_ns[i]) - recv)

    def clear(self) -> None:
        for ring in (self.period, self.round_trip, self.controller, self.back, self.slack):
            ring.clear()
        self._pub_step[:] = -1

    def latency_summary(self) -> dict:
        return {name: ring.summary(1e-3) for name, ring in (
            ('round_trip', self.round_trip), ('state_to_command_published', self.controller),
            ('command_transport', self.back), ('slack_to_deadline', self.slack)) if ring.n}


class RealtimeLoop:
    """The realtime loop of a ``PlantNode`` (absolute deadlines on CLOCK_MONOTONIC)."""

    def __init__(self, node: PlantNode, executor) -> None:
        self.node = node
        self.executor = executor
        cfg = node._cfg
        self.period = node.session.dt_ns
        self.diag_ns = int(cfg['diagnostics_period'] * 1e9)

    def run(self, context) -> None:
        node, s, cfg = self.node, self.node.session, self.node._cfg
        mono = time.monotonic_ns
        deadline = mono() + self.period
        next_diag = deadline + self.diag_ns
        next_srv = deadline
        stats_from = deadline + int(cfg['stats_warmup'] * 1e9)
        busy = int(cfg['rt_busy_wait_us']) * 1000
        while context.ok() and not node.stop_requested:
            wake = sleep_until(deadline, busy)
            node._deadline_ns = deadline
            if wake >= stats_from:
                node.loop.period.add((wake - deadline) * 1e-9)
            if wake - deadline > self.period:
                s.c['overruns'] += 1
            self.tick(wake, deadline)
            if wake >= next_srv:
                next_srv = wake + _SERVICE_POLL_NS
                if node._services_ready():
                    node._dispatch_services(self.executor)
            if wake >= next_diag:
                node._diagnostics()
                next_diag = wake + self.diag_ns
                busy = int(cfg['rt_busy_wait_us']) * 1000
                node._wall_offset = time.time_ns() - mono()
            deadline = self.next_deadline(deadline + self.period)

    def tick(self, wake: int, deadline: int) -> None:
        """Take the commands, end tick k (integrate), publish state k+1; composed: answer it here."""
        node, s = self.node, self.node.session
        node._take_commands()
        trips = s.c['watchdog_trips']
        s.rt_tick(wake, deadline)
        for ext in node.extensions:
            ext.after_tick()
        if s.c['watchdog_trips'] != trips:
            note = node._throttle('watchdog')
            if note is not None:
                node.get_logger().warning(f'no good command for {s.watchdog_timeout} s: valve closed (u = 0) '
                                          f'(#{s.c["watchdog_trips"]}){note}')
        sample, sec, nsec = node.publish_state()
        s.rt_published()
        if node._answer is not None:
            u = node._answer(s.k, sample[1], sample[2], sample[3], sample[4], sec, nsec)
            _kind, good = s.rt_command(s.k, u, time.monotonic_ns())
            if not good:
                node._log_bad(s.k, u)

    def next_deadline(self, deadline: int) -> int:
        """After a stall the missed ticks run back to back, up to ``max_catch_up``; then the grid resyncs."""
        s = self.node.session
        behind = (time.monotonic_ns() - deadline) // self.period
        if behind > self.node._cfg['max_catch_up']:
            deadline += (behind + 1) * self.period
            s.c['skipped_ticks'] += int(behind + 1)
        return deadline


def main(argv: list[str] | None = None) -> int:
    """Start the node and run its loop until SIGINT/SIGTERM; print (and optionally save) a summary."""
    return run_node('ehss_plant', PlantNode, spin=lambda node, executor: node.run(executor),
                    summary=lambda node: node.summary(), argv=argv, on_signal=_request_stop)


def _request_stop(node: PlantNode) -> None:
    """SIGINT/SIGTERM: end the loop after its present tick (a tick cut short by KeyboardInterrupt would
    leave it counted but not integrated: on time + late + missing one above ticks in the summary)."""
    node.stop_requested = True


if __name__ == '__main__':
    sys.exit(main())

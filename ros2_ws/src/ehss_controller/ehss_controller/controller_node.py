"""The controller node: ``ros2 run ehss_controller controller`` (node ``ehss_controller`` in ``/ehss``).

A thin wrapper around ``ControllerSession`` (``session.py``: law swap, bumpless init, dt estimate,
republish cache, NaN rollback, reset), which runs the same jitted ``laws.control_step`` as the batch
simulator. This file owns the loop, the messages, the parameters and the reports:

- answers every ``plant_state`` with exactly one ``valve_command`` carrying its step and stamp, the
  reference r it tracked and whether u was clipped (a republished state, same step and time, gets the
  same command again without advancing the law), then publishes ``reference`` and ``controller_state``
  for the same step, after the command (off its critical path), for the steps k with
  ``k % publish_divider == 0`` (default 10: 100 Hz at 1 kHz; 1 = every step): fewer messages and
  wake-ups per tick, while the command carries what the score needs at every step. The reference is
  evaluated at the plant time ``PlantState.time``, so the node behaves the same in lockstep (sim time)
  and realtime.
- parameter ``controller`` (choices listed in its descriptor) swaps the law at run time without a jump
  in u; every gain is a parameter ``<law>.<gain>`` (``param_specs``: ranges, units, descriptions from
  ``laws.GAIN_TABLE``), settable at run time (the active law's gain change is bumpless too) and from YAML
  (config/controller.yaml); invalid values are refused with a reason and the old value kept.
- service ``ehss_controller/reset`` (std_srvs/Trigger): a fresh start, nothing pending (see the session).

The loop waits on its own rcl wait set holding only the ``plant_state`` subscription (``ehss_common.rcl``),
takes the states as raw CDR and publishes pre-serialized CDR (``ehss_common.wire``); service and parameter
requests are dispatched every 5 ms through an executor ``spin_once(0)`` from the same thread. Before it
waits for the first state every kernel is compiled (or loaded from cache) and the node reports ``ready``
(log line + latched ``ready`` topic). See docs/controllers.md, "The node".
"""
from __future__ import annotations

import contextlib
import os
import sys
import time

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from rclpy.node import Node
from std_srvs.srv import Trigger

from ehss_common import wire
from ehss_common.graph import PublisherWatch
from ehss_common.node_main import run_node
from ehss_common.parameters import declare, watch
from ehss_common.qos import lab_qos_from, lab_sub_qos_from, latched_qos
from ehss_common.rcl import RawPublisher, WaitSet
from ehss_common.realtime import JitLedger, apply_settings, freeze_heap
from ehss_common.stats import Ring
from ehss_common.throttle import Throttle
from ehss_msgs.msg import ControllerState, PlantState, Reference, ValveCommand

from . import laws
from .param_specs import TABLE, gain_param
from .session import ANSWERED, HELD_INPUT, REPEATED, ControllerSession

_SERVICE_POLL_NS = 5_000_000
_READY_REPEAT_S = 2.0
_MAX_DEFERRED = 4   # states answered before their reference / controller_state go out
_CHECK_S = 1.0      # period of the graph check (other valve_command publishers) and the time-jump report


def _law_modules() -> list:
    import sys as _sys
    return [mod for name, mod in _sys.modules.items()
            if name == 'ehss_controller.laws' or name.startswith('ehss_controller.laws.')]


def warm_session(session: ControllerSession) -> None:
    """Compile / load every law's kernels and touch every per-step path on a throw-away copy."""
    dry = ControllerSession(session.law, {k: v.copy() for k, v in session.gains.items()},
                            session.reference, session.current_limit, session.bumpless_tau,
                            session.dt_fallback)
    k = 0
    for law in laws.LAW_IDS:
        dry.set_law(law)
        for _ in range(3):
            dry.step(k, k * dry.dt_fallback, 0.01, 0.0, 1e5)
            k += 1
        dry.step(k - 1, (k - 1) * dry.dt_fallback, 0.01, 0.0, 1e5)   # republish path
        dry.step(k, float('nan'), 0.0, 0.0, 0.0)                        # held path
        names, _ = dry.estimates()
        wire.controller_state_layout(law, names)
    wire.reference_layout(dry.reference.name)


class ControllerNode(Node):
    """Answers each PlantState with one ValveCommand computed by ``ControllerSession.step``."""

    def __init__(self, composed: bool = False, **kwargs) -> None:
        """``composed``: the plant calls ``answer`` in this process; no plant_state subscription."""
        super().__init__('ehss_controller', namespace=kwargs.pop('namespace', '/ehss'), **kwargs)
        cfg = declare(self, TABLE)
        self._cfg = cfg
        self._divider = int(cfg['publish_divider'])
        gains = {law: [float(cfg[gain_param(law, g.name)]) for g in specs]
                 for law, specs in laws.GAIN_TABLE.items()}
        self.session = ControllerSession(cfg['controller'], gains, cfg['reference'], cfg['current_limit'],
                                         cfg['bumpless_tau'], cfg['dt'])
        watch(self, TABLE, on_change=self._on_parameters_set)
        qos = lab_qos_from(cfg)
        self.pub_cmd = self.create_publisher(ValveCommand, 'valve_command', qos)
        # same depth as the command stream: a recorder starved for a few ms must not lose samples
        self.pub_ref = self.create_publisher(Reference, 'reference', qos)
        self.pub_state = self.create_publisher(ControllerState, 'controller_state', qos)
        self.pub_ready = self.create_publisher(DiagnosticStatus, 'ready', latched_qos())
        self.pub_diag = self.create_publisher(DiagnosticArray, '/diagnostics', 10)
        self._diag_jumps = self._diag_held = 0
        self._held_log = Throttle()   # a held state can repeat every tick: first 5, then 1 line a second
        self._jump_log = Throttle()   # plant time jumps (two plants interleaved: every state)
        self.sub_state = None if composed else self.create_subscription(
            PlantState, 'plant_state', self._on_state_bytes, lab_sub_qos_from(cfg), raw=True)
        self.srv_reset = self.create_service(Trigger, 'ehss_controller/reset', self._on_reset)
        self._raw: dict[str, RawPublisher] = {}
        self.jit = JitLedger(_law_modules())
        self.latency = ControllerLatency()
        self._sched = 'SCHED_OTHER'
        self._refused: list[str] = []
        self._started = False
        self._jumps_reported = 0           # session.time_jumps already looked at by _report_jumps
        # other publishers of valve_command, checked every _CHECK_S
        self.pub_watch = PublisherWatch(self, (self.pub_cmd,), 'a second controller in this namespace? the '
                                        'plant takes both')
        s = self.session
        self.get_logger().info(f'controller {s.law}, reference {s.reference}, '
                               f'current limit {s.current_limit:g} A')

    # ---- parameters ---------------------------------------------------------------------------
    def _on_parameters_set(self, changed: dict) -> None:
        """Apply accepted changes (validated by the table before rclpy stored them)."""
        s = self.session
        for name, value in changed.items():
            if name == 'controller':
                s.set_law(str(value))
            elif name == 'reference':
                s.set_reference(str(value))
            elif name == 'current_limit':
                s.set_current_limit(float(value))
            elif name == 'dt':
                s.dt_fallback = float(value)
            elif name == 'bumpless_tau':
                s.bumpless_tau = float(value)
            elif name == 'publish_divider':
                self._divider = int(value)
            elif '.' in name and name.split('.', 1)[0] in laws.GAIN_TABLE:
                law, gname = name.split('.', 1)
                s.set_gain(law, gname, float(value))

    def _on_reset(self, request: Trigger.Request, response: Trigger.Response) -> Trigger.Response:
        self.session.reset()
        self.session.reset_counters()   # statistics are per episode: from this reset on
        self._jumps_reported = self._diag_jumps = self._diag_held = 0
        self.latency.clear()
        if self._started:
            self._t_start, self._cpu_start = time.monotonic(), time.process_time()
        response.success = True
        response.message = (f'fresh start: estimates, integrators and offsets cleared '
                            f'(law {self.session.law})')
        return response

    # ---- control ----------------------------------------------------------------------------------
    def _on_state_bytes(self, data: bytes) -> None:
        """Executor path (a state taken by ``spin_once`` while services are dispatched)."""
        after = self.answer_bytes(data, None, time.time_ns())
        self.publish_after(after)

    def answer_bytes(self, data: bytes, info: dict | None, take_ns: int):
        """Answer one raw plant_state: publish the command now; return what to publish after it."""
        v = wire.PLANT_STATE.unpack_any(data)
        sec, nsec, step = v[0], v[1], v[2]
        u = self.session.step(step, v[3], v[4], v[5], v[6])
        self._pub('cmd', self.pub_cmd)(self.command_bytes(sec, nsec, step, u))
        if info is not None:
            self.latency.add(info, take_ns, time.time_ns())
        return self._after(sec, nsec, step)

    def answer(self, step: int, t: float, pos: float, vel: float, prs: float, sec: int, nsec: int) -> float:
        """Composed rig: answer a state given as values (no DDS in between); publishes every topic."""
        u = self.session.step(step, t, pos, vel, prs)
        self._pub('cmd', self.pub_cmd)(self.command_bytes(sec, nsec, step, u))
        self.publish_after(self._after(sec, nsec, step))
        return u

    def command_bytes(self, sec: int, nsec: int, step: int, u: float) -> bytes:
        """The ``valve_command`` answering ``step`` with ``u`` (after ``session.step``): with the reference
        r of that step and the saturated flag, so that a bag scores at every step whatever the rate of
        ``reference`` / ``controller_state``."""
        s = self.session
        return wire.VALVE_COMMAND.pack(sec, nsec, step, u, s.r[0], s.u != s.u_unlimited)

    def _after(self, sec: int, nsec: int, step: int):
        """Reference and controller_state bytes of the step just answered (None: nothing to add: not
        answered, or a step between two of ``publish_divider``)."""
        s = self.session
        if s.status == ANSWERED:
            if s.swapped_from is not None:
                self.get_logger().info(f'switched {s.swapped_from} -> {s.law} at step {step} '
                                       f'(u = {s.u:.6g} A)')
            if step % self._divider:
                return None
            ref = wire.reference_layout(s.reference.name).pack(sec, nsec, step, *s.r)
            e1, e2, e3 = s.errors()
            names, est = s.estimates()
            cst = wire.controller_state_layout(s.law, names).pack(sec, nsec, step, e1, e2, e3, s.u,
                                                                  s.u_unlimited, s.u != s.u_unlimited, *est)
            return ref, cst
        note = self._held_log() if s.status != REPEATED else None
        if note is not None:
            why = 'non-finite measurement' if s.status == HELD_INPUT else 'law output or state not finite'
            self.get_logger().warning(f'step {step}: {why}; holding u = {s.u:.6g} A (#{s.held}){note}')
        return None

    def publish_after(self, after) -> None:
        if after is not None:
            self._pub('ref', self.pub_ref)(after[0])
            self._pub('state', self.pub_state)(after[1])

    def _pub(self, key: str, publisher):
        raw = self._raw.get(key)
        return publisher.publish if raw is None else raw.publish

    # ---- loop -------------------------------------------------------------------------------------
    def enter_loop(self, stack: contextlib.ExitStack) -> None:
        """Hold raw publishers for the loop's lifetime (the composed rig calls this too)."""
        for key, pub in (('cmd', self.pub_cmd), ('ref', self.pub_ref), ('state', self.pub_state)):
            self._raw[key] = stack.enter_context(RawPublisher(pub))
        stack.callback(self._raw.clear)

    def prepare(self) -> float:
        """Compile every kernel, freeze the heap, say ready; returns the warm-up seconds."""
        t0 = time.monotonic()
        warm_session(self.session)
        freeze_heap()
        warm = time.monotonic() - t0
        sig = self.jit.mark()
        info = {'pid': os.getpid(), 'warmup_s': round(warm, 3), 'jit_signatures': sum(sig.values()),
                'law': self.session.law, 'sched': self._sched}
        values = [KeyValue(key=k, value=str(v)) for k, v in info.items()]
        self._ready_msg = DiagnosticStatus(name=self.get_fully_qualified_name(), message='ready',
                                           level=DiagnosticStatus.OK, values=values)
        self.pub_ready.publish(self._ready_msg)
        self._ready_next = time.monotonic() + _READY_REPEAT_S
        self._check_next = time.monotonic() + _CHECK_S
        self._diag_pending = False
        self.get_logger().info(f'ready: {info}')
        self._started = True
        self._t_start, self._cpu_start = time.monotonic(), time.process_time()
        return warm

    def apply_realtime_settings(self) -> None:
        cfg = self._cfg
        applied, self._refused = apply_settings(cpus=[cfg['rt_cpu']] if cfg['rt_cpu'] >= 0 else None,
                                                fifo=cfg['rt_sched_fifo'], priority=cfg['rt_priority'],
                                                timer_slack_ns=cfg['rt_timer_slack_ns'])
        self._sched = applied['sched']
        for r in self._refused:
            self.get_logger().warning(r)

    def run(self, executor) -> None:
        """The hand loop: wait for states, answer each (commands first), poll services every 5 ms."""
        context = self.context
        self.apply_realtime_settings()
        with contextlib.ExitStack() as stack:
            ws = stack.enter_context(WaitSet(context, subscriptions=[self.sub_state]))
            ws_srv = stack.enter_context(WaitSet(context, services=list(self.services)))
            self.enter_loop(stack)
            self.prepare()
            mono = time.monotonic_ns
            due = mono() + _SERVICE_POLL_NS
            h, t = self.sub_state.handle, self.sub_state.msg_type
            try:
                while context.ok():
                    got = ws.wait(max(due + _SERVICE_POLL_NS - mono(), 0))[0]
                    if got:
                        self._drain(h, t)
                    now = mono()
                    # housekeeping right after an answer (the next state is a tick away), or 5 ms after
                    # it is due when no state comes (idle, paused): never in the way of a state due now
                    if now >= due and (got or now >= due + _SERVICE_POLL_NS):
                        due = now + _SERVICE_POLL_NS
                        self._housekeeping(ws_srv, executor)
            except Exception as e:  # noqa: BLE001 - shutdown races surface as rcl errors
                if context.ok():
                    raise
                self.get_logger().debug(f'loop ended by shutdown: {e}')

    def _housekeeping(self, ws_srv, executor) -> None:
        """Every 5 ms: service and parameter requests; every 2 s the ready report again (latched, and
        repeated so that a subscriber that joined late or lost it still gets it)."""
        for _ in range(20):
            if not ws_srv.wait(0)[1]:
                break
            executor.spin_once(timeout_sec=0.0)
        now = time.monotonic()
        if now >= self._ready_next:
            self._ready_next = now + _READY_REPEAT_S
            self.pub_ready.publish(self._ready_msg)
        if self.session.time_jumps != self._jumps_reported:
            self.report_jumps()
        if now >= self._check_next:   # the graph query and the diagnostics message in two rounds
            self._check_next = now + _CHECK_S
            self.check_publishers()
            self._diag_pending = True
        elif self._diag_pending:
            self._diag_pending = False
            self.publish_diagnostics()

    def publish_diagnostics(self) -> None:
        """Once a second on /diagnostics (status ``<node>: control loop``): the counters; ERROR while
        another node publishes valve_command, WARN for plant time jumps or held states in the window."""
        s = self.session
        problems = []
        if s.time_jumps > self._diag_jumps:
            problems.append(f'plant time jumped {s.time_jumps - self._diag_jumps} times')
        if s.held > self._diag_held:
            problems.append(f'{s.held - self._diag_held} states held (non-finite input or output)')
        others = self.pub_watch.found
        problems[:0] = PublisherWatch.lines(others)
        level = (DiagnosticStatus.ERROR if others else DiagnosticStatus.WARN if problems
                 else DiagnosticStatus.OK)
        vals = {'law': s.law, **s.counters(), 'publisher_conflicts': self.pub_watch.conflicts,
                'other_command_publishers': self._other_commanders()}
        st = DiagnosticStatus(name=f'{self.get_name()}: control loop',
                              hardware_id=self.get_fully_qualified_name(), level=level,
                              message='; '.join(problems) if problems else f'{s.law} ok',
                              values=[KeyValue(key=k, value=str(v)) for k, v in vals.items()])
        arr = DiagnosticArray(status=[st])
        arr.header.stamp = self.get_clock().now().to_msg()
        self.pub_diag.publish(arr)
        self._diag_jumps, self._diag_held = s.time_jumps, s.held

    def report_jumps(self) -> None:
        """Log the plant-time jumps counted since the last look (``Throttle``: the first 5 looks with new
        jumps, then at most one line a second; called every 5 ms from the loop, never per state): a plant
        restarted under this controller without a reset, or a second plant publishing plant_state in this
        namespace."""
        s = self.session
        n0, n = self._jumps_reported, s.time_jumps
        self._jumps_reported = n
        if n <= n0 or s.last_jump is None:
            return
        note = self._jump_log()
        if note is None:
            return
        step, t0, t1 = s.last_jump
        back = t1 <= t0
        what = 'the law restarted fresh' if back else 'dt fallback used'
        self.get_logger().warning(f'plant time jumped {"back" if back else "ahead"} from {t0:.6g} s to '
                                  f'{t1:.6g} s (step {step}) without a controller reset: a plant reset or '
                                  f'restarted, or a second plant in this namespace? {what} (#{n} time jumps)'
                                  f'{note}')

    def check_publishers(self) -> None:
        """Another publisher of ``valve_command`` (a second controller in this namespace): an error log
        whenever their number changes to a non-zero one, ``publisher_conflicts`` + 1 (summary)."""
        self.pub_watch.check()

    def _other_commanders(self) -> int:
        return self.pub_watch.found.get(self.pub_cmd.topic_name, 0)

    def _drain(self, h, t) -> None:
        """Answer every waiting state in order, commands first, then their reference/controller_state
        (at least every ``_MAX_DEFERRED`` states: in lockstep the next state may already be there when
        the previous command is out, and the other topics must keep flowing)."""
        pending = []
        while True:
            r = h.take_message(t, True)
            if r is None:
                break
            pending.append(self.answer_bytes(r[0], r[1], time.time_ns()))
            if len(pending) >= _MAX_DEFERRED:
                self._flush(pending)
        self._flush(pending)

    def _flush(self, pending: list) -> None:
        for after in pending:
            self.publish_after(after)
        pending.clear()

    def summary(self) -> dict:
        wall = time.monotonic() - self._t_start if self._started else 0.0
        cpu = time.process_time() - self._cpu_start if self._started else 0.0
        s = self.session
        n = s.answered + s.repeated + s.held
        gains = {g.name: float(v) for g, v in zip(laws.GAIN_TABLE[s.law], s.gains[s.law], strict=False)}
        return dict(law=s.law, gains=gains, **s.counters(), last_time_jump=s.last_jump,
                    publisher_conflicts=self.pub_watch.conflicts,
                    other_command_publishers=self._other_commanders(),
                    wall_s=wall, cpu_percent=100.0 * cpu / wall if wall else 0.0,
                    cpu_us_per_state=1e6 * cpu / n if n else None, sched=self._sched,
                    rt_refused=self._refused,
                    latency_us=self.latency.summary(),
                    jit_compiled_after_ready=self.jit.compiled_since() if self._started else {})


class ControllerLatency:
    """The controller's part of the per-tick latency breakdown (DDS timestamps, CLOCK_REALTIME):
    transport = state received by DDS - state published by the plant; wake = taken by the loop -
    received; compute = command published - taken."""

    def __init__(self) -> None:
        self.transport = Ring(200_000)
        self.wake = Ring(200_000)
        self.compute = Ring(200_000)

    def add(self, info: dict, take_ns: int, pub_ns: int) -> None:
        src, recv = info['source_timestamp'], info['received_timestamp']
        self.transport.add(recv - src)
        self.wake.add(take_ns - recv)
        self.compute.add(pub_ns - take_ns)

    def clear(self) -> None:
        for ring in (self.transport, self.wake, self.compute):
            ring.clear()

    def summary(self) -> dict:
        return {name: ring.summary(1e-3) for name, ring in (
            ('state_transport', self.transport), ('wake', self.wake), ('compute', self.compute)) if ring.n}


def main(argv: list[str] | None = None) -> int:
    """Start the node (``ros2 run ehss_controller controller [--ros-args ...]``)."""
    return run_node('ehss_controller', ControllerNode, spin=lambda node, executor: node.run(executor),
                    summary=lambda node: node.summary(), argv=argv)


if __name__ == '__main__':
    sys.exit(main())

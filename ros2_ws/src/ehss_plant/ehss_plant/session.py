"""The plant's state and per-tick rules, without ROS: ``PlantSession`` (pure; tested without DDS).

The plant node (and the composed rig) own the loop and the messages; the session owns everything else:
the state ``x`` and step ``k``, the random streams, the commands' acceptance, the watchdog, the lockstep
wait and timeout flags, the ``command_delay_ticks`` queue and the counters.

**Commands.** A command is *good* when finite and ``|u| <= command_limit``; a bad one is counted
(``bad_commands``) and never reaches the integrator: the last good command is held. Every command is
classified by the step it answers against the state last published (``k``):

- lockstep: ``step == k`` while waiting answers it (the tick k -> k+1 is integrated); anything else is
  ``stale_commands`` (not integrated).
- realtime: ``step == k`` -> on time (the first one; a second is a duplicate); ``step < k`` for a tick
  that ended unanswered and at most ``max_command_age`` ticks old (``k - step``; default 1) -> late (it
  moves from ``missing_commands`` to ``late_commands``); an older or already answered step ->
  ``stale_commands``; ``step > k`` (or any step before the first state is out) -> ``future_commands``.
  Per ended tick exactly one of on time / late / missing holds, so ``on_time + late + missing == ticks``
  at every moment (checked by ``consistent()``); a too-old answer leaves its tick missing.
  ``APPLY_REALTIME`` says which kinds are *applied*: on time, late and duplicate (they answer the present
  state, or one at most ``max_command_age`` ticks back); stale and future commands are **refused**: not
  applied, they do not feed the watchdog (a controller resumed after a stop cannot reopen the valve with
  its backlog of old answers), and ``refused_commands`` counts them (in lockstep: every command that was
  not the awaited answer, i.e. ``stale_commands``).

**Realtime ticks.** ``rt_tick(deadline_ns)`` ends tick k at its deadline: an unanswered tick counts as
missing; the watchdog closes the valve when no good command arrived for ``watchdog_timeout`` s; then
k -> k+1 is integrated holding the command (``timing='tick'``: the latest good command over the whole
tick, the sampled-data model) or from each command's arrival instant on (``timing='arrival'``: the tick
is integrated piecewise, the previous command up to the arrival).

**Lockstep.** ``ls_published(now)`` starts the wait for the answer to k; ``ls_command`` answers it;
``ls_timeout_left(now)`` / ``ls_timeout()`` handle a missing answer (republish or hold). With
``delay_ticks = d`` the command answering state k is applied over tick k + d (ticks before the first
answer hold 0 A), as ``closed_loop.simulate_batch(command_delay_ticks=d)`` does.
"""
from __future__ import annotations

import math
from collections import deque

import numpy as np

from . import model as m
from .model import PlantParams
from .scenario import StreamCursor

# command kinds (realtime classification; lockstep uses ANSWER / STALE)
ON_TIME, LATE, STALE, FUTURE, DUPLICATE = 'on_time', 'late', 'stale', 'future', 'duplicate'
ANSWER, BAD_ANSWER = 'answer', 'bad_answer'   # lockstep: the (good / bad) command answered step k
#: realtime: which kinds of good commands are applied (held from their arrival on)
APPLY_REALTIME = {ON_TIME: True, LATE: True, STALE: False, FUTURE: False, DUPLICATE: True}
TIMINGS = ('tick', 'arrival')
_UNANSWERED_KEPT = 4096   # ended unanswered ticks remembered for late answers (> the largest max_command_age)
MAX_COMMAND_AGE = 1000    # the largest ``max_command_age`` (param_specs' range)

COUNTERS = ('ticks', 'commands', 'bad_commands', 'on_time_commands', 'late_commands', 'missing_commands',
            'stale_commands', 'future_commands', 'duplicate_commands', 'refused_commands', 'watchdog_trips',
            'lockstep_timeouts', 'overruns', 'skipped_ticks')


class PlantSession:
    """State, streams, command rules and counters of one plant (see the module docstring)."""

    def __init__(self, params: PlantParams, *, mode: str = 'lockstep', command_limit: float = 1.0,
                 delay_ticks: int = 0, timing: str = 'tick', watchdog_timeout: float = 0.05,
                 max_command_age: int = 1) -> None:
        if mode not in ('realtime', 'lockstep'):
            raise ValueError(f'unknown mode {mode!r}')
        if timing not in TIMINGS:
            raise ValueError(f'unknown command timing {timing!r}; expected one of {TIMINGS}')
        self.mode = mode
        self.command_limit = float(command_limit)
        self.delay_ticks = int(delay_ticks)
        self.timing = timing
        self.watchdog_timeout = float(watchdog_timeout)
        self.max_command_age = int(max_command_age)   # realtime: oldest late answer applied [ticks]
        self.seed_offset = 0
        self._set_params(params)
        self.c = dict.fromkeys(COUNTERS, 0)
        self._before: dict[str, int] = {}
        self.exchange = False    # lockstep: the exchange has started (autostart or unpause)
        self.reset()

    def reset_counters(self) -> None:
        """Every counter back to 0 (the node does this on its reset service: statistics per episode);
        ``totals()`` keeps the sums since construction."""
        self._before = {k: self._before.get(k, 0) + v for k, v in self.c.items()}
        self.c = dict.fromkeys(COUNTERS, 0)

    def totals(self) -> dict[str, int]:
        """The counters summed over every episode since construction."""
        return {k: self._before.get(k, 0) + v for k, v in self.c.items()}

    # ------------------------------------------------------------------ configuration and state
    def _set_params(self, params: PlantParams) -> None:
        self.params = params
        self.p = params.pack()
        self.dt = params.dt
        self.dt_ns = int(round(params.dt * 1e9))

    def set_params(self, params: PlantParams) -> None:
        """New plant parameters from the next tick on (state kept; streams reseeded from ``seed``)."""
        self._set_params(params)
        self.streams = StreamCursor(params, params.seed + self.seed_offset)

    def set_delay(self, delay_ticks: int) -> None:
        """A new ``command_delay_ticks``: the queue restarts holding the last good command."""
        self.delay_ticks = int(delay_ticks)
        self._queue = deque([self.u_good] * self.delay_ticks)

    def reset(self, seed_offset: int | None = None) -> None:
        """State -> initial, step 0, streams reseeded with ``seed + seed_offset``, nothing pending."""
        if seed_offset is not None:
            self.seed_offset = int(seed_offset)
        self.x = self.params.initial_state()
        self.h = 0.0                 # integrator step carried into the next tick [s] (0: a fresh start)
        self.k = 0
        self.streams = StreamCursor(self.params, self.params.seed + self.seed_offset)
        self.u_good = 0.0            # last accepted command [A]
        self.u_applied = 0.0         # command held over the last integrated tick [A]
        self._queue: deque = deque([0.0] * self.delay_ticks)
        # realtime
        self.published = False       # state k published: its tick is running
        self.answered = False        # ... and its answer arrived
        self._unanswered: set[int] = set()
        self._unanswered_order: deque = deque()
        self.last_good_ns: int | None = None
        self.watchdog_closed = self.mode == 'realtime' and self.watchdog_timeout > 0.0
        self._arrivals: list[tuple[int, float]] = []   # timing 'arrival': (arrival ns, u) since the last tick
        self._u_tick_end = 0.0
        # lockstep
        self.waiting = False
        self.wait_start_ns = 0
        self.need_publish = True

    def set_state(self, position: float, velocity: float, load_pressure: float, reset_step: bool) -> None:
        """Overwrite x1..x3 (x4 kept); optionally back to step 0. Nothing pending afterwards."""
        self.x = np.array([load_pressure, velocity, position, self.x[3]], dtype=np.float64)
        self.h = 0.0                 # a new state: the integrator starts afresh
        if reset_step:
            self.k = 0
        self.published = False
        self.answered = False
        self.waiting = False
        self.need_publish = True

    @property
    def time(self) -> float:
        """Plant time of step k [s] (``k * dt``)."""
        return self.k * self.dt

    def sample(self) -> tuple:
        """The published fields of state k after the stamp (``ehss_common.wire.PLANT_STATE`` order):
        step, time, position, velocity, load_pressure (measured), acceleration, current (applied),
        current_commanded, true position, velocity, load pressure, disturbance, load stiffness, damping,
        bulk modulus, valve_closed_by_watchdog."""
        x, k = self.x, self.k
        t = k * self.dt
        s = self.streams
        pos, vel, prs, acc, d, beta, b, bm = m.observe(t, x, self.p, s.noise(k), s.d_rand(k))
        return (k, t, pos, vel, prs, acc, float(x[3]), self.u_good, float(x[2]), float(x[1]), float(x[0]),
                d, beta, b, bm, self.watchdog_closed)

    def good(self, u: float) -> bool:
        return math.isfinite(u) and abs(u) <= self.command_limit

    # ------------------------------------------------------------------ integration
    def integrate(self, u: float) -> None:
        """Tick k -> k+1 holding u [A] (``model.plant_tick_carry``; the current limit is inside)."""
        k = self.k
        self.x, self.h = m.plant_tick_carry(self.x, u, k * self.dt, self.p, self.streams.d_rand(k), self.h)
        self.u_applied = u
        self.k = k + 1
        self.c['ticks'] += 1

    def integrate_pieces(self, u_start: float, switches: list[tuple[float, float]]) -> None:
        """Tick k -> k+1 piecewise: ``u_start`` from the tick's start, then each (fraction in (0, 1), u)."""
        k = self.k
        t0 = k * self.dt
        d = self.streams.d_rand(k)
        x, h, u, f = self.x, self.h, u_start, 0.0
        for f_next, u_next in switches:
            if f_next > f:
                x, h = m.plant_advance_carry(x, u, t0 + f * self.dt, (f_next - f) * self.dt, self.p, d, h)
                f = f_next
            u = u_next
        if f == 0.0:
            x, h = m.plant_tick_carry(x, u, t0, self.p, d, h)
        elif f < 1.0:
            x, h = m.plant_advance_carry(x, u, t0 + f * self.dt, (1.0 - f) * self.dt, self.p, d, h)
        self.x, self.h = x, h
        self.u_applied = u
        self.k = k + 1
        self.c['ticks'] += 1

    # ------------------------------------------------------------------ realtime
    def rt_command(self, step: int, u: float, arrival_ns: int) -> tuple[str, bool]:
        """A command taken in realtime mode (arrival on CLOCK_MONOTONIC [ns]): (its kind, good).

        A bad command is classified like any other (the answer did arrive) but never applied; a stale or
        future one is refused (``APPLY_REALTIME``: counted in ``refused_commands``, not applied)."""
        c = self.c
        c['commands'] += 1
        kind = self._classify(step)
        if kind != ON_TIME:   # an on-time answer is counted when its tick ends (rt_tick)
            c[kind + '_commands'] += 1
        apply = APPLY_REALTIME[kind]
        if not apply:
            c['refused_commands'] += 1
        if not self.good(u):
            c['bad_commands'] += 1
            return kind, False
        if apply:
            self.u_good = u
            self.last_good_ns = arrival_ns
            if self.watchdog_closed:
                self.watchdog_closed = False
            if self.timing == 'arrival':
                self._arrivals.append((arrival_ns, u))
        return kind, True

    def _classify(self, step: int) -> str:
        k = self.k
        if self.published and step == k:
            if self.answered:
                return DUPLICATE
            self.answered = True
            return ON_TIME
        if step < k:
            if k - step <= self.max_command_age and step in self._unanswered:
                self._unanswered.discard(step)
                self.c['missing_commands'] -= 1
                return LATE
            return STALE
        return FUTURE

    def rt_tick(self, now_ns: int, deadline_ns: int) -> bool:
        """End tick k at its deadline (``deadline_ns``, monotonic; ``now_ns`` = wake time): count it,
        apply the watchdog, integrate k -> k+1. Returns False when no state was published (nothing to
        integrate: after start or reset)."""
        if self.watchdog_timeout > 0.0:
            stale = self.last_good_ns is None or (now_ns - self.last_good_ns) > self.watchdog_timeout * 1e9
            if stale and not self.watchdog_closed:
                self.watchdog_closed = True
                self.c['watchdog_trips'] += 1
        elif self.watchdog_closed:
            self.watchdog_closed = False   # watchdog switched off: hold the last good command again
        if not self.published:
            self._arrivals.clear()
            return False
        if self.answered:
            self.c['on_time_commands'] += 1
        else:
            self.c['missing_commands'] += 1
            self._remember_unanswered(self.k)
        if self.timing == 'arrival':
            self._integrate_arrivals(deadline_ns)
        else:
            self.integrate(0.0 if self.watchdog_closed else self.u_good)
        self.published = False
        self.answered = False
        return True

    def _remember_unanswered(self, step: int) -> None:
        self._unanswered.add(step)
        self._unanswered_order.append(step)
        if len(self._unanswered_order) > _UNANSWERED_KEPT:
            self._unanswered.discard(self._unanswered_order.popleft())

    def _integrate_arrivals(self, deadline_ns: int) -> None:
        """Tick k spans (deadline - dt, deadline]: each command acts from its arrival instant on."""
        if self.watchdog_closed:
            self._arrivals.clear()
            self.integrate(0.0)
            self._u_tick_end = 0.0
            return
        start = deadline_ns - self.dt_ns
        switches, carry = [], []
        for a, u in self._arrivals:
            if a >= deadline_ns:
                carry.append((a, u))       # arrived after this deadline, before the wake: next tick
            else:
                switches.append((max(0.0, (a - start) / self.dt_ns), u))
        self._arrivals = carry
        self.integrate_pieces(self._u_tick_end, switches)
        self._u_tick_end = self.u_applied

    def rt_published(self) -> None:
        """State k has been published: its tick runs until the next deadline."""
        self.published = True
        self.answered = False

    def consistent(self) -> bool:
        """on time + late + missing == ticks (realtime accounting; see the module docstring)."""
        c = self.c
        return c['on_time_commands'] + c['late_commands'] + c['missing_commands'] == c['ticks']

    # ------------------------------------------------------------------ lockstep
    def ls_published(self, now_ns: int) -> None:
        """State k has been published: wait for its answer from ``now_ns`` on."""
        self.need_publish = False
        self.exchange = True
        self.waiting = True
        self.wait_start_ns = now_ns

    def ls_command(self, step: int, u: float) -> str:
        """A command taken in lockstep mode: ANSWER / BAD_ANSWER when it answered step k (then k -> k+1
        is integrated, a bad answer with the held command), else STALE (counted, nothing done)."""
        c = self.c
        c['commands'] += 1
        good = self.good(u)
        if not good:
            c['bad_commands'] += 1
        if not (self.waiting and step == self.k):
            c['stale_commands'] += 1
            c['refused_commands'] += 1
            return STALE
        self.ls_answer(u if good else self.u_good, good)
        return ANSWER if good else BAD_ANSWER

    def ls_answer(self, u: float, good: bool = True) -> None:
        """Integrate k -> k+1 with the answer u (through the delay queue)."""
        if good:
            self.u_good = u
        self.waiting = False
        q = self._queue
        if q:
            q.append(self.u_good)
            u_apply = q.popleft()
        else:
            u_apply = self.u_good
        self.integrate(u_apply)

    def ls_timeout_left(self, now_ns: int, timeout_s: float) -> int:
        """Nanoseconds until the wait for the answer to k times out (<= 0: it has)."""
        return self.wait_start_ns + int(timeout_s * 1e9) - now_ns

    def ls_timeout(self, action: str) -> int:
        """Count a lockstep timeout; ``hold`` integrates step k with the held command. Returns the count."""
        self.c['lockstep_timeouts'] += 1
        if action == 'hold':
            self.ls_answer(self.u_good, True)
        else:
            self.need_publish = True
        return self.c['lockstep_timeouts']

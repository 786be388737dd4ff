"""The controller's per-message logic, without ROS: ``ControllerSession`` (pure; tested without DDS).

The controller node (and the composed rig) feed it one plant state at a time and publish what it says::

    s = ControllerSession('backstepping', gains, reference='step:0.2')
    u = s.step(k, t, position, velocity, load_pressure)   # the command answering state k [A]
    s.status                                              # ANSWERED | REPEATED | HELD_INPUT | HELD_OUTPUT

What ``step`` does, in order (docs/controllers.md, "The node"):

1. **Republish cache**: the same step and plant time as the last answered state (the plant's lockstep
   timeout republishes it) -> the same command again, the law does not advance (``REPEATED``).
2. **Bad input**: a non-finite time or measurement -> the last output is held, the law does not advance
   (``HELD_INPUT``; it would turn the adaptive state NaN for good).
3. **dt estimate**: the plant-time difference to the previous state when it is in (0, 1] s (the ``dt``
   parameter itself when the difference is within 1e-9 of it: plant times k*dt differ from dt by rounding,
   and the batch simulator uses dt), else the ``dt`` fallback (first state after a reset, a plant
   restarted under the controller: ``time_jumps``). A plant time that goes *back* starts a new episode:
   the law restarts fresh as after ``reset()`` (``restarts``).
4. **Reference** r, r_dot, r_ddot, r_dddot at the plant time (block-evaluated, bit for bit equal to
   ``reference.evaluate_one``).
5. **Law swap / gain change** requested since the last step: ``laws.bumpless_init`` of the law switched
   to (or of the active law, for a gain change) from the present output, so u does not jump.
6. ``laws.control_step``; a non-finite output or state rolls the law's state back and holds the last
   output (``HELD_OUTPUT``).

``reset()`` leaves nothing pending: every law's state is cleared, a requested swap or gain change takes
effect at once without a bumpless offset (a reset is a fresh start), the last output is 0 and the
republish cache and dt history are empty; the next ``step`` is exactly the first step of a new episode.
Likewise a swap or gain change requested before the first step after a reset applies without offset.
"""
from __future__ import annotations

import math

import numpy as np

from . import laws
from .laws.common import C_E1, C_E2, C_E3, ESTIMATE_SLOTS, N_UMAX
from .reference import ReferenceSpec, evaluate, evaluate_one

ANSWERED, REPEATED, HELD_INPUT, HELD_OUTPUT = 0, 1, 2, 3
STATUS_NAMES = ('answered', 'repeated', 'held_input', 'held_output')

_REF_BLOCK = 4096


class ReferenceCursor:
    """r and its derivatives at plant time ``t = k dt``, evaluated in blocks of 4096 steps.

    ``reference.evaluate_one`` costs 15-30 us a call; a block lookup ~0.3 us. A block value is used only
    when the requested time equals the block's time for that step exactly (``k * dt`` as the plant
    computes it); any other time is evaluated on its own. Block and single evaluation give identical
    values (``tests/test_sessions.py`` checks every profile)."""

    def __init__(self, spec: ReferenceSpec, dt: float) -> None:
        self.spec = spec
        self.dt = float(dt)
        self._b0 = -1
        self._t = np.empty(0)
        self._v: list[tuple[float, float, float, float]] = []

    def at(self, step: int, t: float) -> tuple[float, float, float, float]:
        i = step - self._b0
        if not 0 <= i < len(self._v):
            if step < 0:
                return evaluate_one(self.spec, t)
            self._fill(step)
            i = step - self._b0
        if self._t[i] == t:
            return self._v[i]
        return evaluate_one(self.spec, t)

    def _fill(self, step: int) -> None:
        b0 = (step // _REF_BLOCK) * _REF_BLOCK
        k = np.arange(b0, b0 + _REF_BLOCK)
        self._t = np.array([int(j) * self.dt for j in k])  # the plant's k * dt, element by element
        v = evaluate(self.spec, self._t)
        self._v = list(zip(*(v[j].tolist() for j in range(4)), strict=True))
        self._b0 = b0


class ControllerSession:
    """One controller's state between plant states: active law, gains, law states, caches, counters."""

    def __init__(self, law: str = 'backstepping', gains: dict[str, np.ndarray] | None = None,
                 reference: ReferenceSpec | str | None = None,
                 current_limit: float = laws.DEFAULT_CURRENT_LIMIT, bumpless_tau: float = 0.05,
                 dt: float = 1e-3) -> None:
        if law not in laws.LAW_IDS:
            raise ValueError(f'unknown controller {law!r}; expected one of {sorted(laws.LAW_IDS)}')
        self.law = law
        self.gains = {name: laws.gain_vector(name) for name in laws.LAW_IDS}
        for name, g in (gains or {}).items():
            self.gains[name] = np.array(g, dtype=np.float64)
        spec = reference if isinstance(reference, ReferenceSpec) else ReferenceSpec.parse(
            reference or 'step:0.2')
        self.nominal = laws.nominal_vector(current_limit=float(current_limit))
        self.bumpless_tau = float(bumpless_tau)
        self.dt_fallback = float(dt)
        self._ref_cursor = ReferenceCursor(spec, self.dt_fallback)
        self.cstate = {name: laws.init_cstate() for name in laws.LAW_IDS}
        self._meas = np.zeros(3)
        self._ref = np.zeros(4)
        # outputs of the last step (what the node publishes)
        self.status = ANSWERED
        self.u = 0.0
        self.u_unlimited = 0.0
        self.r = (0.0, 0.0, 0.0, 0.0)
        self.swapped_from: str | None = None   # set on the step a swap took effect
        # counters (since construction)
        self.reset_counters()
        self.reset()

    def reset_counters(self) -> None:
        """The counters back to 0 (the node does this on its reset service: statistics per episode)."""
        self.answered = 0
        self.repeated = 0
        self.held = 0
        self.time_jumps = 0
        self.restarts = 0           # time jumps back: the law restarted fresh (``_restart``)
        self.last_jump: tuple[int, float, float] | None = None   # (step, from t, to t) of the last jump

    # ------------------------------------------------------------------ configuration
    @property
    def reference(self) -> ReferenceSpec:
        return self._ref_cursor.spec

    def set_reference(self, spec: ReferenceSpec | str) -> None:
        spec = spec if isinstance(spec, ReferenceSpec) else ReferenceSpec.parse(spec)
        self._ref_cursor = ReferenceCursor(spec, self.dt_fallback)

    def set_law(self, law: str) -> None:
        """Switch to ``law``: bumplessly at the next step, at once (clean) before the first step."""
        if law not in laws.LAW_IDS:
            raise ValueError(f'unknown controller {law!r}; expected one of {sorted(laws.LAW_IDS)}')
        if self._fresh:
            self.law, self._pending_law = law, None
        else:
            self._pending_law = None if law == self.law else law

    @property
    def pending_law(self) -> str | None:
        return self._pending_law

    def set_gain(self, law: str, name: str, value: float) -> None:
        """Change one gain (validated by ``laws.check_gain``); the active law's re-inits bumplessly."""
        reason = laws.check_gain(law, name, value)
        if reason:
            raise ValueError(reason)
        self.gains[law][laws.gain_names(law).index(name)] = float(value)
        if law == self.law and not self._fresh:
            self._gain_changed = True

    def set_current_limit(self, value: float) -> None:
        self.nominal[N_UMAX] = float(value)

    @property
    def current_limit(self) -> float:
        return float(self.nominal[N_UMAX])

    # ------------------------------------------------------------------ episode
    def reset(self) -> None:
        """Fresh start: law states cleared, pending swap/gain change applied without offset, u = 0."""
        for cs in self.cstate.values():
            laws.reset_cstate(cs)
        if getattr(self, '_pending_law', None) is not None:
            self.law = self._pending_law
        self._pending_law: str | None = None
        self._gain_changed = False
        self._fresh = True          # no step since the reset
        self._u_last = 0.0
        self._last_time: float | None = None
        self._last_step: int | None = None   # republish cache: step and u of the last answer
        self._last_u = 0.0

    def step(self, step: int, t: float, position: float, velocity: float, load_pressure: float) -> float:
        """The command answering plant state ``step`` at plant time ``t`` [s] (see module docstring)."""
        self.swapped_from = None
        if self._last_step is not None and step == self._last_step and t == self._last_time:
            self.status = REPEATED
            self.repeated += 1
            self.u = self._last_u
            return self.u
        if not (math.isfinite(t) and math.isfinite(position) and math.isfinite(velocity)
                and math.isfinite(load_pressure)):
            return self._hold(HELD_INPUT)
        dt = self.dt_fallback
        last = self._last_time
        if last is not None:
            d = t - last
            if 0.0 < d <= 1.0:
                # k*dt - (k-1)*dt carries rounding: on the nominal period the law sees exactly the batch
                # simulator's dt (HIL == model bit for bit), any other period as measured
                dt = dt if abs(d - dt) <= 1e-9 * dt else d
            else:   # back (a plant restarted under us, a second plant) or > 1 s ahead
                self.time_jumps += 1
                self.last_jump = (step, last, t)
                if d <= 0.0:
                    self._restart()
        self._last_time = t
        m = self._meas
        m[0], m[1], m[2] = position, velocity, load_pressure
        r = self._ref_cursor.at(step, t)
        ref = self._ref
        ref[0], ref[1], ref[2], ref[3] = r
        self.r = r
        if self._pending_law is not None or self._gain_changed:
            self._bumpless()
        self._fresh = False
        cs = self.cstate[self.law]
        saved = cs.copy()
        u, u_unl = laws.control_step(laws.LAW_IDS[self.law], m, ref, self.gains[self.law], cs, self.nominal,
                                     dt)
        if not (math.isfinite(u) and np.isfinite(cs).all()):  # e.g. a huge measurement overflowed
            cs[:] = saved
            return self._hold(HELD_OUTPUT)
        self._u_last = u
        self.u, self.u_unlimited = u, u_unl
        self._last_step, self._last_u = step, u
        self.status = ANSWERED
        self.answered += 1
        return u

    def _restart(self) -> None:
        """The plant's time went back (its reset, or a plant restarted under the controller): a new
        episode, so the law starts fresh as after ``reset()`` (adaptive estimates of the old run would
        otherwise carry over, by however many states crossed before the plant's reset)."""
        self.restarts += 1
        self.reset()

    def _bumpless(self) -> None:
        new = self._pending_law or self.law
        laws.bumpless_init(laws.LAW_IDS[new], self._meas, self._ref, self.gains[new], self.cstate[new],
                           self.nominal, self._u_last, self.bumpless_tau)
        if self._pending_law is not None:
            self.swapped_from = self.law
            self.law = new
        self._pending_law = None
        self._gain_changed = False

    def _hold(self, status: int) -> float:
        self.status = status
        self.held += 1
        self.u = self._u_last
        return self.u

    # ------------------------------------------------------------------ what the node publishes
    def errors(self) -> tuple[float, float, float]:
        """(e1, e2, e3) of the last step of the active law."""
        cs = self.cstate[self.law]
        return float(cs[C_E1]), float(cs[C_E2]), float(cs[C_E3])

    def estimates(self) -> tuple[tuple[str, ...], list[float]]:
        """(names, values) of the active law's logged internal states."""
        cs = self.cstate[self.law]
        return laws.ESTIMATE_NAMES[self.law], [float(cs[i]) for i in ESTIMATE_SLOTS[self.law]]

    def counters(self) -> dict[str, int]:
        return {'answered': self.answered, 'repeated': self.repeated, 'held': self.held,
                'time_jumps': self.time_jumps, 'restarts': self.restarts}

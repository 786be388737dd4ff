"""Closed-loop simulator: plant kernel + control law kernel in one jitted loop (pure, no rclpy).

``simulate_batch`` runs N episodes (one gain row each) in ONE numba kernel, ``prange`` over episodes.
Each episode: at every plant tick k the sensors are read (``ehss_plant.model.measure``); every
``ratio`` ticks the controller runs ``laws.control_step``; the command is held (zero-order hold) while
``ehss_plant.model.plant_tick_carry`` integrates one plant tick (the integrator's step carried over
from tick to tick, as in the plant node). The plant ticks at ``min(plant.dt,
1/control_rate_hz)``, so control rates above 1 kHz shrink the plant tick to the control period.

Traces are full plant rate, n + 1 samples (k = 0..n, t = k dt); ``u[k]`` is the command applied over
[t_k, t_k+1) (the last sample is the command the controller would send at t_n).
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path

import numba
import numpy as np

from ehss_plant.model import PlantParams, measure, plant_tick_carry
from ehss_plant.scenario import draw_streams

from . import laws
from .experiments import paper_step_plant  # noqa: F401 - the paper's first experiment, re-exported
from .laws.common import C_U_PREV
from .reference import DEFAULT_REFERENCE, ReferenceSpec, evaluate

#: |position| [m] beyond which an episode counts as diverged (the rest of its trace is NaN)
DIVERGENCE_POSITION = 100.0


@dataclass
class Traces:
    """Closed-loop traces of N episodes, n + 1 samples each (SI units)."""

    t: np.ndarray            # (n+1,) time [s]
    ref: np.ndarray          # (4, n+1) r, r_dot, r_ddot, r_dddot (shared by all episodes)
    position: np.ndarray     # (N, n+1) measured position xi1 [m]
    velocity: np.ndarray     # (N, n+1) measured velocity xi2 [m/s]
    pressure: np.ndarray     # (N, n+1) measured load pressure xi3 [Pa]
    u: np.ndarray            # (N, n+1) valve command after the current limit [A]
    u_unlimited: np.ndarray  # (N, n+1) law output before the limit [A]
    saturated: np.ndarray    # (N, n+1) bool, the limit clipped the command
    estimates: np.ndarray    # (N, n+1, E) adaptive estimates / integrator / surface (see estimate_names)
    estimate_names: tuple[str, ...]
    diverged: np.ndarray     # (N,) bool, |position| exceeded DIVERGENCE_POSITION or went non-finite
    law: str
    gains: np.ndarray        # (N, G)
    control_rate_hz: float
    dt: float                # plant tick [s]
    ratio: int               # plant ticks per control period
    current_limit: float     # [A]
    meta: dict = field(default_factory=dict)

    @property
    def r(self) -> np.ndarray:
        """(n+1,) reference position [m]."""
        return self.ref[0]

    @property
    def e1(self) -> np.ndarray:
        """(N, n+1) position error xi1 - r [m]."""
        return self.position - self.ref[0]

    def episode(self, m: int) -> Traces:
        """Traces of episode m alone (N = 1)."""
        sl = slice(m, m + 1)
        return Traces(self.t, self.ref, self.position[sl], self.velocity[sl], self.pressure[sl], self.u[sl],
                      self.u_unlimited[sl], self.saturated[sl], self.estimates[sl], self.estimate_names,
                      self.diverged[sl], self.law, self.gains[sl], self.control_rate_hz, self.dt, self.ratio,
                      self.current_limit, dict(self.meta))


@numba.njit(cache=True)
def _blank_from(m: int, k0: int, pos: np.ndarray, vel: np.ndarray, prs: np.ndarray, U: np.ndarray,
                UU: np.ndarray, EST: np.ndarray, rec_est: bool) -> None:
    """NaN in episode m's traces from sample k0 on (after a divergence)."""
    pos[m, k0:] = math.nan
    vel[m, k0:] = math.nan
    prs[m, k0:] = math.nan
    U[m, k0:] = math.nan
    UU[m, k0:] = math.nan
    if rec_est:
        EST[m, k0:, :] = math.nan


@numba.njit(cache=True)
def _delayed(ring: np.ndarray, k: int, u: float, delay: int) -> float:
    """The command that reaches the valve at tick k: the one answering state k - delay (``ring`` holds the
    held command of the last delay + 1 ticks, primed with the initial command)."""
    if delay == 0:
        return u
    ring[k % (delay + 1)] = u
    return ring[(k + 1) % (delay + 1)]


@numba.njit(cache=True)
def _alive(x: np.ndarray) -> bool:
    return math.isfinite(x[0]) and math.isfinite(x[1]) and math.isfinite(x[2]) \
        and abs(x[2]) <= DIVERGENCE_POSITION


@numba.njit(cache=True)
def _episode(m: int, law: int, g: np.ndarray, cs: np.ndarray, nominal: np.ndarray, p: np.ndarray,
             x0: np.ndarray, ref: np.ndarray, D: np.ndarray, noise: np.ndarray, ratio: int, dt: float,
             slots: np.ndarray, pos: np.ndarray, vel: np.ndarray, prs: np.ndarray, U: np.ndarray,
             UU: np.ndarray, EST: np.ndarray, rec_est: bool, delay: int) -> bool:
    """Episode m into row m of the traces; returns True if it diverged (its trace is NaN from there)."""
    n1 = ref.shape[0]
    nn = noise.shape[1]
    nd = D.shape[1]
    x = x0.copy()
    meas = np.empty(3)
    u = cs[C_U_PREV]
    uu = u
    ring = np.full(delay + 1, u)   # commands in flight (transport delay of ``delay`` plant ticks)
    h = 0.0                        # integrator step carried from tick to tick (as in the plant node)
    for k in range(n1):
        meas[0], meas[1], meas[2] = measure(x, noise[m, k % nn], p)
        if k % ratio == 0:
            u, uu = laws.control_step(law, meas, ref[k], g, cs, nominal, dt * ratio)
        u_apply = _delayed(ring, k, u, delay)
        pos[m, k] = meas[0]
        vel[m, k] = meas[1]
        prs[m, k] = meas[2]
        U[m, k] = u
        UU[m, k] = uu
        if rec_est:
            for j in range(slots.shape[0]):
                EST[m, k, j] = cs[slots[j]]
        if k + 1 < n1:
            x, h = plant_tick_carry(x, u_apply, k * dt, p, D[m, k % nd], h)
            if not _alive(x):
                _blank_from(m, k + 1, pos, vel, prs, U, UU, EST, rec_est)
                return True
    return False


@numba.njit(cache=True, parallel=True)
def _run_batch(law: int, G: np.ndarray, C0: np.ndarray, nominal: np.ndarray, p: np.ndarray, x0: np.ndarray,
               ref: np.ndarray, D: np.ndarray, noise: np.ndarray, ratio: int, dt: float, slots: np.ndarray,
               pos: np.ndarray, vel: np.ndarray, prs: np.ndarray, U: np.ndarray, UU: np.ndarray,
               EST: np.ndarray, div: np.ndarray, rec_est: bool, delay: int) -> None:
    """N closed-loop episodes (prange); ``delay``: command transport delay in plant ticks."""
    for m in numba.prange(G.shape[0]):
        div[m] = _episode(m, law, G[m].copy(), C0[m].copy(), nominal, p, x0, ref, D, noise, ratio, dt, slots,
                          pos, vel, prs, U, UU, EST, rec_est, delay)


def _refresh_jit_cache() -> None:
    """Flush the cached kernels of this module (``_run_batch`` and the episode loop it calls, which inline
    the plant tick and every law) when this file, the plant model or a law changed."""
    import sys

    import ehss_plant.model as plant_model

    from . import _jitcache

    here = Path(__file__).resolve()
    deps = [here, Path(plant_model.__file__), *(here.parent / 'laws').glob('*.py')]
    _jitcache.refresh(_jitcache.jitted_in(sys.modules[__name__]), deps, 'closed_loop')


_refresh_jit_cache()


def _plant_for_rate(plant: PlantParams, control_rate_hz: float) -> tuple[PlantParams, int]:
    period = 1.0 / float(control_rate_hz)
    if period < plant.dt * (1 - 1e-9):
        return plant.replace(dt=period), 1
    ratio = int(round(period / plant.dt))
    if ratio < 1 or abs(ratio * plant.dt - period) > 1e-9 * period:
        raise ValueError(f'control period {period:g} s is not a multiple of the plant tick {plant.dt:g} s')
    return plant, ratio


def _episode_rows(name: str, gains, seeds, n_episodes: int | None) -> tuple[np.ndarray, np.ndarray]:
    """(N, G) gain rows and (N,) seeds of a batch, broadcast from one row / one seed where given so."""
    if gains is None or isinstance(gains, dict):
        G = laws.gain_vector(name, gains)[None, :]
    else:
        G = np.atleast_2d(np.asarray(gains, dtype=np.float64))
    if G.shape[1] != len(laws.GAIN_TABLE[name]):
        raise ValueError(f'{name} takes {len(laws.GAIN_TABLE[name])} gains, got {G.shape[1]}')
    seeds_arr = np.atleast_1d(np.asarray(seeds, dtype=np.int64))
    n_ep = max(G.shape[0], seeds_arr.size, int(n_episodes or 1))
    if G.shape[0] == 1 and n_ep > 1:
        G = np.repeat(G, n_ep, axis=0)
    if seeds_arr.size == 1 and n_ep > 1:
        seeds_arr = np.repeat(seeds_arr, n_ep)
    if G.shape[0] != n_ep or seeds_arr.size != n_ep:
        raise ValueError(f'gains ({G.shape[0]}) and seeds ({seeds_arr.size}) must have one row per episode')
    return np.ascontiguousarray(G), seeds_arr


def _delay_ticks(value) -> int:
    delay = int(value)
    if delay != value or delay < 0:
        raise ValueError(f'command_delay_ticks must be an integer >= 0 (plant ticks), got {value!r}')
    return delay


def _random_streams(plant: PlantParams, n: int, seeds: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Per episode: random-disturbance samples D (N, n or 1) and sensor-noise draws (N, n+1 or 1, 3)."""
    n_ep = seeds.size
    noise_on = plant.noise_position > 0 or plant.noise_velocity > 0 or plant.noise_pressure > 0
    rand_on = plant.disturbance == 'random' and plant.dist_amplitude != 0.0
    D = np.zeros((n_ep, n if rand_on else 1))
    noise = np.zeros((n_ep, n + 1 if noise_on else 1, 3))
    if noise_on or rand_on:
        for m in range(n_ep):
            st = draw_streams(plant, n, int(seeds[m]))
            if rand_on:
                D[m] = st.d_rand
            if noise_on:
                noise[m] = st.noise
    return D, noise


@dataclass(frozen=True)
class EpisodeSetup:
    """The inputs of a batch of closed-loop episodes, resolved (``episode_setup``): what ``simulate_batch``
    and the lane-parallel evaluator (``ehss_controller.lanes``) both start from."""

    lid: int                  # law id
    name: str                 # law name
    G: np.ndarray             # (N, G) gain rows
    seeds: np.ndarray         # (N,) scenario seeds
    n_episodes: int
    delay: int                # command transport delay [plant ticks]
    plant: PlantParams        # at the plant tick of the control rate
    ratio: int                # plant ticks per control tick
    p: np.ndarray             # packed plant
    nominal: np.ndarray       # the controller's model vector
    spec: ReferenceSpec
    n: int                    # plant ticks
    t: np.ndarray             # (n + 1,) [s]
    ref4: np.ndarray          # (4, n + 1) reference and derivatives
    ref: np.ndarray           # (n + 1, 4) contiguous
    D: np.ndarray             # random-disturbance streams
    noise: np.ndarray         # sensor-noise streams
    C0: np.ndarray            # (N, CSTATE_SIZE) initial controller states (a copy)


def episode_setup(law: str | int, gains: np.ndarray | dict | None, plant: PlantParams | None,
                  reference: ReferenceSpec | str | None, duration: float, control_rate_hz: float,
                  seeds: int | np.ndarray | list[int], nominal: np.ndarray | None, current_limit: float,
                  cstate0: np.ndarray | None, n_episodes: int | None,
                  command_delay_ticks: int) -> EpisodeSetup:
    """Resolve ``simulate_batch``'s arguments (same meaning and defaults) into an :class:`EpisodeSetup`."""
    lid = laws.law_id(law)
    name = laws.law_name(lid)
    G, seeds_arr = _episode_rows(name, gains, seeds, n_episodes)
    n_ep = G.shape[0]
    delay = _delay_ticks(command_delay_ticks)
    plant = plant or PlantParams()
    plant, ratio = _plant_for_rate(plant, control_rate_hz)
    p = plant.pack()
    nominal = laws.nominal_vector(PlantParams(), current_limit) if nominal is None else \
        np.asarray(nominal, dtype=np.float64)
    spec = reference if isinstance(reference, ReferenceSpec) else (
        ReferenceSpec.parse(reference) if reference else DEFAULT_REFERENCE)
    n = int(round(duration / plant.dt))
    t = np.arange(n + 1) * plant.dt
    ref4 = evaluate(spec, t)
    ref = np.ascontiguousarray(ref4.T)
    D, noise = _random_streams(plant, n, seeds_arr)
    C0 = np.zeros((n_ep, laws.CSTATE_SIZE)) if cstate0 is None else np.ascontiguousarray(
        np.broadcast_to(np.asarray(cstate0, dtype=np.float64), (n_ep, laws.CSTATE_SIZE)))
    return EpisodeSetup(lid, name, G, seeds_arr, n_ep, delay, plant, ratio, p, nominal, spec, n, t, ref4, ref,
                        D, noise, C0)


def simulate_batch(law: str | int, gains: np.ndarray | dict | None, plant: PlantParams | None = None,
                   reference: ReferenceSpec | str | None = None, duration: float = 20.0,
                   control_rate_hz: float = 1000.0, seeds: int | np.ndarray | list[int] = 0,
                   nominal: np.ndarray | None = None, current_limit: float = laws.DEFAULT_CURRENT_LIMIT,
                   cstate0: np.ndarray | None = None, n_episodes: int | None = None,
                   record_estimates: bool = True, command_delay_ticks: int = 0) -> Traces:
    """Run N closed-loop episodes of ``duration`` [s] in one jitted kernel (prange over episodes).

    gains: (N, G) array, one row per episode, a (G,) row, a dict of overrides, or None (defaults).
    plant: true plant (``PlantParams``; default Table 1 with the paper's d = 0.1 m/s is *not* implied:
    pass ``paper_step_plant()`` for the paper's experiment). nominal: the controller's model vector
    (default ``laws.nominal_vector(PlantParams(), current_limit)``: Table 1). seeds: one per episode
    (scenario random streams) or one for all. record_estimates=False skips the (N, n+1, E) estimate traces
    (``Traces.estimates`` is then (N, 0, E)): less memory traffic for the tuner. command_delay_ticks:
    transport delay of the command in plant ticks, as the plant node's lockstep parameter of the same
    name: the command answering state k is applied over tick k + delay (0 = lockstep without delay; a
    realtime run whose answers miss the next deadline sees 1-2). ``Traces.u`` stays the command as
    computed, ``Traces.meta`` records the delay. Returns ``Traces`` at the plant tick."""
    e = episode_setup(law, gains, plant, reference, duration, control_rate_hz, seeds, nominal, current_limit,
                      cstate0, n_episodes, command_delay_ticks)
    slots = np.array(laws.ESTIMATE_SLOTS[e.name], dtype=np.int64)
    shape = (e.n_episodes, e.n + 1)
    pos, vel, prs, U, UU = (np.empty(shape) for _ in range(5))
    EST = np.empty((e.n_episodes, e.n + 1 if record_estimates else 0, slots.size))
    div = np.zeros(e.n_episodes, dtype=np.bool_)
    _run_batch(e.lid, e.G, e.C0, e.nominal, e.p, e.plant.initial_state(), e.ref, e.D, e.noise, e.ratio,
               e.plant.dt, slots, pos, vel, prs, U, UU, EST, div, bool(record_estimates), e.delay)
    lim = float(e.nominal[laws.common.N_UMAX])
    sat = (np.abs(UU) > lim) if lim > 0 else np.zeros(shape, dtype=bool)
    return Traces(e.t, e.ref4, pos, vel, prs, U, UU, sat, EST, laws.ESTIMATE_NAMES[e.name], div, e.name,
                  e.G, float(control_rate_hz), e.plant.dt, e.ratio, lim,
                  {'reference': str(e.spec), 'duration': float(duration), 'seeds': e.seeds.tolist(),
                   'command_delay_ticks': e.delay})


def simulate(law: str | int, gains: np.ndarray | dict | None = None, plant: PlantParams | None = None,
             reference: ReferenceSpec | str | None = None, duration: float = 20.0,
             control_rate_hz: float = 1000.0, seed: int = 0, **kw) -> Traces:
    """One closed-loop episode (``simulate_batch`` with N = 1)."""
    return simulate_batch(law, gains, plant, reference, duration, control_rate_hz, seed, **kw)



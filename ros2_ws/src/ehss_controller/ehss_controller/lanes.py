"""Lane-parallel closed-loop evaluator (pure, numba): eq. (5.1) for many candidates, no traces.

``objective_lanes`` runs N closed-loop episodes as lanes that advance tick by tick together: at every
tick each lane reads its sensors (``ehss_plant.model.measure``), runs its control law
(``laws.control_step``) every ``ratio`` ticks, and then all lanes' plants advance one tick in one call of
``ehss_plant.lanes.advance_lanes`` (stage-major over the lanes; see that module). The objective of eq.
(5.1) and the divergence flag are accumulated inside the kernel at the 0.01 s samples, so no full-rate
trace is written. Every lane computes exactly what ``closed_loop.simulate_batch`` computes for that
episode, in the same order, and the sums are taken in the order of ``objective.objective``: the
objectives are bit for bit those of the trace path (tests hold this over laws, references, seeds and
plant options).

Lanes are cut into groups that ``prange`` spreads over the cores (by default as few groups as there are
numba threads, at most ``MAX_GROUP`` lanes each: wider groups fill the SIMD registers better); the
candidates of a group share every tick, so a group is as slow as its slowest lane per tick, while a
finished lane costs nothing in the rounds of the others. Measured in docs/tuner.md.
"""
from __future__ import annotations

import math

import numba
import numpy as np

from ehss_plant.lanes import advance_lanes, workspace
from ehss_plant.model import P_DT, PlantParams, measure

from . import laws
from .closed_loop import DIVERGENCE_POSITION, episode_setup
from .laws.common import C_U_PREV
from .objective import SAMPLE_PERIOD, sample_indices
from .reference import ReferenceSpec

__all__ = ['objective_lanes', 'MAX_GROUP', 'default_group']

#: the widest default group (lanes of one thread)
MAX_GROUP = 64


def default_group(n_episodes: int, threads: int | None = None) -> int:
    """Lanes per group for ``n_episodes``: one group per numba thread (``threads``; default the current
    number), at most ``MAX_GROUP`` lanes each."""
    threads = int(threads or numba.get_num_threads())
    return max(1, min(MAX_GROUP, -(-int(n_episodes) // max(1, threads))))


@numba.njit(cache=True)
def _hold(j: int, k: int, u: float, delay: int, ring: np.ndarray) -> float:
    """The command applied over tick k: u itself, or with a transport delay of ``delay`` ticks the one
    issued ``delay`` ticks earlier (``closed_loop._episode``'s ring of commands in flight)."""
    if delay == 0:
        return u
    ring[j, k % (delay + 1)] = u
    return ring[j, (k + 1) % (delay + 1)]


@numba.njit(cache=True)
def _check_alive(X: np.ndarray, alive: np.ndarray, lane0: int, k: int, last_sample: int, se: np.ndarray,
                 su: np.ndarray, div: np.ndarray) -> None:
    """Lanes whose plant left the finite, |x3| <= DIVERGENCE_POSITION states after tick k are stopped and
    flagged; their sums become NaN when a sample of the trace path would have been NaN (k + 1 on)."""
    for j in range(X.shape[1]):
        if alive[j] and not (math.isfinite(X[0, j]) and math.isfinite(X[1, j]) and math.isfinite(X[2, j])
                             and abs(X[2, j]) <= DIVERGENCE_POSITION):
            alive[j] = False
            div[lane0 + j] = True
            if k + 1 <= last_sample:
                se[j] = math.nan
                su[j] = math.nan


@numba.njit(cache=True)
def _group(lane0: int, nl: int, law: int, G: np.ndarray, C: np.ndarray, nominal: np.ndarray, p: np.ndarray,
           x0: np.ndarray, ref: np.ndarray, D: np.ndarray, noise: np.ndarray, ratio: int, dt: float,
           delay: int, stride: int, last_sample: int, err: np.ndarray, eff: np.ndarray, div: np.ndarray,
           work: np.ndarray) -> None:
    """Episodes lane0 .. lane0 + nl - 1 as the lanes of one group (the ``closed_loop._episode`` loop,
    lane by lane, the plant step for all lanes at once)."""
    n1 = ref.shape[0]
    nn = noise.shape[1]
    nd = D.shape[1]
    X = np.empty((4, nl))
    H = np.zeros(nl)
    Ua = np.empty(nl)
    Dk = np.empty(nl)
    u = np.empty(nl)
    ring = np.empty((nl, delay + 1))
    lanes = np.empty(nl, dtype=np.int64)
    alive = np.ones(nl, dtype=np.bool_)
    W = workspace(nl)
    wk = np.zeros((3, nl), dtype=np.int64)
    meas = np.empty(3)
    se = np.zeros(nl)
    su = np.zeros(nl)
    for j in range(nl):
        X[0, j], X[1, j], X[2, j], X[3, j] = x0[0], x0[1], x0[2], x0[3]
        u[j] = C[lane0 + j, C_U_PREV]
        ring[j, :] = u[j]
    xj = np.empty(4)
    for k in range(n1):
        sample = k >= stride and k % stride == 0
        na = 0
        for j in range(nl):
            if not alive[j]:
                continue
            m = lane0 + j
            xj[0], xj[1], xj[2], xj[3] = X[0, j], X[1, j], X[2, j], X[3, j]
            meas[0], meas[1], meas[2] = measure(xj, noise[m, k % nn], p)
            if k % ratio == 0:
                u[j], _ = laws.control_step(law, meas, ref[k], G[m], C[m], nominal, dt * ratio)
            Ua[j] = _hold(j, k, u[j], delay, ring)
            if sample:
                e = meas[0] - ref[k, 0]
                se[j] += e * e
                su[j] += u[j] * u[j]
            Dk[j] = D[m, k % nd]
            lanes[na] = j
            na += 1
        if k + 1 >= n1 or na == 0:
            continue
        advance_lanes(X, Ua, k * dt, p[P_DT], p, Dk, H, lanes, na, W, wk)
        _check_alive(X, alive, lane0, k, last_sample, se, su, div)
    for j in range(nl):
        err[lane0 + j] = se[j]
        eff[lane0 + j] = su[j]
        for r in range(3):
            work[r, lane0 + j] = wk[r, j]


@numba.njit(cache=True, parallel=True)
def _run_lanes(law: int, G: np.ndarray, C: np.ndarray, nominal: np.ndarray, p: np.ndarray, x0: np.ndarray,
               ref: np.ndarray, D: np.ndarray, noise: np.ndarray, ratio: int, dt: float, delay: int,
               stride: int, last_sample: int, group: int, err: np.ndarray, eff: np.ndarray, div: np.ndarray,
               work: np.ndarray) -> None:
    n = G.shape[0]
    n_groups = (n + group - 1) // group
    for g in numba.prange(n_groups):
        lane0 = g * group
        nl = min(group, n - lane0)
        _group(lane0, nl, law, G, C, nominal, p, x0, ref, D, noise, ratio, dt, delay, stride, last_sample,
               err, eff, div, work)


def _refresh_jit_cache() -> None:
    """Flush the cached kernels of this module and of ``ehss_plant.lanes`` when a file they inline changed
    (the plant model, the plant's lane kernel, the closed loop, a law): see ``_jitcache``."""
    import sys
    from pathlib import Path

    import ehss_plant.lanes as plant_lanes
    import ehss_plant.model as plant_model

    from . import _jitcache

    here = Path(__file__).resolve()
    deps = [here, here.parent / 'closed_loop.py', Path(plant_model.__file__), Path(plant_lanes.__file__),
            *(here.parent / 'laws').glob('*.py')]
    _jitcache.refresh(_jitcache.jitted_in(sys.modules[__name__], plant_lanes), deps, 'lanes')


_refresh_jit_cache()


def objective_lanes(law: str | int, gains: np.ndarray | dict | None, plant: PlantParams | None = None,
                    reference: ReferenceSpec | str | None = None, duration: float = 20.0,
                    control_rate_hz: float = 1000.0, seeds: int | np.ndarray | list[int] = 0,
                    nominal: np.ndarray | None = None, current_limit: float = laws.DEFAULT_CURRENT_LIMIT,
                    cstate0: np.ndarray | None = None, n_episodes: int | None = None,
                    command_delay_ticks: int = 0, gamma1: float = 1.0, gamma2: float = 1.0,
                    group: int | None = None, sample_period: float = SAMPLE_PERIOD) -> dict[str, np.ndarray]:
    """Eq. (5.1) of N closed-loop episodes, computed lane-parallel without traces.

    Arguments as ``closed_loop.simulate_batch`` (same defaults), plus the objective's weights
    ``gamma1``, ``gamma2`` and ``group`` (lanes per group; default ``default_group``). Returns
    ``objective`` (N,) (+inf for a
    non-finite episode, as ``objective.objective``), ``objective_error``, ``objective_effort`` (the two
    sums), ``diverged`` (N,) float 0/1, and the plant integrator's work per episode ``attempts``,
    ``rejected``, ``forced`` (N,) int."""
    if group is not None and int(group) < 1:
        raise ValueError(f'group must be >= 1 (got {group!r})')
    e = episode_setup(law, gains, plant, reference, duration, control_rate_hz, seeds, nominal, current_limit,
                      cstate0, n_episodes, command_delay_ticks)
    n_ep, n = e.n_episodes, e.n
    group = default_group(n_ep) if group is None else int(group)
    idx = sample_indices(e.t, sample_period)
    stride = int(idx[0]) if idx.size else n + 1
    last_sample = int(idx[-1]) if idx.size else -1
    G = np.array(e.G)   # the laws may write their gains row (as closed_loop's per-episode copy)
    err = np.zeros(n_ep)
    eff = np.zeros(n_ep)
    div = np.zeros(n_ep, dtype=np.bool_)
    work = np.zeros((3, n_ep), dtype=np.int64)
    _run_lanes(e.lid, G, e.C0, e.nominal, e.p, e.plant.initial_state(), e.ref, e.D, e.noise, e.ratio,
               e.plant.dt, e.delay, stride, last_sample, group, err, eff, div, work)
    e_part = gamma1 * err
    u_part = gamma2 * eff
    obj = e_part + u_part
    obj = np.where(np.isfinite(obj), obj, np.inf)
    return {'objective': obj, 'objective_error': e_part, 'objective_effort': u_part,
            'diverged': div.astype(float), 'attempts': work[0], 'rejected': work[1], 'forced': work[2]}

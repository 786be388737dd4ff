"""The plant's previous integration scheme, kept for comparisons only (``bench plant``, envelope study).

``n`` classic RK4 sub-steps per 1 ms tick (3 before the envelope work) on the model's own right-hand side
(``ehss_plant.model._rhs``: the same physical valve and load), spool lag off. The product kernel is
``ehss_plant.model`` (Dormand-Prince 5(4) with error control); see docs/plant.md.
"""
from __future__ import annotations

import numba
import numpy as np

from ehss_plant import model as m


@numba.njit(cache=True)
def rk4_tick(x1: float, x2: float, x3: float, u: float, t: float, p: np.ndarray, n: int):
    """One tick of n RK4 sub-steps with the valve-saturated command held."""
    ul = m.limit_current(u, p)
    h = p[m.P_DT] / n
    hh = 0.5 * h
    for j in range(n):
        tj = t + j * h
        a1, a2, a3 = m._rhs(tj, x1, x2, x3, ul, p, 0.0)
        b1, b2, b3 = m._rhs(tj + hh, x1 + hh * a1, x2 + hh * a2, x3 + hh * a3, ul, p, 0.0)
        c1, c2, c3 = m._rhs(tj + hh, x1 + hh * b1, x2 + hh * b2, x3 + hh * b3, ul, p, 0.0)
        e1, e2, e3 = m._rhs(tj + h, x1 + h * c1, x2 + h * c2, x3 + h * c3, ul, p, 0.0)
        x1 = x1 + h / 6.0 * (a1 + 2.0 * b1 + 2.0 * c1 + e1)
        x2 = x2 + h / 6.0 * (a2 + 2.0 * b2 + 2.0 * c2 + e2)
        x3 = x3 + h / 6.0 * (a3 + 2.0 * b3 + 2.0 * c3 + e3)
    return x1, x2, x3, ul


@numba.njit(cache=True)
def rk4_run(x0: np.ndarray, U: np.ndarray, p: np.ndarray, n: int) -> np.ndarray:
    """Open-loop run with commands U (n_ticks,) -> states (n_ticks+1, 4)."""
    out = np.empty((U.shape[0] + 1, 4))
    out[0] = x0
    x1, x2, x3 = x0[0], x0[1], x0[2]
    for k in range(U.shape[0]):
        x1, x2, x3, ul = rk4_tick(x1, x2, x3, U[k], k * p[m.P_DT], p, n)
        out[k + 1, 0] = x1
        out[k + 1, 1] = x2
        out[k + 1, 2] = x3
        out[k + 1, 3] = ul
    return out


@numba.njit(cache=True)
def pid_episode(p: np.ndarray, n: int, kp: float, ki: float, kd: float, r: float, n_rk4: int):
    """The PID loop of docs/plant.md for n ticks: (final position, objective 5.1 sampled every 10 ticks);
    n_rk4 > 0 integrates with the RK4 scheme, 0 with the product kernel."""
    x1 = x2 = x3 = x4 = 0.0
    integ = 0.0
    dt = p[m.P_DT]
    J = 0.0
    h = 0.0   # the product kernel's carried step
    for k in range(n):
        e = r - x3
        integ += e * dt
        u = kp * e + ki * integ - kd * x2
        if n_rk4 > 0:
            x1, x2, x3, x4 = rk4_tick(x1, x2, x3, u, k * dt, p, n_rk4)
        else:
            x1, x2, x3, x4, _, _, _, h = m._advance(x1, x2, x3, x4, u, k * dt, dt, p, 0.0, h)
        if (k + 1) % 10 == 0:
            J += (x3 - r) ** 2 + u * u
    return x3, J


@numba.njit(cache=True, parallel=True)
def pid_batch(N: int, p: np.ndarray, n: int, kp: float, ki: float, kd: float, r: float) -> np.ndarray:
    """N copies of the product-kernel PID episode, prange over episodes: final positions (N,)."""
    out = np.empty(N)
    for j in numba.prange(N):
        out[j] = pid_episode(p, n, kp, ki, kd, r, 0)[0]
    return out


def rk4_states(x0: np.ndarray, U: np.ndarray, p: np.ndarray, n_sub: int = 3) -> np.ndarray:
    """States (n+1, 4) of ``n_sub`` RK4 sub-steps per tick (the pre-envelope scheme) on the same model."""
    return rk4_run(np.asarray(x0, dtype=float), np.asarray(U, dtype=float), p, int(n_sub))

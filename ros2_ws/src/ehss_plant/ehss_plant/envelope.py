"""The plant's accuracy envelope (pure, no rclpy): the reference solution of one tick and the hardest
command patterns, shared by the plant's tests and the tests of the plant under closed-loop control.

- ``ivp_tick(p, x, u, t, d_rand, method, duration)``: one zero-order-hold interval of the model integrated
  by ``scipy.integrate.solve_ivp`` at rtol 1e-10 on the kernel's own right-hand side
  (``ehss_plant.model.derivative``): the reference the jitted kernel is held to (docs/plant.md).
- ``bang_bang(n, rated)``, ``telegraph(n, rated, hold, seed)``: command sequences [A] at the valve's
  rating (every tick reversed; random levels -1/0/+1 held ``hold`` ticks).
"""

from __future__ import annotations

import numpy as np

from . import model as m


def ivp_tick(p: np.ndarray, x: np.ndarray, u: float, t: float, d_rand: float = 0.0,
             method: str = 'DOP853', duration: float | None = None) -> np.ndarray:
    """Reference for one ZOH interval [t, t + duration (default dt)] s: solve_ivp at rtol 1e-10 on the
    same right-hand side; RuntimeError when the solver fails."""
    from scipy.integrate import solve_ivp

    x = x.copy()
    if p[m.P_TAU_V] <= 0.0:
        x[3] = m.limit_current(u, p)
    atol = [1e-10 * p[m.P_PD], 1e-13, 1e-13, 1e-13] if method == 'Radau' else 1e-13
    sol = solve_ivp(lambda tt, xx: m.derivative(tt, xx, u, p, d_rand), (t, t + (duration or p[m.P_DT])), x,
                    method=method, rtol=1e-10, atol=atol)
    if not sol.success:
        raise RuntimeError(f'solve_ivp ({method}) failed: {sol.message}')
    return sol.y[:, -1].copy()


def bang_bang(n: int, rated: float) -> np.ndarray:
    """``n`` ticks of +rated, -rated, ... [A]."""
    return rated * (-1.0) ** np.arange(n)


def telegraph(n: int, rated: float, hold: int, seed: int) -> np.ndarray:
    """``n`` ticks of random levels (-1, 0, +1) x rated [A], each held ``hold`` ticks (seeded)."""
    levels = np.random.default_rng(seed).choice([-1.0, 0.0, 1.0], n // hold + 1)
    return rated * np.repeat(levels, hold)[:n]

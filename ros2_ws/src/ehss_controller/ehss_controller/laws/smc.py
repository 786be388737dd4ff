"""Sliding-mode control for the third-order strict-feedback EHSS model (the paper's comparison).

Design (standard, e.g. Slotine & Li ch. 7; documented in docs/controllers.md):

- errors e1 = xi1 - r, e2 = xi2 - r_dot, e3 = f(xi) - r_ddot with f from the nominal model (beta = kl);
- surface s = e3 + 2 lambda e2 + lambda^2 e1 (on s = 0: e1 has a double pole at -lambda);
- e3_dot = A(xi3, sign u) u + F0(xi, u_prev) - r_dddot with the nominal drift
  F0 = (S/mt)(4B/Vt)(-alpha xi3/(1 + gamma|u_prev|) - S xi2) - (b0/mt) f - (kl/mt) xi2;
- v = -F0 + r_dddot - 2 lambda e3 - lambda^2 e2 - K sw(s/phi) - k_s s, u = v / A(xi3, sign v)
  (exact inversion of the valve square root); sw = sat(s/phi) (boundary layer) or sign(s) when phi = 0.
"""
from __future__ import annotations

import numba
import numpy as np

from .common import (
    C_E1,
    C_E2,
    C_E3,
    C_SURF,
    C_U_PREV,
    N_ALPHA,
    N_B,
    N_B0,
    N_GAMMA,
    N_KL,
    N_MT,
    N_S,
    N_VT,
    SMC_K,
    SMC_KS,
    SMC_LAMBDA,
    SMC_PHI,
    f_accel,
    switch_fn,
    valve_gain,
)


@numba.njit(cache=True)
def smc_step(meas: np.ndarray, ref: np.ndarray, gains: np.ndarray, cstate: np.ndarray,
             nominal: np.ndarray, dt: float) -> float:
    """Sliding-mode law: unlimited valve current u [A]; stores e1..e3 and s in cstate."""
    xi1, xi2, xi3 = meas[0], meas[1], meas[2]
    lam = gains[SMC_LAMBDA]
    B, Vt, S, mt = nominal[N_B], nominal[N_VT], nominal[N_S], nominal[N_MT]
    b0, kl = nominal[N_B0], nominal[N_KL]
    f = f_accel(xi1, xi2, xi3, kl, nominal)
    e1 = xi1 - ref[0]
    e2 = xi2 - ref[1]
    e3 = f - ref[2]
    s = e3 + 2.0 * lam * e2 + lam * lam * e1
    leak = nominal[N_ALPHA] * xi3 / (1.0 + nominal[N_GAMMA] * abs(cstate[C_U_PREV]))
    f0 = (S / mt) * (4.0 * B / Vt) * (-leak - S * xi2) - (b0 / mt) * f - (kl / mt) * xi2
    phi = gains[SMC_PHI]
    mode = 2 if phi > 0.0 else 1
    v = (-f0 + ref[3] - 2.0 * lam * e3 - lam * lam * e2 - gains[SMC_K] * switch_fn(s, mode, phi)
         - gains[SMC_KS] * s)
    u = v / valve_gain(xi3, v, nominal)
    cstate[C_E1] = e1
    cstate[C_E2] = e2
    cstate[C_E3] = e3
    cstate[C_SURF] = s
    return u

"""PID position control with back-calculation anti-windup (the classical baseline).

u = -(Kp e1 + Ki I + Kd e2), I = integral of e1; after the current limit the dispatcher calls
``pid_after_limit`` which advances I_dot = e1 + (u_unlimited - u)/(Ki Tt) (back-calculation, Astrom &
Hagglund), so I stops winding up while the valve is saturated. e3 is logged from the nominal model.
"""
from __future__ import annotations

import numba
import numpy as np

from .common import C_E1, C_E2, C_E3, C_LAW, C_SURF, N_KL, PID_KD, PID_KI, PID_KP, PID_TT, f_accel

I_SLOT = C_LAW


@numba.njit(cache=True)
def pid_step(meas: np.ndarray, ref: np.ndarray, gains: np.ndarray, cstate: np.ndarray,
             nominal: np.ndarray, dt: float) -> float:
    """PID law: unlimited valve current u [A] (the integrator advances in ``pid_after_limit``)."""
    e1 = meas[0] - ref[0]
    e2 = meas[1] - ref[1]
    cstate[C_E1] = e1
    cstate[C_E2] = e2
    cstate[C_E3] = f_accel(meas[0], meas[1], meas[2], nominal[N_KL], nominal) - ref[2]
    cstate[C_SURF] = e1
    return -(gains[PID_KP] * e1 + gains[PID_KI] * cstate[I_SLOT] + gains[PID_KD] * e2)


@numba.njit(cache=True)
def pid_after_limit(u: float, u_unl: float, gains: np.ndarray, cstate: np.ndarray, dt: float) -> None:
    """Integrator update with back-calculation anti-windup, given limited u and unlimited u_unl [A]."""
    ki = gains[PID_KI]
    if ki <= 0.0:
        return
    aw = 0.0
    tt = gains[PID_TT]
    if tt > 0.0:
        aw = (u_unl - u) / (ki * tt)
    cstate[I_SLOT] += dt * (cstate[C_E1] + aw)

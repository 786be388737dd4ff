"""Adaptive backstepping of the paper's section 3, re-derived so that its adaptation adapts (law id 0).

Same coordinates, surface and Lyapunov function as the paper (eqs. 2.4, 3.6, 3.7, 3.13), with the two
constant unknowns of (2.1) estimated from their coefficients in V_dot (docs/controllers.md, "Adaptive
backstepping", equations B1-B9):

- d_hat: the velocity-level disturbance d; the surfaces use e1_dot = xi2 + d_hat (e2 = xi2 + d_hat - r_dot);
- dkl_hat: the stiffness error, beta_hat = kl + dkl_hat, in e3 = f_hat(xi) - r_ddot with
  f_hat = (S xi3 - b0 xi2 - beta_hat xi1)/mt; its regressor is xi1 (the spring force beta xi1);
- update laws (B7): d_hat_dot = gamma1 Y_d + omega_d^2 e_o (the coefficient of d_tilde in V_dot plus the
  prediction error e_o of the position channel, ``common.disturbance_observer``: composite adaptation),
  dkl_hat_dot = gamma1 gamma_k Y_k, projected onto |d_hat| <= d_max, |dkl_hat| <= dkl_max, the gradient
  terms frozen while the previous command was clipped by the current limit;
- u cancels the known part g(e, xi) of h_dot instead of dominating |g| with sign(h): the valve flow that
  gives h_dot = -s - k_sigma h is inverted exactly (``common.valve_inverse``), so the
  holding current comes from the model, not from a standing surface error.

The current limit is applied by the dispatcher (``laws.control_step``), not here.
"""
from __future__ import annotations

import math

import numba
import numpy as np

from .common import (
    BS_DKL_MAX,
    BS_DMAX,
    BS_GAMMA1,
    BS_GAMMA_K,
    BS_KSIGMA,
    BS_LAMBDA,
    BS_OMEGA_D,
    C_E1,
    C_E2,
    C_E3,
    C_LAW,
    C_SURF,
    C_U_PREV,
    N_ALPHA,
    N_B,
    N_B0,
    N_GAMMA,
    N_K,
    N_KL,
    N_MT,
    N_PD,
    N_S,
    N_UMAX,
    N_VT,
    alphas,
    disturbance_observer,
    f_accel,
    project,
    valve_inverse,
)

DH = C_LAW          # d_hat [m/s]
KH = C_LAW + 1      # dkl_hat [N/m]
KH_DOT = C_LAW + 2  # dkl_hat_dot of the last update [N/(m s)]
XH = C_LAW + 3      # observer: xi1_hat, previous velocity, d_hat_dot (common.disturbance_observer)


@numba.njit(cache=True)
def backstepping_step(meas: np.ndarray, ref: np.ndarray, gains: np.ndarray, cstate: np.ndarray,
                      nominal: np.ndarray, dt: float) -> float:
    """Adaptive backstepping (B1-B9): unlimited valve current u [A].

    Updates in cstate: d_hat, dkl_hat (one explicit Euler step of B7 with projection, frozen while the
    previous command was clipped), the errors e1..e3 and the surface h."""
    xi1, xi2, xi3 = meas[0], meas[1], meas[2]
    r, r1, r2, r3 = ref[0], ref[1], ref[2], ref[3]
    lam = gains[BS_LAMBDA]
    ksig = gains[BS_KSIGMA]
    B, Vt, S, mt = nominal[N_B], nominal[N_VT], nominal[N_S], nominal[N_MT]
    b0, kl = nominal[N_B0], nominal[N_KL]
    a4, a5, a6 = alphas(lam)

    dh = cstate[DH]
    kh = cstate[KH]
    beta_hat = kl + kh
    f_hat = f_accel(xi1, xi2, xi3, beta_hat, nominal)
    # errors (B1): e1_dot = xi2 + d_hat - r_dot, e2_dot = f_hat - r_ddot (certainty equivalence)
    e1 = xi1 - r
    e2 = xi2 + dh - r1
    e3 = f_hat - r2
    s = e2 + lam * e1
    h = a4 * e1 + a5 * e2 + a6 * e3                                  # eq. (3.7)

    # update laws (B7): the coefficients of d_tilde and dkl_tilde in V_dot
    yd = e1 + s / lam**3 + h * (a4 - a6 * beta_hat / mt)
    yk = (xi1 / mt) * (-s / lam**4 + h * (a6 * b0 / mt - a5))

    # control (B5): alpha6 e3_dot = -s - k_sigma h - alpha4 e2 - alpha5 e3, with
    # e3_dot = (S/mt) xi3_dot - (b0/mt) f_hat - (beta_hat/mt)(xi2 + d_hat) - (dkl_hat_dot/mt) xi1 - r_dddot;
    # the estimates' rates are those of the last update, so the output depends on the state at entry only
    e3_dot = (-s - ksig * h - a4 * e2 - a5 * e3) / a6
    xi3_dot = (mt / S) * (e3_dot + (b0 * f_hat + beta_hat * (xi2 + dh) + cstate[KH_DOT] * xi1) / mt + r3)
    q = xi3_dot * Vt / (4.0 * B) + S * xi2                           # valve flow that gives it [m^3/s]
    u = valve_inverse(q, xi3, nominal[N_K], nominal[N_ALPHA], nominal[N_GAMMA], nominal[N_PD])
    if not (math.isfinite(u) and math.isfinite(yd) and math.isfinite(yk)):
        # an overflow (an absurd measurement, e.g. 1e300 m): mark the estimates invalid instead of letting the
        # projection hide it, so a caller can roll the state back (the node does); the dispatcher holds u = 0
        cstate[DH] = math.nan
        cstate[KH] = math.nan
        return math.nan

    if dt > 0.0:
        # gradient terms frozen while the last command was clipped (the cancellation behind B7 fails there)
        lim = nominal[N_UMAX]
        grad = 0.0 if lim > 0.0 and abs(cstate[C_U_PREV]) >= lim * (1.0 - 1e-12) else gains[BS_GAMMA1]
        disturbance_observer(cstate, DH, XH, xi1, xi2, gains[BS_OMEGA_D], gains[BS_DMAX], dt, grad * yd)
        kh_new = project(kh + dt * grad * gains[BS_GAMMA_K] * yk, gains[BS_DKL_MAX])
        cstate[KH_DOT] = (kh_new - kh) / dt
        cstate[KH] = kh_new
    cstate[C_E1] = e1
    cstate[C_E2] = e2
    cstate[C_E3] = e3
    cstate[C_SURF] = h
    return u

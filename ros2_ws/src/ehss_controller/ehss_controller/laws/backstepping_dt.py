"""Adaptive backstepping that works at a 1 kHz zero-order-hold loop (law id 3, ``backstepping_dt``).

Derivation and design reasons: docs/backstepping-1khz.md (equations Dn). In short (units m, m/s, m/s^2):

- errors in physical coordinates; every pole of the error system is set by c1, c2, c3 [1/s] well inside
  the 1 kHz Nyquist band (c T <= 0.5), instead of the paper's surface whose alpha6 = 1/lambda^4 hides a
  pole at ~ -lambda^4 (D1);
- a_hat = (S xi3 - b0 xi2 - kl xi1)/mt - theta_hat . psi(xi): estimated acceleration, psi the paper's
  regressor (xi1^2, xi2^2, xi3^2) times xi1 plus stiffness and damping terms, in normalised units
  (xi1/0.1 m, xi2/0.1 m/s, xi3/10 MPa) so theta_hat is an acceleration [m/s^2] (D2);
- step 1: z1 = xi1 - r, bounded virtual velocity alpha1 = r_dot - d_hat - v_max tanh(c1 z1/v_max) (D3);
- d_hat: a disturbance observer on the position channel (D4), decoupled from the tracking errors;
- step 2: z2 = xi2 - alpha1, virtual acceleration alpha2 = alpha1_dot - zeta - c2 z2 (D5), its derivative
  computed analytically from the measured states (no numerical differentiation);
- step 3: z3 = a_hat - alpha2; the valve current inverts the known hydraulics and valve square root and
  places z3_dot = -z2 - c3 z3 - k_r sat(z3/epsilon) (D6-D7, boundary layer instead of sign());
- theta_hat_dot = -gamma_theta (psi z2 + sigma theta_hat), projected onto |theta_hat_i| <= theta_max and
  frozen while the previous command was clipped by the current limit (D8).

The current limit is applied by the dispatcher (``laws.control_step``), not here.
"""
from __future__ import annotations

import math

import numba
import numpy as np

from .common import (
    BSD_AW,
    BSD_C1,
    BSD_C2,
    BSD_C3,
    BSD_DMAX,
    BSD_EPS,
    BSD_GAMMA_TH,
    BSD_KR,
    BSD_OMEGA_D,
    BSD_SIGMA,
    BSD_THMAX,
    BSD_VMAX,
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
    disturbance_observer,
    project,
    valve_inverse,
)

#: regressor scales: position X0 [m], velocity V0 [m/s], pressure P0 [Pa] (10 MPa)
X0 = 0.1
V0 = 0.1
P0 = 1e7
#: number of adapted force terms: dkl, contact theta1..theta3 (eq. 3.1), damping
N_THETA = 5

# cstate layout of this law (C_LAW .. CSTATE_SIZE - 1)
DH = C_LAW                  # d_hat [m/s]
TH = C_LAW + 1              # theta_hat[0..4] [m/s^2]
XH = C_LAW + 1 + N_THETA    # observer: xi1_hat, previous velocity, d_hat_dot (common.disturbance_observer)
DH_DOT = XH + 2             # d_hat_dot of the last observer update [m/s^2]


@numba.njit(cache=True)
def regressor(xi1: float, xi2: float, xi3: float):
    """psi(xi) of eq. (D2), normalised: (q, q^3, q w^2, q p^2, w) with q = xi1/X0, w = xi2/V0, p = xi3/P0."""
    q = xi1 / X0
    w = xi2 / V0
    p = xi3 / P0
    return q, q * q * q, q * w * w, q * p * p, w


@numba.njit(cache=True)
def _adapt(cstate: np.ndarray, slot: int, th: float, psi: float, z2: float, gth: float, sig: float,
           thmax: float, dt: float) -> None:
    """Euler step of theta_hat_dot = -gamma_theta (psi z2 + sigma theta_hat) (D8), projected on the box."""
    cstate[slot] = project(th - dt * gth * (psi * z2 + sig * th), thmax)


@numba.njit(cache=True)
def backstepping_dt_step(meas: np.ndarray, ref: np.ndarray, gains: np.ndarray, cstate: np.ndarray,
                         nominal: np.ndarray, dt: float) -> float:
    """Sampled-data adaptive backstepping (docs/backstepping-1khz.md, D3-D9): unlimited valve current u [A].

    Updates in cstate: d_hat and theta_hat (one explicit Euler step of D8 with projection, frozen while the
    previous command was clipped), the logged errors e1 = z1, e2 = xi2 - r_dot, e3 = a_hat - r_ddot and z3."""
    xi1, xi2, xi3 = meas[0], meas[1], meas[2]
    r, r1, r2, r3 = ref[0], ref[1], ref[2], ref[3]
    c1, c2, c3 = gains[BSD_C1], gains[BSD_C2], gains[BSD_C3]
    vmax = gains[BSD_VMAX]
    wo, gth, sig = gains[BSD_OMEGA_D], gains[BSD_GAMMA_TH], gains[BSD_SIGMA]
    thmax, dmax = gains[BSD_THMAX], gains[BSD_DMAX]
    kr, eps = gains[BSD_KR], gains[BSD_EPS]

    B, Vt, S, mt = nominal[N_B], nominal[N_VT], nominal[N_S], nominal[N_MT]
    b0, kl, k, pd = nominal[N_B0], nominal[N_KL], nominal[N_K], nominal[N_PD]
    ah = 4.0 * B / Vt

    dh = cstate[DH]
    ps0, ps1, ps2, ps3, ps4 = regressor(xi1, xi2, xi3)
    t0, t1, t2, t3, t4 = cstate[TH], cstate[TH + 1], cstate[TH + 2], cstate[TH + 3], cstate[TH + 4]
    th_psi = t0 * ps0 + t1 * ps1 + t2 * ps2 + t3 * ps3 + t4 * ps4
    # g_j = sum_i theta_hat_i d psi_i / d xi_j
    q = ps0
    wn = ps4
    pn = xi3 / P0
    g1 = (t0 + 3.0 * t1 * q * q + t2 * wn * wn + t3 * pn * pn) / X0
    g2 = (2.0 * t2 * q * wn + t4) / V0
    g3 = 2.0 * t3 * q * pn / P0
    # estimated acceleration (D2)
    a_hat = (S * xi3 - b0 * xi2 - kl * xi1) / mt - th_psi

    # anti-windup: adaptation off while the last command was clipped by the current limit
    lim = nominal[N_UMAX]
    adapt = 1.0
    if gains[BSD_AW] != 0.0 and lim > 0.0 and abs(cstate[C_U_PREV]) >= lim * (1.0 - 1e-12):
        adapt = 0.0

    # disturbance estimate (D4) of the last update: the output of this tick depends on the state at entry
    # only (the observer runs after u, below), so a dry run (dt = 0, bumpless_init) gives the same u
    dh_dot = cstate[DH_DOT]
    dh_ddot = -2.0 * wo * dh_dot    # certainty equivalent (e_o_dot = -l1 e_o when d_tilde = 0)

    # step 1 (D3): bounded virtual velocity
    z1 = xi1 - r
    w = xi2 + dh - r1                       # estimated z1_dot
    if vmax > 0.0:
        tz = math.tanh(c1 * z1 / vmax)
        s1 = 1.0 - tz * tz                  # sech^2
        z2 = w + vmax * tz
        zeta = vmax * tz / c1 if c1 > 0.0 else z1   # compressed error, |zeta| <= v_max/c1 (D3)
        ds1 = -2.0 * tz * s1 * (c1 / vmax) * w   # d sech^2 / dt
    else:
        s1 = 1.0
        z2 = w + c1 * z1
        zeta = z1
        ds1 = 0.0
    # step 2 (D5): virtual acceleration
    alpha2 = r2 - dh_dot - c1 * s1 * w - zeta - c2 * z2
    z3 = a_hat - alpha2
    # derivative of alpha2 along the certainty-equivalent dynamics (xi1_dot = xi2 + d_hat, xi2_dot = a_hat)
    w_dot = a_hat + dh_dot - r2
    z2_dot = w_dot + c1 * s1 * w
    alpha2_dot = r3 - dh_ddot - c1 * (ds1 * w + s1 * w_dot) - s1 * w - c2 * z2_dot

    # step 3 (D6-D7): d a_hat/dt = P3 xi3_dot + P2 xi2_dot + P1 xi1_dot, xi3_dot = G u + H
    # theta_hat may change the input coefficient by at most half (the valve gain stays the model's sign)
    g3max = 0.5 * S / mt
    if g3 > g3max:
        g3 = g3max
    elif g3 < -g3max:
        g3 = -g3max
    P3 = S / mt - g3
    P2 = -b0 / mt - g2
    P1 = -kl / mt - g1
    if eps > 0.0:
        y = z3 / eps
        sw = 1.0 if y > 1.0 else (-1.0 if y < -1.0 else y)
    else:
        sw = 0.0
    # required pressure rate, then the valve flow that gives it (D7): Q(u) = xi3_dot_des / (4B/Vt) + S xi2
    xi3_dot = (-z2 - c3 * z3 - kr * sw + alpha2_dot - P2 * a_hat - P1 * (xi2 + dh)) / P3
    u = valve_inverse(xi3_dot / ah + S * xi2, xi3, k, nominal[N_ALPHA], nominal[N_GAMMA], pd)

    # disturbance observer (D4): xi1_hat_dot = xi2 + d_hat + l1 e_o, d_hat_dot = l2 e_o, e_o = xi1 - xi1_hat;
    # predictor-corrector at the sample (trapezoidal prediction over the last period, then correction)
    if dt > 0.0:
        disturbance_observer(cstate, DH, XH, xi1, xi2, wo, dmax, dt, 0.0)
    # adaptation (D8): explicit Euler over one control period, projection onto the box
    if adapt != 0.0 and dt > 0.0 and gth != 0.0:
        # normalised gradient: the rate is bounded when the regressor is large (fast transients, D8)
        zn = z2 / (1.0 + ps0 * ps0 + ps1 * ps1 + ps2 * ps2 + ps3 * ps3 + ps4 * ps4)
        _adapt(cstate, TH, t0, ps0, zn, gth, sig, thmax, dt)
        _adapt(cstate, TH + 1, t1, ps1, zn, gth, sig, thmax, dt)
        _adapt(cstate, TH + 2, t2, ps2, zn, gth, sig, thmax, dt)
        _adapt(cstate, TH + 3, t3, ps3, zn, gth, sig, thmax, dt)
        _adapt(cstate, TH + 4, t4, ps4, zn, gth, sig, thmax, dt)
    cstate[C_E1] = z1
    cstate[C_E2] = xi2 - r1
    cstate[C_E3] = a_hat - r2
    cstate[C_SURF] = z3
    return u

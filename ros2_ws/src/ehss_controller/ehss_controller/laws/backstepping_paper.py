"""The paper's adaptive backstepping as printed (law ``backstepping_paper``, id 4; section 3: eqs. 2.4, 3.3,
3.6-3.10, 3.16, adaptation 3.8).

Resolutions of the garbled/missing pieces are named options where the paper admits several readings. The
``GAIN_TABLE`` defaults (= ``common.PAPER_REREAD``, config/backstepping_paper_reread.yaml) are the lab's
re-read of it that runs at 1 kHz (lambda = 5); ``common.PAPER_BACKSTEPPING`` (config/backstepping_paper.yaml)
is the most literal reading with the paper's Table 2 gains. See docs/controllers.md and
docs/paper-notes.md. The lab's default ``backstepping`` law is the re-derivation in ``backstepping.py``.

- alpha4..alpha6 (eq. 3.6) are the coefficients of h(e) = alpha4 e1 + alpha5 e2 + alpha6 e3 (eq. 3.7);
  the alpha1..alpha3 of (3.9), (3.12), (3.17) are read as the same numbers (alpha3 == alpha6 in 3.9).
- gamma6 = gamma7 = gamma1 (the gain the ABC tunes).
- e3 = f(xi) - r_ddot with f(xi) = (S xi3 - b0 xi2 - beta_hat xi1)/mt computed from the measured states
  with the nominal model (acceleration is not measured); beta_hat = kl + theta_hat . phi(xi).
- phi(xi) = (xi1^2, xi2^2, xi3^2) of eq. (3.1); the constant nominal stiffness kl is known, the contact
  term theta . phi and dkl are the unknowns.
- g(e, xi) (3.7) gets the alpha6 the printed b0 S / mt^2 xi3 term lacks, the known kl terms of e3_dot and
  -alpha6 r_dddot (3.3 prints r_ddot where the derivative of e3 = f - r_ddot gives r_dddot); b0/mt^2
  (not b0/mt) multiplies beta xi1, as differentiating f gives.
- Phi(xi, theta_hat) (never defined) is the bound of the remaining estimate terms of (3.15):
  |A1 theta_hat.phi xi1 - A2 theta_hat.phi xi2| + |A3 xi3|/(1 + gamma |u_prev|) + alpha6 dF1 |beta_hat xi1|,
  with A3 = 4 B S alpha alpha6 / (mt Vt) (the printed A3 lacks the leakage alpha).
- v: the bracket of (3.16) (option ``bracket``=1 gives 3.10) times a switching factor of h
  (option ``sign_mode``: as printed / sign / sat / tanh with width epsilon), minus k_sigma h.
- u = mt Vt v / (4 alpha6 S B k min(sqrt(Pd - xi3), sqrt(Pd + xi3)))  (eq. 3.9, radicand floored).
- The current limit is applied by the dispatcher (``laws.control_step``), not here.
"""
from __future__ import annotations

import numba
import numpy as np

from ehss_plant.model import valve_root_floored

from .common import (
    BSP_ADAPT_MODE,
    BSP_BRACKET,
    BSP_DMAX,
    BSP_EPS,
    BSP_FMAX,
    BSP_FMAX_MODE,
    BSP_GAMMA1,
    BSP_KSIGMA,
    BSP_LAMBDA,
    BSP_PHI_SCALE,
    BSP_SIGN_MODE,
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
    N_VT,
    alphas,
    f_accel,
    switch_fn,
)

# theta_hat in cstate[C_LAW:C_LAW+3], theta_d_hat in cstate[C_LAW+3:C_LAW+6]
TH = C_LAW
THD = C_LAW + 3


@numba.njit(cache=True)
def backstepping_paper_step(meas: np.ndarray, ref: np.ndarray, gains: np.ndarray, cstate: np.ndarray,
                      nominal: np.ndarray, dt: float) -> float:
    """The paper's adaptive backstepping law (eqs. 3.6-3.10/3.16, 3.9): unlimited valve current u [A].

    Updates in cstate: errors e1..e3, h, and theta_hat / theta_d_hat by one explicit Euler step of (3.8)."""
    xi1, xi2, xi3 = meas[0], meas[1], meas[2]
    r, r1, r2, r3 = ref[0], ref[1], ref[2], ref[3]
    lam = gains[BSP_LAMBDA]
    gam = gains[BSP_GAMMA1]
    ksig = gains[BSP_KSIGMA]
    dmax = gains[BSP_DMAX]
    fmax = gains[BSP_FMAX]
    eps = gains[BSP_EPS]
    sign_mode = int(gains[BSP_SIGN_MODE])
    fmax_mode = int(gains[BSP_FMAX_MODE])
    adapt_mode = int(gains[BSP_ADAPT_MODE])
    bracket = int(gains[BSP_BRACKET])

    B, Vt, S, mt = nominal[N_B], nominal[N_VT], nominal[N_S], nominal[N_MT]
    b0, kl, k, pd = nominal[N_B0], nominal[N_KL], nominal[N_K], nominal[N_PD]
    a4, a5, a6 = alphas(lam)

    # regressor phi(xi) (eq. 3.1), optionally normalised
    if int(gains[BSP_PHI_SCALE]) == 1:
        p1 = (xi1 / 0.1) ** 2
        p2 = (xi2 / 0.1) ** 2
        p3 = (xi3 / pd) ** 2
    else:
        p1 = xi1 * xi1
        p2 = xi2 * xi2
        p3 = xi3 * xi3
    bth = cstate[TH] * p1 + cstate[TH + 1] * p2 + cstate[TH + 2] * p3      # theta_hat . phi
    beta_hat = kl + bth
    beta_d_hat = kl / mt + cstate[THD] * p1 + cstate[THD + 1] * p2 + cstate[THD + 2] * p3  # ~ beta/mt

    # errors (eq. 2.4) with f(xi) from the nominal model and measured states
    e1 = xi1 - r
    e2 = xi2 - r1
    e3 = f_accel(xi1, xi2, xi3, beta_hat, nominal) - r2
    h = a4 * e1 + a5 * e2 + a6 * e3

    # bounds of Delta F1..F3 (eq. 3.5)
    if fmax_mode == 0:
        f1, f2, f3 = fmax, fmax**3, fmax
    else:
        f1 = fmax / mt**2
        f2 = (2.0 * b0 * fmax + fmax * fmax) / mt**2
        f3 = S * fmax / mt**2

    c_h = 4.0 * B * S * S / (mt * Vt)
    g = (e2 + lam * e1 + a4 * e2 + a5 * e3
         + a6 * (b0 * b0 / mt**2 - c_h) * xi2 - a6 * b0 * S / mt**2 * xi3
         + a6 * (b0 * kl / mt**2) * xi1 - a6 * (kl / mt) * xi2 - a6 * r3)
    A1 = a6 * b0 / mt**2
    A2 = a6 / mt
    A3 = 4.0 * B * S * nominal[N_ALPHA] * a6 / (mt * Vt)
    u_prev = cstate[C_U_PREV]
    Phi = (abs(A1 * bth * xi1 - A2 * bth * xi2) + abs(A3 * xi3) / (1.0 + nominal[N_GAMMA] * abs(u_prev))
           + a6 * f1 * abs(beta_hat * xi1))
    robust = abs(g) + abs(a4 - a6 * beta_d_hat) * dmax + Phi
    ftrm = a6 * abs(xi3) * f3 + a6 * abs(xi2) * f2
    sw = switch_fn(h, sign_mode, eps)
    if bracket == 0:
        v = -sw * (robust + ftrm) - ksig * h                          # eq. (3.16)
    else:
        v = -sw * robust + ftrm - ksig * h                            # eq. (3.10)

    # eq. (3.9): min of the two square roots = sqrt(Pd - |xi3|), floored
    u = mt * Vt * v / (4.0 * a6 * S * B * k * valve_root_floored(xi3, 0.0, pd))

    # adaptation (eq. 3.8), explicit Euler over one control period
    if adapt_mode != 2 and gam != 0.0:
        grad = A1 * h * xi1 - A2 * h * xi2
        drift = a6 * f1 * abs(xi1) if adapt_mode == 0 else 0.0
        cstate[TH] += dt * gam * (grad + drift) * p1
        cstate[TH + 1] += dt * gam * (grad + drift) * p2
        cstate[TH + 2] += dt * gam * (grad + drift) * p3
        if adapt_mode == 0:
            cstate[THD] -= dt * gam * a6 * p1 * dmax
            cstate[THD + 1] -= dt * gam * a6 * p2 * dmax
            cstate[THD + 2] -= dt * gam * a6 * p3 * dmax

    cstate[C_E1] = e1
    cstate[C_E2] = e2
    cstate[C_E3] = e3
    cstate[C_SURF] = h
    return u

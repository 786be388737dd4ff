"""EHSS plant model: paper eq. (2.1) with the vibrator-ground load of eq. (3.1) (pure, no rclpy).

API (stable; extend, never rename):

- ``PlantParams``: frozen dataclass, SI units, Table 1 defaults plus the load model of eq. (3.1)
  and scenario options (all scenario options OFF by default). ``Pd = Ps - Pr``.
  ``PlantParams.pack() -> np.ndarray`` gives the flat float64 vector ``p`` used by every kernel;
  ``P_*`` module constants index it (e.g. ``p[P_DT]``). ``PlantParams.initial_state()`` gives x0.
- State ``x`` (float64, length 4, paper order of eq. 2.1):
  ``[x1 load pressure Pa, x2 velocity m/s, x3 position m, x4 valve current A]``.
  x4 is the current the valve actually carries: with spool dynamics off it equals the held
  (limited) command; with ``spool_tau > 0`` it lags the command (first order).
- ``@njit`` kernels (no fastmath, so batch == single bit for bit):
  ``derivative(t, x, u, p, d_rand) -> (4,)``; ``plant_tick(x, u, t, p, d_rand) -> (4,)`` (one control
  tick ``dt`` with ``u`` held (ZOH), current limit applied, ``n_sub`` RK4 sub-steps);
  ``plant_tick_batch(X (N,4), U (N,), t, p, D (N,)) -> (N,4)``; ``run_ticks(x0, U (n,), t0, p, D (n,))
  -> (n+1, 4)``; ``run_ticks_batch(X0 (N,4), U (N,n), t0, p, D (N,n)) -> (N, n+1, 4)``;
  ``acceleration(t, x, p) -> float`` (true dx2/dt); ``measure(x, noise_row, p) -> (pos, vel, pressure)``
  with ``noise_row`` 3 standard normal draws (scaled here by the per-channel std);
  ``observe(t, x, p, noise_row, d_rand)`` (measure + acceleration + true load/drift terms in one call);
  ``disturbance(t, p, d_rand)``, ``load_stiffness(t, x, p)``, ``damping(t, x, p)``, ``bulk_modulus(t, p)``
  (the true load/drift terms), ``limit_current(u, p)``.
- ``d_rand`` is the random-disturbance sample [m/s] held over the tick (0 when the disturbance profile is
  not ``random``); draw it and the sensor noise with ``ehss_plant.scenario.draw_streams``.
- ``simulate_open_loop(u, duration, params, seed)`` convenience for tests and studies.

Model (time t [s]; xi1 = x3, xi2 = x2, xi3 = x1, eq. 2.2)::

    dx1/dt = 4 B(t)/Vt * (k i sgn(D) sqrt(|D|) - alpha x1 / (1 + gamma |i|) - S x2), D = Pd - sign(i) x1 (2.1)
    dx2/dt = (S x1 - b x2 - beta x3) / mt                                                       (2.1)
    dx3/dt = x2 + d(t)                                                                          (2.1)
    dx4/dt = (u_lim - x4) / spool_tau           (spool_tau > 0; else x4 = u_lim)
    beta   = kl + dkl + dkl_step [t >= dkl_step_time] + contact * theta . (xi1^2, xi2^2, xi3^2)   (3.1)
    b      = b0(t) + F_max tanh((xi2 / v_ref)^2)  (0 <= delta_f <= F_max, eq. 3.2)                   (3.1)

Drift: ``B(t) = B (1 + bulk_tempco dT(t))``, ``b0(t) = b0 (1 + damping_tempco dT(t))`` (each factor
clamped to >= 0.05) with dT(t) from the temperature profile. Beyond the supply pressure
(D = Pd - sign(i) x1 < 0) the orifice flow reverses (signed root), so the valve law is defined (no NaN)
for any x1, and the load pressure stays bounded near +-Pd even when the valve is held open.
"""
from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import asdict, dataclass, fields, replace

import numba
import numpy as np

# ----------------------------------------------------------------------------------------------
# Index constants of the packed parameter vector.
# ----------------------------------------------------------------------------------------------
P_B = 0            # bulk modulus B [Pa]
P_VT = 1           # total chamber volume Vt [m^3]
P_S = 2            # piston area S [m^2]
P_MT = 3           # moving mass mt [kg]
P_K = 4            # valve flow gain k [m^3 s^-1 A^-1 Pa^-1/2]
P_ALPHA = 5        # leakage coefficient alpha [m^3 s^-1 Pa^-1]
P_GAMMA = 6        # leakage current factor gamma [A^-1] (Table 1 prints s^-1)
P_B0 = 7           # nominal viscous damping b0 [N s/m]
P_KL = 8           # spring stiffness kl [N/m]
P_DKL = 9          # stiffness uncertainty dkl [N/m]
P_PD = 10          # supply-return pressure difference Pd = Ps - Pr [Pa]
P_TH1 = 11         # theta1 [N/m^3] (xi1^2 = position^2)
P_TH2 = 12         # theta2 [N s^2/m^3] (xi2^2 = velocity^2)
P_TH3 = 13         # theta3 [N/(m Pa^2)] (xi3^2 = pressure^2)
P_CONTACT = 14     # 1.0: contact term theta . phi on, 0.0: off
P_FMAX = 15        # F_max bound of delta_f [N s/m]
P_VREF = 16        # v_ref of delta_f = F_max tanh((xi2 / v_ref)^2) [m/s]
P_DT = 17          # control tick dt [s]
P_NSUB = 18        # RK4 sub-steps per tick (integer stored as float)
P_DIST_KIND = 19   # disturbance profile code (DIST_*)
P_DIST_AMP = 20    # disturbance amplitude [m/s]
P_DIST_T0 = 21     # disturbance onset time [s] (step time; sine/random start)
P_DIST_FREQ = 22   # sine frequency [Hz]; random: sample rate [Hz] (0 = a new sample every tick)
P_DIST_PHASE = 23  # sine phase [rad]
P_TEMP_KIND = 24   # temperature profile code (TEMP_*)
P_TEMP_DELTA = 25  # temperature change amplitude [K]
P_TEMP_T0 = 26     # temperature profile start time [s]
P_TEMP_TAU = 27    # ramp duration / sine period [s]
P_B_TEMPCO = 28    # relative bulk-modulus change per K [1/K]
P_BV_TEMPCO = 29   # relative damping (b0) change per K [1/K]
P_DKL_STEP = 30    # extra stiffness added at dkl_step_time [N/m]
P_DKL_T = 31       # time of the stiffness change [s]
P_ILIM = 32        # valve current limit [A] (0 = off)
P_TAU_V = 33       # spool (valve current) time constant [s] (0 = off)
P_NOISE_POS = 34   # position sensor noise std [m]
P_NOISE_VEL = 35   # velocity sensor noise std [m/s]
P_NOISE_P = 36     # pressure sensor noise std [Pa]
N_PARAMS = 37

# State indices.
X_P = 0   # load pressure x1 [Pa]
X_V = 1   # velocity x2 [m/s]
X_X = 2   # position x3 [m]
X_I = 3   # valve current x4 [A]
N_STATE = 4

# Scenario codes.
DIST_NONE, DIST_CONSTANT, DIST_STEP, DIST_SINE, DIST_RANDOM = 0, 1, 2, 3, 4
DISTURBANCE_KINDS = {'none': DIST_NONE, 'constant': DIST_CONSTANT, 'step': DIST_STEP,
                     'sine': DIST_SINE, 'random': DIST_RANDOM}
TEMP_NONE, TEMP_RAMP, TEMP_STEP, TEMP_SINE = 0, 1, 2, 3
TEMPERATURE_KINDS = {'none': TEMP_NONE, 'ramp': TEMP_RAMP, 'step': TEMP_STEP, 'sine': TEMP_SINE}

DEFAULT_N_SUB = 3  # smallest meeting the closed-loop 1e-7 m target (docs/plant.md)


@dataclass(frozen=True)
class PlantParams:
    """EHSS plant constants (SI units; Table 1 defaults) and scenario options (all off by default)."""

    # Table 1
    B: float = 2.2e9             # bulk modulus [Pa]
    Vt: float = 1e-3             # total volume [m^3]
    S: float = 1.5e-3            # piston area [m^2]
    mt: float = 70.0             # load + piston mass [kg]
    k: float = 5.12e-5           # valve gain [m^3 s^-1 A^-1 Pa^-1/2]
    alpha: float = 4.1816e-12    # leakage [m^3 s^-1 Pa^-1]
    gamma: float = 8571.0        # leakage current factor [1/A]
    b0: float = 590.0            # viscous damping [N s/m]
    kl: float = 12500.0          # spring stiffness [N/m]
    dkl: float = 2500.0          # stiffness uncertainty [N/m]
    Ps: float = 300e5            # supply pressure [Pa]
    Pr: float = 1e5              # return pressure [Pa]
    # Vibrator-ground load, eq. (3.1)/(3.2); the paper gives no theta, v_ref: ours, documented.
    contact: bool = True         # include theta . phi(xi) in beta
    theta: tuple[float, float, float] = (1e5, 1e3, 1e-11)  # [N/m^3, N s^2/m^3, N/(m Pa^2)]
    F_max: float = 10.0          # bound of delta_f [N s/m] (paper: 10)
    v_ref: float = 0.01          # velocity scale of delta_f = F_max tanh((xi2/v_ref)^2) [m/s]
    # Integration
    dt: float = 1e-3             # control tick [s]
    n_sub: int = DEFAULT_N_SUB   # RK4 sub-steps per tick
    # Scenario: velocity-level disturbance d(t) [m/s]
    disturbance: str = 'none'    # none | constant | step | sine | random
    dist_amplitude: float = 0.0  # [m/s]
    dist_t0: float = 0.0         # onset [s]
    dist_freq: float = 1.0       # sine [Hz]; random: sample rate [Hz], 0 = every tick
    dist_phase: float = 0.0      # sine phase [rad]
    # Scenario: drift with temperature
    temperature: str = 'none'    # none | ramp | step | sine
    temp_delta: float = 0.0      # [K]
    temp_t0: float = 0.0         # [s]
    temp_tau: float = 10.0       # ramp duration / sine period [s]
    bulk_tempco: float = -0.005  # relative change of B per K [1/K]
    damping_tempco: float = -0.01  # relative change of b0 per K [1/K]
    # Scenario: stiffness change
    dkl_step: float = 0.0        # [N/m] added at dkl_step_time
    dkl_step_time: float = 0.0   # [s]
    # Scenario: valve
    current_limit: float = 0.0   # |u| clip [A], 0 = off
    spool_tau: float = 0.0       # first-order valve lag [s], 0 = off
    # Scenario: sensor noise std per channel
    noise_position: float = 0.0  # [m]
    noise_velocity: float = 0.0  # [m/s]
    noise_pressure: float = 0.0  # [Pa]
    # Initial conditions (the paper gives none: rest at the origin)
    init_position: float = 0.0   # [m]
    init_velocity: float = 0.0   # [m/s]
    init_pressure: float = 0.0   # [Pa]
    init_current: float = 0.0    # [A]
    seed: int = 0                # scenario random streams

    @property
    def Pd(self) -> float:
        """Supply-return pressure difference Pd = Ps - Pr [Pa] (paper eq. 2.1)."""
        return self.Ps - self.Pr

    def pack(self) -> np.ndarray:
        """Flat float64 parameter vector for the kernels (index with the ``P_*`` constants)."""
        if self.disturbance not in DISTURBANCE_KINDS:
            raise ValueError(f'unknown disturbance profile {self.disturbance!r}')
        if self.temperature not in TEMPERATURE_KINDS:
            raise ValueError(f'unknown temperature profile {self.temperature!r}')
        p = np.zeros(N_PARAMS, dtype=np.float64)
        p[P_B], p[P_VT], p[P_S], p[P_MT] = self.B, self.Vt, self.S, self.mt
        p[P_K], p[P_ALPHA], p[P_GAMMA], p[P_B0] = self.k, self.alpha, self.gamma, self.b0
        p[P_KL], p[P_DKL], p[P_PD] = self.kl, self.dkl, self.Pd
        p[P_TH1], p[P_TH2], p[P_TH3] = self.theta
        p[P_CONTACT] = 1.0 if self.contact else 0.0
        p[P_FMAX], p[P_VREF] = self.F_max, self.v_ref
        p[P_DT], p[P_NSUB] = self.dt, float(int(self.n_sub))
        p[P_DIST_KIND] = DISTURBANCE_KINDS[self.disturbance]
        p[P_DIST_AMP], p[P_DIST_T0] = self.dist_amplitude, self.dist_t0
        p[P_DIST_FREQ], p[P_DIST_PHASE] = self.dist_freq, self.dist_phase
        p[P_TEMP_KIND] = TEMPERATURE_KINDS[self.temperature]
        p[P_TEMP_DELTA], p[P_TEMP_T0], p[P_TEMP_TAU] = self.temp_delta, self.temp_t0, self.temp_tau
        p[P_B_TEMPCO], p[P_BV_TEMPCO] = self.bulk_tempco, self.damping_tempco
        p[P_DKL_STEP], p[P_DKL_T] = self.dkl_step, self.dkl_step_time
        p[P_ILIM], p[P_TAU_V] = self.current_limit, self.spool_tau
        p[P_NOISE_POS], p[P_NOISE_VEL], p[P_NOISE_P] = (self.noise_position, self.noise_velocity,
                                                         self.noise_pressure)
        return p

    def initial_state(self) -> np.ndarray:
        """Initial state x0 = [x1 Pa, x2 m/s, x3 m, x4 A]."""
        return np.array([self.init_pressure, self.init_velocity, self.init_position, self.init_current],
                        dtype=np.float64)

    def replace(self, **changes) -> PlantParams:
        """Copy with some fields changed (dataclasses.replace)."""
        return replace(self, **changes)

    def to_dict(self) -> dict:
        """Plain dict of all fields."""
        return asdict(self)

    @classmethod
    def field_names(cls) -> list[str]:
        """Names of all configurable fields."""
        return [f.name for f in fields(cls)]


# ----------------------------------------------------------------------------------------------
# Kernels
# ----------------------------------------------------------------------------------------------
@numba.njit(cache=True)
def limit_current(u: float, p: np.ndarray) -> float:
    """Clip the valve command to +-current_limit [A] (no clip when the limit is 0)."""
    lim = p[P_ILIM]
    if lim > 0.0:
        if u > lim:
            return lim
        if u < -lim:
            return -lim
    return u


@numba.njit(cache=True)
def temperature_delta(t: float, p: np.ndarray) -> float:
    """Temperature change dT(t) [K] of the drift profile."""
    kind = int(p[P_TEMP_KIND])
    if kind == TEMP_NONE:
        return 0.0
    s = t - p[P_TEMP_T0]
    if s < 0.0:
        return 0.0
    if kind == TEMP_RAMP:
        tau = p[P_TEMP_TAU]
        if tau <= 0.0 or s >= tau:
            return p[P_TEMP_DELTA]
        return p[P_TEMP_DELTA] * s / tau
    if kind == TEMP_STEP:
        return p[P_TEMP_DELTA]
    # sine
    tau = p[P_TEMP_TAU]
    if tau <= 0.0:
        return 0.0
    return p[P_TEMP_DELTA] * math.sin(2.0 * math.pi * s / tau)


@numba.njit(cache=True)
def bulk_modulus(t: float, p: np.ndarray) -> float:
    """True bulk modulus B(t) [Pa] with temperature drift."""
    f = 1.0 + p[P_B_TEMPCO] * temperature_delta(t, p)
    if f < 0.05:
        f = 0.05
    return p[P_B] * f


@numba.njit(cache=True)
def _b0_of_t(t: float, p: np.ndarray) -> float:
    f = 1.0 + p[P_BV_TEMPCO] * temperature_delta(t, p)
    if f < 0.05:
        f = 0.05
    return p[P_B0] * f


@numba.njit(cache=True)
def _beta(t: float, x1: float, x2: float, x3: float, p: np.ndarray) -> float:
    beta = p[P_KL] + p[P_DKL]
    if p[P_DKL_STEP] != 0.0 and t >= p[P_DKL_T]:
        beta += p[P_DKL_STEP]
    if p[P_CONTACT] != 0.0:
        beta += p[P_TH1] * x3 * x3 + p[P_TH2] * x2 * x2 + p[P_TH3] * x1 * x1
    return beta


@numba.njit(cache=True)
def _damping(t: float, x2: float, p: np.ndarray) -> float:
    b = _b0_of_t(t, p)
    if p[P_FMAX] != 0.0:
        # even in xi2 so the damping force b*xi2 stays odd (a symmetric cylinder); smooth for RK4
        if p[P_VREF] > 0.0:
            s = x2 / p[P_VREF]
            b += p[P_FMAX] * math.tanh(s * s)
        else:
            b += p[P_FMAX]  # v_ref -> 0 limit: delta_f = F_max except at rest
    return b


@numba.njit(cache=True)
def load_stiffness(t: float, x: np.ndarray, p: np.ndarray) -> float:
    """True beta = kl + dkl (+ step) + theta . phi(xi) [N/m] (eq. 3.1)."""
    return _beta(t, x[0], x[1], x[2], p)


@numba.njit(cache=True)
def damping(t: float, x: np.ndarray, p: np.ndarray) -> float:
    """True b = b0(t) + delta_f(xi) [N s/m] (eq. 3.1, |delta_f| <= F_max)."""
    return _damping(t, x[1], p)


@numba.njit(cache=True)
def disturbance(t: float, p: np.ndarray, d_rand: float) -> float:
    """Velocity-level disturbance d(t) [m/s] (eq. 2.1); ``d_rand`` is the held random sample."""
    kind = int(p[P_DIST_KIND])
    if kind == DIST_NONE:
        return 0.0
    if kind == DIST_CONSTANT:
        return p[P_DIST_AMP]
    if t < p[P_DIST_T0]:
        return 0.0
    if kind == DIST_STEP:
        return p[P_DIST_AMP]
    if kind == DIST_SINE:
        return p[P_DIST_AMP] * math.sin(2.0 * math.pi * p[P_DIST_FREQ] * (t - p[P_DIST_T0])
                                        + p[P_DIST_PHASE])
    return d_rand


@numba.njit(cache=True)
def _deriv(t: float, x1: float, x2: float, x3: float, x4: float, u: float, p: np.ndarray,
           d_rand: float):
    """Scalar right-hand side; ``u`` is the already limited command."""
    tau = p[P_TAU_V]
    if tau > 0.0:
        i = x4
        di = (u - x4) / tau
    else:
        i = u
        di = 0.0
    if i > 0.0:
        rad = p[P_PD] - x1
    elif i < 0.0:
        rad = p[P_PD] + x1
    else:
        rad = p[P_PD]
    # orifice flow reverses with the pressure drop: for |x1| > Pd the chamber above supply discharges
    # back through the valve (signed root), which keeps x1 bounded near +-Pd instead of diverging
    root = math.sqrt(rad) if rad >= 0.0 else -math.sqrt(-rad)
    q = p[P_K] * i * root - p[P_ALPHA] * x1 / (1.0 + p[P_GAMMA] * abs(i)) - p[P_S] * x2
    dx1 = 4.0 * bulk_modulus(t, p) / p[P_VT] * q
    dx2 = (p[P_S] * x1 - _damping(t, x2, p) * x2 - _beta(t, x1, x2, x3, p) * x3) / p[P_MT]
    dx3 = x2 + disturbance(t, p, d_rand)
    return dx1, dx2, dx3, di


@numba.njit(cache=True)
def derivative(t: float, x: np.ndarray, u: float, p: np.ndarray, d_rand: float = 0.0) -> np.ndarray:
    """dx/dt of eq. (2.1) + load (3.1) + drift + d(t), command ``u`` [A] (current limit applied)."""
    ul = limit_current(u, p)
    d1, d2, d3, d4 = _deriv(t, x[0], x[1], x[2], x[3], ul, p, d_rand)
    out = np.empty(4)
    out[0] = d1
    out[1] = d2
    out[2] = d3
    out[3] = d4
    return out


@numba.njit(cache=True)
def _n_substeps(p: np.ndarray) -> int:
    n = int(p[P_NSUB])
    if n < 1:
        n = 1
    tau = p[P_TAU_V]
    if tau > 0.0:
        # keep h <= tau/2 so the stiff spool lag stays well inside RK4's stability region
        need = int(math.ceil(2.0 * p[P_DT] / tau))
        if need > n:
            n = need
    return n


@numba.njit(cache=True)
def _tick(x1: float, x2: float, x3: float, x4: float, u: float, t: float, p: np.ndarray,
          d_rand: float):
    """One control tick (ZOH on u, n_sub RK4 sub-steps); scalar in, scalar out."""
    ul = limit_current(u, p)
    if p[P_TAU_V] <= 0.0:
        x4 = ul
    n = _n_substeps(p)
    h = p[P_DT] / n
    for j in range(n):
        tj = t + j * h
        a1, a2, a3, a4 = _deriv(tj, x1, x2, x3, x4, ul, p, d_rand)
        b1, b2, b3, b4 = _deriv(tj + 0.5 * h, x1 + 0.5 * h * a1, x2 + 0.5 * h * a2, x3 + 0.5 * h * a3,
                                x4 + 0.5 * h * a4, ul, p, d_rand)
        c1, c2, c3, c4 = _deriv(tj + 0.5 * h, x1 + 0.5 * h * b1, x2 + 0.5 * h * b2, x3 + 0.5 * h * b3,
                                x4 + 0.5 * h * b4, ul, p, d_rand)
        e1, e2, e3, e4 = _deriv(tj + h, x1 + h * c1, x2 + h * c2, x3 + h * c3, x4 + h * c4, ul, p, d_rand)
        x1 = x1 + h / 6.0 * (a1 + 2.0 * b1 + 2.0 * c1 + e1)
        x2 = x2 + h / 6.0 * (a2 + 2.0 * b2 + 2.0 * c2 + e2)
        x3 = x3 + h / 6.0 * (a3 + 2.0 * b3 + 2.0 * c3 + e3)
        x4 = x4 + h / 6.0 * (a4 + 2.0 * b4 + 2.0 * c4 + e4)
    return x1, x2, x3, x4


@numba.njit(cache=True)
def plant_tick(x: np.ndarray, u: float, t: float, p: np.ndarray, d_rand: float = 0.0) -> np.ndarray:
    """State after one control tick dt from time t [s] holding command u [A] (ZOH, current limit)."""
    y1, y2, y3, y4 = _tick(x[0], x[1], x[2], x[3], u, t, p, d_rand)
    out = np.empty(4)
    out[0] = y1
    out[1] = y2
    out[2] = y3
    out[3] = y4
    return out


@numba.njit(cache=True, parallel=True)
def plant_tick_batch(X: np.ndarray, U: np.ndarray, t: float, p: np.ndarray, D: np.ndarray) -> np.ndarray:
    """``plant_tick`` for N plants: X (N,4), U (N,), D (N,) random-disturbance samples -> (N,4)."""
    n = X.shape[0]
    out = np.empty((n, 4))
    for m in numba.prange(n):
        y1, y2, y3, y4 = _tick(X[m, 0], X[m, 1], X[m, 2], X[m, 3], U[m], t, p, D[m])
        out[m, 0] = y1
        out[m, 1] = y2
        out[m, 2] = y3
        out[m, 3] = y4
    return out


@numba.njit(cache=True)
def run_ticks(x0: np.ndarray, U: np.ndarray, t0: float, p: np.ndarray, D: np.ndarray) -> np.ndarray:
    """Open-loop run: n ticks with commands U (n,) and random samples D (n,) -> states (n+1, 4)."""
    n = U.shape[0]
    out = np.empty((n + 1, 4))
    x1, x2, x3, x4 = x0[0], x0[1], x0[2], x0[3]
    out[0, 0] = x1
    out[0, 1] = x2
    out[0, 2] = x3
    out[0, 3] = x4
    dt = p[P_DT]
    for k in range(n):
        x1, x2, x3, x4 = _tick(x1, x2, x3, x4, U[k], t0 + k * dt, p, D[k])
        out[k + 1, 0] = x1
        out[k + 1, 1] = x2
        out[k + 1, 2] = x3
        out[k + 1, 3] = x4
    return out


@numba.njit(cache=True, parallel=True)
def run_ticks_batch(X0: np.ndarray, U: np.ndarray, t0: float, p: np.ndarray, D: np.ndarray) -> np.ndarray:
    """Open-loop runs of N plants: X0 (N,4), U (N,n), D (N,n) -> states (N, n+1, 4); prange over plants
    (each plant runs its whole tick loop on one thread: far cheaper than a parallel launch per tick)."""
    N, n = U.shape
    out = np.empty((N, n + 1, 4))
    dt = p[P_DT]
    for j in numba.prange(N):
        x1, x2, x3, x4 = X0[j, 0], X0[j, 1], X0[j, 2], X0[j, 3]
        out[j, 0, 0] = x1
        out[j, 0, 1] = x2
        out[j, 0, 2] = x3
        out[j, 0, 3] = x4
        for k in range(n):
            x1, x2, x3, x4 = _tick(x1, x2, x3, x4, U[j, k], t0 + k * dt, p, D[j, k])
            out[j, k + 1, 0] = x1
            out[j, k + 1, 1] = x2
            out[j, k + 1, 2] = x3
            out[j, k + 1, 3] = x4
    return out


@numba.njit(cache=True)
def acceleration(t: float, x: np.ndarray, p: np.ndarray) -> float:
    """True piston acceleration dx2/dt [m/s^2] at state x (eq. 2.1)."""
    return (p[P_S] * x[0] - _damping(t, x[1], p) * x[1] - _beta(t, x[0], x[1], x[2], p) * x[2]) / p[P_MT]


@numba.njit(cache=True)
def measure(x: np.ndarray, noise_row: np.ndarray, p: np.ndarray):
    """Sensor readings (position m, velocity m/s, pressure Pa); noise_row: 3 standard normal draws."""
    pos = x[2] + p[P_NOISE_POS] * noise_row[0]
    vel = x[1] + p[P_NOISE_VEL] * noise_row[1]
    prs = x[0] + p[P_NOISE_P] * noise_row[2]
    return pos, vel, prs


@numba.njit(cache=True)
def observe(t: float, x: np.ndarray, p: np.ndarray, noise_row: np.ndarray, d_rand: float):
    """Everything a published sample reports, in one call: (pos m, vel m/s, pressure Pa [measured],
    true acceleration m/s^2, d(t) m/s, beta N/m, b N s/m, B(t) Pa)."""
    pos, vel, prs = measure(x, noise_row, p)
    acc = acceleration(t, x, p)
    return (pos, vel, prs, acc, disturbance(t, p, d_rand), _beta(t, x[0], x[1], x[2], p),
            _damping(t, x[1], p), bulk_modulus(t, p))


# ----------------------------------------------------------------------------------------------
# Python conveniences
# ----------------------------------------------------------------------------------------------
def simulate_open_loop(u: Callable[[float], float] | np.ndarray, duration: float,
                       params: PlantParams | None = None, seed: int | None = None,
                       x0: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Open-loop run for ``duration`` [s]; ``u`` is a function of t [s] (sampled at tick starts) or an
    array of per-tick commands [A]. Returns (t (n+1,), X (n+1, 4))."""
    from .scenario import draw_streams

    params = params or PlantParams()
    p = params.pack()
    n = int(round(duration / params.dt))
    t = np.arange(n + 1) * params.dt
    if callable(u):
        U = np.array([float(u(tk)) for tk in t[:-1]], dtype=np.float64)
    else:
        U = np.asarray(u, dtype=np.float64)
        if U.shape != (n,):
            raise ValueError(f'u must have {n} entries, got shape {U.shape}')
    streams = draw_streams(params, n, params.seed if seed is None else seed)
    x0 = params.initial_state() if x0 is None else np.asarray(x0, dtype=np.float64)
    return t, run_ticks(x0, U, 0.0, p, streams.d_rand)

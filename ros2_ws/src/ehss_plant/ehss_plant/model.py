"""EHSS plant model: paper eq. (2.1) with the vibrator-ground load of eq. (3.1) (pure, no rclpy).

API (stable; extend, never rename):

- ``PlantParams``: frozen dataclass, SI units, Table 1 defaults plus the load model of eq. (3.1), the
  physical valve (rated-current saturation, cross-port relief valves) and scenario options (all scenario
  options OFF by default). ``Pd = Ps - Pr``. ``PlantParams.pack() -> np.ndarray`` gives the flat float64
  vector ``p`` used by every kernel; ``P_*`` module constants index it (e.g. ``p[P_DT]``).
  ``PlantParams.initial_state()`` gives x0.
- State ``x`` (float64, length 4, paper order of eq. 2.1):
  ``[x1 load pressure Pa, x2 velocity m/s, x3 position m, x4 valve current A]``.
  x4 is the current the valve actually carries: with spool dynamics off it equals the held
  (saturated) command; with ``spool_tau > 0`` it lags the command (first order).
- ``@njit`` kernels (no fastmath, so batch == single bit for bit):
  ``derivative(t, x, u, p, d_rand) -> (4,)`` (the right-hand side; reference solvers integrate it);
  ``plant_advance(x, u, t, duration, p, d_rand) -> (4,)`` (integrate ``0 < duration <= dt`` with ``u``
  held); ``plant_tick(x, u, t, p, d_rand) -> (4,)`` (= ``plant_advance`` over one control tick ``dt``);
  ``plant_tick_stats(x, u, t, p, d_rand) -> ((4,), attempts, rejected, forced)`` (the same tick and the
  integrator's work); ``plant_tick_batch(X (N,4), U (N,), t, p, D (N,)) -> (N,4)``;
  ``run_ticks(x0, U (n,), t0, p, D (n,)) -> (n+1, 4)``; ``run_ticks_batch(X0 (N,4), U (N,n), t0, p,
  D (N,n)) -> (N, n+1, 4)``; ``run_ticks_stats(x0, U, t0, p, D) -> ((n+1, 4), attempts (n,), rejected
  (n,), forced (n,))``; ``acceleration(t, x, p) -> float`` (true dx2/dt); ``measure(x, noise_row, p) ->
  (pos, vel, pressure)`` with ``noise_row`` 3 standard normal draws (scaled here by the per-channel
  std); ``observe(t, x, p, noise_row, d_rand)`` (measure + acceleration + true load/drift terms in one
  call); ``disturbance(t, p, d_rand)``, ``load_stiffness(t, x, p)``, ``damping(t, x, p)``,
  ``bulk_modulus(t, p)`` (the true load/drift terms), ``limit_current(u, p)`` (the valve's rated-current
  saturation), ``relief_flow(x1, p)``; shared with the controllers' model inversion: ``clip_abs(u, lim)``,
  ``valve_drop(x1, direction, Pd)``, ``valve_root_floored(x1, direction, Pd)``.
- ``d_rand`` is the random-disturbance sample [m/s] held over the tick (0 when the disturbance profile is
  not ``random``); draw it and the sensor noise with ``ehss_plant.scenario.draw_streams``.
- ``ehss_plant.scenario.simulate_open_loop(u, duration, params, seed)``: convenience for tests and studies.

Model (time t [s]; xi1 = x3, xi2 = x2, xi3 = x1, eq. 2.2; i = valve current)::

    dx1/dt = 4 B(t)/Vt * (k i sgn(D) sqrt(|D|) - alpha x1/(1 + gamma |i|) - Q_r(x1) - S x2),
             D = Pd - sign(i) x1                                                                 (2.1)
    dx2/dt = (S x1 - b x2 - beta x3) / mt                                                        (2.1)
    dx3/dt = x2 + d(t)                                                                           (2.1)
    u_sat  = clip(u, -rated_current, +rated_current)           (valve saturation; 0 = no limit)
    dx4/dt = (u_sat - x4) / spool_tau      (spool_tau > 0; else x4 = u_sat)
    Q_r    = sign(x1) relief_flow rho((|x1| - Pc) / (Pd - Pc)),  Pc = relief_crack Pd,
             rho(s) = 0 (s <= 0), s^3 (0 < s <= 1), 3 s - 2 (s > 1)        (cross-port relief valves)
    beta   = kl + dkl + dkl_step [t >= dkl_step_time]
             + contact * (theta1 xi1^2 + theta2 vc^2 tanh(xi2^2/vc^2) + theta3 xi3^2)              (3.1)
    b      = b0(t) + F_max tanh((xi2 / v_ref)^2)  (0 <= delta_f <= F_max, eq. 3.2)                    (3.1)

Drift: ``B(t) = B (1 + bulk_tempco dT(t))``, ``b0(t) = b0 (1 + damping_tempco dT(t))`` (each factor
clamped to >= 0.05) with dT(t) from the temperature profile. ``vc = contact_vsat`` bounds the contact's
velocity term (0 = theta2 xi2^2 as printed).

Integration: the command is held over the interval (zero-order hold); Dormand-Prince 5(4) with error
control (absolute local-error tolerances ``tolerance`` on x2 [m/s], ``tolerance * 1e9 Pa s/m`` on x1,
``tolerance * 0.01 s`` on x3) and at most ``max_substeps`` step attempts per interval (bounded work:
the last attempts are forced to cover the rest of the interval and counted as ``forced``). With
spool dynamics on, x4 is integrated exactly (x4(t) = u_sat + (x4(t0) - u_sat) exp(-(t - t0)/spool_tau)).
docs/plant.md gives the measurements behind these choices.
"""
from __future__ import annotations

import math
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
P_MAXSUB = 18      # integrator step attempts per interval, at most (integer stored as float)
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
P_IRATED = 32      # valve rated current (saturation) [A] (0 = no saturation)
P_TAU_V = 33       # spool (valve current) time constant [s] (0 = off)
P_NOISE_POS = 34   # position sensor noise std [m]
P_NOISE_VEL = 35   # velocity sensor noise std [m/s]
P_NOISE_P = 36     # pressure sensor noise std [Pa]
P_RELIEF_PC = 37   # relief cracking pressure Pc = relief_crack * Pd [Pa]
P_RELIEF_Q = 38    # relief flow at |x1| = Pd [m^3/s] (0 = no relief valves)
P_VSAT = 39        # contact velocity scale vc [m/s] (0 = theta2 xi2^2 unbounded)
P_TOL = 40         # integrator tolerance on x2 per step [m/s]
N_PARAMS = 41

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

#: tolerance ratios of the error norm: x1 [Pa] and x3 [m] tolerances per unit of the x2 tolerance [m/s]
TOL_PRESSURE_PER_VELOCITY = 1e9   # Pa s/m
TOL_POSITION_PER_VELOCITY = 1e-2  # s
DEFAULT_TOLERANCE = 1e-8          # [m/s] meets the envelope targets of docs/plant.md with margin
DEFAULT_MAX_SUBSTEPS = 96         # worst-case work per tick (docs/plant.md, "Cost")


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
    contact_vsat: float = 3.0    # velocity scale vc bounding theta2's term: vc^2 tanh(xi2^2/vc^2) [m/s]
    F_max: float = 10.0          # bound of delta_f [N s/m] (paper: 10)
    v_ref: float = 0.01          # velocity scale of delta_f = F_max tanh((xi2/v_ref)^2) [m/s]
    # Physical valve and cylinder circuit
    rated_current: float = 0.05  # servo-valve rated current: |i| saturates here [A] (0 = no limit)
    relief_crack: float = 0.7    # cross-port relief valves crack at this fraction of Pd
    relief_flow: float = 0.03    # relief flow at |x1| = Pd [m^3/s] (0 = no relief valves)
    # Integration
    dt: float = 1e-3             # control tick [s]
    tolerance: float = DEFAULT_TOLERANCE        # local error tolerance on x2 per step [m/s]
    max_substeps: int = DEFAULT_MAX_SUBSTEPS    # step attempts per tick, at most (bounded work)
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
        if not 0.0 <= self.relief_crack < 1.0:
            raise ValueError(f'relief_crack must be in [0, 1), got {self.relief_crack}')
        if not self.tolerance > 0.0 or int(self.max_substeps) < 1:
            raise ValueError('tolerance must be > 0 and max_substeps >= 1')
        p = np.zeros(N_PARAMS, dtype=np.float64)
        p[P_B], p[P_VT], p[P_S], p[P_MT] = self.B, self.Vt, self.S, self.mt
        p[P_K], p[P_ALPHA], p[P_GAMMA], p[P_B0] = self.k, self.alpha, self.gamma, self.b0
        p[P_KL], p[P_DKL], p[P_PD] = self.kl, self.dkl, self.Pd
        p[P_TH1], p[P_TH2], p[P_TH3] = self.theta
        p[P_CONTACT] = 1.0 if self.contact else 0.0
        p[P_FMAX], p[P_VREF] = self.F_max, self.v_ref
        p[P_DT], p[P_MAXSUB] = self.dt, float(int(self.max_substeps))
        p[P_DIST_KIND] = DISTURBANCE_KINDS[self.disturbance]
        p[P_DIST_AMP], p[P_DIST_T0] = self.dist_amplitude, self.dist_t0
        p[P_DIST_FREQ], p[P_DIST_PHASE] = self.dist_freq, self.dist_phase
        p[P_TEMP_KIND] = TEMPERATURE_KINDS[self.temperature]
        p[P_TEMP_DELTA], p[P_TEMP_T0], p[P_TEMP_TAU] = self.temp_delta, self.temp_t0, self.temp_tau
        p[P_B_TEMPCO], p[P_BV_TEMPCO] = self.bulk_tempco, self.damping_tempco
        p[P_DKL_STEP], p[P_DKL_T] = self.dkl_step, self.dkl_step_time
        p[P_IRATED], p[P_TAU_V] = self.rated_current, self.spool_tau
        p[P_NOISE_POS], p[P_NOISE_VEL], p[P_NOISE_P] = (self.noise_position, self.noise_velocity,
                                                         self.noise_pressure)
        p[P_RELIEF_PC], p[P_RELIEF_Q] = self.relief_crack * self.Pd, self.relief_flow
        p[P_VSAT], p[P_TOL] = self.contact_vsat, self.tolerance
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
# Right-hand side
# ----------------------------------------------------------------------------------------------
@numba.njit(cache=True, error_model='numpy')
def clip_abs(u: float, lim: float) -> float:
    """``u`` clipped to [-lim, lim]; ``lim <= 0`` means no limit. THE current clip of the lab: the valve's
    rated-current saturation (``limit_current``) and the controllers' output limit
    (``ehss_controller.laws.limit_current``) both call it."""
    if lim > 0.0:
        if u > lim:
            return lim
        if u < -lim:
            return -lim
    return u


@numba.njit(cache=True, error_model='numpy')
def limit_current(u: float, p: np.ndarray) -> float:
    """The valve's rated-current saturation: clip u to +-rated_current [A] (no clip when it is 0)."""
    return clip_abs(u, p[P_IRATED])


@numba.njit(cache=True, error_model='numpy', inline='always')
def valve_drop(x1: float, direction: float, pd: float) -> float:
    """Pressure drop across the open metering edge, D = Pd - sign(i) x1 [Pa] (eq. 2.1) for a valve current
    of sign ``direction``; for direction 0 the smaller of both edges, Pd - |x1| (the min of eq. 3.9)."""
    if direction > 0.0:
        return pd - x1
    if direction < 0.0:
        return pd + x1
    return pd - abs(x1)


#: floor of the valve radicand in the controllers' model inversion, as a fraction of Pd
VALVE_DROP_FLOOR = 1e-4


@numba.njit(cache=True, error_model='numpy')
def valve_root_floored(x1: float, direction: float, pd: float) -> float:
    """sqrt(max(D, 1e-4 Pd)) [Pa^0.5] with D = ``valve_drop``: the valve square root as a model-based
    controller inverts it (finite and > 0 for any load pressure, also beyond the supply, |x1| >= Pd)."""
    rad = valve_drop(x1, direction, pd)
    floor = VALVE_DROP_FLOOR * pd
    return math.sqrt(rad if rad > floor else floor)


@numba.njit(cache=True, error_model='numpy')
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


@numba.njit(cache=True, error_model='numpy')
def bulk_modulus(t: float, p: np.ndarray) -> float:
    """True bulk modulus B(t) [Pa] with temperature drift."""
    f = 1.0 + p[P_B_TEMPCO] * temperature_delta(t, p)
    if f < 0.05:
        f = 0.05
    return p[P_B] * f


@numba.njit(cache=True, error_model='numpy')
def _b0_of_t(t: float, p: np.ndarray) -> float:
    f = 1.0 + p[P_BV_TEMPCO] * temperature_delta(t, p)
    if f < 0.05:
        f = 0.05
    return p[P_B0] * f


#: below this |x| ktanh is its [7/6] Pade form; above, the form at |x| / 2^_TANH_HALVINGS doubled back up
_TANH_SPLIT = 0.5
_TANH_HALVINGS = 4
#: tanh(x) rounds to exactly 1.0 from here on (1 - tanh x = 2 e^-2x < half an ulp of 1)
_TANH_ONE = 19.1


@numba.njit(cache=True, error_model='numpy', inline='always')
def _tanh_pade(a: float) -> float:
    """The odd [7/6] Pade approximant of tanh (accurate to an ulp for |a| < 0.5)."""
    a2 = a * a
    return a * (135135.0 + a2 * (17325.0 + a2 * (378.0 + a2))) / \
        (135135.0 + a2 * (62370.0 + a2 * (3150.0 + 28.0 * a2)))


@numba.njit(cache=True, error_model='numpy', inline='always')
def ktanh(x: float) -> float:
    """tanh(x) for the kernels, within 6 ulp of libm's (tests/docs: docs/plant.md): the [7/6] Pade form
    for |x| < 0.5; above, the Pade form of |x|/16 doubled back up four times with tanh 2y = 2 tanh y /
    (1 + tanh^2 y) (which contracts errors towards 1); exactly 1 from |x| = 19.1. Only +, *, / and
    selects, no library call: the same bits wherever the kernel runs, and SIMD code in the lane-parallel
    stage loops (ehss_plant.lanes), where a call to libm's tanh or exp would be scalarised."""
    a = abs(x)
    r = _tanh_pade(a * (1.0 / 16.0))
    for _ in range(_TANH_HALVINGS):
        r = 2.0 * r / (1.0 + r * r)
    if a < _TANH_SPLIT:
        r = _tanh_pade(a)
    if a >= _TANH_ONE:
        r = 1.0
    return r if x >= 0.0 else -r


@numba.njit(cache=True, error_model='numpy')
def _inv_vc2(p: np.ndarray) -> float:
    """1 / vc^2 of the contact's bounded velocity term [s^2/m^2] (0 when vc = 0: the unbounded term)."""
    vc = p[P_VSAT]
    return 1.0 / (vc * vc) if vc > 0.0 else 0.0


@numba.njit(cache=True, error_model='numpy', inline='always')
def _beta_c(t: float, x1: float, x2: float, x3: float, p: np.ndarray, inv_vc2: float) -> float:
    """beta (eq. 3.1) with 1/vc^2 given (``_inv_vc2``: the integrator hoists it out of the interval)."""
    beta = p[P_KL] + p[P_DKL]
    if p[P_DKL_STEP] != 0.0 and t >= p[P_DKL_T]:
        beta += p[P_DKL_STEP]
    if p[P_CONTACT] != 0.0:
        vc = p[P_VSAT]
        v2 = x2 * x2
        phi2 = vc * vc * ktanh(v2 * inv_vc2) if vc > 0.0 else v2
        beta += p[P_TH1] * x3 * x3 + p[P_TH2] * phi2 + p[P_TH3] * x1 * x1
    return beta


@numba.njit(cache=True, error_model='numpy')
def _beta(t: float, x1: float, x2: float, x3: float, p: np.ndarray) -> float:
    return _beta_c(t, x1, x2, x3, p, _inv_vc2(p))


@numba.njit(cache=True, error_model='numpy', inline='always')
def _damping_b0(b0: float, x2: float, p: np.ndarray) -> float:
    """b = b0 + delta_f(xi2) for the (drifted) nominal damping b0 [N s/m]."""
    b = b0
    if p[P_FMAX] != 0.0:
        # even in xi2 so the damping force b*xi2 stays odd (a symmetric cylinder); smooth
        if p[P_VREF] > 0.0:
            s = x2 / p[P_VREF]
            s2 = s * s
            # tanh(s2) rounds to exactly 1.0 for s2 >= 20 (1 - tanh = 2 exp(-40) < half an ulp): skip it
            b += p[P_FMAX] * (ktanh(s2) if s2 < 20.0 else 1.0)
        else:
            b += p[P_FMAX]  # v_ref -> 0 limit: delta_f = F_max except at rest
    return b


@numba.njit(cache=True, error_model='numpy')
def _damping(t: float, x2: float, p: np.ndarray) -> float:
    return _damping_b0(_b0_of_t(t, p), x2, p)


@numba.njit(cache=True, error_model='numpy')
def load_stiffness(t: float, x: np.ndarray, p: np.ndarray) -> float:
    """True beta = kl + dkl (+ step) + theta . phi(xi) [N/m] (eq. 3.1, velocity term bounded by vc)."""
    return _beta(t, x[0], x[1], x[2], p)


@numba.njit(cache=True, error_model='numpy')
def damping(t: float, x: np.ndarray, p: np.ndarray) -> float:
    """True b = b0(t) + delta_f(xi) [N s/m] (eq. 3.1, |delta_f| <= F_max)."""
    return _damping(t, x[1], p)


@numba.njit(cache=True, error_model='numpy', inline='always')
def _disturbance_plain(t: float, p: np.ndarray, d_rand: float) -> float:
    """``disturbance`` of every kind but the sine (no library call: SIMD code in ehss_plant.lanes)."""
    kind = int(p[P_DIST_KIND])
    if kind == DIST_NONE:
        return 0.0
    if kind == DIST_CONSTANT:
        return p[P_DIST_AMP]
    if t < p[P_DIST_T0]:
        return 0.0
    if kind == DIST_STEP:
        return p[P_DIST_AMP]
    return d_rand


@numba.njit(cache=True, error_model='numpy', inline='always')
def disturbance(t: float, p: np.ndarray, d_rand: float) -> float:
    """Velocity-level disturbance d(t) [m/s] (eq. 2.1); ``d_rand`` is the held random sample."""
    if int(p[P_DIST_KIND]) == DIST_SINE and t >= p[P_DIST_T0]:
        return p[P_DIST_AMP] * math.sin(2.0 * math.pi * p[P_DIST_FREQ] * (t - p[P_DIST_T0])
                                        + p[P_DIST_PHASE])
    return _disturbance_plain(t, p, d_rand)


@numba.njit(cache=True, error_model='numpy', inline='always')
def _relief_c(x1: float, p: np.ndarray, inv_span: float) -> float:
    """``relief_flow`` with 1/(Pd - Pc) given (the integrator hoists it out of the interval)."""
    qf = p[P_RELIEF_Q]
    z = abs(x1) - p[P_RELIEF_PC]
    if qf <= 0.0 or z <= 0.0:
        return 0.0
    s = z * inv_span
    q = qf * s * s * s if s <= 1.0 else qf * (3.0 * s - 2.0)
    return q if x1 > 0.0 else -q


@numba.njit(cache=True, error_model='numpy')
def relief_flow(x1: float, p: np.ndarray) -> float:
    """Flow through the cross-port relief valves from the high- to the low-pressure chamber [m^3/s]:
    0 below the cracking pressure Pc, relief_flow (s^3, s = (|x1| - Pc)/(Pd - Pc)) up to Pd, then linear
    with the same slope (C1); odd in x1."""
    return _relief_c(x1, p, 1.0 / (p[P_PD] - p[P_RELIEF_PC]))


#: the kernel constants ``c = _rhs_consts(p)`` are a tuple: the packed parameters (same ``P_*`` indices),
#: then 4B/Vt, b0, 1.0 when a temperature profile makes B and b0 time-dependent (then they are evaluated per
#: stage), 1/mt, 1/vc^2, 1/(Pd - Pc). A tuple of scalars, not the array: inside a kernel its values are
#: loop invariants that the compiler keeps in registers (an array might alias what the loop writes), which
#: is what lets the lane-parallel stage loops vectorise (ehss_plant.lanes).
_RC_CB, _RC_B0, _RC_TEMP, _RC_INV_MT, _RC_INV_VC2, _RC_INV_SPAN = range(N_PARAMS, N_PARAMS + 6)


@numba.njit(cache=True, error_model='numpy')
def _rhs_consts(p: np.ndarray):
    """The kernel constants of ``p`` (see above; computed with the same operations wherever they are
    made, so the right-hand side is bit for bit the same whether they are hoisted out of a step or not)."""
    temp = 1.0 if int(p[P_TEMP_KIND]) != TEMP_NONE else 0.0
    return (p[0], p[1], p[2], p[3], p[4], p[5], p[6], p[7], p[8], p[9], p[10], p[11], p[12], p[13], p[14],
            p[15], p[16], p[17], p[18], p[19], p[20], p[21], p[22], p[23], p[24], p[25], p[26], p[27],
            p[28], p[29], p[30], p[31], p[32], p[33], p[34], p[35], p[36], p[37], p[38], p[39], p[40],
            4.0 * p[P_B] / p[P_VT], p[P_B0], temp, 1.0 / p[P_MT], _inv_vc2(p),
            1.0 / (p[P_PD] - p[P_RELIEF_PC]))


@numba.njit(cache=True, error_model='numpy', inline='always')
def _rhs_c(t: float, x1: float, x2: float, x3: float, i: float, c, d_rand: float):
    """``_rhs`` with the kernel constants ``c = _rhs_consts(p)`` (the integrator hoists them out of the
    interval). THE right-hand side: eq. (2.1) + relief + load (3.1): the time-dependent terms (temperature
    drift of B and b0, the disturbance), then ``_rhs_core``."""
    cb, b0 = c[_RC_CB], c[_RC_B0]
    if c[_RC_TEMP] != 0.0:
        cb = 4.0 * bulk_modulus(t, c) / c[P_VT]
        b0 = _b0_of_t(t, c)
    return _rhs_core(t, x1, x2, x3, i, c, cb, b0, disturbance(t, c, d_rand))


@numba.njit(cache=True, error_model='numpy', inline='always')
def _rhs_core(t: float, x1: float, x2: float, x3: float, i: float, c, cb: float, b0: float, d: float):
    """The right-hand side given 4B/Vt ``cb`` [Pa/m^3], the nominal damping ``b0`` [N s/m] and the
    disturbance ``d`` [m/s] at t: only +, -, *, /, sqrt, abs and selects (SIMD code in ehss_plant.lanes)."""
    rad = valve_drop(x1, i, c[P_PD])
    # orifice flow reverses with the pressure drop: for D < 0 the chamber above supply discharges back
    # through the open valve (signed root), so the law is defined for every x1
    root = math.sqrt(abs(rad))
    if rad < 0.0:
        root = -root
    q = c[P_K] * i * root - c[P_ALPHA] * x1 / (1.0 + c[P_GAMMA] * abs(i)) \
        - _relief_c(x1, c, c[_RC_INV_SPAN]) \
        - c[P_S] * x2
    dx1 = cb * q
    dx2 = (c[P_S] * x1 - _damping_b0(b0, x2, c) * x2 - _beta_c(t, x1, x2, x3, c, c[_RC_INV_VC2]) * x3) \
        * c[_RC_INV_MT]
    dx3 = x2 + d
    return dx1, dx2, dx3


@numba.njit(cache=True, error_model='numpy')
def _rhs(t: float, x1: float, x2: float, x3: float, i: float, p: np.ndarray, d_rand: float):
    """dx1/dt, dx2/dt, dx3/dt for valve current ``i`` [A] (eq. 2.1 + relief + load 3.1)."""
    return _rhs_c(t, x1, x2, x3, i, _rhs_consts(p), d_rand)


@numba.njit(cache=True, error_model='numpy')
def derivative(t: float, x: np.ndarray, u: float, p: np.ndarray, d_rand: float = 0.0) -> np.ndarray:
    """dx/dt of the model (module docstring) for command ``u`` [A] (rated-current saturation applied).
    With spool dynamics off the valve current is the saturated command (x4 is not used)."""
    ul = limit_current(u, p)
    tau = p[P_TAU_V]
    if tau > 0.0:
        i = x[3]
        d4 = (ul - x[3]) / tau
    else:
        i = ul
        d4 = 0.0
    d1, d2, d3 = _rhs(t, x[0], x[1], x[2], i, p, d_rand)
    out = np.empty(4)
    out[0] = d1
    out[1] = d2
    out[2] = d3
    out[3] = d4
    return out


# ----------------------------------------------------------------------------------------------
# Integrator: Dormand-Prince 5(4), FSAL, absolute error control, bounded number of attempts
# ----------------------------------------------------------------------------------------------
_C2, _C3, _C4, _C5 = 1.0 / 5.0, 3.0 / 10.0, 4.0 / 5.0, 8.0 / 9.0
_A21 = 1.0 / 5.0
_A31, _A32 = 3.0 / 40.0, 9.0 / 40.0
_A41, _A42, _A43 = 44.0 / 45.0, -56.0 / 15.0, 32.0 / 9.0
_A51, _A52, _A53, _A54 = 19372.0 / 6561.0, -25360.0 / 2187.0, 64448.0 / 6561.0, -212.0 / 729.0
_A61, _A62, _A63 = 9017.0 / 3168.0, -355.0 / 33.0, 46732.0 / 5247.0
_A64, _A65 = 49.0 / 176.0, -5103.0 / 18656.0
_B1, _B3, _B4, _B5, _B6 = 35.0 / 384.0, 500.0 / 1113.0, 125.0 / 192.0, -2187.0 / 6784.0, 11.0 / 84.0
_E1, _E3, _E4 = 71.0 / 57600.0, -71.0 / 16695.0, 71.0 / 1920.0
_E5, _E6, _E7 = -17253.0 / 339200.0, 22.0 / 525.0, -1.0 / 40.0


@numba.njit(cache=True, error_model='numpy')
def _current(tr: float, i0: float, ul: float, p: np.ndarray) -> float:
    """Valve current at tr [s] after the interval start: exact first-order spool response (or ul)."""
    tau = p[P_TAU_V]
    if tau > 0.0:
        return ul + (i0 - ul) * math.exp(-tr / tau)
    return ul


@numba.njit(cache=True, error_model='numpy', inline='always')
def _f(t0: float, tr: float, y1: float, y2: float, y3: float, i0: float, ul: float, c, d_rand: float):
    """The right-hand side at interval time tr with the valve current of the interval (kernel constants c)."""
    return _rhs_c(t0 + tr, y1, y2, y3, _current(tr, i0, ul, c), c, d_rand)


@numba.njit(cache=True, error_model='numpy')
def plain_plant(p: np.ndarray) -> bool:
    """True when nothing in the right-hand side needs a library call (no spool lag, no temperature drift,
    no sine disturbance): then ``_f_plain`` is ``_f`` bit for bit."""
    return p[P_TAU_V] <= 0.0 and int(p[P_TEMP_KIND]) == TEMP_NONE and int(p[P_DIST_KIND]) != DIST_SINE


@numba.njit(cache=True, error_model='numpy', inline='always')
def _f_plain(t0: float, tr: float, y1: float, y2: float, y3: float, ul: float, c, d_rand: float):
    """``_f`` for a ``plain_plant``: the current is ul (no spool lag), B and b0 are constants, the
    disturbance is call-free; the same operations as ``_f`` there, so the same bits."""
    return _rhs_core(t0 + tr, y1, y2, y3, ul, c, c[_RC_CB], c[_RC_B0], _disturbance_plain(t0 + tr, c, d_rand))


@numba.njit(cache=True, error_model='numpy', inline='always')
def _f_plain_i(t0: float, tr: float, y1: float, y2: float, y3: float, i0: float, ul: float, c, d_rand: float):
    """``_f_plain`` with ``_f``'s arguments (i0 unused: no spool lag)."""
    return _f_plain(t0, tr, y1, y2, y3, ul, c, d_rand)


# The Butcher combinations of one Dormand-Prince step, one function per stage input, so the scalar step
# (``_dp5_step``) and the lane-parallel one (``ehss_plant.lanes``) evaluate the very same expressions.
@numba.njit(cache=True, error_model='numpy')
def _in2(h: float, y: float, a1: float) -> float:
    return y + h * _A21 * a1


@numba.njit(cache=True, error_model='numpy')
def _in3(h: float, y: float, a1: float, a2: float) -> float:
    return y + h * (_A31 * a1 + _A32 * a2)


@numba.njit(cache=True, error_model='numpy')
def _in4(h: float, y: float, a1: float, a2: float, a3: float) -> float:
    return y + h * (_A41 * a1 + _A42 * a2 + _A43 * a3)


@numba.njit(cache=True, error_model='numpy')
def _in5(h: float, y: float, a1: float, a2: float, a3: float, a4: float) -> float:
    return y + h * (_A51 * a1 + _A52 * a2 + _A53 * a3 + _A54 * a4)


@numba.njit(cache=True, error_model='numpy')
def _in6(h: float, y: float, a1: float, a2: float, a3: float, a4: float, a5: float) -> float:
    return y + h * (_A61 * a1 + _A62 * a2 + _A63 * a3 + _A64 * a4 + _A65 * a5)


@numba.njit(cache=True, error_model='numpy')
def _sol5(h: float, y: float, a1: float, a3: float, a4: float, a5: float, a6: float) -> float:
    """The 5th-order solution."""
    return y + h * (_B1 * a1 + _B3 * a3 + _B4 * a4 + _B5 * a5 + _B6 * a6)


@numba.njit(cache=True, error_model='numpy')
def _err5(h: float, a1: float, a3: float, a4: float, a5: float, a6: float, a7: float) -> float:
    """|5th - 4th order solution| of one component."""
    return abs(h * (_E1 * a1 + _E3 * a3 + _E4 * a4 + _E5 * a5 + _E6 * a6 + _E7 * a7))


@numba.njit(cache=True, error_model='numpy')
def _err_norm(e1: float, e2: float, e3: float, tol: float) -> float:
    """Weighted error norm: max over x1, x2, x3 of |error| / tolerance (1e30 for NaN or overflow)."""
    err = max(e1 / (tol * TOL_PRESSURE_PER_VELOCITY), e2 / tol, e3 / (tol * TOL_POSITION_PER_VELOCITY))
    if not err < 1e30:  # NaN or overflow: reject
        err = 1e30
    return err


@numba.njit(cache=True, error_model='numpy')
def _dp5_step(t0: float, tr: float, h: float, y1: float, y2: float, y3: float, k11: float, k12: float,
              k13: float, i0: float, ul: float, c, d_rand: float):
    """One Dormand-Prince step from interval time tr with FSAL slope k1; returns the new state, its
    slope (k7) and the weighted error norm (max over x1, x2, x3 of |error| / tolerance)."""
    k21, k22, k23 = _f(t0, tr + _C2 * h, _in2(h, y1, k11), _in2(h, y2, k12), _in2(h, y3, k13),
                       i0, ul, c, d_rand)
    k31, k32, k33 = _f(t0, tr + _C3 * h, _in3(h, y1, k11, k21), _in3(h, y2, k12, k22),
                       _in3(h, y3, k13, k23), i0, ul, c, d_rand)
    k41, k42, k43 = _f(t0, tr + _C4 * h, _in4(h, y1, k11, k21, k31), _in4(h, y2, k12, k22, k32),
                       _in4(h, y3, k13, k23, k33), i0, ul, c, d_rand)
    k51, k52, k53 = _f(t0, tr + _C5 * h, _in5(h, y1, k11, k21, k31, k41), _in5(h, y2, k12, k22, k32, k42),
                       _in5(h, y3, k13, k23, k33, k43), i0, ul, c, d_rand)
    k61, k62, k63 = _f(t0, tr + h, _in6(h, y1, k11, k21, k31, k41, k51), _in6(h, y2, k12, k22, k32, k42, k52),
                       _in6(h, y3, k13, k23, k33, k43, k53), i0, ul, c, d_rand)
    z1 = _sol5(h, y1, k11, k31, k41, k51, k61)
    z2 = _sol5(h, y2, k12, k32, k42, k52, k62)
    z3 = _sol5(h, y3, k13, k33, k43, k53, k63)
    k71, k72, k73 = _f(t0, tr + h, z1, z2, z3, i0, ul, c, d_rand)
    err = _err_norm(_err5(h, k11, k31, k41, k51, k61, k71), _err5(h, k12, k32, k42, k52, k62, k72),
                    _err5(h, k13, k33, k43, k53, k63, k73), c[P_TOL])
    return z1, z2, z3, k71, k72, k73, err


@numba.njit(cache=True, error_model='numpy')
def _step_factor(err: float) -> float:
    """Step-size factor 0.9 err^(-1/5), limited to [0.02, 5]."""
    if err <= 1.2e-4:   # 0.9 err^-0.2 >= 5
        return 5.0
    return max(0.02, 0.9 * err ** -0.2)


#: the last attempts of an interval split the time left evenly and are accepted whatever their error
RESERVE_ATTEMPTS = 4


@numba.njit(cache=True, error_model='numpy')
def _current_reversal(duration: float, i0: float, ul: float, p: np.ndarray) -> float:
    """With spool lag, the instant in (0, duration) at which the valve current crosses zero on its way from
    i0 to ul (the valve law switches metering edge there: the right-hand side has a kink in time, which the
    embedded error estimate does not see); ``duration`` when it does not cross."""
    tau = p[P_TAU_V]
    if tau <= 0.0 or not i0 * ul < 0.0:
        return duration
    ts = tau * math.log((ul - i0) / ul)   # ul + (i0 - ul) exp(-ts / tau) = 0
    if ts > 1e-9 * duration and ts < duration * (1.0 - 1e-9):
        return ts
    return duration


@numba.njit(cache=True, error_model='numpy')
def _first_step(h0: float, seg: float) -> float:
    """The first attempt's step of an interval: the step carried over from the previous interval ``h0``
    (the step-size carry-over), at most the segment ``seg``; the whole segment when nothing is carried
    (h0 <= 0: after a reset, or the first interval)."""
    return h0 if 0.0 < h0 < seg else seg


@numba.njit(cache=True, error_model='numpy')
def _plan(cap: int, attempts: int, duration: float, tr: float, seg: float, h: float):
    """Before an attempt: (budget, seg, step to try, last, wanted step). With RESERVE_ATTEMPTS or fewer
    attempts left of ``cap`` the rest of the interval is split evenly (``budget``); ``last``: the step
    reaches the end of the segment (and is cut to it; ``wanted`` is the step before the cut)."""
    left = cap - attempts
    budget = left <= RESERVE_ATTEMPTS
    if budget:
        seg = duration
        h = (duration - tr) / left
    rem = seg - tr
    last = h >= rem * (1.0 - 1e-12)
    wanted = h
    if last:
        h = rem
    return budget, seg, h, last, wanted


@numba.njit(cache=True, error_model='numpy')
def _settle(err: float, budget: bool, last: bool, duration: float, tr: float, seg: float, h: float,
            wanted: float, h_carry: float):
    """After an attempt of step h with error norm ``err``: (accepted, forced, tr, seg, next step, carried
    step). Accepted when err <= 1 or on the budget (then forced if err > 1); the next step is the
    controller's 0.9 err^-1/5 (at most 0.9 after a rejection); the carried step is the larger of that
    proposal and the step wanted before the cut to the segment end."""
    if err <= 1.0 or budget:
        tr = seg if last else tr + h
        if last:
            seg = duration
        h *= _step_factor(err)
        return True, err > 1.0, tr, seg, h, (h if h > wanted else wanted)
    return False, False, tr, seg, h * min(_step_factor(err), 0.9), h_carry


@numba.njit(cache=True, error_model='numpy')
def _advance(x1: float, x2: float, x3: float, x4: float, u: float, t: float, duration: float,
             p: np.ndarray, d_rand: float, h0: float = 0.0):
    """Integrate ``duration`` [s] from t with u held; returns the state, the work (attempts, rejected,
    forced) and the step to carry into the next interval [s]. The first attempt uses the step ``h0`` the
    previous interval ended with (``_first_step``; h0 <= 0: the whole interval, with spool lag up to the
    current's zero crossing, where a step ends); error control (``_plan``, ``_settle``) until
    RESERVE_ATTEMPTS attempts are left of ``max_substeps``, which then split the rest evenly (accepted,
    counted as forced when their error exceeds the tolerance): at most max_substeps attempts."""
    ul = limit_current(u, p)
    i0 = x4 if p[P_TAU_V] > 0.0 else ul
    cap = max(int(p[P_MAXSUB]), 1)
    c = _rhs_consts(p)
    k1, k2, k3 = _f(t, 0.0, x1, x2, x3, i0, ul, c, d_rand)
    seg = _current_reversal(duration, i0, ul, p)   # end of the current segment of the interval
    tr = 0.0
    h = _first_step(h0, seg)
    h_carry = h
    attempts = 0
    rejected = 0
    forced = 0
    while tr < duration:
        budget, seg, h, last, wanted = _plan(cap, attempts, duration, tr, seg, h)
        z1, z2, z3, q1, q2, q3, err = _dp5_step(t, tr, h, x1, x2, x3, k1, k2, k3, i0, ul, c, d_rand)
        attempts += 1
        ok, frc, tr, seg, h, h_carry = _settle(err, budget, last, duration, tr, seg, h, wanted, h_carry)
        if ok:
            x1, x2, x3, k1, k2, k3 = z1, z2, z3, q1, q2, q3
            forced += frc
        else:
            rejected += 1
    return x1, x2, x3, _current(duration, i0, ul, p), attempts, rejected, forced, h_carry


@numba.njit(cache=True, error_model='numpy')
def plant_advance_carry(x: np.ndarray, u: float, t: float, duration: float, p: np.ndarray, d_rand: float,
                        h: float):
    """THE plant step of the lab: state after ``duration`` [s] (0 < duration <= dt) from time t [s] holding
    command u [A], starting with the integrator step ``h`` [s] carried over from the previous interval
    (0 after a reset: the whole interval). Returns (state (4,), the step to carry on [s]). The plant node,
    the closed-loop simulator and the lane-parallel evaluator all advance the plant this way, so their
    episodes agree bit for bit. duration <= 0 returns x with the valve current updated (spool off) and h."""
    out = np.empty(4)
    if duration <= 0.0:
        out[:] = x
        if p[P_TAU_V] <= 0.0:
            out[3] = limit_current(u, p)
        return out, h
    y1, y2, y3, y4, _, _, _, hn = _advance(x[0], x[1], x[2], x[3], u, t, duration, p, d_rand, h)
    out[0] = y1
    out[1] = y2
    out[2] = y3
    out[3] = y4
    return out, hn


@numba.njit(cache=True, error_model='numpy')
def plant_tick_carry(x: np.ndarray, u: float, t: float, p: np.ndarray, d_rand: float, h: float):
    """``plant_advance_carry`` over one control tick dt: (state (4,), carried step [s])."""
    return plant_advance_carry(x, u, t, p[P_DT], p, d_rand, h)


@numba.njit(cache=True, error_model='numpy')
def plant_advance(x: np.ndarray, u: float, t: float, duration: float, p: np.ndarray,
                  d_rand: float = 0.0) -> np.ndarray:
    """``plant_advance_carry`` from a fresh start (no carried step): the state only."""
    out, _ = plant_advance_carry(x, u, t, duration, p, d_rand, 0.0)
    return out


@numba.njit(cache=True, error_model='numpy')
def plant_tick(x: np.ndarray, u: float, t: float, p: np.ndarray, d_rand: float = 0.0) -> np.ndarray:
    """State after one control tick dt from time t [s] holding command u [A] (ZOH, valve saturation), from
    a fresh start (no carried step; the first tick of a run)."""
    return plant_advance(x, u, t, p[P_DT], p, d_rand)


@numba.njit(cache=True, error_model='numpy')
def plant_tick_stats(x: np.ndarray, u: float, t: float, p: np.ndarray, d_rand: float = 0.0, h: float = 0.0):
    """``plant_tick_carry`` and the integrator's work on it: (state (4,), attempts, rejected, forced,
    carried step [s])."""
    y1, y2, y3, y4, a, r, f, hn = _advance(x[0], x[1], x[2], x[3], u, t, p[P_DT], p, d_rand, h)
    out = np.empty(4)
    out[0] = y1
    out[1] = y2
    out[2] = y3
    out[3] = y4
    return out, a, r, f, hn


@numba.njit(cache=True, parallel=True, error_model='numpy')
def plant_tick_batch(X: np.ndarray, U: np.ndarray, t: float, p: np.ndarray, D: np.ndarray,
                     H: np.ndarray) -> np.ndarray:
    """``plant_tick_carry`` for N plants: X (N,4), U (N,), D (N,) random-disturbance samples, H (N,) carried
    steps (updated in place) -> (N,4)."""
    n = X.shape[0]
    out = np.empty((n, 4))
    dt = p[P_DT]
    for m in numba.prange(n):
        y1, y2, y3, y4, _, _, _, H[m] = _advance(X[m, 0], X[m, 1], X[m, 2], X[m, 3], U[m], t, dt, p, D[m],
                                                 H[m])
        out[m, 0] = y1
        out[m, 1] = y2
        out[m, 2] = y3
        out[m, 3] = y4
    return out


@numba.njit(cache=True, error_model='numpy')
def run_ticks(x0: np.ndarray, U: np.ndarray, t0: float, p: np.ndarray, D: np.ndarray) -> np.ndarray:
    """Open-loop run from a fresh start: n ticks with commands U (n,) and random samples D (n,) -> states
    (n+1, 4), the step carried from tick to tick as in the plant node."""
    out, _, _, _ = run_ticks_stats(x0, U, t0, p, D)
    return out


@numba.njit(cache=True, error_model='numpy')
def run_ticks_stats(x0: np.ndarray, U: np.ndarray, t0: float, p: np.ndarray, D: np.ndarray):
    """``run_ticks`` and the integrator's work per tick: (states (n+1, 4), attempts (n,), rejected (n,),
    forced (n,))."""
    n = U.shape[0]
    out = np.empty((n + 1, 4))
    att = np.empty(n, dtype=np.int64)
    rej = np.empty(n, dtype=np.int64)
    frc = np.empty(n, dtype=np.int64)
    x1, x2, x3, x4 = x0[0], x0[1], x0[2], x0[3]
    out[0, 0] = x1
    out[0, 1] = x2
    out[0, 2] = x3
    out[0, 3] = x4
    dt = p[P_DT]
    h = 0.0
    for k in range(n):
        x1, x2, x3, x4, att[k], rej[k], frc[k], h = _advance(x1, x2, x3, x4, U[k], t0 + k * dt, dt, p, D[k],
                                                             h)
        out[k + 1, 0] = x1
        out[k + 1, 1] = x2
        out[k + 1, 2] = x3
        out[k + 1, 3] = x4
    return out, att, rej, frc


@numba.njit(cache=True, parallel=True, error_model='numpy')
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
        h = 0.0
        for k in range(n):
            x1, x2, x3, x4, _, _, _, h = _advance(x1, x2, x3, x4, U[j, k], t0 + k * dt, dt, p, D[j, k], h)
            out[j, k + 1, 0] = x1
            out[j, k + 1, 1] = x2
            out[j, k + 1, 2] = x3
            out[j, k + 1, 3] = x4
    return out


@numba.njit(cache=True, error_model='numpy')
def acceleration(t: float, x: np.ndarray, p: np.ndarray) -> float:
    """True piston acceleration dx2/dt [m/s^2] at state x (eq. 2.1)."""
    return (p[P_S] * x[0] - _damping(t, x[1], p) * x[1] - _beta(t, x[0], x[1], x[2], p) * x[2]) \
        * (1.0 / p[P_MT])


@numba.njit(cache=True, error_model='numpy')
def measure(x: np.ndarray, noise_row: np.ndarray, p: np.ndarray):
    """Sensor readings (position m, velocity m/s, pressure Pa); noise_row: 3 standard normal draws."""
    pos = x[2] + p[P_NOISE_POS] * noise_row[0]
    vel = x[1] + p[P_NOISE_VEL] * noise_row[1]
    prs = x[0] + p[P_NOISE_P] * noise_row[2]
    return pos, vel, prs


@numba.njit(cache=True, error_model='numpy')
def observe(t: float, x: np.ndarray, p: np.ndarray, noise_row: np.ndarray, d_rand: float):
    """Everything a published sample reports, in one call: (pos m, vel m/s, pressure Pa [measured],
    true acceleration m/s^2, d(t) m/s, beta N/m, b N s/m, B(t) Pa)."""
    pos, vel, prs = measure(x, noise_row, p)
    acc = acceleration(t, x, p)
    return (pos, vel, prs, acc, disturbance(t, p, d_rand), _beta(t, x[0], x[1], x[2], p),
            _damping(t, x[1], p), bulk_modulus(t, p))

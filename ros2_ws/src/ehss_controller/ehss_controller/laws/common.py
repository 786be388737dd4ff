"""Shared pieces of the control laws: law ids, the ONE gain table, array layouts, current limit.

Everything a law kernel sees is a float64 array:

- ``meas`` (3,): measured [xi1 position m, xi2 velocity m/s, xi3 load pressure Pa] (paper eq. 2.2).
- ``ref`` (4,): [r m, r_dot m/s, r_ddot m/s^2, r_dddot m/s^3].
- ``gains`` (G,): the law's gains in the order of ``GAIN_TABLE[law]`` (options are integer-valued floats).
- ``cstate`` (CSTATE_SIZE,): controller state, updated in place (layout ``C_*`` below).
- ``nominal`` (N_NOMINAL,): the controller's nominal plant model (layout ``N_*``; ``nominal_vector``).

The current limit is applied in exactly one place: ``limit_current`` called by ``laws.control_step``.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numba
import numpy as np

# ---- law ids (integers for the jitted dispatcher) ---------------------------------------------
BACKSTEPPING = 0
SMC = 1
PID = 2
BACKSTEPPING_DT = 3  # 1 kHz-capable adaptive backstepping (docs/backstepping-1khz.md)
LAW_IDS: dict[str, int] = {'backstepping': BACKSTEPPING, 'smc': SMC, 'pid': PID,
                          'backstepping_dt': BACKSTEPPING_DT}
LAW_NAMES: dict[int, str] = {v: k for k, v in LAW_IDS.items()}

# ---- nominal model vector ---------------------------------------------------------------------
N_B = 0       # bulk modulus B [Pa]
N_VT = 1      # total volume Vt [m^3]
N_S = 2       # piston area S [m^2]
N_MT = 3      # moving mass mt [kg]
N_K = 4       # valve gain k [m^3 s^-1 A^-1 Pa^-1/2]
N_ALPHA = 5   # leakage alpha [m^3 s^-1 Pa^-1]
N_GAMMA = 6   # leakage current factor gamma [1/A]
N_B0 = 7      # nominal damping b0 [N s/m]
N_KL = 8      # nominal stiffness kl [N/m] (dkl is the unknown part)
N_PD = 9      # Pd = Ps - Pr [Pa]
N_UMAX = 10   # controller current limit [A] (0 = off)
N_NOMINAL = 11

#: default controller current limit [A]; the paper gives none (DESIGN.md); 10 mA saturates the valve
#: at ~1.9 m/s of no-load piston speed with Table 1's k and Pd
DEFAULT_CURRENT_LIMIT = 0.01

# ---- controller state layout ------------------------------------------------------------------
C_U_PREV = 0    # last (limited) output u [A]
C_E1 = 1        # last e1 = xi1 - r [m]
C_E2 = 2        # last e2 = xi2 - r_dot [m/s]
C_E3 = 3        # last e3 = f(xi) - r_ddot [m/s^2]
C_SURF = 4      # last surface value (backstepping h(e), SMC s)
C_OFFSET = 5    # bumpless-transfer offset added to the law output [A], decays with C_BUMP_TAU
C_BUMP_TAU = 6  # decay time constant of the offset [s] (<= 0: no offset)
C_LAW = 7       # first law-specific slot (backstepping theta_hat, theta_d_hat; PID integrator)
CSTATE_SIZE = 16


@dataclass(frozen=True)
class GainSpec:
    """One gain or option of a law: name, default, allowed range, meaning (the node's ParameterDescriptor
    and the tuner's search space are built from this)."""

    name: str
    default: float
    lo: float
    hi: float
    unit: str
    description: str
    integer: bool = False                      # an option: an integer in [lo, hi]
    tune: tuple[float, float] | None = None    # search range for the tuner (None: not tuned)


# ONE table: gains of every law, in kernel index order (the index constants below must match).
GAIN_TABLE: dict[str, tuple[GainSpec, ...]] = {
    'backstepping': (
        GainSpec('lambda', 5.0, 0.5, 200.0, '1',
                 "Young's-inequality design parameter lambda; alpha4..6 = 3/2+lambda,"
                 ' 1+1/lambda^3+1/(2 lambda), 1/lambda^4 (eq. 3.6). The paper ABC optimum 13.5585 (Table 2)'
                 ' needs >= 10 kHz control; 5 is smooth at 1 kHz', tune=(9.0, 16.0)),
        GainSpec('gamma1', 1e-10, 0.0, 1e12, 'SI',
                 'adaptation gain gamma1 used as gamma6 = gamma7 in eq. (3.8)'
                 ' (paper: 1e-10 <= gamma1 <= 1e-7, bound printed reversed)', tune=(1e-10, 1e-7)),
        GainSpec('k_sigma', 1000.0, 0.0, 1e6, '1/s', 'linear damping gain k_sigma (k_o in eq. 3.10) on h(e)'),
        GainSpec('d_max', 0.1, 0.0, 10.0, 'm/s', 'bound d_max of the velocity-level disturbance |d(t)|'),
        GainSpec('F_max', 10.0, 0.0, 1e6, 'N s/m',
                 'bound F_max of the damping uncertainty |delta_f| (eq. 3.2; paper: 10)'),
        GainSpec('epsilon', 0.5, 0.0, 1e6, 'm',
                 'boundary-layer width of the switching function of h (sign_mode 2/3); the paper asks for'
                 ' "epsilon sufficiently small" without a value'),
        GainSpec('sign_mode', 2, 0, 3, '-',
                 'switching factor of the robust term in v: 0 as printed (none: always pushes one way),'
                 ' 1 sign(h), 2 sat(h/epsilon), 3 tanh(h/epsilon)', integer=True),
        GainSpec('fmax_mode', 1, 0, 1, '-',
                 'bounds of Delta F1..3: 0 as printed in (3.5) (F_max, F_max^3, F_max), 1 derived from'
                 ' |delta_f| <= F_max (F/mt^2, (2 b0 F + F^2)/mt^2, S F/mt^2)', integer=True),
        GainSpec('adapt_mode', 1, 0, 2, '-',
                 'adaptation: 0 eq. (3.8) as printed (with its drift terms), 1 gradient terms only'
                 ' (theta_d frozen), 2 off', integer=True),
        GainSpec('phi_scale', 1, 0, 1, '-',
                 'regressor phi = (xi1^2, xi2^2, xi3^2): 0 SI units as in the paper (xi3^2 ~ 1e13 Pa^2),'
                 ' 1 normalised by (0.1 m, 0.1 m/s, Pd)', integer=True),
        GainSpec('bracket', 0, 0, 1, '-',
                 'robust bracket of v: 0 eq. (3.16) (F_max terms inside, dominated), 1 eq. (3.10)'
                 ' (F_max terms outside with + sign)', integer=True),
    ),
    'smc': (
        GainSpec('lambda', 60.0, 0.1, 1000.0, 'rad/s',
                 'sliding surface s = e3 + 2 lambda e2 + lambda^2 e1 (double pole at -lambda)',
                 tune=(5.0, 100.0)),
        GainSpec('K', 20.0, 0.0, 1e7, 'm/s^3', 'switching gain K of -K sw(s/phi)', tune=(0.0, 500.0)),
        GainSpec('phi', 5.0, 0.0, 1e6, 'm/s^2',
                 'boundary-layer width: sw = sat(s/phi); 0 = pure sign (classic, chatters)',
                 tune=(0.0, 50.0)),
        GainSpec('k_s', 300.0, 0.0, 1e6, '1/s', 'linear reaching gain k_s on s', tune=(10.0, 500.0)),
    ),
    'pid': (
        GainSpec('Kp', 0.03, 0.0, 100.0, 'A/m', 'proportional gain on the position error', tune=(0.0, 0.06)),
        GainSpec('Ki', 0.03, 0.0, 1000.0, 'A/(m s)', 'integral gain', tune=(0.0, 0.3)),
        GainSpec('Kd', 0.0, 0.0, 10.0, 'A s/m', 'derivative gain on the velocity error', tune=(0.0, 0.005)),
        GainSpec('Tt', 0.05, 0.0, 100.0, 's',
                 'anti-windup back-calculation time constant (0 = no anti-windup)'),
    ),
    # sampled-data adaptive backstepping (docs/backstepping-1khz.md); defaults = config/backstepping_dt.yaml
    # (joint ABC optimum of tools/study_backstepping_dt.py, rounded to 4 digits)
    'backstepping_dt': (
        GainSpec('c1', 78.19, 0.1, 2000.0, '1/s', 'position-error pole c1 (D3); keep c1 dt << 1',
                 tune=(5.0, 100.0)),
        GainSpec('c2', 400.0, 0.1, 2000.0, '1/s', 'velocity-error pole c2 (D5); keep c2 dt << 1',
                 tune=(10.0, 400.0)),
        GainSpec('c3', 400.0, 0.1, 2000.0, '1/s', 'acceleration-error pole c3 (D7); keep c3 dt <= 0.5',
                 tune=(20.0, 400.0)),
        GainSpec('v_max', 1.8, 0.0, 10.0, 'm/s',
                 'bound of the virtual velocity alpha1 (D3: v_max tanh(c1 z1/v_max)); 0 = linear -c1 z1',
                 tune=(0.2, 1.8)),
        GainSpec('omega_d', 20.0, 0.0, 1000.0, 'rad/s',
                 'bandwidth of the disturbance observer for d (D4: l1 = 2 omega_d, l2 = omega_d^2)'),
        GainSpec('gamma_theta', 15.43, 0.0, 1e6, '1/s^2',
                 'adaptation gain of theta_hat (normalised regressor, D2/D8)', tune=(1e-3, 1e3)),
        GainSpec('sigma', 0.0, 0.0, 100.0, '1/s', 'sigma-modification leakage of theta_hat toward 0 (D8)'),
        GainSpec('theta_max', 50.0, 0.0, 1e4, 'm/s^2', 'projection bound |theta_hat_i| <= theta_max (D8)'),
        GainSpec('d_max', 0.5, 0.0, 10.0, 'm/s', 'projection bound |d_hat| <= d_max (D8)'),
        GainSpec('k_r', 1000.0, 0.0, 1e6, 'm/s^3', 'robust gain k_r of -k_r sat(z3/epsilon) (D7)',
                 tune=(0.0, 1000.0)),
        GainSpec('epsilon', 10.0, 0.0, 1e6, 'm/s^2',
                 'boundary layer of the robust term; its gain k_r/epsilon adds to c3'
                 ' (keep (c3 + k_r/eps) dt <= 0.5)'),
        GainSpec('anti_windup', 1, 0, 1, '-',
                 '1: freeze adaptation while the command is clipped by the current limit', integer=True),
    ),
}

# kernel indices (must follow GAIN_TABLE order; checked at import below)
BS_LAMBDA, BS_GAMMA1, BS_KSIGMA, BS_DMAX, BS_FMAX, BS_EPS, BS_SIGN_MODE, BS_FMAX_MODE, BS_ADAPT_MODE, \
    BS_PHI_SCALE, BS_BRACKET = range(11)
SMC_LAMBDA, SMC_K, SMC_PHI, SMC_KS = range(4)
PID_KP, PID_KI, PID_KD, PID_TT = range(4)
BSD_C1, BSD_C2, BSD_C3, BSD_VMAX, BSD_OMEGA_D, BSD_GAMMA_TH, BSD_SIGMA, BSD_THMAX, BSD_DMAX, BSD_KR, \
    BSD_EPS, BSD_AW = range(12)

_INDEX_NAMES = {
    'backstepping': ['lambda', 'gamma1', 'k_sigma', 'd_max', 'F_max', 'epsilon', 'sign_mode', 'fmax_mode',
                     'adapt_mode', 'phi_scale', 'bracket'],
    'smc': ['lambda', 'K', 'phi', 'k_s'],
    'pid': ['Kp', 'Ki', 'Kd', 'Tt'],
    'backstepping_dt': ['c1', 'c2', 'c3', 'v_max', 'omega_d', 'gamma_theta', 'sigma', 'theta_max', 'd_max',
                        'k_r', 'epsilon', 'anti_windup'],
}
for _law, _names in _INDEX_NAMES.items():
    if [g.name for g in GAIN_TABLE[_law]] != _names:
        raise RuntimeError(f'GAIN_TABLE[{_law!r}] order does not match the kernel indices')

#: names of the logged internal states (adaptive estimates / integrators), per law
ESTIMATE_NAMES: dict[str, tuple[str, ...]] = {
    'backstepping': ('theta1_hat', 'theta2_hat', 'theta3_hat', 'theta_d1_hat', 'theta_d2_hat', 'theta_d3_hat',
                     'h'),
    'smc': ('s',),
    'pid': ('integral',),
    'backstepping_dt': ('d_hat', 'theta0_hat', 'theta1_hat', 'theta2_hat', 'theta3_hat', 'theta_b_hat', 'z3'),
}
#: cstate slots of those estimates
ESTIMATE_SLOTS: dict[str, tuple[int, ...]] = {
    'backstepping': (C_LAW, C_LAW + 1, C_LAW + 2, C_LAW + 3, C_LAW + 4, C_LAW + 5, C_SURF),
    'smc': (C_SURF,),
    'pid': (C_LAW,),
    'backstepping_dt': (C_LAW, C_LAW + 1, C_LAW + 2, C_LAW + 3, C_LAW + 4, C_LAW + 5, C_SURF),
}

#: the paper-faithful backstepping configuration (the discrete-time study runs this)
PAPER_BACKSTEPPING: dict[str, float] = {
    'lambda': 13.5585, 'gamma1': 1e-10, 'k_sigma': 50.0, 'd_max': 0.1, 'F_max': 10.0, 'epsilon': 1e-3,
    'sign_mode': 1, 'fmax_mode': 0, 'adapt_mode': 0, 'phi_scale': 0, 'bracket': 0,
}


def law_id(law: str | int) -> int:
    """Integer id of a law given by name or id."""
    if isinstance(law, int | np.integer):
        if int(law) not in LAW_NAMES:
            raise ValueError(f'unknown law id {law}; known: {LAW_NAMES}')
        return int(law)
    if law not in LAW_IDS:
        raise ValueError(f'unknown controller {law!r}; expected one of {sorted(LAW_IDS)}')
    return LAW_IDS[law]


def law_name(law: str | int) -> str:
    """Name of a law given by name or id."""
    return LAW_NAMES[law_id(law)]


def gain_names(law: str | int) -> list[str]:
    """Gain names of a law in kernel order."""
    return [g.name for g in GAIN_TABLE[law_name(law)]]


def check_gain(law: str | int, name: str, value: float) -> str | None:
    """Reason why ``value`` is not acceptable for gain ``name`` of ``law`` (None when it is)."""
    specs = {g.name: g for g in GAIN_TABLE[law_name(law)]}
    if name not in specs:
        return f'{law_name(law)} has no gain {name!r}; known: {sorted(specs)}'
    g = specs[name]
    v = float(value)
    if not math.isfinite(v):
        return f'{law_name(law)}.{name} must be finite, got {value!r}'
    if not g.lo <= v <= g.hi:
        return f'{law_name(law)}.{name}={v:g} outside [{g.lo:g}, {g.hi:g}] {g.unit}'
    if g.integer and v != round(v):
        return f'{law_name(law)}.{name} must be an integer option in [{int(g.lo)}, {int(g.hi)}], got {v:g}'
    if law_name(law) == 'backstepping' and name == 'lambda' and v <= 0.0:
        return 'backstepping.lambda must be > 0'
    return None


def gain_vector(law: str | int, overrides: dict[str, float] | None = None) -> np.ndarray:
    """Gains of ``law`` as a float64 vector (defaults, then ``overrides`` by name; validated)."""
    name = law_name(law)
    vals = {g.name: float(g.default) for g in GAIN_TABLE[name]}
    for k, v in (overrides or {}).items():
        reason = check_gain(name, k, v)
        if reason:
            raise ValueError(reason)
        vals[k] = float(v)
    return np.array([vals[g.name] for g in GAIN_TABLE[name]], dtype=np.float64)


def nominal_vector(plant=None, current_limit: float = DEFAULT_CURRENT_LIMIT) -> np.ndarray:
    """Controller's nominal model from a ``PlantParams`` (Table 1 defaults when None): B, Vt, S, mt, k,
    alpha, gamma, b0, kl (the nominal part of beta; dkl and theta are unknown to the controller), Pd, current
    limit [A]."""
    if plant is None:
        from ehss_plant.model import PlantParams

        plant = PlantParams()
    n = np.zeros(N_NOMINAL)
    n[N_B], n[N_VT], n[N_S], n[N_MT] = plant.B, plant.Vt, plant.S, plant.mt
    n[N_K], n[N_ALPHA], n[N_GAMMA], n[N_B0] = plant.k, plant.alpha, plant.gamma, plant.b0
    n[N_KL], n[N_PD], n[N_UMAX] = plant.kl, plant.Pd, current_limit
    return n


# ---- jitted helpers ------------------------------------------------------------------------------
@numba.njit(cache=True)
def limit_current(u: float, nominal: np.ndarray) -> float:
    """THE current limit of the controller: clip u [A] to +-nominal[N_UMAX] (0 = no limit)."""
    lim = nominal[N_UMAX]
    if lim > 0.0:
        if u > lim:
            return lim
        if u < -lim:
            return -lim
    return u


@numba.njit(cache=True)
def switch_fn(x: float, mode: int, eps: float) -> float:
    """Switching function: 0 -> 1 (no sign), 1 -> sign(x), 2 -> sat(x/eps), 3 -> tanh(x/eps)."""
    if mode == 0:
        return 1.0
    if mode == 1 or eps <= 0.0:
        if x > 0.0:
            return 1.0
        if x < 0.0:
            return -1.0
        return 0.0
    if mode == 2:
        y = x / eps
        if y > 1.0:
            return 1.0
        if y < -1.0:
            return -1.0
        return y
    return math.tanh(x / eps)


@numba.njit(cache=True)
def valve_gain(xi3: float, direction: float, nominal: np.ndarray) -> float:
    """A(xi3) = 4 B S k sqrt(Pd - sign(u) xi3) / (mt Vt) [m/s^3 per A] (the input gain of e3_dot, eq. 3.3).

    The radicand is floored at 1e-4 Pd so the inverse stays finite for |xi3| >= Pd."""
    pd = nominal[N_PD]
    if direction > 0.0:
        rad = pd - xi3
    elif direction < 0.0:
        rad = pd + xi3
    else:
        rad = pd - abs(xi3)
    if rad < 1e-4 * pd:
        rad = 1e-4 * pd
    return 4.0 * nominal[N_B] * nominal[N_S] * nominal[N_K] * math.sqrt(rad) / (nominal[N_MT] * nominal[N_VT])


@numba.njit(cache=True)
def f_accel(xi1: float, xi2: float, xi3: float, beta: float, nominal: np.ndarray) -> float:
    """f(xi) = xi2_dot = (S xi3 - b0 xi2 - beta xi1) / mt [m/s^2] from the measured states (eq. 2.3)."""
    return (nominal[N_S] * xi3 - nominal[N_B0] * xi2 - beta * xi1) / nominal[N_MT]

"""Shared pieces of the control laws: law ids, the ONE gain table, array layouts, current limit.

Everything a law kernel sees is a float64 array:

- ``meas`` (3,): measured [xi1 position m, xi2 velocity m/s, xi3 load pressure Pa] (paper eq. 2.2).
- ``ref`` (4,): [r m, r_dot m/s, r_ddot m/s^2, r_dddot m/s^3].
- ``gains`` (G,): the law's gains in the order of ``GAIN_TABLE[law]`` (options are integer-valued floats).
- ``cstate`` (CSTATE_SIZE,): controller state, updated in place (layout ``C_*`` below).
- ``nominal`` (N_NOMINAL,): the controller's nominal plant model (layout ``N_*``; ``nominal_vector``).

The current limit is applied in exactly one place: ``limit_current`` called by ``laws.control_step``
(it and the valve square root are the plant model's own helpers, ``ehss_plant.model.clip_abs`` and
``valve_root_floored``: one copy of that math for plant and controllers).
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numba
import numpy as np

from ehss_plant.model import clip_abs, valve_root_floored

# ---- law ids (integers for the jitted dispatcher) ---------------------------------------------
BACKSTEPPING = 0        # adaptive backstepping, the paper's design re-derived (docs/controllers.md)
SMC = 1
PID = 2
BACKSTEPPING_DT = 3     # sampled-data adaptive backstepping for the 1 kHz loop (docs/backstepping-1khz.md)
BACKSTEPPING_PAPER = 4  # the paper's law as printed (options for every garbled piece)
LAW_IDS: dict[str, int] = {'backstepping': BACKSTEPPING, 'smc': SMC, 'pid': PID,
                          'backstepping_dt': BACKSTEPPING_DT, 'backstepping_paper': BACKSTEPPING_PAPER}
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
    # the paper's design re-derived (docs/controllers.md, B1-B9): adapts d and dkl, cancels g(e, xi);
    # defaults = config/backstepping.yaml (settle to < 1 mm and stay off the limit with 0-2 ticks of delay)
    'backstepping': (
        GainSpec('lambda', 3.5, 0.5, 200.0, '1',
                 "design parameter lambda of the paper's surface h = alpha4 e1 + alpha5 e2 + alpha6 e3,"
                 ' alpha4..6 = 3/2+lambda, 1+1/lambda^3+1/(2 lambda), 1/lambda^4 (eq. 3.6); the fast pole'
                 ' ~ -lambda^4 must stay well inside the control rate (lambda <= ~4.5 at 1 kHz with delay)',
                 tune=(1.0, 5.0)),
        GainSpec('gamma1', 3.0, 0.0, 1e6, '1/s^2',
                 'adaptation gain gamma1 (gamma6 = gamma7 of eq. 3.8): d_hat_dot = gamma1 Y_d,'
                 ' dkl_hat_dot = gamma1 gamma_k Y_k (B7); 0 = adaptation off', tune=(0.1, 100.0)),
        GainSpec('gamma_k', 1e7, 0.0, 1e12, 'kg^2/(m^2 s)',
                 'ratio of the stiffness to the disturbance adaptation gain (B7)'),
        GainSpec('k_sigma', 100.0, 0.0, 1e6, '1/s', 'linear damping gain k_sigma (k_o in eq. 3.10) on h',
                 tune=(10.0, 400.0)),
        GainSpec('omega_d', 20.0, 0.0, 1000.0, 'rad/s',
                 'bandwidth of the prediction-error part of the d_hat law (B7: position-channel observer,'
                 ' l1 = 2 omega_d, l2 = omega_d^2); 0 = Lyapunov gradient alone'),
        GainSpec('d_max', 0.5, 0.0, 10.0, 'm/s', 'projection bound |d_hat| <= d_max (B7)'),
        GainSpec('dkl_max', 5e4, 0.0, 1e7, 'N/m', 'projection bound |dkl_hat| <= dkl_max (B7)'),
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
    # (robust ABC optimum of studies/study_delay.py --tune over delays 0/2 ticks, limits 10/50 mA,
    # d 0/0.1 m/s and the four references, rounded to 4 digits)
    'backstepping_dt': (
        GainSpec('c1', 100.0, 0.1, 2000.0, '1/s', 'position-error pole c1 (D3); keep c1 dt << 1',
                 tune=(5.0, 100.0)),
        GainSpec('c2', 128.0, 0.1, 2000.0, '1/s', 'velocity-error pole c2 (D5); keep c2 dt << 1',
                 tune=(10.0, 400.0)),
        GainSpec('c3', 228.7, 0.1, 2000.0, '1/s', 'acceleration-error pole c3 (D7); keep c3 dt <= 0.5',
                 tune=(20.0, 400.0)),
        GainSpec('v_max', 0.0, 0.0, 10.0, 'm/s',
                 'bound of the virtual velocity alpha1 (D3: v_max tanh(c1 z1/v_max)); 0 = linear -c1 z1'),
        GainSpec('omega_d', 20.0, 0.0, 1000.0, 'rad/s',
                 'bandwidth of the disturbance observer for d (D4: l1 = 2 omega_d, l2 = omega_d^2)'),
        GainSpec('gamma_theta', 214.6, 0.0, 1e6, '1/s^2',
                 'adaptation gain of theta_hat (normalised regressor and normalised gradient, D2/D8)',
                 tune=(1.0, 1e3)),
        GainSpec('sigma', 0.0, 0.0, 100.0, '1/s', 'sigma-modification leakage of theta_hat toward 0 (D8)'),
        GainSpec('theta_max', 50.0, 0.0, 1e4, 'm/s^2', 'projection bound |theta_hat_i| <= theta_max (D8)'),
        GainSpec('d_max', 0.5, 0.0, 10.0, 'm/s', 'projection bound |d_hat| <= d_max (D8)'),
        GainSpec('k_r', 96.16, 0.0, 1e6, 'm/s^3', 'robust gain k_r of -k_r sat(z3/epsilon) (D7)',
                 tune=(0.0, 1000.0)),
        GainSpec('epsilon', 10.0, 0.0, 1e6, 'm/s^2',
                 'boundary layer of the robust term; its gain k_r/epsilon adds to c3'
                 ' (keep (c3 + k_r/eps) dt <= 0.5)'),
        GainSpec('anti_windup', 1, 0, 1, '-',
                 '1: freeze adaptation while the command is clipped by the current limit', integer=True),
    ),
    # the paper's law as printed; defaults = the lab's re-read of it that runs at 1 kHz (PAPER_REREAD); the
    # literal reading with Table 2's gains is PAPER_BACKSTEPPING (config/backstepping_paper.yaml)
    'backstepping_paper': (
        GainSpec('lambda', 5.0, 0.5, 200.0, '1',
                 "Young's-inequality design parameter lambda; alpha4..6 = 3/2+lambda,"
                 ' 1+1/lambda^3+1/(2 lambda), 1/lambda^4 (eq. 3.6). The paper ABC optimum 13.5585 (Table 2)'
                 ' needs >= 17 kHz control; the re-read options are smooth at 1 kHz for lambda <= 6.5',
                 tune=(9.0, 16.0)),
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
}


def _index(law: str, name: str) -> int:
    """Kernel index of gain ``name`` of ``law`` (its position in GAIN_TABLE; the table is the one list)."""
    return [g.name for g in GAIN_TABLE[law]].index(name)


# kernel indices, derived from GAIN_TABLE (module-level ints: numba freezes them as constants)
BS_LAMBDA, BS_GAMMA1, BS_GAMMA_K, BS_KSIGMA, BS_OMEGA_D, BS_DMAX, BS_DKL_MAX = (
    _index('backstepping', n) for n in ('lambda', 'gamma1', 'gamma_k', 'k_sigma', 'omega_d', 'd_max',
                                        'dkl_max'))
BSP_LAMBDA, BSP_GAMMA1, BSP_KSIGMA, BSP_DMAX, BSP_FMAX, BSP_EPS, BSP_SIGN_MODE, BSP_FMAX_MODE, \
    BSP_ADAPT_MODE, BSP_PHI_SCALE, BSP_BRACKET = (
        _index('backstepping_paper', n) for n in ('lambda', 'gamma1', 'k_sigma', 'd_max', 'F_max', 'epsilon',
                                                  'sign_mode', 'fmax_mode', 'adapt_mode', 'phi_scale',
                                                  'bracket'))
SMC_LAMBDA, SMC_K, SMC_PHI, SMC_KS = (_index('smc', n) for n in ('lambda', 'K', 'phi', 'k_s'))
PID_KP, PID_KI, PID_KD, PID_TT = (_index('pid', n) for n in ('Kp', 'Ki', 'Kd', 'Tt'))
BSD_C1, BSD_C2, BSD_C3, BSD_VMAX, BSD_OMEGA_D, BSD_GAMMA_TH, BSD_SIGMA, BSD_THMAX, BSD_DMAX, BSD_KR, \
    BSD_EPS, BSD_AW = (_index('backstepping_dt', n) for n in ('c1', 'c2', 'c3', 'v_max', 'omega_d',
                                                               'gamma_theta', 'sigma', 'theta_max', 'd_max',
                                                               'k_r', 'epsilon', 'anti_windup'))


#: names of the logged internal states (adaptive estimates / integrators), per law
ESTIMATE_NAMES: dict[str, tuple[str, ...]] = {
    'backstepping': ('d_hat', 'dkl_hat', 'h'),
    'smc': ('s',),
    'pid': ('integral',),
    'backstepping_dt': ('d_hat', 'theta0_hat', 'theta1_hat', 'theta2_hat', 'theta3_hat', 'theta_b_hat', 'z3'),
    'backstepping_paper': ('theta1_hat', 'theta2_hat', 'theta3_hat', 'theta_d1_hat', 'theta_d2_hat',
                           'theta_d3_hat', 'h'),
}
#: cstate slots of those estimates
ESTIMATE_SLOTS: dict[str, tuple[int, ...]] = {
    'backstepping': (C_LAW, C_LAW + 1, C_SURF),
    'smc': (C_SURF,),
    'pid': (C_LAW,),
    'backstepping_dt': (C_LAW, C_LAW + 1, C_LAW + 2, C_LAW + 3, C_LAW + 4, C_LAW + 5, C_SURF),
    'backstepping_paper': (C_LAW, C_LAW + 1, C_LAW + 2, C_LAW + 3, C_LAW + 4, C_LAW + 5, C_SURF),
}

#: the lab's re-read of the paper's law that runs at 1 kHz (= the GAIN_TABLE['backstepping_paper'] defaults,
#: config/backstepping_paper_reread.yaml): lambda = 5, sat(h/0.5), k_sigma = 1000, Delta F bounds derived,
#: normalised gradient adaptation (objective 0.8904 on the 0.2 m step with d = 0.1 m/s, 17 mm steady error:
#: docs/paper-notes.md)
PAPER_REREAD: dict[str, float] = {g.name: float(g.default) for g in GAIN_TABLE['backstepping_paper']}
#: the paper's law in its most literal reading with Table 2's gains (config/backstepping_paper.yaml): sign(h),
#: the printed Delta F bounds, (3.8) as printed, SI regressor; at 1 kHz its adaptation overflows at 0.13 s
PAPER_BACKSTEPPING: dict[str, float] = dict(PAPER_REREAD, **{
    'lambda': 13.5585, 'gamma1': 1e-10, 'k_sigma': 50.0, 'epsilon': 1e-3, 'sign_mode': 1, 'fmax_mode': 0,
    'adapt_mode': 0, 'phi_scale': 0})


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
    return clip_abs(u, nominal[N_UMAX])


@numba.njit(cache=True)
def alphas(lam: float):
    """(alpha4, alpha5, alpha6) of eq. (3.6) for design parameter lambda."""
    return 1.5 + lam, 1.0 + 1.0 / lam**3 + 0.5 / lam, 1.0 / lam**4


@numba.njit(cache=True)
def sat(x: float, eps: float) -> float:
    """Boundary-layer switch sat(x/eps) in [-1, 1]; 0 when eps <= 0 (robust term off)."""
    if eps <= 0.0:
        return 0.0
    y = x / eps
    if y > 1.0:
        return 1.0
    if y < -1.0:
        return -1.0
    return y


@numba.njit(cache=True)
def project(x: float, bound: float) -> float:
    """Projection of an adaptive estimate onto the box |x| <= bound."""
    return clip_abs(x, bound) if bound > 0.0 else 0.0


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
        return sat(x, eps)
    return math.tanh(x / eps)


@numba.njit(cache=True)
def valve_gain(xi3: float, direction: float, nominal: np.ndarray) -> float:
    """A(xi3) = 4 B S k sqrt(Pd - sign(u) xi3) / (mt Vt) [m/s^3 per A] (the input gain of e3_dot, eq. 3.3).

    The radicand is floored (``ehss_plant.model.valve_root_floored``) so the inverse stays finite."""
    root = valve_root_floored(xi3, direction, nominal[N_PD])
    return 4.0 * nominal[N_B] * nominal[N_S] * nominal[N_K] * root / (nominal[N_MT] * nominal[N_VT])


@numba.njit(cache=True)
def valve_inverse(q: float, xi3: float, k: float, alpha: float, gamma: float, pd: float) -> float:
    """Current u [A] whose valve flow minus leakage equals q [m^3/s] at load pressure xi3 [Pa]:

    k u sqrt(Pd - sign(u) xi3) - alpha xi3 / (1 + gamma |u|) = q (eq. 2.1), solved exactly (one quadratic per
    direction, docs/backstepping-1khz.md D7), so a law does not close an algebraic loop through the last
    command u_prev. The square root is the plant model's, floored (``valve_root_floored``)."""
    leak0 = alpha * xi3                    # leakage flow at u = 0
    if q > -leak0:                         # u > 0: kq u (1 + gamma u) - leak0 = q (1 + gamma u)
        c = -(leak0 + q)
        sgn = 1.0
    elif q < -leak0:                       # u < 0, v = -u > 0: kq v (1 + gamma v) + leak0 = -q (1 + gamma v)
        c = leak0 + q
        sgn = -1.0
    else:
        return 0.0
    kq = k * valve_root_floored(xi3, sgn, pd)
    a = kq * gamma
    b = kq - q * gamma if sgn > 0.0 else kq + q * gamma
    disc = b * b - 4.0 * a * c             # c < 0, a >= 0: one positive root
    root = math.sqrt(disc) if disc > 0.0 else 0.0
    if b >= 0.0:
        v = -2.0 * c / (b + root) if b + root > 0.0 else 0.0
    else:
        v = (root - b) / (2.0 * a)
    return sgn * v


@numba.njit(cache=True)
def disturbance_observer(cstate: np.ndarray, dh_slot: int, xh_slot: int, xi1: float, xi2: float, wo: float,
                         dmax: float, dt: float, extra: float) -> None:
    """One period of the position-channel observer of the velocity disturbance d (eq. 2.1: xi1_dot = xi2 + d)
    with |d_hat| <= d_max (docs/backstepping-1khz.md D4; docs/controllers.md B7):

        xi1_hat_dot = xi2 + d_hat + l1 e_o,   d_hat_dot = l2 e_o + extra,   e_o = xi1 - xi1_hat,
        l1 = 2 wo, l2 = wo^2,

    as a predictor-corrector at the sample (trapezoidal prediction over the last period, then the
    correction); ``extra`` [m/s^2] is a further rate (a Lyapunov gradient term; 0 for a pure observer).
    State: d_hat in ``cstate[dh_slot]``; xi1_hat, the previous velocity and the last d_hat_dot in
    ``cstate[xh_slot .. xh_slot + 2]`` (xi1_hat = previous velocity = 0 exactly: not initialised yet, start
    at the measurement). Re-synchronises (no d_hat update) when the innovation exceeds 4 d_max/l1 + 1 mm,
    more than a bounded d can cause; this happens with a stale state, e.g. on re-entry after a controller
    swap."""
    vp = xh_slot + 1
    rate = xh_slot + 2
    if cstate[xh_slot] == 0.0 and cstate[vp] == 0.0:     # fresh state: start at the measurement
        cstate[xh_slot] = xi1
        cstate[vp] = xi2
        cstate[rate] = 0.0
        return
    dh = cstate[dh_slot]
    l1 = 2.0 * wo
    l2 = wo * wo
    xh = cstate[xh_slot] + dt * (0.5 * (cstate[vp] + xi2) + dh)
    eo = xi1 - xh
    cstate[vp] = xi2
    if l1 <= 0.0 or abs(eo) > 4.0 * dmax / l1 + 1e-3:
        cstate[xh_slot] = xi1
        cstate[rate] = 0.0
        return
    cstate[xh_slot] = xh + dt * l1 * eo
    dh_dot = l2 * eo + extra
    dh_new = dh + dt * dh_dot
    if dh_new > dmax:
        dh_new = dmax
        dh_dot = 0.0
    elif dh_new < -dmax:
        dh_new = -dmax
        dh_dot = 0.0
    cstate[dh_slot] = dh_new
    cstate[rate] = dh_dot


@numba.njit(cache=True)
def f_accel(xi1: float, xi2: float, xi3: float, beta: float, nominal: np.ndarray) -> float:
    """f(xi) = xi2_dot = (S xi3 - b0 xi2 - beta xi1) / mt [m/s^2] from the measured states (eq. 2.3)."""
    return (nominal[N_S] * xi3 - nominal[N_B0] * xi2 - beta * xi1) / nominal[N_MT]

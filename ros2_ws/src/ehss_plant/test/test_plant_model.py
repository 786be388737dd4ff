"""Plant model (ehss_plant.model, ehss_plant.scenario) against scipy solve_ivp and physics checks."""
from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.optimize import brentq

from ehss_plant import model as m
from ehss_plant.envelope import bang_bang as _bang_bang
from ehss_plant.envelope import ivp_tick as _ivp_tick
from ehss_plant.envelope import telegraph as _telegraph
from ehss_plant.model import PlantParams
from ehss_plant.scenario import StreamCursor, draw_streams, simulate_open_loop


def _objective(pos: np.ndarray, U: np.ndarray, r: float, dt: float) -> float:
    """Eq. (5.1) with Gamma1 = Gamma2 = 1: samples every 0.01 s from 0.01 s to the end."""
    every = int(round(0.01 / dt))
    idx = np.arange(every, len(U) + 1, every)
    return float(np.sum((pos[idx] - r) ** 2 + U[idx - 1] ** 2))


def _pid_closed_loop(stepper, p: np.ndarray, n: int, r: float = 0.2, kp: float = 0.02, ki: float = 0.01,
                     kd: float = 2e-4):
    """Simple PID position loop at the control tick, u computed from the state at the tick start."""
    dt = p[m.P_DT]
    x = np.zeros(4)
    integ = 0.0
    X = np.empty((n + 1, 4))
    U = np.empty(n)
    X[0] = x
    for k in range(n):
        e = r - x[2]
        integ += e * dt
        u = kp * e + ki * integ - kd * x[1]
        x = stepper(x, u, k * dt)
        X[k + 1] = x
        U[k] = u
    return X, U


def test_closed_loop_pid_20s_matches_solve_ivp():
    params = PlantParams()
    p = params.pack()
    n = int(round(20.0 / params.dt))
    Xr, Ur = _pid_closed_loop(lambda x, u, t: _ivp_tick(p, x, u, t), p, n)
    X, U = _pid_closed_loop(lambda x, u, t: m.plant_tick(x, u, t, p, 0.0), p, n)
    # the loop does something non-trivial: it moves to the 0.2 m step and settles
    assert abs(Xr[-1, 2] - 0.2) < 1e-3 and Xr[:, 2].max() > 0.2
    pos_err = np.max(np.abs(X[:, 2] - Xr[:, 2]))
    assert pos_err <= 1e-8, pos_err
    jr = _objective(Xr[:, 2], Ur, 0.2, params.dt)
    j = _objective(X[:, 2], U, 0.2, params.dt)
    assert abs(j / jr - 1.0) <= 1e-7, (j, jr)
    # a gentle loop costs about one Dormand-Prince step (7 right-hand sides) per tick
    _, att, _, forced = m.run_ticks_stats(np.zeros(4), U, 0.0, p, np.zeros(n))
    assert att.mean() < 1.3 and forced.sum() == 0, att.mean()


@pytest.mark.parametrize('scenario', [
    {},
    {'contact': False, 'F_max': 0.0},
    {'disturbance': 'sine', 'dist_amplitude': 0.02, 'dist_freq': 2.0, 'temperature': 'ramp',
     'temp_delta': 20.0, 'temp_tau': 1.0, 'rated_current': 4e-3},
    {'spool_tau': 2e-3, 'disturbance': 'constant', 'dist_amplitude': 0.1},
    {'disturbance': 'random', 'dist_amplitude': 0.05, 'dist_freq': 50.0},
])
def test_open_loop_matches_solve_ivp(scenario):
    params = PlantParams(**scenario)
    p = params.pack()
    n = 1000
    t = np.arange(n) * params.dt
    U = 3e-3 * np.sin(2 * np.pi * 1.5 * t) + 1e-3
    D = draw_streams(params, n, seed=7).d_rand
    X = m.run_ticks(params.initial_state(), U, 0.0, p, D)
    x = params.initial_state()
    worst_pos, worst_p = 0.0, 0.0
    for k in range(n):
        x = _ivp_tick(p, x, U[k], t[k], D[k])
        worst_pos = max(worst_pos, abs(x[2] - X[k + 1, 2]))
        worst_p = max(worst_p, abs(x[0] - X[k + 1, 0]))
    assert np.ptp(X[:, 2]) > 1e-3  # the piston really moved
    assert worst_pos <= 1e-8, worst_pos
    assert worst_p <= 1e-6 * params.Pd, worst_p


_RHS_VARIANTS = [
    {},
    {'temperature': 'sine', 'temp_delta': 40.0, 'temp_tau': 0.01, 'dkl_step': 3e4, 'dkl_step_time': 0.002},
    {'spool_tau': 1e-3, 'contact_vsat': 0.0, 'disturbance': 'sine', 'dist_amplitude': 0.05,
     'dist_freq': 300.0},
    {'relief_flow': 0.0, 'F_max': 0.0, 'contact': False, 'temperature': 'ramp', 'temp_delta': -30.0,
     'temp_tau': 0.005, 'disturbance': 'random', 'dist_amplitude': 0.02},
    {'v_ref': 0.0, 'relief_crack': 0.2, 'rated_current': 0.0},
]


@pytest.mark.parametrize('variant', _RHS_VARIANTS)
def test_hoisted_right_hand_side_is_the_model(variant):
    """The integrator evaluates the right-hand side with its constant factors hoisted out of the interval
    (``_rhs_consts``); it must be, bit for bit, eq. (2.1) composed from the public term functions (per-stage
    time dependence of B(t), b0(t), the stiffness step and d(t) kept)."""
    params = PlantParams(**variant)
    p = params.pack()
    pd = params.Pd
    rng = np.random.default_rng(11)
    for _ in range(300):
        t = rng.uniform(0.0, 0.02)
        x = np.array([rng.uniform(-1.2, 1.2) * pd, rng.normal(0.0, 1.0), rng.normal(0.0, 0.2),
                      rng.uniform(-0.06, 0.06)])
        u = rng.choice([0.0, rng.uniform(-0.08, 0.08)])
        d = rng.uniform(-0.02, 0.02)
        i = x[3] if params.spool_tau > 0.0 else m.limit_current(u, p)
        rad = m.valve_drop(x[0], i, pd)
        root = math.sqrt(rad) if rad >= 0.0 else -math.sqrt(-rad)
        q = (params.k * i * root - params.alpha * x[0] / (1.0 + params.gamma * abs(i))
             - m.relief_flow(x[0], p) - params.S * x[1])
        want = [4.0 * m.bulk_modulus(t, p) / params.Vt * q,
                (params.S * x[0] - m.damping(t, x, p) * x[1] - m.load_stiffness(t, x, p) * x[2])
                * (1.0 / params.mt),   # the kernel multiplies by the hoisted 1/mt
                x[1] + m.disturbance(t, p, d)]
        got = m.derivative(t, x, u, p, d)
        assert list(got[:3]) == want, (variant, t, x, u)
        assert m.acceleration(t, x, p) == want[1]


@pytest.mark.parametrize('spool_tau', [0.0, 3e-4])
def test_time_dependent_plant_matches_radau(spool_tau):
    """The hoisted kernel with every time-dependent term on (fast temperature swing of B and b0, a stiffness
    step inside the window, a sine disturbance; with and without a spool lag shorter than the tick, whose
    current reverses inside every tick: the step ends at its zero crossing) under bang-bang at 10 mA,
    against Radau."""
    params = PlantParams(temperature='sine', temp_delta=40.0, temp_tau=0.02, dkl_step=3e4,
                         dkl_step_time=0.0315, disturbance='sine', dist_amplitude=0.05, dist_freq=40.0,
                         spool_tau=spool_tau)
    p = params.pack()
    U = _bang_bang(60, 0.01)
    X, _, _, forced = m.run_ticks_stats(np.zeros(4), U, 0.0, p, np.zeros(U.size))
    assert forced.sum() == 0
    x = np.zeros(4)
    e1 = e3 = 0.0
    for k in range(U.size):
        x = _ivp_tick(p, x, U[k], k * params.dt, method='Radau')
        e1, e3 = max(e1, abs(x[0] - X[k + 1, 0])), max(e3, abs(x[2] - X[k + 1, 2]))
    assert np.ptp(X[:, 0]) > 0.2 * params.Pd  # the pressure really swings
    if spool_tau:
        assert np.all(X[1:-1, 3] * U[1:] < 0.0)  # each tick starts with the current of the other sign
    assert e3 <= 1e-7 and e1 <= 1e-5 * params.Pd, (e3, e1 / params.Pd)


def test_spool_current_reversal_ends_a_step():
    """With spool lag the valve current crosses zero at ts = tau ln((ul - i0)/ul); the interval is split
    there, and without a crossing (or without spool lag) the interval is one segment."""
    p = PlantParams(spool_tau=3e-4).pack()
    ts = m._current_reversal(1e-3, -0.01, 0.01, p)
    assert abs(m._current(ts, -0.01, 0.01, p)) < 1e-15 and 0.0 < ts < 1e-3
    assert m._current_reversal(1e-3, 0.002, 0.01, p) == 1e-3
    assert m._current_reversal(1e-4, -0.01, 0.01, p) == 1e-4   # crossing after the interval
    assert m._current_reversal(1e-3, -0.01, 0.01, PlantParams().pack()) == 1e-3


def test_origin_is_an_equilibrium_and_u0_keeps_it():
    p = PlantParams().pack()
    x0 = np.zeros(4)
    assert np.array_equal(m.derivative(0.0, x0, 0.0, p, 0.0), np.zeros(4))
    X = m.run_ticks(x0, np.zeros(500), 0.0, p, np.zeros(500))
    assert np.all(X == 0.0)


def test_holding_equilibrium_off_origin():
    """x3* = 0.1 m is held by x1* = beta x3*/S and the current whose flow equals the leakage."""
    params = PlantParams()
    p = params.pack()
    x3 = 0.1

    def beta_of(x1: float) -> float:
        return m.load_stiffness(0.0, np.array([x1, 0.0, x3, 0.0]), p)

    x1 = brentq(lambda P: params.S * P - beta_of(P) * x3, 0.0, params.Pd * 0.6)
    u = brentq(lambda i: params.k * i * math.sqrt(params.Pd - x1)
               - params.alpha * x1 / (1 + params.gamma * i), 0.0, 1e-3)
    x = np.array([x1, 0.0, x3, u])
    d = m.derivative(0.0, x, u, p, 0.0)
    assert abs(d[0]) < 1e-3 * params.Pd * 1e-6 and abs(d[1]) < 1e-9 and d[2] == 0.0
    X = m.run_ticks(x, np.full(1000, u), 0.0, p, np.zeros(1000))
    assert np.max(np.abs(X[:, 2] - x3)) < 1e-9
    assert m.acceleration(0.0, x, p) == pytest.approx(0.0, abs=1e-9)


def test_sign_conventions():
    p = PlantParams().pack()
    x0 = np.zeros(4)
    d = m.derivative(0.0, x0, 1e-3, p, 0.0)
    assert d[0] > 0  # positive current builds positive load pressure
    x = m.run_ticks(x0, np.full(50, 1e-3), 0.0, p, np.zeros(50))[-1]
    assert x[0] > 0 and x[1] > 0 and x[2] > 0  # ... which pushes the piston forward
    xn = m.run_ticks(x0, np.full(50, -1e-3), 0.0, p, np.zeros(50))[-1]
    np.testing.assert_allclose(xn[:3], -x[:3], rtol=1e-12, atol=0)  # symmetric valve and load
    # the spring pulls back: at rest at x3 > 0 with no pressure the acceleration is negative
    assert m.acceleration(0.0, np.array([0.0, 0.0, 0.1, 0.0]), p) < 0
    # positive d(t) moves the piston forward at rest
    pd = PlantParams(disturbance='constant', dist_amplitude=0.1).pack()
    assert m.derivative(0.0, x0, 0.0, pd, 0.0)[2] == pytest.approx(0.1)


def test_valve_law_defined_beyond_pd():
    params = PlantParams()
    p = params.pack()
    for x1 in (-3 * params.Pd, -params.Pd, params.Pd, 3 * params.Pd):
        for u in (-1.0, -1e-3, 0.0, 1e-3, 1.0):
            x = np.array([x1, 0.3, 0.1, u])
            assert np.all(np.isfinite(m.derivative(0.0, x, u, p, 0.0)))
            assert np.all(np.isfinite(m.plant_tick(x, u, 0.0, p, 0.0)))
    # a chamber above supply discharges back through the open valve (signed root) and the relief valves
    x = np.array([1.2 * params.Pd, 0.0, 0.0, 0.0])
    d = m.derivative(0.0, x, 1e-3, p, 0.0)
    expect = 4 * params.B / params.Vt * (-params.k * 1e-3 * math.sqrt(0.2 * params.Pd)
                                         - params.alpha * x[0] / (1 + params.gamma * 1e-3)
                                         - m.relief_flow(x[0], p))
    assert d[0] == pytest.approx(expect, rel=1e-12)
    off = PlantParams(relief_flow=0.0).pack()
    assert m.derivative(0.0, x, 1e-3, off, 0.0)[0] == pytest.approx(
        expect + 4 * params.B / params.Vt * m.relief_flow(x[0], p), rel=1e-12)


def test_relief_valve_characteristic():
    params = PlantParams()
    p = params.pack()
    pd, pc, q = params.Pd, params.relief_crack * params.Pd, params.relief_flow
    assert m.relief_flow(0.0, p) == 0.0 and m.relief_flow(pc, p) == 0.0 and m.relief_flow(-pc, p) == 0.0
    s = 0.5
    assert m.relief_flow(pc + s * (pd - pc), p) == pytest.approx(q * s ** 3, rel=1e-12)
    assert m.relief_flow(pd, p) == pytest.approx(q, rel=1e-12)
    assert m.relief_flow(-pd, p) == pytest.approx(-q, rel=1e-12)          # odd
    assert m.relief_flow(pc + 1.5 * (pd - pc), p) == pytest.approx(q * 2.5, rel=1e-12)  # 3 s - 2 beyond Pd
    h = 1e-4 * pd  # C1 at Pd: the slope 3 q / (Pd - Pc) on both sides
    left = (m.relief_flow(pd, p) - m.relief_flow(pd - h, p)) / h
    right = (m.relief_flow(pd + h, p) - m.relief_flow(pd, p)) / h
    assert left == pytest.approx(3 * q / (pd - pc), rel=1e-3) and right == pytest.approx(3 * q / (pd - pc))
    assert m.relief_flow(pd, PlantParams(relief_flow=0.0).pack()) == 0.0


@pytest.mark.parametrize('pattern', ['hold_open', 'bang_bang_random', 'hold_then_close'])
def test_saturated_valve_keeps_load_pressure_within_pd(pattern):
    """The valve at its rating held open, driven bang-bang at random (a chattering controller), or held for
    0.1 s and closed on the moving piston: finite everywhere and |x1| <= Pd at every tick (the relief valves
    take the flow the piston pushes; without them the closed valve stops the piston at 5 Pd and the
    contact term's velocity part pumps energy into the load)."""
    params = PlantParams(disturbance='constant', dist_amplitude=0.1)
    n, r = 5000, params.rated_current
    if pattern == 'hold_open':
        U = np.full(n, 10 * r)
    elif pattern == 'bang_bang_random':
        U = 10 * r * np.sign(np.random.default_rng(3).standard_normal(n))
    else:
        U = np.r_[np.full(100, r), np.zeros(n - 100)]
    X = m.run_ticks(params.initial_state(), U, 0.0, params.pack(), np.zeros(n))
    assert np.isfinite(X).all()
    assert np.abs(X[:, 0]).max() <= params.Pd
    assert np.abs(X[:, 3]).max() <= r  # the valve carries at most its rated current


def test_energy_conserved_without_losses():
    """No leakage, damping, contact, relief or input: E = mt x2^2/2 + beta x3^2/2 + Vt x1^2/(8 B) is
    constant; the drift is small and falls when the tolerance tightens (error control, 5th order)."""
    drift = {}
    for tol in (1e-7, 1e-9):
        params = PlantParams(alpha=0.0, b0=0.0, F_max=0.0, contact=False, relief_flow=0.0, tolerance=tol)
        p = params.pack()
        x0 = np.array([1e6, 0.5, 0.05, 0.0])
        X = m.run_ticks(x0, np.zeros(2000), 0.0, p, np.zeros(2000))
        beta = params.kl + params.dkl
        E = (0.5 * params.mt * X[:, 1] ** 2 + 0.5 * beta * X[:, 2] ** 2
             + params.Vt * X[:, 0] ** 2 / (8 * params.B))
        assert np.ptp(X[:, 2]) > 1e-3 and np.ptp(X[:, 0]) > 1e6  # it oscillates
        drift[tol] = np.max(np.abs(E / E[0] - 1))
    assert drift[1e-7] < 1e-4  # 4.7e-5 measured; 5.5e-7 at 1e-9
    assert drift[1e-9] < drift[1e-7] / 30


def test_plant_advance_is_the_tick_scheme_on_a_sub_interval():
    params = PlantParams(disturbance='sine', dist_amplitude=0.02, dist_freq=3.0, spool_tau=1e-3)
    p = params.pack()
    x = np.array([2e6, 0.05, 0.01, 1e-3])
    for u in (0.004, -0.03, 0.2):
        whole = m.plant_tick(x, u, 0.25, p, 0.0)
        assert np.array_equal(m.plant_advance(x, u, 0.25, params.dt, p, 0.0), whole)
        ref_whole = _ivp_tick(p, x, u, 0.25)
        assert abs(whole[2] - ref_whole[2]) < 1e-8 and abs(whole[0] - ref_whole[0]) < 1e-5 * params.Pd
        for a in (1e-5, 3.7e-4, 9.99e-4):
            mid = m.plant_advance(x, u, 0.25, a, p, 0.0)
            split = m.plant_advance(mid, u, 0.25 + a, params.dt - a, p, 0.0)
            ref = _ivp_tick(p, x, u, 0.25, duration=a)
            assert abs(mid[2] - ref[2]) < 1e-8 and abs(mid[0] - ref[0]) < 1e-5 * params.Pd
            assert abs(split[2] - ref_whole[2]) < 1e-8 and abs(split[0] - ref_whole[0]) < 1e-5 * params.Pd
            assert split[3] == pytest.approx(whole[3], rel=1e-12)  # exact spool response either way
    y = m.plant_advance(x, 0.3, 0.0, 0.0, PlantParams().pack(), 0.0)  # empty interval: valve current only
    assert np.array_equal(y[:3], x[:3]) and y[3] == PlantParams().rated_current


def test_work_per_tick_is_bounded():
    """At most max_substeps step attempts per tick, however hard the input; a tiny budget is spent and
    its shortfall reported as forced steps (bounded work, not silent; the result is then not accurate and,
    explicit steps far beyond their stability limit, may not even be finite)."""
    params = PlantParams()
    U = _telegraph(400, 10 * params.rated_current, 3, seed=9)
    _, att, rej, forced = m.run_ticks_stats(np.zeros(4), U, 0.0, params.pack(), np.zeros(U.size))
    assert att.max() <= params.max_substeps and forced.sum() == 0 and rej.sum() > 0
    tiny = params.replace(max_substeps=6).pack()
    _, att, _, forced = m.run_ticks_stats(np.zeros(4), U, 0.0, tiny, np.zeros(U.size))
    assert att.max() == 6 and forced.sum() > 0
    _, a, r, f, _ = m.plant_tick_stats(np.zeros(4), 0.0, 0.0, params.pack(), 0.0)
    assert (a, r, f) == (1, 0, 0)  # at rest: one step


def test_batch_equals_single_bit_for_bit():
    params = PlantParams(disturbance='random', dist_amplitude=0.05, dist_freq=0.0, rated_current=5e-3)
    p = params.pack()
    rng = np.random.default_rng(1)
    N = 64
    X = np.column_stack([rng.uniform(-1e7, 1e7, N), rng.uniform(-0.5, 0.5, N), rng.uniform(-0.3, 0.3, N),
                         np.zeros(N)])
    H = np.zeros(N)
    for k in range(20):
        U = rng.uniform(-8e-3, 8e-3, N)
        D = rng.uniform(-0.05, 0.05, N)
        H0 = H.copy()
        Y = m.plant_tick_batch(X, U, k * params.dt, p, D, H)
        for j in range(N):
            y, h = m.plant_tick_carry(X[j], U[j], k * params.dt, p, D[j], H0[j])
            assert np.array_equal(Y[j], y) and H[j] == h
        X = Y


def test_run_ticks_batch_equals_run_ticks():
    params = PlantParams(disturbance='random', dist_amplitude=0.05, dist_freq=0.0)
    p = params.pack()
    rng = np.random.default_rng(3)
    N, n = 8, 300
    X0 = np.column_stack([rng.uniform(-1e6, 1e6, N), np.zeros(N), rng.uniform(-0.1, 0.1, N), np.zeros(N)])
    U = rng.uniform(-3e-3, 3e-3, (N, n))
    D = rng.uniform(-0.05, 0.05, (N, n))
    Y = m.run_ticks_batch(X0, U, 0.5, p, D)
    for j in range(N):
        assert np.array_equal(Y[j], m.run_ticks(X0[j], U[j], 0.5, p, D[j]))
        assert np.array_equal(Y[j], m.run_ticks_stats(X0[j], U[j], 0.5, p, D[j])[0])


def test_rated_current_and_spool_lag():
    params = PlantParams(rated_current=2e-3, spool_tau=5e-3)
    p = params.pack()
    assert m.limit_current(1.0, p) == 2e-3 and m.limit_current(-1.0, p) == -2e-3
    assert m.limit_current(1e-3, p) == 1e-3
    assert m.limit_current(1.0, PlantParams(rated_current=0.0).pack()) == 1.0  # 0 = no saturation
    assert m.limit_current(1.0, PlantParams().pack()) == 0.05  # the default valve: rated at 50 mA
    X = m.run_ticks(np.zeros(4), np.full(20, 1.0), 0.0, p, np.zeros(20))
    t = np.arange(21) * params.dt
    np.testing.assert_allclose(X[:, 3], 2e-3 * (1 - np.exp(-t / 5e-3)), rtol=1e-12, atol=1e-18)
    # without spool dynamics the applied current is the saturated command right away
    Y = m.plant_tick(np.zeros(4), 1.0, 0.0, PlantParams(rated_current=2e-3).pack(), 0.0)
    assert Y[3] == 2e-3


def test_disturbance_profiles():
    def d(t, **kw):
        return m.disturbance(t, PlantParams(**kw).pack(), 0.7)
    assert d(1.0) == 0.0
    assert d(0.0, disturbance='constant', dist_amplitude=0.1) == 0.1
    assert d(0.4, disturbance='step', dist_amplitude=0.1, dist_t0=0.5) == 0.0
    assert d(0.5, disturbance='step', dist_amplitude=0.1, dist_t0=0.5) == 0.1
    assert d(0.625, disturbance='sine', dist_amplitude=0.1, dist_freq=2.0, dist_t0=0.5) == pytest.approx(0.1)
    assert d(1.0, disturbance='random', dist_amplitude=0.1) == 0.7  # the held sample
    with pytest.raises(ValueError):
        PlantParams(disturbance='bogus').pack()
    with pytest.raises(ValueError):
        PlantParams(relief_crack=1.0).pack()


def test_drift_and_stiffness_change():
    params = PlantParams(temperature='ramp', temp_delta=40.0, temp_t0=1.0, temp_tau=2.0,
                         dkl_step=5000.0, dkl_step_time=3.0, F_max=0.0, contact=False)
    p = params.pack()
    x = np.zeros(4)
    assert m.bulk_modulus(0.5, p) == params.B
    assert m.bulk_modulus(2.0, p) == pytest.approx(params.B * (1 - 0.005 * 20))
    assert m.bulk_modulus(9.0, p) == pytest.approx(params.B * (1 - 0.005 * 40))
    assert m.damping(9.0, x, p) == pytest.approx(params.b0 * (1 - 0.01 * 40))
    assert m.load_stiffness(2.9, x, p) == params.kl + params.dkl
    assert m.load_stiffness(3.0, x, p) == params.kl + params.dkl + 5000.0


def test_contact_load_and_bounded_terms():
    params = PlantParams()
    p = params.pack()
    x = np.array([1e7, 0.2, 0.1, 0.0])
    th, vc = params.theta, params.contact_vsat
    assert m.load_stiffness(0.0, x, p) == pytest.approx(
        params.kl + params.dkl + th[0] * 0.1 ** 2 + th[1] * vc ** 2 * math.tanh(0.2 ** 2 / vc ** 2)
        + th[2] * 1e14)
    # the velocity term is theta2 xi2^2 to 3e-5 at 0.2 m/s and bounded by theta2 vc^2 at any speed
    assert th[1] * vc ** 2 * math.tanh(0.04 / vc ** 2) == pytest.approx(th[1] * 0.04, rel=3e-5)
    fast = m.load_stiffness(0.0, np.array([0.0, 1e3, 0.0, 0.0]), p)
    assert fast == pytest.approx(params.kl + params.dkl + th[1] * vc ** 2)
    literal = m.load_stiffness(0.0, x, PlantParams(contact_vsat=0.0).pack())
    assert literal == pytest.approx(params.kl + params.dkl + th[0] * 0.01 + th[1] * 0.04 + th[2] * 1e14)
    for v in np.linspace(-5, 5, 101):
        assert abs(m.damping(0.0, np.array([0.0, v, 0.0, 0.0]), p) - params.b0) <= params.F_max
    off = PlantParams(contact=False).pack()
    assert m.load_stiffness(0.0, x, off) == params.kl + params.dkl


def test_pack_indices_and_pd():
    params = PlantParams(B=1.0, Vt=2.0, S=3.0, mt=4.0, max_substeps=5, spool_tau=0.25, noise_pressure=7.0,
                         relief_crack=0.5, relief_flow=0.02, tolerance=3e-9, rated_current=0.04)
    p = params.pack()
    assert p.dtype == np.float64 and p.shape == (m.N_PARAMS,)
    assert (p[m.P_B], p[m.P_VT], p[m.P_S], p[m.P_MT]) == (1.0, 2.0, 3.0, 4.0)
    assert p[m.P_MAXSUB] == 5 and p[m.P_TAU_V] == 0.25 and p[m.P_NOISE_P] == 7.0
    assert p[m.P_RELIEF_PC] == 0.5 * params.Pd and p[m.P_RELIEF_Q] == 0.02 and p[m.P_TOL] == 3e-9
    assert p[m.P_IRATED] == 0.04
    assert PlantParams().Pd == 300e5 - 1e5 == PlantParams().pack()[m.P_PD]


def test_streams_seeded_prefix_consistent_and_measure():
    params = PlantParams(disturbance='random', dist_amplitude=0.1, dist_freq=100.0,
                         noise_position=1e-4, noise_velocity=1e-3, noise_pressure=1e4)
    a = draw_streams(params, 9000, seed=5)
    assert np.array_equal(a.d_rand, draw_streams(params, 9000, seed=5).d_rand)
    assert not np.array_equal(a.d_rand, draw_streams(params, 9000, seed=6).d_rand)
    b = draw_streams(params, 3000, seed=5, start=4000)
    assert np.array_equal(a.d_rand[4000:7000], b.d_rand) and np.array_equal(a.noise[4000:7001], b.noise)
    cur = StreamCursor(params, 5)
    assert all(cur.d_rand(k) == a.d_rand[k] for k in range(0, 9000, 13))
    assert np.max(np.abs(a.d_rand)) <= 0.1
    assert np.all(a.d_rand[:10] == a.d_rand[0])  # held for 10 ticks at 100 Hz
    # the noise-free parts of the scenario are unaffected by the noise stream
    assert np.array_equal(draw_streams(params.replace(noise_position=0.0, noise_velocity=0.0,
                                                      noise_pressure=0.0), 9000, 5).d_rand, a.d_rand)
    p = params.pack()
    x = np.array([2e6, 0.1, 0.05, 0.0])
    meas = np.array([m.measure(x, row, p) for row in a.noise])
    np.testing.assert_allclose(meas.mean(axis=0), [0.05, 0.1, 2e6], rtol=2e-3, atol=1e-5)
    np.testing.assert_allclose(meas.std(axis=0), [1e-4, 1e-3, 1e4], rtol=0.05)
    assert m.measure(x, a.noise[0], PlantParams().pack()) == (0.05, 0.1, 2e6)


def test_simulate_open_loop_callable_and_array_agree():
    t, X = simulate_open_loop(lambda tt: 1e-3 * math.sin(10 * tt), 0.3)
    U = 1e-3 * np.sin(10 * t[:-1])
    t2, X2 = simulate_open_loop(U, 0.3)
    assert np.array_equal(X, X2) and X.shape == (301, 4)


def test_ktanh_is_tanh_to_a_few_ulp():
    """The kernels' call-free tanh (``ktanh``: Pade below 0.5, doubling above, 1 from 19.1) against libm's,
    densely over both branches and the switch points, odd, and exactly 1 where tanh rounds to 1."""
    x = np.concatenate([np.linspace(0.0, 25.0, 200_001), np.geomspace(1e-12, 25.0, 20_001),
                        np.nextafter(0.5, [0.0, 1.0]), [0.5, 19.1, np.nextafter(19.1, 0.0), 1e300, np.inf]])
    got = np.array([m.ktanh(v) for v in x])
    want = np.tanh(x)
    ulp = np.abs(got - want) / np.spacing(np.maximum(np.abs(want), np.finfo(float).tiny))
    assert ulp.max() <= 6.0, (ulp.max(), x[np.argmax(ulp)])
    assert np.array_equal(np.array([m.ktanh(-v) for v in x]), -got)
    assert m.ktanh(20.0) == 1.0 and m.ktanh(-np.inf) == -1.0 and math.isnan(m.ktanh(math.nan))

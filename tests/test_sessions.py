"""The pure session objects of the plant and the controller (no rclpy, no DDS).

ControllerSession: republish cache, bad-input hold, NaN rollback, bumpless swap and gain change, a reset
that leaves nothing pending, the block-evaluated reference bit for bit equal to ``evaluate_one``.
PlantSession: lockstep ticks bit for bit equal to ``run_ticks``, the ``command_delay_ticks`` queue equal
to the closed-loop simulator's transport delay, the realtime on time / late / missing accounting
(``on_time + late + missing == ticks`` under random arrivals), the watchdog, split-tick integration.
"""
from __future__ import annotations

import math
import random

import numpy as np
import pytest

from ehss_controller import laws
from ehss_controller.closed_loop import paper_step_plant, simulate_batch
from ehss_controller.reference import PROFILES, ReferenceSpec, evaluate_one
from ehss_controller.session import (
    ANSWERED,
    HELD_INPUT,
    HELD_OUTPUT,
    REPEATED,
    ControllerSession,
    ReferenceCursor,
)
from ehss_plant import model as m
from ehss_plant.model import PlantParams
from ehss_plant.scenario import draw_streams
from ehss_plant.session import (
    ANSWER,
    BAD_ANSWER,
    DUPLICATE,
    FUTURE,
    LATE,
    MAX_COMMAND_AGE,
    ON_TIME,
    STALE,
    PlantSession,
)

DT = 1e-3


def _closed_loop(plant: PlantSession, ctl: ControllerSession, n: int) -> list[float]:
    """Lockstep loop of the two sessions (what the composed rig does each step); returns the commands."""
    us = []
    for _ in range(n):
        smp = plant.sample()
        u = ctl.step(smp[0], smp[1], smp[2], smp[3], smp[4])
        plant.ls_published(0)
        assert plant.ls_command(smp[0], u) == ANSWER
        us.append(u)
    return us


# ---------------------------------------------------------------- controller
def test_republished_state_is_answered_again_without_advancing_the_law():
    a, b = ControllerSession(), ControllerSession()
    for k in range(50):
        ua = a.step(k, k * DT, 0.001 * k, 0.01, 1e5)
        ub = b.step(k, k * DT, 0.001 * k, 0.01, 1e5)
        if k == 20:
            assert b.step(k, k * DT, 0.001 * k, 0.01, 1e5) == ub and b.status == REPEATED
        assert ua == ub
    assert b.repeated == 1 and b.answered == a.answered == 50
    assert np.array_equal(a.cstate['backstepping'], b.cstate['backstepping'])


def test_bad_input_holds_and_nan_output_rolls_back():
    s = ControllerSession('pid')
    u1 = s.step(0, 0.0, 0.0, 0.0, 0.0)
    u2 = s.step(1, DT, 0.01, 0.0, 0.0)
    cs = s.cstate['pid'].copy()
    assert s.step(2, 2 * DT, math.nan, 0.0, 0.0) == u2 and s.status == HELD_INPUT
    assert np.array_equal(s.cstate['pid'], cs)
    # an overflowing measurement makes the law's output/state non-finite: rolled back, u held
    s2 = ControllerSession('backstepping')
    s2.step(0, 0.0, 0.0, 0.0, 0.0)
    u_ok = s2.step(1, DT, 0.01, 0.0, 1e5)
    before = s2.cstate['backstepping'].copy()
    u = s2.step(2, 2 * DT, 1e300, 1e300, 1e300)
    assert s2.status == HELD_OUTPUT and u == u_ok and np.array_equal(s2.cstate['backstepping'], before)
    assert s.held == 1 and s2.held == 1 and u1 != u2


def test_swap_and_gain_change_are_bumpless_mid_run():
    s = ControllerSession('backstepping')
    for k in range(300):
        u = s.step(k, k * DT, 0.15 + 1e-4 * k, 0.01, 2e5)
    s.set_law('smc')
    assert s.pending_law == 'smc' and s.law == 'backstepping'
    k = 300
    u_sw = s.step(k, k * DT, 0.15 + 1e-4 * k, 0.01, 2e5)
    assert s.law == 'smc' and s.swapped_from == 'backstepping' and s.status == ANSWERED
    cold = ControllerSession('smc')
    cold.step(0, 0.0, 0.15 + 1e-4 * k, 0.01, 2e5)
    assert abs(u_sw - u) < 1e-3 * abs(cold.u - u) + 1e-6     # a cold start would jump
    s.set_gain('smc', 'lambda', 40.0)
    u_g = s.step(k + 1, (k + 1) * DT, 0.15 + 1e-4 * (k + 1), 0.01, 2e5)
    assert abs(u_g - u_sw) < 1e-5
    with pytest.raises(ValueError):
        s.set_gain('smc', 'lambda', -1.0)
    with pytest.raises(ValueError):
        s.set_law('lqr')


def test_reset_leaves_nothing_pending():
    """After set_law / set_gain and reset, the next episode is exactly a fresh session's: no priming."""
    gains = {'pid': laws.gain_vector('pid', {'Kp': 0.05})}
    used = ControllerSession('backstepping')
    for k in range(200):
        used.step(k, k * DT, 0.001 * k, 0.01, 1e5)
    used.set_law('pid')
    used.set_gain('pid', 'Kp', 0.05)
    used.reset()
    fresh = ControllerSession('pid', gains)
    for k in range(200):
        a = used.step(k, k * DT, 0.002 * k, 0.0, 0.0)
        b = fresh.step(k, k * DT, 0.002 * k, 0.0, 0.0)
        assert a == b, k
    assert used.law == 'pid' and used.pending_law is None
    # before the first step after a reset a swap is clean too (no offset toward the old output)
    used.reset()
    used.set_law('smc')
    cold = ControllerSession('smc')
    assert used.step(0, 0.0, 0.1, 0.0, 0.0) == cold.step(0, 0.0, 0.1, 0.0, 0.0)


def test_dt_estimate_and_time_jumps():
    s = ControllerSession('pid', dt=DT)
    ref = ControllerSession('pid', dt=DT)
    s.step(0, 0.0, 0.01, 0.0, 0.0)
    ref.step(0, 0.0, 0.01, 0.0, 0.0)
    s.step(1, 0.004, 0.01, 0.0, 0.0)       # plant time advanced 4 ms: the integrator sees dt = 4 ms
    ref.dt_fallback = 0.004
    ref._last_time = None
    ref.step(1, 0.004, 0.01, 0.0, 0.0)
    assert s.u == ref.u and s.time_jumps == 0
    s.step(2, 0.001, 0.01, 0.0, 0.0)       # plant time went back (restart under the controller)
    assert s.time_jumps == 1


def test_plant_time_going_back_restarts_the_law_fresh():
    """A plant reset (or restart) under a running controller: from the first state with an earlier time
    on, the answers are a fresh session's, whatever the adaptive law learned from the old run."""
    used = ControllerSession('backstepping')
    for k in range(300):                          # the old run: the adaptive estimates move
        used.step(k, k * DT, 0.0005 * k, 0.05, 2e5)
    fresh = ControllerSession('backstepping')
    for k in range(300):                          # the plant restarted at t = 0, step 0
        a = used.step(k, k * DT, 0.2 - 0.0005 * k, -0.01, -1e5)
        b = fresh.step(k, k * DT, 0.2 - 0.0005 * k, -0.01, -1e5)
        assert a == b, k
    assert used.restarts == 1 and used.time_jumps == 1 and fresh.restarts == 0


@pytest.mark.parametrize('profile', [p for p in PROFILES if p != 'csv'])
def test_reference_cursor_equals_evaluate_one_bit_for_bit(profile):
    spec = ReferenceSpec.parse(profile)
    cur = ReferenceCursor(spec, DT)
    for k in list(range(0, 5000, 7)) + [4095, 4096, 8191, 12000]:
        assert cur.at(k, k * DT) == evaluate_one(spec, k * DT), (profile, k)
    assert cur.at(3, 0.0123) == evaluate_one(spec, 0.0123)   # a time off the grid: evaluated alone


def test_csv_reference_cursor(tmp_path):
    f = tmp_path / 'r.csv'
    f.write_text('0,0\n1,0.1\n2,0.15\n3,0.1\n')
    spec = ReferenceSpec.parse(f'csv:{f}')
    cur = ReferenceCursor(spec, DT)
    for k in range(0, 3500, 13):
        assert cur.at(k, k * DT) == evaluate_one(spec, k * DT)


# ---------------------------------------------------------------- plant
SCEN = dict(disturbance='random', dist_amplitude=0.01, dist_freq=100.0, noise_position=1e-4,
            noise_velocity=1e-3, noise_pressure=1e4, seed=7)


def test_lockstep_ticks_equal_run_ticks_and_stale_commands_change_nothing():
    params = PlantParams(**SCEN)
    s = PlantSession(params, mode='lockstep')
    rng = random.Random(1)
    U = []
    for _ in range(300):
        s.ls_published(0)
        assert s.ls_command(s.k + 1, 0.5) == STALE and s.ls_command(s.k - 1, 0.5) == STALE
        u = rng.uniform(-0.01, 0.01)
        U.append(u)
        assert s.ls_command(s.k, u) == ANSWER
    X = m.run_ticks(params.initial_state(), np.array(U), 0.0, params.pack(),
                    draw_streams(params, 300, 7).d_rand)
    assert np.array_equal(s.x, X[300]) and s.k == 300 and s.c['stale_commands'] == 600
    assert s.c['refused_commands'] == 600
    s.ls_published(0)
    assert s.ls_command(s.k, math.nan) == BAD_ANSWER and s.k == 301 and s.u_applied == U[-1]
    smp = s.sample()
    assert smp[0] == 301 and smp[1] == 301 * params.dt and smp[8] == s.x[2]


@pytest.mark.parametrize('delay', [1, 2])
def test_command_delay_queue_equals_the_closed_loop_simulator(delay):
    plant = paper_step_plant()
    ref = simulate_batch('backstepping', None, plant=plant, duration=0.6, command_delay_ticks=delay)
    ps = PlantSession(plant, mode='lockstep', delay_ticks=delay)
    cs = ControllerSession('backstepping')
    us = _closed_loop(ps, cs, 600)
    assert np.array_equal(np.array(us), ref.u[0, :600])
    assert ps.sample()[8] == ref.position[0, 600]
    ps0 = PlantSession(plant, mode='lockstep')
    assert not np.array_equal(np.array(_closed_loop(ps0, ControllerSession('backstepping'), 600)), us)


def test_realtime_accounting_is_consistent_under_random_arrivals():
    s = PlantSession(PlantParams(), mode='realtime', watchdog_timeout=0.0, max_command_age=MAX_COMMAND_AGE)
    rng = random.Random(3)
    period = s.dt_ns
    deadline = 10 * period
    late_pool: list[int] = []
    for _ in range(3000):
        s.rt_published()
        k = s.k
        r = rng.random()
        if r < 0.8:
            s.rt_command(k, 0.001, deadline - period // 2)
            if rng.random() < 0.05:
                s.rt_command(k, 0.001, deadline - period // 3)      # duplicate
        elif r < 0.9:
            late_pool.append(k)                                      # arrives in a later tick
        if late_pool and rng.random() < 0.5:
            s.rt_command(late_pool.pop(0), 0.002, deadline - period // 4)
        if rng.random() < 0.02:
            s.rt_command(k + 5, 0.001, deadline - 1)                 # future
            s.rt_command(max(0, k - 5000), 0.001, deadline - 1)      # far too old: stale
        deadline += period
        s.rt_tick(deadline, deadline)
        assert s.consistent(), s.c
    c = s.c
    assert c['ticks'] == 3000 and c['late_commands'] > 100 and c['missing_commands'] > 0
    assert c['duplicate_commands'] > 0 and c['future_commands'] > 0 and c['stale_commands'] > 0
    assert c['on_time_commands'] + c['late_commands'] + c['missing_commands'] == c['ticks']


def _rt_tick(s: PlantSession, t: int) -> int:
    t += s.dt_ns
    s.rt_tick(t, t)
    assert s.consistent(), s.c
    s.rt_published()
    return t


def test_realtime_applies_on_time_and_one_tick_late_answers_and_refuses_other_steps():
    """max_command_age = 1 (the default): on time, duplicate and 1-tick-late answers are applied; a
    2-tick-late answer, an already answered step, step 2^64-1 and a step of another episode are refused:
    counted by kind and in refused_commands, not applied (the held command and the state are what they
    would be without them), the tick stays missing, and accounting holds at every tick."""
    s = PlantSession(PlantParams(), mode='realtime', watchdog_timeout=0.0)
    assert s.max_command_age == 1
    twin = PlantSession(PlantParams(), mode='realtime', watchdog_timeout=0.0)   # never sees refused ones
    t = 0
    s.rt_published()
    twin.rt_published()
    for k in range(3):
        assert s.rt_command(k, 0.002, t) == (ON_TIME, True) and twin.rt_command(k, 0.002, t)[0] == ON_TIME
        assert s.rt_command(k, 0.002, t) == (DUPLICATE, True)                   # same value: applied, no-op
        t = _rt_tick(s, t)
        _rt_tick(twin, t - s.dt_ns)
    refused = [(2**64 - 1, 0.9, FUTURE), (s.k + 1, 0.9, FUTURE), (1, 0.9, STALE), (s.k - 1, 0.9, STALE)]
    for step, u, kind in refused:                    # future, future, answered long ago, answered
        assert s.rt_command(step, u, t) == (kind, True)
    assert s.u_good == 0.002 and s.c['refused_commands'] == 4
    assert s.c['future_commands'] == 2 and s.c['stale_commands'] == 2
    t = _rt_tick(s, t)                               # no answer: missing
    _rt_tick(twin, t - s.dt_ns)
    assert s.u_applied == 0.002 and np.array_equal(s.x, twin.x) and s.c['missing_commands'] == 1
    k_missing = s.k - 1
    assert s.rt_command(k_missing, 0.003, t) == (LATE, True) and s.u_good == 0.003   # 1 tick late
    twin.rt_command(k_missing, 0.003, t)
    assert s.c['missing_commands'] == 0 and s.c['late_commands'] == 1
    t = _rt_tick(s, t)
    t = _rt_tick(s, t)                               # two unanswered ticks
    assert s.rt_command(s.k - 2, 0.9, t) == (STALE, True)      # 2 ticks late: too old
    assert s.rt_command(s.k - 1, 0.004, t) == (LATE, True)     # 1 tick late: applied
    assert s.u_good == 0.004 and s.c['missing_commands'] == 1 and s.c['refused_commands'] == 5
    # a bad command for a refused step counts as both
    assert s.rt_command(2**64 - 1, math.nan, t) == (FUTURE, False)
    assert s.c['bad_commands'] == 1 and s.c['refused_commands'] == 6 and s.u_good == 0.004
    for _ in range(5):
        t = _rt_tick(s, t)
    assert s.c['missing_commands'] == 6 and s.c['ticks'] == 11   # a future step froze nothing
    # max_command_age = 0: on-time answers only
    s.max_command_age = 0
    assert s.rt_command(s.k - 1, 0.005, t) == (STALE, True) and s.u_good == 0.004
    s.max_command_age = 5
    assert s.rt_command(s.k - 5, 0.005, t) == (LATE, True) and s.u_good == 0.005


def test_realtime_backlog_of_stale_answers_does_not_reopen_the_watchdog():
    """A controller stopped for 0.2 s answers its backlog on resume: every answer is 20-200 ticks old,
    refused, and the valve stays closed (u = 0) until an answer to the present state arrives."""
    s = PlantSession(PlantParams(), mode='realtime', watchdog_timeout=0.01)
    t = 0
    s.rt_published()
    for _ in range(5):
        s.rt_command(s.k, 0.002, t)
        t = _rt_tick(s, t)
    assert not s.watchdog_closed
    stopped_at = s.k
    for _ in range(200):
        t = _rt_tick(s, t)
    assert s.watchdog_closed and s.c['watchdog_trips'] == 1
    for step in range(stopped_at, stopped_at + 180):        # the backlog, oldest first
        assert s.rt_command(step, 0.008, t)[0] == STALE
    assert s.watchdog_closed and s.last_good_ns == 4 * s.dt_ns and s.c['refused_commands'] == 180
    t = _rt_tick(s, t)
    assert s.watchdog_closed and s.u_applied == 0.0
    assert s.rt_command(s.k, 0.001, t) == (ON_TIME, True) and not s.watchdog_closed
    t = _rt_tick(s, t)
    assert s.u_applied == 0.001 and s.c['missing_commands'] == 201


def test_realtime_watchdog_closes_and_reopens():
    s = PlantSession(PlantParams(), mode='realtime', watchdog_timeout=0.01)
    assert s.watchdog_closed
    t = 0
    for _ in range(5):
        s.rt_published()
        s.rt_command(s.k, 0.002, t)
        t += s.dt_ns
        s.rt_tick(t, t)
    assert not s.watchdog_closed and s.u_applied == 0.002
    for _ in range(15):
        s.rt_published()
        t += s.dt_ns
        s.rt_tick(t, t)
    assert s.watchdog_closed and s.u_applied == 0.0 and s.c['watchdog_trips'] == 1
    s.rt_published()
    s.rt_command(s.k, 0.003, t)
    assert not s.watchdog_closed


def test_split_tick_integration():
    params = PlantParams(**SCEN)
    p = params.pack()
    x = np.array([1e6, 0.01, 0.05, 0.0])
    # the whole tick in one piece is plant_tick bit for bit
    assert np.array_equal(m.plant_advance(x, 0.004, 0.3, params.dt, p, 0.002),
                          m.plant_tick(x, 0.004, 0.3, p, 0.002))
    # arrival timing: a command at 40 % of the tick = the old command for 0.4 dt, then the new one
    s = PlantSession(params, mode='realtime', timing='arrival', watchdog_timeout=0.0)
    s.x = x.copy()
    t0 = 50 * s.dt_ns
    s._u_tick_end = 0.001
    s.rt_published()
    s.rt_command(0, 0.004, t0 + int(0.4 * s.dt_ns))
    s.rt_tick(t0 + s.dt_ns, t0 + s.dt_ns)
    d = s.streams.d_rand(0)
    y, h = m.plant_advance_carry(x, 0.001, 0.0, 0.4 * params.dt, p, d, 0.0)   # the step carries on
    y, _ = m.plant_advance_carry(y, 0.004, 0.4 * params.dt, 0.6 * params.dt, p, d, h)
    assert np.array_equal(s.x, y)
    whole = m.plant_tick(x, 0.004, 0.0, p, d)
    assert not np.array_equal(s.x, whole)
    # tick timing: the same command is applied over the whole tick
    s2 = PlantSession(params, mode='realtime', timing='tick', watchdog_timeout=0.0)
    s2.x = x.copy()
    s2.rt_published()
    s2.rt_command(0, 0.004, t0 + int(0.4 * s2.dt_ns))
    s2.rt_tick(t0 + s2.dt_ns, t0 + s2.dt_ns)
    assert np.array_equal(s2.x, whole)

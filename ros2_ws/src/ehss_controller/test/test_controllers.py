"""Control laws and the closed-loop simulator on the pure model (no ROS).

Tracking figures asserted here are the ones documented in docs/controllers.md (measured on the
paper_step_plant: Table 1 + contact load + d = 0.1 m/s, 1 kHz ZOH, 20 s), with ~1.5x margins.
"""
from __future__ import annotations

import numpy as np
import pytest

from ehss_controller import laws
from ehss_controller.closed_loop import paper_step_plant, simulate, simulate_batch
from ehss_controller.laws.common import C_LAW, PAPER_BACKSTEPPING, PAPER_REREAD
from ehss_controller.reference import PAPER_REFERENCES

# documented bound on max |e1| over t in [5, 20] s [m] (docs/controllers.md, "Tracking on the pure model")
MAX_ERR_5_20 = {
    ('backstepping', 'step_0.2'): 0.0005, ('backstepping', 'step_0.3'): 0.0005,
    ('backstepping', 'sine'): 0.0012, ('backstepping', 'multisine'): 0.0035,
    ('smc', 'step_0.2'): 0.005, ('smc', 'step_0.3'): 0.02,
    ('smc', 'sine'): 0.0065, ('smc', 'multisine'): 0.009,
    ('pid', 'step_0.2'): 0.0005, ('pid', 'step_0.3'): 0.0005,
    ('pid', 'sine'): 0.011, ('pid', 'multisine'): 0.07,
}


@pytest.mark.parametrize('law,ref', sorted(MAX_ERR_5_20))
def test_closed_loop_tracks_paper_references(law, ref):
    tr = simulate(law, None, plant=paper_step_plant(), reference=PAPER_REFERENCES[ref], duration=20.0)
    assert not tr.diverged[0]
    for a in (tr.position, tr.velocity, tr.pressure, tr.u):
        assert np.all(np.isfinite(a))
    assert np.max(np.abs(tr.u)) <= laws.DEFAULT_CURRENT_LIMIT
    assert np.max(np.abs(tr.position)) < 0.5
    k5 = int(round(5.0 / tr.dt))
    err = np.max(np.abs(tr.e1[0, k5:]))
    assert err < MAX_ERR_5_20[(law, ref)], (law, ref, err)
    # the loop does something: error at t = 0 is the full step / zero for the sines
    assert abs(tr.e1[0, 0]) == pytest.approx(abs(tr.r[0]))


def test_current_limit_applied_once_and_reported():
    from ehss_plant.model import PlantParams, limit_current

    nominal = laws.nominal_vector(current_limit=1e-4)
    meas = np.array([0.0, 0.0, 0.0])
    ref = np.array([0.2, 0.0, 0.0, 0.0])
    for lid in laws.LAW_NAMES:
        cs = laws.init_cstate()
        u, u_unl = laws.control_step(lid, meas, ref, laws.gain_vector(lid), cs, nominal, 1e-3)
        assert abs(u_unl) > 1e-4 and u == pytest.approx(np.sign(u_unl) * 1e-4), laws.law_name(lid)
    # one clip for plant valve and controller output (ehss_plant.model.clip_abs)
    p = PlantParams(rated_current=1e-4).pack()
    for v in (-1.0, -5e-5, 0.0, 3e-5, 2.0):
        assert laws.limit_current(v, nominal) == limit_current(v, p)
    nominal[10] = 0.0  # limit off
    u, u_unl = laws.control_step(laws.PID, meas, ref, laws.gain_vector('pid'), laws.init_cstate(), nominal,
                                 1e-3)
    assert u == u_unl


@pytest.mark.parametrize('src,dst', [('backstepping', 'smc'), ('backstepping', 'pid'),
                                     ('smc', 'backstepping'), ('pid', 'smc'), ('smc', 'pid'),
                                     ('backstepping_paper', 'backstepping'),
                                     ('backstepping', 'backstepping_paper')])
def test_bumpless_init_matches_present_output(src, dst):
    nominal = laws.nominal_vector()
    meas = np.array([0.17, 0.05, 2.5e6])
    ref = np.array([0.2, 0.0, 0.0, 0.0])
    src_id, dst_id = laws.LAW_IDS[src], laws.LAW_IDS[dst]
    u_now, _ = laws.control_step(src_id, meas, ref, laws.gain_vector(src), laws.init_cstate(), nominal, 1e-3)
    cold, _ = laws.control_step(dst_id, meas, ref, laws.gain_vector(dst), laws.init_cstate(), nominal, 1e-3)
    cs = laws.init_cstate()
    laws.bumpless_init(laws.LAW_IDS[dst], meas, ref, laws.gain_vector(dst), cs, nominal, u_now, 0.05)
    u_first, _ = laws.control_step(laws.LAW_IDS[dst], meas, ref, laws.gain_vector(dst), cs, nominal, 1e-3)
    assert abs(cold - u_now) > 1e-5
    assert u_first == pytest.approx(u_now, abs=1e-12 + 1e-9 * abs(u_now))


def test_bumpless_offset_decays_with_tau():
    nominal = laws.nominal_vector()
    meas = np.array([0.2, 0.0, 2.0e6])
    ref = np.array([0.2, 0.0, 0.0, 0.0])
    cs = laws.init_cstate()
    off = laws.bumpless_init(laws.SMC, meas, ref, laws.gain_vector('smc'), cs, nominal, 0.003, 0.05)
    assert off != 0.0
    for _ in range(50):  # 50 ms = one tau
        laws.control_step(laws.SMC, meas, ref, laws.gain_vector('smc'), cs, nominal, 1e-3)
    assert cs[5] == pytest.approx(off * np.exp(-1.0), rel=1e-9)


def test_pid_anti_windup_limits_overshoot():
    """A large step saturates the valve; back-calculation keeps the integrator (and overshoot) small."""
    base = {'Kp': 0.03, 'Ki': 0.3}
    runs = {}
    for name, tt in (('aw', 0.05), ('none', 0.0)):
        tr = simulate('pid', dict(base, Tt=tt), plant=paper_step_plant(), reference='step:0.3', duration=5.0,
                      current_limit=0.0015)
        runs[name] = (tr.position[0].max() - 0.3, np.abs(tr.estimates[0, :, 0]).max(), tr.saturated.mean())
    assert runs['aw'][2] > 0.02 and runs['none'][2] > 0.02      # both saturate for a while
    assert runs['aw'][1] < 0.5 * runs['none'][1]                 # integrator wound up less
    assert runs['aw'][0] < runs['none'][0]                       # and less overshoot


def test_backstepping_sign_as_printed_pushes_one_way():
    """(3.10) as printed has no sign(h): v < 0 whatever the error sign (the paper's law)."""
    nominal = laws.nominal_vector()
    g = laws.gain_vector('backstepping_paper', dict(PAPER_REREAD, sign_mode=0, k_sigma=0.0))  # robust term
    g1 = laws.gain_vector('backstepping_paper', dict(PAPER_REREAD, sign_mode=1, k_sigma=0.0))
    lid = laws.BACKSTEPPING_PAPER
    for r in (-0.2, 0.2):
        ref = np.array([r, 0.0, 0.0, 0.0])
        u0, _ = laws.control_step(lid, np.zeros(3), ref, g, laws.init_cstate(), nominal, 1e-3)
        u1, _ = laws.control_step(lid, np.zeros(3), ref, g1, laws.init_cstate(), nominal, 1e-3)
        assert u0 < 0
        assert np.sign(u1) == np.sign(r)


def test_paper_backstepping_is_bang_bang_at_1khz_and_smooth_at_20khz():
    """The discrete-time finding (docs/paper-notes.md): lambda = 13.5585 needs a fast control rate."""
    gains = dict(PAPER_BACKSTEPPING, adapt_mode=2, sign_mode=2, epsilon=0.05)
    res = {}
    for rate in (1000, 20000):
        tr = simulate('backstepping_paper', gains, plant=paper_step_plant(), duration=3.0,
                      control_rate_hz=rate)
        k = int(round(1.5 / tr.dt))
        u = tr.u[0, k::tr.ratio]
        res[rate] = (tr.saturated[0, k:].mean(), np.abs(np.diff(u)).sum() / 1.5, abs(tr.e1[0, -1]))
    assert res[1000][0] > 0.9            # valve at its current limits almost always
    assert res[20000][0] < 0.01
    assert res[1000][1] > 100 * res[20000][1] + 1.0
    assert res[20000][2] < 0.01          # smooth, and steady error ~ d / (1.5 + lambda) = 6.6 mm


def test_si_regressor_adaptation_explodes_normalised_stays_bounded():
    """gamma1 = 1e-10 with phi in SI units (xi3^2 ~ 1e13 Pa^2) is anything but small."""
    si = simulate('backstepping_paper', dict(PAPER_BACKSTEPPING, sign_mode=2, epsilon=0.05),
                  plant=paper_step_plant(), duration=3.0, control_rate_hz=1000)
    th3 = si.estimates[0, :, 2]
    with np.errstate(over='ignore', invalid='ignore'):
        bad = ~np.isfinite(th3) | (np.abs(th3) * 1e13 > 1e9)  # theta3_hat * xi3^2 beyond 1e9 N/m
    assert bad.any()
    norm = simulate('backstepping_paper', PAPER_REREAD, plant=paper_step_plant(), duration=3.0)
    assert np.all(np.isfinite(norm.estimates)) and np.abs(norm.estimates[0, :, :6]).max() < 1e3


def test_batch_equals_single_episodes_bit_for_bit():
    rows = np.stack([laws.gain_vector('smc', {'lambda': lam}) for lam in (30.0, 45.0, 60.0)])
    plant = paper_step_plant(noise_position=1e-5, disturbance='random', dist_amplitude=0.05, dist_freq=50.0)
    batch = simulate_batch('smc', rows, plant=plant, reference='sine:0.05,1', duration=2.0, seeds=[1, 2, 3])
    assert batch.position.shape == (3, 2001) and batch.estimates.shape == (3, 2001, 1)
    for m in range(3):
        one = simulate('smc', rows[m], plant=plant, reference='sine:0.05,1', duration=2.0, seed=m + 1)
        np.testing.assert_array_equal(one.position[0], batch.position[m])
        np.testing.assert_array_equal(one.u[0], batch.u[m])
    assert not np.array_equal(batch.position[0], batch.position[2])
    lean = simulate_batch('smc', rows, plant=plant, reference='sine:0.05,1', duration=2.0, seeds=[1, 2, 3],
                          record_estimates=False)
    np.testing.assert_array_equal(lean.position, batch.position)
    assert lean.estimates.shape == (3, 0, 1)


def test_control_rates_change_plant_tick_and_hold():
    tr = simulate('pid', None, plant=paper_step_plant(), duration=0.1, control_rate_hz=5000)
    assert tr.dt == pytest.approx(2e-4) and tr.ratio == 1 and tr.position.shape == (1, 501)
    slow = simulate('pid', None, plant=paper_step_plant(), duration=0.1, control_rate_hz=250)
    assert slow.ratio == 4 and slow.dt == pytest.approx(1e-3)
    u = slow.u[0, :-1].reshape(-1, 4)
    assert np.all(u == u[:, :1])  # zero-order hold over each control period


def test_command_delay_holds_commands_in_flight():
    from ehss_plant.model import run_ticks

    plant = paper_step_plant()
    d0 = simulate('pid', None, plant=plant, duration=3.0)
    d1 = simulate('pid', None, plant=plant, duration=3.0, command_delay_ticks=1)
    # with one period of delay the first tick runs on the initial command (0 A)
    x1 = run_ticks(plant.initial_state(), np.zeros(1), 0.0, plant.pack(), np.zeros(1))[1]
    assert d1.pressure[0, 1] == x1[0] and d0.pressure[0, 1] != x1[0]
    # and the second tick on the command computed at tick 0
    x2 = run_ticks(plant.initial_state(), np.array([0.0, d1.u[0, 0]]), 0.0, plant.pack(), np.zeros(2))[2]
    np.testing.assert_array_equal(d1.pressure[0, 2], x2[0])
    assert abs(d1.e1[0, -1]) < 0.01  # PID still tracks with the delay
    assert d1.meta['command_delay_ticks'] == 1
    d2 = simulate('pid', None, plant=plant, duration=0.1, command_delay_ticks=2)
    # two ticks: states 1 and 2 run on the initial command, state 3 on the command answering state 0
    x = run_ticks(plant.initial_state(), np.array([0.0, 0.0, d2.u[0, 0]]), 0.0, plant.pack(), np.zeros(3))
    np.testing.assert_array_equal(d2.pressure[0, 1:4], x[1:4, 0])
    for bad in (-1, 1.5):
        with pytest.raises(ValueError, match='command_delay_ticks'):
            simulate('pid', None, plant=plant, duration=0.1, command_delay_ticks=bad)


def test_gain_table_is_consistent_and_checks_values():
    for law, specs in laws.GAIN_TABLE.items():
        for g in specs:
            assert g.lo <= g.default <= g.hi, (law, g.name)
            assert laws.check_gain(law, g.name, g.default) is None
            assert laws.check_gain(law, g.name, g.hi + abs(g.hi) + 1.0) is not None
            if g.tune:
                assert g.lo <= g.tune[0] <= g.tune[1] <= g.hi
        assert laws.gain_vector(law).shape == (len(specs),)
    assert 'outside' in laws.check_gain('pid', 'Kp', -1.0)
    assert 'integer' in laws.check_gain('backstepping_paper', 'sign_mode', 1.5)
    assert laws.check_gain('smc', 'nope', 1.0) is not None
    with pytest.raises(ValueError):
        laws.gain_vector('smc', {'phi': float('nan')})
    assert (laws.LAW_IDS['backstepping'], laws.LAW_IDS['smc'], laws.LAW_IDS['pid']) == (0, 1, 2)
    # the kernel index constants are looked up in the table (one list of names)
    assert laws.gain_names('backstepping_paper')[laws.common.BSP_BRACKET] == 'bracket'
    assert laws.gain_names('backstepping')[laws.common.BS_DKL_MAX] == 'dkl_max'
    assert laws.gain_names('backstepping_dt')[laws.common.BSD_AW] == 'anti_windup'
    cs = laws.init_cstate()
    cs[C_LAW] = 3.0
    laws.reset_cstate(cs)
    assert not cs.any()


def test_shipped_params_files_match_the_gain_table():
    """Every shipped params file is what ``gain_files.render`` generates from the tables (not stale), holds
    numbers only (a YAML 1.1 reader takes 1e-10 for a string), and the law files hold their law's
    defaults (the paper presets: the documented dicts)."""
    from pathlib import Path

    import yaml

    from ehss_controller import gain_files

    cfg = Path(__file__).resolve().parents[1] / 'config'
    for name in ('controller', *gain_files.SHIPPED):
        text = (cfg / f'{name}.yaml').read_text()
        assert text == gain_files.render(name), \
            f'config/{name}.yaml is stale: regenerate with python -m ehss_controller.gain_files'
    node = yaml.safe_load((cfg / 'controller.yaml').read_text())['/**/ehss_controller']['ros__parameters']
    assert node['controller'] == 'backstepping'
    for law in laws.GAIN_TABLE:
        assert set(node[law]) == set(laws.gain_names(law)), law
        for g in laws.GAIN_TABLE[law]:
            assert isinstance(node[law][g.name], int | float) and not isinstance(node[law][g.name], bool)
            assert float(node[law][g.name]) == pytest.approx(g.default), (law, g.name)
    for name, law, expect in (('backstepping', 'backstepping', None),
                              ('backstepping_dt', 'backstepping_dt', None),
                              ('backstepping_paper', 'backstepping_paper', PAPER_BACKSTEPPING),
                              ('backstepping_paper_reread', 'backstepping_paper', PAPER_REREAD)):
        p = yaml.safe_load((cfg / f'{name}.yaml').read_text())['/**/ehss_controller']['ros__parameters']
        assert p['controller'] == law
        assert all(isinstance(v, int | float) for v in p[law].values()), name
        np.testing.assert_array_equal(laws.gain_vector(law, p[law]), laws.gain_vector(law, expect),
                                      err_msg=name)
    assert PAPER_BACKSTEPPING['lambda'] == 13.5585 and PAPER_BACKSTEPPING['gamma1'] == 1e-10
    assert PAPER_REREAD['lambda'] == 5.0


def test_experiments_hold_the_papers_setup():
    """One copy of the paper's section 5 (ehss_controller.experiments) for every tool."""
    from ehss_controller import experiments
    from ehss_controller.reference import ReferenceSpec

    assert set(experiments.EXPERIMENTS) == set(PAPER_REFERENCES)
    for key, e in experiments.EXPERIMENTS.items():
        assert e.reference == PAPER_REFERENCES[key]
        assert ReferenceSpec.parse(e.reference_text).full_args() == e.reference.full_args()
        pl = experiments.plant(key)
        want = ('constant', 0.1) if key == 'step_0.2' else ('none', 0.0)
        assert (pl.disturbance, pl.dist_amplitude) == want
        assert pl.contact
    assert experiments.plant('step_0.2', contact=False).contact is False
    assert paper_step_plant() == experiments.plant('step_0.2')
    t2 = experiments.TABLE2
    assert t2.law == 'backstepping_paper' and t2.names == ('lambda', 'gamma1')
    assert (t2.lower, t2.upper, t2.log_scale) == ((9.0, 1e-10), (16.0, 1e-7), (False, True))
    assert (t2.colony, t2.cycles, len(t2.seeds)) == (50, 100, 8) and t2.base_gains == PAPER_REREAD
    assert experiments.PAPER_TABLE2['lambda'][0] == 13.5585
    with pytest.raises(ValueError, match='unknown experiment'):
        experiments.plant('step_9')

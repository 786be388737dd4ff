"""The default ``backstepping`` law (the paper's design re-derived so that it adapts) on the pure model.

Figures asserted here are the ones documented in docs/controllers.md ("Adaptive backstepping"), measured
with studies/study_adaptation.py and studies/study_delay.py (1 kHz ZOH, 20 s, 10 mA, controller nominal
model = Table 1): the estimates converge to the true d and dkl, adaptation on beats adaptation off, the
default law settles below 1 mm off the current limit with 0-2 ticks of command delay, and the paper's
own adaptation is inert.
"""
from __future__ import annotations

import numpy as np
import pytest

from ehss_controller import experiments, laws
from ehss_controller.closed_loop import simulate
from ehss_controller.objective import score_traces
from ehss_plant.model import load_stiffness

STEP = experiments.EXPERIMENTS['step_0.2'].reference_text
OFF = {'gamma1': 0.0, 'omega_d': 0.0}


def _ss(tr) -> slice:
    return slice(int(0.75 * tr.t.size), None)


def _estimate(tr, name: str) -> np.ndarray:
    return tr.estimates[0, :, tr.estimate_names.index(name)]


def test_estimates_converge_to_the_true_d_and_dkl():
    """Contact load off: the unknowns are exactly d = 0.1 m/s and dkl = 2500 N/m. At rest dkl_hat also
    absorbs the unknown damping at the resting velocity xi2 = -d: delta_f xi2 / xi1 = 10 (-0.1)/0.2
    = -5 N/m."""
    plant = experiments.plant('step_0.2', contact=False)
    tr = simulate('backstepping', None, plant, STEP, duration=10.0)
    d_hat, k_hat = _estimate(tr, 'd_hat'), _estimate(tr, 'dkl_hat')
    assert d_hat[0] == 0.0 and k_hat[0] == 0.0
    late = slice(int(5.0 / tr.dt), None)
    assert np.max(np.abs(d_hat[late] - 0.1)) < 1e-3
    assert np.max(np.abs(k_hat[late] - (plant.dkl - 5.0))) < 0.01 * plant.dkl
    assert abs(k_hat[-1] - (plant.dkl - 5.0)) < 1.0
    assert np.max(np.abs(tr.e1[0, late])) < 1e-4


def test_dkl_hat_reaches_the_effective_stiffness_of_the_contact_load():
    """Paper's plant (contact load on): dkl_hat -> beta(x_ss) - kl of the true plant (~6570 N/m)."""
    plant = experiments.plant('step_0.2')
    tr = simulate('backstepping', None, plant, STEP, duration=10.0)
    x_end = np.array([tr.pressure[0, -1], tr.velocity[0, -1], tr.position[0, -1], tr.u[0, -1]])
    dkl_eff = load_stiffness(tr.t[-1], x_end, plant.pack()) - plant.kl
    assert dkl_eff > 1.5 * plant.dkl
    assert abs(_estimate(tr, 'dkl_hat')[-1] - (dkl_eff - 5.0)) < 0.01 * dkl_eff
    assert abs(_estimate(tr, 'd_hat')[-1] - 0.1) < 1e-4


def test_adaptation_on_beats_off_under_drift_and_unknown_d():
    """Drifting plant (d = 0.1 m/s, 40 K ramp, +5000 N/m at 10 s): with adaptation the step settles again
    after the stiffness step; without it the offset stays (docs/controllers.md, on/off table)."""
    plant = experiments.plant('step_0.2', temperature='ramp', temp_delta=40.0, temp_t0=2.0, temp_tau=10.0,
                              dkl_step=5000.0, dkl_step_time=10.0)
    on = simulate('backstepping', None, plant, STEP, duration=20.0)
    off = simulate('backstepping', OFF, plant, STEP, duration=20.0)
    j_on, j_off = score_traces(on)['objective'][0], score_traces(off)['objective'][0]
    assert j_on < 0.25 * j_off
    ss = _ss(on)
    assert np.max(np.abs(on.e1[0, ss])) < 1e-3
    assert np.mean(np.abs(off.e1[0, ss])) > 0.02
    assert not np.any(_estimate(off, 'd_hat')) and not np.any(_estimate(off, 'dkl_hat'))
    # the stiffness step shows in the estimate: +5000 N/m more after 10 s
    k = _estimate(on, 'dkl_hat')
    assert k[-1] - k[int(9.9 / on.dt)] == pytest.approx(5000.0, rel=0.05)


@pytest.mark.parametrize('delay', [0, 1, 2])
def test_default_law_settles_below_1mm_off_the_limit(delay):
    """The demo's default: 0.2 m step with d = 0.1 m/s, lockstep closed loop, 0-2 ticks of command delay."""
    tr = simulate('backstepping', None, experiments.plant('step_0.2'), STEP, duration=20.0,
                  command_delay_ticks=delay)
    ss = _ss(tr)
    assert not tr.diverged[0]
    assert np.max(np.abs(tr.e1[0, ss])) < 1e-3
    assert not tr.saturated[0, ss].any()
    u = tr.u[0, ss]
    assert np.abs(np.diff(u)).sum() / 5.0 < 1e-6          # no chatter: TV(u) in steady state [A/s]


def test_paper_adaptation_is_inert_and_the_rederived_one_is_not():
    """The paper's law (re-read options): gamma1 at both ends of its range gives the same objective."""
    runs = [simulate('backstepping_paper', dict(laws.PAPER_REREAD, gamma1=g), experiments.plant('step_0.2'),
                     STEP, duration=5.0) for g in (1e-10, 1e-7)]
    j = [score_traces(r)['objective'][0] for r in runs]
    assert j[0] == pytest.approx(j[1], rel=1e-6)
    on = simulate('backstepping', None, experiments.plant('step_0.2'), STEP, duration=5.0)
    slow = simulate('backstepping', {'gamma1': 0.3}, experiments.plant('step_0.2'), STEP, duration=5.0)
    assert abs(score_traces(on)['objective'][0] - score_traces(slow)['objective'][0]) > 0.05


def test_output_depends_on_the_state_at_entry_only():
    """The bumpless dry run (dt = 0) must give the output of the real step: estimates update after u."""
    nominal = laws.nominal_vector()
    g = laws.gain_vector('backstepping')
    cs = laws.init_cstate()
    cs[laws.common.C_LAW:laws.common.C_LAW + 2] = (0.05, 3000.0)
    meas, ref = np.array([0.17, 0.02, 2.5e6]), np.array([0.2, 0.0, 0.0, 0.0])
    dry = cs.copy()
    u_dry = laws.law_output(laws.BACKSTEPPING, meas, ref, g, dry, nominal, 0.0)
    u, _ = laws.control_step(laws.BACKSTEPPING, meas, ref, g, cs, nominal, 1e-3)
    assert u == u_dry
    assert cs[laws.common.C_LAW + 1] != 3000.0               # and the real step did adapt

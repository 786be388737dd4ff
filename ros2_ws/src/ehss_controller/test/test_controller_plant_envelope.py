"""The plant kernel on its accuracy envelope against Radau, including the case the kernel's cost is about:
the paper's law at Table 2's optimum (bang-bang at the 10 mA limit, load pressure in the relief valves'
range). Here, not in ehss_plant's tests, because that case needs the controller (ehss_controller depends on
ehss_plant, not the other way)."""
from __future__ import annotations

import numpy as np
import pytest

from ehss_plant import model as m
from ehss_plant.envelope import bang_bang as _bang_bang
from ehss_plant.envelope import ivp_tick as _ivp_tick
from ehss_plant.envelope import telegraph as _telegraph
from ehss_plant.model import PlantParams


def _paper_optimum_commands(n: int) -> tuple[PlantParams, np.ndarray]:
    """The paper's law at Table 2's optimum on its first experiment (0.2 m step, d = 0.1 m/s): the episode of
    the Table 2 ABC run, bang-bang at the 10 mA limit with the load pressure in the relief valves' range."""
    from ehss_controller import laws
    from ehss_controller.closed_loop import simulate
    from ehss_controller.experiments import EXPERIMENTS, TABLE2, plant
    gains = dict(TABLE2.base_gains, **{'lambda': 13.5585, 'gamma1': 1e-10})
    params = plant(TABLE2.experiment)
    tr = simulate(TABLE2.law, laws.gain_vector(TABLE2.law, gains), params,
                  EXPERIMENTS[TABLE2.experiment].reference_text, duration=n * params.dt)
    return params, tr.u[0, :n].copy()


@pytest.mark.parametrize('case', ['bang_bang_rated', 'telegraph', 'near_plus_pd', 'near_minus_pd_open',
                                  'paper_optimum'])
def test_envelope_matches_radau(case):
    """Representative envelope cases against Radau (rtol 1e-10, tick by tick with the held commands); the
    2 s study of every case is studies/study_plant_envelope.py (docs/plant.md). Targets: |dx3| <= 1e-6 m,
    |dx1| <= 1e-5 Pd."""
    params = PlantParams()
    rated, pd = params.rated_current, params.Pd
    x0 = np.zeros(4)
    if case == 'paper_optimum':
        params, U = _paper_optimum_commands(100)
        # the case the cost is about: bang-bang at the controller limit, inside the relief valves' range
        assert np.mean(np.abs(U[40:]) == 0.01) > 0.95 and np.sum(np.diff(np.sign(U[40:])) != 0) >= 10
    elif case == 'bang_bang_rated':
        U = _bang_bang(40, rated)
    elif case == 'telegraph':
        U = _telegraph(120, rated, 20, seed=4)
    elif case == 'near_plus_pd':
        x0, U = np.array([0.999 * pd, 0.0, 0.0, 0.0]), np.zeros(60)
    else:
        x0, U = np.array([-0.999 * pd, 0.0, 0.0, 0.0]), np.full(60, -rated)
    p = params.pack()
    D = np.zeros(U.size)
    X, att, _, forced = m.run_ticks_stats(x0, U, 0.0, p, D)
    assert forced.sum() == 0 and att.max() < params.max_substeps
    x = x0.copy()
    e1 = e3 = 0.0
    for k in range(U.size):
        x = _ivp_tick(p, x, U[k], k * params.dt, method='Radau')
        e1, e3 = max(e1, abs(x[0] - X[k + 1, 0])), max(e3, abs(x[2] - X[k + 1, 2]))
    assert np.all(np.abs(X[:, 0]) <= pd)
    assert e3 <= 1e-6 and e1 <= 1e-5 * pd, (e3, e1 / pd)
    if case == 'paper_optimum':
        assert np.abs(X[40:, 0]).max() > params.relief_crack * pd  # the relief valves are open

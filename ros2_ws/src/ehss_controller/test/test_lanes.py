"""The lane-parallel evaluator (``ehss_controller.lanes.objective_lanes``) against the trace path
(``closed_loop.simulate_batch`` + ``objective.objective``): the same objectives, bit for bit, over the laws,
references, seeds, plant options (the plain plant's SIMD path and the general one: spool lag, temperature
drift, sine and random disturbances, sensor noise), command delay, control rate and group sizes."""

import numpy as np
import pytest

from ehss_controller import laws
from ehss_controller.closed_loop import simulate_batch
from ehss_controller.experiments import TABLE2, paper_step_plant
from ehss_controller.lanes import objective_lanes
from ehss_controller.objective import objective
from ehss_plant.model import PlantParams, plain_plant

PLANTS = {
    'paper (plain)': paper_step_plant(),
    'no contact, no disturbance': PlantParams(contact=False),
    'spool lag': paper_step_plant(spool_tau=3e-4),
    'temperature sine': paper_step_plant(temperature='sine', temp_delta=30.0, temp_tau=0.5),
    'sine disturbance': PlantParams(disturbance='sine', dist_amplitude=0.05, dist_freq=2.0),
    'random disturbance + noise': PlantParams(disturbance='random', dist_amplitude=0.05, noise_position=1e-5,
                                              noise_velocity=1e-4, noise_pressure=1e4),
}


def _rows(law: str, n: int, seed: int) -> np.ndarray:
    """n gain rows of ``law`` spread around its defaults (some aggressive, so lanes do different work)."""
    rng = np.random.default_rng(seed)
    g0 = laws.gain_vector(law, dict(TABLE2.base_gains) if law == TABLE2.law else None)
    G = np.tile(g0, (n, 1)) * rng.uniform(0.5, 2.0, (n, g0.size))
    if law == TABLE2.law:   # the Table 2 box: lambda in [9, 16], gamma1 in [1e-10, 1e-7] (log)
        names = laws.gain_names(law)
        G[:, names.index('lambda')] = rng.uniform(9.0, 16.0, n)
        G[:, names.index('gamma1')] = 10.0 ** rng.uniform(-10.0, -7.0, n)
    return G


def _both(law, G, plant, **kw):
    g1, g2 = kw.pop('gamma1', 1.0), kw.pop('gamma2', 1.0)
    group = kw.pop('group', 16)
    tr = simulate_batch(law, G, plant, record_estimates=False, **kw)
    ref = objective(tr.t, tr.e1, tr.u, g1, g2)
    lan = objective_lanes(law, G, plant, gamma1=g1, gamma2=g2, group=group, **kw)
    return tr, ref, lan


@pytest.mark.parametrize('name', list(PLANTS))
def test_lanes_equal_the_trace_path_bit_for_bit_on_every_plant_option(name):
    plant = PLANTS[name]
    law = TABLE2.law   # the bang-bang optimum's law: the hardest work per tick
    G = _rows(law, 11, seed=len(name))
    tr, ref, lan = _both(law, G, plant, duration=0.4, seeds=[3, 4, 5, 6, 7, 8, 9, 10, 11, 12, 13], group=4)
    assert np.array_equal(ref, lan['objective']), (name, ref, lan['objective'])
    assert np.array_equal(tr.diverged.astype(float), lan['diverged'])
    assert lan['attempts'].min() > 0 and lan['objective'].min() > 0.0
    assert plain_plant(plant.pack()) == (name in ('paper (plain)', 'no contact, no disturbance',
                                                  'random disturbance + noise'))


@pytest.mark.parametrize('law', sorted(laws.LAW_IDS))
def test_lanes_equal_the_trace_path_for_every_law(law):
    G = _rows(law, 7, seed=3)
    _, ref, lan = _both(law, G, paper_step_plant(), duration=0.5, seeds=1, reference='sine:0.05,1.0',
                        gamma1=2.0, gamma2=0.5, group=3)
    assert np.array_equal(ref, lan['objective'])


def test_lanes_with_delay_control_rate_groups_and_divergence():
    plant = paper_step_plant()
    G = _rows('pid', 9, seed=5)
    for kw in (dict(command_delay_ticks=3), dict(control_rate_hz=500.0), dict(control_rate_hz=2000.0),
               dict(group=1), dict(group=64)):
        tr, ref, lan = _both('pid', G, plant, duration=0.3, seeds=2, **kw)
        assert np.array_equal(ref, lan['objective']), kw
        assert np.array_equal(tr.diverged.astype(float), lan['diverged']), kw
    # a run-away plant (a 1000 km/s velocity disturbance from 0.1 s): every episode leaves the 100 m bound
    wild = PlantParams(disturbance='step', dist_amplitude=1e6, dist_t0=0.1)
    tr, ref, lan = _both('pid', G[:5], wild, duration=0.3, seeds=2, group=2)
    assert np.array_equal(ref, lan['objective']) and np.all(np.isinf(lan['objective']))
    assert np.array_equal(tr.diverged.astype(float), lan['diverged']) and lan['diverged'].all()


def test_lanes_refuse_bad_arguments():
    with pytest.raises(ValueError, match='group'):
        objective_lanes('pid', None, paper_step_plant(), duration=0.1, group=0)
    with pytest.raises(ValueError):
        objective_lanes('no-such-law', None, paper_step_plant(), duration=0.1)

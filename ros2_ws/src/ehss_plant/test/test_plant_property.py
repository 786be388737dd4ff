"""Property: the load pressure stays within +-Pd at every tick for ANY command sequence (hypothesis).

Commands up to 10 x the valve's rated current (the valve saturates at its rating), held for 1 to 200
ticks, from states across the envelope (|x1| <= 0.99 Pd, |x2| <= 3 m/s, |x3| <= 0.5 m), with and
without the velocity disturbance and spool dynamics. Derandomized: CI runs the same examples every time.
"""
from __future__ import annotations

import numpy as np
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from ehss_plant import model as m
from ehss_plant.model import PlantParams

PLANTS = {
    'default': PlantParams(),
    'paper_d': PlantParams(disturbance='constant', dist_amplitude=0.1),
    'spool': PlantParams(spool_tau=2e-3),
}
RATED = PlantParams().rated_current
PD = PlantParams().Pd

segment = st.tuples(st.floats(-10 * RATED, 10 * RATED, allow_nan=False), st.integers(1, 200))


@settings(max_examples=150, deadline=None, derandomize=True, database=None,
          suppress_health_check=[HealthCheck.too_slow])
@given(plant=st.sampled_from(sorted(PLANTS)),
       x1=st.floats(-0.99 * PD, 0.99 * PD), x2=st.floats(-3.0, 3.0), x3=st.floats(-0.5, 0.5),
       segments=st.lists(segment, min_size=1, max_size=12))
def test_load_pressure_within_pd_for_any_commands(plant, x1, x2, x3, segments):
    params = PLANTS[plant]
    U = np.concatenate([np.full(n, u) for u, n in segments])
    x0 = np.array([x1, x2, x3, 0.0])
    X, att, _, forced = m.run_ticks_stats(x0, U, 0.0, params.pack(), np.zeros(U.size))
    assert np.isfinite(X).all()
    assert np.abs(X[:, 0]).max() <= params.Pd
    assert np.abs(X[:, 3]).max() <= params.rated_current
    assert att.max() <= params.max_substeps and forced.sum() == 0

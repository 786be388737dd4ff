"""ehss_plant's package tests (pure, no ROS; run by `colcon test` and by `tools/ehss test`): the
open-loop runner repeats the one-tick kernel (its carried step included) bit for bit, for one plant and
in batch."""

import numpy as np

from ehss_plant.model import PlantParams, plant_tick, plant_tick_batch, plant_tick_carry, run_ticks


def test_run_ticks_is_plant_tick_repeated_bit_for_bit() -> None:
    params = PlantParams()
    p = params.pack()
    x0 = params.initial_state().astype(float)
    rng = np.random.default_rng(7)
    u = rng.uniform(-0.01, 0.01, 200)
    d = np.zeros(200)
    states = run_ticks(x0, u, 0.0, p, d)
    x, h = x0.copy(), 0.0
    for k in range(200):   # the step carried from tick to tick, as in run_ticks and the plant node
        x, h = plant_tick_carry(x, u[k], k * params.dt, p, d[k], h)
        assert np.array_equal(states[k + 1], x), k
    batch = plant_tick_batch(np.stack([x0, x0]), u[:2], 0.0, p, d[:2], np.zeros(2))
    assert np.array_equal(batch[0], plant_tick(x0, u[0], 0.0, p, 0.0))
    assert np.array_equal(batch[1], plant_tick(x0, u[1], 0.0, p, 0.0))
    assert np.all(np.isfinite(states)) and not np.array_equal(states[-1], x0)

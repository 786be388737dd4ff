"""ehss_tuner's package tests (pure, no ROS; run by `colcon test` and by `tools/ehss test`): ABC finds
the minimum of a shifted sphere, and the same seed repeats the run bit for bit."""

import numpy as np

from ehss_tuner.abc import ABC


def _sphere(X: np.ndarray) -> np.ndarray:
    return ((np.atleast_2d(X) - 0.3) ** 2).sum(axis=1)


def test_abc_minimises_a_sphere_and_repeats_with_its_seed() -> None:
    runs = [ABC([-1.0] * 3, [1.0] * 3, seed=5, colony_size=20, max_cycles=60).run(_sphere) for _ in range(2)]
    a, b = runs
    assert np.array_equal(a.x, b.x) and a.f == b.f and a.evaluations == b.evaluations
    assert a.f < 1e-3 and np.allclose(a.x, 0.3, atol=0.05)
    other = ABC([-1.0] * 3, [1.0] * 3, seed=6, colony_size=20, max_cycles=60).run(_sphere)
    assert not np.array_equal(other.x, a.x)

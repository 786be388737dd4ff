"""ehss_controller's package tests (pure, no ROS; run by `colcon test` and by `tools/ehss test`): the
references' analytic derivatives agree with finite differences of the profile."""

import numpy as np

from ehss_controller.reference import evaluate


def test_reference_derivatives_match_finite_differences() -> None:
    t = np.linspace(0.5, 5.0, 4001)
    h = t[1] - t[0]
    for spec in ('sine:amplitude=0.05,omega=1,phase=0', 'multisine:amplitude=0.05,omegas=1;2;3'):
        r = evaluate(spec, t)
        assert r.shape == (4, t.size)
        for k in range(3):  # r -> r', r' -> r'', r'' -> r'''
            fd = np.gradient(r[k], h)[5:-5]
            scale = np.max(np.abs(r[k + 1])) or 1.0
            assert np.max(np.abs(fd - r[k + 1][5:-5])) < 1e-4 * scale, (spec, k)

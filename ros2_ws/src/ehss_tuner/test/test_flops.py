"""Counted replica of the kernels (ehss_tuner.flops); the FMA peak kernels of the benchmark are tested in
tests/test_flops_peak.py.

The replica must compute what the jitted kernels compute (same operations, same order): its measured
positions equal the closed-loop kernel's, its integrator attempts equal ``run_ticks_stats``'s; its counts
are checked on expressions with a known number of operations. No timing.
"""

from __future__ import annotations

import math

import numba
import numpy as np
import pytest

from ehss_tuner import flops


def test_counted_floats_count_each_operation_once():
    flops.reset()
    a, b = flops.Counted(1.5), flops.Counted(2.0)
    r = (a * b + 3.0 - a / b) ** 0.5
    assert float(r) == (1.5 * 2.0 + 3.0 - 1.5 / 2.0) ** 0.5
    assert isinstance(r, flops.Counted)
    c = flops.COUNTS
    assert (c['mul'], c['add'], c['div'], c['special']) == (1, 2, 1, 1)
    assert flops.flops() == 5
    _ = -a, abs(a), a < b
    assert flops.flops() == 5 and c['cmp'] == 1  # sign flips are no flops, compares are counted apart


def test_replica_of_a_jitted_function_counts_its_callees_and_math():
    @numba.njit
    def inner(x):
        return math.sqrt(x) * 2.0

    @numba.njit
    def outer(x, y):
        return inner(x) + y * y

    rep = flops.replica(outer)
    flops.reset()
    v = rep(flops.Counted(9.0), flops.Counted(2.0))
    assert float(v) == outer(9.0, 2.0) == 10.0
    assert dict(flops.COUNTS) == {'special': 1, 'mul': 2, 'add': 1}


def test_replica_runs_the_closed_loop_kernels_and_counts_a_tick():
    from ehss_controller import laws
    from ehss_controller.closed_loop import paper_step_plant, simulate
    plant = paper_step_plant()
    g = laws.gain_vector('backstepping', {'lambda': 13.5585, 'gamma1': 1e-9})
    n = 80
    c = flops.count_ticks('backstepping', g, plant, duration=0.2, ticks=n)
    tr = simulate('backstepping', g, plant, duration=0.2, seed=0)
    ref = tr.position[0, :n]
    assert np.allclose(c['pos'], ref, rtol=1e-12, atol=1e-15)
    att = flops.episode_attempts('backstepping', g, plant, duration=0.2)
    assert c['attempts'] == att[:n].tolist()  # the replica's integrator takes the kernel's steps
    fixed, per = flops.per_attempt(c['plant'], c['attempts'])
    # one Dormand-Prince attempt: 6 right-hand sides + the stage sums + the error norm -- hundreds of flops
    # (the call-free ktanh of the contact and damping terms is ~30 of them per right-hand side)
    assert 300 < per < 1000 and fixed < per
    law = [flops.flops(x) for x in c['law']]
    assert 50 < min(law) and max(law) < 300
    w = flops.tick_work('backstepping', g, plant, duration=0.2, ticks=20)
    assert w['flops_per_tick'] == pytest.approx(w['law_flops'] + w['plant_flops_fixed']
                                                + w['plant_flops_per_attempt'] * w['attempts_per_tick'])

"""Model evaluator: batch == single-episode simulate, processes and Dask give the same numbers."""

from __future__ import annotations

import numpy as np
import pytest

from ehss_controller.closed_loop import paper_step_plant, simulate
from ehss_controller.objective import metrics, objective
from ehss_tuner.abc import ABC
from ehss_tuner.episodes import EpisodeSpec, gain_matrix, validate_gains
from ehss_tuner.evaluators import ModelEvaluator, reference_text


@pytest.fixture(scope='module', autouse=True)
def _stop_resource_tracker():
    """The spawn pool (and Dask's worker processes) start multiprocessing's resource tracker, which would
    otherwise live until the test run ends: stop it with the module (it restarts on demand)."""
    yield
    from multiprocessing import resource_tracker
    resource_tracker._resource_tracker._stop()


NAMES = ['lambda', 'gamma1']
X = np.array([[13.5585, 1e-10], [9.0, 1e-8], [16.0, 1e-7]])
SPEC = EpisodeSpec(law='backstepping', duration=1.0, seed=3)


def test_batch_equals_single_episode_simulate_bit_for_bit():
    ev = ModelEvaluator(NAMES, SPEC)
    out = ev.evaluate(X)
    assert out['objective'].shape == (3,) and ev.evaluations == 3
    for i, row in enumerate(X):
        G = gain_matrix('backstepping', NAMES, row[None, :])
        tr = simulate('backstepping', G[0], paper_step_plant(), None, 1.0, 1000.0, 3)
        ref = objective(tr.t, tr.e1[0], tr.u[0])
        assert out['objective'][i] == ref  # same kernel, same numbers
        m = metrics(tr.t, tr.e1[0], tr.u[0], r=tr.r, saturated=tr.saturated[0],
                    current_limit=tr.current_limit)
        assert out['rms_error'][i] == m['rms_error'] and out['tv_u_per_s'][i] == m['tv_u_per_s']
    assert len(set(out['objective'].tolist())) == 3  # the gains matter
    assert np.array_equal(ev(X), out['objective'])  # the optimiser's objective-only path: same bits
    _, single = ev.episode(X[1])
    assert single['objective'] == out['objective'][1]


def test_process_pool_gives_the_same_objectives():
    with ModelEvaluator(NAMES, SPEC, parallel='processes', workers=2) as ev:
        par = ev(X)
    np.testing.assert_array_equal(par, ModelEvaluator(NAMES, SPEC)(X))


def test_dask_local_cluster_gives_the_same_objectives():
    import distributed
    with distributed.LocalCluster(n_workers=1, threads_per_worker=2, processes=True, dashboard_address=None,
                                  silence_logs=40) as cluster, distributed.Client(cluster) as client:
        ev = ModelEvaluator(NAMES, SPEC, dask=client)
        par = ev(X)
        ev.close()
    np.testing.assert_array_equal(par, ModelEvaluator(NAMES, SPEC)(X))


def test_abc_over_model_evaluator_improves_on_the_start_and_respects_budget():
    ev = ModelEvaluator(NAMES, EpisodeSpec(duration=0.5, seed=0))
    opt = ABC([9.0, 1e-10], [16.0, 1e-7], seed=0, colony_size=6, max_cycles=3, log_scale=[False, True])
    r = opt.run(ev)
    assert r.evaluations == ev.evaluations <= opt.max_evaluations
    assert r.f <= min(h.mean_f for h in r.history)
    assert 9.0 <= r.x[0] <= 16.0 and 1e-10 <= r.x[1] <= 1e-7


@pytest.mark.parametrize('law,names,lower,upper,logs,reference,seed', [
    ('backstepping_paper', ['lambda', 'gamma1'], [9.0, 1e-10], [16.0, 1e-7], [False, True], '', 5),
    ('smc', ['K', 'lambda'], [1.0, 20.0], [100.0, 120.0], [True, False], 'sine:0.05,2.0', 2),
])
def test_abc_on_lanes_is_abc_on_the_scalar_path_bit_for_bit(law, names, lower, upper, logs, reference, seed):
    """The optimiser's objective-only path: the lane-parallel evaluator (default) and the trace path give
    the same ABC run -- every cycle's best value and point -- with another law, reference, colony, seed."""
    from ehss_controller import laws
    for n in names:   # the box must be inside the law's gain ranges (else the test is not testing this)
        assert n in laws.gain_names(law)
    spec = EpisodeSpec(law=law, reference=reference, duration=0.4, seed=seed,
                       plant=paper_step_plant(spool_tau=2e-4) if law == 'smc' else None)
    runs = {}
    for kernel in ('lanes', 'scalar'):
        ev = ModelEvaluator(names, spec, kernel=kernel)
        opt = ABC(lower, upper, seed=seed, colony_size=10, max_cycles=3, log_scale=logs)
        runs[kernel] = opt.run(ev).to_dict()
    assert runs['lanes'] == runs['scalar']
    assert len(runs['lanes']['history']) == 3 and runs['lanes']['evaluations'] > 10


def test_validation_messages():
    assert 'unknown controller' in validate_gains('lqr', ['lambda'])
    assert 'unknown gain' in validate_gains('backstepping', ['kp'])
    assert validate_gains('pid', ['Kp', 'Ki']) is None
    assert '2 gain names but 1 values' in validate_gains('pid', ['Kp', 'Ki'], [1.0])
    with pytest.raises(ValueError, match='unknown gain'):
        ModelEvaluator(['nope'], SPEC)
    with pytest.raises(ValueError, match='duration'):
        ModelEvaluator(NAMES, EpisodeSpec(duration=0.0))


def test_reference_text():
    assert reference_text('step', [0.3]).startswith('step:amplitude=0.3')
    assert reference_text('multisine', [0.05, 1, 2, 3]) == 'multisine:amplitude=0.05,omegas=1;2;3'
    assert reference_text('', []) == ''
    with pytest.raises(ValueError):
        reference_text('square', [])


def test_pure_core_imports_without_rclpy():
    import subprocess
    import sys
    code = ('import sys, ehss_tuner.abc, ehss_controller.objective, ehss_tuner.evaluators; '
            'sys.exit(1 if "rclpy" in sys.modules else 0)')
    assert subprocess.run([sys.executable, '-c', code], timeout=60).returncode == 0

"""ABC optimiser: optimum finding, determinism, strict budget, phases, options, validation."""

from __future__ import annotations

import json

import numpy as np
import pytest

from ehss_tuner.abc import ABC, fitness, minimize, save_history


def sphere(X: np.ndarray) -> np.ndarray:
    return ((X - 0.3) ** 2).sum(axis=1)


def rastrigin(X: np.ndarray) -> np.ndarray:
    return 10.0 * X.shape[1] + (X * X - 10.0 * np.cos(2.0 * np.pi * X)).sum(axis=1)


def test_fitness_matches_karaboga():
    f = np.array([0.0, 1.0, 3.0, -2.0, np.inf])
    np.testing.assert_allclose(fitness(f), [1.0, 0.5, 0.25, 3.0, 0.0])


@pytest.mark.parametrize('variant', ['abc', 'gabc'])
def test_finds_sphere_optimum_within_budget(variant):
    r = minimize(sphere, [-5.0] * 4, [5.0] * 4, seed=1, colony_size=20, max_cycles=None,
                 max_evaluations=4000, variant=variant)
    assert r.evaluations <= 4000
    assert r.f < 1e-6
    np.testing.assert_allclose(r.x, 0.3, atol=2e-3)


def test_finds_rastrigin_global_optimum_in_5d():
    r = minimize(rastrigin, [-5.12] * 5, [5.12] * 5, seed=3, colony_size=20, max_cycles=None,
                 max_evaluations=20000, variant='gabc')
    assert r.f < 1e-6  # many local minima with value >= 1 surround the global one
    np.testing.assert_allclose(r.x, 0.0, atol=1e-3)


def test_same_seed_same_run_bit_for_bit_and_other_seed_differs():
    kw = dict(colony_size=10, max_cycles=30, variant='gabc')
    a = ABC([-3.0] * 3, [3.0] * 3, seed=7, **kw).run(rastrigin)
    b = ABC([-3.0] * 3, [3.0] * 3, seed=np.random.default_rng(7), **kw).run(rastrigin)
    c = ABC([-3.0] * 3, [3.0] * 3, seed=8, **kw).run(rastrigin)
    assert a.f == b.f and np.array_equal(a.x, b.x)
    assert [h.best_f for h in a.history] == [h.best_f for h in b.history]
    assert [h.best_x for h in a.history] != [h.best_x for h in c.history]


def test_batch_and_scalar_evaluation_give_identical_runs():
    kw = dict(seed=5, colony_size=12, max_cycles=20)
    a = ABC([-2.0] * 3, [2.0] * 3, **kw).run(sphere, batch=True)
    b = ABC([-2.0] * 3, [2.0] * 3, **kw).run(lambda x: float(((x - 0.3) ** 2).sum()), batch=False)
    assert a.f == b.f and np.array_equal(a.x, b.x) and a.evaluations == b.evaluations


@pytest.mark.parametrize('budget', [1, 7, 10, 11, 23, 100, 333])
def test_budget_is_strict_and_counts_every_evaluation(budget):
    calls = []

    def f(X):
        calls.append(X.shape[0])
        return sphere(X)

    opt = ABC([-1.0] * 2, [1.0] * 2, seed=0, colony_size=10, limit=1, max_cycles=None,
              max_evaluations=budget)
    r = opt.run(f)
    assert sum(calls) == r.evaluations == budget  # limit=1 forces scouts: they are counted too
    assert opt.done and r.stop_reason == 'max_evaluations'


def test_default_budget_and_phase_sizes():
    opt = ABC([0.0] * 2, [1.0] * 2, seed=0, colony_size=10, max_cycles=3, limit=2)
    assert opt.sn == 5 and opt.max_evaluations == 5 * (2 * 3 + 1) + 3
    sizes, phases = [], []
    while not opt.done:
        X = opt.ask()
        if X.shape[0] == 0:
            break
        phases.append(opt.phase)
        sizes.append(X.shape[0])
        assert np.all(X >= 0.0) and np.all(X <= 1.0)
        opt.tell(np.ones(X.shape[0]))  # flat function: nothing improves, trials grow, scouts appear
    assert phases[:4] == ['init', 'employed', 'onlooker', 'scout']
    assert sizes[:4] == [5, 5, 5, 1]
    scout_sizes = [s for p, s in zip(phases, sizes, strict=True) if p == 'scout']
    assert scout_sizes == [1, 1, 1]
    assert opt.cycle == 3 and opt.stop_reason == 'max_cycles'
    assert opt.evaluations == 5 + 3 * 11


def test_moves_change_one_coordinate_and_stay_in_bounds():
    opt = ABC([-1.0, 10.0, -5.0, 0.0], [1.0, 20.0, 5.0, 0.5], seed=2, colony_size=40, max_cycles=5,
              phi_paper=False)
    X0 = opt.ask()
    opt.tell(np.arange(X0.shape[0], dtype=float))
    src, _, _ = opt.food_sources
    X = opt.ask()
    assert opt.phase == 'employed'
    diff = (X != src).sum(axis=1)
    assert np.all(diff <= 1) and diff.sum() > 0.9 * X.shape[0]
    assert np.all(X >= opt.lower) and np.all(X <= opt.upper)


def test_repeated_ask_returns_the_pending_batch_and_tell_checks_length():
    opt = ABC([0.0], [1.0], seed=0, colony_size=6, max_cycles=2)
    a = opt.ask()
    b = opt.ask()
    assert np.array_equal(a, b)
    with pytest.raises(ValueError, match='expected 3 values'):
        opt.tell([1.0])
    opt.tell([1.0, 2.0, 3.0])
    with pytest.raises(RuntimeError, match='without a pending ask'):
        opt.tell([1.0, 2.0, 3.0])


def test_greedy_selection_never_worsens_food_sources():
    opt = ABC([-3.0] * 3, [3.0] * 3, seed=4, colony_size=16, max_cycles=50, limit=10 ** 6)
    prev = None
    while not opt.done:
        X = opt.ask()
        if X.shape[0] == 0:
            break
        opt.tell(rastrigin(X))
        _, f, _ = opt.food_sources
        if prev is not None and f.shape == prev.shape:
            assert np.all(f <= prev)  # no scouts (huge limit): values only improve
        prev = f
    assert [h.best_f for h in opt.history] == sorted([h.best_f for h in opt.history], reverse=True)


def test_log_scale_dimension_searches_decades():
    # optimum at 1e-9 in a [1e-12, 1e-6] range: log search finds it, linear sampling almost never would
    def f(X):
        return (np.log10(X[:, 0]) + 9.0) ** 2 + (X[:, 1] - 13.0) ** 2

    r = minimize(f, [1e-12, 9.0], [1e-6, 16.0], seed=0, log_scale=[True, False], colony_size=20,
                 max_cycles=60)
    assert r.x[0] == pytest.approx(1e-9, rel=0.02)
    assert r.x[1] == pytest.approx(13.0, abs=0.01)
    opt = ABC([1e-12, 9.0], [1e-6, 16.0], seed=0, log_scale=[True, False], colony_size=200, max_cycles=1)
    X = opt.ask()
    assert np.mean(X[:, 0] < 1e-7) > 0.6  # uniform in log10: 5 of 6 decades lie below 1e-7


def test_paper_phi_option_changes_the_run():
    a = minimize(sphere, [-2.0] * 2, [2.0] * 2, seed=1, colony_size=10, max_cycles=10)
    b = minimize(sphere, [-2.0] * 2, [2.0] * 2, seed=1, colony_size=10, max_cycles=10, phi_paper=True)
    assert a.cycles == b.cycles == 10 and not np.array_equal(a.x, b.x)


def test_early_stopping_target_patience_callback_and_stop():
    r = minimize(sphere, [-5.0] * 2, [5.0] * 2, seed=0, colony_size=10, max_cycles=1000, target=1e-3)
    assert r.stop_reason == 'target' and r.f <= 1e-3 and r.cycles < 1000
    r = minimize(lambda X: np.ones(X.shape[0]), [0.0], [1.0], seed=0, colony_size=10, max_cycles=1000,
                 patience=5)
    assert r.stop_reason == 'patience' and r.cycles == 6  # best set in cycle 1, then 5 without gain
    seen = []
    r = minimize(sphere, [-5.0] * 2, [5.0] * 2, seed=0, colony_size=10, max_cycles=1000,
                 callback=lambda rec: seen.append(rec.cycle) or rec.cycle >= 4)
    assert r.stop_reason == 'callback' and seen == [1, 2, 3, 4] and r.cycles == 4
    opt = ABC([0.0], [1.0], seed=0, colony_size=6, max_cycles=100)
    opt.tell(sphere(opt.ask()))
    opt.ask()  # a pending batch that is never told (cancel during evaluation)
    opt.stop('cancelled')
    assert opt.done and opt.stop_reason == 'cancelled' and opt.ask().shape == (0, 1)
    assert opt.evaluations == 3 and opt.result().stop_reason == 'cancelled'


def test_nan_values_count_as_worst():
    def f(X):
        out = sphere(X)
        out[X[:, 0] < 0] = np.nan
        return out

    r = minimize(f, [-1.0, -1.0], [1.0, 1.0], seed=0, colony_size=10, max_cycles=40)
    assert np.isfinite(r.f) and r.x[0] >= 0


def test_history_saved_as_json_and_csv(tmp_path):
    r = minimize(sphere, [-1.0] * 2, [1.0] * 2, seed=0, colony_size=6, max_cycles=4)
    j = save_history(r, tmp_path / 'h.json', names=['lam', 'g1'])
    c = save_history(r, tmp_path / 'h.csv', names=['lam', 'g1'])
    data = json.loads(j.read_text())
    assert data['names'] == ['lam', 'g1'] and len(data['history']) == 4 and data['f'] == r.f
    rows = c.read_text().splitlines()
    assert rows[0] == 'cycle,evaluations,best_f,mean_f,scouts,lam,g1' and len(rows) == 5
    assert float(rows[-1].split(',')[2]) == r.history[-1].best_f


@pytest.mark.parametrize('kwargs, msg', [
    (dict(lower=[0.0], upper=[0.0]), 'upper must be > lower'),
    (dict(lower=[1.0, 0.0], upper=[0.0, 1.0]), 'inverted at \\[0\\]'),
    (dict(lower=[], upper=[]), 'non-empty'),
    (dict(lower=[0.0], upper=[1.0], log_scale=[True]), 'lower > 0'),
    (dict(lower=[0.0], upper=[1.0], colony_size=3), 'colony_size'),
    (dict(lower=[0.0], upper=[1.0], variant='pso'), 'variant'),
    (dict(lower=[0.0], upper=[1.0], max_cycles=None), 'max_cycles or max_evaluations'),
    (dict(lower=[0.0], upper=[1.0], max_evaluations=-3), 'max_evaluations'),
])
def test_bad_configuration_is_rejected_with_reason(kwargs, msg):
    lower, upper = kwargs.pop('lower'), kwargs.pop('upper')
    with pytest.raises(ValueError, match=msg):
        ABC(lower, upper, seed=0, **kwargs)

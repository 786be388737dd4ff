#!/usr/bin/env python3
"""Benchmark: ehss_tuner.abc vs peer optimisers on Rastrigin-10D and Rosenbrock-10D.

Peers: mealpy OriginalABC, niapy ArtificialBeeColonyAlgorithm, beecolpy abc, scipy differential_evolution.
Every optimiser gets exactly the same evaluation budget (5,000 and 50,000): the objective wrapper counts
calls and stops the run when the budget is spent, and the best value among the first ``budget``
evaluations is scored.  Optimiser overhead per evaluation = (wall time - time inside the objective) /
evaluations.  Medians over seeds.  Writes benchmarks/results/abc.json.

    benchmarks/bench_abc.py            # 10 seeds, both budgets (~3-5 min on 2 vCPU)
    benchmarks/bench_abc.py --quick    # 3 seeds
"""

from __future__ import annotations

import argparse
import json
import sys
import time
import warnings
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / 'ros2_ws' / 'src' / 'ehss_tuner'))

from ehss_lab import runtime  # noqa: E402
from ehss_tuner.abc import ABC  # noqa: E402

DIM = 10
FUNCS = {
    # name: (batch function, bound)  -- Rastrigin on [-5.12, 5.12]^10, Rosenbrock on [-30, 30]^10
    'rastrigin10': (lambda X: 10.0 * X.shape[1] + (X * X - 10.0 * np.cos(2.0 * np.pi * X)).sum(1), 5.12),
    'rosenbrock10': (lambda X: (100.0 * (X[:, 1:] - X[:, :-1] ** 2) ** 2 + (1.0 - X[:, :-1]) ** 2).sum(1),
                     30.0),
}
TARGETS = {('rastrigin10', 5000): 0.1, ('rastrigin10', 50000): 0.0,
           ('rosenbrock10', 5000): 6.0, ('rosenbrock10', 50000): 0.05}
OVERHEAD_TARGET_US = 5.0

#: ehss ABC configurations; the first is the project's figure (the recommended setting for such budgets)
OURS = {
    'ehss gabc c16': dict(variant='gabc', colony_size=16),
    'ehss gabc c50': dict(variant='gabc', colony_size=50),
    'ehss abc c20': dict(variant='abc', colony_size=20),
    'ehss abc c50': dict(variant='abc', colony_size=50),
    'ehss abc c50 paper-phi': dict(variant='abc', colony_size=50, phi_paper=True),
}
PROJECT = 'ehss gabc c16'


class _Budget(Exception):
    pass


class Counted:
    """Scalar objective wrapper: counts calls, stops at the budget, keeps the best value, times itself."""

    def __init__(self, batch_fn, budget: int) -> None:
        self.fn, self.budget = batch_fn, budget
        self.n, self.best, self.t_fn = 0, np.inf, 0.0

    def __call__(self, x) -> float:
        if self.n >= self.budget:
            raise _Budget
        t = time.perf_counter()
        v = float(self.fn(np.asarray(x, dtype=float).reshape(1, -1))[0])
        self.t_fn += time.perf_counter() - t
        self.n += 1
        if v < self.best:
            self.best = v
        return v

    def batch(self, X: np.ndarray) -> np.ndarray:
        m = X.shape[0]
        if self.n + m > self.budget:
            raise _Budget
        t = time.perf_counter()
        v = self.fn(X)
        self.t_fn += time.perf_counter() - t
        self.n += m
        self.best = min(self.best, float(v.min()))
        return v


def run_ours(cfg: dict, fn, bound: float, budget: int, seed: int) -> Counted:
    c = Counted(fn, budget)
    opt = ABC([-bound] * DIM, [bound] * DIM, seed=seed, max_cycles=None, max_evaluations=budget, **cfg)
    opt.run(c.batch)
    return c


def run_mealpy(fn, bound, budget, seed) -> Counted:
    from mealpy import FloatVar
    from mealpy.swarm_based.ABC import OriginalABC
    c = Counted(fn, budget)
    problem = {'obj_func': c, 'bounds': FloatVar(lb=[-bound] * DIM, ub=[bound] * DIM), 'minmax': 'min',
               'log_to': None}
    try:  # pop_size = food sources (25 = colony 50); default n_limits
        OriginalABC(epoch=100000, pop_size=25).solve(problem, seed=seed)
    except _Budget:
        pass
    return c


def run_niapy(fn, bound, budget, seed) -> Counted:
    from niapy.algorithms.basic import ArtificialBeeColonyAlgorithm
    from niapy.problems import Problem
    from niapy.task import Task
    c = Counted(fn, budget)

    class P(Problem):
        def __init__(self):
            super().__init__(DIM, -bound, bound)

        def _evaluate(self, x):
            return c(x)

    try:  # population_size = colony (food sources = 25); default limit
        ArtificialBeeColonyAlgorithm(population_size=50, seed=seed).run(Task(problem=P(), max_evals=budget))
    except _Budget:
        pass
    return c


def run_beecolpy(fn, bound, budget, seed) -> Counted:
    import beecolpy
    c = Counted(fn, budget)
    try:
        beecolpy.abc(c, [(-bound, bound)] * DIM, colony_size=50, iterations=10 ** 7, seed=seed).fit()
    except _Budget:
        pass
    return c


def run_de(fn, bound, budget, seed) -> Counted:
    from scipy.optimize import differential_evolution
    c = Counted(fn, budget)
    try:
        differential_evolution(c, [(-bound, bound)] * DIM, maxiter=10 ** 6, tol=0.0, polish=False, rng=seed)
    except _Budget:
        pass
    return c


PEERS = {
    'mealpy OriginalABC': run_mealpy,
    'niapy ABC': run_niapy,
    'beecolpy abc': run_beecolpy,
    'scipy DE': run_de,
}


def versions() -> dict:
    out = {}
    for mod in ('mealpy', 'niapy', 'beecolpy', 'scipy'):
        try:
            out[mod] = __import__(mod).__version__
        except Exception as exc:  # report, do not hide
            out[mod] = f'unavailable: {exc}'
    return out


def _check_peers() -> dict[str, str]:
    """Each peer run once (jit warm-up of ours too): '' when it works, else why not."""
    run_ours(OURS[PROJECT], FUNCS['rastrigin10'][0], 5.12, 200, 0)  # jit warm-up (numba cache)
    peers_ok = {}
    for name, fn in PEERS.items():
        try:
            fn(FUNCS['rastrigin10'][0], 5.12, 100, 0)
            peers_ok[name] = ''
        except Exception as exc:
            peers_ok[name] = f'{type(exc).__name__}: {exc}'
            print(f'peer {name} unavailable: {peers_ok[name]}')
    return peers_ok


def _measure(runners: dict, budgets, seeds: int) -> list[dict]:
    """One row per (function, budget, optimiser): median best within the budget and overhead."""
    rows = []
    for fname, (fn, bound) in FUNCS.items():
        for budget in budgets:
            for oname, runner in runners.items():
                best, over, evals = [], [], []
                for s in range(seeds):
                    t = time.perf_counter()
                    c = runner(fn, bound, budget, s)
                    wall = time.perf_counter() - t
                    best.append(c.best)
                    evals.append(c.n)
                    over.append((wall - c.t_fn) / max(c.n, 1) * 1e6)
                rows.append({'function': fname, 'budget': budget, 'optimizer': oname,
                             'median_best': float(np.median(best)), 'best_values': [float(v) for v in best],
                             'median_overhead_us_per_eval': float(np.median(over)),
                             'evaluations': int(np.median(evals)), 'repeats': seeds})
                print(f'{fname:13s} {budget:6d} {oname:20s} median best {np.median(best):11.4g}   '
                      f'overhead {np.median(over):8.2f} us/eval', flush=True)
    return rows


def _within(v: float, target: float) -> bool:
    return bool(v <= target if target > 0 else v <= 1e-12)


def _quality(rows: list[dict], runners: dict, budgets, seeds: int) -> tuple[list[dict], list[dict]]:
    """Figures (project vs best peer) and target checks of the median best values."""
    figures, checks = [], []
    print()
    print(f'{"function":13s} {"budget":>6s} ' + ' '.join(f'{k[:18]:>18s}' for k in runners))
    for fname in FUNCS:
        for budget in budgets:
            sel = {r['optimizer']: r for r in rows if r['function'] == fname and r['budget'] == budget}
            print(f'{fname:13s} {budget:6d} ' + ' '.join(f'{sel[k]["median_best"]:18.4g}' for k in runners))
            proj = sel[PROJECT]['median_best']
            peer_vals = {k: sel[k]['median_best'] for k in PEERS if k in sel}
            best_peer = min(peer_vals, key=peer_vals.get) if peer_vals else None
            base = peer_vals[best_peer] if best_peer else float('nan')
            target = TARGETS[(fname, budget)]
            figures.append({'figure': f'{fname} median best @ {budget} evals', 'project': proj,
                            'baseline': base, 'baseline_name': best_peer,
                            'ratio': proj / base if base else None, 'repeats': seeds, 'target': target})
            checks.append({'check': f'{fname}@{budget} <= {target}', 'value': proj,
                           'pass': _within(proj, target)})
            if budget == 5000:
                checks.append({'check': f'{fname}@5000 better than every peer', 'value': proj,
                               'pass': bool(all(proj < v for v in peer_vals.values()))})
            checks += [{'check': f'[{k}] {fname}@{budget} <= {target}', 'value': sel[k]['median_best'],
                        'pass': _within(sel[k]['median_best'], target)} for k in OURS]
    return figures, checks


def _overhead(rows: list[dict], runners: dict, seeds: int) -> tuple[dict, dict]:
    """The overhead figure (project vs the fastest peer) and its check."""
    def med(k: str) -> float:
        return float(np.median([r['median_overhead_us_per_eval'] for r in rows if r['optimizer'] == k]))
    over_proj = med(PROJECT)
    peer_over = {k: med(k) for k in PEERS if k in runners}
    fastest = min(peer_over, key=peer_over.get) if peer_over else None
    fig = {'figure': 'optimiser overhead per evaluation [us]', 'project': over_proj,
           'baseline': peer_over.get(fastest), 'baseline_name': fastest,
           'ratio': over_proj / peer_over[fastest] if fastest else None, 'repeats': seeds,
           'target': OVERHEAD_TARGET_US}
    check = {'check': f'overhead < {OVERHEAD_TARGET_US} us/eval', 'value': over_proj,
             'pass': over_proj < OVERHEAD_TARGET_US}
    print()
    print('overhead us/eval (median): ' + ', '.join(f'{k}: {med(k):.2f}' for k in runners))
    return fig, check


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument('--quick', action='store_true', help='3 seeds instead of 10')
    ap.add_argument('--seeds', type=int, default=None, help='seeds (repeats) per optimiser and budget')
    ap.add_argument('--out', default=str(ROOT / 'benchmarks' / 'results' / 'abc.json'), help='result file')
    args = ap.parse_args(argv)
    seeds = args.seeds or (3 if args.quick else 10)
    budgets = (5000, 50000)
    warnings.filterwarnings('ignore')
    import logging
    logging.disable(logging.WARNING)

    peers_ok = _check_peers()
    runners = {k: (lambda fn, b, n, s, cfg=cfg: run_ours(cfg, fn, b, n, s)) for k, cfg in OURS.items()}
    runners.update({k: v for k, v in PEERS.items() if not peers_ok[k]})
    t0 = time.perf_counter()
    rows = _measure(runners, budgets, seeds)
    elapsed = time.perf_counter() - t0
    figures, checks = _quality(rows, runners, budgets, seeds)
    fig, check = _overhead(rows, runners, seeds)
    figures.append(fig)
    checks.append(check)
    print()
    for c in checks:
        print(f'  [{"PASS" if c["pass"] else "FAIL"}] {c["check"]}: {c["value"]:.4g}')
    print(f'\nbench time {elapsed:.0f} s')

    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps({
        'name': 'abc', 'project_config': PROJECT, 'configs': OURS,
        'date': time.strftime('%Y-%m-%dT%H:%M:%SZ', time.gmtime()),
        'machine': runtime.machine(), 'peer_versions': versions(),
        'peers_unavailable': {k: v for k, v in peers_ok.items() if v},
        'bounds': {'rastrigin10': [-5.12, 5.12], 'rosenbrock10': [-30.0, 30.0]},
        'repeats': seeds, 'figures': figures, 'checks': checks, 'rows': rows, 'elapsed_s': elapsed,
    }, indent=1) + '\n')
    print(f'wrote {out}')
    return 0


if __name__ == '__main__':
    sys.exit(main())

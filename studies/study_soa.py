#!/usr/bin/env python3
"""Study: the model evaluator's batch loop in structure-of-arrays layout, candidates innermost.

A copy of ``ehss_controller.closed_loop._run_batch`` (no delay, no estimate traces: the tuner's path)
where each thread takes a block of candidates and runs the *tick* loop outside and the *candidate* loop
inside, the plant states in (4, block) arrays and the traces tick-major (n+1, N); the per-candidate work
calls the same jitted kernels (``measure``, ``laws.control_step``, ``model._advance``), so every
objective is bit for bit the present evaluator's. Measured against ``simulate_batch`` on the same
candidates, alternating, process CPU time and wall time. Writes studies/results/study_soa.json.

    studies/study_soa.py [--episodes 25] [--duration 20] [--repeats 3] [--block 8]
"""

from __future__ import annotations

import argparse
import math
import sys
import time
from pathlib import Path

import numba
import numpy as np

from ehss_controller import laws
from ehss_controller.closed_loop import DIVERGENCE_POSITION, _random_streams, paper_step_plant, simulate_batch
from ehss_controller.objective import objective
from ehss_controller.reference import DEFAULT_REFERENCE, evaluate
from ehss_lab.bench import Run, figure, figure_table, median
from ehss_plant import model as pm

ROOT = Path(__file__).resolve().parents[1]


@numba.njit(cache=True, parallel=True)
def run_batch_soa(law, G, C0, nominal, p, x0, ref, D, noise, dt, pos_t, U_t, block):
    """Candidates in blocks (prange over blocks); inside a block: ticks outside, candidates inside."""
    N = G.shape[0]
    n1 = ref.shape[0]
    nn = noise.shape[1]
    nd = D.shape[1]
    nb = (N + block - 1) // block
    for b in numba.prange(nb):
        lo = b * block
        hi = min(N, lo + block)
        w = hi - lo
        X = np.empty((4, w))
        alive = np.ones(w, dtype=np.bool_)
        CS = C0[lo:hi].copy()
        H = np.zeros(w)   # carried integrator steps
        for j in range(w):
            X[0, j], X[1, j], X[2, j], X[3, j] = x0[0], x0[1], x0[2], x0[3]
        meas = np.empty(3)
        xv = np.empty(4)
        for k in range(n1):
            for j in range(w):
                m = lo + j
                if not alive[j]:
                    pos_t[k, m] = math.nan
                    U_t[k, m] = math.nan
                    continue
                xv[0], xv[1], xv[2], xv[3] = X[0, j], X[1, j], X[2, j], X[3, j]
                meas[0], meas[1], meas[2] = pm.measure(xv, noise[m, k % nn], p)
                u, _ = laws.control_step(law, meas, ref[k], G[m], CS[j], nominal, dt)
                pos_t[k, m] = meas[0]
                U_t[k, m] = u
                if k + 1 < n1:
                    y1, y2, y3, y4, _, _, _, H[j] = pm._advance(X[0, j], X[1, j], X[2, j], X[3, j], u, k * dt,
                                                                dt, p, D[m, k % nd], H[j])
                    X[0, j], X[1, j], X[2, j], X[3, j] = y1, y2, y3, y4
                    if not (math.isfinite(y1) and math.isfinite(y2) and math.isfinite(y3)
                            and abs(y3) <= DIVERGENCE_POSITION):
                        alive[j] = False


def soa_objectives(G: np.ndarray, plant, duration: float, seed: int, block: int) -> np.ndarray:
    lid = laws.law_id('backstepping')
    n = int(round(duration / plant.dt))
    t = np.arange(n + 1) * plant.dt
    ref4 = evaluate(DEFAULT_REFERENCE, t)
    ref = np.ascontiguousarray(ref4.T)
    seeds = np.full(G.shape[0], seed, dtype=np.int64)
    D, noise = _random_streams(plant, n, seeds)
    nominal = laws.nominal_vector(pm.PlantParams(), laws.DEFAULT_CURRENT_LIMIT)
    C0 = np.zeros((G.shape[0], laws.CSTATE_SIZE))
    pos_t = np.empty((n + 1, G.shape[0]))
    U_t = np.empty((n + 1, G.shape[0]))
    run_batch_soa(lid, np.ascontiguousarray(G), C0, nominal, plant.pack(), plant.initial_state(), ref, D,
                  noise, plant.dt, pos_t, U_t, int(block))
    e1 = np.ascontiguousarray(pos_t.T) - ref4[0]
    return objective(t, e1, np.ascontiguousarray(U_t.T))


def present_objectives(G: np.ndarray, plant, duration: float, seed: int) -> np.ndarray:
    tr = simulate_batch('backstepping', G, plant, duration=duration, seeds=seed, record_estimates=False)
    return objective(tr.t, tr.e1, tr.u)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument('--episodes', type=int, default=25)
    ap.add_argument('--duration', type=float, default=20.0)
    ap.add_argument('--repeats', type=int, default=3)
    ap.add_argument('--block', type=int, default=8)
    ap.add_argument('--out', default=str(ROOT / 'studies' / 'results' / 'study_soa.json'))
    args = ap.parse_args(argv)
    plant = paper_step_plant()
    rng = np.random.default_rng(0)
    X = np.c_[rng.uniform(9.0, 16.0, args.episodes), 10 ** rng.uniform(-10, -7, args.episodes)]
    base = laws.gain_vector('backstepping')
    names = laws.gain_names('backstepping')
    G = np.repeat(base[None, :], args.episodes, axis=0)
    G[:, names.index('lambda')] = X[:, 0]
    G[:, names.index('gamma1')] = X[:, 1]
    run = Run('study_soa', args.out)
    soa_objectives(G[:2], plant, 0.01, 0, args.block)  # compile / cache load
    present_objectives(G[:2], plant, 0.01, 0)
    ws, wp, cs, cp, diff = [], [], [], [], []
    for r in range(args.repeats):
        t, c = time.perf_counter(), time.process_time()
        a = present_objectives(G, plant, args.duration, 0)
        wp.append(time.perf_counter() - t)
        cp.append(time.process_time() - c)
        t, c = time.perf_counter(), time.process_time()
        b = soa_objectives(G, plant, args.duration, 0, args.block)
        ws.append(time.perf_counter() - t)
        cs.append(time.process_time() - c)
        same = np.array_equal(a, b)
        diff.append(float(np.max(np.abs(a - b) / np.abs(a))))
        print(f'repeat {r + 1}: present {wp[-1]:.2f} s wall {cp[-1]:.2f} s CPU; SoA {ws[-1]:.2f} s wall '
              f'{cs[-1]:.2f} s CPU; equal bit for bit: {same} (max rel diff {diff[-1]:.2e})', flush=True)
    figs = [figure(f'SoA batch loop, {args.episodes} episodes of {args.duration:g} s, CPU time', None, 's',
                   'present evaluator (simulate_batch), same run', None, repeats=args.repeats, samples=cs,
                   baseline_samples=cp),
            figure('SoA batch loop, wall time', None, 's', 'present evaluator, same run', None,
                   repeats=args.repeats, samples=ws, baseline_samples=wp)]
    print('\n' + figure_table(figs))
    run.write({'figures': figs, 'max_rel_diff': max(diff), 'block': args.block, 'median_cpu_ratio':
               median(cs) / median(cp)})
    return 0


if __name__ == '__main__':
    sys.exit(main())

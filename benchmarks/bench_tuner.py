#!/usr/bin/env python3
"""Benchmark: the paper's whole ABC run on the model evaluator, next to a solve_ivp-based evaluation.

- project: ``ModelEvaluator`` (numba kernel of the plant + control law, a whole ABC phase per batch,
  ``prange`` over the cores) running the paper's tuning run: colony 50 (25 food sources), 100 cycles,
  20 s episodes at 1 kHz control, lambda in [9, 16], gamma1 in [1e-10, 1e-7] (log), r = 0.2 m step,
  d = 0.1 m/s.  Wall time of the whole run (target < 60 s on 2 vCPU) and per episode.
- baseline (same run): the same episode evaluated with ``scipy.integrate.solve_ivp`` (RK45, rtol 1e-6)
  integrating ``ehss_plant.model.derivative`` between the 1 kHz control ticks, the control law called
  from Python each tick; timed on the first ``--ivp-seconds`` of the episode and scaled per simulated
  second; its objective on that window is compared with the model's.
Writes benchmarks/results/tuner.json.

    benchmarks/bench_tuner.py            # the whole paper run (~40-60 s) + baseline
    benchmarks/bench_tuner.py --quick    # 10 cycles
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]

from ehss_controller import laws  # noqa: E402
from ehss_controller.closed_loop import paper_step_plant  # noqa: E402
from ehss_controller.objective import objective  # noqa: E402
from ehss_controller.reference import DEFAULT_REFERENCE, evaluate  # noqa: E402
from ehss_lab import runtime  # noqa: E402
from ehss_plant import model as pm  # noqa: E402
from ehss_tuner.abc import ABC  # noqa: E402
from ehss_tuner.episodes import EpisodeSpec, gain_matrix  # noqa: E402
from ehss_tuner.evaluators import ModelEvaluator  # noqa: E402

NAMES = ['lambda', 'gamma1']
LOWER, UPPER = [9.0, 1e-10], [16.0, 1e-7]


def ivp_episode(gains_row: np.ndarray, duration: float, plant) -> tuple[float, float, int]:
    """(objective, wall seconds, rhs calls) of one episode with solve_ivp between control ticks."""
    from scipy.integrate import solve_ivp
    p = plant.pack()
    dt = plant.dt
    n = int(round(duration / dt))
    t = np.arange(n + 1) * dt
    ref = np.ascontiguousarray(evaluate(DEFAULT_REFERENCE, t).T)
    nominal = laws.nominal_vector(pm.PlantParams(), laws.DEFAULT_CURRENT_LIMIT)
    cs = laws.init_cstate()
    g = np.ascontiguousarray(gains_row, dtype=float)
    lid = laws.law_id('backstepping')
    x = plant.initial_state().astype(float)
    zero = np.zeros(3)
    pos = np.empty(n + 1)
    U = np.empty(n + 1)
    meas = np.empty(3)
    nfev = 0
    t0 = time.perf_counter()
    for k in range(n + 1):
        a, b, c = pm.measure(x, zero, p)
        meas[0], meas[1], meas[2] = a, b, c
        u, _ = laws.control_step(lid, meas, ref[k], g, cs, nominal, dt)
        pos[k], U[k] = a, u
        if k < n:
            sol = solve_ivp(lambda tt, xx, u=u: pm.derivative(tt, xx, u, p, 0.0), (k * dt, (k + 1) * dt), x,
                            method='RK45', rtol=1e-6, atol=1e-9)
            nfev += sol.nfev
            x = sol.y[:, -1].copy()
    wall = time.perf_counter() - t0
    return float(objective(t, pos - ref[:, 0], U)), wall, nfev


def table2(n: int, cycles: int) -> int:
    """The paper's Table 2 analogue: n independent runs (seeds 1..n) per phi option, best of each."""
    from ehss_controller.objective import METRIC_NAMES
    spec = EpisodeSpec(law='backstepping', plant=paper_step_plant(), duration=20.0, seed=0)
    ev = ModelEvaluator(NAMES, spec)
    rows = []
    print(f'{"phi":>7s} {"seed":>4s} {"objective":>10s} {"lambda":>9s} {"gamma1":>10s} {"evals":>6s} '
          f'{"rms_e":>8s} {"ss_e":>8s} {"sat":>6s} {"tv_u/s":>8s} {"wall":>6s}')
    for phi_paper in (False, True):
        for seed in range(1, n + 1):
            t = time.perf_counter()
            opt = ABC(LOWER, UPPER, seed=seed, colony_size=50, max_cycles=cycles, log_scale=[False, True],
                      phi_paper=phi_paper)
            res = opt.run(ev)
            wall = time.perf_counter() - t
            m = {k: float(v[0]) for k, v in ev.evaluate(res.x[None, :]).items()}
            rows.append({'phi_paper': phi_paper, 'seed': seed, 'objective': res.f, 'lambda': float(res.x[0]),
                         'gamma1': float(res.x[1]), 'evaluations': res.evaluations, 'wall_s': wall,
                         'metrics': {k: m[k] for k in METRIC_NAMES}})
            print(f'{"[0,1]" if phi_paper else "[-1,1]":>7s} {seed:4d} {res.f:10.6g} {res.x[0]:9.5f} '
                  f'{res.x[1]:10.3g} {res.evaluations:6d} {m["rms_error"]:8.4g} '
                  f'{m["steady_state_error"]:8.4g} '
                  f'{m["saturation_fraction"]:6.3f} {m["tv_u_per_s"]:8.4g} {wall:6.1f}', flush=True)
    out = ROOT / 'benchmarks' / 'results' / 'tuner_table2.json'
    out.parent.mkdir(parents=True, exist_ok=True)
    date = time.strftime('%Y-%m-%dT%H:%M:%SZ', time.gmtime())
    base = dict(zip(laws.gain_names('backstepping'), laws.gain_vector('backstepping').tolist(), strict=True))
    out.write_text(json.dumps({'name': 'tuner_table2', 'date': date, 'machine': machine(), 'cycles': cycles,
                               'fixed_gains': base, 'rows': rows}, indent=1) + '\n')
    print(f'wrote {out}')
    return 0


def machine_limit(gains_row: np.ndarray, plant, *, ticks_per_s: float, ticks_per_cpu_s: float,
                  phase_ticks_per_s: float) -> dict:
    """Per-tick arithmetic (counted replica), the machine's FMA peak (scalar / SIMD ymm / SIMD zmm, 1 core
    and all cores) and what the evaluator reaches, as GFLOP/s and as a fraction of each peak."""
    sys.path.insert(0, str(ROOT / 'benchmarks'))
    import flops_peak

    from ehss_tuner import flops
    work = flops.tick_work('backstepping', gains_row, plant)
    per_tick = work['flops_per_tick']
    peaks = {'default (ymm)': flops_peak.measure_in_subprocess(False),
             'wide (zmm)': flops_peak.measure_in_subprocess(True)}
    cores = os.cpu_count() or 1
    reach = {'ticks_per_s_paper_run': ticks_per_s, 'ticks_per_s_phase': phase_ticks_per_s,
             'ticks_per_cpu_s': ticks_per_cpu_s,
             'gflops_paper_run': ticks_per_s * per_tick / 1e9,
             'gflops_idle_cores_estimate': ticks_per_cpu_s * cores * per_tick / 1e9}
    limits = {  # all cores; per CPU-second x cores (what idle cores give) and best wall of the run
        'scalar_fma': peaks['default (ymm)']['scalar_1_core']['gflops_per_cpu_s'] * cores,
        'simd_ymm_fma': peaks['default (ymm)']['simd_1_core']['gflops_per_cpu_s'] * cores,
        'simd_zmm_fma': peaks['wide (zmm)']['simd_1_core']['gflops_per_cpu_s'] * cores}
    frac = {k: reach['gflops_idle_cores_estimate'] / v for k, v in limits.items()}
    paper_gflop = 5050 * 20001 * per_tick / 1e9
    at_peak = {k: paper_gflop / v for k, v in limits.items()}
    print(f'\nper tick: law {work["law_flops"]:.0f} flops ({work["law_special"]:.0f} special) + plant '
          f'{work["plant_flops_fixed"]:.0f} + {work["plant_flops_per_attempt"]:.0f} x '
          f'{work["attempts_per_tick"]:.3f} attempts = {per_tick:.0f} flops')
    print(f'evaluator: {ticks_per_s:.3g} ticks/s wall ({reach["gflops_paper_run"]:.2f} GFLOP/s), '
          f'{ticks_per_cpu_s:.3g} ticks per CPU-second ({reach["gflops_idle_cores_estimate"]:.2f} GFLOP/s on '
          f'{cores} idle cores)')
    for k, v in limits.items():
        print(f'  peak {k:13s} {v:7.1f} GFLOP/s on {cores} cores: evaluator at {100 * frac[k]:5.2f} %; '
              f'the paper run ({paper_gflop:.0f} GFLOP) would take {at_peak[k]:.1f} s at this peak')
    return {'per_tick': work, 'peaks': peaks, 'limits_gflops_all_cores': limits, 'reach': reach,
            'fraction_of_limit': frac, 'paper_run_gflop': paper_gflop, 'paper_run_s_at_limit': at_peak}


def machine() -> dict:
    import numba

    return {**runtime.machine(), 'numba_threads': numba.get_num_threads()}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument('--quick', action='store_true', help='10 cycles instead of 100')
    ap.add_argument('--cycles', type=int, default=None)
    ap.add_argument('--ivp-seconds', type=float, default=1.0, help='simulated seconds timed with solve_ivp')
    ap.add_argument('--repeats', type=int, default=3, help='repeats of the per-phase timing')
    ap.add_argument('--table2', type=int, default=0, metavar='N',
                    help="instead: repeat the paper's run for seeds 1..N (canonical phi and the paper's phi) "
                         'like its Table 2, write benchmarks/results/tuner_table2.json')
    ap.add_argument('--out', default=str(ROOT / 'benchmarks' / 'results' / 'tuner.json'))
    args = ap.parse_args(argv)
    if args.table2:
        return table2(args.table2, args.cycles or 100)
    cycles = args.cycles or (10 if args.quick else 100)
    plant = paper_step_plant()
    spec = EpisodeSpec(law='backstepping', plant=plant, duration=20.0, seed=0)
    ev = ModelEvaluator(NAMES, spec)
    ev(np.array([[13.5585, 1e-10]]))  # jit warm-up / cache load

    # per-phase timing: 25 episodes x 20 s
    rng = np.random.default_rng(0)
    X = np.c_[rng.uniform(9.0, 16.0, 25), 10 ** rng.uniform(-10, -7, 25)]
    phase = []
    for _ in range(args.repeats):
        t = time.perf_counter()
        ev(X)
        phase.append(time.perf_counter() - t)
    per_episode = float(np.median(phase)) / 25

    # the whole paper run
    opt = ABC(LOWER, UPPER, seed=1, colony_size=50, max_cycles=cycles, log_scale=[False, True])
    load_before = os.getloadavg()
    t, c = time.perf_counter(), time.process_time()
    res = opt.run(ev)
    run_wall, run_cpu = time.perf_counter() - t, time.process_time() - c
    load_after = os.getloadavg()
    scale = 100 / cycles
    print(f'paper run ({cycles} cycles): {res.evaluations} episodes in {run_wall:.1f} s wall, '
          f'{run_cpu:.1f} s CPU '
          f'(load average {load_before[0]:.2f} -> {load_after[0]:.2f}); best objective '
          f'{res.f:.6g} at lambda = {res.x[0]:.6g}, gamma1 = {res.x[1]:.3g}')

    # baseline: solve_ivp on the first ivp-seconds of the best candidate's episode
    G = gain_matrix('backstepping', NAMES, res.x[None, :])[0]
    ivp_episode(G, 0.02, plant)  # warm-up: jit-compile / load derivative and control_step for Python calls
    ivp_obj, ivp_wall, nfev = ivp_episode(G, args.ivp_seconds, plant)
    short = ModelEvaluator(NAMES, EpisodeSpec(law='backstepping', plant=plant, duration=args.ivp_seconds,
                                              seed=0))
    t = time.perf_counter()
    model_short = float(short(res.x[None, :])[0])
    model_short_wall = time.perf_counter() - t
    ivp_per_episode = ivp_wall / args.ivp_seconds * 20.0
    ivp_run = ivp_per_episode * res.evaluations * scale
    run_full = run_wall * scale

    rows = [
        ('paper run wall time [s] (colony 50, 100 cycles, 20 s)', run_full, ivp_run),
        ('per 20 s episode [ms]', per_episode * 1e3, ivp_per_episode * 1e3),
    ]
    print(f'\n{"figure":55s} {"model":>12s} {"solve_ivp":>12s} {"speed-up":>10s}')
    for name, proj, base in rows:
        print(f'{name:55s} {proj:12.4g} {base:12.4g} {base / proj:10.0f}x')
    print(f'objective on the first {args.ivp_seconds:g} s: model {model_short:.10g}, '
          f'solve_ivp {ivp_obj:.10g} '
          f'(rel. diff {abs(model_short - ivp_obj) / abs(ivp_obj):.2e}); solve_ivp {nfev} rhs calls')
    target_ok = run_full < 60.0
    cores = os.cpu_count() or 1
    idle_est = run_cpu * scale / cores  # what the run costs on otherwise idle cores
    print(f'[{"PASS" if target_ok else "FAIL"}] paper run < 60 s: {run_full:.1f} s wall'
          + ('' if cycles == 100 else f' (extrapolated from {cycles} cycles)'))
    print(f'[{"PASS" if idle_est < 60.0 else "FAIL"}] paper run < 60 s on idle cores (CPU time / {cores} '
          f'cores): {idle_est:.1f} s')

    limit = machine_limit(G, plant, ticks_per_s=res.evaluations * 20001 / run_wall,
                          ticks_per_cpu_s=res.evaluations * 20001 / run_cpu,
                          phase_ticks_per_s=25 * 20001 / float(np.median(phase)))
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    base = dict(zip(laws.gain_names('backstepping'), laws.gain_vector('backstepping').tolist(), strict=True))
    out.write_text(json.dumps({
        'name': 'tuner', 'date': time.strftime('%Y-%m-%dT%H:%M:%SZ', time.gmtime()), 'machine': machine(),
        'fixed_gains': base,
        'figures': [
            {'figure': 'paper ABC run wall time [s]', 'project': run_full, 'baseline': ivp_run,
             'baseline_name': 'solve_ivp RK45 per control tick (extrapolated)', 'ratio': run_full / ivp_run,
             'repeats': 1, 'target': 60.0, 'measured_cycles': cycles, 'evaluations': res.evaluations,
             'cpu_s': run_cpu * scale, 'loadavg_before': load_before, 'loadavg_after': load_after,
             'estimate_from_phase_timing_s': per_episode * res.evaluations * scale},
            {'figure': 'one 20 s episode [ms]', 'project': per_episode * 1e3,
             'baseline': ivp_per_episode * 1e3,
             'baseline_name': f'solve_ivp on {args.ivp_seconds:g} s, scaled',
             'ratio': per_episode / ivp_per_episode,
             'repeats': args.repeats, 'phase_times_s': phase},
        ],
        'best': {'objective': res.f, 'lambda': float(res.x[0]), 'gamma1': float(res.x[1]),
                 'stop_reason': res.stop_reason},
        'accuracy': {'window_s': args.ivp_seconds, 'model_objective': model_short, 'ivp_objective': ivp_obj,
                     'rel_diff': abs(model_short - ivp_obj) / abs(ivp_obj), 'model_wall_s': model_short_wall,
                     'ivp_rhs_calls': nfev},
        'pass': {'paper_run_under_60s': bool(target_ok),
                 'paper_run_under_60s_idle_cores': bool(idle_est < 60.0)},
        'idle_core_estimate_s': idle_est,
        'machine_limit': limit,
    }, indent=1) + '\n')
    print(f'wrote {out}')
    return 0


if __name__ == '__main__':
    sys.exit(main())

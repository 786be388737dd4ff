#!/usr/bin/env python3
"""Benchmark: the paper's Table 2 ABC run on the lane-parallel model evaluator, the scalar one as baseline.

Measured in one run (the baseline, ``ModelEvaluator(kernel='scalar')``: ``simulate_batch``'s traces, the
candidates spread over the cores by ``prange``; the project, ``kernel='lanes'``: ``objective_lanes``,
candidates advancing together in SIMD lanes, no traces):

- the paper's Table 2 run (``ehss_controller.experiments.TABLE2``: backstepping_paper, lambda in [9, 16],
  gamma1 in [1e-10, 1e-7] log, colony 50, seed 1, the 0.2 m step with d = 0.1 m/s, 20 s at 1 kHz) for
  ``--cycles`` cycles on both evaluators: wall and CPU time, extrapolated to the paper's 100 cycles (5,050
  episodes) per episode, and every cycle's best value and point (the ABC history) compared bit for bit;
- CPU ms per 20 s episode inside a 25-candidate phase (Table 2's law and the smooth default law
  ``backstepping``), lanes against scalar, medians of ``--repeats`` (the two kernels interleaved);
- the plant integrator's step attempts per tick (``objective_lanes``' counts) on both laws;
- the arithmetic per tick (``ehss_tuner.flops``, counted replica) and the machine's FMA peaks
  (``benchmarks/flops_peak.py``, measured in the same run): the fraction of the scalar and SIMD peaks the
  evaluators reach per CPU-second;
- the solve_ivp accuracy check of the smooth law (``--ivp-seconds``; 0 skips it).
Writes benchmarks/results/tuner.json. Targets (issue 22): Table 2 run <= 30 s wall on 2 vCPUs, one Table 2
episode <= 12 ms CPU in a 25-candidate phase, the smooth law not slower than the scalar evaluator.

    benchmarks/bench_tuner.py                 # 10 cycles (~525 episodes per evaluator; a few minutes)
    benchmarks/bench_tuner.py --cycles 100    # the paper's whole run on both evaluators
    benchmarks/bench_tuner.py --table2 8      # Table 2 analogue (seeds 1..8, both phi), lanes only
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
from ehss_controller.experiments import TABLE2  # noqa: E402
from ehss_controller.objective import objective  # noqa: E402
from ehss_controller.reference import DEFAULT_REFERENCE, evaluate  # noqa: E402
from ehss_lab import runtime  # noqa: E402
from ehss_plant import model as pm  # noqa: E402
from ehss_tuner.abc import ABC  # noqa: E402
from ehss_tuner.episodes import EpisodeSpec, gain_matrix  # noqa: E402
from ehss_tuner.evaluators import ModelEvaluator  # noqa: E402

NAMES = list(TABLE2.names)
LOWER, UPPER = list(TABLE2.lower), list(TABLE2.upper)
#: the paper's run: colony/2 initial food sources + 100 cycles x colony
PAPER_EPISODES = TABLE2.colony // 2 + TABLE2.cycles * TABLE2.colony
KERNELS_MEASURED = ('lanes', 'scalar')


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
    spec = table2_spec()
    ev = ModelEvaluator(NAMES, spec)
    rows = []
    print(f'{"phi":>7s} {"seed":>4s} {"objective":>10s} {"lambda":>9s} {"gamma1":>10s} {"evals":>6s} '
          f'{"rms_e":>8s} {"ss_e":>8s} {"sat":>6s} {"tv_u/s":>8s} {"wall":>6s}')
    for phi_paper in (False, True):
        for seed in range(1, n + 1):
            t = time.perf_counter()
            opt = ABC(LOWER, UPPER, seed=seed, colony_size=TABLE2.colony, max_cycles=cycles,
                      log_scale=list(TABLE2.log_scale),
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
    out.write_text(json.dumps({'name': 'tuner_table2', 'date': date, 'machine': machine(), 'cycles': cycles,
                               'law': TABLE2.law, 'fixed_gains': table2_base(), 'rows': rows},
                              indent=1) + '\n')
    print(f'wrote {out}')
    return 0


def table2_spec(duration: float = 20.0) -> EpisodeSpec:
    """The episode of Table 2's ABC run (the law with its fixed gains, the experiment's plant and
    reference), as ``tools/ehss reproduce`` builds it."""
    from ehss_lab import reproduce
    return reproduce.spec_for(TABLE2.law, TABLE2.experiment, duration, table2_base())


def table2_base() -> dict:
    return dict(zip(laws.gain_names(TABLE2.law), laws.gain_vector(TABLE2.law, TABLE2.base_gains).tolist(),
                    strict=True))


def phase_points(n: int = 25, seed: int = 0) -> np.ndarray:
    """``n`` candidates drawn uniformly in Table 2's box (gamma1 log-uniform): one ABC phase."""
    rng = np.random.default_rng(seed)
    lam = rng.uniform(LOWER[0], UPPER[0], n)
    return np.c_[lam, 10 ** rng.uniform(np.log10(LOWER[1]), np.log10(UPPER[1]), n)]


def timed(fn) -> tuple[object, float, float]:
    """(result, wall s, CPU s of this process, all threads)."""
    t, c = time.perf_counter(), time.process_time()
    out = fn()
    return out, time.perf_counter() - t, time.process_time() - c


def phase_timing(spec: EpisodeSpec, X: np.ndarray, repeats: int) -> dict:
    """Both evaluators on one phase of candidates, interleaved ``repeats`` times: wall and CPU per episode
    (medians), the objectives compared bit for bit."""
    evs = {k: ModelEvaluator(NAMES, spec, kernel=k) for k in KERNELS_MEASURED}
    for ev in evs.values():
        ev(X[:2])   # jit warm-up / cache load
    walls: dict[str, list] = {k: [] for k in evs}
    cpus: dict[str, list] = {k: [] for k in evs}
    vals = {}
    for _ in range(repeats):
        for k, ev in evs.items():
            f, w, c = timed(lambda ev=ev: ev(X))
            walls[k].append(w)
            cpus[k].append(c)
            vals[k] = f
    m = X.shape[0]
    out = {k: {'wall_ms_per_episode': 1e3 * float(np.median(walls[k])) / m,
               'cpu_ms_per_episode': 1e3 * float(np.median(cpus[k])) / m,
               'wall_s': walls[k], 'cpu_s': cpus[k]} for k in evs}
    out['episodes'] = m
    out['bit_for_bit'] = bool(np.array_equal(vals['lanes'], vals['scalar']))
    return out


def attempts(spec: EpisodeSpec, X: np.ndarray) -> dict:
    """The plant integrator's attempts / rejections per tick over the phase (objective_lanes' counts)."""
    from ehss_controller.lanes import objective_lanes
    G = gain_matrix(spec.law, NAMES, X, spec.base_gains)
    r = objective_lanes(spec.law, G, spec.resolved_plant(), spec.reference or None, spec.duration,
                        spec.control_rate_hz, spec.scenario_seed(),
                        command_delay_ticks=spec.command_delay_ticks)
    ticks = spec.ticks()
    a = r['attempts'] / ticks
    return {'attempts_per_tick_mean': float(a.mean()), 'attempts_per_tick_min': float(a.min()),
            'attempts_per_tick_max': float(a.max()),
            'rejected_per_tick_mean': float((r['rejected'] / ticks).mean()),
            'forced_total': int(r['forced'].sum())}


def group_sweep(spec: EpisodeSpec, X: np.ndarray, groups: list[int], repeats: int) -> dict:
    """CPU ms per episode of the lane-parallel evaluator on one phase for several lanes-per-group settings
    (``objective_lanes(group=...)``; 0 = ``default_group``), medians of ``repeats``; objectives checked equal
    to the default's bit for bit."""
    from ehss_controller.lanes import default_group, objective_lanes
    G = gain_matrix(spec.law, NAMES, X, spec.base_gains)

    def run(g):
        return objective_lanes(spec.law, G, spec.resolved_plant(), spec.reference or None, spec.duration,
                               spec.control_rate_hz, spec.scenario_seed(),
                               command_delay_ticks=spec.command_delay_ticks, group=g or None)['objective']
    ref = run(None)
    out = {'default_group': default_group(X.shape[0]), 'rows': []}
    for g in groups:
        cpus, walls, same = [], [], True
        for _ in range(repeats):
            f, w, c = timed(lambda g=g: run(g))
            cpus.append(c)
            walls.append(w)
            same = same and bool(np.array_equal(f, ref))
        out['rows'].append({'group': g or out['default_group'],
                            'cpu_ms_per_episode': 1e3 * float(np.median(cpus)) / X.shape[0],
                            'wall_ms_per_episode': 1e3 * float(np.median(walls)) / X.shape[0],
                            'bit_for_bit': same})
    return out


def abc_run(spec: EpisodeSpec, kernel: str, cycles: int) -> dict:
    from ehss_lab.reproduce import history_of
    ev = ModelEvaluator(NAMES, spec, kernel=kernel)
    ev(phase_points(2))   # warm-up
    opt = ABC(LOWER, UPPER, seed=1, colony_size=TABLE2.colony, max_cycles=cycles,
              log_scale=list(TABLE2.log_scale))
    load_before = os.getloadavg()
    res, wall, cpu = timed(lambda: opt.run(ev))
    n = res.evaluations
    return {'kernel': kernel, 'cycles': cycles, 'evaluations': int(n), 'wall_s': wall, 'cpu_s': cpu,
            'wall_ms_per_episode': 1e3 * wall / n, 'cpu_ms_per_episode': 1e3 * cpu / n,
            'paper_run_wall_s': wall / res.evaluations * PAPER_EPISODES,
            'paper_run_cpu_s': cpu / res.evaluations * PAPER_EPISODES,
            'best': {'objective': float(res.f), 'lambda': float(res.x[0]), 'gamma1': float(res.x[1])},
            'history': history_of(res), 'loadavg_before': load_before, 'loadavg_after': os.getloadavg()}


def machine_limit(law: str, gains_row: np.ndarray, plant, cpu_ms: dict[str, float]) -> dict:
    """Per-tick arithmetic (counted replica), the machine's FMA peaks (scalar / 256-bit / 512-bit, per
    CPU-second of one core) and the fraction of each the evaluators reach per CPU-second."""
    sys.path.insert(0, str(ROOT / 'benchmarks'))
    import flops_peak

    from ehss_tuner import flops
    work = flops.tick_work(law, gains_row, plant)
    per_tick = work['flops_per_tick']
    peaks = {'default (ymm)': flops_peak.measure_in_subprocess(False),
             'wide (zmm)': flops_peak.measure_in_subprocess(True)}
    limits = {  # GFLOP/s per CPU-second of one core (best of 3: what the core gives when not shared)
        'scalar_fma': peaks['default (ymm)']['scalar_1_core']['gflops_per_cpu_s'],
        'simd_default_fma': peaks['default (ymm)']['simd_1_core']['gflops_per_cpu_s'],
        'simd_wide_fma': peaks['wide (zmm)']['simd_1_core']['gflops_per_cpu_s']}
    ticks = 20001
    reach = {k: ticks * per_tick / (ms * 1e-3) / 1e9 for k, ms in cpu_ms.items()}   # GFLOP per CPU-second
    frac = {k: {p: reach[k] / v for p, v in limits.items()} for k in reach}
    cores = os.cpu_count() or 1
    paper_gflop = PAPER_EPISODES * ticks * per_tick / 1e9
    at_peak = {p: paper_gflop / (v * cores) for p, v in limits.items()}
    print(f'\nper tick ({law}): law {work["law_flops"]:.0f} flops ({work["law_special"]:.0f} special) '
          f'+ plant '
          f'{work["plant_flops_fixed"]:.0f} + {work["plant_flops_per_attempt"]:.0f} x '
          f'{work["attempts_per_tick"]:.3f} attempts = {per_tick:.0f} flops')
    fma = peaks['default (ymm)']['fma_instructions']['simd'], peaks['wide (zmm)']['fma_instructions']['simd']
    print(f'FMA peak per core (CPU {peaks["default (ymm)"]["cpu_name"]}; SIMD code: default {fma[0]}, '
          f'wide {fma[1]}):')
    for p, v in limits.items():
        print(f'  {p:17s} {v:7.2f} GFLOP/s; paper run ({paper_gflop:.0f} GFLOP) at this peak on {cores} '
              f'cores: {at_peak[p]:.1f} s; lanes {100 * frac["lanes"][p]:5.2f} %, '
              f'scalar {100 * frac["scalar"][p]:5.2f} %')
    return {'law': law, 'per_tick': work, 'peaks': peaks, 'limits_gflops_per_core': limits,
            'reach_gflops_per_cpu_s': reach, 'fraction_of_limit': frac, 'paper_run_gflop': paper_gflop,
            'paper_run_s_at_limit_all_cores': at_peak}


def machine() -> dict:
    import numba

    return {**runtime.machine(), 'numba_threads': numba.get_num_threads()}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument('--cycles', type=int, default=10,
                    help="ABC cycles of the Table 2 run on each evaluator (default 10; the paper's run: 100)")
    ap.add_argument('--quick', action='store_true', help='2 cycles, 1 repeat, no solve_ivp check')
    ap.add_argument('--ivp-seconds', type=float, default=0.5,
                    help='simulated seconds of the solve_ivp accuracy check (0: skip)')
    ap.add_argument('--repeats', type=int, default=3, help='repeats of the per-phase timing (median)')
    ap.add_argument('--groups', default='1,4,8,0,25',
                    help='lanes per group to time on the Table 2 phase, comma-separated (0: the default)')
    ap.add_argument('--table2', type=int, default=0, metavar='N',
                    help="instead: repeat the paper's run for seeds 1..N (canonical phi and the paper's phi) "
                         'like its Table 2, write benchmarks/results/tuner_table2.json')
    ap.add_argument('--out', default=str(ROOT / 'benchmarks' / 'results' / 'tuner.json'))
    args = ap.parse_args(argv)
    if args.table2:
        return table2(args.table2, args.cycles if '--cycles' in (argv or sys.argv) else 100)
    if args.quick:
        args.cycles, args.repeats, args.ivp_seconds = 2, 1, 0.0
    if args.cycles < 1 or args.repeats < 1:
        ap.error('--cycles and --repeats must be >= 1')
    load_start = os.getloadavg()
    t_start = time.perf_counter()
    print(f'load average {load_start[0]:.2f} {load_start[1]:.2f} {load_start[2]:.2f}; '
          f'{machine()["numba_threads"]} numba threads', flush=True)
    spec = table2_spec()
    smooth = EpisodeSpec(law='backstepping', plant=paper_step_plant(), duration=20.0, seed=0)
    X = phase_points()

    # 1. one phase of 25 candidates, both laws, both kernels (interleaved)
    phases = {}
    for name, sp in (('table2', spec), ('smooth', smooth)):
        phases[name] = phase_timing(sp, X, args.repeats)
        phases[name].update(attempts(sp, X))
        ph = phases[name]
        print(f'{name:7s} phase: lanes {ph["lanes"]["cpu_ms_per_episode"]:.1f} ms CPU '
              f'({ph["lanes"]["wall_ms_per_episode"]:.1f} wall), scalar '
              f'{ph["scalar"]["cpu_ms_per_episode"]:.1f} ms CPU ({ph["scalar"]["wall_ms_per_episode"]:.1f} '
              f'wall) per episode; {ph["attempts_per_tick_mean"]:.2f} attempts/tick; '
              f'bit for bit: {ph["bit_for_bit"]}', flush=True)

    groups = group_sweep(spec, X, [int(g) for g in args.groups.split(',') if g.strip()], args.repeats)
    print('lanes per group (Table 2 phase): ' + ', '.join(
        f'{r["group"]}: {r["cpu_ms_per_episode"]:.1f} ms CPU' for r in groups['rows']), flush=True)

    # 2. the Table 2 ABC run on both evaluators
    runs = {}
    for k in KERNELS_MEASURED:
        runs[k] = abc_run(spec, k, args.cycles)
        r = runs[k]
        print(f'Table 2 run, {args.cycles} cycles, {k:6s}: {r["evaluations"]} episodes in '
              f'{r["wall_s"]:.1f} s wall, {r["cpu_s"]:.1f} s CPU (load {r["loadavg_before"][0]:.2f} -> '
              f'{r["loadavg_after"][0]:.2f}); '
              f'best {r["best"]["objective"]:.6g} at lambda {r["best"]["lambda"]:.6g}, '
              f'gamma1 {r["best"]["gamma1"]:.3g}', flush=True)
    same = (runs['lanes']['history'] == runs['scalar']['history']
            and runs['lanes']['best'] == runs['scalar']['best'])
    print(f'every cycle\'s best value and point, lanes == scalar bit for bit: {same}')

    # 3. the arithmetic and the machine's peak (Table 2's law at the run's best point)
    best = np.array([[runs['lanes']['best']['lambda'], runs['lanes']['best']['gamma1']]])
    G = gain_matrix(spec.law, NAMES, best, spec.base_gains)[0]
    limit = machine_limit(spec.law, G, spec.resolved_plant(),
                          {k: phases['table2'][k]['cpu_ms_per_episode'] for k in KERNELS_MEASURED})

    # 4. accuracy of the smooth law against solve_ivp
    accuracy = None
    if args.ivp_seconds > 0:
        plant = smooth.resolved_plant()
        Gs = gain_matrix('backstepping', NAMES, X[:1])[0]
        ivp_episode(Gs, 0.02, plant)  # warm-up
        ivp_obj, ivp_wall, nfev = ivp_episode(Gs, args.ivp_seconds, plant)
        short = ModelEvaluator(NAMES, EpisodeSpec(law='backstepping', plant=plant, duration=args.ivp_seconds,
                                                  seed=0))
        model_short = float(short(X[:1])[0])
        accuracy = {'law': 'backstepping', 'window_s': args.ivp_seconds, 'model_objective': model_short,
                    'ivp_objective': ivp_obj, 'rel_diff': abs(model_short - ivp_obj) / abs(ivp_obj),
                    'ivp_ms_per_20s_episode': ivp_wall / args.ivp_seconds * 20.0 * 1e3, 'ivp_rhs_calls': nfev}
        print(f'solve_ivp check ({args.ivp_seconds:g} s, backstepping): model {model_short:.10g}, solve_ivp '
              f'{ivp_obj:.10g} (rel. diff {accuracy["rel_diff"]:.2e}); solve_ivp '
              f'{accuracy["ivp_ms_per_20s_episode"] / 1e3:.1f} s per 20 s episode')

    lanes, scalar = runs['lanes'], runs['scalar']
    t2, sm = phases['table2'], phases['smooth']
    cores = os.cpu_count() or 1
    rows = [
        (f'Table 2 run, {args.cycles} cycles: wall [s]', lanes['wall_s'], scalar['wall_s'], None),
        ('Table 2 run, 100 cycles (5,050 ep.): wall [s], extrapolated', lanes['paper_run_wall_s'],
         scalar['paper_run_wall_s'], 30.0),
        (f'  same, CPU s / {cores} cores (idle-core estimate)', lanes['paper_run_cpu_s'] / cores,
         scalar['paper_run_cpu_s'] / cores, 30.0),
        ('Table 2 episode in a 25-phase: CPU [ms]', t2['lanes']['cpu_ms_per_episode'],
         t2['scalar']['cpu_ms_per_episode'], 12.0),
        ('Table 2 episode in a 25-phase: wall [ms]', t2['lanes']['wall_ms_per_episode'],
         t2['scalar']['wall_ms_per_episode'], None),
        ('smooth law episode in a 25-phase: CPU [ms]', sm['lanes']['cpu_ms_per_episode'],
         sm['scalar']['cpu_ms_per_episode'], None),
        ('smooth law episode in a 25-phase: wall [ms]', sm['lanes']['wall_ms_per_episode'],
         sm['scalar']['wall_ms_per_episode'], None),
    ]
    print(f'\n{"figure":60s} {"lanes":>10s} {"scalar":>10s} {"scalar/lanes":>12s} {"target":>8s}')
    for name, a, b, tgt in rows:
        print(f'{name:60s} {a:10.4g} {b:10.4g} {b / a:12.2f} {"" if tgt is None else f"<= {tgt:g}":>8s}')
    print(f'attempts per tick: Table 2 {t2["attempts_per_tick_mean"]:.2f} '
          f'(rejected {t2["rejected_per_tick_mean"]:.2f}), '
          f'smooth {sm["attempts_per_tick_mean"]:.2f} (rejected {sm["rejected_per_tick_mean"]:.2f})')
    fr = limit['fraction_of_limit']['lanes']
    print(f'lanes on Table 2: {100 * fr["scalar_fma"]:.2f} % of the scalar FMA peak, '
          f'{100 * fr["simd_default_fma"]:.2f} % of the default SIMD peak, {100 * fr["simd_wide_fma"]:.2f} % '
          f'of the wide SIMD peak (per CPU-second)')
    checks = {
        'table2_bit_for_bit_history': bool(same),
        'phase_bit_for_bit': bool(t2['bit_for_bit'] and sm['bit_for_bit']),
        'table2_run_under_30s_wall': bool(lanes['paper_run_wall_s'] <= 30.0),
        'table2_run_under_30s_idle_cores': bool(lanes['paper_run_cpu_s'] / cores <= 30.0),
        'table2_episode_under_12ms_cpu': bool(t2['lanes']['cpu_ms_per_episode'] <= 12.0),
        'smooth_not_slower': bool(sm['lanes']['cpu_ms_per_episode'] <= sm['scalar']['cpu_ms_per_episode']),
    }
    for k, v in checks.items():
        print(f'[{"PASS" if v else "FAIL"}] {k}')
    load_end = os.getloadavg()
    print(f'load average {load_start[0]:.2f} -> {load_end[0]:.2f}; '
          f'bench {time.perf_counter() - t_start:.0f} s')
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps({
        'name': 'tuner', 'date': time.strftime('%Y-%m-%dT%H:%M:%SZ', time.gmtime()), 'machine': machine(),
        'loadavg_start': load_start, 'loadavg_end': load_end, 'repeats': args.repeats,
        'table2': {'law': TABLE2.law, 'fixed_gains': table2_base(), 'names': NAMES, 'lower': LOWER,
                   'upper': UPPER, 'colony': TABLE2.colony, 'seed': 1, 'experiment': TABLE2.experiment},
        'figures': [{'figure': name, 'project': a, 'baseline': b, 'baseline_name': 'scalar evaluator',
                     'ratio': a / b, 'target': tgt} for name, a, b, tgt in rows],
        'phase': phases, 'groups': groups, 'abc_runs': runs, 'checks': checks, 'accuracy': accuracy,
        'machine_limit': limit,
    }, indent=1) + '\n')
    print(f'wrote {out}')
    return 0 if same and checks['phase_bit_for_bit'] else 1


if __name__ == '__main__':
    sys.exit(main())

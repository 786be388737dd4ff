#!/usr/bin/env python3
"""Delay and current-limit robustness of the laws at the 1 kHz card rate (studies/results/delay.json).

Grid: the paper's four references (``ehss_controller.experiments``) x command delay 0, 1, 2 plant ticks
(``closed_loop.simulate_batch(command_delay_ticks=...)``: the command answering state k reaches the valve
at tick k + delay, which is what a realtime run whose answers miss deadlines sees) x velocity disturbance
d = 0 and 0.1 m/s x controller current limit 10, 20, 50 mA; 20 s episodes, plant = Table 1 + contact load.

Per law and grid point: objective (5.1), steady-state error, share of steady-state ticks at the current
limit, TV(u) in steady state. The baseline of a grid point is the best (lowest objective) of SMC and PID
with their shipped defaults and with the per-reference ABC gains of the 1 kHz study
(studies/study_backstepping_dt.py, tuned at delay 0 and 10 mA). Acceptance of ``backstepping_dt``: smooth
(no steady-state tick at the limit, TV_ss <= 1.05 TV_ss(SMC default) + 1e-6 A/s) and objective within
2x the baseline at every grid point; of ``backstepping``: settles (steady-state error < 1 mm on the steps)
and no steady-state tick at the limit at every grid point.

``--tune``: the shipped ``backstepping_dt`` gains, by ABC (canonical, model evaluator kernels) minimising
the worst ratio J/J_baseline (+ penalties for steady-state saturation and chatter) over the grid's
corners (delay 0 and 2, limits 10 and 50 mA, both d, four references); the grid is then evaluated with
the tuned gains, which are printed rounded for the GAIN_TABLE defaults (the shipped params files follow
from the table: ``python -m ehss_controller.gain_files``). Always: a small ABC run of ``backstepping_dt``
through ``ehss_tuner.evaluators.ModelEvaluator`` with ``EpisodeSpec.command_delay_ticks = 2`` (tuning for
a delay).

``jitter``: realtime answers do not all arrive equally late. A tick loop in Python over the same kernels
(``laws.control_step``, ``ehss_plant.model.plant_tick``) applies, at every tick, the command answering a
state 0..N ticks old (N = 2, 4, 8, 16; uniform, seeded) on the 0.2 m step with d = 0.1 m/s, 10 mA, and
once with the valve closed for 0.2-0.5 s three times (a watchdog trip) on top of 0-2 ticks.

Usage: studies/study_delay.py [--quick] [--tune [--colony 20 --cycles 15 --seed 1]]
"""
from __future__ import annotations

import argparse
import itertools
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
OUT = ROOT / 'studies' / 'results' / 'delay.json'

REFS = ('step_0.2', 'step_0.3', 'sine', 'multisine')
DELAYS = (0, 1, 2)
DISTURBANCES = (0.0, 0.1)
LIMITS = (0.01, 0.02, 0.05)
DURATION = 20.0
TV_REL, TV_ABS = 1.05, 1e-6
#: the per-reference ABC gains of SMC and PID come from studies/study_backstepping_dt.py (delay 0, 10 mA)
TUNED_FROM = ROOT / 'studies' / 'results' / 'backstepping_dt.json'


def tuned_baselines() -> dict[str, dict[str, dict[str, float]]]:
    """law -> reference -> gains of the per-reference ABC runs of the 1 kHz study (the strongest SMC and
    PID baselines there are)."""
    import json

    if not TUNED_FROM.exists():
        raise SystemExit(f'{TUNED_FROM} is missing: run tools/ehss study backstepping_dt first')
    per = json.loads(TUNED_FROM.read_text())['tuning']['per_reference']
    return {law: {ref: dict(per[law][ref]['gains']) for ref in REFS} for law in ('smc', 'pid')}


#: gains tuned for robustness (--tune), their ABC box, and the fixed rest (linear virtual velocity)
DT_TUNED = ('c1', 'c2', 'c3', 'gamma_theta', 'k_r')
DT_BOX = {'c1': (5.0, 100.0), 'c2': (10.0, 400.0), 'c3': (20.0, 400.0), 'gamma_theta': (1.0, 1000.0),
          'k_r': (0.0, 1000.0)}
DT_FIXED = {'v_max': 0.0}


def grid(refs=REFS, delays=DELAYS, ds=DISTURBANCES, limits=LIMITS) -> list[tuple[str, int, float, float]]:
    """Grid points (reference, delay [ticks], d [m/s], current limit [A])."""
    return list(itertools.product(refs, delays, ds, limits))


def run(law: str, G: np.ndarray, point: tuple[str, int, float, float], duration: float = DURATION) -> dict:
    """Metrics arrays (one entry per gain row of G) of ``law`` at one grid point."""
    from ehss_controller import experiments
    from ehss_controller.closed_loop import simulate_batch
    from ehss_controller.objective import metrics

    ref, delay, d, lim = point
    plant = experiments.plant(ref, disturbance='constant' if d else 'none', dist_amplitude=d)
    tr = simulate_batch(law, np.atleast_2d(G), plant, experiments.EXPERIMENTS[ref].reference_text, duration,
                        current_limit=lim, command_delay_ticks=delay, record_estimates=False)
    m = metrics(tr.t, tr.e1, tr.u, r=tr.r, saturated=tr.saturated, current_limit=tr.current_limit)
    return {k: np.atleast_1d(np.asarray(v, dtype=float)) for k, v in m.items()}


def gain_row(law: str, gains: dict | None = None) -> np.ndarray:
    from ehss_controller import laws
    return laws.gain_vector(law, gains)[None, :]


def baselines(points, duration: float) -> dict:
    """Per grid point: SMC/PID default and tuned objectives, TV_ss of the SMC default, best objective."""
    tuned = tuned_baselines()
    out = {}
    for p in points:
        ref = p[0]
        row = {}
        for law in ('smc', 'pid'):
            G = np.vstack([gain_row(law), gain_row(law, tuned[law][ref])])
            m = run(law, G, p, duration)
            row[f'{law}_default'] = float(m['objective'][0])
            row[f'{law}_tuned'] = float(m['objective'][1])
            if law == 'smc':
                row['tv_ss_smc_default'] = float(m['tv_u_per_s_ss'][0])
        objs = {k: v for k, v in row.items() if not k.startswith('tv')}
        row['best'] = min(v for v in objs.values() if np.isfinite(v))
        row['best_by'] = min(objs, key=lambda k: objs[k] if np.isfinite(objs[k]) else np.inf)
        out[p] = row
    return out


def evaluate(law: str, gains: dict | None, points, base: dict, duration: float) -> list[dict]:
    """One row per grid point for ``law`` with ``gains``: metrics, ratio to the baseline, checks."""
    rows = []
    G = gain_row(law, gains)
    for p in points:
        m = {k: float(v[0]) for k, v in run(law, G, p, duration).items()}
        b = base[p]
        smooth = (m['steady_state_saturation_fraction'] == 0.0
                  and m['tv_u_per_s_ss'] <= TV_REL * b['tv_ss_smc_default'] + TV_ABS)
        rows.append({'reference': p[0], 'delay': p[1], 'd': p[2], 'current_limit': p[3],
                     'objective': m['objective'], 'baseline': b['best'], 'baseline_by': b['best_by'],
                     'ratio': m['objective'] / b['best'], 'steady_state_error': m['steady_state_error'],
                     'steady_state_saturation_fraction': m['steady_state_saturation_fraction'],
                     'tv_u_per_s_ss': m['tv_u_per_s_ss'], 'tv_ss_smc_default': b['tv_ss_smc_default'],
                     'smooth': bool(smooth)})
    return rows


def summary(rows: list[dict]) -> dict:
    steps = [r for r in rows if r['reference'].startswith('step')]
    return {'max_ratio': max(r['ratio'] for r in rows), 'all_smooth': all(r['smooth'] for r in rows),
            'points_at_limit_ss': sum(r['steady_state_saturation_fraction'] > 0 for r in rows),
            'max_ss_error_steps_m': max(r['steady_state_error'] for r in steps),
            'points': len(rows)}


# ------------------------------------------------------------------------------------- tuning
def robust_objective(points, base: dict, duration: float):
    """X (m, len(DT_TUNED)) -> worst J/J_baseline over ``points`` + 10 x steady-state saturation share
    + 1 per point whose steady-state TV(u) exceeds the smoothness bound (batch over candidates)."""
    from ehss_tuner.episodes import gain_matrix

    def func(X: np.ndarray) -> np.ndarray:
        G = gain_matrix('backstepping_dt', DT_TUNED, X, DT_FIXED)
        worst = np.zeros(G.shape[0])
        for p in points:
            m = run('backstepping_dt', G, p, duration)
            b = base[p]
            chatter = m['tv_u_per_s_ss'] > TV_REL * b['tv_ss_smc_default'] + TV_ABS
            score = m['objective'] / b['best'] + 10.0 * m['steady_state_saturation_fraction'] + chatter
            worst = np.maximum(worst, np.where(np.isfinite(score), score, np.inf))
        return worst
    return func


def tune_robust(points, base: dict, colony: int, cycles: int, seed: int, duration: float) -> dict:
    from ehss_tuner.abc import ABC

    lo = [DT_BOX[n][0] for n in DT_TUNED]
    hi = [DT_BOX[n][1] for n in DT_TUNED]
    logs = [n == 'gamma_theta' for n in DT_TUNED]
    opt = ABC(lo, hi, seed=seed, colony_size=colony, max_cycles=cycles, log_scale=logs)
    t0 = time.perf_counter()

    def progress(rec) -> None:
        print(f'  robust ABC cycle {rec.cycle}/{cycles}: worst score {rec.best_f:.4g} '
              f'({rec.evaluations} candidates, {time.perf_counter() - t0:.0f} s)', flush=True)

    res = opt.run(robust_objective(points, base, duration), callback=progress)
    gains = {**DT_FIXED, **dict(zip(DT_TUNED, map(float, res.x), strict=True))}
    return {'gains': gains, 'score': float(res.f),
            'evaluations': int(res.evaluations), 'episodes': int(res.evaluations) * len(points),
            'points': [list(p) for p in points], 'colony': colony, 'cycles': cycles, 'seed': seed,
            'wall_s': time.perf_counter() - t0}


def tune_for_delay(delay: int, colony: int, cycles: int, seed: int, duration: float) -> dict:
    """ABC of backstepping_dt on the 0.2 m step with d through the tuner's model evaluator, at a delay."""
    from ehss_controller import experiments
    from ehss_tuner.abc import ABC
    from ehss_tuner.episodes import EpisodeSpec
    from ehss_tuner.evaluators import ModelEvaluator

    names = ('c2', 'c3', 'k_r')
    spec = EpisodeSpec(law='backstepping_dt', plant=experiments.plant('step_0.2'),
                       reference=experiments.EXPERIMENTS['step_0.2'].reference_text, duration=duration,
                       command_delay_ticks=delay)
    opt = ABC([DT_BOX[n][0] for n in names], [DT_BOX[n][1] for n in names], seed=seed, colony_size=colony,
              max_cycles=cycles)
    t0 = time.perf_counter()
    with ModelEvaluator(list(names), spec) as ev:
        res = opt.run(ev)
        _, tuned = ev.episode(list(res.x))
        _, shipped = ModelEvaluator([], spec).episode([])
    return {'delay': delay, 'tuned_gains': dict(zip(names, map(float, res.x), strict=True)),
            'objective_tuned': tuned['objective'], 'objective_shipped': shipped['objective'],
            'ss_saturation_tuned': tuned['steady_state_saturation_fraction'],
            'ss_saturation_shipped': shipped['steady_state_saturation_fraction'],
            'evaluations': int(res.evaluations), 'wall_s': time.perf_counter() - t0}


def _jitter_run(law: str, max_delay: int, stalls: tuple = (), duration: float = DURATION,
                seed: int = 1) -> dict:
    """0.2 m step with d, 10 mA; the valve gets the command answering a state 0..max_delay ticks old
    (uniform), or u = 0 inside the ``stalls`` windows [s]; steady-state error and share at the limit."""
    from ehss_controller import experiments, laws
    from ehss_controller.reference import evaluate
    from ehss_plant.model import measure, plant_tick

    rng = np.random.default_rng(seed)
    plant = experiments.plant('step_0.2')
    p, nominal = plant.pack(), laws.nominal_vector()
    lid, g, cs, x = laws.law_id(law), laws.gain_vector(law), laws.init_cstate(), plant.initial_state()
    n = int(round(duration / plant.dt))
    ref = np.ascontiguousarray(evaluate(experiments.EXPERIMENTS['step_0.2'].reference,
                                        np.arange(n) * plant.dt).T)
    sent, pos, applied = np.zeros(n), np.zeros(n), np.zeros(n)
    zero = np.zeros(3)
    for k in range(n):
        meas = np.array(measure(x, zero, p))
        sent[k], _ = laws.control_step(lid, meas, ref[k], g, cs, nominal, plant.dt)
        t = k * plant.dt
        stalled = any(a <= t < b for a, b in stalls)
        applied[k] = 0.0 if stalled else sent[max(0, k - int(rng.integers(0, max_delay + 1)))]
        pos[k] = meas[0]
        x = plant_tick(x, applied[k], t, p, 0.0)
    ss = slice(int(0.75 * n), None)
    return {'law': law, 'max_delay': max_delay, 'stalls': [list(w) for w in stalls],
            'steady_state_error': float(np.mean(np.abs(pos[ss] - 0.2))),
            'steady_state_saturation_fraction': float(np.mean(np.abs(applied[ss]) >= 0.01 * (1 - 1e-12)))}


def jitter(quick: bool) -> list[dict]:
    rows = []
    dur = 5.0 if quick else DURATION
    for law in ('backstepping', 'backstepping_dt', 'smc', 'pid'):
        for nmax in ((2, 8) if quick else (2, 4, 8, 16)):
            rows.append(_jitter_run(law, nmax, duration=dur))
        stalls = ((2.0, 2.2),) if quick else ((5.0, 5.5), (8.0, 8.3), (12.0, 12.2))
        rows.append(_jitter_run(law, 2, stalls, duration=dur))
    return rows


def rounded(gains: dict[str, float]) -> dict[str, float]:
    """Gains rounded to 4 significant digits (what GAIN_TABLE ships)."""
    return {k: float(f'{v:.4g}') for k, v in gains.items()}


def _table(title: str, rows: list[dict]) -> str:
    lines = [title, 'ref        delay  d    lim[mA]  J          ratio   ss_e[mm]  ss_at_lim  TV_ss    smooth']
    for r in rows:
        lines.append(f"{r['reference']:<10} {r['delay']:>5}  {r['d']:<4} {1e3 * r['current_limit']:>6.0f}  "
                     f"{r['objective']:<10.4g} {r['ratio']:<7.3f} {1e3 * r['steady_state_error']:<9.3g} "
                     f"{r['steady_state_saturation_fraction']:<10.3f} {r['tv_u_per_s_ss']:<8.2g} "
                     f"{'yes' if r['smooth'] else 'NO'}")
    return '\n'.join(lines)


def main(argv: list[str] | None = None) -> int:
    from ehss_controller import laws
    from ehss_lab.bench import Run

    ap = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    ap.add_argument('--quick', action='store_true', help='5 s episodes, delays 0 and 2, 10 and 50 mA only')
    ap.add_argument('--tune', action='store_true', help='robust ABC of the backstepping_dt gains first')
    ap.add_argument('--colony', type=int, default=20, help='ABC colony size of --tune')
    ap.add_argument('--cycles', type=int, default=15, help='ABC cycles of --tune')
    ap.add_argument('--seed', type=int, default=1, help='ABC seed')
    ap.add_argument('--out', type=Path, default=OUT, help='result file (default studies/results/delay.json)')
    a = ap.parse_args(argv)
    run_ = Run('delay', a.out)
    dur = 5.0 if a.quick else DURATION
    points = grid(delays=(0, 2), limits=(0.01, 0.05)) if a.quick else grid()
    result: dict = {'study': 'delay', 'duration_s': dur, 'grid': {'references': REFS, 'delays': DELAYS,
                    'disturbances': DISTURBANCES, 'current_limits_A': LIMITS}}
    print(f'baselines (SMC, PID; default and tuned) on {len(points)} grid points ...', flush=True)
    base = baselines(points, dur)
    dt_gains = None
    if a.tune:
        corners = grid(delays=(0, 2), limits=(0.01, 0.05))
        print(f'robust ABC over {len(corners)} corner points ...', flush=True)
        result['robust_tuning'] = tune_robust(corners, {p: base[p] for p in corners}, a.colony, a.cycles,
                                              a.seed, dur)
        dt_gains = rounded(result['robust_tuning']['gains'])
        print(f'   tuned (rounded, for GAIN_TABLE): {dt_gains}')
    result['laws'] = {}
    for law, gains in (('backstepping', None), ('backstepping_dt', dt_gains)):
        print(f'{law} on the grid ...', flush=True)
        rows = evaluate(law, gains, points, base, dur)
        names = laws.gain_names(law)
        result['laws'][law] = {'gains': dict(zip(names, gain_row(law, gains)[0].tolist(), strict=True)),
                               'gains_source': 'tuned above' if gains else 'shipped (GAIN_TABLE defaults)',
                               'rows': rows, 'summary': summary(rows)}
        print(_table(f'== {law}', rows))
        print(f'   summary: {summary(rows)}')
    print('tuning for a delay through the model evaluator (delay 2) ...', flush=True)
    result['tune_for_delay'] = tune_for_delay(2, 10, 3 if a.quick else 8, a.seed, dur)
    print(f"   {result['tune_for_delay']}")
    print('jitter: 0..N ticks late at random, and watchdog stalls ...', flush=True)
    result['jitter'] = jitter(a.quick)
    for r in result['jitter']:
        what = f"0-{r['max_delay']} ticks" + (' + stalls' if r['stalls'] else '')
        print(f"   {r['law']:<16} {what:<20} steady-state error {1e3 * r['steady_state_error']:.3g} mm, "
              f"at the limit {r['steady_state_saturation_fraction']:.3f}")
    result['baselines'] = [{'point': list(p), **v} for p, v in base.items()]
    run_.write(result)
    return 0


if __name__ == '__main__':
    sys.exit(main())

#!/usr/bin/env python3
"""Study of ``backstepping_dt``, the adaptive backstepping that works at 1 kHz (issue 8).

One run, one JSON (studies/results/backstepping_dt.json), all at a 1 kHz zero-order-hold control loop unless
stated, on the paper's four references (20 s each; plant = Table 1 + vibrator-ground contact load, the
controller's nominal model = Table 1, current limit 10 mA):

    step_0.2   r = 0.2 m step with the constant velocity disturbance d = 0.1 m/s (paper_step_plant())
    step_0.3   r = 0.3 m step
    sine       r = 0.05 sin t
    multisine  r = 0.05 (sin t + sin 2t + sin 3t)

Sections:

1. ``threshold``: why the paper-faithful law fails at 1 kHz -- the surface h = 0 hides a pole at
   p = -(lambda^4 + lambda^3/2 + lambda) (docs/backstepping-1khz.md, D1); the sampled loop is stable only
   for |p| T < 2. Measured with the paper's lambda = 13.5585 (adaptation off, sat(h/0.05)) over control
   rates around the predicted 17.5 kHz, and over lambda at 1 kHz. (The full 1-20 kHz table of the
   paper-faithful law is studies/study_discrete_time.py, studies/results/discrete_time.json.)
2. ``tuning``: ABC (ehss_tuner.abc, canonical, phi in [-1, 1]) + the model evaluator
   (ehss_tuner.evaluators.ModelEvaluator = closed_loop.simulate_batch) with the SAME budget for
   backstepping_dt, smc and pid, per reference (the paper's protocol), over each law's GAIN_TABLE
   ``tune`` ranges. The shipped backstepping_dt gains are not tuned here but by the robust ABC of
   studies/study_delay.py --tune (command delays, current limits, d); the per-reference SMC and PID gains
   tuned here are that study's strongest baselines.
3. ``evaluation``: shipped gains vs SMC/PID (tuned in this run, and their shipped defaults): objective,
   RMS and steady-state error, max |u|, saturation (whole run and steady state = last 25 %), total
   variation of u per second in steady state.
4. ``robustness`` (shipped gains): parameter drift on (bulk modulus -20 % and damping -40 % by a 40 K
   temperature ramp 2..12 s, stiffness step +5000 N/m at 10 s, d = 0.1 m/s) on all four references;
   d = 0.1 m/s on all four; sensor noise; control rates 1..20 kHz. Adaptive estimates: min/max over the run.

Usage: studies/study_backstepping_dt.py [--colony 30] [--cycles 30] [--seed 1] [--quick]
"""
from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

from ehss_lab import runtime

ROOT = Path(__file__).resolve().parents[1]
OUT = ROOT / 'studies' / 'results' / 'backstepping_dt.json'

LAWS = ('backstepping_dt', 'smc', 'pid')
#: tuned gains per law (the rest at GAIN_TABLE defaults); ranges = GainSpec.tune
TUNED = {
    'backstepping_dt': ('c1', 'c2', 'c3', 'gamma_theta', 'k_r'),
    'smc': ('lambda', 'K', 'phi', 'k_s'),
    'pid': ('Kp', 'Ki', 'Kd'),
}
LOG_GAINS = {'gamma_theta'}
REF_NAMES = ('step_0.2', 'step_0.3', 'sine', 'multisine')
DURATION = 20.0
STEADY_FRACTION = 0.25
#: |TV_ss| tolerance [A/s] when comparing smoothness (float round-off of a constant command is ~1e-12)
TV_TOL = 1e-6


def plant_for(ref: str, scenario: str = 'paper'):
    """True plant of an experiment: 'paper' (d = 0.1 m/s on step_0.2 only), 'disturbed' (d = 0.1 m/s on
    all), 'drift' (d + temperature drift + stiffness step), 'noise' ('paper' + sensor noise)."""
    from ehss_plant.model import PlantParams
    d = dict(disturbance='constant', dist_amplitude=0.1)
    if scenario == 'paper':
        return PlantParams(**d) if ref == 'step_0.2' else PlantParams()
    if scenario == 'disturbed':
        return PlantParams(**d)
    if scenario == 'drift':
        return PlantParams(**d, temperature='ramp', temp_delta=40.0, temp_t0=2.0, temp_tau=10.0,
                           dkl_step=5000.0, dkl_step_time=10.0)
    if scenario == 'noise':
        base = d if ref == 'step_0.2' else {}
        return PlantParams(**base, noise_position=1e-6, noise_velocity=1e-4, noise_pressure=1e4, seed=7)
    raise ValueError(scenario)


def reference(ref: str) -> str:
    from ehss_controller.reference import PAPER_REFERENCES
    return str(PAPER_REFERENCES[ref])


def episode_metrics(tr) -> list[dict]:
    """Per-episode metrics of a Traces batch, with steady-state saturation / max |u| added."""
    from ehss_controller.objective import score_traces
    m = score_traces(tr)
    n = tr.t.size
    ss0 = min(n - 2, int(np.floor(n * (1.0 - STEADY_FRACTION))))
    out = []
    for i in range(tr.u.shape[0]):
        row = {k: float(np.asarray(v).ravel()[i]) for k, v in m.items()}
        row['saturation_fraction_ss'] = float(tr.saturated[i, ss0:].mean())
        row['max_abs_u_ss'] = float(np.nanmax(np.abs(tr.u[i, ss0:])))
        row['diverged'] = bool(tr.diverged[i])
        est = tr.estimates[i]
        row['estimates'] = {name: {'min': float(np.nanmin(est[:, j])), 'max': float(np.nanmax(est[:, j])),
                                   'end': float(est[-1, j]), 'finite': bool(np.all(np.isfinite(est[:, j])))}
                            for j, name in enumerate(tr.estimate_names)}
        out.append(row)
    return out


def run_law(law: str, gains, ref: str, scenario: str = 'paper', rate: float = 1000.0,
            duration: float = DURATION) -> dict:
    from ehss_controller.closed_loop import simulate
    tr = simulate(law, gains, plant_for(ref, scenario), reference(ref), duration=duration,
                  control_rate_hz=rate)
    return episode_metrics(tr)[0]


# ---------------------------------------------------------------------------------------- 1 threshold
def threshold(quick: bool) -> dict:
    """Paper lambda over control rates around the predicted boundary, and lambda over 1 kHz."""
    from ehss_controller.closed_loop import paper_step_plant, simulate, simulate_batch
    from ehss_controller.laws import gain_vector
    from ehss_controller.laws.common import PAPER_BACKSTEPPING
    from ehss_controller.objective import score_traces

    base = dict(PAPER_BACKSTEPPING, adapt_mode=2, sign_mode=2, epsilon=0.05)
    lam = base['lambda']
    pole = lam ** 4 + lam ** 3 / 2 + lam
    dur = 2.0 if quick else 4.0
    rates = [5000, 10000, 15000, 16000, 17000, 18000, 20000]
    rows = []
    for rate in rates:
        tr = simulate('backstepping_paper', base, paper_step_plant(), 'step:0.2', duration=dur,
                      control_rate_hz=rate)
        m = {k: float(np.asarray(v).ravel()[0]) for k, v in score_traces(tr).items()}
        rows.append({'control_rate_hz': rate, 'pole_T': pole / rate,
                     'saturation_fraction': m['saturation_fraction'],
                     'tv_u_per_s_ss': m['tv_u_per_s_ss'], 'objective': m['objective']})
    lams = [4.0, 5.0, 6.0, 6.5, 7.0, 8.0, 9.0]
    G = np.stack([gain_vector('backstepping_paper', dict(base, **{'lambda': x})) for x in lams])
    tr = simulate_batch('backstepping_paper', G, paper_step_plant(), 'step:0.2', duration=dur,
                        control_rate_hz=1000)
    m = score_traces(tr)
    lam_rows = [{'lambda': x, 'pole_T': (x ** 4 + x ** 3 / 2 + x) / 1000.0,
                 'saturation_fraction': float(m['saturation_fraction'][i]),
                 'tv_u_per_s_ss': float(m['tv_u_per_s_ss'][i])} for i, x in enumerate(lams)]
    return {'config': 'PAPER_BACKSTEPPING with adapt_mode=2 (off), sign_mode=2 sat(h/0.05)',
            'experiment': f'step 0.2 m, d = 0.1 m/s, {dur:g} s', 'lambda': lam, 'pole_rad_s': pole,
            'predicted_min_rate_hz': pole / 2.0, 'rates': rows, 'lambdas_1khz': lam_rows}


# ---------------------------------------------------------------------------------------- 2 tuning
def _bounds(law: str) -> tuple[list[str], np.ndarray, np.ndarray, list[bool]]:
    from ehss_controller import laws
    specs = {g.name: g for g in laws.GAIN_TABLE[law]}
    names = list(TUNED[law])
    lo = np.array([specs[n].tune[0] for n in names])
    hi = np.array([specs[n].tune[1] for n in names])
    return names, lo, hi, [n in LOG_GAINS for n in names]


def _abc(func, law: str, colony: int, cycles: int, seed: int):
    from ehss_tuner.abc import ABC
    names, lo, hi, logs = _bounds(law)
    opt = ABC(lo, hi, seed=seed, colony_size=colony, max_cycles=cycles, log_scale=logs)
    res = opt.run(func, batch=True)
    return names, res


def tune_one(law: str, ref: str, colony: int, cycles: int, seed: int) -> dict:
    from ehss_tuner.episodes import EpisodeSpec
    from ehss_tuner.evaluators import ModelEvaluator
    names = list(TUNED[law])
    spec = EpisodeSpec(law=law, plant=plant_for(ref), reference=reference(ref), duration=DURATION)
    ev = ModelEvaluator(names, spec)
    t0 = time.perf_counter()
    names, res = _abc(ev, law, colony, cycles, seed)
    return {'law': law, 'reference': ref, 'gains': dict(zip(names, map(float, res.x), strict=True)),
            'objective': float(res.f), 'evaluations': int(res.evaluations), 'cycles': int(res.cycles),
            'wall_s': time.perf_counter() - t0}


def shipped_gains() -> dict[str, float]:
    """The shipped gains: GAIN_TABLE['backstepping_dt'] defaults (= config/backstepping_dt.yaml, generated
    from the table; tuned by studies/study_delay.py --tune)."""
    from ehss_controller import laws
    names = laws.gain_names('backstepping_dt')
    return dict(zip(names, laws.gain_vector('backstepping_dt').tolist(), strict=True))


def _g(v: float) -> str:
    return f'{v:.4g}'


def markdown(result: dict) -> str:
    """Section 3 of docs/backstepping-1khz.md (the tables) from a result dict."""
    ev, rob = result['evaluation'], result['robustness']
    L = ['| reference | J shipped | J per-ref tuned | J SMC tuned | J PID tuned | ratio shipped / best | '
         'ratio per-ref tuned / best | ratio shipped / best default |', '|---|---|---|---|---|---|---|---|']
    for ref, row in ev.items():
        L.append(f"| {ref} | {_g(row['backstepping_dt_shipped']['objective'])} | "
                 f"{_g(row['backstepping_dt_tuned']['objective'])} | {_g(row['smc_tuned']['objective'])} | "
                 f"{_g(row['pid_tuned']['objective'])} | **{row['ratio_shipped_to_best_tuned']:.2f}** | "
                 f"{row['ratio_tuned_to_best_tuned']:.2f} | {row['ratio_shipped_to_best_default']:.2f} |")
    L += ['', 'Shipped gains, steady state = last 25 % (15-20 s):', '',
          '| reference | RMS error mm | ss mean \\|e\\| mm | max \\|u\\| mA (whole run / ss) | '
          'ticks at limit (run / ss) | TV_ss A/s: backstepping_dt | SMC tuned | SMC default |',
          '|---|---|---|---|---|---|---|---|']
    for ref, row in ev.items():
        m = row['backstepping_dt_shipped']
        L.append(f"| {ref} | {1e3 * m['rms_error']:.3f} | {1e3 * m['steady_state_error']:.4f} | "
                 f"{1e3 * m['max_abs_u']:.2f} / {1e3 * m['max_abs_u_ss']:.3f} | "
                 f"{m['saturation_fraction']:.3f} / {m['saturation_fraction_ss']:.3g} | "
                 f"{m['tv_u_per_s_ss']:.3g} | {row['smc_tuned']['tv_u_per_s_ss']:.3g} | "
                 f"{row['smc_default']['tv_u_per_s_ss']:.3g} |")
    L += ['', 'Robustness (shipped gains; max |estimate| over the run, theta in m/s^2, d_hat in m/s):', '',
          '| scenario | reference | J | ss mean \\|e\\| mm | ticks at limit ss | TV_ss A/s | '
          'max \\|theta_hat_i\\| | d_hat end |', '|---|---|---|---|---|---|---|---|']
    for scen in ('drift', 'disturbed', 'noise'):
        for ref, m in rob[scen].items():
            th = max(max(abs(e['min']), abs(e['max']))
                     for n, e in m['estimates'].items() if n.startswith('theta'))
            L.append(f"| {scen} | {ref} | {_g(m['objective'])} | {1e3 * m['steady_state_error']:.4f} | "
                     f"{m['saturation_fraction_ss']:.3g} | {m['tv_u_per_s_ss']:.3g} | {th:.3g} | "
                     f"{m['estimates']['d_hat']['end']:.4f} |")
    rates = '; '.join(f"{int(r) // 1000} kHz J = {_g(m['objective'])}, TV_ss {m['tv_u_per_s_ss']:.2g} A/s"
                      for r, m in rob['rates'].items())
    L += ['', f'Control rate (shipped gains, step 0.2 m with d): {rates}.']
    return '\n'.join(L)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split('\n')[0])
    ap.add_argument('--colony', type=int, default=30)
    ap.add_argument('--cycles', type=int, default=30)
    ap.add_argument('--seed', type=int, default=1)
    ap.add_argument('--quick', action='store_true', help='tiny budget (smoke run; numbers not for the docs)')
    ap.add_argument('--out', default=str(OUT))
    a = ap.parse_args(argv)
    if a.quick:
        a.colony, a.cycles = 6, 2
    from ehss_controller import laws

    t_start = time.perf_counter()
    result: dict = {'study': 'backstepping_dt', 'control_rate_hz': 1000, 'duration_s': DURATION,
                    'current_limit_A': laws.DEFAULT_CURRENT_LIMIT,
                    'references': {r: reference(r) for r in REF_NAMES},
                    'plants': {'paper': 'Table 1 + contact load (PlantParams()); step_0.2 adds d = 0.1 m/s',
                               'drift': 'd = 0.1 m/s, 40 K ramp 2..12 s (B -20 %, b0 -40 %),'
                                        ' dkl +5000 N/m at 10 s',
                               'disturbed': 'd = 0.1 m/s on every reference',
                               'noise': 'paper + sensor noise 1 um, 0.1 mm/s, 10 kPa (std)'}}
    print('1. threshold of the paper-faithful surface ...', flush=True)
    result['threshold'] = threshold(a.quick)

    print(f'2. ABC tuning, colony {a.colony}, {a.cycles} cycles per (law, reference) ...', flush=True)
    tuned: dict[str, dict[str, dict]] = {law: {} for law in LAWS}
    for ref in REF_NAMES:
        for law in LAWS:
            tuned[law][ref] = tune_one(law, ref, a.colony, a.cycles, a.seed)
            print(f'   {ref:10s} {law:16s} J = {tuned[law][ref]["objective"]:.5g}  '
                  f'({tuned[law][ref]["evaluations"]} evals, {tuned[law][ref]["wall_s"]:.0f} s)', flush=True)
    best_ref = {ref: min(tuned['smc'][ref]['objective'], tuned['pid'][ref]['objective']) for ref in REF_NAMES}
    result['tuning'] = {
        'optimiser': 'ehss_tuner.abc.ABC (canonical, phi in [-1, 1], limit = SN*D)',
        'evaluator': 'ehss_tuner.evaluators.ModelEvaluator (closed_loop.simulate_batch, 1 kHz)',
        'budget': {'colony': a.colony, 'cycles': a.cycles, 'seed': a.seed,
                   'evaluations_per_law_and_reference': tuned['smc'][REF_NAMES[0]]['evaluations']},
        'tuned_gains': {law: list(TUNED[law]) for law in LAWS},
        'ranges': {law: {n: list(_bounds(law)[1:3][i][j] for i in range(2)) for j, n in enumerate(TUNED[law])}
                   for law in LAWS},
        'per_reference': tuned, 'best_smc_pid': best_ref}
    ship = shipped_gains()
    result['shipped_gains'] = ship

    print('3. evaluation ...', flush=True)
    ev: dict[str, dict] = {}
    for ref in REF_NAMES:
        row = {'backstepping_dt_shipped': run_law('backstepping_dt', ship, ref),
               'backstepping_dt_tuned': run_law('backstepping_dt', tuned['backstepping_dt'][ref]['gains'],
                                                ref),
               'smc_tuned': run_law('smc', tuned['smc'][ref]['gains'], ref),
               'pid_tuned': run_law('pid', tuned['pid'][ref]['gains'], ref),
               'smc_default': run_law('smc', None, ref), 'pid_default': run_law('pid', None, ref)}
        best = min(row['smc_tuned']['objective'], row['pid_tuned']['objective'])
        bsd = row['backstepping_dt_shipped']
        row['ratio_shipped_to_best_tuned'] = bsd['objective'] / best
        row['ratio_tuned_to_best_tuned'] = row['backstepping_dt_tuned']['objective'] / best
        row['ratio_shipped_to_best_default'] = bsd['objective'] / min(row['smc_default']['objective'],
                                                                      row['pid_default']['objective'])
        row['tv_ss_ok_vs_smc_tuned'] = bsd['tv_u_per_s_ss'] <= row['smc_tuned']['tv_u_per_s_ss'] + TV_TOL
        row['tv_ss_ok_vs_smc_default'] = bsd['tv_u_per_s_ss'] <= row['smc_default']['tv_u_per_s_ss'] + TV_TOL
        ev[ref] = row
    result['evaluation'] = ev

    print('4. robustness ...', flush=True)
    rob: dict = {}
    for scen in ('drift', 'disturbed', 'noise'):
        rob[scen] = {ref: run_law('backstepping_dt', ship, ref, scen) for ref in REF_NAMES}
        rob[scen + '_smc_default'] = {ref: run_law('smc', None, ref, scen) for ref in REF_NAMES}
    rob['rates'] = {str(rate): run_law('backstepping_dt', ship, 'step_0.2', 'paper', rate)
                    for rate in (1000, 2000, 5000, 10000, 20000)}
    result['robustness'] = rob
    result['machine'] = runtime.machine()
    result['date_utc'] = time.strftime('%Y-%m-%dT%H:%M:%SZ', time.gmtime())
    result['wall_s'] = time.perf_counter() - t_start
    print(table(result))
    print(markdown(result))
    out = Path(a.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(result, indent=1))
    print(f'wrote {out}')
    return 0


def table(result: dict) -> str:
    th = result['threshold']
    lines = [f'paper surface pole p = {th["pole_rad_s"]:.0f} rad/s -> needs rate >= '
             f'{th["predicted_min_rate_hz"]:.0f} Hz',
             f'{"rate Hz":>8s} {"|p|T":>6s} {"at limit":>8s} {"TV_ss A/s":>10s}']
    for r in th['rates']:
        lines.append(f'{r["control_rate_hz"]:8d} {r["pole_T"]:6.2f} {r["saturation_fraction"]:8.3f} '
                     f'{r["tv_u_per_s_ss"]:10.3g}')
    lines.append('')
    head = (f'{"reference":10s} {"controller":24s} {"J (5.1)":>9s} {"ratio":>6s} {"RMS mm":>7s} '
            f'{"ss mm":>8s} {"max|u|mA":>8s} {"sat":>6s} {"sat_ss":>6s} {"TV_ss A/s":>9s}')
    lines += [head, '-' * len(head)]
    for ref, row in result['evaluation'].items():
        best = min(row['smc_tuned']['objective'], row['pid_tuned']['objective'])
        for name in ('backstepping_dt_shipped', 'backstepping_dt_tuned', 'smc_tuned', 'pid_tuned',
                     'smc_default', 'pid_default'):
            m = row[name]
            lines.append(f'{ref:10s} {name:24s} {m["objective"]:9.4g} {m["objective"] / best:6.2f} '
                         f'{1e3 * m["rms_error"]:7.3f} {1e3 * m["steady_state_error"]:8.4f} '
                         f'{1e3 * m["max_abs_u"]:8.3f} {m["saturation_fraction"]:6.3f} '
                         f'{m["saturation_fraction_ss"]:6.3f} {m["tv_u_per_s_ss"]:9.3g}')
    lines.append('')
    lines.append('robustness (shipped gains): scenario ref J ss_mm sat_ss TV_ss |estimates|max')
    for scen in ('drift', 'disturbed', 'noise'):
        for ref, m in result['robustness'][scen].items():
            emax = max(max(abs(e['min']), abs(e['max'])) for k, e in m['estimates'].items() if k != 'z3')
            lines.append(f'  {scen:9s} {ref:10s} {m["objective"]:9.4g} {1e3 * m["steady_state_error"]:8.4f} '
                         f'{m["saturation_fraction_ss"]:6.3f} {m["tv_u_per_s_ss"]:9.3g} {emax:8.3g}')
    for rate, m in result['robustness']['rates'].items():
        lines.append(f'  rate {rate:>6s} step_0.2  {m["objective"]:9.4g} '
                     f'{1e3 * m["steady_state_error"]:8.4f} '
                     f'{m["saturation_fraction_ss"]:6.3f} {m["tv_u_per_s_ss"]:9.3g}')
    return '\n'.join(lines)


if __name__ == '__main__':
    sys.exit(main())

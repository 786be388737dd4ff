#!/usr/bin/env python3
"""The controller current limit behind the paper's results (studies/results/current_limit.json).

The paper gives no current limit; the lab's controllers default to 10 mA. This study repeats the paper's
comparison at controller limits of 10, 20, 30 and 50 mA (model, 1 kHz, 20 s, the paper's four experiments
from ``ehss_controller.experiments``; the plant's own valve has no tighter limit) with:

- BSC: the paper's law (``backstepping_paper``) with the lab's re-read options (``laws.PAPER_REREAD``,
  lambda = 5) -- "the BSC without ABC";
- BSC+ABC: the same law at the best lambda of the paper's box 9 <= lambda <= 16 (gamma1 = 1e-10; the
  objective is flat in gamma1, docs/paper-notes.md), found per experiment by a scan (step 0.1, then 0.005
  around the best) -- what Table 2's ABC finds;
- SMC and PID with their shipped defaults;
- the largest lambda of the re-read law whose steady state is smooth (< 1 % of the ticks at the limit,
  TV(u) < 0.1 A/s over the last 25 %), lambda = 2..16 step 0.5, on the 0.2 m step with d = 0.1 m/s.

For each limit it records which of the paper's claims hold (section 5) and how close the Table 2
experiment comes to the paper's numbers (objective 2.1368 at lambda = 13.558).

Usage: studies/study_current_limit.py [--quick]
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
OUT = ROOT / 'studies' / 'results' / 'current_limit.json'
LIMITS = (0.01, 0.02, 0.03, 0.05)
REFS = ('step_0.2', 'step_0.3', 'sine', 'multisine')
PAPER_OBJECTIVE, PAPER_LAMBDA = 2.1368, 13.5585
TV_REL, TV_ABS = 1.05, 1e-6


def batch(law: str, rows: list[dict], ref: str, lim: float, duration: float) -> list[dict]:
    """Metrics (floats) of ``law`` with each gain dict of ``rows`` on experiment ``ref`` at limit ``lim``."""
    from ehss_controller import experiments, laws
    from ehss_controller.closed_loop import simulate_batch
    from ehss_controller.objective import metrics

    G = np.stack([laws.gain_vector(law, r) for r in rows])
    tr = simulate_batch(law, G, experiments.plant(ref), experiments.EXPERIMENTS[ref].reference_text, duration,
                        current_limit=lim, record_estimates=False)
    m = metrics(tr.t, tr.e1, tr.u, r=tr.r, saturated=tr.saturated, current_limit=tr.current_limit)
    u_rms = np.sqrt(np.mean(tr.u[:, 10::10] ** 2, axis=1))   # over the (5.1) samples
    return [{**{k: float(np.asarray(v)[i]) for k, v in m.items()}, 'u_rms': float(u_rms[i])}
            for i in range(G.shape[0])]


def reread(lam: float) -> dict:
    from ehss_controller.laws import PAPER_REREAD
    return dict(PAPER_REREAD, **{'lambda': float(lam)})


def best_lambda(ref: str, lim: float, duration: float, quick: bool) -> dict:
    """Best lambda of the paper's box for the re-read law (coarse, then fine scan)."""
    coarse = np.arange(9.0, 16.0 + 1e-9, 0.5 if quick else 0.1)
    ms = batch('backstepping_paper', [reread(x) for x in coarse], ref, lim, duration)
    i = int(np.argmin([m['objective'] for m in ms]))
    fine = np.clip(np.arange(coarse[i] - 0.1, coarse[i] + 0.1 + 1e-9, 0.05 if quick else 0.005), 9.0, 16.0)
    mf = batch('backstepping_paper', [reread(x) for x in fine], ref, lim, duration)
    j = int(np.argmin([m['objective'] for m in mf]))
    return {'lambda': float(fine[j]), **mf[j]}


def smooth_lambda_max(lim: float, duration: float) -> dict:
    lams = np.arange(2.0, 16.0 + 1e-9, 0.5)
    ms = batch('backstepping_paper', [reread(x) for x in lams], 'step_0.2', lim, duration)
    smooth = [bool(m['steady_state_saturation_fraction'] < 0.01 and m['tv_u_per_s_ss'] < 0.1) for m in ms]
    ok = [float(x) for x, s in zip(lams, smooth, strict=True) if s]
    return {'lambdas': lams.tolist(), 'smooth': smooth, 'lambda_max_smooth': max(ok) if ok else None,
            'smooth_ranges': _ranges(lams, smooth),
            'at_limit_ss': [m['steady_state_saturation_fraction'] for m in ms],
            'ss_error': [m['steady_state_error'] for m in ms]}


def _ranges(xs, flags) -> str:
    """'2-3.5, 5.5-7' for the runs of True flags over the grid xs."""
    out, start, prev = [], None, None
    for x, f in zip(xs, flags, strict=True):
        if f and start is None:
            start = x
        if not f and start is not None:
            out.append(f'{start:g}-{prev:g}' if prev != start else f'{start:g}')
            start = None
        prev = x
    if start is not None:
        out.append(f'{start:g}-{prev:g}' if prev != start else f'{start:g}')
    return ', '.join(out) or 'none'


def claims(run: dict) -> dict:
    """The paper's claims (section 5) on the runs of one limit: per claim, per experiment holds or not."""
    out = {}
    bsc, abc, smc = run['BSC'], run['BSC+ABC'], run['SMC']
    out['BSC+ABC smooth (figs. 6, 8): < 5 % of the steady state at the limit and TV_ss <= SMC'] = {
        r: bool(abc[r]['steady_state_saturation_fraction'] < 0.05
                and abc[r]['tv_u_per_s_ss'] <= TV_REL * smc[r]['tv_u_per_s_ss'] + TV_ABS) for r in REFS}
    out['SMC chatters in steady state (TV_ss SMC > TV_ss BSC+ABC)'] = {
        r: bool(smc[r]['tv_u_per_s_ss'] > TV_REL * abc[r]['tv_u_per_s_ss'] + TV_ABS) for r in REFS}
    out['SMC has the smaller error (steady-state error SMC < BSC+ABC)'] = {
        r: bool(smc[r]['steady_state_error'] < abc[r]['steady_state_error']) for r in REFS}
    out['ABC improves the BSC (objective BSC+ABC < BSC)'] = {
        r: bool(abc[r]['objective'] < bsc[r]['objective']) for r in REFS}
    out['SMC unstable on sinusoids (max |e1| > 0.05 m)'] = {
        r: bool(smc[r]['max_error'] > 0.05) for r in ('sine', 'multisine')}
    out['BSC+ABC converges more slowly than SMC (settling time)'] = {
        r: bool(not np.isfinite(abc[r]['settling_time'])
                or abc[r]['settling_time'] >= smc[r]['settling_time'])
        for r in ('step_0.2', 'step_0.3')}
    out['BSC+ABC keeps a steady error under d (step 0.2: > 0.5 mm)'] = {
        'step_0.2': bool(abc['step_0.2']['steady_state_error'] > 5e-4)}
    return out


def markdown(res: dict) -> str:
    """The tables of docs/paper-notes.md ("The current limit") from a result dict."""
    lims = list(res['limits'])
    L = ['| | ' + ' | '.join(lims) + ' |', '|---|' + '---|' * len(lims)]
    t2 = [res['limits'][k]['table2'] for k in lims]
    pp = [res['limits'][k]['paper_lambda_on_step_0.2'] for k in lims]
    L.append('| Table 2 experiment: best lambda in [9, 16] | '
             + ' | '.join(f"{t['lambda']:.3f}" for t in t2) + ' |')
    L.append('| its objective (5.1) (paper: 2.1368) | ' + ' | '.join(
        f"{t['objective']:.4f} ({t['objective_over_paper']:.2f} x)" for t in t2) + ' |')
    L.append('| its u RMS over the (5.1) samples [mA] | '
             + ' | '.join(f"{1e3 * t['u_rms']:.1f}" for t in t2) + ' |')
    L.append("| objective at the paper's lambda = 13.5585 | "
             + ' | '.join(f"{q['objective']:.4f}" for q in pp) + ' |')
    L.append('| smooth lambdas of the re-read law (2-16, step 0.5) | ' + ' | '.join(
        res['limits'][k]['smooth_lambda']['smooth_ranges'] for k in lims) + ' |')
    sat = [[res['limits'][k]['runs']['BSC'][r]['steady_state_saturation_fraction']
            for r in ('step_0.2', 'step_0.3')] for k in lims]
    L.append('| BSC (re-read, lambda = 5): steady-state ticks at the limit, steps 0.2 / 0.3 | '
             + ' | '.join(f'{a:.0%} / {b:.0%}' for a, b in sat) + ' |')
    L.append('')
    L.append('| claim (section 5) | ' + ' | '.join(lims) + ' |')
    L.append('|---|' + '---|' * len(lims))
    for claim in res['limits'][lims[0]]['claims']:
        cells = []
        for k in lims:
            per = res['limits'][k]['claims'][claim]
            n = sum(per.values())
            cells.append(f'{n} of {len(per)}' if 0 < n < len(per) else ('holds' if n else 'no'))
        L.append(f"| {claim.replace('|', chr(92) + '|')} | " + ' | '.join(cells) + ' |')
    return '\n'.join(L)


def main(argv: list[str] | None = None) -> int:
    from ehss_lab.bench import Run

    ap = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    ap.add_argument('--quick', action='store_true', help='5 s episodes, coarse lambda scans')
    ap.add_argument('--out', type=Path, default=OUT)
    a = ap.parse_args(argv)
    run_ = Run('current_limit', a.out)
    dur = 5.0 if a.quick else 20.0
    res: dict = {'study': 'current_limit', 'duration_s': dur, 'limits_A': LIMITS, 'limits': {}}
    for lim in LIMITS:
        print(f'limit {1e3 * lim:g} mA ...', flush=True)
        run = {'BSC': {}, 'BSC+ABC': {}, 'SMC': {}, 'PID': {}}
        for ref in REFS:
            run['BSC'][ref] = batch('backstepping_paper', [reread(5.0)], ref, lim, dur)[0]
            run['BSC+ABC'][ref] = best_lambda(ref, lim, dur, a.quick)
            run['SMC'][ref] = batch('smc', [{}], ref, lim, dur)[0]
            run['PID'][ref] = batch('pid', [{}], ref, lim, dur)[0]
        paper_point = batch('backstepping_paper', [reread(PAPER_LAMBDA)], 'step_0.2', lim, dur)[0]
        t2 = run['BSC+ABC']['step_0.2']
        entry = {'runs': run, 'claims': claims(run), 'smooth_lambda': smooth_lambda_max(lim, dur),
                 'paper_lambda_on_step_0.2': paper_point,
                 'table2': {'objective': t2['objective'], 'lambda': t2['lambda'],
                            'objective_over_paper': t2['objective'] / PAPER_OBJECTIVE,
                            'effort_share': t2['objective_effort'] / t2['objective'], 'u_rms': t2['u_rms']}}
        res['limits'][f'{1e3 * lim:g}mA'] = entry
        print(f"  Table 2 experiment: best lambda {t2['lambda']:.4f}, objective {t2['objective']:.4f} "
              f"({t2['objective'] / PAPER_OBJECTIVE:.2f} x the paper's 2.1368), "
              f"u_rms {1e3 * t2['u_rms']:.1f} mA, at the limit {t2['saturation_fraction']:.0%}; "
              f"paper lambda: objective {paper_point['objective']:.4f}")
        print(f"  smooth lambdas (re-read law, 2-16 step 0.5): {entry['smooth_lambda']['smooth_ranges']}")
        for claim, per in entry['claims'].items():
            print(f'  {claim}: ' + ', '.join(f'{r} {"yes" if v else "no"}' for r, v in per.items()))
    objs = {k: v['table2']['objective'] for k, v in res['limits'].items()}
    res['closest_to_table2'] = min(objs, key=lambda k: abs(np.log(objs[k] / PAPER_OBJECTIVE)))
    print(f"closest to Table 2's 2.1368: {res['closest_to_table2']} ({objs})")
    print(markdown(res))
    run_.write(res)
    return 0


if __name__ == '__main__':
    sys.exit(main())

#!/usr/bin/env python3
"""Discrete-time study: the paper's adaptive backstepping under a zero-order hold at 1-20 kHz.

Runs the paper's first experiment (r = 0.2 m step, constant velocity disturbance d = 0.1 m/s, 20 s;
plant = ``closed_loop.paper_step_plant()``: Table 1 + contact load, controller nominal model = Table 1,
current limit 10 mA) with the backstepping law at control rates 1, 2, 5, 10, 20 kHz (the plant tick
shrinks to the control period above 1 kHz), for the paper-faithful configuration and three variants,
prints a table and writes studies/results/discrete_time.json.

Metrics (``ehss_controller.objective.metrics``): objective (5.1) (G1 = G2 = 1, samples every 0.01 s), RMS
error, steady-state error (mean |e1| over the last 25 % = 15..20 s), max |u|, fraction of ticks at the
current limit, total variation of u per second over the steady-state window.

Usage: studies/study_discrete_time.py [--duration 20] [--rates 1000,2000,5000,10000,20000] [--out PATH]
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

VARIANTS = {
    # the paper's law as printed, every garbled piece resolved in its most literal reading
    # (sign(h) restored, Delta F bounds F_max / F_max^3 as printed, eq. 3.8 with drift terms, SI regressor)
    'paper': {},
    # the same with the regressor normalised (SI units make gamma1 = 1e-10 explode; normalised it is inert)
    'paper_phi_norm': {'phi_scale': 1},
    # + boundary layer sat(h/epsilon), epsilon = 0.05
    'paper_phi_norm_sat': {'phi_scale': 1, 'sign_mode': 2, 'epsilon': 0.05},
    # + Delta F bounds derived from |delta_f| <= F_max = 10 N s/m (instead of the printed F_max, F_max^3)
    'paper_phi_norm_sat_fderived': {'phi_scale': 1, 'sign_mode': 2, 'epsilon': 0.05, 'fmax_mode': 1},
}


def run(duration: float, rates: list[int]) -> dict:
    from ehss_controller.closed_loop import paper_step_plant, simulate
    from ehss_controller.laws.common import PAPER_BACKSTEPPING
    from ehss_controller.objective import score_traces

    plant = paper_step_plant()
    simulate('backstepping_paper', PAPER_BACKSTEPPING, plant=plant, duration=0.01)  # JIT warm-up
    rows = []
    for vname, over in VARIANTS.items():
        gains = dict(PAPER_BACKSTEPPING, **over)
        for rate in rates:
            t0 = time.perf_counter()
            tr = simulate('backstepping_paper', gains, plant=plant, reference='step:0.2', duration=duration,
                          control_rate_hz=rate)
            wall = time.perf_counter() - t0
            m = {k: float(np.asarray(v).ravel()[0]) for k, v in score_traces(tr).items()}
            est = tr.estimates[0, -1]
            rows.append({
                'variant': vname, 'control_rate_hz': rate, 'gains': gains,
                'objective': m['objective'], 'rms_error': m['rms_error'],
                'steady_state_error': m['steady_state_error'], 'max_abs_u': m['max_abs_u'],
                'saturation_fraction': m['saturation_fraction'], 'tv_u_per_s_ss': m['tv_u_per_s_ss'],
                'final_error': float(tr.e1[0, -1]), 'diverged': bool(tr.diverged[0]),
                'estimates_finite': bool(np.all(np.isfinite(tr.estimates))),
                'theta3_hat_end': float(est[2]), 'wall_s': wall,
            })
    boundary = lambda_boundary(rates, min(duration, 10.0))
    return {
        'study': 'discrete_time', 'lambda_boundary': boundary,
        'experiment': 'paper step r = 0.2 m, d = 0.1 m/s, 20 s',
        'duration_s': duration, 'rates_hz': rates, 'current_limit_A': 0.01,
        'plant': 'closed_loop.paper_step_plant() (Table 1, contact load on, d = 0.1 m/s, RK4 n_sub = 2)',
        'nominal': 'Table 1 (controller does not know dkl, theta, delta_f, d)',
        'variants': VARIANTS, 'rows': rows,
        'machine': runtime.machine(),
        'date_utc': time.strftime('%Y-%m-%dT%H:%M:%SZ', time.gmtime()),
    }


LAMBDAS = tuple(float(x) for x in np.arange(2.0, 20.01, 0.5))


def lambda_boundary(rates: list[int], duration: float) -> list[dict]:
    """Largest lambda (grid 2..20 step 0.5) whose steady state is smooth at each rate: saturation fraction
    < 1 % and TV of u < 0.1 A/s over the last 25 % of a ``duration`` (10) s step run, with the lab's
    re-read options of the paper's law (``laws.PAPER_REREAD``: wide boundary layer epsilon = 0.5,
    k_sigma = 1000, derived Delta F bounds) so that only lambda varies; all lambdas of a rate in one batch
    kernel."""
    from ehss_controller import laws
    from ehss_controller.closed_loop import paper_step_plant, simulate_batch
    from ehss_controller.objective import score_traces

    G = np.stack([laws.gain_vector('backstepping_paper', dict(laws.PAPER_REREAD, **{'lambda': lam}))
                  for lam in LAMBDAS])
    out = []
    for rate in rates:
        tr = simulate_batch('backstepping_paper', G, plant=paper_step_plant(), reference='step:0.2',
                            duration=duration, control_rate_hz=rate)
        m = score_traces(tr)
        ss0 = int(0.75 * tr.t.size)
        sat_ss = tr.saturated[:, ss0:].mean(axis=1)
        smooth = (sat_ss < 0.01) & (m['tv_u_per_s_ss'] < 0.1) & ~tr.diverged
        ok = [lam for lam, s in zip(LAMBDAS, smooth, strict=True) if s]
        lam_max = max(ok) if ok else None
        out.append({'control_rate_hz': rate, 'lambda_max_smooth': lam_max, 'smooth_lambdas': ok,
                    'lambda4_T_at_max': None if lam_max is None else lam_max ** 4 / rate,
                    'steady_error_mm': [float(1e3 * x) for x in m['steady_state_error']]})
    return out


def table(result: dict) -> str:
    head = (f'{"variant":30s} {"rate kHz":>8s} {"obj (5.1)":>10s} {"RMS e mm":>9s} {"ss |e| mm":>9s} '
            f'{"max|u| mA":>9s} {"at limit":>8s} {"TV_ss A/s":>10s}')
    lines = [head, '-' * len(head)]
    for r in result['rows']:
        lines.append(f'{r["variant"]:30s} {r["control_rate_hz"] / 1000:8g} {r["objective"]:10.4g} '
                     f'{1e3 * r["rms_error"]:9.3g} {1e3 * r["steady_state_error"]:9.3g} '
                     f'{1e3 * r["max_abs_u"]:9.3g} {r["saturation_fraction"]:8.3f} {r["tv_u_per_s_ss"]:10.3g}'
                     + ('' if r['estimates_finite'] else '  (estimates non-finite)'))
    lines += ['', 'largest smooth lambda (grid 2..20, step 0.5; shipped defaults, lambda varied):',
              f'{"rate kHz":>8s} {"lambda_max":>10s} {"lambda^4 T":>10s}']
    for b in result.get('lambda_boundary', []):
        lm = b['lambda_max_smooth']
        lines.append(f'{b["control_rate_hz"] / 1000:8g} {lm if lm is not None else float("nan"):10g} '
                     f'{b["lambda4_T_at_max"] if lm is not None else float("nan"):10.3g}  smooth: '
                     + ' '.join(f'{x:g}' for x in b['smooth_lambdas']))
    return '\n'.join(lines)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split('\n')[0])
    ap.add_argument('--duration', type=float, default=20.0)
    ap.add_argument('--rates', default='1000,2000,5000,10000,20000')
    ap.add_argument('--out', default=str(ROOT / 'studies' / 'results' / 'discrete_time.json'))
    a = ap.parse_args(argv)
    result = run(a.duration, [int(x) for x in a.rates.split(',')])
    print(table(result))
    out = Path(a.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(result, indent=1))
    print(f'wrote {out}')
    return 0


if __name__ == '__main__':
    sys.exit(main())

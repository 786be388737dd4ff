#!/usr/bin/env python3
"""Step-size carry-over, measured on the envelope study's cases (kernel only, seconds instead of the
envelope study's Radau hour).

For every case of ``studies/study_plant_envelope.py`` (same commands, states, plants; 2 s at 1 kHz):

- **carry**: the plant kernel as the lab runs it (``run_ticks_stats``: the first attempt of a tick uses the
  step the previous tick ended with);
- **fresh**: the same kernel started afresh at every tick (``plant_tick_stats(..., h=0)`` tick by tick:
  the first attempt tries the whole tick, the scheme before plant kernel version 3 with today's ktanh);
- **reference**: the same kernel at tolerance ``--ref-tolerance`` (default 1e-11 m/s, 1000x tighter) and
  ``max_substeps`` 10000, with carry-over -- a self-convergence reference, not the envelope study's Radau
  (its deviation from a 10x looser run is printed as the reference's own error).

Per case: attempts / rejections per tick of both schemes and their largest |dx1|/Pd and |dx3| against the
reference. Writes studies/results/step_carry.json.

    studies/study_step_carry.py [--quick] [--out studies/results/step_carry.json]
"""
from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / 'studies'))

import study_plant_envelope as env  # noqa: E402


def _fresh(x0: np.ndarray, U: np.ndarray, p: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    from ehss_plant import model as m
    dt = p[m.P_DT]
    X = np.empty((U.size + 1, 4))
    X[0] = x = np.asarray(x0, dtype=float)
    att = np.empty(U.size, dtype=np.int64)
    rej = np.empty(U.size, dtype=np.int64)
    for k in range(U.size):
        x, att[k], rej[k], _, _ = m.plant_tick_stats(x, float(U[k]), k * dt, p, 0.0, 0.0)
        X[k + 1] = x
    return X, att, rej


def _dev(X: np.ndarray, Xr: np.ndarray, pd: float) -> tuple:
    e1, e3 = np.abs(X[:, 0] - Xr[:, 0]).max() / pd, np.abs(X[:, 2] - Xr[:, 2]).max()
    return (float(e1), float(e3)) if np.isfinite(e1) and np.isfinite(e3) else (None, None)


def one(name: str, plant_kw: dict, x0: np.ndarray, U: np.ndarray, ref_tol: float) -> dict:
    from ehss_plant import model as m
    from ehss_plant.model import PlantParams
    params = PlantParams(**plant_kw)
    p = params.pack()
    x0 = np.asarray(x0, dtype=float)
    Z = np.zeros(U.size)
    Xc, ac, rc, fc = m.run_ticks_stats(x0, U, 0.0, p, Z)
    Xf, af, rf = _fresh(x0, U, p)
    tight = params.replace(tolerance=ref_tol, max_substeps=10000)
    Xr, ar, _, fr = m.run_ticks_stats(x0, U, 0.0, tight.pack(), Z)
    Xr10, _, _, _ = m.run_ticks_stats(x0, U, 0.0, params.replace(tolerance=10 * ref_tol,
                                                                 max_substeps=10000).pack(), Z)
    held = plant_kw.get('relief_flow', 1.0) != 0.0
    c1, c3 = _dev(Xc, Xr, params.Pd)
    f1, f3 = _dev(Xf, Xr, params.Pd)
    r1, r3 = _dev(Xr10, Xr, params.Pd)
    ok = None if not held else bool(c1 is not None and c1 <= env.TARGET_X1 and c3 <= env.TARGET_X3
                                    and np.abs(Xc[:, 0]).max() <= params.Pd and fc.sum() == 0)
    return {'case': name, 'plant': plant_kw, 'ticks': int(U.size), 'held_to_targets': held,
            'carry': {'attempts_mean': float(ac.mean()), 'attempts_max': int(ac.max()),
                      'rejected_mean': float(rc.mean()), 'forced_total': int(fc.sum()),
                      'max_abs_dx1_over_Pd': c1, 'max_abs_dx3_m': c3,
                      'max_abs_x1_over_Pd': float(np.abs(Xc[:, 0]).max() / params.Pd)},
            'fresh': {'attempts_mean': float(af.mean()), 'attempts_max': int(af.max()),
                      'rejected_mean': float(rf.mean()), 'max_abs_dx1_over_Pd': f1, 'max_abs_dx3_m': f3},
            'reference': {'tolerance': ref_tol, 'attempts_mean': float(ar.mean()),
                          'forced_total': int(fr.sum()),
                          'self_error_dx1_over_Pd': r1, 'self_error_dx3_m': r3},
            'within_targets': ok}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split('\n')[0])
    ap.add_argument('--quick', action='store_true', help='0.2 s per case instead of 2 s')
    ap.add_argument('--ref-tolerance', type=float, default=1e-11, help='tolerance of the reference [m/s]')
    ap.add_argument('--out', default=str(ROOT / 'studies' / 'results' / 'step_carry.json'))
    args = ap.parse_args(argv)
    from ehss_lab.bench import Run
    from ehss_plant.kernel_version import PLANT_KERNEL_VERSION
    from ehss_plant.model import PlantParams

    run = Run('step_carry', args.out)
    duration = 0.2 if args.quick else 2.0
    base = PlantParams()
    n = int(round(duration / base.dt))
    jobs = [(k, {}, x0, U) for k, (x0, U) in env._open_loop_cases(n, base.rated_current, base.Pd).items()]
    jobs += [(k, {'disturbance': 'constant', 'dist_amplitude': 0.1}, x0, U)
             for k, (x0, U) in env._bsc_cases(duration).items()]
    jobs += env._why_cases(n, base.rated_current)
    print(f'{"case":45s} {"attempts carry / fresh":>23s} {"rejected":>11s} {"dx3 carry":>10s} '
          f'{"dx3 fresh":>10s} {"dx1/Pd carry":>12s} {"ref dx3":>8s}', flush=True)
    rows = []
    t0 = time.perf_counter()
    for name, kw, x0, U in jobs:
        r = one(name, kw, x0, U, args.ref_tolerance)
        rows.append(r)
        c, f = r['carry'], r['fresh']
        print(f'{name[:45]:45s} {c["attempts_mean"]:7.2f} ({c["attempts_max"]:2d}) / '
              f'{f["attempts_mean"]:6.2f} ({f["attempts_max"]:2d}) '
              f'{c["rejected_mean"]:5.2f}/{f["rejected_mean"]:5.2f} '
              f'{env._fmt(c["max_abs_dx3_m"]):>10s} {env._fmt(f["max_abs_dx3_m"]):>10s} '
              f'{env._fmt(c["max_abs_dx1_over_Pd"]):>12s} {env._fmt(r["reference"]["self_error_dx3_m"]):>8s}',
              flush=True)
    held = [r for r in rows if r['held_to_targets']]
    summary = {'all_within_targets': all(r['within_targets'] for r in held),
               'attempts_mean_carry': {r['case']: r['carry']['attempts_mean'] for r in rows},
               'attempts_mean_fresh': {r['case']: r['fresh']['attempts_mean'] for r in rows},
               'worst_dx3_m_carry': max(r['carry']['max_abs_dx3_m'] for r in held),
               'worst_dx1_over_Pd_carry': max(r['carry']['max_abs_dx1_over_Pd'] for r in held),
               'max_attempts_per_tick_carry': max(r['carry']['attempts_max'] for r in held),
               'forced_total_carry': sum(r['carry']['forced_total'] for r in held),
               'elapsed_s': time.perf_counter() - t0}
    print({k: v for k, v in summary.items() if not isinstance(v, dict)})
    run.write({'duration_s': duration, 'plant_kernel_version': PLANT_KERNEL_VERSION,
               'reference': f'the kernel at tolerance {args.ref_tolerance:g} m/s, max_substeps 10000 (carry)',
               'targets': {'max_abs_dx3_m': env.TARGET_X3, 'max_abs_dx1_over_Pd': env.TARGET_X1},
               'summary': summary, 'cases': rows})
    return 0 if summary['all_within_targets'] else 1


if __name__ == '__main__':
    raise SystemExit(main())

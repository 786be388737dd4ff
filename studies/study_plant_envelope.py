#!/usr/bin/env python3
"""Envelope study: the plant kernel against solve_ivp Radau (rtol 1e-10) over the whole input envelope.

Every case runs 2 s at the 1 kHz control tick (zero-order hold); the reference integrates the same right-
hand side (``ehss_plant.model.derivative``) tick by tick with the same held commands. Cases: constant
currents (1 mA, 10 mA, rated), bang-bang at the rated current every tick, a random telegraph
(-rated/0/+rated held 20 ticks), random +-rated/0 every tick, the valve held at its rating for 0.1 s then
closed or reversed, states started at +-0.999 Pd, and the paper's backstepping law
(``backstepping_paper``) at Table 2's optimum (lambda = 13.5585, gamma1 = 1e-10, the other gains as the
Table 2 ABC run fixes them; controller limit 10 mA; plant with d = 0.1 m/s) on the four references: its
commands are recorded from the closed-loop simulator (which runs this kernel) and replayed. For each case:
the largest |x1 - x1_ref| / Pd and |x3 - x3_ref|, the largest |x1| / Pd, the kernel's step attempts /
rejections / forced steps per tick, and the same errors for today's-scheme baseline (3 classic RK4 sub-
steps per tick on the same right-hand side). Cases marked "without relief valves" / "literal contact term"
run the model without the element that bounds |x1| (for the record of why it is there; they are not held
to the targets).

Scheme comparison on the same cases and references (the price of accuracy): classic RK4 with 3 (the
previous kernel), 16, 64 and 128 sub-steps per tick, and the kernel at tolerances 1e-7, 3e-8 and 1e-9 m/s.

Targets (docs/plant.md): |dx3| <= 1e-6 m and |dx1| <= 1e-5 Pd in every case; |x1| <= Pd at every tick.

Usage: studies/study_plant_envelope.py [--quick] [--jobs 2] [--out studies/results/plant_envelope.json]
[--docs [docs/plant.md]] [--docs-only] (--docs: rewrite the marked "Envelope validation" block of the doc from
the result; --docs-only: from the existing result file, without running)
(~40 min on the loaded 2-vCPU VM with 2 jobs: Radau needs up to 0.3 s per bang-bang tick; --quick: 0.2 s
cases, ~2 min). The result file is rewritten after every case ("complete": false until the last).
"""
from __future__ import annotations

import argparse
import multiprocessing as mp
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]

TARGET_X3 = 1e-6     # m
TARGET_X1 = 1e-5     # of Pd
WHY_DURATION = 0.3   # s, the reversed case without the relief valves


def _open_loop_cases(n: int, rated: float, pd: float) -> dict:
    rng = np.random.default_rng(42)
    z = np.zeros(4)
    tele = rated * np.repeat(rng.choice([-1.0, 0.0, 1.0], n // 20 + 1), 20)[:n]
    per_tick = rated * rng.choice([-1.0, 0.0, 1.0], n)
    hold = min(100, n // 2)
    return {
        'constant 1 mA': (z, np.full(n, 1e-3)),
        'constant 10 mA': (z, np.full(n, 1e-2)),
        'constant rated': (z, np.full(n, rated)),
        'bang-bang at rated every tick': (z, rated * (-1.0) ** np.arange(n)),
        'random telegraph (rated, held 20 ticks)': (z, tele),
        'random -rated/0/+rated every tick': (z, per_tick),
        'rated 0.1 s, then closed': (z, np.r_[np.full(hold, rated), np.zeros(n - hold)]),
        'rated 0.1 s, then reversed': (z, np.r_[np.full(hold, rated), np.full(n - hold, -rated)]),
        'start at +0.999 Pd, valve closed': (np.array([0.999 * pd, 0.0, 0.0, 0.0]), np.zeros(n)),
        'start at -0.999 Pd, valve at -rated': (np.array([-0.999 * pd, 0.0, 0.0, 0.0]), np.full(n, -rated)),
    }


def _bsc_cases(duration: float) -> dict:
    from ehss_controller import laws
    from ehss_controller.closed_loop import paper_step_plant, simulate
    from ehss_controller.reference import PAPER_REFERENCES
    from ehss_lab.bench import paper_optimum

    plant = paper_step_plant()
    law, gains = paper_optimum()
    g = laws.gain_vector(law, gains)
    out = {}
    for name, spec in PAPER_REFERENCES.items():
        tr = simulate(law, g, plant, spec, duration=duration)
        out[f'backstepping optimum, {name}'] = (plant.initial_state(), tr.u[0, :-1].copy())
    return out


def _why_cases(n: int, rated: float) -> list:
    """What the true solution does without the relief valves (and with theta2 xi2^2 unbounded). The
    reversed case runs WHY_DURATION only: after the reversal the load pressure hovers at the signed root's
    singular point D = 0, where Radau needs hours for 2 s."""
    hold = min(100, n // 2)
    n_rev = min(n, int(round(WHY_DURATION / 1e-3)))
    close = np.r_[np.full(hold, rated), np.zeros(n - hold)]
    reverse = np.r_[np.full(hold, rated), np.full(n_rev - hold, -rated)]
    square = rated * np.sign(np.sin(2 * np.pi * 2.33 * np.arange(n) * 1e-3) + 1e-9)
    z = np.zeros(4)
    no_relief = {'relief_flow': 0.0}
    literal = {'relief_flow': 0.0, 'contact_vsat': 0.0}
    return [('without relief valves: rated 0.1 s, then closed', no_relief, z, close),
            ('without relief valves: rated 0.1 s, then reversed', no_relief, z, reverse),
            ('without relief valves, literal contact term: rated 2.33 Hz square wave', literal, z, square)]


def _radau(p: np.ndarray, x0: np.ndarray, U: np.ndarray) -> tuple[np.ndarray, int]:
    from scipy.integrate import solve_ivp

    from ehss_plant import model as m
    dt = p[m.P_DT]
    atol = np.array([1e-10 * p[m.P_PD], 1e-13, 1e-13, 1e-13])
    X = np.empty((U.size + 1, 4))
    X[0] = x = np.array(x0, dtype=float)
    nfev = 0
    for k in range(U.size):
        u = float(U[k])
        if p[m.P_TAU_V] <= 0.0:
            x[3] = m.limit_current(u, p)
        sol = solve_ivp(lambda t, y, u=u: m.derivative(t, y, u, p, 0.0), (k * dt, (k + 1) * dt), x,
                        method='Radau', rtol=1e-10, atol=atol)
        if not sol.success:
            raise RuntimeError(f'Radau failed at tick {k}: {sol.message}')
        nfev += sol.nfev
        x = sol.y[:, -1].copy()
        X[k + 1] = x
    return X, nfev


def _err(X: np.ndarray, Xr: np.ndarray, pd: float) -> tuple:
    """(max |dx1|/Pd, max |dx3|) or (None, None) when the run diverged."""
    e1, e3 = np.abs(X[:, 0] - Xr[:, 0]).max() / pd, np.abs(X[:, 2] - Xr[:, 2]).max()
    return (float(e1), float(e3)) if np.isfinite(e1) and np.isfinite(e3) else (None, None)


def _schemes(params, x0: np.ndarray, U: np.ndarray, Xr: np.ndarray) -> dict:
    """Errors and right-hand sides per tick of RK4 with n sub-steps and of the kernel at other tolerances."""
    from ehss_lab.plant_rk4 import rk4_states as rk4_run
    from ehss_plant import model as m
    out = {}
    for n in (3, 16, 64, 128):
        e1, e3 = _err(rk4_run(x0, U, params.pack(), n), Xr, params.Pd)
        out[f'rk4 x{n}'] = {'dx1_over_Pd': e1, 'dx3_m': e3, 'rhs_per_tick': 4 * n}
    for tol in (1e-7, 3e-8, 1e-9):
        pt = params.replace(tolerance=tol).pack()
        X, att, _, forced = m.run_ticks_stats(x0, U, 0.0, pt, np.zeros(U.size))
        e1, e3 = _err(X, Xr, params.Pd)
        out[f'kernel tolerance {tol:g}'] = {'dx1_over_Pd': e1, 'dx3_m': e3,
                                             'rhs_per_tick': float(1 + 6 * att.mean()),
                                             'forced': int(forced.sum())}
    return out


def _one(job: tuple) -> dict:
    name, plant_kw, x0, U = job
    from ehss_lab.plant_rk4 import rk4_states as rk4_run
    from ehss_plant import model as m
    from ehss_plant.model import PlantParams
    params = PlantParams(**plant_kw)
    p = params.pack()
    pd = params.Pd
    t0 = time.perf_counter()
    Xr, nfev = _radau(p, x0, U)
    t_ref = time.perf_counter() - t0
    X, att, rej, forced = m.run_ticks_stats(np.asarray(x0, float), U, 0.0, p, np.zeros(U.size))
    Xo = rk4_run(np.asarray(x0, float), U, p, 3)  # the previous kernel's scheme
    e1, e3 = float(np.abs(X[:, 0] - Xr[:, 0]).max() / pd), float(np.abs(X[:, 2] - Xr[:, 2]).max())
    schemes = _schemes(params, np.asarray(x0, float), U, Xr)
    o1, o3 = np.abs(Xo[:, 0] - Xr[:, 0]).max() / pd, np.abs(Xo[:, 2] - Xr[:, 2]).max()
    why = bool(plant_kw.get('relief_flow', 1.0) == 0.0)
    row = {'case': name, 'plant': plant_kw, 'ticks': int(U.size), 'held_to_targets': not why,
           'max_abs_dx1_over_Pd': e1, 'max_abs_dx3_m': e3,
           'max_abs_x1_over_Pd': float(np.abs(X[:, 0]).max() / pd),
           'ref_max_abs_x1_over_Pd': float(np.abs(Xr[:, 0]).max() / pd),
           'attempts_mean': float(att.mean()), 'attempts_max': int(att.max()),
           'rejected_mean': float(rej.mean()), 'forced_total': int(forced.sum()),
           'rhs_per_tick_mean': float(1 + 6 * att.mean()), 'rhs_per_tick_max': int(1 + 6 * att.max()),
           'rk4x3_max_abs_dx1_over_Pd': float(o1) if np.isfinite(o1) else None,
           'rk4x3_max_abs_dx3_m': float(o3) if np.isfinite(o3) else None,
           'rk4x3_max_abs_x1_over_Pd': (float(np.nanmax(np.abs(Xo[:, 0])) / pd) if np.isfinite(Xo[:, 0]).any()
                                        else None),
           'radau_rhs_evaluations': int(nfev), 'radau_s': t_ref, 'schemes': schemes,
           'pass': None if why else bool(e3 <= TARGET_X3 and e1 <= TARGET_X1
                                         and np.abs(X[:, 0]).max() <= pd and forced.sum() == 0)}
    print(f'{name:45s} dx1/Pd {e1:8.1e} dx3 {e3:8.1e} max|x1|/Pd {row["max_abs_x1_over_Pd"]:.4f} '
          f'attempts {att.mean():5.1f} (max {att.max()}) | RK4x3 dx3 {o3:8.1e} | Radau {t_ref:5.0f} s',
          flush=True)
    return row


def _payload(duration: float, rows: list[dict], summary: dict | None) -> dict:
    from ehss_lab.bench import paper_optimum
    from ehss_plant.model import PlantParams
    base = PlantParams()
    law, gains = paper_optimum()
    return {'duration_s': duration, 'reversed_without_relief_duration_s': min(duration, WHY_DURATION),
            'reference': 'solve_ivp Radau rtol 1e-10, atol (1e-10 Pd, 1e-13, 1e-13, 1e-13), tick by tick '
                         'with the held commands',
            'targets': {'max_abs_dx3_m': TARGET_X3, 'max_abs_dx1_over_Pd': TARGET_X1, 'abs_x1_over_Pd': 1.0},
            'kernel': {k: getattr(base, k) for k in ('tolerance', 'max_substeps', 'rated_current',
                                                     'relief_crack', 'relief_flow', 'contact_vsat')},
            'bsc_law': law, 'bsc_gains': gains, 'complete': summary is not None, 'summary': summary,
            'cases': rows}


def _run_all(jobs: list, n_jobs: int, run, duration: float) -> list[dict]:
    """Run the cases (in parallel processes), writing the result file after each one (partial until the
    last), in the order of ``jobs``."""
    order = {j[0]: i for i, j in enumerate(jobs)}
    rows: list[dict] = []
    with mp.get_context('spawn').Pool(max(1, n_jobs)) as pool:
        for row in pool.imap_unordered(_one, jobs, chunksize=1):
            rows.append(row)
            rows.sort(key=lambda r: order[r['case']])
            run.write(_payload(duration, rows, None))
    return rows


DOC_BEGIN, DOC_END = '<!-- envelope-study:begin -->', '<!-- envelope-study:end -->'


def _fmt(v, spec: str = '.1e') -> str:
    return '–' if v is None else format(v, spec)


def _row(r: dict) -> str:
    verdict = {True: 'PASS', False: 'FAIL', None: '(not held)'}[r['pass']]
    return (f"| {r['case']} | {_fmt(r['max_abs_dx1_over_Pd'])} | {_fmt(r['max_abs_dx3_m'])} | "
            f"{r['max_abs_x1_over_Pd']:.3f} ({r['ref_max_abs_x1_over_Pd']:.3f}) | "
            f"{r['attempts_mean']:.1f} / {r['attempts_max']} | {r['rejected_mean']:.1f} | "
            f"{_fmt(r['rk4x3_max_abs_dx3_m'])} | {verdict} |")


def _verdict(d: dict) -> str:
    s, t = d['summary'], d['targets']
    held = [r for r in d['cases'] if r['held_to_targets']]

    def pf(ok: bool) -> str:
        return 'PASS' if ok else 'FAIL'
    return '\n'.join([
        f"- |Δx3| ≤ {t['max_abs_dx3_m']:g} m: worst {s['worst_dx3_m']:.2g} m — "
        f"**{pf(s['worst_dx3_m'] <= t['max_abs_dx3_m'])}**",
        f"- |Δx1| ≤ {t['max_abs_dx1_over_Pd']:g} Pd: worst {s['worst_dx1_over_Pd']:.2g} Pd — "
        f"**{pf(s['worst_dx1_over_Pd'] <= t['max_abs_dx1_over_Pd'])}**",
        f"- |x1| ≤ Pd at every tick: worst {s['worst_abs_x1_over_Pd']:.4f} Pd — "
        f"**{pf(s['worst_abs_x1_over_Pd'] <= t['abs_x1_over_Pd'])}**",
        f"- bounded work: at most {s['max_attempts_per_tick']} of {d['kernel']['max_substeps']} attempts per "
        f"tick, "
        f"{s['forced_total']} forced steps — **{pf(s['forced_total'] == 0)}**",
        f"- all {len(held)} cases held to the targets: **{pf(s['all_pass'])}**"])


def render_docs(data: dict) -> str:
    """The "Envelope validation" block of docs/plant.md (between DOC_BEGIN and DOC_END) from a result."""
    mach = data['machine']
    load = mach.get('loadavg_at_start', [0])[0], mach.get('loadavg_at_end', [0])[0]
    head = ('| case | max \\|Δx1\\|/Pd | max \\|Δx3\\| [m] | max \\|x1\\|/Pd (Radau) | attempts mean / max | '
            'rejected / tick | RK4×3 max \\|Δx3\\| [m] | targets |\n|---|---|---|---|---|---|---|---|')
    return '\n'.join([
        DOC_BEGIN,
        f"`studies/study_plant_envelope.py` → `studies/results/plant_envelope.json` ({data['date']}; "
        f"{mach['cpus']} vCPU {mach['cpu']}, load average {load[0]:.1f} at the start and {load[1]:.1f} "
        f"at the end; {data.get('elapsed_s', 0):.0f} s). Each case {data['duration_s']:g} s at 1 kHz against "
        f"{data['reference']}; the backstepping cases run `{data.get('bsc_law', 'backstepping')}` at λ = "
        f"{data['bsc_gains']['lambda']}, γ1 = {data['bsc_gains']['gamma1']:g} (plant d = 0.1 m/s), their "
        f"commands recorded from the closed loop and replayed. RK4×3 = the previous scheme (3 RK4 sub-steps "
        f"per tick) on the same model (– = diverged). Kernel: tolerance {data['kernel']['tolerance']:g} m/s, "
        f"max_substeps {data['kernel']['max_substeps']}, relief {data['kernel']['relief_flow']:g} m³/s at "
        f"Pd, crack {data['kernel']['relief_crack']:g} Pd.",
        '', head, *(_row(r) for r in data['cases']), '',
        'Targets: |Δx3| ≤ 10⁻⁶ m and |Δx1| ≤ 10⁻⁵ Pd over 2 s in every case held to them, |x1| ≤ Pd at '
        'every tick (the cases without relief valves are the record of why they are there):', '',
        _verdict(data), DOC_END])


def write_docs(data: dict, doc: Path) -> None:
    """Replace the marked block of ``doc`` with ``render_docs(data)``."""
    text = doc.read_text()
    a, b = text.find(DOC_BEGIN), text.find(DOC_END)
    if a < 0 or b < a:
        raise SystemExit(f'{doc}: no {DOC_BEGIN} ... {DOC_END} block to fill')
    doc.write_text(text[:a] + render_docs(data) + text[b + len(DOC_END):])
    print(f'wrote the envelope block of {doc}')


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split('\n')[0])
    ap.add_argument('--quick', action='store_true', help='0.2 s per case instead of 2 s')
    ap.add_argument('--jobs', type=int, default=2, help='parallel reference integrations (default 2)')
    ap.add_argument('--out', default=str(ROOT / 'studies' / 'results' / 'plant_envelope.json'))
    ap.add_argument('--docs', nargs='?', const=str(ROOT / 'docs' / 'plant.md'), default=None,
                    help='write the "Envelope validation" block of this doc (default docs/plant.md) '
                         'from the result')
    ap.add_argument('--docs-only', action='store_true',
                    help='only render --docs from the existing --out file')
    args = ap.parse_args()
    if args.docs_only:
        import json
        write_docs(json.loads(Path(args.out).read_text()), Path(args.docs or ROOT / 'docs' / 'plant.md'))
        return 0
    from ehss_lab.bench import Run
    from ehss_plant.model import PlantParams

    run = Run('plant_envelope', args.out)
    duration = 0.2 if args.quick else 2.0
    base = PlantParams()
    n = int(round(duration / base.dt))
    jobs = [(k, {}, x0, U) for k, (x0, U) in _open_loop_cases(n, base.rated_current, base.Pd).items()]
    jobs += [(k, {'disturbance': 'constant', 'dist_amplitude': 0.1}, x0, U)
             for k, (x0, U) in _bsc_cases(duration).items()]
    jobs += _why_cases(n, base.rated_current)
    print(f'{len(jobs)} cases x {duration:g} s, {args.jobs} jobs', flush=True)
    rows = _run_all(jobs, args.jobs, run, duration)
    held = [r for r in rows if r['held_to_targets']]
    summary = {'all_pass': all(r['pass'] for r in held),
               'worst_dx1_over_Pd': max(r['max_abs_dx1_over_Pd'] for r in held),
               'worst_dx3_m': max(r['max_abs_dx3_m'] for r in held),
               'worst_abs_x1_over_Pd': max(r['max_abs_x1_over_Pd'] for r in held),
               'max_attempts_per_tick': max(r['attempts_max'] for r in held),
               'forced_total': sum(r['forced_total'] for r in held),
               'without_relief_ref_max_abs_x1_over_Pd': {r['case']: r['ref_max_abs_x1_over_Pd']
                                                         for r in rows if not r['held_to_targets']}}
    print(summary)
    run.write(_payload(duration, rows, summary))
    if args.docs and not args.quick:
        import json
        write_docs(json.loads(Path(args.out).read_text()), Path(args.docs))
    return 0 if summary['all_pass'] else 1


if __name__ == '__main__':
    raise SystemExit(main())

#!/usr/bin/env python3
"""Adaptation study of the ``backstepping`` law (studies/results/adaptation.json,
docs/figures/adaptation.png).

All runs: closed_loop.simulate at 1 kHz, 20 s (40 s for the convergence runs), controller current limit
10 mA, controller nominal model = Table 1 (it knows kl, not dkl, the contact load or d).

1. ``convergence``: the 0.2 m step with d = 0.1 m/s, shipped gains. (a) contact load off: the unknowns are
   exactly the constants d = 0.1 m/s and dkl = 2500 N/m; (b) the paper's plant (contact load on): dkl_hat
   should reach the effective stiffness error beta(x_ss) - kl of the true plant at the final state. Final
   estimates, errors, and the time after which each stays within 1 % of its target.
2. ``on_off``: adaptation on (shipped) against off (gamma1 = 0 and omega_d = 0: d_hat = dkl_hat = 0),
   against the Lyapunov gradient alone (omega_d = 0: no prediction-error term in the d_hat law) and against
   the observer alone (gamma1 = 0: d_hat from the prediction error only, dkl_hat = 0), on the
   paper's plant, on a drifting plant (d = 0.1 m/s, 40 K temperature ramp 2-12 s: B -20 %, b0 -40 %,
   stiffness step +5000 N/m at 10 s) and with an unknown d on all four references.
3. ``paper_law``: the paper's law (``backstepping_paper``, the lab's re-read options) with its adaptation
   gain at both ends of the paper's range (1e-10, 1e-7) and off: inert.
4. ``reread_steady_state``: where the 17 mm steady error of the re-read law at lambda = 5 comes from
   (d alone, stiffness alone, both; the share of the surface offset that holds the valve current).

Usage: studies/study_adaptation.py [--quick] [--no-plot]
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
OUT = ROOT / 'studies' / 'results' / 'adaptation.json'
FIG = ROOT / 'docs' / 'figures' / 'adaptation.png'
OFF = {'gamma1': 0.0, 'omega_d': 0.0}
OBSERVER_ONLY = {'gamma1': 0.0}
GRADIENT_ONLY = {'omega_d': 0.0}
MODES = (('on', None), ('gradient_only', GRADIENT_ONLY), ('observer_only', OBSERVER_ONLY), ('off', OFF))


def drift_plant(ref: str = 'step_0.2'):
    from ehss_controller import experiments
    return experiments.plant(ref, disturbance='constant', dist_amplitude=0.1, temperature='ramp',
                             temp_delta=40.0, temp_t0=2.0, temp_tau=10.0, dkl_step=5000.0, dkl_step_time=10.0)


def metrics_of(tr) -> dict:
    from ehss_controller.objective import score_traces
    m = {k: float(np.asarray(v).ravel()[0]) for k, v in score_traces(tr).items()}
    return {k: m[k] for k in ('objective', 'rms_error', 'steady_state_error', 'steady_state_max_error',
                              'max_abs_u', 'saturation_fraction', 'steady_state_saturation_fraction',
                              'tv_u_per_s_ss', 'settling_time')}


def settle_time(t: np.ndarray, x: np.ndarray, target: float, rel: float = 0.01) -> float:
    """First time after which |x - target| <= rel |target| to the end (NaN if never)."""
    bad = np.flatnonzero(np.abs(x - target) > rel * abs(target))
    if bad.size == 0:
        return 0.0
    return float(t[bad[-1] + 1]) if bad[-1] + 1 < t.size else float('nan')


def convergence(duration: float) -> tuple[dict, dict]:
    from ehss_controller import experiments
    from ehss_controller.closed_loop import simulate
    from ehss_plant.model import load_stiffness

    out, traces = {}, {}
    for name, plant in (('contact_off', experiments.plant('step_0.2', contact=False)),
                        ('paper_plant', experiments.plant('step_0.2'))):
        tr = simulate('backstepping', None, plant, experiments.EXPERIMENTS['step_0.2'].reference_text,
                      duration=duration)
        i_d, i_k = tr.estimate_names.index('d_hat'), tr.estimate_names.index('dkl_hat')
        x_end = np.array([tr.pressure[0, -1], tr.velocity[0, -1], tr.position[0, -1], tr.u[0, -1]])
        dkl_true = float(load_stiffness(tr.t[-1], x_end, plant.pack()) - plant.kl)
        d_hat, k_hat = tr.estimates[0, :, i_d], tr.estimates[0, :, i_k]
        out[name] = {'d_true': 0.1, 'd_hat_end': float(d_hat[-1]), 'dkl_true': dkl_true,
                     'dkl_true_note': 'beta(x_end) - kl of the true plant (dkl + contact load at the end)',
                     'dkl_hat_end': float(k_hat[-1]),
                     'd_settle_1pct_s': settle_time(tr.t, d_hat, 0.1),
                     'dkl_settle_1pct_s': settle_time(tr.t, k_hat, dkl_true),
                     'final_error_m': float(tr.e1[0, -1]), **metrics_of(tr)}
        traces[name] = tr
    return out, traces


def on_off(duration: float) -> tuple[dict, dict]:
    from ehss_controller import experiments
    from ehss_controller.closed_loop import simulate

    cases = {'paper_plant': [('step_0.2', experiments.plant('step_0.2'))],
             'drift': [(r, drift_plant(r)) for r in experiments.EXPERIMENTS],
             'unknown_d': [(r, experiments.plant(r, disturbance='constant', dist_amplitude=0.1))
                           for r in experiments.EXPERIMENTS]}
    out, traces = {}, {}
    for case, runs in cases.items():
        out[case] = {}
        for ref, plant in runs:
            row = {}
            for mode, gains in MODES:
                tr = simulate('backstepping', gains, plant, experiments.EXPERIMENTS[ref].reference_text,
                              duration=duration)
                row[mode] = metrics_of(tr)
                if case == 'drift' and ref == 'step_0.2':
                    traces[mode] = tr
            row['on_better'] = row['on']['objective'] < row['off']['objective']
            out[case][ref] = row
    return out, traces


def paper_law(duration: float) -> dict:
    from ehss_controller import experiments
    from ehss_controller.closed_loop import simulate
    from ehss_controller.laws import PAPER_REREAD

    out = {}
    for name, over in (('gamma1=1e-10', {}), ('gamma1=1e-7', {'gamma1': 1e-7}), ('off', {'adapt_mode': 2})):
        tr = simulate('backstepping_paper', dict(PAPER_REREAD, **over), experiments.plant('step_0.2'),
                      experiments.EXPERIMENTS['step_0.2'].reference_text, duration=duration)
        est = tr.estimates[0, -1]
        out[name] = {**metrics_of(tr), 'theta_hat_end': est[:3].tolist()}
    return out


def reread_steady_state(duration: float) -> dict:
    """Steady-state error of the re-read paper law at lambda = 5 and 3, split by cause."""
    from ehss_controller import experiments
    from ehss_controller.closed_loop import simulate
    from ehss_controller.laws import PAPER_REREAD

    out = {}
    for lam in (5.0, 3.0):
        row = {}
        for name, plant in (('d_and_stiffness', experiments.plant('step_0.2')),
                            ('d_alone', experiments.plant('step_0.2', contact=False, dkl=0.0)),
                            ('stiffness_alone', experiments.plant('step_0.2', disturbance='none')),
                            ('neither', experiments.plant('step_0.2', contact=False, dkl=0.0,
                                                          disturbance='none'))):
            tr = simulate('backstepping_paper', dict(PAPER_REREAD, **{'lambda': lam}), plant,
                          experiments.EXPERIMENTS['step_0.2'].reference_text, duration=duration)
            k = int(0.75 * tr.t.size)
            row[name] = {'e1_ss_m': float(tr.e1[0, k:].mean()), 'u_ss_A': float(tr.u[0, k:].mean()),
                         'h_ss': float(tr.estimates[0, k:, tr.estimate_names.index('h')].mean())}
        a4, a5 = 1.5 + lam, 1.0 + 1.0 / lam ** 3 + 0.5 / lam
        row['formula_d_alpha5_over_alpha4_m'] = 0.1 * a5 / a4
        # with d alone the valve must hold u_ss against leakage and the flow S d: the law's output is
        # u = c(h) h, so the surface keeps the offset h_ss = alpha4 e1 + alpha5 e2 (e2 = -d) + alpha6 e3
        row['surface_part_of_d_alone_m'] = row['d_alone']['h_ss'] / a4
        row['d_part_of_d_alone_m'] = row['d_alone']['e1_ss_m'] - row['surface_part_of_d_alone_m']
        out[f'lambda={lam:g}'] = row
    return out


def plot(conv_traces: dict, onoff_traces: dict) -> None:
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(2, 2, figsize=(11, 6.5))
    tr = conv_traces['contact_off']
    i_d, i_k = tr.estimate_names.index('d_hat'), tr.estimate_names.index('dkl_hat')
    ax[0, 0].plot(tr.t, tr.estimates[0, :, i_d], label='d_hat, contact load off')
    ax[0, 0].plot(conv_traces['paper_plant'].t, conv_traces['paper_plant'].estimates[0, :, i_d], '--',
                  label="d_hat, paper's plant")
    ax[0, 0].axhline(0.1, color='k', lw=0.8, label='true d = 0.1 m/s')
    ax[0, 0].set(ylabel='d_hat [m/s]', title='disturbance estimate (0.2 m step)')
    ax[0, 1].plot(tr.t, tr.estimates[0, :, i_k], label='dkl_hat, contact load off')
    ax[0, 1].plot(conv_traces['paper_plant'].t, conv_traces['paper_plant'].estimates[0, :, i_k], '--',
                  label="dkl_hat, paper's plant")
    ax[0, 1].axhline(2500.0, color='k', lw=0.8, label='true dkl = 2500 N/m')
    ax[0, 1].set(ylabel='dkl_hat [N/m]', title='stiffness-error estimate')
    for mode, style in (('on', '-'), ('gradient_only', '-.'), ('observer_only', '--'), ('off', ':')):
        t = onoff_traces[mode]
        ax[1, 0].plot(t.t, 1e3 * t.e1[0], style, label=f'adaptation {mode.replace("_", " ")}')
    ax[1, 0].set(ylabel='e1 [mm]', ylim=(-60, 60),
                 title='drifting plant: stiffness +5000 N/m at 10 s, 40 K ramp')
    t = onoff_traces['on']
    ax[1, 1].plot(t.t, t.estimates[0, :, i_k], label='dkl_hat (on)')
    ax[1, 1].set(ylabel='dkl_hat [N/m]', title='drifting plant: stiffness estimate')
    for a in ax.ravel():
        a.set_xlabel('t [s]')
        a.grid(alpha=0.3)
        a.legend(fontsize=8)
    fig.tight_layout()
    FIG.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(FIG, dpi=110)
    print(f'wrote {FIG}')


def main(argv: list[str] | None = None) -> int:
    from ehss_lab.bench import Run

    ap = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    ap.add_argument('--quick', action='store_true', help='shorter runs (10 s / 20 s)')
    ap.add_argument('--no-plot', action='store_true')
    ap.add_argument('--out', type=Path, default=OUT)
    a = ap.parse_args(argv)
    run_ = Run('adaptation', a.out)
    dur = 10.0 if a.quick else 20.0
    from ehss_controller import laws
    res: dict = {'study': 'adaptation', 'duration_s': dur, 'law': 'backstepping',
                 'gains': dict(zip(laws.gain_names('backstepping'), laws.gain_vector('backstepping').tolist(),
                                   strict=True)),
                 'modes': {name: g or {} for name, g in MODES}}
    res['convergence'], conv_tr = convergence(2 * dur)
    for k, v in res['convergence'].items():
        print(f"convergence {k}: d_hat {v['d_hat_end']:.5f} (true 0.1, 1 % after "
              f"{v['d_settle_1pct_s']:.2f} s), dkl_hat {v['dkl_hat_end']:.1f} (true {v['dkl_true']:.1f}, "
              f"1 % after {v['dkl_settle_1pct_s']:.2f} s), final e1 {1e3 * v['final_error_m']:.2g} mm")
    res['on_off'], onoff_tr = on_off(dur)
    for case, refs in res['on_off'].items():
        for ref, row in refs.items():
            print(f'{case:<12} {ref:<10} ' + ', '.join(
                f"{mode} J {row[mode]['objective']:.4g} e_ss {1e3 * row[mode]['steady_state_error']:.3g} mm"
                for mode, _ in MODES))
    res['paper_law'] = paper_law(dur)
    for k, v in res['paper_law'].items():
        print(f"paper law (re-read) {k}: J {v['objective']:.6g}, "
              f"ss error {1e3 * v['steady_state_error']:.3g} mm")
    res['reread_steady_state'] = reread_steady_state(dur)
    for k, v in res['reread_steady_state'].items():
        print(f"re-read {k}: " + ', '.join(f"{n} {1e3 * r['e1_ss_m']:.2f} mm" for n, r in v.items()
                                            if isinstance(r, dict))
              + f"; d alpha5/alpha4 = {1e3 * v['formula_d_alpha5_over_alpha4_m']:.2f} mm")
    if not a.no_plot:
        plot(conv_tr, onoff_tr)
    run_.write(res)
    return 0


if __name__ == '__main__':
    sys.exit(main())

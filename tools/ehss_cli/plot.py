"""`tools/ehss plot BAG [BAG ...]`: figures and a summary table from recorded runs.

One PNG with three rows in the style of the paper's figures 5-10 (position vs reference, control
current, tracking error; one line per bag, e.g. BSC, BSC+ABC, SMC overlaid), the full run on the left and
the transient (the first ~1.5 s after the reference moves, where the whole response happens) on the right,
and a summary table
(objective of eq. 5.1 and metrics, scored by ehss_controller.objective) printed and saved as NAME.md and
NAME.json beside the PNG.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path

HELP = 'plot position/reference, control current and tracking error of one or more bags (PNG + table)'

#: columns of the summary table: (metric key, header, format)
COLUMNS = [
    ('objective', 'objective (5.1)', '{:.4g}'),
    ('rms_error', 'rms e1 [m]', '{:.3e}'),
    ('max_error', 'max e1 [m]', '{:.3e}'),
    ('steady_state_error', 'steady e1 [m]', '{:.3e}'),
    ('max_abs_u', 'max u [A]', '{:.3e}'),
    ('saturation_fraction', 'saturated', '{:.1%}'),
    ('tv_u_per_s_ss', 'TV(u) ss [A/s]', '{:.3g}'),
    ('settling_time', 'settling [s]', '{:.2f}'),
]
COLORS = ['#1f77b4', '#d62728', '#2ca02c', '#ff7f0e', '#9467bd', '#8c564b']
#: the transient panel: this long after the reference's first change [s], longer (up to TRANSIENT_MAX_S)
#: when the runs settle later
TRANSIENT_S, TRANSIENT_MAX_S = 1.5, 4.0


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument('bags', nargs='+', type=Path, help='rosbag2 folders (or .mcap files)')
    parser.add_argument('--label', action='append', default=[],
                        help='legend label of each bag, in order (default: the controller name)')
    parser.add_argument('-o', '--output', type=Path, default=None,
                        help='PNG to write (default: BAG/plot.png of the first bag)')
    parser.add_argument('--title', default=None, help='figure title')
    parser.add_argument('--duration', type=float, default=None,
                        help='use only the first DURATION s of each run')


def _fmt(fmt: str, v: float) -> str:
    return 'n/a' if v is None or (isinstance(v, float) and math.isnan(v)) else fmt.format(v)


def summary_table(rows: list[dict]) -> str:
    """Markdown table of labelled score dicts."""
    head = '| run | ' + ' | '.join(h for _, h, _ in COLUMNS) + ' |'
    sep = '|---|' + '---:|' * len(COLUMNS)
    lines = [head, sep]
    for r in rows:
        cells = ' | '.join(_fmt(f, r['score'].get(k)) for k, _, f in COLUMNS)
        lines.append(f"| {r['label']} | {cells} |")
    return '\n'.join(lines)


def transient_window(traces: list, settling: list[float | None] | None = None) -> tuple[float, float]:
    """[t0, t1] of the transient panel [s]: from just before the reference's first change, TRANSIENT_S
    long, or up to 1.25 x the median settling time of the runs (at most TRANSIENT_MAX_S) if they settle
    later; never beyond the run."""
    import numpy as np

    longest = max(traces, key=lambda tr: tr.t.size)
    t, r = longest.t, longest.r
    moved = np.nonzero(np.abs(r - r[0]) > 1e-12)[0] if r.size else np.empty(0, dtype=int)
    tc = float(t[max(0, int(moved[0]) - 1)]) if moved.size else float(t[0])
    span = TRANSIENT_S
    finite = [float(v) for v in (settling or []) if v is not None and math.isfinite(v)]
    if finite and float(np.median(finite)) - tc > 0.8 * TRANSIENT_S:
        span = min(TRANSIENT_MAX_S, 1.25 * (float(np.median(finite)) - tc))
    t0 = max(float(t[0]), tc - 0.03 * span)
    return t0, min(float(t[-1]), t0 + span)


def plot_runs(traces: list, output: Path, title: str | None = None,
              settling: list[float | None] | None = None) -> Path:
    """Write the figure of the given ehss_record.traces.BagTraces: three rows (position vs reference,
    control current, tracking error), the full run on the left and the transient (``transient_window``,
    from the runs' ``settling`` times [s] if given) on the right; return the PNG path."""
    import matplotlib

    matplotlib.use('Agg')
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(3, 2, figsize=(13.0, 9.5), sharex='col', constrained_layout=True,
                             gridspec_kw={'width_ratios': [1.7, 1.0]})
    import numpy as np

    t0, t1 = transient_window(traces, settling)
    longest = max(traces, key=lambda tr: tr.t.size)
    # a chattering / bang-bang trace would hide the others: the rougher the control, the lower it is drawn
    roughness = [float(np.nansum(np.abs(np.diff(tr.u)))) for tr in traces]
    depth = {i: 2 + rank for rank, i in enumerate(sorted(range(len(traces)), key=lambda j: -roughness[j]))}
    for col in (0, 1):
        ax_x, ax_u, ax_e = axes[:, col]

        def window(tr, col=col):
            return slice(None) if col == 0 else (tr.t >= t0 - 1e-9) & (tr.t <= t1 + 1e-9)
        w = window(longest)
        ax_x.plot(longest.t[w], longest.r[w], 'k--', lw=1.2, label='reference r', zorder=20)
        for i, tr in enumerate(traces):
            c, z = COLORS[i % len(COLORS)], depth[i]
            w = window(tr)
            n = min(tr.r.size, longest.r.size)
            if tr is not longest and not np.allclose(tr.r[:n], longest.r[:n], equal_nan=True):
                ax_x.plot(tr.t[w], tr.r[w], '--', color=c, lw=1.0, label=f'reference ({tr.label})', zorder=z)
            ax_x.plot(tr.t[w], tr.true_position[w], color=c, lw=1.4, label=tr.label, zorder=z)
            ax_u.plot(tr.t[w], tr.u[w], color=c, lw=1.0, label=tr.label, zorder=z)
            ax_e.plot(tr.t[w], tr.e1[w], color=c, lw=1.2, label=tr.label, zorder=z)
        for ax in (ax_x, ax_u, ax_e):
            ax.grid(True, alpha=0.3)
        ax_e.set_xlabel('time [s]')
        if col == 1:
            ax_x.set_xlim(t0, t1)
            ax_x.set_title(f'Transient: {t0:.2f} .. {t1:.2f} s')
            ax_u.set_title('Control input (transient)')
            ax_e.set_title('Tracking error (transient)')
    ax_x, ax_u, ax_e = axes[:, 0]
    ax_x.set_ylabel('position x3 [m]')
    ax_x.set_title(title or 'Output performance')
    ax_u.set_ylabel('control input u [A]')
    ax_u.set_title('Control input')
    ax_e.set_ylabel('tracking error e1 = x3 - r [m]')
    ax_e.set_title('Tracking error')
    for ax in axes[:, 0]:
        ax.legend(loc='best', fontsize=8).set_zorder(30)
    output.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(output, dpi=110)
    plt.close(fig)
    return output


def plot_convergence(series: list[tuple[str, int, list[int], list[float]]], output: Path,
                     title: str | None = None) -> Path:
    """ABC convergence: best objective so far against evaluations, one line per (variant, seed, evaluations,
    best objectives) of ``series``; left the level, right the distance to the best of all runs (log)."""
    import matplotlib

    matplotlib.use('Agg')
    import matplotlib.pyplot as plt
    import numpy as np

    fig, (ax_l, ax_r) = plt.subplots(1, 2, figsize=(13.0, 5.0), constrained_layout=True)
    best = min(min(f) for _, _, _, f in series)
    floor = max(abs(best) * 1e-7, 1e-300)
    variants = sorted({v for v, *_ in series}, key=lambda v: (v != 'canonical', v))
    maps = {'canonical': plt.cm.Blues, 'paper_phi': plt.cm.Oranges}
    styles = {'canonical': '-', 'paper_phi': '--'}
    names = {'canonical': 'phi in [-1, 1]', 'paper_phi': 'phi in [0, 1] (paper)'}
    for v in variants:
        mine = [s for s in series if s[0] == v]
        cmap = maps.get(v, plt.cm.Greys)
        for j, (_, seed, ev, f) in enumerate(mine):
            c = cmap(0.45 + 0.5 * j / max(1, len(mine) - 1))
            label = f'{names.get(v, v)}, seed {seed}'
            ax_l.plot(ev, f, styles.get(v, '-'), color=c, lw=1.3, label=label, drawstyle='steps-post')
            ax_r.plot(ev, np.maximum(np.asarray(f) - best, floor), styles.get(v, '-'), color=c, lw=1.3,
                      label=label, drawstyle='steps-post')
    lo, hi = best, max(f[min(len(f) - 1, 1)] for *_, f in series)
    ax_l.set_ylim(lo - 0.05 * (hi - lo + 1e-12), hi + 0.05 * (hi - lo + 1e-12))
    ax_l.set_title(title or 'ABC convergence')
    ax_l.set_ylabel('best objective (5.1) so far')
    ax_r.set_yscale('log')
    ax_r.set_title(f'distance to the best of all runs ({best:.6g}); floor {floor:.1e}')
    ax_r.set_ylabel('best so far - best of all runs')
    for ax in (ax_l, ax_r):
        ax.set_xlabel('episodes evaluated')
        ax.grid(True, alpha=0.3, which='both')
    ax_l.legend(fontsize=7, ncol=2, loc='upper right')
    output.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(output, dpi=110)
    plt.close(fig)
    return output


def make_report(bags: list[Path], labels: list[str], output: Path | None, title: str | None = None,
                duration: float | None = None) -> tuple[Path, list[dict]]:
    """Load, score and plot bags (the first ``duration`` s of each, if given); write PNG + .md + .json;
    return the PNG path and the rows."""
    from ehss_record.traces import load_traces, score

    traces = [load_traces(b, labels[i] if i < len(labels) else None, duration) for i, b in enumerate(bags)]
    rows = [{'label': tr.label, 'bag': str(b), 'controller': tr.controller, 'score': score(tr),
             'info': tr.info, 'bag_warning': tr.bag_report.warning() if tr.bag_report else ''}
            for tr, b in zip(traces, bags, strict=True)]
    if output is None:
        output = (bags[0] if bags[0].is_dir() else bags[0].parent) / 'plot.png'
    png = plot_runs(traces, output, title, [r['score'].get('settling_time') for r in rows])
    md = summary_table(rows)
    png.with_suffix('.md').write_text(md + '\n')

    def clean(v):
        return None if isinstance(v, float) and not math.isfinite(v) else v

    png.with_suffix('.json').write_text(json.dumps(
        [{**r, 'bag': _beside(Path(r['bag']), png.parent),
          'score': {k: clean(v) for k, v in r['score'].items()}} for r in rows], indent=1) + '\n')
    return png, rows


def _beside(bag: Path, folder: Path) -> str:
    """``bag`` relative to ``folder`` when it lies inside it (a results folder moves or is cloned
    elsewhere with its bags), else as given."""
    try:
        return str(bag.resolve().relative_to(folder.resolve()))
    except ValueError:
        return str(bag)


def run(args: argparse.Namespace) -> int:
    from ehss_record.bag import BagError

    try:
        png, rows = make_report(args.bags, args.label, args.output, args.title, args.duration)
    except (BagError, OSError, ValueError) as exc:
        print(f'tools/ehss plot: {exc}', file=sys.stderr)
        return 1
    print(summary_table(rows))
    print(f'\nfigure: {png}\ntable:  {png.with_suffix(".md")} and {png.with_suffix(".json")}')
    warnings = [r['bag_warning'] for r in rows if r['bag_warning']]
    for w in warnings:
        print(f'WARNING: scored only what could be read: {w}', file=sys.stderr)
    return 3 if warnings else 0  # 3: finished on a damaged or cut bag (docs/recording.md)

"""`tools/ehss plot BAG [BAG ...]`: figures and a summary table from recorded runs.

One PNG with three panels in the style of the paper's figures 5-10 (position vs reference, control
current, tracking error; one line per bag, e.g. BSC, BSC+ABC, SMC overlaid), and a summary table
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


def plot_runs(traces: list, output: Path, title: str | None = None) -> Path:
    """Write the three-panel figure of the given ehss_record.traces.BagTraces; return the PNG path."""
    import matplotlib

    matplotlib.use('Agg')
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(3, 1, figsize=(8.0, 9.0), sharex=True, constrained_layout=True)
    ax_x, ax_u, ax_e = axes
    import numpy as np

    longest = max(traces, key=lambda tr: tr.t.size)
    ax_x.plot(longest.t, longest.r, 'k--', lw=1.2, label='reference r', zorder=20)
    # a chattering / bang-bang trace would hide the others: the rougher the control, the lower it is drawn
    roughness = [float(np.nansum(np.abs(np.diff(tr.u)))) for tr in traces]
    depth = {i: 2 + rank for rank, i in enumerate(sorted(range(len(traces)), key=lambda j: -roughness[j]))}
    for i, tr in enumerate(traces):
        c, z = COLORS[i % len(COLORS)], depth[i]
        n = min(tr.r.size, longest.r.size)
        if tr is not longest and not np.allclose(tr.r[:n], longest.r[:n], equal_nan=True):
            ax_x.plot(tr.t, tr.r, '--', color=c, lw=1.0, label=f'reference ({tr.label})', zorder=z)
        ax_x.plot(tr.t, tr.true_position, color=c, lw=1.4, label=tr.label, zorder=z)
        ax_u.plot(tr.t, tr.u, color=c, lw=1.0, label=tr.label, zorder=z)
        ax_e.plot(tr.t, tr.e1, color=c, lw=1.2, label=tr.label, zorder=z)
    ax_x.set_ylabel('position x3 [m]')
    ax_x.set_title(title or 'Output performance')
    ax_u.set_ylabel('control input u [A]')
    ax_u.set_title('Control input')
    ax_e.set_ylabel('tracking error e1 = x3 - r [m]')
    ax_e.set_title('Tracking error')
    ax_e.set_xlabel('time [s]')
    for ax in axes:
        ax.grid(True, alpha=0.3)
        ax.legend(loc='best', fontsize=8).set_zorder(30)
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
    png = plot_runs(traces, output, title)
    md = summary_table(rows)
    png.with_suffix('.md').write_text(md + '\n')

    def clean(v):
        return None if isinstance(v, float) and not math.isfinite(v) else v

    png.with_suffix('.json').write_text(json.dumps(
        [{**r, 'score': {k: clean(v) for k, v in r['score'].items()}} for r in rows], indent=1) + '\n')
    return png, rows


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

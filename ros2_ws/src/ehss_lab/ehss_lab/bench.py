"""Helpers the benchmarks share: figure rows (value, baseline, ratio, repeats, medians, target), the
printed table, and the result file with the machine and its load.

A figure row is a dict::

    {'figure': name, 'value': v, 'unit': unit, 'baseline': baseline name, 'baseline_value': b,
     'ratio': v / b, 'target': 'ratio <= 1.1' | 'value >= 20000' | None, 'pass': bool | None,
     'better': 'lower' | 'higher' | 'closer', 'repeats': n[, 'samples': [...], 'baseline_samples': [...]]}

``value`` and ``baseline_value`` are medians when samples are given. Nothing here asserts: a benchmark
reports, the targets are read by people.
"""

from __future__ import annotations

import json
import math
import os
import statistics
import time
from collections.abc import Iterable, Sequence
from pathlib import Path

from ehss_lab.runtime import machine, repo_root


def _finite(v) -> bool:
    return isinstance(v, int | float) and not isinstance(v, bool) and math.isfinite(v)


def median(values: Iterable) -> float:
    """Median of the finite numbers in ``values`` (NaN when there are none)."""
    vals = [float(v) for v in values if _finite(v)]
    return float(statistics.median(vals)) if vals else math.nan


def median_of(rows: Iterable[dict], key: str) -> float:
    """Median of ``row[key]`` over rows that have a finite number there."""
    return median(r.get(key) for r in rows)


def ratio(value, baseline) -> float:
    """value / baseline, NaN when either is missing or the baseline is 0 or not finite."""
    if not (_finite(value) and _finite(baseline)) or baseline == 0:
        return math.nan
    return float(value) / float(baseline)


def check_target(target: str | None, value: float, rat: float) -> bool | None:
    """Whether a target such as ``'ratio <= 1.1'`` or ``'value >= 20000'`` holds (None without target)."""
    if target is None:
        return None
    lhs, op, rhs = target.split()
    if lhs not in ('ratio', 'value') or op not in ('<=', '>='):
        raise ValueError(f'target {target!r}: expected "ratio|value <=|>= NUMBER"')
    x = rat if lhs == 'ratio' else value
    if not _finite(x):
        return False
    return bool(x <= float(rhs)) if op == '<=' else bool(x >= float(rhs))


def figure(name: str, value, unit: str, baseline_name: str, baseline, *, repeats: int,
           target: str | None = None, better: str = 'lower', samples: Sequence[float] | None = None,
           baseline_samples: Sequence[float] | None = None) -> dict:
    """One figure row. With ``samples`` (and ``baseline_samples``) the value (baseline) is their median;
    missing samples (None: a figure one configuration does not have, e.g. a process it does not run) are
    left out, and no sample at all gives None."""
    if samples is not None:
        samples = [s for s in samples if s is not None]
        value = median(samples) if samples else None
    if baseline_samples is not None:
        baseline_samples = [s for s in baseline_samples if s is not None]
        baseline = median(baseline_samples) if baseline_samples else None
    rat = ratio(value, baseline)
    row = {'figure': name, 'value': value, 'unit': unit, 'baseline': baseline_name,
           'baseline_value': baseline, 'ratio': rat, 'target': target,
           'pass': check_target(target, value, rat), 'better': better, 'repeats': repeats}
    if samples is not None:
        row['samples'] = [float(s) for s in samples]
    if baseline_samples is not None:
        row['baseline_samples'] = [float(s) for s in baseline_samples]
    return row


def _num(v, width: int) -> str:
    return f'{v:>{width}.4g}' if _finite(v) else f'{"n/a":>{width}}'


def figure_table(figures: Iterable[dict], width: int = 78) -> str:
    """The printed table: figure, value, baseline, ratio, target and PASS/FAIL; unit and baseline below."""
    lines = [f'{"figure":<{width}} {"value":>11} {"baseline":>11} {"ratio":>8}  target']
    for f in figures:
        tgt = '' if f.get('target') is None else f"{f['target']} {'PASS' if f['pass'] else 'FAIL'}"
        lines.append(f"{f['figure'][:width]:<{width}} {_num(f['value'], 11)} {_num(f['baseline_value'], 11)} "
                     f"{_num(f['ratio'], 8)}  {tgt}")
        lines.append(f"{'   ' + f['unit'] + '; baseline: ' + f['baseline']:<{width}}")
    return '\n'.join(lines)


def results_dir(room: str = 'benchmarks') -> Path:
    """The result folder of a room of the checkout: ``benchmarks/results`` or ``studies/results``."""
    if room not in ('benchmarks', 'studies'):
        raise ValueError(f'room {room!r}: benchmarks or studies')
    return repo_root() / room / 'results'


def utc_now() -> str:
    return time.strftime('%Y-%m-%dT%H:%M:%SZ', time.gmtime())


class Run:
    """Context of one benchmark run: start time, load average at the start, and the result file.

    ``write(payload)`` adds ``name``, ``date`` (UTC, at the start), ``machine`` (with the load average at
    the start and now) and ``elapsed_s`` to the payload unless it has them, writes it as JSON and prints
    where it went."""

    def __init__(self, name: str, out: Path | str | None = None, room: str = 'benchmarks') -> None:
        self.name = name
        self.out = Path(out) if out is not None else results_dir(room) / f'{name}.json'
        self.date = utc_now()
        self.loadavg_at_start = os.getloadavg()
        self._t0 = time.monotonic()

    @property
    def elapsed(self) -> float:
        return time.monotonic() - self._t0

    def machine(self) -> dict:
        return machine(self.loadavg_at_start)

    def write(self, payload: dict) -> Path:
        data = {'name': self.name, 'date': self.date, 'machine': self.machine(), **payload}
        data.setdefault('elapsed_s', self.elapsed)
        return write_json(self.out, data)


def write_json(path: Path | str, data: dict) -> Path:
    """Write ``data`` as indented JSON (numpy scalars as floats), print and return the path."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(data, indent=1, default=float) + '\n')
    print(f'wrote {path}')
    return path


def paper_optimum() -> tuple[str, dict]:
    """The paper's law and Table 2's optimum (lambda 13.5585, gamma1 1e-10, the other gains as the Table 2
    ABC run fixes them: ``ehss_controller.experiments.TABLE2``): bang-bang at the 10 mA controller limit.
    Shared by ``bench plant`` and the plant envelope study."""
    from ehss_controller.experiments import TABLE2
    return TABLE2.law, dict(TABLE2.base_gains, **{'lambda': 13.5585, 'gamma1': 1e-10})

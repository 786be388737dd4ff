"""ehss_lab.bench: figure rows, targets, the printed table and the result file."""

from __future__ import annotations

import json
import math
from pathlib import Path

import pytest

from ehss_lab import bench


def test_median_ratio_and_targets() -> None:
    assert bench.median([3.0, 1.0, float('nan'), None, 'x', 2.0]) == 2.0
    assert math.isnan(bench.median([None, float('nan')]))
    assert bench.median_of([{'a': 1}, {'a': 5}, {'b': 2}, {'a': None}], 'a') == 3.0
    assert bench.ratio(3.0, 2.0) == 1.5
    for bad in ((1.0, 0.0), (1.0, None), (float('nan'), 1.0), (1.0, float('inf'))):
        assert math.isnan(bench.ratio(*bad))
    assert bench.check_target('ratio <= 1.1', 99.0, 1.05) is True
    assert bench.check_target('ratio <= 1.1', 1.0, 1.2) is False
    assert bench.check_target('value >= 20000', 25000.0, 0.1) is True
    assert bench.check_target('value >= 20000', float('nan'), 1.0) is False  # a missing figure fails
    assert bench.check_target(None, 1.0, 1.0) is None
    with pytest.raises(ValueError, match='expected'):
        bench.check_target('speed == 3', 1.0, 1.0)


def test_figure_row_from_samples_and_the_table() -> None:
    f = bench.figure('p99 period error', None, 'us', 'bare loop', None, repeats=3, target='ratio <= 1.1',
                     samples=[10.0, 30.0, 20.0], baseline_samples=[10.0, 10.0, 40.0])
    assert f['value'] == 20.0 and f['baseline_value'] == 10.0 and f['ratio'] == 2.0
    assert f['pass'] is False and f['repeats'] == 3 and f['samples'] == [10.0, 30.0, 20.0]
    g = bench.figure('rate', 950.0, 'Hz', 'nominal', 1000.0, repeats=1, better='closer')
    assert g['pass'] is None and g['ratio'] == 0.95 and 'samples' not in g
    assert set(g) == {'figure', 'value', 'unit', 'baseline', 'baseline_value', 'ratio', 'target', 'pass',
                      'better', 'repeats'}
    text = bench.figure_table([f, g, bench.figure('missing', float('nan'), 's', 'x', 1.0, repeats=1)])
    lines = text.splitlines()
    assert lines[0].split() == ['figure', 'value', 'baseline', 'ratio', 'target']
    assert 'ratio <= 1.1 FAIL' in lines[1] and '20' in lines[1] and 'us; baseline: bare loop' in lines[2]
    assert lines[3].rstrip().endswith('0.95') and 'n/a' in lines[5]


def test_run_writes_the_payload_with_machine_load_and_date(tmp_path: Path) -> None:
    run = bench.Run('unit', tmp_path / 'sub' / 'unit.json')
    import numpy as np
    path = run.write({'figures': [bench.figure('x', np.float64(2.0), 's', 'y', 4.0, repeats=2)],
                      'extra': np.float64(1.5)})
    data = json.loads(path.read_text())
    assert data['name'] == 'unit' and data['date'].endswith('Z') and data['extra'] == 1.5
    assert len(data['machine']['loadavg_at_start']) == 3 and len(data['machine']['loadavg_at_end']) == 3
    assert data['figures'][0]['ratio'] == 0.5 and data['elapsed_s'] >= 0
    assert bench.results_dir().name == 'results' and bench.results_dir().parent.name == 'benchmarks'
    assert bench.results_dir('studies').parent.name == 'studies'

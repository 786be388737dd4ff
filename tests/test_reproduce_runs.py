"""`tools/ehss reproduce` (its CLI, `tools/ehss_cli/main.py reproduce`) as processes, on the smoke budget
(``--quick --duration 0.5``): an uninterrupted run, a run SIGKILLed midway through its ABC runs (three runs
finished, the next one some phases into its journal) and resumed with ``--resume``, a run interrupted
(Ctrl-C: SIGINT, so its plant and controller nodes are stopped) during its HIL episodes and resumed, and a
run spread over a real Dask cluster (a scheduler and two workers as processes on 127.0.0.1) give the same
results.json bit for bit (all but the volatile keys: date, wall times, machine, how it ran); a resumed run
computes none of the episodes scored before the kill; the report's derived numbers recompute from
results.json (``--check``); the progress line is printed; the figures have their transient columns.

The Dask run, the SIGKILLed run and their reference skip the HIL stage (``--skip-hil``: the HIL episodes
share one rig and never go to Dask; stopping and resuming the HIL stage is the interrupted run's test).
"""

from __future__ import annotations

import json
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from daskutil import Cluster
from ehss_lab import reproduce
from rosutil import ROOT, ManagedProcess, ros_env

#: the smoke budget (reproduce.QUICK: 2 seeds x 2 phi rules + 7 tunes of colony 10, 2-3 cycles) with 0.5 s
#: episodes instead of 4 s (the 4 x 24 HIL episodes of this module then fit the 5-min test timeout on a
#: loaded 2-vCPU VM)
BUDGET = ['--quick', '--duration', '0.5']
ABC_RUNS = 2 * 2 + 3 + 4
CLI = ROOT / 'tools' / 'ehss_cli' / 'main.py'


def _argv(out: Path, *extra: str) -> list[str]:
    return [sys.executable, str(CLI), 'reproduce', '--out', str(out), *BUDGET, *extra]


def _reproduce(out: Path, *extra: str, timeout: float = 900) -> str:
    p = subprocess.run(_argv(out, *extra), env=ros_env({'PYTHONUNBUFFERED': '1'}), capture_output=True,
                       text=True, timeout=timeout)
    assert p.returncode == 0, p.stdout[-3000:] + p.stderr[-3000:]
    return p.stdout


def _numbers(out: Path) -> str:
    """results.json without its volatile keys, as JSON text (floats written exactly: repr); the report
    folder's own path (in the bag paths) written as OUT."""
    text = json.dumps(reproduce.numbers(json.loads((out / 'results.json').read_text())), sort_keys=True)
    return text.replace(str(out), 'OUT')


def _stored(out: Path, stage: str) -> list[dict]:
    return [json.loads(p.read_text()) for p in sorted((out / 'runs' / stage).glob('*.json'))]


def _journalled(out: Path) -> int:
    """Episodes in the ABC journals under OUT/runs (whole lines only: a kill may tear the last one)."""
    n = 0
    for p in (out / 'runs').glob('*/*.journal'):
        for line in p.read_text().splitlines()[1:]:
            try:
                n += len(json.loads(line)['f'])
            except ValueError:
                break
    return n


@pytest.fixture(scope='module')
def uninterrupted(tmp_path_factory) -> Path:
    """The whole pipeline (with the HIL episodes) in one go."""
    out = tmp_path_factory.mktemp('uninterrupted')
    log = _reproduce(out)
    assert 'reproduce | stage 4/4: report | runs 59/59 | 100 % of the work' in log, log[-2000:]
    return out


@pytest.fixture(scope='module')
def model_only(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp('model_only')
    log = _reproduce(out, '--skip-hil')
    assert 'reproduce | stage 4/4: report | runs 35/35 | 100 % of the work' in log, log[-2000:]
    return out


def test_uninterrupted_run_is_complete_and_recomputable(uninterrupted: Path) -> None:
    data = json.loads((uninterrupted / 'results.json').read_text())
    assert data['run'] == {'resumed_runs': 0, 'computed_runs': ABC_RUNS + 48, 'replayed_phases': 0,
                           'replayed_episodes': 0, 'dask': None, 'dask_workers': 0}
    assert all((uninterrupted / f'fig_{k}.png').stat().st_size > 10_000 for k in reproduce.REFERENCES)
    for variant in ('canonical', 'paper_phi'):
        for r in data['table2'][variant]:
            h = r['history']
            assert h['cycle'] == [1, 2, 3] and h['best_f'][-1] == r['objective']
            assert all(a >= b for a, b in zip(h['best_f'], h['best_f'][1:], strict=False))  # best so far
    assert data['figures']['convergence'] == 'fig_abc_convergence.png'
    assert (uninterrupted / 'fig_abc_convergence.png').stat().st_size > 10_000
    assert 'fig_abc_convergence.png' in (uninterrupted / 'README.md').read_text()
    assert data['options'] == ' ' + ' '.join(BUDGET)
    # the report's numbers recompute from results.json
    p = subprocess.run(_argv(uninterrupted, '--check'), env=ros_env(), capture_output=True, text=True,
                       timeout=300)
    assert p.returncode == 0 and 'consistent; made by the present code' in p.stdout, p.stdout + p.stderr
    # ... and a changed number is caught
    bad = json.loads((uninterrupted / 'results.json').read_text())
    bad['table2']['canonical'][0]['objective'] *= 1.0 + 1e-15
    (uninterrupted / 'bad').mkdir()
    (uninterrupted / 'bad' / 'results.json').write_text(json.dumps(bad))
    (uninterrupted / 'bad' / 'README.md').write_text((uninterrupted / 'README.md').read_text())
    problems = reproduce.check(uninterrupted / 'bad')
    assert any('best point is not its history' in p for p in problems), problems


@pytest.mark.timeout(600)  # three pipeline runs: killed, resumed, resumed again
def test_killed_midway_then_resumed_gives_the_same_numbers(model_only: Path, tmp_path: Path) -> None:
    out = tmp_path / 'killed'
    proc = ManagedProcess(_argv(out, '--skip-hil'), ros_env({'PYTHONUNBUFFERED': '1'}),
                          tmp_path / 'killed.log', 900)
    try:
        end = time.monotonic() + 600
        # midway through the ABC runs: 3 runs finished and the next one 2 phases or more into its journal
        while time.monotonic() < end and proc.alive() and (len(_stored(out, 'table2')) < 3
                                                           or _journalled(out) < 2 * 5):
            time.sleep(0.01)
        proc.send_signal(signal.SIGKILL)  # no nodes yet; no cleanup at all
        assert proc.wait(30) == -signal.SIGKILL, proc.tail()
    finally:
        proc.stop()
    done = len(_stored(out, 'table2')) + len(_stored(out, 'tune'))
    journalled = _journalled(out)
    assert 3 <= done < ABC_RUNS and journalled >= 10 and not (out / 'results.json').exists()
    log = _reproduce(out, '--skip-hil', '--resume')
    data = json.loads((out / 'results.json').read_text())
    assert data['run']['resumed_runs'] == done and data['run']['computed_runs'] == ABC_RUNS + 24 - done
    # the run in progress went on from its journal: none of its scored episodes was computed again
    assert data['run']['replayed_episodes'] == journalled, (data['run'], journalled)
    assert f'({done} resumed)' in log and f'{journalled} episodes replayed from journals' in log
    assert not list((out / 'runs').glob('*/*.journal'))  # every journal became a result
    assert _numbers(out) == _numbers(model_only)
    # a second --resume computes nothing and still gives the same numbers
    _reproduce(out, '--skip-hil', '--resume')
    again = json.loads((out / 'results.json').read_text())
    assert again['run']['computed_runs'] == 0 and _numbers(out) == _numbers(model_only)


def test_interrupted_during_hil_then_resumed_gives_the_same_numbers(uninterrupted: Path, tmp_path: Path
                                                                    ) -> None:
    out = tmp_path / 'interrupted'
    proc = ManagedProcess(_argv(out), ros_env({'PYTHONUNBUFFERED': '1'}), tmp_path / 'interrupted.log', 900)
    try:
        end = time.monotonic() + 600
        while time.monotonic() < end and proc.alive() and len(_stored(out, 'hil')) < 5:
            time.sleep(0.05)
        proc.send_signal(signal.SIGINT)  # Ctrl-C during the HIL episodes
        assert proc.wait(60) == 130, proc.tail()
    finally:
        proc.stop()
    hil = len(_stored(out, 'hil'))
    assert 5 <= hil < 24 and not (out / 'results.json').exists(), proc.tail()
    resume = f'continue with `tools/ehss reproduce --quick --duration 0.5 --out {out} --resume`'
    assert resume in proc.tail(), proc.tail()
    log = _reproduce(out, '--resume')
    data = json.loads((out / 'results.json').read_text())
    assert data['run']['resumed_runs'] == ABC_RUNS + 24 + hil, log
    assert data['run']['computed_runs'] == 24 - hil, log
    assert _numbers(out) == _numbers(uninterrupted)


def test_dask_cluster_gives_the_local_numbers(model_only: Path, tmp_path: Path) -> None:
    cluster = Cluster(tmp_path)
    try:
        cluster.add_worker()
        cluster.add_worker()
        cluster.wait_for_workers(2)
        out = tmp_path / 'dask'
        _reproduce(out, '--skip-hil', '--dask', cluster.address)
    finally:
        cluster.stop()
    data = json.loads((out / 'results.json').read_text())
    assert data['run']['dask'] == cluster.address and data['run']['dask_workers'] == 2
    where = {r['where'] for stage in ('table2', 'tune', 'model') for r in _stored(out, stage)}
    assert where == {'w0', 'w1'}  # both workers computed runs, none ran in-process
    assert _numbers(out) == _numbers(model_only)


def test_unreachable_scheduler_is_a_clear_error(tmp_path: Path) -> None:
    p = subprocess.run(_argv(tmp_path, '--skip-hil', '--dask', 'tcp://127.0.0.1:9'), env=ros_env(),
                       capture_output=True, text=True, timeout=300)
    assert p.returncode == 2 and 'cannot reach the Dask scheduler at tcp://127.0.0.1:9' in p.stderr, p.stderr


def _png_size(path: Path) -> tuple[int, int]:
    """(width, height) [px] from the PNG's IHDR chunk."""
    import struct

    raw = path.read_bytes()
    assert raw[:8] == b'\x89PNG\r\n\x1a\n', path
    return struct.unpack('>II', raw[16:24])


def test_figures_show_the_transient_beside_the_full_run(uninterrupted: Path, tmp_path: Path) -> None:
    """Every reference's figure (and `tools/ehss plot` of its bags) has the transient columns beside the
    full run: a 13 x 9.5 in figure (two columns), whose window starts where the reference first moves and
    covers the runs' median settling time."""
    import numpy as np

    sys.path.insert(0, str(ROOT / 'tools'))
    from ehss_cli import plot
    from ehss_record.traces import load_traces, score

    data = json.loads((uninterrupted / 'results.json').read_text())
    for key in reproduce.REFERENCES:
        assert _png_size(uninterrupted / data['hil'][key]['figure']) == (1430, 1045)
    runs = data['hil']['step_0.3']
    bags = [Path(r['bag']) if Path(r['bag']).is_absolute() else ROOT / r['bag']
            for lab, r in runs.items() if lab != 'figure']
    traces = [load_traces(b) for b in bags]
    settling = [score(tr).get('settling_time') for tr in traces]
    t0, t1 = plot.transient_window(traces, settling)
    tr = traces[0]
    changes = np.nonzero(np.abs(tr.r - tr.r[0]) > 1e-12)[0]
    moved = float(tr.t[changes[0]]) if changes.size else float(tr.t[0])  # a step at t = 0: r[0] is its value
    finite = [s for s in settling if s is not None and np.isfinite(s)]
    assert t0 <= moved < t1 and t1 - t0 >= min(plot.TRANSIENT_S, float(tr.t[-1]) - t0) - 1e-9
    if finite and np.median(finite) <= plot.TRANSIENT_MAX_S:
        assert t1 >= min(float(np.median(finite)), float(tr.t[-1])) - 1e-9, (t0, t1, settling)
    png = tmp_path / 'cmp.png'
    p = subprocess.run([sys.executable, str(CLI), 'plot', *map(str, bags[:3]), '-o', str(png)],
                       env=ros_env(), capture_output=True, text=True, timeout=300)
    assert p.returncode == 0, p.stdout + p.stderr
    assert _png_size(png) == (1430, 1045)

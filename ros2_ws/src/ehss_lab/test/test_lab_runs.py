"""ehss_lab.runs and the pure parts of the reproduction's run bookkeeping: run keys, the result store
(atomic files, resume only on the same key), the progress line (in place on a terminal, a line every
few seconds otherwise, ETA from the computed work), the budget options and the convergence measure."""

from __future__ import annotations

import argparse
import io
import json
from pathlib import Path

from ehss_lab import reproduce
from ehss_lab.runs import WORK_WEIGHT, Progress, Run, Store


class Clock:
    """A settable clock (seconds) for the progress line."""

    def __init__(self) -> None:
        self.now = 0.0

    def __call__(self) -> float:
        return self.now


class Terminal(io.StringIO):
    def isatty(self) -> bool:
        return True


def _runs() -> list[Run]:
    return [Run('table2', 'a', 'abc', {'seed': 1}, work=10.0),
            Run('table2', 'b', 'abc', {'seed': 2}, work=10.0),
            Run('hil', 'c', 'hil', {'x': 1}, work=1.0)]


def test_run_key_depends_on_kind_inputs_and_code() -> None:
    a = Run('table2', 'a', 'abc', {'seed': 1, 'colony': 4})
    assert a.key('c1') == Run('other', 'name', 'abc', {'colony': 4, 'seed': 1}).key('c1')  # order-free
    assert a.key('c1') != a.key('c2')
    assert a.key('c1') != Run('table2', 'a', 'abc', {'seed': 2, 'colony': 4}).key('c1')
    assert a.key('c1') != Run('table2', 'a', 'model', {'seed': 1, 'colony': 4}).key('c1')


def test_store_resumes_only_matching_whole_files(tmp_path: Path) -> None:
    run = Run('table2', 'canonical_s1', 'abc', {'seed': 1})
    result = {'objective': 0.1 + 0.2, 'x': [1e-10 / 3], 'nan': float('nan')}
    Store(tmp_path, 'code', resume=False).put(run, result)
    assert [p.name for p in (tmp_path / 'table2').iterdir()] == ['canonical_s1.json']  # no temporary left
    got = Store(tmp_path, 'code', resume=True).get(run)
    assert got['objective'] == 0.1 + 0.2 and got['x'] == [1e-10 / 3] and got['nan'] != got['nan']
    assert Store(tmp_path, 'code', resume=False).get(run) is None      # no --resume: computed again
    assert Store(tmp_path, 'other code', resume=True).get(run) is None  # other code: computed again
    assert Store(tmp_path, 'code', resume=True).get(Run('table2', 'canonical_s1', 'abc', {'seed': 2})) is None
    (tmp_path / 'table2' / 'canonical_s1.json').write_text('{"key": ')  # a torn file is not a result
    assert Store(tmp_path, 'code', resume=True).get(run) is None


def test_progress_line_counts_runs_work_and_eta() -> None:
    clock, out = Clock(), io.StringIO()
    runs = _runs()
    p = Progress(runs, stream=out, interval=5.0, clock=clock)
    p.stage('stage 1/4: Table 2')
    assert out.getvalue().count('\n') == 1 and 'runs 0/3' in out.getvalue() and 'ETA ?' in out.getvalue()
    p.finish(runs[0], resumed=True)           # resumed work counts as done, not into the rate
    assert '(1 resumed)' in p.line() and p.eta() is None
    p.start(runs[1])
    clock.now = 10.0
    p.advance(runs[1], 0.5)                   # 5 of 10 work units in 10 s: 2 s a unit
    total = 10 + 10 + 1 * WORK_WEIGHT['hil']
    assert abs(p.fraction() - 15 / total) < 1e-12
    # the rest at that rate; the HIL run (no rate of its own yet) at the abc rate x WORK_WEIGHT['hil']
    assert abs(p.eta() - 2.0 * (5 + 1 * WORK_WEIGHT['hil'])) < 1e-9
    lines = out.getvalue().count('\n')
    clock.now = 12.0
    p.advance(runs[1], 0.6)                   # within the interval: no new line
    assert out.getvalue().count('\n') == lines
    clock.now = 16.0
    p.advance(runs[1], 0.7)
    assert out.getvalue().count('\n') == lines + 1
    p.finish(runs[1])
    p.note('done b')
    assert '] done b\n' in out.getvalue() and '\r' not in out.getvalue()
    assert 'runs 2/3 (1 resumed)' in p.line()
    clock.now = 20.0
    p.start(runs[2])
    clock.now = 30.0
    p.advance(runs[2], 0.5)                   # the HIL run's own rate now: 10 s for half a unit
    assert abs(p.eta() - 10.0) < 1e-9


def test_progress_rewrites_one_line_on_a_terminal() -> None:
    clock, out = Clock(), Terminal()
    runs = _runs()
    p = Progress(runs, stream=out, clock=clock)
    p.stage('stage 1/4')
    for i, f in enumerate((0.2, 0.4, 0.6)):
        clock.now = 1.0 + i
        p.start(runs[1])
        p.advance(runs[1], f)
    p.note('a log line')
    p.close()
    text = out.getvalue()
    assert text.count('\n') == 2            # the log line and the final newline: the rest is rewritten
    assert text.count('\r\x1b[K') >= 5 and '] a log line\n' in text and text.endswith('\n')


def _args(**kw) -> argparse.Namespace:
    ap = argparse.ArgumentParser()
    reproduce.add_arguments(ap)
    return ap.parse_args([a for k, v in kw.items() for a in (f"--{k.replace('_', '-')}", str(v))])


def test_budget_options() -> None:
    assert reproduce.settings_from(_args()) == reproduce.Settings()
    st = reproduce.settings_from(_args(colony=6, cycles=2, seeds=3, duration=0.5, tune_cycles=1, dt_cycles=1))
    got = (st.colony, st.cycles, st.seeds, st.duration, st.tune_cycles, st.dt_cycles)
    assert got == (6, 2, (1, 2, 3), 0.5, 1, 1)
    assert reproduce._options(_args(colony=6, duration=0.5)) == ' --colony 6 --duration 0.5'
    runs = reproduce.abc_runs(st)
    assert [r.name for r in runs if r.stage == 'table2'] == [f'{v}_s{s}' for v in ('canonical', 'paper_phi')
                                                             for s in (1, 2, 3)]
    assert len({(r.stage, r.name) for r in runs}) == len(runs)
    assert all(json.loads(json.dumps(r.inputs)) == r.inputs for r in runs)  # keys survive a JSON round trip


def test_evaluations_to_within() -> None:
    h = {'evaluations': [10, 20, 30, 40], 'best_f': [2.0, 1.01, 1.0005, 1.0]}
    assert reproduce.evaluations_to_within(h, 1e-3) == 30
    assert reproduce.evaluations_to_within(h, 0.02) == 20
    assert reproduce.evaluations_to_within({'evaluations': [], 'best_f': []}, 1e-3) is None


def _tiny_abc(journal=None, stop_after: int | None = None) -> dict:
    """A real ABC run of the paper's law on the model (colony 6, 3 cycles, 0.5 s episodes); with
    ``stop_after`` a Ctrl-C (KeyboardInterrupt) arrives while the phase after that many is scored."""
    from ehss_tuner.evaluators import ModelEvaluator

    spec = reproduce.spec_for(reproduce.BSC_LAW, 'step_0.2', 0.5, dict(reproduce.PAPER_REREAD))
    if stop_after is None:
        return reproduce.run_abc(reproduce.BSC_NAMES, reproduce.BSC_LOWER, reproduce.BSC_UPPER,
                                 reproduce.BSC_LOG, spec, seed=5, colony=6, cycles=3, journal=journal)
    phases = {'n': 0}
    real_call = ModelEvaluator.__call__

    def interrupted(self, X):
        if phases['n'] == stop_after:
            raise KeyboardInterrupt
        phases['n'] += 1
        return real_call(self, X)

    ModelEvaluator.__call__ = interrupted
    try:
        return reproduce.run_abc(reproduce.BSC_NAMES, reproduce.BSC_LOWER, reproduce.BSC_UPPER,
                                 reproduce.BSC_LOG, spec, seed=5, colony=6, cycles=3, journal=journal)
    finally:
        ModelEvaluator.__call__ = real_call


def _same_run(a: dict, b: dict) -> None:
    assert {k: v for k, v in a.items() if k != 'wall_s'} == {k: v for k, v in b.items() if k != 'wall_s'}


def test_journal_resumes_an_interrupted_abc_run_bit_for_bit(tmp_path: Path) -> None:
    import pytest

    whole = _tiny_abc()
    run = Run('table2', 'canonical_s5', 'abc', {'seed': 5})
    store = Store(tmp_path, 'code', resume=False)
    with pytest.raises(KeyboardInterrupt):
        _tiny_abc(store.journal(run), stop_after=4)
    path = store.journal_path(run)
    lines = path.read_text().splitlines()
    assert len(lines) == 1 + 4 and json.loads(lines[0]) == {'key': run.key('code')}
    # a kill while writing the next line leaves half a line: ignored
    path.write_text(path.read_text() + '{"x": "ab", "f": ["0x1.')
    journal = Store(tmp_path, 'code', resume=True).journal(run)
    resumed = _tiny_abc(journal)
    _same_run(resumed, whole)
    assert journal.replayed == 4 and journal.replayed_episodes == 3 * 4  # 3 food sources a phase
    n_phases = len(path.read_text().splitlines()) - 1
    assert n_phases > 4 and n_phases == len(resumed['history']['cycle']) * 2 + 1 + sum(
        resumed['history']['scouts'])  # init, employed + onlooker per cycle, the scouts
    Store(tmp_path, 'code', resume=False).put(run, resumed)  # the result replaces the journal
    assert not path.exists()


def test_journal_of_other_inputs_or_without_resume_is_not_replayed(tmp_path: Path) -> None:
    import pytest

    run = Run('table2', 'canonical_s5', 'abc', {'seed': 5})
    with pytest.raises(KeyboardInterrupt):
        _tiny_abc(Store(tmp_path, 'code', resume=False).journal(run), stop_after=3)
    for store in (Store(tmp_path, 'other code', resume=True), Store(tmp_path, 'code', resume=False)):
        j = store.journal(run)
        assert j.entries == [] and not j.replaying
    # a journal whose phases are not this run's (another seed under the same key) is dropped where it
    # parts: the run is computed and gives its own result
    j = Store(tmp_path, 'code', resume=True).journal(run)
    assert len(j.entries) == 3
    spec = reproduce.spec_for(reproduce.BSC_LAW, 'step_0.2', 0.5, dict(reproduce.PAPER_REREAD))
    other = reproduce.run_abc(reproduce.BSC_NAMES, reproduce.BSC_LOWER, reproduce.BSC_UPPER,
                              reproduce.BSC_LOG, spec, seed=6, colony=6, cycles=3, journal=j)
    fresh = reproduce.run_abc(reproduce.BSC_NAMES, reproduce.BSC_LOWER, reproduce.BSC_UPPER,
                              reproduce.BSC_LOG, spec, seed=6, colony=6, cycles=3)
    _same_run(other, fresh)
    assert j.replayed == 0


def test_progress_counts_journal_replay_as_resumed_work() -> None:
    clock, out = Clock(), io.StringIO()
    runs = _runs()
    p = Progress(runs, stream=out, clock=clock)
    p.start(runs[0])
    p.advance(runs[0], 0.5, True)             # half of it replayed from its journal, at once
    clock.now = 10.0
    p.advance(runs[0], 0.75)                  # then 2.5 units computed in 10 s: 4 s a unit
    assert abs(p.eta() - 4.0 * (2.5 + 10 + WORK_WEIGHT['hil'])) < 1e-9
    p.finish(runs[0])
    assert p.resumed_work == 5.0 and p.computed_work == 5.0 and p.resumed == 0


def test_eta_uses_each_laws_own_rate_once_measured() -> None:
    """A bang-bang law's episodes cost many times a smooth one's: the ETA takes each law's rate."""
    clock = Clock()
    a1, a2 = (Run('table2', n, 'abc', {'law': 'slow'}, 10.0) for n in ('a1', 'a2'))
    b = Run('tune', 'b', 'abc', {'law': 'fast'}, 10.0)
    assert a1.group == 'abc:slow' and Run('hil', 'x', 'hil', {}).group == 'hil'
    p = Progress([a1, a2, b], stream=io.StringIO(), clock=clock)
    p.start(a1)
    clock.now = 10.0
    p.advance(a1, 0.5)                        # 2 s a unit: the other law not measured yet, at that rate
    assert abs(p.eta() - 2.0 * (5 + 10 + 10)) < 1e-9
    clock.now = 20.0
    p.finish(a1)
    p.start(b)
    clock.now = 21.0
    p.advance(b, 0.5)                         # the fast law: 0.2 s a unit; the slow one stays at 2 s
    assert abs(p.eta() - (2.0 * 10 + 0.2 * 5)) < 1e-9


def test_eta_counts_down_between_events_and_the_ticker_redraws() -> None:
    import time as _time

    clock, out = Clock(), io.StringIO()
    runs = _runs()
    p = Progress(runs, stream=out, interval=0.05, clock=clock)
    p.start(runs[0])
    clock.now = 10.0
    p.advance(runs[0], 0.5)
    eta = p.eta()
    clock.now = 13.0                          # no event for 3 s: 3 s less to go, the rate unchanged
    assert abs(p.eta() - (eta - 3.0)) < 1e-9
    lines = out.getvalue().count('\n')
    p.start_ticker()
    _time.sleep(0.5)
    p.close()
    assert out.getvalue().count('\n') >= lines + 3 and '0m13s elapsed' in out.getvalue().splitlines()[-1]

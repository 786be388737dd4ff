"""ehss_lab.reproduce, pure parts: the claim helpers, the 1 kHz acceptance and the report, which must
be what docs/results/README.md shows for docs/results/results.json."""

from __future__ import annotations

import json
import math
from pathlib import Path

from ehss_lab import reproduce, runtime


def test_claim_helpers() -> None:
    assert reproduce._verdict([{'holds': True}, {'holds': None}, {'holds': True}]) == 'agrees'
    assert reproduce._verdict([{'holds': False}]) == 'does NOT agree'
    assert reproduce._verdict([{'holds': True}, {'holds': False}]) == 'agrees on 1 of 2 references only'
    assert reproduce._verdict([{'holds': None}]).startswith('cannot decide')
    assert reproduce._slower(2.0, 1.0) is True and reproduce._slower(1.0, 2.0) is False
    assert reproduce._slower(None, 1.0) is True and reproduce._slower(1.0, math.nan) is False
    assert reproduce._slower(None, None) is None
    assert reproduce._tv_within(1.05, 1.0) and not reproduce._tv_within(1.1, 1.0)
    assert reproduce._tv_within(1e-7, 0.0)  # round-off of a constant command
    assert reproduce.fmt(None) == 'n/a' and reproduce.fmt(0.5) == '0.5'


def _hil(obj_dt: float, sat: float) -> dict:
    def run(**m):
        return {'hil': m}
    return {'step_0.2': {
        'BSC-1kHz+ABC': run(objective=obj_dt, steady_state_saturation_fraction=sat,
                            steady_state_max_abs_u=0.004, tv_u_per_s_ss=0.01),
        'SMC': run(objective=0.2, tv_u_per_s_ss=0.5), 'PID': run(objective=0.1, tv_u_per_s_ss=0.0)}}


def test_variant_acceptance() -> None:
    ok, = reproduce.variant_check(_hil(0.15, 0.0))
    assert ok['pass'] and ok['best_smc_pid'] == 0.1 and ok['ratio'] == 0.15 / 0.1 and ok['ref'] == 'step_0.2'
    bad, = reproduce.variant_check(_hil(0.3, 0.01))
    assert not bad['pass']
    assert bad['checks'] == {'off the limit': False, 'TV <= SMC': True, 'J <= 2 best': False}


def test_report_of_the_committed_results_is_the_committed_report(tmp_path: Path) -> None:
    """The pipeline's report writer turns docs/results/results.json into docs/results/README.md as it is
    in the repository (after a change to the report code: tools/ehss reproduce --report-only)."""
    results = runtime.repo_root() / 'docs' / 'results'
    data = json.loads((results / 'results.json').read_text())
    data['claims'] = reproduce.claims(data['hil'])
    data['variant'] = reproduce.variant_check(data['hil'])
    written = reproduce.write_report(tmp_path, data).read_text()
    assert written == (results / 'README.md').read_text(), 'run tools/ehss reproduce --report-only'


def test_committed_report_recomputes_from_its_results() -> None:
    """What the report derives (claims, 1 kHz acceptance, the tuned step gains, each ABC run's best
    against its history, README.md) recomputes from docs/results/results.json (``reproduce --check``)."""
    assert reproduce.check(runtime.repo_root() / 'docs' / 'results') == []

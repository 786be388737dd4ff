"""The report's fingerprint against the present code: docs/results/ must have been made by the kernels,
parameter defaults and budget of today's code (ehss_lab.fingerprint). When this fails, the message names
what changed and the command that regenerates the report. A report without a fingerprint never stands;
any change of a kernel version, a parameter default or the kernels' bits fails this test.
"""

from __future__ import annotations

import copy
import dataclasses
import json

from ehss_lab import fingerprint, reproduce, runtime

RESULTS = runtime.repo_root() / 'docs' / 'results' / 'results.json'


def staleness(raw: bytes) -> str:
    """Why the report ``raw`` (results.json bytes) may not stand beside the present code ('' if it may)."""
    return fingerprint.stale_message(json.loads(raw).get('fingerprint'), fingerprint.fingerprint())


def test_committed_report_was_made_by_the_present_code() -> None:
    msg = staleness(RESULTS.read_bytes())
    assert not msg, msg


def test_staleness_rules() -> None:
    """A report with the present fingerprint stands; one without a fingerprint fails, and so does one
    with another plant default, naming it and the command that regenerates the report."""
    fp = fingerprint.fingerprint()
    assert staleness(json.dumps({'fingerprint': fp}).encode()) == ''
    msg = staleness(json.dumps({'wall_s': 1.0}).encode())
    assert 'records no fingerprint' in msg and '`tools/ehss reproduce`' in msg, msg
    old = copy.deepcopy(fp)
    old['params']['plant']['kl'] = fp['params']['plant']['kl'] * 2
    msg = staleness(json.dumps({'fingerprint': old}).encode())
    assert f"params.plant.kl: {old['params']['plant']['kl']!r} -> {fp['params']['plant']['kl']!r}" in msg, msg


def test_committed_report_has_the_full_budget() -> None:
    """The committed report is the paper's study, not a smoke run (--quick or a reduced budget)."""
    data = json.loads(RESULTS.read_text())
    full = {**dataclasses.asdict(reproduce.Settings()), 'seeds': list(reproduce.Settings().seeds)}
    got = {k: data['settings'].get(k) for k in full}
    assert got == full and not data['quick'], (
        f'docs/results was made with the budget {got}, not the full {full}: regenerate it with '
        f'`{fingerprint.REGENERATE}`')


def test_differences_name_what_changed_old_to_new() -> None:
    fp = fingerprint.fingerprint()
    assert fingerprint.differences(fp, copy.deepcopy(fp)) == []
    assert fingerprint.stale_message(fp, fp) == ''
    old = copy.deepcopy(fp)
    old['params']['plant']['kl'] = 13000.0
    old['versions']['laws']['smc'] = 0
    old['probe']['simulate.backstepping'] = '0' * 64
    del old['params']['gains']['pid']['Kp']
    diff = fingerprint.differences(old, fp)
    kl = fp['params']['plant']['kl']
    assert f'params.plant.kl: 13000.0 -> {kl!r}' in diff
    assert f"versions.laws.smc: 0 -> {fp['versions']['laws']['smc']!r}" in diff
    assert any(d.startswith('probe.simulate.backstepping: the trajectory bits changed') for d in diff)
    assert any(d.startswith('params.gains.pid.Kp: added in the code') for d in diff)
    assert len(diff) == 4, diff
    msg = fingerprint.stale_message(old, fp)
    assert '`tools/ehss reproduce`' in msg and 'params.plant.kl: 13000.0' in msg
    assert fingerprint.differences(None, fp) == [
        'the report records no fingerprint (made before fingerprints were recorded)']


def test_fingerprint_is_json_and_deterministic() -> None:
    """Two fingerprints of the same code are equal, also after a JSON round trip (results.json), and the
    probe covers both laws through the simulator and the evaluator."""
    a, b = fingerprint.fingerprint(), fingerprint.fingerprint()
    assert a == b == json.loads(json.dumps(a))
    assert sorted(a['probe']) == sorted(f'{w}.{law}' for w in ('simulate', 'evaluator')
                                        for law in fingerprint.PROBE_LAWS)
    assert len({v for v in a['probe'].values()}) == 4  # four different trajectories / scores
    assert fingerprint.digest(a) == fingerprint.digest(b) and len(fingerprint.digest(a)) == 16
    from ehss_controller.experiments import TABLE2
    from ehss_plant.model import PlantParams

    assert a['params']['plant']['kl'] == PlantParams().kl and a['params']['table2']['colony'] == TABLE2.colony

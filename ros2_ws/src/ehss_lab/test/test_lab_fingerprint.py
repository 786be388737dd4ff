"""The report's fingerprint against the present code: docs/results/ must have been made by the kernels,
parameter defaults and budget of today's code (ehss_lab.fingerprint). When this fails, the message names
what changed and the command that regenerates the report.

One report is let stand without a fingerprint: the results.json of 2026-12-14 (the previous plant kernel,
made before reports recorded fingerprints), byte for byte (LEGACY_RESULTS_SHA256), and only while the
project README says that it is stale. The regenerated report records its fingerprint, and from then on
any change of a kernel version, a parameter default or the kernels' bits fails this test.
"""

from __future__ import annotations

import copy
import dataclasses
import hashlib
import json

from ehss_lab import fingerprint, reproduce, runtime

RESULTS = runtime.repo_root() / 'docs' / 'results' / 'results.json'
#: SHA-256 of the pre-fingerprint docs/results/results.json (2026-12-14 23:52 UTC, RK4 plant kernel); no
#: other report without a fingerprint passes. Delete it with the commit of the regenerated report.
LEGACY_RESULTS_SHA256 = 'fc69404f92db40ff3dd2fedbdadfe80e2ba9c0f114fa8443419626fab150208f'
#: what the project README must say while that report stands
LEGACY_NOTICE = ('the previous plant kernel: 3 RK4 sub-steps, no valve saturation or relief valves; '
                 'not yet rerun')


def staleness(raw: bytes, readme: str) -> str:
    """Why the report ``raw`` (results.json bytes) may not stand beside the project README ``readme`` and
    the present code ('' if it may)."""
    data = json.loads(raw)
    if data.get('fingerprint') is None and hashlib.sha256(raw).hexdigest() == LEGACY_RESULTS_SHA256:
        if LEGACY_NOTICE in ' '.join(readme.split()):
            return ''
        return ('docs/results/ is the report of 2026-12-14 (previous plant kernel, no fingerprint): it may '
                f'stand only while README.md says so ("{LEGACY_NOTICE}"); regenerate it with '
                f'`{fingerprint.REGENERATE}`')
    return fingerprint.stale_message(data.get('fingerprint'), fingerprint.fingerprint())


def test_committed_report_was_made_by_the_present_code() -> None:
    msg = staleness(RESULTS.read_bytes(), (runtime.repo_root() / 'README.md').read_text())
    assert not msg, msg


def test_staleness_rules() -> None:
    """Only that one legacy file, and only with the README's notice, stands without a fingerprint; a
    report with the present fingerprint stands; one with another plant default fails, naming it."""
    legacy = RESULTS.read_bytes()
    notice = f'made on 2026-12-14 with {LEGACY_NOTICE}'
    if hashlib.sha256(legacy).hexdigest() == LEGACY_RESULTS_SHA256:
        assert staleness(legacy, notice) == ''
        assert 'it may stand only while README.md says so' in staleness(legacy, 'no notice')
        changed = json.loads(legacy)
        changed['wall_s'] += 1.0
        msg = staleness(json.dumps(changed).encode(), notice)
        assert 'records no fingerprint' in msg and '`tools/ehss reproduce`' in msg, msg
    fp = fingerprint.fingerprint()
    assert staleness(json.dumps({'fingerprint': fp}).encode(), '') == ''
    old = copy.deepcopy(fp)
    old['params']['plant']['kl'] = fp['params']['plant']['kl'] * 2
    msg = staleness(json.dumps({'fingerprint': old}).encode(), notice)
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

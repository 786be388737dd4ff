"""Every parameter and request validator of the lab is total (hypothesis): any float, string, list or
other value gives accept ('') or a reason string, never an exception; and what is accepted can run.

Covers the parameter tables of every node (plant, controller, tuner, recorder, replay, live bridge:
the set-parameters callbacks and the start-up checks go through ``ParamTable.validate``), the reference
spec check (``ehss_controller.reference.problem``, used by the controller parameter, RunEpisode and
Tune) and the RunEpisode / Tune request checks (``ehss_tuner.requests``), which may only raise
``Refused`` with a reason.
"""
from __future__ import annotations

import math
from types import SimpleNamespace

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from ehss_controller import param_specs as controller_specs
from ehss_controller.reference import ENVELOPE, PROFILES, ReferenceSpec, evaluate, peaks, problem
from ehss_plant import param_specs as plant_specs
from ehss_record.param_specs import RECORDER, REPLAY
from ehss_tuner import param_specs as tuner_specs
from ehss_tuner.requests import Limits, Refused, episode_plan, tune_plan

TABLES = {'plant': plant_specs.TABLE, 'controller': controller_specs.TABLE, 'tuner': tuner_specs.TABLE,
          'recorder': RECORDER, 'replay': REPLAY}
try:   # the bridge's table lives in its node module (imports rclpy, no graph needed)
    from ehss_live.bridge_node import PARAMS as BRIDGE
    TABLES['bridge'] = BRIDGE
except ImportError:  # pragma: no cover - ehss_live not built
    pass

NUMBER_TEXT = st.sampled_from(['0', '-0', '1', '0.05', '0.2', '1e300', '-1e300', '1e-300', '1e-320', 'nan',
                               'inf', '-inf', '1e308', '2', '1000', '3;1e300', 'nan;1', '', 'x', '1e999'])
SCALARS = st.one_of(st.floats(allow_nan=True, allow_infinity=True), st.integers(-2**70, 2**70),
                    st.booleans(), st.text(max_size=30), st.none(), NUMBER_TEXT)
VALUES = st.one_of(SCALARS, st.lists(SCALARS, max_size=5), st.dictionaries(st.text(max_size=3), SCALARS,
                                                                          max_size=2))


def _reference_texts():
    args = st.lists(st.one_of(NUMBER_TEXT, st.floats().map(repr), st.text(max_size=8)), max_size=5)
    structured = st.tuples(st.sampled_from(PROFILES + ('bogus',)), args).map(
        lambda t: f'{t[0]}:' + ','.join(t[1]))
    return st.one_of(structured, st.text(max_size=40))


@settings(max_examples=400, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(table=st.sampled_from(sorted(TABLES)), data=st.data())
def test_every_parameter_validator_is_total(table, data):
    t = TABLES[table]
    name = data.draw(st.sampled_from(list(t.names())))
    value = data.draw(st.one_of(VALUES, st.just(t[name].default)))
    for startup in (False, True):
        reason = t.validate({name: value}, None, startup=startup)
        assert isinstance(reason, str)


@settings(max_examples=600, deadline=None)
@given(text=_reference_texts())
def test_reference_check_is_total_and_accepts_only_runnable_profiles(text):
    why = problem(text)
    assert isinstance(why, str)
    if why:
        return
    spec = ReferenceSpec.parse(text)   # accepted: parses, and r and its derivatives stay bounded
    bounds = peaks(spec)
    assert all(math.isfinite(b) and b <= lim for b, lim in zip(bounds, ENVELOPE, strict=True))
    t = np.linspace(0.0, 30.0, 3001)
    with np.errstate(over='raise', invalid='raise', divide='raise'):
        v = evaluate(spec, t)
    assert np.all(np.isfinite(v))
    assert np.all(np.abs(v) <= np.asarray(ENVELOPE)[:, None] * (1 + 1e-9))


@pytest.mark.parametrize('text', [
    'sine:0.05,1e300', 'step:1e300', 'sine:1e300,1', 'multisine:0.05,nan', 'multisine:0.05,inf',
    'multisine:0.05,1;inf', 'smooth_step:0.2,1e-300', 'chirp:0.05,0.1,1e300,20', 'smooth_step:0.2,1e-4',
    'sine:11,0.1', 'multisine:0.05,;', 'csv:/nonexistent/r.csv', 'csv:/tmp/x.csv,0', 'step:1e999'])
def test_references_the_node_cannot_run_are_refused_with_a_reason(text):
    why = problem(text)
    assert why, text
    assert 'Traceback' not in why
    assert controller_specs.TABLE.validate({'reference': text}, None)


@pytest.mark.parametrize('text', ['step:0.2', 'step:0.3', 'sine:0.05,1', 'multisine:0.05,1;2;3',
                                  'chirp:0.05,0.1,2,20', 'smooth_step:0.2,0.5', 'smooth_step:0.2,0.01',
                                  'sine:0.01,3141', 'step:-10'])
def test_the_papers_and_other_sound_references_are_accepted(text):
    assert problem(text) == ''


def test_csv_reference_is_checked_over_its_rows(tmp_path):
    good, bad, nan = tmp_path / 'good.csv', tmp_path / 'bad.csv', tmp_path / 'nan.csv'
    good.write_text('0,0\n1,0.1\n2,0.2\n')
    bad.write_text('0,0\n1e-9,5\n1,0\n')        # 5 m in a nanosecond: r_dot far beyond the envelope
    nan.write_text('0,0\n1,nan\n2,0\n')
    assert problem(f'csv:{good}') == ''
    assert 'envelope' in problem(f'csv:{bad}') or 'finite' in problem(f'csv:{bad}')
    assert problem(f'csv:{nan}')


def test_watchdog_shorter_than_the_commands_it_still_applies_is_refused():
    t = plant_specs.TABLE
    cur = t.defaults()
    assert 'watchdog_timeout' in t.validate({'watchdog_timeout': 0.0005}, cur)   # shorter than a tick
    assert 'watchdog_timeout' in t.validate({'watchdog_timeout': 0.0015}, cur)   # < (age 1 + 1) ticks
    assert t.validate({'watchdog_timeout': 0.002}, cur) == ''
    assert t.validate({'watchdog_timeout': 0.0}, cur) == ''                      # off
    assert 'watchdog_timeout' in t.validate({'max_command_age': 10}, {**cur, 'watchdog_timeout': 0.005})


_EPISODE_FIELDS = dict(evaluator=st.one_of(st.sampled_from(['', 'model', 'hil']), st.text(max_size=8)),
                       controller=st.one_of(st.sampled_from(['', 'backstepping', 'pid', 'smc']),
                                            st.text(max_size=8)),
                       gain_names=st.lists(st.one_of(st.sampled_from(['lambda', 'gamma1', 'Kp', 'k1']),
                                                     st.text(max_size=6)), max_size=3),
                       gain_values=st.lists(st.floats(), max_size=3),
                       reference=_reference_texts(), reference_args=st.lists(st.floats(), max_size=3),
                       duration=st.floats(), seed=st.integers(0, 2**64 - 1),
                       record_path=st.one_of(st.just(''), st.text(max_size=12)))


@settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(req=st.fixed_dictionaries(_EPISODE_FIELDS))
def test_run_episode_check_is_total(req):
    try:
        plan = episode_plan(SimpleNamespace(**req), Limits())
    except Refused as exc:
        assert str(exc)
        return
    assert plan.duration > 0 and math.isfinite(plan.duration)
    assert plan.reference == '' or problem(plan.reference) == ''


@settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(goal=st.fixed_dictionaries({
    'evaluator': _EPISODE_FIELDS['evaluator'], 'controller': _EPISODE_FIELDS['controller'],
    'gain_names': _EPISODE_FIELDS['gain_names'], 'lower': st.lists(st.floats(), max_size=3),
    'upper': st.lists(st.floats(), max_size=3), 'log_scale': st.lists(st.booleans(), max_size=3),
    'reference': _reference_texts(), 'reference_args': st.lists(st.floats(), max_size=3),
    'duration': st.floats(), 'colony_size': st.integers(0, 2**32 - 1),
    'max_cycles': st.integers(0, 2**32 - 1),
    'limit': st.integers(0, 2**32 - 1), 'max_evaluations': st.integers(0, 2**32 - 1),
    'variant': st.one_of(st.sampled_from(['', 'abc', 'gabc']), st.text(max_size=5)),
    'phi_paper': st.booleans(), 'seed': st.integers(0, 2**64 - 1), 'output_dir': st.text(max_size=10),
    'rigs': st.lists(st.text(max_size=6), max_size=3)}))
def test_tune_check_is_total(goal):
    try:
        plan = tune_plan(SimpleNamespace(**goal), Limits(), '/tmp/ehss-validator-test')
    except Refused as exc:
        assert str(exc)
        return
    assert plan.reference == '' or problem(plan.reference) == ''

"""FMU plants without ROS (``ehss_plant.fmu_plant``): FMUs built here with pythonfmu (FMI 2.0) and
pythonfmu3 (FMI 3.0) run through ``FmuModel`` / ``FmuSession`` and are compared with
``fmpy.simulate_fmu`` of the same FMU at the same step and with their analytic solutions; bad FMUs are
refused with their reason."""
from __future__ import annotations

import math

import fmpy
import numpy as np
import pytest

from ehss_plant import fmu_examples as F
from ehss_plant.fmu_plant import FmuMapping, FmuRefused, FmuSession, check_fmu, open_fmu, step_size
from ehss_plant.model import PlantParams

DT = 1e-3
OSC = FmuMapping(input='', position='x', velocity='v', load_pressure='')
FEED = FmuMapping(input='u', position='position', velocity='y', load_pressure='load_pressure')


@pytest.fixture(scope='module')
def fmus(tmp_path_factory):
    d = tmp_path_factory.mktemp('fmus')
    return {name: F.build(name, d) for name in F.SOURCES} | {'dir': d}


def _session(path, mapping, **kw) -> FmuSession:
    return FmuSession(PlantParams(), open_fmu(str(path), mapping), mode='lockstep', **kw)


def _run(s: FmuSession, us) -> np.ndarray:
    """Outputs of steps 0..n as the node publishes them (state k, then the tick with u_k)."""
    rows = [s.fmu.outputs.copy()]
    for u in us:
        s.integrate(float(u))
        rows.append(s.fmu.outputs.copy())
    return np.array(rows)


def _fmpy(path, n, names, us=None, input_name='u'):
    sig = None
    if us is not None:
        sig = np.array([(k * DT, us[min(k, n - 1)]) for k in range(n + 1)],
                       dtype=[('time', np.float64), (input_name, np.float64)])
    r = fmpy.simulate_fmu(str(path), fmi_type='CoSimulation', output_interval=DT, stop_time=n * DT, input=sig,
                          output=names)
    assert len(r) == n + 1
    return np.column_stack([r[c] for c in names])


def test_oscillator_fmi2_matches_fmpy_bit_for_bit_and_the_analytic_solution(fmus):
    s = _session(fmus['Oscillator'], OSC)
    n = 1500
    got = _run(s, np.zeros(n))
    ref = _fmpy(fmus['Oscillator'], n, s.fmu.output_names)
    assert np.array_equal(got, ref)
    t = np.arange(n + 1) * DT
    w = 2 * math.pi
    assert np.max(np.abs(got[:, 0] - 0.1 * np.cos(w * t))) < 1e-12
    assert np.max(np.abs(got[:, 1] + 0.1 * w * np.sin(w * t))) < 1e-11
    smp = s.sample()
    assert smp[0] == n and smp[2] == got[-1, 0] and smp[3] == got[-1, 1] and math.isnan(smp[4])
    s.fmu.close()


def test_feedthrough_input_matches_fmpy_with_the_same_input(fmus):
    s = _session(fmus['Feedthrough'], FEED)
    n = 400
    us = 0.01 * np.sin(np.arange(n) * 0.05) + 0.002
    got = _run(s, us)
    names = s.fmu.output_names
    ref = _fmpy(fmus['Feedthrough'], n, names, us)
    assert np.array_equal(got, ref)
    iy = names.index('y')
    assert np.array_equal(got[1:, iy], 3.0 * us)   # y at step k+1 = gain * u_k (the input of tick k)
    s.fmu.close()


@pytest.mark.parametrize('name', ['Stair', 'Decay'])
def test_fmi3_fmus_match_fmpy_and_their_solution(fmus, name):
    out = 'level' if name == 'Stair' else 'x'
    mapping = FmuMapping(input='', position=out, velocity='', load_pressure='')
    s = _session(fmus[name], mapping)
    n = 1000
    got = _run(s, np.zeros(n))
    ref = _fmpy(fmus[name], n, s.fmu.output_names)
    assert np.array_equal(got, ref)
    t = np.arange(n + 1) * DT
    if name == 'Decay':
        assert np.max(np.abs(got[:, 0] - 0.2 * np.exp(-3.0 * t))) < 1e-14
    else:   # time events every 0.1 s: the counter is floor(t / 0.1)
        ic = s.fmu.output_names.index('counter')
        assert np.array_equal(got[:, ic], np.floor(t / 0.1 + 1e-9))
    s.fmu.close()



def test_fmi3_state_events_bouncing_ball_matches_fmpy_and_the_ballistic_solution(fmus):
    s = _session(fmus['BouncingBall'], FmuMapping(input='', position='h', velocity='v', load_pressure=''))
    n = 1500
    got = _run(s, np.zeros(n))
    names = s.fmu.output_names
    assert names == ['h', 'v', 'bounces']
    assert np.array_equal(got, _fmpy(fmus['BouncingBall'], n, names))
    t = np.arange(n + 1) * DT
    g, e, h0 = 9.81, 0.7, 1.0
    t1 = math.sqrt(2 * h0 / g)                 # first impact
    v1 = e * g * t1
    t2 = t1 + 2 * v1 / g                       # second impact
    fall, hop = t < t1, (t > t1) & (t < t2)
    assert np.max(np.abs(got[fall, 0] - (h0 - g * t[fall] ** 2 / 2))) < 1e-12
    dt1 = t[hop] - t1
    assert np.max(np.abs(got[hop, 0] - (v1 * dt1 - g * dt1 ** 2 / 2))) < 1e-12
    assert np.array_equal(got[:, 2], (t > t1).astype(float) + (t > t2))
    s.fmu.close()

def test_reset_repeats_an_episode_bit_for_bit_and_applies_fixed_parameters(fmus):
    s = _session(fmus['Feedthrough'], FEED)
    us = np.linspace(-0.01, 0.01, 50)
    a = _run(s, us)
    s.reset()
    assert s.k == 0
    b = _run(s, us)
    assert np.array_equal(a, b)
    assert s.fmu.set_parameter('gain', 5.0) == 'now'            # tunable: from the next step on
    s.integrate(0.01)
    assert s.fmu.output('y') == 0.05
    assert s.fmu.set_parameter('fail_after', 0.5) == 'reset'    # fixed: at the next reset
    s.reset()
    assert np.array_equal(_run(s, us)[:, 0], 5.0 * np.concatenate([[0.0], us]))
    s.fmu.close()


def test_failed_step_is_counted_and_freezes_the_plant(fmus):
    s = _session(fmus['Feedthrough'], FEED)
    s.fmu.set_parameter('fail_after', 0.005)
    s.reset()
    for _ in range(10):
        s.integrate(0.01)
    assert s.k == 10 and s.c['fmu_failed_steps'] == 1 and s.failed_at == 5
    assert 'discard' in s.fmu.failure and s.u_applied == 0.0
    assert s.fmu.output('position') == pytest.approx(5 * 0.01 * DT)   # frozen at the last good step
    s.reset()
    s.reset_counters()   # as the node's reset service does
    s.integrate(0.01)
    assert s.failed_at is None and s.c['fmu_failed_steps'] == 0 and not s.fmu.failure
    s.fmu.close()


def test_realtime_accounting_is_the_built_in_plants(fmus):
    s = FmuSession(PlantParams(), open_fmu(str(fmus['Feedthrough']), FEED), mode='realtime',
                   watchdog_timeout=0.0)
    s.rt_published()
    assert s.rt_command(0, 0.01, 10)[0] == 'on_time'
    s.rt_tick(1_000_000, 1_000_000)
    s.rt_published()
    s.rt_tick(2_000_000, 2_000_000)                        # tick 1 unanswered: missing
    assert s.rt_command(1, 0.02, 2_100_000)[0] == 'late'
    s.rt_published()
    s.rt_tick(3_000_000, 3_000_000)
    assert s.consistent() and s.c['on_time_commands'] == 1 and s.c['late_commands'] == 1
    assert s.fmu.output('position') == pytest.approx(0.01 * DT + 0.01 * DT + 0.02 * DT)
    s.fmu.close()


def test_bad_fmus_are_refused_with_their_reason(fmus):
    d = fmus['dir']
    feed = fmus['Feedthrough']
    cases = [
        (d / 'missing.fmu', FEED, 'does not exist'),
        (F.truncated(feed, d / 'truncated.fmu'), FEED, 'not an FMU'),
        (F.corrupted(feed, d / 'corrupted.fmu'), FEED, 'damaged'),
        (F.model_exchange_only(feed, d / 'me.fmu'), FEED,
         'no co-simulation interface (only model exchange)'),
        (F.fmi_version(feed, d / 'fmi1.fmu', '1.0'), FEED, 'is an FMI 1.0 FMU: only FMI 2.0 and 3.0'),
        (F.rewrite(feed, d / 'badxml.fmu', xml=lambda t: t.replace('</fmiModelDescription>', '')), FEED,
         'its modelDescription.xml cannot be read'),
        (F.rewrite(feed, d / 'nobin.fmu', drop_prefix='binaries/linux64'), FEED,
         'no binary for this platform'),
        (feed, FmuMapping(input='valve_current', position='position', velocity='y', load_pressure=''),
         "fmu_input = 'valve_current': the FMU has no variable of that name (its inputs: u"),
        (feed, FmuMapping(input='u', position='pos', velocity='', load_pressure=''),
         "fmu_position = 'pos': the FMU has no variable"),
        (feed, FmuMapping(input='y', position='', velocity='', load_pressure=''),
         'with causality output, not input'),
        (feed, FmuMapping(input='u', position='gain', velocity='', load_pressure=''),
         "has 'gain' with causality parameter, not output"),
        (fmus['Oscillator'], FmuMapping(), "fmu_input = 'valve_current'"),
    ]
    for path, mapping, reason in cases:
        with pytest.raises(FmuRefused) as e:
            check_fmu(str(path), mapping)
        assert reason in str(e.value), (path, str(e.value))


def test_step_size_is_fmpys_arithmetic():
    for k in (0, 1, 7, 999, 123456):
        t, h = step_size(k, DT)
        assert t == 0.0 + k * DT and h == (k + 1) * DT - k * DT


def test_an_fmu_whose_first_dostep_fails_is_refused_by_the_probe(fmus):
    model = open_fmu(str(fmus['Stubborn']), FmuMapping(position='position', velocity='', load_pressure=''))
    try:
        with pytest.raises(FmuRefused) as e:
            model.probe(DT)
        assert 'the first doStep of 0.001 s fails' in str(e.value) and 'discard' in str(e.value)
    finally:
        model.close()
    good = open_fmu(str(fmus['Feedthrough']), FEED)
    good.probe(DT)                 # a good FMU passes and is back at its start state
    assert good.output('position') == 0.0 and not good.failure
    good.close()

"""Reference generator: analytic derivatives, parsing, the paper's profiles, CSV input."""
from __future__ import annotations

import numpy as np
import pytest

from ehss_controller.reference import PAPER_REFERENCES, ReferenceSpec, evaluate, evaluate_one


def _numeric_derivative(spec, t, order_values, h=1e-5):
    """Central difference of row j-1 of evaluate() to compare with row j."""
    up = evaluate(spec, t + h)
    dn = evaluate(spec, t - h)
    return (up - dn) / (2 * h)


@pytest.mark.parametrize('text', ['sine:0.05,1', 'multisine:0.05', 'chirp:0.05,0.2,3,5',
                                  'smooth_step:0.2,0.8,0.1', 'sine:amplitude=0.1,omega=2.5,phase=0.3'])
def test_analytic_derivatives_match_finite_differences(text):
    spec = ReferenceSpec.parse(text)
    t = np.linspace(0.05, 6.0, 997)
    v = evaluate(spec, t)
    num = _numeric_derivative(spec, t, v)
    for j in range(1, 4):
        scale = max(1.0, np.max(np.abs(v[j])))
        assert np.max(np.abs(num[j - 1] - v[j])) < 1e-4 * scale, (text, j)


def test_paper_profiles_values():
    t = np.array([0.0, 0.5, 1.0, 7.3])
    assert np.all(evaluate(PAPER_REFERENCES['step_0.2'], t)[0] == 0.2)
    assert np.all(evaluate(PAPER_REFERENCES['step_0.3'], t)[0] == 0.3)
    assert np.all(evaluate(PAPER_REFERENCES['step_0.2'], t)[1:] == 0.0)
    np.testing.assert_allclose(evaluate(PAPER_REFERENCES['sine'], t)[0], 0.05 * np.sin(t), atol=1e-15)
    ms = 0.05 * (np.sin(t) + np.sin(2 * t) + np.sin(3 * t))
    np.testing.assert_allclose(evaluate(PAPER_REFERENCES['multisine'], t)[0], ms, atol=1e-15)
    # r_dddot of the multisine: -0.05 (cos t + 8 cos 2t + 27 cos 3t)
    np.testing.assert_allclose(evaluate(PAPER_REFERENCES['multisine'], t)[3],
                               -0.05 * (np.cos(t) + 8 * np.cos(2 * t) + 27 * np.cos(3 * t)), atol=1e-13)


def test_smooth_step_is_c3_and_reaches_amplitude():
    spec = ReferenceSpec.parse('smooth_step:0.3,0.5,1.0')
    v = evaluate(spec, np.array([0.0, 1.0, 1.25, 1.5, 2.0]))
    assert v[0, 0] == 0.0 and v[0, 1] == 0.0
    assert v[0, 2] == pytest.approx(0.15)
    assert v[0, 3] == pytest.approx(0.3) and v[0, 4] == pytest.approx(0.3)
    assert np.all(v[1:, [0, 1, 3, 4]] == 0.0)
    assert v[1, 2] > 0  # moving at mid-rise
    # peak velocity of the 7th-order smoothstep: 35/16 A/rise
    t = np.linspace(1.0, 1.5, 5001)
    assert np.max(evaluate(spec, t)[1]) == pytest.approx(35 / 16 * 0.3 / 0.5, rel=1e-6)


def test_parse_forms_and_round_trip():
    assert ReferenceSpec.parse('step').full_args() == {'amplitude': 0.2, 't0': 0.0}
    assert ReferenceSpec.parse('step:0.3').full_args()['amplitude'] == 0.3
    assert ReferenceSpec.parse('step(0.3, 1.0)').full_args() == {'amplitude': 0.3, 't0': 1.0}
    assert ReferenceSpec.parse('multisine:0.05,1;2;3').full_args()['omegas'] == (1.0, 2.0, 3.0)
    for text in ('sine:0.05,1', 'multisine:0.02,1;5', 'chirp:0.05,0.1,2,20', 'smooth_step:0.2,0.5',
                 'step:0.3'):
        spec = ReferenceSpec.parse(text)
        again = ReferenceSpec.parse(str(spec))
        t = np.linspace(0, 3, 50)
        np.testing.assert_array_equal(evaluate(spec, t), evaluate(again, t))


@pytest.mark.parametrize('bad', ['', 'ramp:1', 'step:0.2,0,9', 'sine:omega=x', 'sine:freq=2',
                                 'smooth_step:0.2,0', 'step:nan', 'csv:'])
def test_parse_rejects_bad_specs(bad):
    with pytest.raises(ValueError):
        ReferenceSpec.parse(bad)


def test_csv_profile_interpolates_with_spline_derivatives(tmp_path):
    t = np.linspace(0.0, 10.0, 2001)
    path = tmp_path / 'ref.csv'
    np.savetxt(path, np.column_stack([t, 0.1 * np.sin(t)]), delimiter=',', header='t,r')
    spec = ReferenceSpec.parse(f'csv:{path}')
    tq = np.linspace(0.5, 9.5, 333)
    v = evaluate(spec, tq)
    np.testing.assert_allclose(v[0], 0.1 * np.sin(tq), atol=1e-8)
    np.testing.assert_allclose(v[1], 0.1 * np.cos(tq), atol=1e-5)
    np.testing.assert_allclose(v[2], -0.1 * np.sin(tq), atol=1e-3)
    # outside the file: hold the end values, zero derivatives
    after = evaluate(spec, np.array([12.0]))[:, 0]
    assert after[0] == pytest.approx(0.1 * np.sin(10.0)) and np.all(after[1:] == 0.0)
    assert evaluate_one(spec, 1.0)[0] == pytest.approx(0.1 * np.sin(1.0), abs=1e-8)
    with pytest.raises(FileNotFoundError):
        evaluate(ReferenceSpec.parse(f'csv:{tmp_path / "missing.csv"}'), tq)

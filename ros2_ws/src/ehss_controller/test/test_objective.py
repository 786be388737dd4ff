"""Objective (eq. 5.1) and metrics on hand-computable traces."""

from __future__ import annotations

import numpy as np
import pytest

from ehss_controller.objective import METRIC_NAMES, metrics, objective, sample_indices

DT = 0.001


def timebase(duration: float, dt: float = DT) -> np.ndarray:
    return np.arange(int(round(duration / dt)) + 1) * dt


def test_samples_every_10ms_from_t_001_to_t_end():
    t = timebase(20.0)
    idx = sample_indices(t)
    assert idx.size == 2000
    assert t[idx[0]] == pytest.approx(0.01) and t[idx[-1]] == pytest.approx(20.0)
    np.testing.assert_allclose(np.diff(t[idx]), 0.01)
    with pytest.raises(ValueError, match='not a multiple'):
        sample_indices(np.arange(100) * 0.003)


def test_constant_traces_give_count_times_weights():
    t = timebase(2.0)  # 200 samples
    e = np.full(t.size, 0.1)
    u = np.full(t.size, -0.02)
    assert objective(t, e, u) == pytest.approx(200 * (0.01 + 0.0004))
    assert objective(t, e, u, gamma1=3.0, gamma2=0.5) == pytest.approx(200 * (0.03 + 0.0002))


def test_only_the_10ms_samples_count():
    t = timebase(1.0)
    e = np.zeros(t.size)
    u = np.zeros(t.size)
    e[5] = 100.0     # t = 0.005: between samples, ignored
    e[0] = 100.0     # t = 0: excluded by eq. (5.1)
    e[10] = 2.0      # t = 0.01: counted
    u[1000] = 3.0    # t = 1.0: counted (last sample)
    assert objective(t, e, u) == pytest.approx(4.0 + 9.0)


def test_batch_shape_and_nonfinite_episode_is_inf():
    t = timebase(1.0)
    E = np.zeros((3, t.size))
    U = np.zeros((3, t.size))
    E[1] = 0.5
    E[2, 400] = np.nan
    obj = objective(t, E, U)
    assert obj.shape == (3,)
    assert obj[0] == 0.0 and obj[1] == pytest.approx(100 * 0.25) and obj[2] == np.inf


def test_metrics_on_a_hand_made_trace():
    t = timebase(4.0)  # steady window = last 25 % = t >= 3.0
    e = np.where(t < 1.0, 0.3 * (1.0 - t), 0.0005)  # ramps down to 0, then a 0.5 mm offset
    u = np.where(t < 2.0, 0.01, 0.004)             # one jump of 6 mA at t = 2
    u[3500] = -0.004                                 # a 2-sample glitch in the steady window
    m = metrics(t, e, u, r=np.full(t.size, 0.2), current_limit=0.01)
    assert set(METRIC_NAMES) <= set(m) and 'objective' in m
    assert m['max_error'] == pytest.approx(0.3)
    assert m['steady_state_error'] == pytest.approx(0.0005)
    assert m['steady_state_max_error'] == pytest.approx(0.0005)
    assert m['max_abs_u'] == pytest.approx(0.01)
    assert m['saturation_fraction'] == pytest.approx(2000 / 4001)
    assert m['steady_state_max_abs_u'] == pytest.approx(0.004)   # the window starts after the jump
    assert m['steady_state_saturation_fraction'] == 0.0
    assert m['tv_u_per_s'] == pytest.approx((0.006 + 2 * 0.008) / 4.0)
    assert m['tv_u_per_s_ss'] == pytest.approx(2 * 0.008 / 1.0, rel=1e-3)
    # output starts at r + e = 0.5, so the excursion is 0.3 m and the band 2 % of it = 6 mm:
    # |e| = 0.3 (1 - t) <= 6 mm from t = 0.980 s on
    assert m['settling_time'] == pytest.approx(0.980, abs=1.01e-3)
    # an explicit band: 1 mm from t = 0.997 s on
    m1 = metrics(t, e, u, r=np.full(t.size, 0.2), settle_band=1e-3)
    assert m1['settling_time'] == pytest.approx(0.997, abs=1e-9)
    rms = np.sqrt(np.mean(e ** 2))
    assert m['rms_error'] == pytest.approx(rms)
    assert m['objective'] == pytest.approx(m['objective_error'] + m['objective_effort'])
    assert m['objective'] == pytest.approx(objective(t, e, u))


def test_settling_nan_when_run_ends_outside_band_and_zero_when_always_inside():
    t = timebase(1.0)
    m = metrics(np.asarray(t), np.stack([np.full(t.size, 0.01), np.zeros(t.size)]), np.zeros((2, t.size)))
    assert np.isnan(m['settling_time'][0]) and m['settling_time'][1] == 0.0


def test_saturation_from_explicit_mask_and_shape_check():
    t = timebase(1.0)
    sat = np.zeros(t.size, dtype=bool)
    sat[:250] = True
    m = metrics(t, np.zeros(t.size), np.zeros(t.size), saturated=sat)
    assert m['saturation_fraction'] == pytest.approx(250 / 1001)
    assert m['steady_state_saturation_fraction'] == 0.0
    sat[-100:] = True  # 100 of the 251 steady-state ticks (t >= 0.75 s)
    m = metrics(t, np.zeros(t.size), np.zeros(t.size), saturated=sat)
    assert m['steady_state_saturation_fraction'] == pytest.approx(100 / 251)
    with pytest.raises(ValueError, match='must match'):
        metrics(t, np.zeros(t.size), np.zeros(t.size - 1))

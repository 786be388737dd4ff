"""Objective of eq. (5.1) and the metrics a control engineer reads, on full-rate traces (pure numpy).

``Obj = sum_{t = 0.01, 0.02, ..., T} G1 e1(t)^2 + G2 u(t)^2``: the full-rate traces (any tick dt that
divides the sample period, 1 ms here) are sampled every ``sample_period`` = 0.01 s, starting at
t = 0.01 and ending at the last sample <= T (t = 0 is excluded, as in the paper).  Units are SI:
e1 in m, u in A, so with G1 = G2 = 1 the sum is dominated by u^2 unless the error is centimetres.

Every function accepts one episode, shape (n,), or a batch, shape (N, n) (time along the last axis),
and returns an array of shape () or (N,).  An episode with a non-finite sample (a diverged simulation)
scores +inf.

Metric definitions (``t`` of shape (n,), ``dt`` the tick):

- ``rms_error``, ``max_error``: over the whole run, full rate;
- ``steady_state_error`` (mean |e1|), ``steady_state_rms_error``, ``steady_state_max_error``: over the
  steady-state window = the last ``steady_fraction`` (25 %) of the run;
- ``max_abs_u`` [A]; ``saturation_fraction``: share of ticks whose law output was clipped by the current
  limit (given as ``saturated``, or ``|u| >= current_limit``); ``steady_state_max_abs_u`` and
  ``steady_state_saturation_fraction``: the same two over the steady-state window;
- ``tv_u_per_s``: total variation of u, sum |u[k+1] - u[k]|, per second of run [A/s];
  ``tv_u_per_s_ss`` the same over the steady-state window (chattering shows here);
- ``settling_time`` [s]: the first time after which |e1| stays within ``settle_band`` (default 2 % of the
  reference's excursion from the initial output, max |r(t) - y(0)|, or of its range if larger; at least
  1 mm) up to the end; NaN if the run ends outside the band;
- ``objective_error``, ``objective_effort``: the two sums of eq. (5.1) separately (objective = both).
"""

from __future__ import annotations

import numpy as np

__all__ = ['objective', 'sample_indices', 'metrics', 'score_traces', 'METRIC_NAMES',
           'SAMPLE_PERIOD', 'STEADY_FRACTION']

SAMPLE_PERIOD = 0.01
STEADY_FRACTION = 0.25
MIN_SETTLE_BAND = 1e-3  # [m]

#: order of the metric arrays in RunEpisode responses
METRIC_NAMES = ('rms_error', 'max_error', 'steady_state_error', 'steady_state_rms_error',
                'steady_state_max_error', 'max_abs_u', 'saturation_fraction', 'tv_u_per_s', 'tv_u_per_s_ss',
                'settling_time', 'objective_error', 'objective_effort', 'steady_state_max_abs_u',
                'steady_state_saturation_fraction')


def _rsum(a: np.ndarray) -> np.ndarray:
    """Row sums of a 2-D array, summed in order: the same bits whatever the batch size or layout."""
    if a.shape[1] == 0:
        return np.zeros(a.shape[0])
    return np.cumsum(a, axis=1)[:, -1]


def _rmean(a: np.ndarray) -> np.ndarray:
    return _rsum(a) / max(a.shape[1], 1)


def sample_indices(t: np.ndarray, sample_period: float = SAMPLE_PERIOD) -> np.ndarray:
    """Indices of the samples t[0] + sample_period, t[0] + 2 sample_period, ... <= t[-1] (uniform t)."""
    t = np.asarray(t, dtype=float)
    if t.ndim != 1 or t.size < 2:
        raise ValueError('t must be a 1-D time base with at least two samples')
    if not sample_period > 0:
        raise ValueError(f'sample_period must be > 0 (got {sample_period})')
    dt = float(t[1] - t[0])
    stride = sample_period / dt
    if abs(stride - round(stride)) > 1e-6 * stride or round(stride) < 1:
        raise ValueError(f'sample period {sample_period:g} s is not a multiple of the trace tick {dt:g} s')
    stride = int(round(stride))
    return np.arange(stride, t.size, stride)


def _objective_parts(t: np.ndarray, e: np.ndarray, v: np.ndarray, gamma1: float, gamma2: float,
                     sample_period: float) -> tuple[np.ndarray, np.ndarray]:
    """The two sums of eq. (5.1) over the 0.01 s samples, G1 sum e1^2 and G2 sum u^2, of 2-D (N, n) rows.

    The one place the equation is written: :func:`objective` and :func:`metrics` both call it."""
    idx = sample_indices(t, sample_period)
    es, us = e[:, idx], v[:, idx]
    return gamma1 * _rsum(es * es), gamma2 * _rsum(us * us)


def _total(err: np.ndarray, eff: np.ndarray) -> np.ndarray:
    """Objective = error part + effort part; +inf for a non-finite episode (a diverged simulation)."""
    obj = err + eff
    return np.where(np.isfinite(obj), obj, np.inf)


def objective(t: np.ndarray, e1: np.ndarray, u: np.ndarray, gamma1: float = 1.0, gamma2: float = 1.0,
              sample_period: float = SAMPLE_PERIOD) -> np.ndarray:
    """Eq. (5.1): sum over the 0.01 s samples of G1 e1^2 + G2 u^2; +inf for a non-finite episode."""
    e1 = np.asarray(e1, dtype=float)
    lead = e1.shape[:-1]
    n = e1.shape[-1]  # always 2-D below: a row sums the same alone or in a batch
    err, eff = _objective_parts(t, e1.reshape(-1, n), np.asarray(u, dtype=float).reshape(-1, n),
                                gamma1, gamma2, sample_period)
    return _total(err, eff).reshape(lead)


def metrics(t: np.ndarray, e1: np.ndarray, u: np.ndarray, *, r: np.ndarray | None = None,
            saturated: np.ndarray | None = None, current_limit: float | None = None,
            steady_fraction: float = STEADY_FRACTION, settle_band: float | None = None,
            gamma1: float = 1.0, gamma2: float = 1.0, sample_period: float = SAMPLE_PERIOD
            ) -> dict[str, np.ndarray]:
    """All metrics of the module docstring (+ ``objective``), each of shape () or (N,)."""
    t = np.asarray(t, dtype=float)
    e = np.asarray(e1, dtype=float)
    v = np.asarray(u, dtype=float)
    if e.shape != v.shape or e.shape[-1] != t.size:
        raise ValueError(f'e1 {e.shape} and u {v.shape} must match and end with len(t) = {t.size}')
    if not 0.0 < steady_fraction <= 1.0:
        raise ValueError(f'steady_fraction must be in (0, 1] (got {steady_fraction})')
    lead = e.shape[:-1]
    e = e.reshape(-1, t.size)  # always 2-D: a row gives the same numbers alone or in a batch
    v = v.reshape(-1, t.size)
    if saturated is not None:
        saturated = np.asarray(saturated, dtype=bool).reshape(-1, t.size)
    n = t.size
    dt = float(t[1] - t[0])
    duration = float(t[-1] - t[0])
    ss0 = min(n - 2, int(np.floor(n * (1.0 - steady_fraction))))
    ess, uss = e[..., ss0:], v[..., ss0:]
    ae = np.abs(e)
    out: dict[str, np.ndarray] = {}
    out['objective_error'], out['objective_effort'] = _objective_parts(t, e, v, gamma1, gamma2, sample_period)
    out['objective'] = _total(out['objective_error'], out['objective_effort'])
    out['rms_error'] = np.sqrt(_rmean(e * e))
    out['max_error'] = ae.max(axis=-1)
    out['steady_state_error'] = _rmean(np.abs(ess))
    out['steady_state_rms_error'] = np.sqrt(_rmean(ess * ess))
    out['steady_state_max_error'] = np.abs(ess).max(axis=-1)
    out['max_abs_u'] = np.abs(v).max(axis=-1)
    if saturated is not None:
        sat = np.asarray(saturated, dtype=bool)
    elif current_limit is not None and current_limit > 0:
        sat = np.abs(v) >= current_limit * (1.0 - 1e-12)
    else:
        sat = np.zeros(v.shape, dtype=bool)
    out['saturation_fraction'] = np.count_nonzero(sat, axis=-1) / sat.shape[-1]
    out['steady_state_max_abs_u'] = np.abs(uss).max(axis=-1)
    out['steady_state_saturation_fraction'] = np.count_nonzero(sat[..., ss0:], axis=-1) / (n - ss0)
    out['tv_u_per_s'] = _rsum(np.abs(np.diff(v, axis=-1))) / max(duration, dt)
    out['tv_u_per_s_ss'] = _rsum(np.abs(np.diff(uss, axis=-1))) / max((uss.shape[-1] - 1) * dt, dt)
    if settle_band is None:
        span = np.zeros(e.shape[0])
        if r is not None and np.size(r):
            # the reference's excursion from where the output started (a step from rest at t = 0 has
            # ptp(r) = 0) and its own range, whichever is larger
            rr = np.asarray(r, dtype=float).reshape(-1, t.size)
            span = np.maximum(np.abs(rr - (rr[:, :1] + e[:, :1])).max(axis=-1), np.ptp(rr, axis=-1))
        band = np.maximum(0.02 * span, MIN_SETTLE_BAND)
    else:
        band = np.broadcast_to(np.asarray(settle_band, dtype=float), e.shape[:1])
    outside = ~(ae <= band[:, None])  # NaN counts as outside
    any_out = outside.any(axis=-1)
    last_out = n - 1 - np.argmax(outside[..., ::-1], axis=-1)
    settle = np.where(any_out, t[np.minimum(last_out + 1, n - 1)] - t[0], 0.0)
    settle = np.where(outside[..., -1], np.nan, settle)
    out['settling_time'] = settle.astype(float)
    finite = np.isfinite(e).all(axis=-1) & np.isfinite(v).all(axis=-1)
    for k in out:
        if k != 'objective':
            out[k] = np.where(finite, out[k], np.nan)
        out[k] = out[k].reshape(lead)
    return out


def score_traces(traces, gamma1: float = 1.0, gamma2: float = 1.0, **kw) -> dict[str, np.ndarray]:
    """Score ``ehss_controller.closed_loop.Traces`` (duck-typed: t, e1, u, r, saturated, current_limit)."""
    return metrics(traces.t, traces.e1, traces.u, r=traces.r, saturated=traces.saturated,
                   current_limit=traces.current_limit, gamma1=gamma1, gamma2=gamma2, **kw)

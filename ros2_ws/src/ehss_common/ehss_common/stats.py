"""Fixed-size sample rings with percentiles (pure numpy): loop period errors, per-tick latencies.

A ``Ring`` keeps the last ``size`` samples in a preallocated array (written through once at
construction, so its pages are resident from the start: a lazily mapped ``np.zeros`` ring grew RSS by
0.4 MB a minute in a soak and looked like a leak). ``add`` is O(1) and allocation-free; ``percentiles``
reads the samples added since a mark (e.g. the previous diagnostics report) or all kept ones.
"""
from __future__ import annotations

import math

import numpy as np


class Ring:
    """The last ``size`` float samples, their count, the maximum ever added."""

    def __init__(self, size: int = 600_000) -> None:
        self.size = int(size)
        self.data = np.full(self.size, 0.0)
        self.n = 0
        self.max = -math.inf
        self.mark = 0

    def add(self, v: float) -> None:
        self.data[self.n % self.size] = v
        self.n += 1
        if v > self.max:
            self.max = v

    def clear(self) -> None:
        self.n = 0
        self.max = -math.inf
        self.mark = 0

    def values(self, since: int = 0) -> np.ndarray:
        lo = max(since, self.n - self.size)
        if self.n <= lo:
            return np.empty(0)
        return self.data[np.arange(lo, self.n) % self.size]

    def percentiles(self, qs=(50, 99), since: int = 0, absolute: bool = False) -> list[float]:
        """Percentiles ``qs`` and the maximum of the samples since ``since`` (NaN when there are none)."""
        a = self.values(since)
        if a.size == 0:
            return [math.nan] * (len(qs) + 1)
        if absolute:
            a = np.abs(a)
        return [float(v) for v in np.percentile(a, qs)] + [float(a.max())]

    def summary(self, scale: float = 1.0, since: int = 0, absolute: bool = False) -> dict[str, float]:
        """{'p50', 'p99', 'max', 'n'} scaled (e.g. 1e-3 for ns -> us)."""
        p50, p99, mx = self.percentiles((50, 99), since, absolute)
        return {'p50': p50 * scale, 'p99': p99 * scale, 'max': mx * scale, 'n': self.n - max(since, 0)}

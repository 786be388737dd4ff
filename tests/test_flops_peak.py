"""The FMA peak kernels of ``bench tuner`` (benchmarks/flops_peak.py) compute their recurrences and the
SIMD one is packed. No timing."""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pytest


def test_peak_kernels_compute_their_recurrences():
    sys.path.insert(0, str(Path(__file__).resolve().parents[1] / 'benchmarks'))
    import flops_peak
    a, b, n = 1e-3, 0.5, 7
    xs = [a + i for i in range(10)]
    for _ in range(n):
        xs = [x * b + a for x in xs]
    assert flops_peak.fma_scalar(n, a, b) == pytest.approx(sum(xs), rel=1e-14)
    acc = np.ones(flops_peak.WIDTH)
    x = 1.0
    for _ in range(n * flops_peak.DEPTH):
        x = x * b + a
    assert flops_peak.fma_simd(n, acc, a, b) == pytest.approx(flops_peak.WIDTH * x, rel=1e-14)
    assert flops_peak.fma_simd_cores(n, np.ones((2, flops_peak.WIDTH)), a, b) == pytest.approx(
        2 * flops_peak.WIDTH * x, rel=1e-14)
    kinds = flops_peak._fma_kinds(flops_peak.fma_simd)
    assert kinds['ymm'] + kinds['zmm'] + kinds['xmm'] > 0  # the SIMD kernel really is packed

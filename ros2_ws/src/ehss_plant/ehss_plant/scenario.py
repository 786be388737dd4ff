"""Scenario random streams for the plant (pure, no rclpy).

``draw_streams(params, n_ticks, seed) -> Streams`` draws, up front from
``numpy.random.default_rng(seed)``, everything random an episode needs:

- ``d_rand`` (n_ticks,) [m/s]: the bounded random disturbance sample held over each tick, uniform in
  [-dist_amplitude, +dist_amplitude], a new value every ``1/dist_freq`` s (every tick when
  ``dist_freq`` = 0); all zeros unless ``params.disturbance == 'random'``.
- ``noise`` (n_ticks + 1, 3): standard normal draws for (position, velocity, pressure) of each published
  sample k = 0..n_ticks; ``model.measure`` scales them by the per-channel std.

Streams are prefix-consistent: values are generated in fixed blocks of ``BLOCK`` entries, block b of
stream s from ``default_rng(SeedSequence([seed, s, b]))``, so ``draw_streams(p, n, seed)`` is a prefix of
``draw_streams(p, m > n, seed)`` and ``draw_streams(p, n, seed, start=k)`` gives the rows from tick k on.
A node running an open-ended number of ticks (``StreamCursor``) therefore sees exactly the values a
batch run of any length sees. The two streams are independent, so switching one feature on does not
change the other. Same seed -> identical arrays.
"""
from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from .model import PlantParams, run_ticks

BLOCK = 4096
_STREAM_DIST = 1
_STREAM_NOISE = 2


@dataclass(frozen=True)
class Streams:
    """Pre-drawn random streams of one episode (rows start .. start + n)."""

    d_rand: np.ndarray  # (n,) random disturbance per tick [m/s]
    noise: np.ndarray   # (n+1, 3) standard normal sensor-noise draws


def _block_rng(seed: int, stream: int, b: int) -> np.random.Generator:
    return np.random.default_rng(np.random.SeedSequence([int(seed) & 0xFFFFFFFFFFFFFFFF, stream, b]))


def _uniform_samples(seed: int, j0: int, j1: int) -> np.ndarray:
    """Uniform [-1, 1) samples j0..j1-1 of the disturbance stream."""
    out = np.empty(j1 - j0)
    j = j0
    while j < j1:
        b, off = divmod(j, BLOCK)
        blk = _block_rng(seed, _STREAM_DIST, b).uniform(-1.0, 1.0, BLOCK)
        m = min(BLOCK - off, j1 - j)
        out[j - j0:j - j0 + m] = blk[off:off + m]
        j += m
    return out


def _normal_rows(seed: int, k0: int, k1: int) -> np.ndarray:
    """Standard normal rows k0..k1-1 (3 columns) of the noise stream."""
    out = np.empty((k1 - k0, 3))
    k = k0
    while k < k1:
        b, off = divmod(k, BLOCK)
        blk = _block_rng(seed, _STREAM_NOISE, b).standard_normal((BLOCK, 3))
        m = min(BLOCK - off, k1 - k)
        out[k - k0:k - k0 + m] = blk[off:off + m]
        k += m
    return out


def disturbance_hold(params: PlantParams) -> int:
    """Ticks each random disturbance sample is held (1/dist_freq s; 1 when dist_freq = 0)."""
    if params.dist_freq <= 0.0:
        return 1
    return max(1, int(round(1.0 / (params.dist_freq * params.dt))))


def random_disturbance_on(params: PlantParams) -> bool:
    """True when the scenario has a non-zero random disturbance."""
    return params.disturbance == 'random' and params.dist_amplitude != 0.0


def noise_on(params: PlantParams) -> bool:
    """True when any sensor-noise std is positive."""
    return params.noise_position > 0 or params.noise_velocity > 0 or params.noise_pressure > 0


def draw_streams(params: PlantParams, n_ticks: int, seed: int, start: int = 0) -> Streams:
    """Draw the random disturbance (ticks start..start+n-1) and sensor noise (samples start..start+n)."""
    d_rand = np.zeros(n_ticks, dtype=np.float64)
    if random_disturbance_on(params) and n_ticks > 0:
        hold = disturbance_hold(params)
        k = np.arange(start, start + n_ticks)
        j = k // hold
        samples = _uniform_samples(seed, int(j[0]), int(j[-1]) + 1)
        d_rand[:] = params.dist_amplitude * samples[j - j[0]]
    if noise_on(params):
        noise = _normal_rows(seed, start, start + n_ticks + 1)
    else:
        noise = np.zeros((n_ticks + 1, 3), dtype=np.float64)
    return Streams(d_rand=d_rand, noise=noise)


class StreamCursor:
    """Per-tick access to the same streams for a node running an open-ended number of ticks."""

    def __init__(self, params: PlantParams, seed: int) -> None:
        self._params = params
        self._seed = int(seed)
        self._block_start = -1
        self._cache: Streams | None = None

    def _ensure(self, k: int) -> int:
        b0 = (k // BLOCK) * BLOCK
        if self._cache is None or b0 != self._block_start:
            self._cache = draw_streams(self._params, BLOCK, self._seed, start=b0)
            self._block_start = b0
        return k - b0

    def d_rand(self, k: int) -> float:
        """Random disturbance sample held over tick k [m/s]."""
        i = self._ensure(k)
        return float(self._cache.d_rand[i])

    def noise(self, k: int) -> np.ndarray:
        """Standard normal noise draws (3,) for sample k."""
        i = self._ensure(k)
        return self._cache.noise[i]


# ----------------------------------------------------------------------------------------------
# Python conveniences
# ----------------------------------------------------------------------------------------------
def simulate_open_loop(u: Callable[[float], float] | np.ndarray, duration: float,
                       params: PlantParams | None = None, seed: int | None = None,
                       x0: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Open-loop run for ``duration`` [s]; ``u`` is a function of t [s] (sampled at tick starts) or an
    array of per-tick commands [A]. Returns (t (n+1,), X (n+1, 4))."""
    params = params or PlantParams()
    p = params.pack()
    n = int(round(duration / params.dt))
    t = np.arange(n + 1) * params.dt
    if callable(u):
        U = np.array([float(u(tk)) for tk in t[:-1]], dtype=np.float64)
    else:
        U = np.asarray(u, dtype=np.float64)
        if U.shape != (n,):
            raise ValueError(f'u must have {n} entries, got shape {U.shape}')
    streams = draw_streams(params, n, params.seed if seed is None else seed)
    x0 = params.initial_state() if x0 is None else np.asarray(x0, dtype=np.float64)
    return t, run_ticks(x0, U, 0.0, p, streams.d_rand)

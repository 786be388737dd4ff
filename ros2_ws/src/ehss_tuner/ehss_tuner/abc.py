"""Artificial Bee Colony optimiser (Karaboga 2005/2007), pure numpy, with an ask/tell interface.

Canonical algorithm (defaults):

- ``SN = colony_size // 2`` food sources, initialised uniformly in the bounds (SN evaluations);
- employed phase: every source i tries ``v_ij = x_ij + phi (x_ij - x_kj)`` on one random dimension j,
  with a random neighbour k != i and ``phi ~ U[-1, 1]``; the moved coordinate is clipped to its bounds;
  greedy selection keeps the better of x_i and v_i and counts failures in ``trial[i]``;
- onlooker phase: SN onlookers choose sources by roulette on ``fit = 1/(1+f)`` (f >= 0) or ``1+|f|``
  (f < 0) and make the same move + greedy selection;
- scout phase: the source with the largest trial counter is re-initialised at random if that counter
  reached ``limit`` (default ``SN * D``) -- at most one scout per cycle.

Options: ``variant='gabc'`` adds the gbest-guided term ``psi (y_j - x_ij)``, ``psi ~ U[0, C]``, C = 1.5
(Zhu & Kwong 2010); ``phi_paper=True`` draws ``phi ~ U[0, 1]`` as printed in the paper's eq. (4.1);
``log_scale`` searches chosen dimensions in log10 (gains spanning decades).

Phases are *synchronous*: all moves of a phase are drawn from the positions at the start of the phase, so
the whole phase can be evaluated as one batch (one ``ask()`` -> one ``tell()``).  Onlooker results for
the same source are applied in order, exactly as the sequential algorithm would for those candidates.
Every evaluation counts against the strict budget ``max_evaluations`` (initialisation and scouts too);
a phase that would exceed it is truncated.  Same seed -> same run, bit for bit.
"""

from __future__ import annotations

import csv
import json
import math
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numba
import numpy as np

__all__ = ['ABC', 'ABCResult', 'CycleRecord', 'minimize', 'fitness']

PHASES = ('init', 'employed', 'onlooker', 'scout', 'done')


def fitness(f: np.ndarray) -> np.ndarray:
    """Karaboga's fitness: ``1/(1+f)`` for f >= 0, ``1+|f|`` for f < 0 (+inf -> 0)."""
    f = np.asarray(f, dtype=float)
    a = np.abs(f)
    return np.where(f >= 0.0, 1.0 / (1.0 + a), 1.0 + a)


@numba.njit(cache=True)
def _moves_kernel(X, idx, u, zlo, zhi, best_z, phi_paper, gabc_c):  # pragma: no cover - jitted
    """Neighbour moves of sources ``idx``: one dimension each, clipped (u holds 3 or 4 draws per move)."""
    m = idx.shape[0]
    sn, d = X.shape
    Z = np.empty((m, d))
    for n in range(m):
        i = idx[n]
        for c in range(d):
            Z[n, c] = X[i, c]
        j = int(u[n] * d)
        k = int(u[m + n] * (sn - 1))
        if k >= i:
            k += 1
        phi = u[2 * m + n] if phi_paper else 2.0 * u[2 * m + n] - 1.0
        xij = X[i, j]
        v = xij + phi * (xij - X[k, j])
        if gabc_c > 0.0:
            v += gabc_c * u[3 * m + n] * (best_z[j] - xij)
        if v < zlo[j]:
            v = zlo[j]
        elif v > zhi[j]:
            v = zhi[j]
        Z[n, j] = v
    return Z


@numba.njit(cache=True)
def _greedy_kernel(X, f, trial, idx, Z, fz):  # pragma: no cover - jitted
    """Greedy selection in candidate order: keep the better of source and candidate, count failures."""
    for n in range(idx.shape[0]):
        i = idx[n]
        if fz[n] < f[i]:
            f[i] = fz[n]
            for c in range(X.shape[1]):
                X[i, c] = Z[n, c]
            trial[i] = 0
        else:
            trial[i] += 1


def _check_box(lower, upper, log_scale) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(lower, upper, log flags) as arrays; ValueError with the reason for an unusable box."""
    lo = np.asarray(lower, dtype=float).ravel()
    hi = np.asarray(upper, dtype=float).ravel()
    if lo.size == 0 or lo.shape != hi.shape:
        raise ValueError(f'lower and upper must be non-empty, equal length (got {lo.size}, {hi.size})')
    if not (np.all(np.isfinite(lo)) and np.all(np.isfinite(hi))):
        raise ValueError('bounds must be finite')
    if np.any(hi <= lo):
        bad = np.flatnonzero(hi <= lo).tolist()
        raise ValueError(f'upper must be > lower in every dimension (empty or inverted at {bad})')
    d = lo.size
    logs = np.zeros(d, dtype=bool) if log_scale is None or len(log_scale) == 0 else np.asarray(
        log_scale, dtype=bool).ravel()
    if logs.size != d:
        raise ValueError(f'log_scale must have {d} entries (got {logs.size})')
    if np.any(logs & (lo <= 0.0)):
        raise ValueError('log-scale dimensions need lower > 0')
    return lo, hi, logs


def _check_options(colony_size, variant, max_cycles, max_evaluations, limit, patience, gabc_c) -> None:
    """ValueError with the reason for an unusable option of :class:`ABC`."""
    checks = (
        (int(colony_size) < 4, f'colony_size must be >= 4 (two food sources); got {colony_size}'),
        (variant not in ('abc', 'gabc'), f"variant must be 'abc' or 'gabc' (got {variant!r})"),
        (max_cycles is not None and int(max_cycles) < 1,
         f'max_cycles must be >= 1 or None (got {max_cycles})'),
        (max_cycles is None and not max_evaluations, 'give max_cycles or max_evaluations (or both)'),
        (limit is not None and int(limit) < 0, f'limit must be >= 0 (got {limit})'),
        (patience is not None and int(patience) < 1, f'patience must be >= 1 (got {patience})'),
        (not gabc_c >= 0.0, f'gabc_c must be >= 0 (got {gabc_c})'),
    )
    for bad, why in checks:
        if bad:
            raise ValueError(why)


@dataclass
class CycleRecord:
    """State after one full cycle (employed + onlooker + scout)."""

    cycle: int
    evaluations: int
    best_f: float
    best_x: list[float]
    mean_f: float
    scouts: int


@dataclass
class ABCResult:
    """Outcome of a run: best point (natural units), its value, counts and the per-cycle history."""

    x: np.ndarray
    f: float
    evaluations: int
    cycles: int
    stop_reason: str
    history: list[CycleRecord] = field(default_factory=list)

    def to_dict(self) -> dict:
        """JSON-ready dictionary."""
        return {
            'x': [float(v) for v in self.x],
            'f': float(self.f),
            'evaluations': int(self.evaluations),
            'cycles': int(self.cycles),
            'stop_reason': self.stop_reason,
            'history': [asdict(h) for h in self.history],
        }


class ABC:
    """Artificial Bee Colony minimiser over a box, driven by ``ask()``/``tell()`` or :meth:`run`.

    Parameters
    ----------
    lower, upper : bounds per dimension (natural units; for log dimensions both must be > 0).
    seed : an int or a ``numpy.random.Generator`` (required: runs are reproducible bit for bit).
    colony_size : number of bees; food sources = colony_size // 2 (>= 2 sources).
    limit : abandonment limit; ``None`` or 0 -> ``SN * D``.
    max_cycles : cycle limit (``None``: unlimited, then ``max_evaluations`` is required).
    max_evaluations : strict budget; ``None`` -> ``SN * (2 * max_cycles + 1) + max_cycles``.
    log_scale : per-dimension flags; those dimensions are searched in log10.
    variant : ``'abc'`` (canonical) or ``'gabc'`` (gbest-guided, ``C = gabc_c``).
    phi_paper : draw phi from U[0, 1] (paper eq. 4.1) instead of U[-1, 1].
    target : stop as soon as the best value is <= target.
    patience : stop after this many cycles without an improvement larger than ``min_delta``.
    """

    def __init__(
        self,
        lower: Sequence[float],
        upper: Sequence[float],
        *,
        seed: int | np.random.Generator,
        colony_size: int = 50,
        limit: int | None = None,
        max_cycles: int | None = 100,
        max_evaluations: int | None = None,
        log_scale: Sequence[bool] | None = None,
        variant: str = 'abc',
        gabc_c: float = 1.5,
        phi_paper: bool = False,
        target: float | None = None,
        patience: int | None = None,
        min_delta: float = 0.0,
    ) -> None:
        lo, hi, logs = _check_box(lower, upper, log_scale)
        _check_options(colony_size, variant, max_cycles, max_evaluations, limit, patience, gabc_c)
        d = lo.size

        self.dim = d
        self.sn = int(colony_size) // 2
        self.colony_size = int(colony_size)
        self.limit = int(limit) if limit else self.sn * d
        self.max_cycles = None if max_cycles is None else int(max_cycles)
        if max_evaluations is None or int(max_evaluations) == 0:
            if self.max_cycles is None:
                raise ValueError('max_evaluations must be > 0 when max_cycles is None')
            max_evaluations = self.sn * (2 * self.max_cycles + 1) + self.max_cycles
        if int(max_evaluations) < 1:
            raise ValueError(f'max_evaluations must be >= 1 (got {max_evaluations})')
        self.max_evaluations = int(max_evaluations)
        self.log_scale = logs
        self.lower = lo
        self.upper = hi
        self._zlo = np.where(logs, np.log10(np.where(logs, lo, 1.0)), lo)
        self._zhi = np.where(logs, np.log10(np.where(logs, hi, 1.0)), hi)
        self._zspan = self._zhi - self._zlo
        self.variant = variant
        self.gabc_c = float(gabc_c)
        self.phi_paper = bool(phi_paper)
        self.target = None if target is None else float(target)
        self.patience = None if patience is None else int(patience)
        self.min_delta = float(min_delta)
        self.rng = seed if isinstance(seed, np.random.Generator) else np.random.default_rng(seed)

        self._any_log = bool(np.any(logs))
        self._ubuf = np.empty(0)  # block of U[0,1) draws, consumed in order (fewer Generator calls)
        self._upos = 0
        self._X = np.empty((self.sn, d))  # food sources, search (z) space
        self._f = np.full(self.sn, np.inf)
        self._trial = np.zeros(self.sn, dtype=np.int64)
        self.evaluations = 0
        self.cycle = 0
        self.best_z = np.full(d, np.nan)
        self.best_f = math.inf
        self.history: list[CycleRecord] = []
        self.stop_reason = ''
        self._phase = 'init'
        self._pending: tuple[np.ndarray, np.ndarray] | None = None  # (source indices, candidates z)
        self._scouts_this_cycle = 0
        self._last_improve_cycle = 0
        self._best_at_last_improve = math.inf
        self._stop_requested = ''

    # ------------------------------------------------------------------ coordinates
    def to_natural(self, z: np.ndarray) -> np.ndarray:
        """Map search coordinates to natural units (10**z on log dimensions)."""
        z = np.array(z, dtype=float, copy=True)
        if self._any_log:  # only the log dimensions: 10**z of a linear one may overflow
            z[..., self.log_scale] = 10.0 ** z[..., self.log_scale]
        return z

    def to_search(self, x: np.ndarray) -> np.ndarray:
        """Map natural units to search coordinates (log10 on log dimensions)."""
        x = np.array(x, dtype=float, copy=True)
        if self._any_log:
            x[..., self.log_scale] = np.log10(x[..., self.log_scale])
        return x

    # ------------------------------------------------------------------ state
    @property
    def phase(self) -> str:
        """Current phase: init, employed, onlooker, scout or done."""
        return self._phase

    @property
    def done(self) -> bool:
        """True when the run has stopped (budget, cycles, target, patience or :meth:`stop`)."""
        return self._phase == 'done'

    @property
    def best_x(self) -> np.ndarray:
        """Best point found so far, natural units."""
        return self.to_natural(self.best_z)

    @property
    def remaining(self) -> int:
        """Evaluations left in the budget."""
        return self.max_evaluations - self.evaluations

    @property
    def food_sources(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Copies of (positions in natural units, values, trial counters)."""
        return self.to_natural(self._X), self._f.copy(), self._trial.copy()

    def stop(self, reason: str = 'stopped') -> None:
        """End the run now (e.g. cancel); a pending, not yet told batch is dropped and not counted."""
        self._stop_requested = reason or 'stopped'
        self._finish(self._stop_requested)

    # ------------------------------------------------------------------ ask / tell
    def ask(self) -> np.ndarray:
        """Candidates (natural units, shape (m, D)) of the current phase; (0, D) when done.

        Calling ask() again before tell() returns the same pending batch.
        """
        if self._pending is not None:
            return self.to_natural(self._pending[1])
        while True:
            if self._phase == 'done':
                return np.empty((0, self.dim))
            idx, z = self._make_phase()
            if z.shape[0] == 0:  # scout phase without a scout: close the cycle
                self._end_cycle()
                continue
            m = min(z.shape[0], self.remaining)
            idx, z = idx[:m], z[:m]
            self._pending = (idx, z)
            return self.to_natural(z)

    def tell(self, values: Sequence[float] | np.ndarray) -> None:
        """Report the objective values of the last ask() batch (NaN counts as +inf)."""
        if self._pending is None:
            raise RuntimeError('tell() without a pending ask()')
        idx, z = self._pending
        f = np.asarray(values, dtype=float).ravel()
        if f.shape[0] != z.shape[0]:
            raise ValueError(f'expected {z.shape[0]} values, got {f.shape[0]}')
        f = np.fmin(f, np.inf)  # NaN -> +inf
        self._pending = None
        self.evaluations += f.shape[0]
        k = int(np.argmin(f))
        if f[k] < self.best_f:
            self.best_f = float(f[k])
            self.best_z = z[k].copy()
        self._apply(idx, z, f)
        if self._phase != 'done':
            self._check_stop()

    def _apply(self, idx: np.ndarray, z: np.ndarray, f: np.ndarray) -> None:
        """Apply the told batch of the current phase and move to the next phase."""
        phase = self._phase
        if phase == 'init':
            n = z.shape[0]  # fewer than SN when the budget ended inside initialisation
            self._X, self._f, self._trial = z.copy(), f.copy(), np.zeros(n, dtype=np.int64)
            self._phase = 'employed'
        elif phase in ('employed', 'onlooker'):
            _greedy_kernel(self._X, self._f, self._trial, idx, z, f)
            self._phase = 'onlooker' if phase == 'employed' else 'scout'
        elif phase == 'scout':
            i = int(idx[0])
            self._X[i] = z[0]
            self._f[i] = f[0]
            self._trial[i] = 0
            self._scouts_this_cycle += 1
            self._end_cycle()

    def _check_stop(self) -> None:
        if self._stop_requested:
            self._finish(self._stop_requested)
        elif self.target is not None and self.best_f <= self.target:
            self._finish('target')
        elif self.remaining <= 0:
            if self._phase == 'scout':  # the cycle's moves are complete: record it
                self._end_cycle()
            self._finish('max_evaluations')

    # ------------------------------------------------------------------ internals
    _UBLOCK = 8192

    def _uniform(self, n: int) -> np.ndarray:
        """Next ``n`` U[0,1) numbers of this run's stream (drawn from the Generator in blocks)."""
        pos = self._upos
        if pos + n > self._ubuf.shape[0]:
            self._ubuf = np.concatenate((self._ubuf[pos:], self.rng.random(max(self._UBLOCK, n))))
            pos = 0
        self._upos = pos + n
        return self._ubuf[pos: pos + n]

    def _make_phase(self) -> tuple[np.ndarray, np.ndarray]:
        sn, d = self._X.shape[0], self.dim
        if self._phase == 'init':
            n = min(self.sn, self.remaining)
            z = self._zlo + self._zspan * self._uniform(n * d).reshape(n, d)
            return np.arange(n), z
        if sn < 2:  # budget cut initialisation to one source: nothing to move against
            self._finish('max_evaluations')
            return np.empty(0, dtype=np.int64), np.empty((0, d))
        if self._phase == 'employed':
            idx = np.arange(sn)
            return idx, self._moves(idx)
        if self._phase == 'onlooker':
            cdf = np.cumsum(fitness(self._f))
            if not cdf[-1] > 0.0:  # every source non-finite: uniform choice
                cdf = np.arange(1.0, sn + 1.0)
            idx = np.searchsorted(cdf, self._uniform(sn) * cdf[-1], side='right')
            np.minimum(idx, sn - 1, out=idx)
            return idx, self._moves(idx)
        # scout
        i = int(np.argmax(self._trial))
        if self._trial[i] >= self.limit:
            z = self._zlo + self._zspan * self._uniform(d).reshape(1, d)
            return np.array([i]), z
        return np.empty(0, dtype=np.int64), np.empty((0, d))

    def _moves(self, idx: np.ndarray) -> np.ndarray:
        """One-dimension neighbour moves for sources ``idx`` (positions at the start of the phase)."""
        gabc = self.variant == 'gabc'
        u = self._uniform((4 if gabc else 3) * idx.shape[0])
        return _moves_kernel(self._X, idx, u, self._zlo, self._zhi, self.best_z, self.phi_paper,
                             self.gabc_c if gabc else 0.0)

    def _end_cycle(self) -> None:
        self.cycle += 1
        rec = CycleRecord(
            cycle=self.cycle,
            evaluations=self.evaluations,
            best_f=float(self.best_f),
            best_x=self.best_x.tolist(),
            mean_f=float(np.add.reduce(self._f)) / self._f.shape[0],
            scouts=self._scouts_this_cycle,
        )
        self.history.append(rec)
        self._scouts_this_cycle = 0
        if self.best_f < self._best_at_last_improve - self.min_delta:
            self._best_at_last_improve = self.best_f
            self._last_improve_cycle = self.cycle
        self._phase = 'employed'
        if self.max_cycles is not None and self.cycle >= self.max_cycles:
            self._finish('max_cycles')
        elif self.patience is not None and self.cycle - self._last_improve_cycle >= self.patience:
            self._finish('patience')
        if self._cycle_hook is not None and self._cycle_hook(rec) and self._phase != 'done':
            self._finish('callback')

    _cycle_hook: Callable[[CycleRecord], object] | None = None

    def _finish(self, reason: str) -> None:
        if self._phase != 'done':
            self._phase = 'done'
            self.stop_reason = reason
            self._pending = None

    # ------------------------------------------------------------------ driver
    def result(self) -> ABCResult:
        """Current result (best so far if the run has not finished)."""
        return ABCResult(self.best_x, float(self.best_f), self.evaluations, self.cycle,
                         self.stop_reason, list(self.history))

    def run(
        self,
        func: Callable[[np.ndarray], np.ndarray] | Callable[[np.ndarray], float],
        *,
        batch: bool = True,
        callback: Callable[[CycleRecord], object] | None = None,
        cancel: Callable[[], bool] | None = None,
    ) -> ABCResult:
        """Minimise ``func`` until a stop criterion holds.

        ``batch=True``: ``func(X)`` gets a whole phase, shape (m, D), and returns m values.
        ``batch=False``: ``func(x)`` gets one point, shape (D,), and returns a float.
        ``callback(record)`` is called after every cycle; a truthy return stops the run.
        ``cancel()`` is checked before every phase; true ends the run with ``stop_reason = 'cancelled'``
        (an evaluator that is cancelled inside a phase raises; call :meth:`stop` and :meth:`result` then).
        """
        self._cycle_hook = callback
        try:
            while not self.done:
                if cancel is not None and cancel():
                    self.stop('cancelled')
                    break
                X = self.ask()
                if X.shape[0] == 0:
                    break
                if batch:
                    vals = np.asarray(func(X), dtype=float).ravel()
                else:
                    vals = np.fromiter((func(x) for x in X), dtype=float, count=X.shape[0])
                self.tell(vals)
        finally:
            self._cycle_hook = None
        if not self.stop_reason:
            self.stop_reason = 'max_evaluations'
        return self.result()

    # ------------------------------------------------------------------ history files
    def save_history(self, path: str | Path, names: Sequence[str] | None = None) -> Path:
        """Write the per-cycle history as JSON (``.json``) or CSV (any other suffix)."""
        return save_history(self.result(), path, names)


def save_history(result: ABCResult, path: str | Path, names: Sequence[str] | None = None) -> Path:
    """Write ``result.history`` to ``path``: JSON (whole result) for ``.json``, else CSV (one row a cycle)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    dim = len(result.x)
    names = list(names) if names is not None else [f'x{i}' for i in range(dim)]
    if path.suffix == '.json':
        data = result.to_dict()
        data['names'] = names
        path.write_text(json.dumps(data, indent=1, allow_nan=True) + '\n')
        return path
    with path.open('w', newline='') as fh:
        w = csv.writer(fh)
        w.writerow(['cycle', 'evaluations', 'best_f', 'mean_f', 'scouts'] + names)
        for h in result.history:
            w.writerow([h.cycle, h.evaluations, repr(h.best_f), repr(h.mean_f), h.scouts]
                       + [repr(v) for v in h.best_x])
    return path


def minimize(
    func: Callable[[np.ndarray], np.ndarray],
    lower: Sequence[float],
    upper: Sequence[float],
    *,
    seed: int | np.random.Generator,
    batch: bool = True,
    callback: Callable[[CycleRecord], object] | None = None,
    cancel: Callable[[], bool] | None = None,
    **options,
) -> ABCResult:
    """Convenience wrapper: ``ABC(lower, upper, seed=seed, **options).run(func, ...)``."""
    return ABC(lower, upper, seed=seed, **options).run(func, batch=batch, callback=callback, cancel=cancel)

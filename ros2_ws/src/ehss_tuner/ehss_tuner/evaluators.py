"""Evaluators (pure core): candidate gains -> objective of eq. (5.1) (+ metrics).

- :class:`ModelEvaluator` (``model``): the plant and control-law kernels themselves, through
  ``ehss_controller.closed_loop.simulate_batch`` -- a whole ABC phase is one batch, cut into chunks of
  bounded memory (:data:`CHUNK_BYTES`; the cancel check runs between chunks).  Parallelism:
  ``parallel='threads'`` (default) runs each chunk in one numba kernel whose ``prange`` spreads the
  episodes over the cores; ``'processes'`` splits the batch over a spawn-based process pool (numba's
  thread pool is not fork-safe); ``dask=`` (an address ``tcp://HOST:PORT`` or a ``distributed.Client``)
  spreads chunks over a Dask cluster (:mod:`ehss_tuner.dask_pool`).  Workers score their episodes
  locally and return only the metrics (no traces over the wire).
- The HIL evaluator (every candidate a lockstep episode over ROS, on one or more rigs) is
  :mod:`ehss_tuner.hil`; it imports rclpy, this module does not.

All candidates of one evaluation use the same scenario seed (common random numbers): differences in
objective come from the gains, not from the noise draw.
"""

from __future__ import annotations

import math
import os
from collections.abc import Callable, Sequence
from concurrent.futures import ProcessPoolExecutor

import numpy as np

from ehss_controller.objective import METRIC_NAMES, metrics

from .episodes import (
    KERNELS,
    Cancelled,
    EpisodeSpec,
    ModelJob,
    _pool_worker_init,
    gain_matrix,
    merge,
    score_chunk_single_thread,
    split_rows,
    validate_gains,
)

__all__ = ['ModelEvaluator', 'CHUNK_BYTES', 'metric_lists', 'reference_text']

#: memory a model chunk may take for its traces [bytes]; a batch is cut into chunks of at most this
CHUNK_BYTES = 256 * 2 ** 20
#: bytes of trace memory per episode and plant tick (5 float64 traces + the saturation flags)
_BYTES_PER_TICK = 5 * 8 + 1


class ModelEvaluator:
    """Batch evaluator on the in-process model.  Call with X (m, D) -> objectives (m,).

    ``names``: the tuned gains (columns of X), ``spec``: the episode; ``parallel``: 'threads' | 'processes';
    ``workers``: pool size (default: CPU count); ``dask``: address string or a ``distributed.Client``;
    ``cancel()``: checked between chunks (raises :class:`Cancelled`); ``log(text)``: where notes go (Dask
    worker losses); ``dask_timeout``: seconds to reach the scheduler and see a worker.  ``lost`` lists the
    Dask workers lost during the run. ``kernel``: the objective-only evaluator, 'lanes' (lane-parallel,
    no traces; default) or 'scalar' (the trace path); the same objectives bit for bit.
    """

    def __init__(self, names: Sequence[str], spec: EpisodeSpec | None = None, *, parallel: str = 'threads',
                 workers: int | None = None, dask=None, cancel: Callable[[], bool] | None = None,
                 log: Callable[[str], None] | None = None, chunk_bytes: int = CHUNK_BYTES,
                 dask_timeout: float = 10.0, kernel: str = 'lanes') -> None:
        self.spec = spec or EpisodeSpec()
        if kernel not in KERNELS:
            raise ValueError(f'kernel must be one of {KERNELS} (got {kernel!r})')
        why = validate_gains(self.spec.law, list(names))
        if why:
            raise ValueError(why)
        if parallel not in ('threads', 'processes'):
            raise ValueError(f"parallel must be 'threads' or 'processes' (got {parallel!r})")
        if not (self.spec.duration > 0 and math.isfinite(self.spec.duration)):
            raise ValueError(f'duration must be > 0 (got {self.spec.duration})')
        self.names = list(names)
        self.job = ModelJob(self.spec, self.names, kernel)
        self.parallel = parallel
        self.workers = int(workers or os.cpu_count() or 1)
        self.cancel = cancel or (lambda: False)
        self.log = log or (lambda text: None)
        # rows per chunk so that one chunk's traces stay within chunk_bytes
        self.chunk_rows = max(1, int(chunk_bytes) // max(1, (self.spec.ticks() + 1) * _BYTES_PER_TICK))
        self._pool: ProcessPoolExecutor | None = None
        self._dask = None
        self._lost: list[str] = []
        if dask is not None:
            from .dask_pool import DaskPool
            self._dask = DaskPool(dask, self.job, cancel=self.cancel, log=self.log,
                                  connect_timeout=dask_timeout)
        self.last: dict[str, np.ndarray] = {}
        self.evaluations = 0

    @property
    def lost(self) -> list[str]:
        """Dask workers that left the cluster during this evaluator's batches (address and when)."""
        return list(self._dask.lost) if self._dask is not None else list(self._lost)

    # ----------------------------------------------------------------- evaluation
    def evaluate(self, X: np.ndarray, objective_only: bool = False) -> dict[str, np.ndarray]:
        """Objective and metrics for every row of X (natural units of ``names``)."""
        X = np.atleast_2d(np.asarray(X, dtype=float))
        m = X.shape[0]
        if m == 0:
            return {k: np.empty(0) for k in ('objective', *METRIC_NAMES, 'diverged')}
        if self._dask is not None:
            out = self._dask.evaluate(X, objective_only, -(-m // self._chunks(X, objective_only)))
        elif self.parallel == 'processes' and self.workers > 1 and m > 1:
            out = self._processes(X, objective_only)
        else:
            out = self._threads(X, objective_only)
        self.evaluations += m
        self.last = out
        return out

    def _chunks(self, X: np.ndarray, objective_only: bool) -> int:
        """How many chunks X goes in: by the trace memory of a chunk, except for the lane-parallel
        objective-only path, which writes no traces (one chunk: its lanes spread over the threads)."""
        if objective_only and self.job.kernel == 'lanes':
            return 1
        return -(-X.shape[0] // self.chunk_rows)

    def _threads(self, X: np.ndarray, objective_only: bool) -> dict[str, np.ndarray]:
        parts = []
        for c in split_rows(X, self._chunks(X, objective_only)):
            if self.cancel():
                raise Cancelled('cancelled')
            parts.append(self.job.score(c, objective_only))
        return merge(parts)

    def _processes(self, X: np.ndarray, objective_only: bool) -> dict[str, np.ndarray]:
        if self._pool is None:
            import multiprocessing as mp
            # spawn, not fork: numba's thread pool (used by the prange kernel) is not fork-safe
            self._pool = ProcessPoolExecutor(self.workers, mp_context=mp.get_context('spawn'),
                                             initializer=_pool_worker_init)
        n = max(self.workers, self._chunks(X, objective_only))
        futs = [self._pool.submit(score_chunk_single_thread, self.job, c, objective_only)
                for c in split_rows(X, n)]
        parts = []
        for f in futs:
            if self.cancel():
                for g in futs:
                    g.cancel()
                raise Cancelled('cancelled')
            parts.append(f.result())
        return merge(parts)

    def __call__(self, X: np.ndarray) -> np.ndarray:
        """Objectives only (what the optimiser needs); :meth:`evaluate` gives the metrics too."""
        return self.evaluate(X, objective_only=True)['objective']

    def episode(self, gains: Sequence[float]):
        """One episode of the candidate ``gains`` (values of ``names``): (Traces, metrics dict of floats)."""
        from ehss_controller.closed_loop import simulate
        row = np.asarray(gains, dtype=float)[None, :]
        G = gain_matrix(self.spec.law, self.names, row, self.spec.base_gains)
        tr = simulate(self.spec.law, G[0], self.spec.resolved_plant(), self.spec.reference or None,
                      self.spec.duration, self.spec.control_rate_hz, self.spec.scenario_seed(),
                      command_delay_ticks=self.spec.command_delay_ticks)
        m = metrics(tr.t, tr.e1[0], tr.u[0], r=tr.r, saturated=tr.saturated[0],
                    current_limit=tr.current_limit,
                    gamma1=self.spec.gamma1, gamma2=self.spec.gamma2)
        return tr, {k: float(v) for k, v in m.items()}

    def close(self) -> None:
        """Shut down the process pool / the Dask client this evaluator opened."""
        if self._pool is not None:
            self._pool.shutdown(cancel_futures=True)
            self._pool = None
        if self._dask is not None:
            self._lost = list(self._dask.lost)
            self._dask.close()
            self._dask = None

    def __enter__(self) -> ModelEvaluator:
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def metric_lists(m: dict[str, np.ndarray | float], index: int | None = None) -> tuple[list[str], list[float]]:
    """(names, values) in METRIC_NAMES order (+ diverged if present) for messages; NaN stays NaN."""
    names = [k for k in METRIC_NAMES if k in m] + (['diverged'] if 'diverged' in m else [])
    vals = []
    for k in names:
        v = m[k] if index is None else np.asarray(m[k])[index]
        vals.append(float(v) if v is not None else math.nan)
    return names, vals


def reference_text(name: str, args: Sequence[float] = ()) -> str:
    """ReferenceSpec text from a profile name and positional float args (RunEpisode/Tune fields).

    ``multisine``: args = amplitude, omega_1, omega_2, ...; a name that already holds ``:`` or ``(`` is
    taken as a full spec (e.g. ``csv:/data/r.csv``).  Raises ValueError for an unknown profile."""
    from ehss_controller.reference import ReferenceSpec
    name = (name or '').strip()
    if not name:
        if len(args):
            raise ValueError('reference_args given without a reference profile')
        return ''
    if ':' in name or '(' in name:
        text = name
    elif name == 'multisine' and len(args) > 1:
        text = f'multisine:{args[0]!r},' + ';'.join(repr(float(a)) for a in args[1:])
    else:
        text = name + (':' + ','.join(repr(float(a)) for a in args) if len(args) else '')
    return str(ReferenceSpec.parse(text))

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
from dataclasses import dataclass, field
from typing import ClassVar

import numpy as np

from ehss_controller.objective import METRIC_NAMES, metrics, objective

__all__ = ['EpisodeSpec', 'ModelEvaluator', 'ModelJob', 'score_batch', 'gain_matrix', 'validate_gains',
           'episode_gains', 'EpisodeError', 'Cancelled', 'CHUNK_BYTES']

#: memory a model chunk may take for its traces [bytes]; a batch is cut into chunks of at most this
CHUNK_BYTES = 256 * 2 ** 20
#: bytes of trace memory per episode and plant tick (5 float64 traces + the saturation flags)
_BYTES_PER_TICK = 5 * 8 + 1


class EpisodeError(RuntimeError):
    """An episode could not be run (node missing, refused parameter, timeout, lost samples, bad path)."""


class Cancelled(RuntimeError):
    """The run was cancelled between or during episodes."""


@dataclass
class EpisodeSpec:
    """Everything but the tuned gains that defines an episode (picklable; sent to workers)."""

    law: str = 'backstepping'
    base_gains: dict[str, float] = field(default_factory=dict)  # fixed gains (others at law defaults)
    plant: object | None = None          # ehss_plant.model.PlantParams (None: paper_step_plant())
    reference: str = ''                  # ReferenceSpec text ('' : the paper's 0.2 m step)
    duration: float = 20.0               # [s]
    control_rate_hz: float = 1000.0
    seed: int = 0
    gamma1: float = 1.0
    gamma2: float = 1.0
    command_delay_ticks: int = 0         # command transport delay [plant ticks] (closed_loop.simulate_batch)

    def resolved_plant(self):
        if self.plant is not None:
            return self.plant
        from ehss_controller.closed_loop import paper_step_plant
        return paper_step_plant()

    def scenario_seed(self) -> int:
        """Seed of the episode's random streams: the plant's ``seed`` + the episode seed, as the plant node
        draws them (its ``seed`` parameter + the reset's ``seed_offset``), so model == HIL."""
        return int(getattr(self.resolved_plant(), 'seed', 0)) + int(self.seed)

    def ticks(self) -> int:
        """Plant ticks of one episode (the simulator's tick: min(plant dt, control period))."""
        dt = min(float(self.resolved_plant().dt), 1.0 / float(self.control_rate_hz))
        return int(round(self.duration / dt))


def validate_gains(law: str, names: Sequence[str], values: Sequence[float] | None = None) -> str | None:
    """Reason why (law, gain names[, values]) is not acceptable, or None when it is."""
    from ehss_controller import laws
    if law not in laws.GAIN_TABLE:
        return f'unknown controller {law!r} (known: {", ".join(laws.GAIN_TABLE)})'
    known = laws.gain_names(law)
    for n in names:
        if n not in known:
            return f'unknown gain {n!r} for {law} (known: {", ".join(known)})'
    if len(set(names)) != len(names):
        return f'duplicate gain names in {list(names)}'
    if values is not None:
        if len(values) != len(names):
            return f'{len(names)} gain names but {len(values)} values'
        for n, v in zip(names, values, strict=True):
            why = laws.check_gain(law, n, float(v))
            if why:
                return why
    return None


def gain_matrix(law: str, names: Sequence[str], X: np.ndarray, base: dict[str, float] | None = None
                ) -> np.ndarray:
    """Full gain rows (m, G) for ``law``: law defaults, then ``base``, then column ``names[j]`` = X[:, j]."""
    from ehss_controller import laws
    base_row = laws.gain_vector(law, dict(base or {}))
    X = np.atleast_2d(np.asarray(X, dtype=float))
    order = laws.gain_names(law)
    G = np.repeat(base_row[None, :], X.shape[0], axis=0)
    for j, n in enumerate(names):
        G[:, order.index(n)] = X[:, j]
    return G


def episode_gains(spec: EpisodeSpec, names: Sequence[str], values: Sequence[float]) -> dict[str, object]:
    """Controller-node parameters ``<law>.<gain>`` of one candidate: every gain of the law (defaults,
    then ``spec.base_gains``, then the tuned ``names``), integers where the law declares them."""
    from ehss_controller import laws
    row = gain_matrix(spec.law, names, np.asarray(values, dtype=float)[None, :], spec.base_gains)[0]
    specs = laws.GAIN_TABLE[spec.law]
    return {f'{spec.law}.{g.name}': (int(round(v)) if g.integer else float(v))
            for g, v in zip(specs, row.tolist(), strict=True)}


def score_batch(spec: EpisodeSpec, G: np.ndarray, objective_only: bool = False) -> dict[str, np.ndarray]:
    """Simulate the episodes of gain rows ``G`` (m, G) and return objective + metrics arrays (m,)
    (``objective_only``: just ``objective`` and ``diverged``, ~10x cheaper scoring for the optimiser)."""
    from ehss_controller.closed_loop import simulate_batch
    tr = simulate_batch(spec.law, np.ascontiguousarray(G, dtype=float), spec.resolved_plant(),
                        spec.reference or None, spec.duration, spec.control_rate_hz, spec.scenario_seed(),
                        record_estimates=False,  # the objective needs no estimate traces
                        command_delay_ticks=spec.command_delay_ticks)
    if objective_only:
        out = {'objective': objective(tr.t, tr.e1, tr.u, spec.gamma1, spec.gamma2)}
    else:
        out = metrics(tr.t, tr.e1, tr.u, r=tr.r, saturated=tr.saturated, current_limit=tr.current_limit,
                      gamma1=spec.gamma1, gamma2=spec.gamma2)
    out['diverged'] = tr.diverged.astype(float)
    return out


@dataclass
class ModelJob:
    """What a worker needs besides the candidates: the episode and the gains layout (sent once)."""

    spec: EpisodeSpec
    names: list[str]
    #: ModelJob objects pickled in this process (the tuner's side: how often the job was sent) and
    #: unpickled (a Dask worker's side: how often it arrived)
    dumps: ClassVar[int] = 0
    loads: ClassVar[int] = 0

    def __getstate__(self) -> dict:
        type(self).dumps += 1
        return dict(self.__dict__)

    def __setstate__(self, state: dict) -> None:
        type(self).loads += 1
        self.__dict__.update(state)

    def score(self, X: np.ndarray, objective_only: bool = False) -> dict[str, np.ndarray]:
        """Objective (+ metrics) of the candidate rows X (natural units of ``names``)."""
        G = gain_matrix(self.spec.law, self.names, X, self.spec.base_gains)
        return score_batch(self.spec, G, objective_only)


def _single_thread() -> None:
    import numba
    numba.set_num_threads(1)


def score_chunk_single_thread(job: ModelJob, X: np.ndarray, objective_only: bool = False
                              ) -> dict[str, np.ndarray]:
    """Worker entry point (process pool, Dask): one numba thread, the job's candidates X."""
    _single_thread()
    return job.score(X, objective_only)


def merge(parts: list[dict[str, np.ndarray]]) -> dict[str, np.ndarray]:
    """Concatenate per-chunk result dicts in chunk order."""
    return {k: np.concatenate([np.atleast_1d(p[k]) for p in parts]) for k in parts[0]}


def split_rows(X: np.ndarray, n: int) -> list[np.ndarray]:
    """``X`` cut into at most ``n`` nearly equal, non-empty row blocks (order kept)."""
    n = max(1, min(n, X.shape[0]))
    return [c for c in np.array_split(X, n) if c.shape[0]]


class ModelEvaluator:
    """Batch evaluator on the in-process model.  Call with X (m, D) -> objectives (m,).

    ``names``: the tuned gains (columns of X), ``spec``: the episode; ``parallel``: 'threads' | 'processes';
    ``workers``: pool size (default: CPU count); ``dask``: address string or a ``distributed.Client``;
    ``cancel()``: checked between chunks (raises :class:`Cancelled`); ``log(text)``: where notes go (Dask
    worker losses); ``dask_timeout``: seconds to reach the scheduler and see a worker.  ``lost`` lists the
    Dask workers lost during the run.
    """

    def __init__(self, names: Sequence[str], spec: EpisodeSpec | None = None, *, parallel: str = 'threads',
                 workers: int | None = None, dask=None, cancel: Callable[[], bool] | None = None,
                 log: Callable[[str], None] | None = None, chunk_bytes: int = CHUNK_BYTES,
                 dask_timeout: float = 10.0) -> None:
        self.spec = spec or EpisodeSpec()
        why = validate_gains(self.spec.law, list(names))
        if why:
            raise ValueError(why)
        if parallel not in ('threads', 'processes'):
            raise ValueError(f"parallel must be 'threads' or 'processes' (got {parallel!r})")
        if not (self.spec.duration > 0 and math.isfinite(self.spec.duration)):
            raise ValueError(f'duration must be > 0 (got {self.spec.duration})')
        self.names = list(names)
        self.job = ModelJob(self.spec, self.names)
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
            out = self._dask.evaluate(X, objective_only, self.chunk_rows)
        elif self.parallel == 'processes' and self.workers > 1 and m > 1:
            out = self._processes(X, objective_only)
        else:
            out = self._threads(X, objective_only)
        self.evaluations += m
        self.last = out
        return out

    def _threads(self, X: np.ndarray, objective_only: bool) -> dict[str, np.ndarray]:
        parts = []
        for c in split_rows(X, -(-X.shape[0] // self.chunk_rows)):
            if self.cancel():
                raise Cancelled('cancelled')
            parts.append(self.job.score(c, objective_only))
        return merge(parts)

    def _processes(self, X: np.ndarray, objective_only: bool) -> dict[str, np.ndarray]:
        if self._pool is None:
            import multiprocessing as mp
            # spawn, not fork: numba's thread pool (used by the prange kernel) is not fork-safe
            self._pool = ProcessPoolExecutor(self.workers, mp_context=mp.get_context('spawn'),
                                             initializer=_single_thread)
        n = max(self.workers, -(-X.shape[0] // self.chunk_rows))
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

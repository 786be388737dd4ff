"""Episodes of the model evaluator (pure core): what defines one, its gains, its batch scoring, the job a
worker runs, and the errors every evaluator raises.

- :class:`EpisodeSpec`: everything but the tuned gains (plant, reference, duration, rate, seed, delay).
- :func:`validate_gains`, :func:`gain_matrix`, :func:`episode_gains`: the gains layout of a law.
- :func:`score_batch`: gain rows -> objective of eq. (5.1) (+ metrics) through
  ``ehss_controller.closed_loop.simulate_batch`` (traces), or, objective only, through the lane-parallel
  ``ehss_controller.lanes.objective_lanes`` (no traces; the same objectives bit for bit).
- :class:`ModelJob` and :func:`score_chunk_single_thread`: what a process-pool or Dask worker needs and
  runs; :func:`merge` and :func:`split_rows` cut a batch into chunks and join their results.
- :class:`EpisodeError`, :class:`Cancelled`: raised by the model and the HIL evaluators alike.

Used by ``ehss_tuner.evaluators`` (the model evaluator), ``ehss_tuner.dask_pool``, ``ehss_tuner.rigs``,
``ehss_tuner.hil`` and ``ehss_tuner.inprocess``; imports none of them.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import ClassVar

import numpy as np

from ehss_controller.objective import metrics, objective

__all__ = ['EpisodeSpec', 'ModelJob', 'score_batch', 'gain_matrix', 'validate_gains', 'episode_gains',
           'EpisodeError', 'Cancelled', 'merge', 'split_rows', 'score_chunk_single_thread']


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


#: the objective-only evaluators: 'lanes' (``objective_lanes``, the default) and 'scalar' (the trace path,
#: the baseline the benchmark measures it against); their objectives are the same bits
KERNELS = ('lanes', 'scalar')


def score_batch(spec: EpisodeSpec, G: np.ndarray, objective_only: bool = False,
                kernel: str = 'lanes') -> dict[str, np.ndarray]:
    """Simulate the episodes of gain rows ``G`` (m, G) and return objective + metrics arrays (m,).

    ``objective_only``: just ``objective`` and ``diverged``, for the optimiser; with ``kernel='lanes'``
    computed lane-parallel inside the kernel (``ehss_controller.lanes.objective_lanes``: no traces),
    with ``'scalar'`` from ``simulate_batch``'s traces; the same numbers bit for bit."""
    if kernel not in KERNELS:
        raise ValueError(f'kernel must be one of {KERNELS} (got {kernel!r})')
    if objective_only and kernel == 'lanes':
        from ehss_controller.lanes import objective_lanes
        r = objective_lanes(spec.law, np.ascontiguousarray(G, dtype=float), spec.resolved_plant(),
                            spec.reference or None, spec.duration, spec.control_rate_hz,
                            spec.scenario_seed(), command_delay_ticks=spec.command_delay_ticks,
                            gamma1=spec.gamma1, gamma2=spec.gamma2)
        return {'objective': r['objective'], 'diverged': r['diverged']}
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
    kernel: str = 'lanes'     # the objective-only evaluator (score_batch's ``kernel``)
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
        return score_batch(self.spec, G, objective_only, self.kernel)


def _single_thread() -> None:
    import numba
    numba.set_num_threads(1)


def _pool_worker_init() -> None:
    """Process-pool initializer: one numba thread, and the worker ends with the process that started it
    (``ehss_common.containment.watch_parent``: the tuner or the CLI, even when it is SIGKILLed)."""
    from ehss_common.containment import watch_parent
    _single_thread()
    watch_parent()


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

"""What every rig of the HIL evaluator shares (pure, no rclpy): the plan of one episode (steps, seed,
reference, controller parameters, its score), the episode bag, the per-rig progress and the rig's error.

Used by :mod:`ehss_tuner.hil` (the two-process rig over DDS, and :class:`~ehss_tuner.hil.HilEvaluator`)
and :mod:`ehss_tuner.inprocess` (the in-process rig); imports neither.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from ehss_controller.objective import metrics

from .episodes import EpisodeError, EpisodeSpec, episode_gains

__all__ = ['RigError', 'RigUnusable', 'normalise_namespace', 'RigProgress', 'EpisodePlan',
           'EPISODE_BAG_TYPES', 'open_episode_bag']


class RigError(EpisodeError):
    """The rig failed (a service missing or silent, no lockstep progress, lost samples), not the candidate."""


class RigUnusable(RigError):
    """No rig can run an episode, known before the first one (claimed by another client, not answering,
    plant not in lockstep mode)."""


def normalise_namespace(ns: str) -> str:
    """'/a/b' form of a namespace ('' and '/' -> '')."""
    ns = (ns or '').strip().strip('/')
    return '/' + ns if ns else ''


@dataclass
class RigProgress:
    """What one rig is doing (the tune action's per-rig feedback)."""

    namespace: str
    state: str = 'idle'          # idle | running | dead
    episodes: int = 0            # episodes finished on this rig in this run
    step: int = 0                # lockstep step reached in the running episode
    steps: int = 0               # steps of the running episode
    failures: int = 0            # rig failures seen (episodes handed to another rig)
    reason: str = ''             # why it is dead


@dataclass
class EpisodePlan:
    """One HIL episode of a candidate: its steps, seed, reference and the controller's parameters."""

    spec: EpisodeSpec
    n: int
    seed: int
    dt: float
    reference: object                   # ehss_controller.reference.ReferenceSpec
    controller_params: dict             # controller, reference and every <law>.<gain>

    @classmethod
    def of(cls, spec: EpisodeSpec, names: Sequence[str], gains: Sequence[float], dt: float,
           seed: int | None = None, max_steps: int | None = None) -> EpisodePlan:
        """The plan at the plant's ``dt`` [s]; EpisodeError when it is over ``max_steps``."""
        from ehss_controller.reference import DEFAULT_REFERENCE, ReferenceSpec
        n = int(round(spec.duration / dt))
        if max_steps is not None and n > max_steps:
            raise EpisodeError(f'duration {spec.duration:g} s is {n} steps at the plant\'s dt {dt:g} s; the '
                               f'limit is max_episode_steps = {max_steps}')
        ref = ReferenceSpec.parse(spec.reference) if spec.reference else DEFAULT_REFERENCE
        params = {'controller': spec.law, 'reference': str(ref), **episode_gains(spec, names, gains)}
        return cls(spec, n, int(spec.seed if seed is None else seed), float(dt), ref, params)

    def score(self, position: np.ndarray, u: np.ndarray) -> dict[str, float]:
        """Metrics (eq. 5.1 objective and the rest) of the episode's measured positions and commands
        (steps 0..n)."""
        from ehss_controller import laws
        from ehss_controller.reference import evaluate
        t = np.arange(self.n + 1) * self.dt
        r = evaluate(self.reference, t)[0]
        m = metrics(t, position - r, u, r=r, current_limit=laws.DEFAULT_CURRENT_LIMIT,
                    gamma1=self.spec.gamma1, gamma2=self.spec.gamma2)
        return {k: float(v) for k, v in m.items()}


#: the topics an episode bag holds, with their message types
EPISODE_BAG_TYPES = {'plant_state': 'PlantState', 'valve_command': 'ValveCommand', 'reference': 'Reference',
                     'controller_state': 'ControllerState'}


def open_episode_bag(path: str, ns: str, plant_params: dict, seed: int):
    """(writer, {key: topic}) of a bag for one episode: the four lab topics of namespace ``ns`` (log time
    = plant time) and, in custom_data, the plant's parameters with the episode's effective seed (so
    ``tools/ehss resim`` re-runs it). EpisodeError when the path cannot take a bag."""
    from ehss_record.bag import BagError, BagWriter
    from ehss_record.recorder_node import PLANT_PARAMS_KEY, plant_params_json
    topics = {k: f'{ns}/{k}' for k in EPISODE_BAG_TYPES}
    # the plant draws from its seed + the episode's seed offset
    snap = {**plant_params, 'seed': int(plant_params['seed']) + int(seed)}
    try:
        w = BagWriter(path, {topics[k]: (f'ehss_msgs/msg/{t}', None) for k, t in EPISODE_BAG_TYPES.items()},
                      custom_data={PLANT_PARAMS_KEY: plant_params_json(snap)})
    except (BagError, OSError) as exc:
        raise EpisodeError(f'cannot record to {path}: {exc}') from exc
    return w, topics

"""The paper's experiments (section 5) in one place, for every tool that runs them.

The tune CLI, the tuner node, the demo, the studies and the reproduction pipeline take the four
references, the disturbance, the plant set-up and Table 2's ABC settings from here (pure, no rclpy):

- ``EXPERIMENTS``: key -> ``Experiment`` (reference spec, constant velocity disturbance d [m/s], title):
  the 0.2 m step with d = 0.1 m/s (figs. 5-6), the 0.3 m step (figs. 7-8), 0.05 sin t (fig. 10) and
  0.05 (sin t + sin 2t + sin 3t) (fig. 9). The paper states d only for the first one.
- ``plant(key, **changes)``: the plant of an experiment (Table 1 + the vibrator-ground contact load of
  eq. 3.1 at the ``PlantParams`` defaults, d as in ``EXPERIMENTS``).
- ``TABLE2``: the ABC run behind Table 2 (law, fixed gains, tuned gains and box, colony, cycles, seeds,
  objective weights, episode) and ``PAPER_TABLE2``, the values the paper reports.

An evaluator's episode of experiment ``key`` is ``EpisodeSpec(law=..., plant=plant(key),
reference=EXPERIMENTS[key].reference_text, duration=DURATION)`` (``ehss_tuner.evaluators``).
"""
from __future__ import annotations

from dataclasses import dataclass

from .laws.common import PAPER_REREAD
from .reference import PAPER_REFERENCES, ReferenceSpec

#: the constant velocity disturbance of the paper's first experiment (section 5) [m/s]
PAPER_DISTURBANCE = 0.1
#: episode length and control rate of every experiment (section 5: 20 s; the lab's card rate)
DURATION = 20.0
CONTROL_RATE_HZ = 1000.0


@dataclass(frozen=True)
class Experiment:
    """One of the paper's experiments: reference, constant velocity disturbance d [m/s], title."""

    reference: ReferenceSpec
    disturbance: float
    title: str

    @property
    def reference_text(self) -> str:
        """The reference as a spec string (``ReferenceSpec.parse`` gives it back)."""
        return str(self.reference)


EXPERIMENTS: dict[str, Experiment] = {
    'step_0.2': Experiment(PAPER_REFERENCES['step_0.2'], PAPER_DISTURBANCE,
                           'r = 0.2 m step, d = 0.1 m/s (paper figs. 5-6)'),
    'step_0.3': Experiment(PAPER_REFERENCES['step_0.3'], 0.0, 'r = 0.3 m step (paper figs. 7-8)'),
    'sine': Experiment(PAPER_REFERENCES['sine'], 0.0, 'r = 0.05 sin t (paper fig. 10)'),
    'multisine': Experiment(PAPER_REFERENCES['multisine'], 0.0,
                            'r = 0.05 (sin t + sin 2t + sin 3t) (paper fig. 9)'),
}


def plant(key: str = 'step_0.2', **changes):
    """``PlantParams`` of experiment ``key``: Table 1 + contact load, d of the experiment (constant);
    ``changes`` override any field (e.g. ``disturbance='none'``, ``contact=False``)."""
    from ehss_plant.model import PlantParams

    if key not in EXPERIMENTS:
        raise ValueError(f'unknown experiment {key!r}; expected one of {sorted(EXPERIMENTS)}')
    d = EXPERIMENTS[key].disturbance
    base = dict(disturbance='constant', dist_amplitude=d) if d else {}
    base.update(changes)
    return PlantParams(**base)


def paper_step_plant(**changes):
    """The plant of the paper's first experiment: Table 1 (+ contact load) with d = 0.1 m/s."""
    return plant('step_0.2', **changes)


@dataclass(frozen=True)
class AbcRun:
    """An ABC tuning run of the paper (section 5, Table 2)."""

    law: str
    base_gains: dict[str, float]
    names: tuple[str, ...]
    lower: tuple[float, ...]
    upper: tuple[float, ...]
    log_scale: tuple[bool, ...]
    colony: int = 50
    cycles: int = 100
    seeds: tuple[int, ...] = (1, 2, 3, 4, 5, 6, 7, 8)
    experiment: str = 'step_0.2'
    weights: tuple[float, float] = (1.0, 1.0)       # Gamma1, Gamma2 of eq. (5.1)


#: Table 2: the paper's law (its defaults, the lab's re-read that runs at 1 kHz: laws.PAPER_REREAD) with
#: lambda in [9, 16] and gamma1 in [1e-10, 1e-7] (printed reversed; log scale), colony 50 (25 food sources),
#: 100 cycles, 8 runs, Gamma1 = Gamma2 = 1, the 0.2 m step with d = 0.1 m/s, 20 s at 1 kHz
TABLE2 = AbcRun(law='backstepping_paper', base_gains=dict(PAPER_REREAD), names=('lambda', 'gamma1'),
                lower=(9.0, 1e-10), upper=(16.0, 1e-7), log_scale=(False, True))

#: Table 2 as the paper prints it
PAPER_TABLE2 = {
    'objective': (2.1368, 2.1368, 2.1368, 2.1368, 2.1369, 2.1368, 2.1368, 2.1369),
    'gamma1': (1e-10,) * 8,
    'lambda': (13.5585, 13.5580, 13.5583, 13.5585, 13.5580, 13.5585, 13.5581, 13.5589),
}


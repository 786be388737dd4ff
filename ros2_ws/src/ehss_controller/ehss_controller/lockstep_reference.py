"""The lockstep objective of a run, for comparing a realtime run with it (pure, no rclpy).

A lockstep HIL episode equals the in-process closed-loop simulation (same kernels; the tuner's HIL ==
model test), so ``lockstep_objective`` computes it with ``closed_loop.simulate`` from the plant's
parameter values (as the recorder stores them in the bag), the law, the controller's parameter overrides
(gains, ``current_limit``, ``reference``) and the duration. A realtime run whose every answer arrives
within its tick follows exactly this trajectory (the plant integrates tick k with the answer to state k),
so realtime / lockstep = 1 is what a loop without transport trouble scores.
"""
from __future__ import annotations

from collections.abc import Mapping

from . import laws
from .closed_loop import simulate
from .objective import objective


def lockstep_objective(law: str, plant_values: Mapping[str, object] | None = None,
                       controller_values: Mapping[str, object] | None = None,
                       duration: float = 20.0) -> float:
    """Eq. (5.1) of the lockstep episode of ``law`` (plant parameter values by name, controller overrides
    by parameter name, e.g. ``{'backstepping.lambda': 6.0, 'reference': 'step:0.3'}``)."""
    from ehss_plant.model import PlantParams
    from ehss_plant.param_specs import PLANT_NAMES, params_from_values

    base = PlantParams().to_dict()
    base.update({k: v for k, v in (plant_values or {}).items() if k in PLANT_NAMES})
    plant = params_from_values(base)
    cv = dict(controller_values or {})
    gains = {k.split('.', 1)[1]: float(v) for k, v in cv.items() if k.startswith(f'{law}.')}
    limit = float(cv.get('current_limit', laws.DEFAULT_CURRENT_LIMIT))
    tr = simulate(law, gains or None, plant=plant, reference=cv.get('reference'), duration=duration,
                  seed=int(plant.seed), current_limit=limit)
    return float(objective(tr.t, tr.e1[0], tr.u[0]))

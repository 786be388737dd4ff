"""The plant-parameter snapshot a recorder stores in a bag's ``custom_data`` (read back by re-simulation).

Pure (no rclpy): the recorder writes it, ``resim`` and the tuner's confirmation bags read or write it.
"""
from __future__ import annotations

import json
from typing import Any

PLANT_PARAMS_KEY = 'ehss.plant_parameters'  #: custom_data key of the plant parameter snapshot (JSON)


def plant_params_json(values: dict[str, Any]) -> str:
    """custom_data text of a plant-parameter snapshot (:data:`PLANT_PARAMS_KEY`): the model parameters
    and ``mode`` of ``values`` (name -> Python value), as sorted JSON."""
    from ehss_plant.param_specs import PLANT_NAMES

    keep = set(PLANT_NAMES) | {'mode'}
    return json.dumps({k: list(v) if isinstance(v, list | tuple) or hasattr(v, 'tolist') else v
                       for k, v in values.items() if k in keep}, sort_keys=True)

"""The tuner node's parameters: one ``Spec`` table (pure; declared by ``ehss_common.parameters``).

``config/tuner.yaml`` is ``TABLE.yaml('ehss_tuner')`` and the table in docs/tuner.md is
``TABLE.markdown()`` (ros2_ws/src/ehss_tuner/test/test_tuner_requests.py checks both are up to date).
"""

from __future__ import annotations

from ehss_common.params import ParamTable, Spec

from .requests import Refused, parse_rigs

__all__ = ['TABLE', 'split_rigs']


def split_rigs(text: str) -> list[str]:
    """Rig namespaces from the ``rigs`` parameter text (separated by commas or white space)."""
    return [t for t in str(text).replace(',', ' ').split() if t]


def _check_rigs(text: object) -> str | None:
    try:
        parse_rigs(split_rigs(str(text)))
    except Refused as exc:
        return f'rigs: {exc}'
    return None


def _check_not_blank(text: object) -> str | None:
    return None if str(text).strip() else 'output_dir must not be empty'


TABLE = ParamTable([
    Spec('gamma1', 1.0, 'weight G1 of e1^2 in the objective (eq. 5.1)', lo=0.0, hi=1e12),
    Spec('gamma2', 1.0, 'weight G2 of u^2 in the objective (eq. 5.1)', lo=0.0, hi=1e12),
    Spec('control_rate_hz', 1000.0, 'model evaluator: control rate', 'Hz', 1.0, 1e6),
    Spec('model_parallel', 'threads', 'model evaluator parallelism: threads (numba prange over a phase) or '
         'processes (a spawn process pool)', choices=('threads', 'processes')),
    Spec('model_workers', 0, 'model evaluator processes for model_parallel = processes (0: CPU count)',
         lo=0, hi=256),
    Spec('dask_address', '', 'Dask scheduler of the model evaluator, e.g. tcp://10.0.0.5:8786 (empty: '
         'in-process); the job goes to the workers once, chunks are recomputed when a worker is lost'),
    Spec('model_plant', 'auto', "where the model evaluator's plant parameters come from: auto (the plant "
         "node's when it answers, else the paper's), paper (Table 1, d = 0.1 m/s), node (the plant node's, "
         'required)', choices=('auto', 'paper', 'node')),
    Spec('confirm', True, 'confirm the best candidate of a model run with a recorded HIL episode'),
    Spec('output_dir', 'tuner_runs', 'results folder when a goal gives none', check=_check_not_blank),
    Spec('plant_namespace', '', "namespace of the plant and controller nodes (empty: the tuner's own)"),
    Spec('rigs', '', 'HIL rigs, namespaces separated by commas or spaces, e.g. /rig1,/rig2 (empty: one rig '
         'in plant_namespace); a Tune goal may list its own', check=_check_rigs),
    Spec('hil_rig', 'dds', 'HIL rigs: dds (clients of running rigs, plant and controller nodes over DDS; '
         "see rigs) or in_process (a plant and a controller node composed inside the tuner's process on "
         'the model plant of model_plant, no DDS in the loop: the same episode, several times faster)',
         choices=('dds', 'in_process')),
    Spec('episode_timeout', 10.0, 'HIL: service and start-up timeout per episode, and the longest wait for '
         'the next lockstep step', 's', 0.1, 3600.0),
    Spec('step_timeout', 0.02, 'HIL: extra time allowed per lockstep step', 's', 1e-5, 10.0),
    Spec('max_episode_steps', 600_000, 'longest episode a request may ask for, in plant ticks (600000 = '
         '600 s at 1 kHz; work and memory grow with it)', lo=1, hi=100_000_000),
    Spec('progress', True, 'print one progress line per ABC cycle on the terminal'),
])

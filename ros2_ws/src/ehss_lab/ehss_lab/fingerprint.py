"""Fingerprint of the code that made a reproduction report (pure; no rclpy).

:func:`fingerprint` describes what the numbers of ``docs/results/`` depend on:

- ``versions``: the plant kernel (``ehss_plant.kernel_version``), each control law and the closed-loop
  simulator (``ehss_controller.laws.kernel_version``) -- bumped by hand with every change that moves bits;
- ``params``: the parameter defaults -- every ``PlantParams`` default, every law's default gains and
  options (``laws.GAIN_TABLE``), the paper-law presets, the controller current limit, the four experiments
  (reference, d) and Table 2's ABC settings (``experiments.TABLE2``);
- ``probe``: a numeric probe -- SHA-256 of the float64 bytes of short deterministic closed-loop
  trajectories (``PROBE_TICKS`` ticks of the paper's 0.2 m step with d = 0.1 m/s through the public
  simulator ``closed_loop.simulate``, one per law of ``PROBE_LAWS``, with their eq. (5.1) scores), and of
  the model evaluator's objectives for the same episodes, so that a bit change is caught even when
  nobody bumps a version.

:func:`differences` names what changed between two fingerprints (``params.plant.kl: 12500.0 -> 13000.0``),
and :func:`stale_message` turns that into the message of the staleness test, with the command that
regenerates the report (``REGENERATE``).
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
from typing import Any

#: the command that regenerates docs/results/ (and with it the fingerprint)
REGENERATE = 'tools/ehss reproduce'
#: laws of the numeric probe: the lab's default law and the paper's law (its re-read defaults)
PROBE_LAWS = ('backstepping', 'backstepping_paper')
#: length of each probe episode [ticks of 1 ms]: the first 0.3 s of the step, where every state moves
PROBE_TICKS = 300


def _plain(v: Any) -> Any:
    """JSON-ready copy: tuples -> lists, numpy scalars -> Python numbers, dict keys -> str."""
    if isinstance(v, dict):
        return {str(k): _plain(x) for k, x in v.items()}
    if isinstance(v, list | tuple):
        return [_plain(x) for x in v]
    if hasattr(v, 'item') and not isinstance(v, str):
        return v.item()
    return v


def versions() -> dict[str, Any]:
    """Kernel versions: plant, closed loop, and one per law."""
    from ehss_controller.laws.kernel_version import CLOSED_LOOP_KERNEL_VERSION, LAW_KERNEL_VERSIONS
    from ehss_plant.kernel_version import PLANT_KERNEL_VERSION

    return {'plant': PLANT_KERNEL_VERSION, 'closed_loop': CLOSED_LOOP_KERNEL_VERSION,
            'laws': dict(LAW_KERNEL_VERSIONS)}


def params() -> dict[str, Any]:
    """Parameter defaults the report's numbers depend on."""
    from ehss_controller import experiments, laws
    from ehss_plant.model import PlantParams

    plant = {f.name: f.default for f in dataclasses.fields(PlantParams)}
    gains = {law: {g.name: g.default for g in specs} for law, specs in laws.GAIN_TABLE.items()}
    tune = {law: {g.name: g.tune for g in specs if g.tune is not None}
            for law, specs in laws.GAIN_TABLE.items()}
    return _plain({
        'plant': plant,
        'gains': gains,
        'tune_ranges': tune,
        'paper_reread': dict(laws.PAPER_REREAD),
        'paper_literal': dict(laws.PAPER_BACKSTEPPING),
        'current_limit': laws.DEFAULT_CURRENT_LIMIT,
        'experiments': {k: {'reference': e.reference_text, 'd': e.disturbance}
                        for k, e in experiments.EXPERIMENTS.items()},
        'duration': experiments.DURATION,
        'control_rate_hz': experiments.CONTROL_RATE_HZ,
        'table2': dataclasses.asdict(experiments.TABLE2),
    })


def _digest(arrays) -> str:
    import numpy as np

    h = hashlib.sha256()
    for a in arrays:
        h.update(np.ascontiguousarray(np.asarray(a, dtype=np.float64)).tobytes())
    return h.hexdigest()


def probe() -> dict[str, str]:
    """SHA-256 per probe: ``simulate.LAW`` (trajectories and score of ``closed_loop.simulate``) and
    ``evaluator.LAW`` (the model evaluator's objective and metrics of the same episode)."""
    import numpy as np

    from ehss_controller import experiments
    from ehss_controller.closed_loop import simulate
    from ehss_controller.objective import metrics
    from ehss_tuner.episodes import EpisodeSpec
    from ehss_tuner.evaluators import ModelEvaluator

    plant = experiments.paper_step_plant()
    ref = experiments.EXPERIMENTS['step_0.2'].reference_text
    duration = PROBE_TICKS * float(plant.dt)
    out: dict[str, str] = {}
    for law in PROBE_LAWS:
        tr = simulate(law, None, plant, ref, duration, experiments.CONTROL_RATE_HZ, 0)
        m = metrics(tr.t, tr.e1[0], tr.u[0], r=tr.r, saturated=tr.saturated[0],
                    current_limit=tr.current_limit)
        out[f'simulate.{law}'] = _digest([tr.t, tr.ref, tr.position, tr.velocity, tr.pressure, tr.u,
                                          tr.u_unlimited, tr.saturated, tr.estimates,
                                          [m[k] for k in sorted(m)]])
        spec = EpisodeSpec(law=law, plant=plant, reference=ref, duration=duration, seed=0)
        with ModelEvaluator([], spec, workers=1) as ev:
            res = ev.evaluate(np.zeros((1, 0)))
        out[f'evaluator.{law}'] = _digest([res[k] for k in sorted(res)])
    return out


def fingerprint() -> dict[str, Any]:
    """The present code's fingerprint: ``versions``, ``params``, ``probe`` (see the module docstring)."""
    return {'versions': versions(), 'params': params(), 'probe': probe()}


def digest(fp: dict[str, Any]) -> str:
    """Short hash of a whole fingerprint (part of every persisted run's key: ``reproduce --resume``
    reuses no result made by other code)."""
    return hashlib.sha256(json.dumps(fp, sort_keys=True).encode()).hexdigest()[:16]


def _flatten(d: Any, prefix: str = '') -> dict[str, Any]:
    if isinstance(d, dict):
        out: dict[str, Any] = {}
        for k, v in d.items():
            out.update(_flatten(v, f'{prefix}.{k}' if prefix else str(k)))
        return out
    return {prefix: d}


def differences(old: dict[str, Any] | None, new: dict[str, Any]) -> list[str]:
    """What changed from fingerprint ``old`` (the report's) to ``new`` (the code's), one line per item:
    ``params.plant.kl: 12500.0 -> 13000.0``, ``probe.simulate.backstepping: changed``, ``... : added``."""
    if not old:
        return ['the report records no fingerprint (made before fingerprints were recorded)']
    a, b = _flatten(json.loads(json.dumps(old))), _flatten(json.loads(json.dumps(new)))
    lines = []
    for k in sorted(set(a) | set(b)):
        if k not in a:
            lines.append(f'{k}: added in the code ({b[k]!r})')
        elif k not in b:
            lines.append(f'{k}: no longer in the code (report: {a[k]!r})')
        elif a[k] != b[k]:
            if k.startswith('probe.'):
                lines.append(f'{k}: the trajectory bits changed ({a[k][:12]}... -> {b[k][:12]}...)')
            else:
                lines.append(f'{k}: {a[k]!r} -> {b[k]!r}')
    return lines


def stale_message(old: dict[str, Any] | None, new: dict[str, Any], report: str = 'docs/results') -> str:
    """The staleness test's message: what changed and how to regenerate ('' if nothing changed)."""
    diff = differences(old, new)
    if not diff:
        return ''
    return (f'{report} was made by other code than the present one; regenerate it with `{REGENERATE}` '
            f'(then commit docs/results/ and the claims quoting it). What changed (report -> code):\n  '
            + '\n  '.join(diff))

"""Re-simulation of a bag (pure: no rclpy): feed its recorded valve commands into the plant model in
lockstep and compare the states the model computes with the recorded ``plant_state``.

For step k the model starts from the recorded true state of the first step (``true_load_pressure``,
``true_velocity``, ``true_position``, ``current``) and is advanced with ``ehss_plant.model.run_ticks``
(the plant node's kernel) holding the command that answered step k, with the random-disturbance stream
of the recorded seed. The plant parameters come from the bag (``custom_data['ehss.plant_parameters']``,
snapshotted by the recorder from the plant node) unless given. A lockstep bag re-simulates exactly
(deviation 0 or at rounding level) when it begins at a reset: ``run_ticks`` starts with no carried
integrator step, as the plant does after a reset or ``set_state``; a bag that begins mid-run differs at the
integrator's tolerance (the step the plant carried into its first recorded tick is not recorded); a
realtime bag shows how far the held commands drifted from the ones recorded (late/missed commands,
watchdog).
"""

from __future__ import annotations

import json
import os
from dataclasses import asdict, dataclass, field
from typing import Any

import numpy as np

from ehss_record.bag import BagError, BagReader, bag_custom_data
from ehss_record.snapshot import PLANT_PARAMS_KEY
from ehss_record.steps import last_episode, last_per_step

STATE_FIELDS = ('true_load_pressure', 'true_velocity', 'true_position', 'current')
STATE_UNITS = ('Pa', 'm/s', 'm', 'A')


@dataclass
class ResimResult:
    """Outcome of a re-simulation: largest deviations per state and where they occur."""

    steps: int                          #: ticks re-simulated
    first_step: int
    missing_commands: int               #: steps without a recorded command (held the previous one)
    cut_states: int = 0                 #: states of a cut bag past its last readable command (left out)
    max_abs: dict[str, float] = field(default_factory=dict)   #: per state, largest |sim - recorded|
    max_rel: dict[str, float] = field(default_factory=dict)   #: the same / max |recorded|
    at_step: dict[str, int] = field(default_factory=dict)     #: step of the largest deviation
    params_source: str = ''
    command_source: str = ''
    exact: bool = False                 #: every state within rounding (rel <= 1e-9)
    nonfinite_from_step: int | None = None  #: the recorded plant diverged here (compared up to it)
    bag: dict[str, Any] = field(default_factory=dict)  #: what reading the bag skipped (BagReport.to_dict)
    bag_warning: str = ''               #: the same, as text ('' when the bag is intact)

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)

    def table(self) -> str:
        """A small text table of the deviations."""
        lines = [f'{"state":<20} {"max |dev|":>12} {"relative":>10} {"at step":>8}']
        for name, unit in zip(STATE_FIELDS, STATE_UNITS, strict=True):
            lines.append(f'{name + " [" + unit + "]":<20} {self.max_abs[name]:12.4g} '
                         f'{self.max_rel[name]:10.3g} {self.at_step[name]:8d}')
        return '\n'.join(lines)


def _namespace_topic(reader_topics: set[str], base: str, namespace: str | None) -> str:
    if namespace is not None:
        return f'{namespace.rstrip("/")}/{base}'
    hits = sorted(t for t in reader_topics if t.rsplit('/', 1)[-1] == base)
    if not hits:
        raise BagError(f'the bag has no {base} topic')
    return hits[0]


def load_run(path: str | os.PathLike, namespace: str | None = None) -> dict[str, np.ndarray]:
    """Per-step arrays of a bag's plant_state and valve_command (decoded with mcap_ros2), from the
    last reset on; ``report``: the :class:`~ehss_record.bag.BagReport` of what reading skipped."""
    reader = BagReader(path)
    topics = set(reader.topics())
    ps_topic = _namespace_topic(topics, 'plant_state', namespace)
    vc_topic = _namespace_topic(topics, 'valve_command', namespace)
    ps: dict[str, list] = {k: [] for k in ('step', 'time', *STATE_FIELDS, 'current_commanded')}
    vc: dict[str, list] = {'step': [], 'current': []}
    for raw, msg in reader.decoded([ps_topic, vc_topic]):
        if raw.topic == ps_topic:
            for k in ps:
                ps[k].append(getattr(msg, k))
        else:
            vc['step'].append(msg.step)
            vc['current'].append(msg.current)
    # the last episode only: a reset restarts the step counter
    i0 = last_episode(np.asarray(ps['step']))
    j0 = last_episode(np.asarray(vc['step'])) if vc['step'] else 0
    out = {f'ps_{k}': np.asarray(v)[i0:] for k, v in ps.items()}
    out.update({f'vc_{k}': np.asarray(v)[j0:] for k, v in vc.items()})
    out['report'] = reader.report  # type: ignore[assignment]
    return out


def plant_params_from_bag(path: str | os.PathLike) -> Any | None:
    """PlantParams recorded in the bag's metadata (None if the bag holds none)."""
    from ehss_plant.param_specs import params_from_values

    custom = bag_custom_data(path) if os.path.isdir(path) else {}
    if PLANT_PARAMS_KEY not in custom:
        return None
    values = json.loads(custom[PLANT_PARAMS_KEY])
    from ehss_plant.model import PlantParams

    defaults = PlantParams().to_dict()
    defaults.update(values)
    return params_from_values(defaults)


def _params(path: str | os.PathLike, params: Any) -> tuple[Any, str]:
    """The plant parameters to simulate with, and where they come from."""
    from ehss_plant.model import PlantParams

    if params is not None:
        return params, 'given'
    params = plant_params_from_bag(path)
    if params is not None:
        return params, 'bag metadata'
    return PlantParams(), 'PlantParams() defaults (the bag holds no plant parameters)'


def _commands(run: dict[str, np.ndarray], idx: np.ndarray, k0: int, n: int, params: Any,
              command_source: str) -> tuple[np.ndarray, int]:
    """The current held over each of the n ticks from step k0, and how many steps had no command."""
    if command_source == 'applied':  # what the plant applied over tick k: the current it reports at
        # k+1 (the held command when the spool lag is off, 0 while the watchdog holds the valve), else
        # its last accepted command
        col = 'ps_current' if params.spool_tau <= 0 else 'ps_current_commanded'
        return run[col][idx][1:n + 1].astype(float), 0
    cmd = {int(s): float(c) for s, c in zip(run['vc_step'], run['vc_current'], strict=True)}
    U = np.empty(n)
    missing = 0
    held = 0.0
    for j in range(n):
        c = cmd.get(k0 + j)
        if c is None:
            missing += 1
            c = held
        U[j] = held = c
    return U, missing


def _recorded_states(path: str | os.PathLike, run: dict[str, np.ndarray]
                     ) -> tuple[np.ndarray, np.ndarray, np.ndarray, int | None]:
    """One recorded state per step (model order), its steps and message indices, and the first step whose
    state is not finite (the comparison stops before it)."""
    steps = run['ps_step'].astype(np.int64)
    if steps.size < 2:
        raise BagError(f'{path}: fewer than two plant_state messages')
    idx = last_per_step(steps)
    k = steps[idx]
    if np.any(np.diff(k) != 1):
        gaps = int(np.sum(np.diff(k) - 1))
        raise BagError(f'{path}: plant_state misses {gaps} steps between {k[0]} and {k[-1]}')
    rec = np.stack([run[f'ps_{f}'][idx] for f in STATE_FIELDS], axis=1)  # (n, 4) in model order
    nonfinite = np.nonzero(~np.isfinite(rec).all(axis=1))[0]
    if not nonfinite.size:
        return rec, k, idx, None
    nonfinite_from = int(k[nonfinite[0]])  # the recorded plant diverged: compare up to its last finite state
    if nonfinite[0] < 2:
        raise BagError(f'{path}: the recorded plant state is not finite from step {nonfinite_from}')
    return rec[:nonfinite[0]], k[:nonfinite[0]], idx, nonfinite_from


def resimulate(path: str | os.PathLike, params: Any = None, *, namespace: str | None = None,
               command_source: str = 'valve_command') -> ResimResult:
    """Re-simulate a bag and return the largest deviations from its recorded plant states.

    ``command_source``: ``valve_command`` (the command that answered each step, as the controller
    sent it) or ``applied`` (the current the plant reports for the next step: what a realtime plant
    really held over the tick, after limit and watchdog). A damaged or cut bag is re-simulated as far
    as it was read; ``bag`` / ``bag_warning`` of the result say what was skipped.
    """
    from ehss_plant.model import run_ticks
    from ehss_plant.scenario import draw_streams

    if command_source not in ('valve_command', 'applied'):
        raise ValueError(f'command_source must be valve_command or applied, not {command_source!r}')
    params, source = _params(path, params)
    run = load_run(path, namespace)
    report = run.pop('report')
    rec, k, idx, nonfinite_from = _recorded_states(path, run)
    cut = 0
    if report.warning() and command_source == 'valve_command' and run['vc_step'].size:
        # a cut or damaged bag loses its last chunk(s): states past the last command read are not a
        # deviation of the model but a cut (state k+1 needs command k); compare only up to there
        keep = int(np.sum(k <= int(run['vc_step'].max()) + 1))
        if 2 <= keep < k.size:
            cut = int(k.size - keep)
            rec, k, idx = rec[:keep], k[:keep], idx[:keep]
    k0, n = int(k[0]), int(k.size - 1)
    U, missing = _commands(run, idx, k0, n, params, command_source)
    streams = draw_streams(params, n, params.seed, start=k0)
    sim = run_ticks(rec[0].copy(), U, k0 * params.dt, params.pack(), streams.d_rand)
    dev = np.abs(sim - rec)
    scale = np.maximum(np.max(np.abs(rec), axis=0), 1e-300)
    res = ResimResult(steps=n, first_step=k0, missing_commands=missing, params_source=source,
                      command_source=command_source, nonfinite_from_step=nonfinite_from,
                      bag=report.to_dict(), bag_warning=report.warning(), cut_states=cut)
    for j, name in enumerate(STATE_FIELDS):
        i = int(np.argmax(dev[:, j]))
        res.max_abs[name] = float(dev[i, j])
        res.max_rel[name] = float(dev[i, j] / scale[j])
        res.at_step[name] = int(k0 + i)
    res.exact = all(v <= 1e-9 for v in res.max_rel.values())  # False for NaN (a diverged run)
    return res

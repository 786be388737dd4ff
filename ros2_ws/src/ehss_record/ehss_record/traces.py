"""Per-step traces of a recorded run and its score (pure: no rclpy).

:func:`load_traces` joins a bag's ``plant_state``, ``reference``, ``valve_command`` and
``controller_state`` on the plant step: one row per step of the last episode in the bag (a reset
restarts the step counter; only the part after the last restart is kept). :func:`score` computes the
objective of eq. (5.1) and the metrics with ``ehss_controller.objective`` (the tuner's own scoring).

Conventions: t = (step - first step) * dt with dt from the recorded plant times; e1 = true (noise-free)
position - r, the tracking error the paper plots; u = the commanded valve current of valve_command.
r and the saturated flag per step come from ``reference`` / ``controller_state`` where they hold the step,
else from the command's own ``reference`` / ``saturated`` fields (the controller publishes those two topics
every ``publish_divider``-th step by default; its command carries them at every step). Steps whose
reference or command message was lost take the previous value (both are held signals);
plant states lost are interpolated between their neighbours; ``BagTraces.info`` counts all of them;
``BagTraces.bag_report`` says what reading the bag skipped (a damaged or cut file).
"""

from __future__ import annotations

import os
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from ehss_controller.objective import metrics
from ehss_record.bag import BagError, BagReader, BagReport
from ehss_record.steps import last_episode, last_per_step


@dataclass
class BagTraces:
    """Aligned per-step arrays of one recorded run (the bag-side counterpart of
    ``ehss_controller.closed_loop.Traces``, which holds a simulated batch)."""

    path: str
    label: str
    controller: str
    step: np.ndarray
    t: np.ndarray            #: [s] from the first kept step
    position: np.ndarray     #: measured x3 [m]
    true_position: np.ndarray
    r: np.ndarray            #: reference [m]
    u: np.ndarray            #: commanded current [A]
    e1: np.ndarray           #: true_position - r [m]
    saturated: np.ndarray | None = None
    dt: float = 1e-3
    info: dict[str, Any] = field(default_factory=dict)
    bag_report: BagReport | None = None  #: what reading the bag skipped (damaged or cut files)


def _topic(topics: set[str], base: str) -> str | None:
    hits = sorted(t for t in topics if t.rsplit('/', 1)[-1] == base)
    return hits[0] if hits else None


def _hold_fill(v: np.ndarray) -> tuple[np.ndarray, int]:
    """NaNs replaced by the previous value (the first by the next): lost messages of a
    zero-order-hold signal. Returns the array and how many values were filled."""
    v = np.asarray(v, dtype=float).copy()
    bad = np.isnan(v)
    n = int(bad.sum())
    if n and n < v.size:
        idx = np.where(~bad, np.arange(v.size), 0)
        np.maximum.accumulate(idx, out=idx)
        first_good = int(np.argmax(~bad))
        idx[:first_good] = first_good
        v = v[idx]
    return v, n


def load_traces(path: str | os.PathLike, label: str | None = None,
                duration: float | None = None) -> BagTraces:
    """Traces of the last episode recorded in a bag (only t <= ``duration`` if given)."""
    reader = BagReader(path)
    topics = set(reader.topics())
    names = {b: _topic(topics, b) for b in ('plant_state', 'reference', 'valve_command', 'controller_state')}
    if names['plant_state'] is None or names['valve_command'] is None:
        raise BagError(f'{path}: a run needs plant_state and valve_command topics (has {sorted(topics)})')
    cols: dict[str, dict[str, list]] = {
        'plant_state': {'step': [], 'time': [], 'position': [], 'true_position': []},
        'reference': {'step': [], 'r': []},
        'valve_command': {'step': [], 'current': [], 'reference': [], 'saturated': []},
        'controller_state': {'step': [], 'saturated': [], 'controller': []},
    }
    by_topic = {v: k for k, v in names.items() if v}
    for raw, msg in reader.decoded(list(by_topic)):
        c = cols[by_topic[raw.topic]]
        for f in c:
            c[f].append(getattr(msg, f, None))   # None: a field the bag's schema lacks (older ValveCommand)
    ps = {k: np.asarray(v) for k, v in cols['plant_state'].items()}
    i0 = last_episode(ps['step'])
    ps = {k: v[i0:] for k, v in ps.items()}
    idx = last_per_step(ps['step'])
    steps = ps['step'][idx]
    ps = {k: v[idx] for k, v in ps.items()}
    # plant states lost in transport: put them back on the step grid, interpolated (counted in info)
    full = np.arange(int(steps[0]), int(steps[-1]) + 1)
    missing_states = int(full.size - steps.size)
    if missing_states:
        ps = {k: (full if k == 'step' else np.interp(full, steps, v.astype(float))) for k, v in ps.items()}
        steps = full

    def per_step(name: str, fld: str, default: float = np.nan, into: np.ndarray | None = None) -> np.ndarray:
        c = cols[name]
        out = np.full(steps.size, default, dtype=object if fld == 'controller' else float) if into is None \
            else into
        if not c['step'] or any(v is None for v in c[fld]):
            return out
        s = np.asarray(c['step'])
        v = np.asarray(c[fld], dtype=object if fld == 'controller' else float)
        j0 = last_episode(s)
        s, v = s[j0:], v[j0:]
        pos = np.searchsorted(steps, s)
        ok = (pos < steps.size) & (steps[np.minimum(pos, steps.size - 1)] == s)
        out[pos[ok]] = v[ok]  # later messages of the same step win
        return out

    u = per_step('valve_command', 'current')
    # the command's own r / saturated at every step it answered (None in bags of the older ValveCommand);
    # reference / controller_state override them where they hold the step
    r_topic = per_step('reference', 'r')
    r_all = per_step('reference', 'r', into=per_step('valve_command', 'reference'))
    r_from_cmd = int(np.sum(np.isnan(r_topic) & ~np.isnan(r_all)))
    sat_all = per_step('controller_state', 'saturated', into=per_step('valve_command', 'saturated'))
    have_cmd = ~np.isnan(u)
    if not have_cmd.any():
        raise BagError(f'{path}: no valve_command answers a recorded plant step')
    # the run is the steps the controller answered (drop a trailing unanswered state)
    last = int(np.nonzero(have_cmd)[0][-1])
    first = int(np.nonzero(have_cmd)[0][0])
    sl = slice(first, last + 1)
    steps_k = steps[sl]
    u, n_u = _hold_fill(u[sl])
    r, n_r = _hold_fill(r_all[sl])
    sat = sat_all[sl] if not np.isnan(sat_all).all() else None
    ctrl_names = [c for c in cols['controller_state']['controller'] if c]
    controller = ctrl_names[-1] if ctrl_names else ''
    times = ps['time'][sl].astype(float)
    dt = float(np.median(np.diff(times))) if times.size > 1 else 1e-3
    if not dt > 0:
        dt = 1e-3
    t = (steps_k - steps_k[0]) * dt
    true_pos = ps['true_position'][sl].astype(float)
    bad = np.nonzero(~np.isfinite(ps['true_position'].astype(float)))[0]  # anywhere in the episode
    nonfinite_from = int(steps[bad[0]]) if bad.size else None
    e1 = true_pos - r
    if duration is not None:
        keep = t <= duration + 1e-9
        steps_k, t, u, r, e1, true_pos = (a[keep] for a in (steps_k, t, u, r, e1, true_pos))
        sat = None if sat is None else sat[keep]
        sl = np.arange(sl.start, sl.stop)[keep]
    return BagTraces(path=str(path), label=label or controller or os.path.basename(str(path)),
                  controller=controller, step=steps_k, t=t, position=ps['position'][sl].astype(float),
                  true_position=true_pos, r=r,
                  u=u, e1=e1, saturated=None if sat is None else np.nan_to_num(sat).astype(bool), dt=dt,
                  info={'filled_commands': n_u, 'filled_references': n_r, 'steps': int(steps_k.size),
                        'references_from_commands': r_from_cmd,
                        'interpolated_states': missing_states, 'nonfinite_from_step': nonfinite_from},
                  bag_report=reader.report)


def score(tr: BagTraces) -> dict[str, float]:
    """Objective (eq. 5.1, 0.01 s samples of e1^2 + u^2) and metrics via ehss_controller.objective."""
    if np.isnan(tr.r).all():
        raise BagError(f'{tr.path}: the bag holds no reference for this run')
    out = {k: float(v) for k, v in metrics(tr.t, tr.e1, tr.u, r=tr.r, saturated=tr.saturated).items()}
    out['duration'] = float(tr.t[-1]) if tr.t.size else 0.0
    out['steps'] = int(tr.t.size)
    return out

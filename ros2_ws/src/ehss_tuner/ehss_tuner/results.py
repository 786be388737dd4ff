"""Results on disk: the controller params YAML, the run's history files, model episodes as bags.

Shared by the tuner node and ``tools/ehss tune`` (one writer for each file).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from pathlib import Path

from .abc import ABCResult, save_history

__all__ = ['params_yaml', 'write_results', 'record_model_episode']


def _fmt_float(v: float) -> str:
    """A float literal that YAML and the rcl params parser both read as a double."""
    s = repr(float(v))
    if 'e' in s and '.' not in s.split('e')[0]:
        a, b = s.split('e')
        s = f'{a}.0e{b}'
    elif '.' not in s and 'e' not in s and s not in ('inf', '-inf', 'nan'):
        s += '.0'
    return s


def params_yaml(law: str, names: Sequence[str], values: Sequence[float], comment: str = '') -> str:
    """A ROS 2 params file for the controller node (any namespace): law + tuned gains."""
    from ehss_controller import laws
    specs = {g.name: g for g in laws.GAIN_TABLE[law]}
    lines = [f'# {line}' for line in comment.splitlines()] + [
        '/**/ehss_controller:', '  ros__parameters:', f'    controller: {law}']
    for n, v in zip(names, values, strict=True):
        lines.append(f'    {law}.{n}: ' + (str(int(round(v))) if specs[n].integer else _fmt_float(v)))
    return '\n'.join(lines) + '\n'


def write_results(out_dir: str | Path, result: ABCResult, law: str, names: Sequence[str],
                  comment: str = '') -> dict[str, Path]:
    """``history.json``, ``history.csv`` and (when the best point and its objective are finite)
    ``params.yaml`` in ``out_dir`` (created); returns the paths written by name (no ``params`` key when
    it was not written)."""
    out = Path(out_dir).expanduser()
    out.mkdir(parents=True, exist_ok=True)
    files = {'history_json': save_history(result, out / 'history.json', names),
             'history_csv': save_history(result, out / 'history.csv', names)}
    p = out / 'params.yaml'
    if len(result.x) and all(math.isfinite(float(v)) for v in result.x) and math.isfinite(float(result.f)):
        p.write_text(params_yaml(law, names, [float(v) for v in result.x], comment=comment))
        files['params'] = p
    return files


def record_model_episode(ev, values: Sequence[float], path: str, namespace: str) -> None:
    """Write a model episode (``ModelEvaluator.episode``) as plant_state / valve_command messages into a
    rosbag2 folder (log time = plant time), so the bag tools treat it like a HIL episode."""
    from ehss_msgs.msg import PlantState, ValveCommand
    from ehss_record.bag import BagWriter
    tr, _ = ev.episode(values)
    ns = namespace.rstrip('/')
    ts, tc = f'{ns}/plant_state', f'{ns}/valve_command'
    with BagWriter(path, {ts: ('ehss_msgs/msg/PlantState', None),
                          tc: ('ehss_msgs/msg/ValveCommand', None)}) as bag:
        for k in range(tr.t.size):
            t_ns = int(round(tr.t[k] * 1e9))
            s = PlantState(step=k, time=float(tr.t[k]), position=float(tr.position[0, k]),
                           velocity=float(tr.velocity[0, k]), load_pressure=float(tr.pressure[0, k]),
                           current=float(tr.u[0, k - 1]) if k else 0.0)
            s.header.stamp.sec, s.header.stamp.nanosec = t_ns // 10 ** 9, t_ns % 10 ** 9
            c = ValveCommand(step=k, current=float(tr.u[0, k]))
            c.header.stamp = s.header.stamp
            bag.write(ts, s, t_ns)
            bag.write(tc, c, t_ns)

"""The shipped params files of the control laws, generated from ``param_specs.TABLE`` (pure, no rclpy).

``config/controller.yaml`` holds every node parameter and gain at its default (``TABLE.yaml``); each law
also has its own file that selects it and lists its gains (``config/<name>.yaml``): ``backstepping``,
``backstepping_dt``, ``backstepping_paper`` (the paper's Table 2 gains in the paper's literal reading)
and ``backstepping_paper_reread`` (the lab's re-read of the paper's law). ``SHIPPED`` names them;
``render(name)`` gives the text a file must hold (tested), ``write()`` regenerates them all.
"""
from __future__ import annotations

from dataclasses import replace
from pathlib import Path

from ehss_common.params import ParamTable

from . import laws
from .param_specs import TABLE, gain_param

NODE = 'ehss_controller'
CONFIG = Path(__file__).resolve().parents[1] / 'config'

#: file stem -> (law, gain overrides of the GAIN_TABLE defaults, header)
SHIPPED: dict[str, tuple[str, dict[str, float], str]] = {
    'backstepping': ('backstepping', {}, (
        "backstepping: the paper's adaptive backstepping re-derived so that it adapts (the default law):\n"
        'd_hat and dkl_hat from their coefficients in V_dot, the known terms cancelled\n'
        '(docs/controllers.md, "Adaptive backstepping", B1-B9). Settles to < 1 mm on the 0.2 m step with\n'
        'd = 0.1 m/s and stays off the current limit with 0-2 ticks of command delay\n'
        '(studies/study_delay.py).')),
    'backstepping_dt': ('backstepping_dt', {}, (
        'backstepping_dt: sampled-data adaptive backstepping for the 1 kHz loop\n'
        '(docs/backstepping-1khz.md).\n'
        'Gains: robust ABC over command delays 0/2 ticks, current limits 10/50 mA, d = 0/0.1 m/s and the\n'
        "paper's four references (studies/study_delay.py --tune).")),
    'backstepping_paper': ('backstepping_paper', dict(laws.PAPER_BACKSTEPPING), (
        "backstepping_paper: the paper's adaptive backstepping as printed, in its most literal reading\n"
        "(eqs. 3.6-3.10, 3.16, 3.8) with the paper's Table 2 gains lambda = 13.5585, gamma1 = 1e-10\n"
        '(laws.PAPER_BACKSTEPPING). WARNING: at the 1 kHz control rate it drives the valve bang-bang\n'
        'between the current limits, and with SI regressor units its adaptation overflows at 0.13 s\n'
        '(docs/paper-notes.md).')),
    'backstepping_paper_reread': ('backstepping_paper', {}, (
        "backstepping_paper with the lab's re-read options (laws.PAPER_REREAD = the law's defaults):\n"
        'lambda = 5, sat(h/0.5), k_sigma = 1000, Delta F bounds derived from |delta_f| <= F_max, normalised\n'
        'gradient adaptation. Smooth at 1 kHz; objective (5.1) 0.8904 and a 17 mm steady error on the 0.2 m\n'
        'step with d = 0.1 m/s (docs/paper-notes.md). The law of the Table 2 reproduction\n'
        '(experiments.TABLE2).')),
}

USE = 'Use: ros2 run ehss_controller controller --ros-args --params-file config/{name}.yaml'


def render(name: str) -> str:
    """Text of ``config/<name>.yaml`` (``controller`` for the node's full table)."""
    if name == 'controller':
        return TABLE.yaml(NODE, header=(
            'ehss_controller parameters with their defaults (generated from\n'
            'ehss_controller.param_specs.TABLE; gains from laws.GAIN_TABLE; docs/controllers.md). Use:\n'
            '  ros2 run ehss_controller controller --ros-args --params-file config/controller.yaml\n'
            '/**/ehss_controller matches the controller node in any namespace (/ehss, /rig2, ...).'))
    law, over, header = SHIPPED[name]
    values = dict(zip(laws.gain_names(law), laws.gain_vector(law, over).tolist(), strict=True))
    specs = [replace(TABLE['controller'], default=law)]
    for g in laws.GAIN_TABLE[law]:
        s = TABLE[gain_param(law, g.name)]
        specs.append(replace(s, default=int(values[g.name]) if g.integer else float(values[g.name])))
    return ParamTable(specs).yaml(NODE, header=header + '\n' + USE.format(name=name))


def write() -> list[Path]:
    """Regenerate every shipped params file; returns their paths."""
    out = []
    for name in ('controller', *SHIPPED):
        path = CONFIG / f'{name}.yaml'
        path.write_text(render(name))
        out.append(path)
    return out


if __name__ == '__main__':
    for p in write():
        print(f'wrote {p}')

"""Declared parameters of the controller node: one ``Spec`` table (pure, no rclpy; ``ehss_common.params``).

``NODE_SPECS`` configure the node; ``GAIN_SPECS`` are every law's gains as ``<law>.<gain>`` parameters,
built from ``laws.GAIN_TABLE`` (range, unit, description; integer options as integer parameters; the
extra rules of ``laws.check_gain``). ``TABLE`` is the node's whole table.
"""
from __future__ import annotations

from functools import partial

from ehss_common.params import ParamTable, Spec
from ehss_common.qos import QOS_SPECS

from . import laws
from .reference import DEFAULT_REFERENCE, problem

LAW_CHOICES: tuple[str, ...] = tuple(sorted(laws.LAW_IDS, key=laws.LAW_IDS.get))


def _check_reference(value: object) -> str | None:
    """A reference spec must parse, load (a CSV file is loaded here, so a missing one is refused) and stay
    finite and inside ``reference.ENVELOPE`` with its derivatives at every time (total: never raises)."""
    why = problem(value)
    return f'bad reference {value!r}: {why}' if why else None


def _check_gain(law: str, name: str, value: object) -> str | None:
    return laws.check_gain(law, name, float(value))


NODE_SPECS: tuple[Spec, ...] = (
    Spec('controller', 'backstepping', 'active control law (bumpless swap at run time)', choices=LAW_CHOICES),
    Spec('reference', str(DEFAULT_REFERENCE), 'reference profile spec, e.g. step:0.2, step:0.3, sine:0.05,1, '
         'multisine:0.05, chirp:0.05,0.1,2,20, smooth_step:0.2,0.5, csv:/path.csv', check=_check_reference),
    Spec('current_limit', laws.DEFAULT_CURRENT_LIMIT,
         'controller current limit |u| <= current_limit (0 = off)', 'A', 0.0, 10.0),
    Spec('bumpless_tau', 0.05, 'decay time constant of the bumpless-transfer offset after a law swap', 's',
         0.0, 100.0),
    Spec('dt', 0.001, 'control period used when plant time does not advance between states', 's', 1e-6, 1.0),
    Spec('publish_divider', 10, 'publish reference and controller_state for the plant steps k with '
         'k % publish_divider == 0 (1 = every step; 10 = 100 Hz at dt = 1 ms); valve_command answers every '
         'step and carries the reference r and the saturated flag the score needs', '', 1, 100000),
    Spec('rt_sched_fifo', False, 'run the loop with SCHED_FIFO (needs privileges; refused -> warning)',
         read_only=True),
    Spec('rt_priority', 50, 'SCHED_FIFO priority', '', 1, 99, read_only=True),
    Spec('rt_timer_slack_ns', 0, 'thread timer slack (0 = leave the default)', 'ns', 0, 10**7,
         read_only=True),
    Spec('rt_cpu', -1, 'pin the process to this CPU (-1 = no pinning)', '', -1, 1023, read_only=True),
    *QOS_SPECS,
)


def gain_param(law: str, name: str) -> str:
    """Parameter name of gain ``name`` of ``law``."""
    return f'{law}.{name}'


def _gain_spec(law: str, g: laws.GainSpec) -> Spec:
    default = int(g.default) if g.integer else float(g.default)
    lo, hi = (int(g.lo), int(g.hi)) if g.integer else (float(g.lo), float(g.hi))
    return Spec(gain_param(law, g.name), default, g.description, g.unit if g.unit not in ('-', '1') else '',
                lo, hi, check=partial(_check_gain, law, g.name))


GAIN_SPECS: tuple[Spec, ...] = tuple(_gain_spec(law, g) for law, specs in laws.GAIN_TABLE.items()
                                     for g in specs)

TABLE = ParamTable(NODE_SPECS + GAIN_SPECS)

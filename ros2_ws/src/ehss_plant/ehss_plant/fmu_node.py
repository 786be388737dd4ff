"""The plant node's FMU side (``model:=fmu``): load the FMU, declare its parameters, publish its outputs.

``FmuIO(node, values)`` opens ``fmu_path`` with the mapping parameters (``fmu_plant.open_fmu``), takes one
probe ``doStep`` of a tick (``FmuModel.probe``; a refusal at either is a ``StartupError`` with the reason:
exit 2, nothing started), declares every tunable/fixed FMU
parameter as a ROS parameter ``fmu.<name>`` (type, start value, min/max as ranges, unit and description
from modelDescription; characters a ROS name cannot hold become ``_``), and publishes every output each
tick on ``fmu_outputs`` (``ehss_msgs/FmuOutputs``). The node dispatches to it (``extensions``); the pure
part is ``fmu_plant``. docs/fmu.md.
"""
from __future__ import annotations

import array
import re

from ehss_common.parameters import StartupError, declare, watch
from ehss_common.params import ParamTable, Spec
from ehss_msgs.msg import FmuOutputs

from .fmu_plant import FmuMapping, FmuRefused, FmuSession, FmuVariable, open_fmu

PREFIX = 'fmu.'
_INT64 = (-2**63, 2**63 - 1)


def ros_name(fmu_name: str) -> str:
    """The ROS parameter name of an FMU parameter: ``fmu.`` + the name with every character outside
    [A-Za-z0-9_.] as ``_`` (empty segments dropped)."""
    s = re.sub(r'[^A-Za-z0-9_.]', '_', fmu_name)
    s = '.'.join(p for p in s.split('.') if p)
    if not s or not (s[0].isalpha() or s[0] == '_'):
        s = 'p_' + s
    return PREFIX + s


def parameter_specs(params: list[FmuVariable]) -> tuple[list[Spec], dict[str, str]]:
    """``Spec`` rows of the FMU's parameters and the ROS -> FMU name map (a clash gets a ``_2`` suffix)."""
    specs, names = [], {}
    for v in params:
        name = ros_name(v.name)
        base, i = name, 2
        while name in names:
            name, i = f'{base}_{i}', i + 1
        names[name] = v.name
        when = 'changes apply at once' if v.variability == 'tunable' else 'changes apply at the next reset'
        desc = f'{v.description + "; " if v.description else ""}FMU {v.variability} parameter {v.name!r} ' \
               f'({v.type}; {when})'
        lo = v.min if v.kind in ('double', 'integer') else None
        hi = v.max if v.kind in ('double', 'integer') else None
        if v.kind == 'integer':   # a ROS integer is int64: UInt64 bounds beyond it are dropped
            lo = None if lo is None or not _INT64[0] <= lo <= _INT64[1] else int(lo)
            hi = None if hi is None or not _INT64[0] <= hi <= _INT64[1] else int(hi)
        specs.append(Spec(name, v.start, desc, v.unit, lo, hi))
    return specs, names


class FmuIO:
    """The FMU of a plant node (see the module docstring)."""

    def __init__(self, node, values: dict) -> None:
        self.node = node
        mapping = FmuMapping(input=values['fmu_input'], position=values['fmu_position'],
                             velocity=values['fmu_velocity'], load_pressure=values['fmu_load_pressure'],
                             acceleration=values['fmu_acceleration'])
        try:
            self.model = open_fmu(values['fmu_path'], mapping, values['fmu_stop_time'])
        except FmuRefused as e:
            node.destroy_node()
            raise StartupError(f'model fmu refused: {e}') from None
        specs, self._names = parameter_specs(self.model.parameters)
        self.table = ParamTable(specs)
        try:
            given = declare(node, self.table)
        except StartupError:
            self.model.close()
            raise
        for ros, fmu_name in self._names.items():
            self.model.set_parameter(fmu_name, given[ros])
        try:
            if self.model.values:
                self.model.initialize()   # the start state with the parameters given at start-up
            self.model.probe(values['dt'])  # one doStep of a tick, then the start state again
        except FmuRefused as e:
            self.model.close()
            node.destroy_node()
            raise StartupError(f'model fmu refused: {e}') from None
        watch(node, self.table, on_change=self._on_change)
        self.publish_outputs = bool(values['publish_fmu_outputs'])
        self._msg = FmuOutputs(names=list(self.model.output_names))
        self.pub = node.create_publisher(FmuOutputs, 'fmu_outputs', 10)
        md = self.model.md
        node.get_logger().info(
            f'FMU {values["fmu_path"]}: FMI {md.fmiVersion} co-simulation {md.modelName!r}, '
            f'{len(self.model.output_names)} outputs, {len(specs)} parameters, mapping {mapping}')

    def make_session(self, params, **kwargs) -> FmuSession:
        """The node's session: the built-in rules, the FMU's ticks."""
        self.session = FmuSession(params, self.model, **kwargs)
        return self.session

    def _on_change(self, changed: dict) -> None:
        for ros, value in changed.items():
            when = self.model.set_parameter(self._names[ros], value)
            if when == 'reset':
                self.node.get_logger().info(f'{ros} = {value!r}: applies at the next ehss_plant/reset')

    # ------------------------------------------------------------------ per tick (node.extensions)
    def published(self, sample: tuple, sec: int, nsec: int) -> None:
        """State k was published: publish every FMU output of step k."""
        if not self.publish_outputs:
            return
        msg = self._msg
        msg.header.stamp.sec, msg.header.stamp.nanosec = sec, nsec
        msg.step, msg.time = int(sample[0]), float(sample[1])
        vals = array.array('d')
        vals.frombytes(self.model.outputs.tobytes())
        msg.values = vals
        msg.failed_steps = int(self.session.c.get('fmu_failed_steps', 0))
        self.pub.publish(msg)

    def take(self, deadline_ns: int | None = None) -> None:
        """No commands of its own."""

    def command_publishers(self) -> int:
        return 0

    def matched(self) -> bool:
        return False

    def after_tick(self) -> None:
        """Nothing after the realtime tick."""

    def problems(self) -> tuple[list[str], list[str]]:
        """(errors, warnings) for /diagnostics: a failed doStep is an error until the reset."""
        s = self.session
        if s.failed_at is not None:
            return [f'FMU doStep failed at step {s.failed_at}: {self.model.failure}; plant frozen, valve '
                    'input 0 A until ehss_plant/reset'], []
        return [], []

    def summary(self) -> dict:
        """FMU figures for the summary and /diagnostics."""
        s = self.session
        return {'model': 'fmu', 'fmu_failed_steps': s.c.get('fmu_failed_steps', 0),
                'fmu_failure': self.model.failure, 'fmu_failed_at_step': s.failed_at}

    def close(self) -> None:
        self.model.close()

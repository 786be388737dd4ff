"""Declared parameters as data: one ``Spec`` table per node (pure, no rclpy).

The generate_parameter_library pattern without code generation: a node lists its parameters once, as
``Spec`` rows (name, default, description, unit, range, choices, read-only, array length, extra check);
everything else is derived from that table:

- the ``ParameterDescriptor`` of each parameter (``ehss_common.parameters.descriptor``: ranges become
  ``FloatingPointRange`` / ``IntegerRange``, choices and array lengths are listed in
  ``additional_constraints`` and in the description, so ``ros2 param describe`` shows them);
- the validation of every change (``ParamTable.validate``: one reason string, all-or-nothing, with a
  cross-field hook) in the set-parameters callback and at start-up;
- the params YAML with every default (``ParamTable.yaml``) and the docs table (``ParamTable.markdown``).

The parameter type follows the default: ``bool``, ``int`` (integer), ``float`` (double), ``str``, or a
list/tuple of floats, ints or strings (arrays). An integer where a double is declared is accepted and
converted (YAML ``5`` for ``5.0``), never the other way round.
"""
from __future__ import annotations

import math
from collections.abc import Callable, Iterable, Mapping
from dataclasses import dataclass

#: cross-field hook: merged name -> value mapping after the change; returns a reason or ''
CrossCheck = Callable[[Mapping[str, object]], str]

KINDS = ('bool', 'integer', 'double', 'string', 'bool_array', 'integer_array', 'double_array', 'string_array')


class ParameterError(ValueError):
    """A parameter value that cannot be accepted; ``str(exc)`` is the reason shown to the user."""


@dataclass(frozen=True)
class Spec:
    """One declared parameter.

    ``lo``/``hi`` bound numbers (inclusive; elementwise for arrays), ``choices`` bound strings,
    ``length`` fixes an array's length, ``read_only`` parameters are set only at start-up (command line
    or params file), ``check(value) -> reason | None`` adds a rule the other fields cannot express.
    """

    name: str
    default: object
    description: str
    unit: str = ''
    lo: float | None = None
    hi: float | None = None
    choices: tuple[str, ...] = ()
    read_only: bool = False
    length: int | None = None
    check: Callable[[object], str | None] | None = None

    def __post_init__(self) -> None:
        kind = self.kind  # raises on an unsupported default
        if self.choices and kind not in ('string', 'string_array'):
            raise TypeError(f'{self.name}: choices need a string default')
        if self.choices and kind == 'string' and self.default not in self.choices:
            raise TypeError(f'{self.name}: default {self.default!r} is not one of its choices')

    @property
    def kind(self) -> str:
        """The ROS parameter type: one of ``KINDS``."""
        return kind_of(self.default, self.name)

    @property
    def is_array(self) -> bool:
        return self.kind.endswith('_array')

    def constraints(self) -> str:
        """Human-readable constraints (the descriptor's ``additional_constraints``)."""
        parts = []
        if self.choices:
            parts.append('one of: ' + ', '.join(self.choices))
        if self.is_array and self.length is not None:
            parts.append(f'exactly {self.length} elements')
        if self.lo is not None or self.hi is not None:
            rng = f'[{_num(self.lo, "-inf")}, {_num(self.hi, "inf")}]'
            parts.append(('each element in ' if self.is_array else 'in ') + rng)
        if self.read_only:
            parts.append('start-up only (read-only while running)')
        return '; '.join(parts)

    def full_description(self) -> str:
        """Description with unit and constraints (what ``ros2 param describe`` prints)."""
        text = self.description
        if self.unit and f'[{self.unit}]' not in text:
            text += f' [{self.unit}]'
        c = self.constraints()
        return f'{text} ({c})' if c else text


def kind_of(value: object, name: str = '') -> str:
    """The parameter type a default value declares (``KINDS``)."""
    if isinstance(value, bool):
        return 'bool'
    if isinstance(value, int):
        return 'integer'
    if isinstance(value, float):
        return 'double'
    if isinstance(value, str):
        return 'string'
    if isinstance(value, list | tuple) and value:
        first = kind_of(value[0], name)
        if first in ('bool', 'integer', 'double', 'string') and all(kind_of(v, name) == first for v in value):
            return first + '_array'
    raise TypeError(f'parameter {name!r}: unsupported default {value!r} '
                    '(a scalar or a non-empty homogeneous list)')


def _num(v: float | None, none: str) -> str:
    if v is None:
        return none
    return f'{v:g}' if isinstance(v, float) else str(v)


def _scalar_reason(spec: Spec, v: object, what: str) -> str:
    base = spec.kind.removesuffix('_array')
    if base == 'bool':
        return '' if isinstance(v, bool) else f'{what} must be true or false, got {v!r}'
    if base == 'string':
        if not isinstance(v, str):
            return f'{what} must be a string, got {v!r}'
        if spec.choices and v not in spec.choices:
            return f'unknown {what} {v!r}; expected one of: {", ".join(spec.choices)}'
        return ''
    if isinstance(v, bool) or not isinstance(v, int | float):
        return f'{what} must be {"an integer" if base == "integer" else "a number"}, got {v!r}'
    if base == 'integer' and not isinstance(v, int):
        return f'{what} must be an integer, got {v!r}'
    if not math.isfinite(float(v)):
        return f'{what} must be finite, got {v!r}'
    unit = f' {spec.unit}' if spec.unit else ''
    if spec.lo is not None and v < spec.lo:
        return f'{what} = {v:g} is below {_num(spec.lo, "")}{unit} (range [{_num(spec.lo, "-inf")}, ' \
               f'{_num(spec.hi, "inf")}])'
    if spec.hi is not None and v > spec.hi:
        return f'{what} = {v:g} is above {_num(spec.hi, "")}{unit} (range [{_num(spec.lo, "-inf")}, ' \
               f'{_num(spec.hi, "inf")}])'
    return ''


def coerce(spec: Spec, value: object) -> object:
    """``value`` as the spec's type where that is lossless (int -> float for doubles, tuple -> list)."""
    base = spec.kind.removesuffix('_array')
    if spec.is_array:
        if isinstance(value, list | tuple) or hasattr(value, 'tolist'):
            seq = list(value.tolist() if hasattr(value, 'tolist') else value)
            if base == 'double':
                seq = [float(v) if isinstance(v, int) and not isinstance(v, bool) else v for v in seq]
            return seq
        return value
    if base == 'double' and isinstance(value, int) and not isinstance(value, bool):
        return float(value)
    return value


def check_value(spec: Spec, value: object) -> str:
    """Reason why ``value`` is not acceptable for ``spec`` ('' when it is). Total: a check that raises
    gives its exception's text as the reason."""
    try:
        return _check_value(spec, value)
    except Exception as exc:  # noqa: BLE001 - a validator never throws
        return f'{spec.name}: value {_short(value)} refused: {exc or type(exc).__name__}'


def _short(value: object) -> str:
    text = repr(value)
    return text if len(text) <= 80 else text[:77] + '...'


def _check_value(spec: Spec, value: object) -> str:
    value = coerce(spec, value)
    if spec.is_array:
        if not isinstance(value, list):
            return f'{spec.name} must be a list, got {value!r}'
        if spec.length is not None and len(value) != spec.length:
            return f'{spec.name} must have exactly {spec.length} elements, got {len(value)}: {value!r}'
        if not value:
            return f'{spec.name} must not be empty'
        for i, v in enumerate(value):
            reason = _scalar_reason(spec, v, f'{spec.name}[{i}]')
            if reason:
                return reason
    else:
        reason = _scalar_reason(spec, value, spec.name)
        if reason:
            return reason
    if spec.check is not None:
        return spec.check(value) or ''
    return ''


class ParamTable:
    """The parameters of one node: ordered ``Spec`` rows with lookup, validation and documentation."""

    def __init__(self, specs: Iterable[Spec], cross: CrossCheck | None = None) -> None:
        self.specs: dict[str, Spec] = {}
        for s in specs:
            if s.name in self.specs:
                raise ValueError(f'parameter {s.name!r} is listed twice')
            self.specs[s.name] = s
        self.cross = cross

    def __iter__(self):
        return iter(self.specs.values())

    def __contains__(self, name: object) -> bool:
        return name in self.specs

    def __getitem__(self, name: str) -> Spec:
        return self.specs[name]

    def __len__(self) -> int:
        return len(self.specs)

    def names(self) -> tuple[str, ...]:
        return tuple(self.specs)

    def defaults(self) -> dict[str, object]:
        return {n: coerce(s, s.default) for n, s in self.specs.items()}

    def validate(self, changes: Mapping[str, object], current: Mapping[str, object] | None = None, *,
                 startup: bool = False) -> str:
        """Reason why applying ``changes`` to ``current`` is refused ('' when every change is fine).

        All-or-nothing: the first problem found refuses the whole set. Names not in the table are ignored
        (``use_sim_time`` and other parameters rclpy declares). Read-only parameters may only be given at
        start-up (``startup=True``). The cross-field hook sees the merged values. Total: never raises."""
        try:
            return self._validate(changes, current, startup)
        except Exception as exc:  # noqa: BLE001 - a validator never throws
            return f'parameters refused: {exc or type(exc).__name__}'

    def _validate(self, changes: Mapping[str, object], current: Mapping[str, object] | None,
                  startup: bool) -> str:
        for name, value in changes.items():
            spec = self.specs.get(name)
            if spec is None:
                continue
            if spec.read_only and not startup:
                return f'{name} is read-only: it can only be set at start-up (restart the node with it)'
            reason = check_value(spec, value)
            if reason:
                return reason
        if self.cross is None:
            return ''
        merged = dict(self.defaults() if current is None else current)
        merged.update({k: coerce(self.specs[k], v) for k, v in changes.items() if k in self.specs})
        return self.cross(merged) or ''

    def yaml(self, node: str, header: str = '') -> str:
        """A params file with every default and its description (``/**/<node>``: any namespace)."""
        lines = [f'# {ln}' if ln else '#' for ln in header.splitlines()] if header else []
        lines += [f'/**/{node}:', '  ros__parameters:']
        nested: dict[str, list[Spec]] = {}
        for s in self.specs.values():
            if '.' in s.name:
                nested.setdefault(s.name.split('.', 1)[0], []).append(s)
            else:
                lines.append(f'    {s.name}: {_yaml_value(s.default)}  # {s.full_description()}')
        for group, specs in nested.items():
            lines.append(f'    {group}:')
            for s in specs:
                lines.append(f'      {s.name.split(".", 1)[1]}: {_yaml_value(s.default)}  # '
                             f'{s.full_description()}')
        return '\n'.join(lines) + '\n'

    def markdown(self) -> str:
        """The docs table: parameter, default, constraints, meaning."""
        rows = ['| parameter | default | constraints | meaning |', '|---|---|---|---|']
        for s in self.specs.values():
            desc = s.description.replace('|', '\\|')
            unit = f' [{s.unit}]' if s.unit and f'[{s.unit}]' not in s.description else ''
            cons = s.constraints().replace('|', '\\|')
            rows.append(f'| `{s.name}` | {_yaml_value(s.default)} | {cons} | {desc}{unit} |')
        return '\n'.join(rows) + '\n'


def _yaml_value(v: object) -> str:
    if isinstance(v, bool):
        return 'true' if v else 'false'
    if isinstance(v, str):
        return "''" if v == '' else "'" + v.replace("'", "''") + "'"
    if isinstance(v, float):
        if not math.isfinite(v):
            return '.nan' if math.isnan(v) else ('.inf' if v > 0 else '-.inf')
        mant, _, exp = repr(v).partition('e')
        if '.' not in mant:
            mant += '.0'  # YAML 1.1 (rcl's parser) reads 1e-10 as a string, 1.0e-10 as a double
        return mant + ('e' + exp if exp else '')
    if isinstance(v, list | tuple):
        return '[' + ', '.join(_yaml_value(x) for x in v) + ']'
    return str(v)

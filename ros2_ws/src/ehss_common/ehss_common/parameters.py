"""Declare and validate a node's parameters from its ``ParamTable`` (the rclpy side of ``params``).

One way for every node of the lab::

    TABLE = ParamTable([Spec('rate', 10.0, 'publish rate', 'Hz', 0.1, 1e3), ...], cross=my_check)

    class MyNode(Node):
        def __init__(self):
            super().__init__('my_node')
            self.cfg = declare(self, TABLE)          # start-up values, validated (StartupError on a bad one)
            watch(self, TABLE, on_change=self._apply)  # run-time changes: validated, then applied

``declare`` builds each ``ParameterDescriptor`` from the spec (``descriptor``), declares it with the
command-line / params-file override, checks the start-up values with the table (including the
cross-field hook) and raises ``StartupError`` with the reason; ``ehss_common.node_main.run_node`` turns
that into exit code 2 and one line on stderr. ``watch`` installs the set-parameters callback
(all-or-nothing, a reason string on refusal) and a post-set callback that hands the accepted values to
the node.
"""
from __future__ import annotations

from collections.abc import Callable, Mapping

from rcl_interfaces.msg import FloatingPointRange, IntegerRange, ParameterDescriptor, SetParametersResult
from rclpy.exceptions import InvalidParameterTypeException, InvalidParameterValueException, ParameterException
from rclpy.node import Node
from rclpy.parameter import Parameter

from .params import ParamTable, Spec, coerce

_FLOAT_INF = 1.7976931348623157e308
_INT_MIN, _INT_MAX = -(2**63), 2**63 - 1


class StartupError(ValueError):
    """A start-up parameter that cannot be accepted (the message is the reason)."""


def descriptor(spec: Spec) -> ParameterDescriptor:
    """The ``ParameterDescriptor`` of a spec: description with unit and constraints, range, read-only.

    Numeric bounds become ``FloatingPointRange`` / ``IntegerRange`` (step 0 = continuous; arrays carry
    the elementwise bounds in ``additional_constraints`` only, since rclpy applies ranges to scalars);
    choices and array lengths are listed in ``additional_constraints`` and in the description."""
    d = ParameterDescriptor(description=spec.full_description(), read_only=spec.read_only,
                            additional_constraints=spec.constraints())
    if spec.lo is None and spec.hi is None or spec.is_array:
        return d
    if spec.kind == 'double':
        lo = -_FLOAT_INF if spec.lo is None else float(spec.lo)
        hi = _FLOAT_INF if spec.hi is None else float(spec.hi)
        d.floating_point_range = [FloatingPointRange(from_value=lo, to_value=hi, step=0.0)]
    elif spec.kind == 'integer':
        lo = _INT_MIN if spec.lo is None else int(spec.lo)
        hi = _INT_MAX if spec.hi is None else int(spec.hi)
        d.integer_range = [IntegerRange(from_value=lo, to_value=hi, step=0)]
    return d


def _value(node: Node, spec: Spec) -> object:
    return coerce(spec, node.get_parameter(spec.name).value)


def declare(node: Node, table: ParamTable) -> dict[str, object]:
    """Declare every parameter of ``table`` on ``node``; return the validated start-up values.

    Raises ``StartupError`` with the reason for a value of the wrong type, out of range, not one of the
    choices, or refused by a spec check or the table's cross-field hook. The node is destroyed first: a
    half-built node left to the garbage collector after ``rclpy.shutdown`` crashes the interpreter at
    exit (seen: exit code -11 after the reason was printed)."""
    try:
        return _declare(node, table)
    except StartupError:
        node.destroy_node()
        raise


def _declare(node: Node, table: ParamTable) -> dict[str, object]:
    for spec in table:
        try:
            node.declare_parameter(spec.name, coerce(spec, spec.default), descriptor(spec))
        except InvalidParameterTypeException as exc:
            raise StartupError(f'{spec.name} must be of type {spec.kind} '
                               f'(e.g. {_example(spec)}): {_rclpy_reason(exc, spec.name)}') from None
        except InvalidParameterValueException as exc:
            cons = spec.constraints()
            extra = f' ({cons})' if cons else ''
            raise StartupError(f'{spec.name}: {_rclpy_reason(exc, spec.name)}{extra}') from None
        except ParameterException as exc:
            raise StartupError(f'{spec.name}: {exc}') from None
    values = {spec.name: _value(node, spec) for spec in table}
    reason = table.validate(values, values, startup=True)
    if reason:
        raise StartupError(reason)
    return values


def _example(spec: Spec) -> str:
    return {'double': '5.0, not 5', 'integer': '5, not 5.0', 'bool': 'true or false',
            'string': "'text'"}.get(spec.kind, repr(spec.default))


def _rclpy_reason(exc: Exception, name: str) -> str:
    text = str(exc).strip()
    i = text.find('Reason:')
    text = text[i + len('Reason:'):].strip() if i >= 0 else text
    return text.removesuffix(f': {name}').strip()


def current_values(node: Node, table: ParamTable) -> dict[str, object]:
    """Present values of the table's parameters on ``node``."""
    return {spec.name: _value(node, spec) for spec in table}


def watch(node: Node, table: ParamTable, on_change: Callable[[dict[str, object]], None] | None = None,
          extra: Callable[[Mapping[str, object]], str] | None = None) -> None:
    """Validate every run-time change with ``table`` (and ``extra``: a check that needs the node, e.g.
    loading a file) before rclpy stores it; after it is stored, call ``on_change({name: value})``.

    The set is refused as a whole with the first reason found (``SetParametersResult.reason``). Total:
    a check that raises refuses the set with the exception's text (never kills the node); a failing
    ``on_change`` is logged as an error."""

    def on_set(params: list[Parameter]) -> SetParametersResult:
        try:
            changes = {p.name: p.value for p in params if p.name in table}
            if not changes:
                return SetParametersResult(successful=True)
            reason = table.validate(changes, current_values(node, table))
            if not reason and extra is not None:
                reason = extra({k: coerce(table[k], v) for k, v in changes.items()}) or ''
        except Exception as exc:  # noqa: BLE001 - a validator never throws
            reason = f'parameters refused: {exc or type(exc).__name__}'
        return SetParametersResult(successful=not reason, reason=str(reason))

    node.add_on_set_parameters_callback(on_set)
    if on_change is not None:
        def post_set(params: list[Parameter]) -> None:
            changed = {p.name: coerce(table[p.name], p.value) for p in params if p.name in table}
            if changed:
                try:
                    on_change(changed)
                except Exception as exc:  # noqa: BLE001 - the node keeps running; the failure is said
                    node.get_logger().error(f'applying {sorted(changed)} failed: {exc!r}')
        node.add_post_set_parameters_callback(post_set)

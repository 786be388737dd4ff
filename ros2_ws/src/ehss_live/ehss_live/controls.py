"""Steering a rig from a viewer: the bridge's Foxglove services (pure: no rclpy).

Two services are advertised (request and response JSON, schemas below), callable from the
dashboard and from Foxglove's Service Call panel:

- ``<ns>/live/set_parameter`` ``{"node": "ehss_controller", "name": "controller", "value": "smc"}``:
  sets one parameter of a lab node through its ROS parameter service. The JSON value is converted to
  the parameter's declared type (an integer is accepted for a double). A refusal by the node (its
  set-parameters callback's reason, e.g. an unknown law or a value out of range) fails the call with
  that reason.
- ``<ns>/live/reset`` ``{"controller": true, "seed_offset": 0}``: resets the plant
  (``ehss_plant/reset``) and, unless ``controller`` is false, the controller's adaptive state
  (``ehss_controller/reset``).

A failed call answers with the protocol's service-call failure, whose message is
``Refused: <reason>``.
"""

from __future__ import annotations

import json
import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, Protocol

SET_PARAMETER = 'live/set_parameter'
RESET = 'live/reset'

SET_PARAMETER_REQUEST = {
    'title': 'ehss_live/SetParameterRequest', 'type': 'object', 'required': ['name', 'value'],
    'properties': {
        'node': {'type': 'string', 'description': 'node name, relative to the rig namespace '
                                                  '(default ehss_controller)'},
        'name': {'type': 'string', 'description': 'parameter name, e.g. controller or current_limit'},
        'value': {'description': 'new value (converted to the parameter type)'},
    },
}
RESET_REQUEST = {
    'title': 'ehss_live/ResetRequest', 'type': 'object',
    'properties': {
        'controller': {'type': 'boolean', 'description': 'also reset the controller (default true)'},
        'seed_offset': {'type': 'integer', 'minimum': 0,
                        'description': 'added to the plant seed for this episode (default 0)'},
    },
}

# rcl_interfaces/msg/ParameterType codes
P_NOT_SET, P_BOOL, P_INTEGER, P_DOUBLE, P_STRING = 0, 1, 2, 3, 4
P_BYTE_ARRAY, P_BOOL_ARRAY, P_INTEGER_ARRAY, P_DOUBLE_ARRAY, P_STRING_ARRAY = 5, 6, 7, 8, 9
_TYPE_NAMES = {P_BOOL: 'bool', P_INTEGER: 'integer', P_DOUBLE: 'double', P_STRING: 'string',
               P_BYTE_ARRAY: 'byte array', P_BOOL_ARRAY: 'bool array', P_INTEGER_ARRAY: 'integer array',
               P_DOUBLE_ARRAY: 'double array', P_STRING_ARRAY: 'string array'}


class Refused(Exception):
    """A request the bridge or the node refused; the text is the reason shown to the user."""


class RosBackend(Protocol):
    """What the services need from ROS (implemented by the bridge node)."""

    def parameter_type(self, node: str, name: str) -> int: ...
    def set_parameter(self, node: str, name: str, ptype: int, value: Any) -> tuple[bool, str]: ...
    def reset_plant(self, seed_offset: int) -> tuple[bool, str]: ...
    def reset_controller(self) -> tuple[bool, str]: ...


def _as_integer(v: Any) -> int | None:
    if isinstance(v, int) and not isinstance(v, bool):
        return v
    return int(v) if isinstance(v, float) and v.is_integer() else None


def _as_double(v: Any) -> float | None:
    return float(v) if isinstance(v, int | float) and not isinstance(v, bool) and math.isfinite(v) else None


_CONVERT = {P_BOOL: lambda v: v if isinstance(v, bool) else None, P_INTEGER: _as_integer,
            P_DOUBLE: _as_double, P_STRING: lambda v: v if isinstance(v, str) else None}


def _scalar(ptype: int, v: Any, name: str) -> Any:
    out = _CONVERT[ptype](v)
    if out is None:
        kind = _TYPE_NAMES[ptype]
        raise Refused(f'{name} is a {kind} parameter; {json.dumps(v)} is not a (finite) {kind}')
    return out


def convert_value(ptype: int, value: Any, name: str) -> Any:
    """The JSON ``value`` as a Python value of ROS parameter type ``ptype``; :class:`Refused` if not."""
    if ptype == P_NOT_SET:
        raise Refused(f'parameter {name!r} is not declared by the node')
    if ptype in (P_BOOL, P_INTEGER, P_DOUBLE, P_STRING):
        return _scalar(ptype, value, name)
    if ptype == P_BYTE_ARRAY:
        raise Refused(f'{name} is a byte-array parameter, which the live view does not set')
    if not isinstance(value, list):
        raise Refused(f'{name} is a {_TYPE_NAMES[ptype]} parameter; give a JSON list')
    inner = {P_BOOL_ARRAY: P_BOOL, P_INTEGER_ARRAY: P_INTEGER, P_DOUBLE_ARRAY: P_DOUBLE,
             P_STRING_ARRAY: P_STRING}[ptype]
    return [_scalar(inner, v, f'{name}[{i}]') for i, v in enumerate(value)]


def node_name(name: Any, namespace: str) -> str:
    """Fully qualified node name (``ehss_controller`` -> ``/ehss/ehss_controller``)."""
    if not isinstance(name, str) or not name.strip('/'):
        raise Refused(f'node must be a node name, not {json.dumps(name)}')
    if name.startswith('/'):
        return name
    return f"{namespace.rstrip('/')}/{name}"


def _request(payload: bytes) -> dict[str, Any]:
    try:
        req = json.loads(payload.decode() or '{}')
    except (UnicodeDecodeError, ValueError) as exc:
        raise Refused(f'request is not JSON: {exc}') from None
    if not isinstance(req, dict):
        raise Refused('request must be a JSON object')
    return req


@dataclass
class Controls:
    """The service handlers, bound to a rig namespace and a ROS backend."""

    backend: RosBackend
    namespace: str = '/ehss'
    controller_node: str = 'ehss_controller'

    def set_parameter(self, payload: bytes) -> bytes:
        req = _request(payload)
        node = node_name(req.get('node', self.controller_node), self.namespace)
        name = req.get('name')
        if not isinstance(name, str) or not name:
            raise Refused('name must be a parameter name')
        if 'value' not in req:
            raise Refused('value is missing')
        ptype = self.backend.parameter_type(node, name)
        value = convert_value(ptype, req['value'], name)
        ok, reason = self.backend.set_parameter(node, name, ptype, value)
        if not ok:
            raise Refused(f'{node} refused {name}={json.dumps(req["value"])}: {reason or "no reason given"}')
        return json.dumps({'node': node, 'name': name, 'value': value}).encode()

    def reset(self, payload: bytes) -> bytes:
        req = _request(payload)
        seed = req.get('seed_offset', 0)
        if not isinstance(seed, int) or isinstance(seed, bool) or seed < 0:
            raise Refused(f'seed_offset must be an integer >= 0, not {json.dumps(seed)}')
        ok, msg = self.backend.reset_plant(seed)
        if not ok:
            raise Refused(f'plant reset refused: {msg}')
        out = {'plant': msg or 'reset'}
        if req.get('controller', True):
            ok, cmsg = self.backend.reset_controller()
            if not ok:
                raise Refused(f'plant reset, but the controller reset failed: {cmsg}')
            out['controller'] = cmsg
        return json.dumps(out).encode()

    def handlers(self) -> dict[str, tuple[dict[str, Any], Callable[[bytes], bytes]]]:
        """Relative service name -> (request JSON schema, handler(payload) -> response bytes)."""
        return {SET_PARAMETER: (SET_PARAMETER_REQUEST, self.set_parameter),
                RESET: (RESET_REQUEST, self.reset)}

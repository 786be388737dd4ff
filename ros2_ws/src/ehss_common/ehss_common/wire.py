"""The lab's per-tick messages as fixed CDR layouts (``ehss_common.cdr.Layout``), built once.

Field order of each ``pack(...)`` / ``unpack(...)`` is the message definition's (``LAYOUT.fields``):

- ``PLANT_STATE``: stamp sec, nanosec, step, time, position, velocity, load_pressure, acceleration,
  current, current_commanded, true_position, true_velocity, true_load_pressure, disturbance,
  load_stiffness, damping, bulk_modulus, valve_closed_by_watchdog (empty frame_id).
- ``VALVE_COMMAND``: stamp sec, nanosec, step, current, reference, saturated.
- ``JOINT_STATE``: stamp sec, nanosec, position, velocity, effort of the one joint ``piston``.
- ``CLOCK``: sec, nanosec.
- ``REFERENCE``: stamp sec, nanosec, step, r, r_dot, r_ddot, r_dddot (``reference_layout(profile)``:
  the profile name is a string, so one layout per profile).
- ``controller_state_layout(law)``: stamp sec, nanosec, step, e1, e2, e3, output, output_unlimited,
  saturated, then the law's estimates (names fixed per law).
"""
from __future__ import annotations

from functools import cache

from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import JointState

from ehss_msgs.msg import ControllerState, PlantState, Reference, ValveCommand

from .cdr import Layout

_NO_FRAME = {'header.frame_id': ''}

PLANT_STATE = Layout(PlantState, _NO_FRAME)
VALVE_COMMAND = Layout(ValveCommand, _NO_FRAME)
JOINT_STATE = Layout(JointState, {**_NO_FRAME, 'name': ['piston'], 'position': 1, 'velocity': 1, 'effort': 1})
CLOCK = Layout(Clock)


@cache
def reference_layout(profile: str) -> Layout:
    """Layout of a ``Reference`` of profile ``profile``."""
    return Layout(Reference, {**_NO_FRAME, 'profile': profile})


@cache
def controller_state_layout(law: str, estimate_names: tuple[str, ...]) -> Layout:
    """Layout of a ``ControllerState`` of law ``law`` with these estimate names."""
    return Layout(ControllerState, {**_NO_FRAME, 'controller': law, 'estimate_names': list(estimate_names),
                                    'estimates': len(estimate_names)})


def stamp(ns: int) -> tuple[int, int]:
    """(sec, nanosec) of a time in integer nanoseconds (builtin_interfaces/Time; sec may be negative)."""
    sec, nsec = divmod(int(ns), 1_000_000_000)
    return sec, nsec

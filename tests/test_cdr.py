"""ehss_common.cdr / wire: the fixed CDR layouts are bit-exact against rclpy.serialization (pure: no DDS).

For every lab message: packing values gives the bytes ``serialize_message`` gives for the same message
outside the padding bytes (which Fast DDS leaves uninitialised), ``deserialize_message`` reads the packed
bytes back to the same values, and unpacking serialized bytes gives the values; bytes of another layout
(a frame_id, another sequence length) are recognised and decoded through rclpy instead.
"""
from __future__ import annotations

import math
import random

import pytest
from rclpy.serialization import deserialize_message, serialize_message

from ehss_common import wire
from ehss_common.cdr import Layout, LayoutError


def _random_values(layout: Layout, rng: random.Random) -> list:
    vals = []
    for name, code in zip(layout.fields, _codes(layout), strict=True):
        if code == '?':
            vals.append(rng.random() < 0.5)
        elif code == 'i':
            vals.append(rng.randint(-2**31, 2**31 - 1))
        elif code == 'I':
            vals.append(rng.randint(0, 10**9 - 1) if name.endswith('nanosec') else rng.randint(0, 2**32 - 1))
        elif code == 'Q':
            vals.append(rng.randint(0, 2**64 - 1))
        elif code == 'd':
            vals.append(rng.choice([rng.uniform(-1e9, 1e9), -0.0, math.inf, 1e-300, rng.random()]))
        else:
            raise AssertionError(code)
    return vals


def _codes(layout: Layout) -> list[str]:
    return [c for c in layout._var_struct.format if c in 'iIQd?']


LAYOUTS = {
    'plant_state': wire.PLANT_STATE,
    'valve_command': wire.VALVE_COMMAND,
    'joint_states': wire.JOINT_STATE,
    'clock': wire.CLOCK,
    'reference_step': wire.reference_layout('step'),
    'reference_multisine': wire.reference_layout('multisine'),
    'controller_state_bs': wire.controller_state_layout('backstepping', ('theta_hat_1', 'theta_d_hat')),
    'controller_state_pid': wire.controller_state_layout('pid', ('integrator',)),
}


@pytest.mark.parametrize('name', list(LAYOUTS))
def test_layout_is_bit_exact_against_rclpy_serialization(name):
    layout = LAYOUTS[name]
    rng = random.Random(name)
    for _ in range(200):
        vals = _random_values(layout, rng)
        packed = layout.pack(*vals)
        assert len(packed) == layout.size
        msg = deserialize_message(packed, layout.msg_type)
        assert layout.values_of(msg) == tuple(vals)
        ser = serialize_message(msg)
        assert len(ser) >= layout.size
        assert bytes(b for i, b in enumerate(ser[:layout.size]) if i not in layout.pad_bytes) == \
            bytes(b for i, b in enumerate(packed) if i not in layout.pad_bytes)
        assert all(packed[i] == 0 for i in layout.pad_bytes)
        assert layout.unpack(ser) == tuple(vals) == layout.unpack(packed)
        assert layout.pack_msg(msg) == packed


def test_other_layouts_are_recognised_and_decoded_through_rclpy():
    from ehss_msgs.msg import ControllerState, ValveCommand
    m = ValveCommand(step=12, current=-0.004, reference=0.2, saturated=True)
    m.header.frame_id = 'rig2'
    m.header.stamp.sec, m.header.stamp.nanosec = 3, 5
    data = serialize_message(m)
    assert wire.VALVE_COMMAND.unpack(data) is None
    assert wire.VALVE_COMMAND.unpack_any(data) == (3, 5, 12, -0.004, 0.2, True)
    c = ControllerState(controller='smc', estimate_names=['s'], estimates=[1.0])
    assert wire.controller_state_layout('smc', ('s', 'x')).unpack(serialize_message(c)) is None
    assert wire.controller_state_layout('smc', ('s',)).unpack(serialize_message(c))[-1] == 1.0
    big_endian = b'\x00\x00' + serialize_message(m)[2:]
    assert wire.VALVE_COMMAND.unpack(big_endian) is None


def test_layout_refuses_what_it_cannot_fix():
    from ehss_msgs.msg import ControllerState
    with pytest.raises(LayoutError, match='controller'):
        Layout(ControllerState, {'header.frame_id': ''})
    with pytest.raises(LayoutError, match='no string/sequence'):
        Layout(ControllerState, {'header.frame_id': '', 'controller': 'x', 'estimate_names': [],
                                 'estimates': 0, 'bogus': 1})
    assert wire.stamp(1_500_000_001) == (1, 500_000_001) and wire.stamp(-1) == (-1, 999_999_999)

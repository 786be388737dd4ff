"""The live view's pure parts: the shipped Foxglove layout, channel rates, the loop channel, value
conversion of the steering service (no ROS needed)."""

from __future__ import annotations

import json

import pytest

from rosutil import ROOT

LAYOUT = ROOT / 'docs' / 'foxglove' / 'ehss-lab.json'


def _leaves(node):
    if isinstance(node, str):
        return [node]
    return _leaves(node['first']) + _leaves(node['second'])


def _field_exists(store, type_name: str, path: list[str]) -> bool:
    from rosbags.typesys.base import Nodetype

    for i, name in enumerate(path):
        fields = dict(store.fielddefs[type_name][1])
        if name not in fields:
            return False
        kind, detail = fields[name]
        if kind == Nodetype.NAME:
            type_name = detail
        elif i < len(path) - 1:
            return False   # a field of a primitive or an array: not plottable as one value
    return True


def test_shipped_layout_is_generated_and_names_only_served_channels_and_fields():
    from rosbags.typesys import Stores, get_types_from_msg, get_typestore

    from ehss_live import layout
    from ehss_live.channels import LAB_TOPICS, LOOP_CHANNEL, default_type, resolve
    from ehss_live.loop_status import LOOP_SCHEMA
    from ehss_record.bag import message_definition

    text = LAYOUT.read_text()
    assert text == layout.text(), 'docs/foxglove/ehss-lab.json is stale: python -m ehss_live.layout > it'
    lay = json.loads(text)
    assert set(lay) >= {'configById', 'layout', 'globalVariables'}
    assert sorted(_leaves(lay['layout'])) == sorted(lay['configById'])   # every panel shown, once

    served = {resolve(t, '/ehss'): default_type(t) for t in LAB_TOPICS}
    loop = resolve(LOOP_CHANNEL, '/ehss')
    store = get_typestore(Stores.EMPTY)
    for tname in set(served.values()):
        store.register(get_types_from_msg(message_definition(tname), tname))
    paths = []
    for cfg in lay['configById'].values():
        paths += [s['value'] for s in cfg.get('paths', [])]
        paths += [cfg['topicPath']] if 'topicPath' in cfg else []
    assert len(paths) >= 12
    wanted = {'plant_state.position', 'reference.r', 'plant_state.current', 'controller_state.output',
              'live/loop.current_limit', 'controller_state.e1', 'plant_state.load_pressure',
              'live/loop.on_time_commands', 'live/loop.late_commands', 'live/loop.missing_commands'}
    assert wanted <= {p.removeprefix('/ehss/') for p in paths}
    for p in paths:
        topic, _, field = p.partition('.')
        assert topic in served or topic == loop, p
        if topic == loop:
            assert field == '' or field in LOOP_SCHEMA['properties'], p
        else:
            assert _field_exists(store, served[topic], field.split('.')), p


def test_decimator_is_due_once_per_period_and_never_bursts():
    from ehss_live.channels import Decimator

    d = Decimator(50.0)
    ms = 1_000_000
    due = [t for t in range(0, 1000 * ms, ms) if d.due(t)]      # polled every 1 ms for 1 s
    assert len(due) == 50 and due[1] - due[0] == 20 * ms
    d = Decimator(50.0)
    assert d.due(0) and d.due(500 * ms)                         # a 0.5 s stall ...
    assert not d.due(501 * ms) and d.due(520 * ms)              # ... does not make a burst


def test_rates_parse_with_reasons():
    from ehss_live.channels import parse_rates

    got = parse_rates(['plant_state=200', '/clock=1'], '/rig2')
    assert got == {'/rig2/plant_state': 200.0, '/clock': 1.0}
    for bad, reason in (('plant_state', 'TOPIC=HZ'), ('plant_state=fast', 'not a number'),
                        ('x=0', 'must be in'), ('x=5000', 'must be in'), ('x=nan', 'must be in')):
        with pytest.raises(ValueError, match=reason):
            parse_rates([bad], '/ehss')


def test_loop_message_counts_on_time_from_the_plant_report():
    from ehss_live.loop_status import loop_message, pick_plant_status

    values = {'mode': 'realtime', 'step': '2000', 'ticks': '2000', 'late_commands': '30',
              'missing_commands': '40', 'achieved_rate_hz': '999.800', 'sched': 'SCHED_OTHER',
              'valve_closed_by_watchdog': 'False'}
    m = loop_message(values, controller={'controller': 'smc', 'current_limit': 0.01}, received_s=5.0)
    assert m['on_time_commands'] == 1960 and m['on_time_fraction'] == pytest.approx(0.98)
    assert m['late_commands'] == 30 and m['mode'] == 'realtime' and 'sched' not in m
    assert (m['controller'], m['current_limit'], m['current_limit_low']) == ('smc', 0.01, -0.01)
    # a plant that reports on_time_commands itself is believed; a limit of 0 (off) draws no line
    m = loop_message({**values, 'on_time_commands': '1955'}, controller={'current_limit': 0.0})
    assert m['on_time_commands'] == 1955 and 'current_limit' not in m
    statuses = [('recorder', '/ehss/rec', 0, '', {}),
                ('ehss_plant: plant loop', '/rig2/ehss_plant', 1, 'w', values),
                ('ehss_plant: plant loop', '/ehss/ehss_plant', 0, 'ok', values)]
    assert pick_plant_status(statuses, '/ehss/ehss_plant')[1] == 'ok'
    assert pick_plant_status(statuses, '/other/ehss_plant')[1] == 'w'   # by name when no id matches
    assert pick_plant_status(statuses[:1], '/ehss/ehss_plant') is None


def test_parameter_values_convert_to_the_declared_type_or_are_refused():
    from ehss_live.controls import (
        P_DOUBLE,
        P_DOUBLE_ARRAY,
        P_INTEGER,
        P_NOT_SET,
        P_STRING,
        Refused,
        convert_value,
        node_name,
    )

    assert convert_value(P_DOUBLE, 2, 'kp') == 2.0 and isinstance(convert_value(P_DOUBLE, 2, 'kp'), float)
    assert convert_value(P_INTEGER, 3.0, 'n') == 3
    assert convert_value(P_DOUBLE_ARRAY, [1, 2.5], 'theta') == [1.0, 2.5]
    assert convert_value(P_STRING, 'smc', 'controller') == 'smc'
    for ptype, value, reason in ((P_DOUBLE, 'high', 'is a double parameter'), (P_DOUBLE, True, 'double'),
                                 (P_INTEGER, 2.5, 'integer'), (P_STRING, 3, 'string'),
                                 (P_NOT_SET, 1, 'not declared'), (P_DOUBLE_ARRAY, 1.0, 'JSON list'),
                                 (P_DOUBLE_ARRAY, [1.0, 'x'], r'theta\[1\]')):
        with pytest.raises(Refused, match=reason):
            convert_value(ptype, value, 'theta' if ptype == P_DOUBLE_ARRAY else 'kp')
    assert node_name('ehss_controller', '/rig2/') == '/rig2/ehss_controller'
    assert node_name('/abs/node', '/ehss') == '/abs/node'
    with pytest.raises(Refused, match='node name'):
        node_name('', '/ehss')

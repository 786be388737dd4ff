"""ehss_record.bag: bags written by BagWriter are read back completely by two independent readers
(rosbags AnyReader, mcap_ros2), with exact CDR, installed schema texts, matching QoS; crash and
error behaviour. No DDS here (tests/test_recorder.py records over DDS)."""

from __future__ import annotations

import json
import math
import os
import signal
import time
from pathlib import Path

import pytest
import yaml

from ehss_record.bag import (
    DELIMITER,
    BagError,
    BagReader,
    BagWriter,
    CdrSizer,
    QosSpec,
    message_definition,
    read_metadata,
    recover,
)
from rosutil import ROOT, start_python

VENV_SHARE = ROOT / '.venv' / 'share'
OVERLAY_SHARE = ROOT / 'ros2_ws' / 'install' / 'ehss_msgs' / 'share'
TYPES = {
    '/ehss/plant_state': 'ehss_msgs/msg/PlantState',
    '/ehss/valve_command': 'ehss_msgs/msg/ValveCommand',
    '/ehss/reference': 'ehss_msgs/msg/Reference',
    '/ehss/controller_state': 'ehss_msgs/msg/ControllerState',
    '/ehss/joint_states': 'sensor_msgs/msg/JointState',
    '/clock': 'rosgraph_msgs/msg/Clock',
}


def installed_msg(type_name: str) -> str:
    """The .msg file as installed, found by path (not through ament_index)."""
    parts = type_name.split('/')
    for share in (VENV_SHARE, OVERLAY_SHARE):
        p = share / parts[0] / 'msg' / f'{parts[-1]}.msg'
        if p.exists():
            return p.read_text()
    raise FileNotFoundError(type_name)


#: the value make_message gives a field of each type at step k (``name``: the field's name)
_FIELD_VALUES = {
    'double': lambda name, k: k * 0.001 + len(name),
    **dict.fromkeys(('uint64', 'int64', 'uint32', 'int32'), lambda name, k: k),
    'boolean': lambda name, k: k % 2 == 1,
    'string': lambda name, k: 'x' * (k % 7),
    'sequence<double>': lambda name, k: [k + 0.5] * (k % 3),
    'sequence<string>': lambda name, k: ['piston'] * (k % 3),
}


def make_message(type_name: str, k: int):
    """A message of `type_name` whose fields all depend on k (strings and sequences of varying size)."""
    from ehss_record.bag import message_class

    msg = message_class(type_name)()
    if hasattr(msg, 'header'):
        msg.header.stamp.sec = k // 1000
        msg.header.stamp.nanosec = (k % 1000) * 1_000_000
        msg.header.frame_id = 'f' * (k % 5)
    for name, typ in msg.get_fields_and_field_types().items():
        if name == 'header':
            continue
        if typ == 'builtin_interfaces/Time':
            getattr(msg, name).sec = k
        elif typ in _FIELD_VALUES:
            setattr(msg, name, _FIELD_VALUES[typ](name, k))
    return msg


def write_bag(path: Path, n: int, qos: dict[str, QosSpec] | None = None, **kw) -> dict[str, list]:
    """Write n messages per topic (interleaved, 1 ms apart); return the messages written per topic."""
    written: dict[str, list] = {t: [] for t in TYPES}
    topics = {t: (ty, (qos or {}).get(t)) for t, ty in TYPES.items()}
    with BagWriter(path, topics, **kw) as bag:
        for k in range(n):
            for topic, ty in TYPES.items():
                m = make_message(ty, k)
                bag.write(topic, m, 1_000_000_000 + k * 1_000_000)
                written[topic].append(m)
    return written


def fields_equal(a, b) -> bool:
    """Compare an rclpy message with a decoded (rosbags / mcap_ros2) one field by field."""
    for name in a.get_fields_and_field_types():
        va, vb = getattr(a, name), getattr(b, name)
        if hasattr(va, 'get_fields_and_field_types'):
            if not fields_equal(va, vb):
                return False
        elif isinstance(va, float):
            if not (va == vb or (math.isnan(va) and math.isnan(vb))):
                return False
        elif hasattr(va, 'tolist') or isinstance(va, (list, tuple)):
            if list(va) != list(vb):
                return False
        elif va != vb:
            return False
    return True


def test_schema_texts_are_the_installed_definitions() -> None:
    for ty in TYPES.values():
        text = message_definition(ty)
        parts = text.split('\n' + DELIMITER)
        assert parts[0] == installed_msg(ty)
        names = [ty]
        for part in parts[1:]:
            head, body = part.split('\n', 1)
            assert head.startswith('MSG: ')
            dep = head[5:]
            names.append(dep)
            assert body == installed_msg(dep), dep
        assert len(set(names)) == len(names)
    # the header dependency chain of PlantState, as rosbag2 writes it
    assert 'MSG: std_msgs/Header\n' in message_definition('ehss_msgs/msg/PlantState')
    assert 'MSG: builtin_interfaces/Time\n' in message_definition('ehss_msgs/msg/PlantState')


def test_round_trip_rosbags_and_mcap_ros2(tmp_bag_dir: Path) -> None:
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory
    from rosbags.highlevel import AnyReader
    from rosbags.typesys import Stores, get_typestore

    n = 300
    bag = tmp_bag_dir / 'rt'
    qos = {'/ehss/plant_state': QosSpec(reliability='best_effort', depth=5),
           '/clock': QosSpec(durability='transient_local', depth=1)}
    written = write_bag(bag, n, qos)
    meta = read_metadata(bag)
    assert meta['version'] == 9 and meta['storage_identifier'] == 'mcap'
    assert meta['message_count'] == n * len(TYPES)
    assert meta['duration']['nanoseconds'] == (n - 1) * 1_000_000
    assert meta['starting_time']['nanoseconds_since_epoch'] == 1_000_000_000
    counts = {t['topic_metadata']['name']: t['message_count'] for t in meta['topics_with_message_count']}
    assert counts == {t: n for t in TYPES}

    # rosbags: empty typestore, so types come only from the bag's schemas
    got: dict[str, list] = {t: [] for t in TYPES}
    with AnyReader([bag], default_typestore=get_typestore(Stores.EMPTY)) as reader:
        assert {c.topic: c.msgcount for c in reader.connections} == counts
        by_topic = {c.topic: c for c in reader.connections}
        assert by_topic['/ehss/plant_state'].ext.offered_qos_profiles[0].reliability.name == 'BEST_EFFORT'
        assert by_topic['/clock'].ext.offered_qos_profiles[0].durability.name == 'TRANSIENT_LOCAL'
        last_t = 0
        for conn, t, raw in reader.messages():
            assert t >= last_t
            last_t = t
            msg = reader.deserialize(raw, conn.msgtype)
            # exact CDR: re-serialising the decoded message gives the stored length
            assert len(reader.typestore.serialize_cdr(msg, conn.msgtype)) == len(raw)
            got[conn.topic].append(msg)
    for topic in TYPES:
        assert len(got[topic]) == n
        assert all(fields_equal(a, b) for a, b in zip(written[topic], got[topic], strict=True)), topic

    # mcap_ros2 through the mcap reader; schema/channel metadata as the ros2 profile wants
    with open(bag / 'rt_0.mcap', 'rb') as fh:
        reader = make_reader(fh, decoder_factories=[DecoderFactory()])
        assert reader.get_header().profile == 'ros2'
        summary = reader.get_summary()
        assert {s.encoding for s in summary.schemas.values()} == {'ros2msg'}
        assert {s.name: s.data.decode() for s in summary.schemas.values()} == {
            ty: message_definition(ty) for ty in TYPES.values()}
        assert {c.message_encoding for c in summary.channels.values()} == {'cdr'}
        assert {ci.compression for ci in summary.chunk_indexes} == {'zstd'}
        for ch in summary.channels.values():
            md = yaml.safe_load(ch.metadata['offered_qos_profiles'])
            ty = next(t for t in meta['topics_with_message_count'] if t['topic_metadata']['name'] == ch.topic)
            assert md == ty['topic_metadata']['offered_qos_profiles']
        got2: dict[str, list] = {t: [] for t in TYPES}
        for _schema, channel, _message, decoded in reader.iter_decoded_messages():
            got2[channel.topic].append(decoded)
    for topic in TYPES:
        assert len(got2[topic]) == n
        assert all(fields_equal(a, b) for a, b in zip(written[topic], got2[topic], strict=True)), topic

    # our own reader agrees
    r = BagReader(bag)
    assert sum(1 for _ in r.messages()) == n * len(TYPES) and not r.truncated
    assert {t: i.count for t, i in r.topics().items()} == counts


def test_trailing_cdr_padding_is_trimmed() -> None:
    """rclpy's bytes for an empty JointState carry junk past the end that rosbags rejects."""
    from rclpy.serialization import serialize_message
    from rosbags.serde import SerdeError
    from rosbags.typesys import Stores, get_types_from_msg, get_typestore
    from sensor_msgs.msg import JointState

    ts = get_typestore(Stores.ROS2_KILTED)
    for ty in TYPES.values():
        if ty.startswith('ehss_msgs'):
            ts.register(get_types_from_msg(installed_msg(ty), ty))
    raw = serialize_message(JointState())
    with pytest.raises(SerdeError):
        ts.deserialize_cdr(raw, 'sensor_msgs/msg/JointState')
    trimmed = CdrSizer().trim('sensor_msgs/msg/JointState', raw)
    assert len(trimmed) < len(raw)
    ts.deserialize_cdr(trimmed, 'sensor_msgs/msg/JointState')
    sizer = CdrSizer()
    for ty in TYPES.values():
        for k in range(12):
            m = make_message(ty, k)
            exact = ts.serialize_cdr(ts.deserialize_cdr(sizer.trim(ty, serialize_message(m)), ty), ty)
            assert sizer.length(ty, serialize_message(m)) == len(exact), (ty, k)


def test_refuses_existing_bag_and_reports_unwritable_and_full_disk(tmp_bag_dir: Path) -> None:
    write_bag(tmp_bag_dir / 'a', 2)
    with pytest.raises(BagError, match='not empty'):
        BagWriter(tmp_bag_dir / 'a', {})
    with pytest.raises(BagError, match='Not a directory|failed'):
        BagWriter(Path('/etc/hostname') / 'bag', {})
    # a full disk: the MCAP file is /dev/full, every write returns ENOSPC
    full = tmp_bag_dir / 'full'
    full.mkdir()
    os.symlink('/dev/full', full / 'full_0.mcap')
    with pytest.raises(BagError, match='no space left'):
        with BagWriter(full, {'/ehss/valve_command': ('ehss_msgs/msg/ValveCommand', None)},
                       overwrite=True, chunk_interval=0.01) as bag:
            for k in range(20000):
                bag.write('/ehss/valve_command', make_message('ehss_msgs/msg/ValveCommand', k), k)
                if k % 1000 == 0:
                    time.sleep(0.02)


WRITER = r'''
import sys, time
from ehss_record.bag import BagWriter
from ehss_msgs.msg import ValveCommand
bag = BagWriter(sys.argv[1], {'/ehss/valve_command': ('ehss_msgs/msg/ValveCommand', None)},
                chunk_interval=0.1)
k = 0
flushed = 0
while True:
    m = ValveCommand(step=k, current=k * 1e-3)
    bag.write('/ehss/valve_command', m, 1_000_000 * k)
    k += 1
    if bag.chunks_flushed != flushed:
        flushed = bag.chunks_flushed
        print('flushed', bag.message_count, flush=True)
    time.sleep(0.0005)
'''


def test_sigkill_leaves_a_readable_bag_and_recover_finalises_it(tmp_bag_dir: Path) -> None:
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory
    from rosbags.highlevel import AnyReader

    bag = tmp_bag_dir / 'killed'
    proc = start_python(['-c', WRITER, str(bag)], lifetime=60)
    try:
        deadline = time.monotonic() + 40
        lines: list[str] = []
        while time.monotonic() < deadline:
            lines = [ln for ln in proc.output().splitlines() if ln.startswith('flushed')]
            if len(lines) >= 4:
                break
            time.sleep(0.05)
        assert len(lines) >= 4, proc.output()
        proc.send_signal(signal.SIGKILL)
        proc.wait(10)
    finally:
        proc.stop()
    flushed = int([ln for ln in proc.output().splitlines() if ln.startswith('flushed')][-1].split()[1])
    r = BagReader(bag)
    steps = []
    for _raw, msg in r.decoded():
        steps.append(msg.step)
    assert r.truncated or len(steps) >= flushed  # a kill between chunks leaves a clean cut
    assert len(steps) >= flushed
    assert steps == list(range(len(steps)))  # complete and in order up to the last complete chunk
    meta, _report = recover(bag)
    assert meta['message_count'] == len(steps)
    with AnyReader([bag]) as reader:
        assert [reader.deserialize(raw, c.msgtype).step for c, _t, raw in reader.messages()] == steps
    with open(bag / 'killed_0.mcap', 'rb') as fh:
        reader = make_reader(fh, decoder_factories=[DecoderFactory()])
        assert [m.step for _s, _c, _m, m in reader.iter_decoded_messages()] == steps
    assert json.loads(json.dumps(read_metadata(bag)))['topics_with_message_count'][0]['message_count'] == \
        len(steps)


@pytest.mark.parametrize('compression', ['lz4', 'none'])
def test_other_compressions_read_back(tmp_bag_dir: Path, compression: str) -> None:
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory
    from rosbags.highlevel import AnyReader

    bag = tmp_bag_dir / compression
    written = write_bag(bag, 20, compression=compression, chunk_size=4096)
    with AnyReader([bag]) as reader:
        got = [reader.deserialize(raw, c.msgtype) for c, _t, raw in reader.messages()
               if c.topic == '/ehss/controller_state']
    assert all(fields_equal(a, b) for a, b in zip(written['/ehss/controller_state'], got, strict=True))
    with open(bag / f'{compression}_0.mcap', 'rb') as fh:
        reader = make_reader(fh, decoder_factories=[DecoderFactory()])
        assert {ci.compression for ci in reader.get_summary().chunk_indexes} == \
            {'lz4' if compression == 'lz4' else ''}
        assert sum(1 for _ in reader.iter_decoded_messages()) == 20 * len(TYPES)

"""The recorder over real DDS: the installed `recorder` executable and the in-process BagRecorder
record what real rclpy publishers send; the bags are read back by rosbags and mcap_ros2."""

from __future__ import annotations

import json
import signal
import time
from pathlib import Path

import pytest
from test_bag import TYPES, fields_equal, installed_msg, make_message

from ehss_record.bag import DELIMITER, BagReader, message_class, read_metadata
from rosutil import spin_until, start_executable

pytestmark = pytest.mark.ros


def _publishers(node, depth: int = 10000) -> dict:
    from rclpy.qos import QoSProfile

    return {t: node.create_publisher(message_class(ty), t, QoSProfile(depth=depth))
            for t, ty in TYPES.items()}


def _publish_1khz(executor, pubs: dict, n: int) -> dict[str, list]:
    """Publish n messages on every topic on a 1 ms absolute-deadline grid; return what was sent."""
    sent: dict[str, list] = {t: [] for t in pubs}
    t0 = time.perf_counter()
    for k in range(n):
        for topic, pub in pubs.items():
            m = make_message(TYPES[topic], k)
            pub.publish(m)
            sent[topic].append(m)
        executor.spin_once(timeout_sec=0)
        delay = t0 + (k + 1) * 1e-3 - time.perf_counter()
        if delay > 0:
            time.sleep(delay)
    return sent


def _read_back(bag: Path) -> tuple[dict[str, list], dict[str, list]]:
    """Every message decoded by rosbags (types from the bag only) and by mcap_ros2."""
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory
    from rosbags.highlevel import AnyReader
    from rosbags.typesys import Stores, get_typestore

    a: dict[str, list] = {}
    with AnyReader([bag], default_typestore=get_typestore(Stores.EMPTY)) as reader:
        for conn, _t, raw in reader.messages():
            a.setdefault(conn.topic, []).append(reader.deserialize(raw, conn.msgtype))
    b: dict[str, list] = {}
    with open(next(bag.glob('*.mcap')), 'rb') as fh:
        reader = make_reader(fh, decoder_factories=[DecoderFactory()])
        for schema, channel, _m, msg in reader.iter_decoded_messages():
            b.setdefault(channel.topic, []).append(msg)
            text = schema.data.decode()
            assert text.split('\n' + DELIMITER)[0] == installed_msg(schema.name)
    return a, b


def _wait_output(proc, needle: str, timeout: float) -> bool:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if needle in proc.output():
            return True
        if proc.poll() is not None:
            return needle in proc.output()
        time.sleep(0.05)
    return False


def _final_stats(proc) -> dict:
    lines = [ln for ln in proc.output().splitlines() if ln.startswith('{"recorder":')]
    assert lines, proc.output()
    return json.loads(lines[-1])['recorder']


@pytest.mark.parametrize('stop_signal,loop', [(signal.SIGINT, 'drain'), (signal.SIGTERM, 'drain'),
                                              (signal.SIGINT, 'events')])
def test_recorder_executable_records_everything_and_finalises(ros_context, tmp_bag_dir: Path,
                                                               stop_signal: int, loop: str) -> None:
    """Every message of 1.5 s at 1 kHz on six topics, stored as the publisher's CDR bytes bit for bit
    (trimmed of padding), with the drain loop (default) and the EventsExecutor loop it replaced."""
    from rclpy.node import Node
    from rclpy.serialization import serialize_message

    from ehss_record.bag import CdrSizer

    context, executor = ros_context
    bag = tmp_bag_dir / f'rec_{stop_signal}_{loop}'
    proc = start_executable('ehss_record', 'recorder', ['--ros-args', '-p', f'output:={bag}',
                                                         '-p', 'chunk_interval:=0.2',
                                                         '-p', f'executor:={loop}'],
                            lifetime=90)
    try:
        assert _wait_output(proc, 'recorder_started', 30), proc.output()
        assert 'recorder_ready' not in proc.output()  # ready means matched: nothing is published yet
        node = Node('test_pub', namespace='/ehss', context=context)
        executor.add_node(node)
        pubs = _publishers(node)
        assert _wait_output(proc, 'recorder_ready', 30), proc.output()
        assert spin_until(executor, lambda: all(p.get_subscription_count() >= 1 for p in pubs.values()),
                          20), proc.output()
        n = 1500
        sent = _publish_1khz(executor, pubs, n)
        # reliable QoS, deep queues: give a CPU-starved recorder time to drain, then stop it
        time.sleep(3.0)
        proc.send_signal(stop_signal)
        assert proc.wait(30) == 0, proc.output()
    finally:
        proc.stop()
    stats = _final_stats(proc)
    assert stats['error'] is None
    assert stats['step_gaps'] == 0
    assert {t: s['recorded'] for t, s in stats['topics'].items()} == {t: n for t in TYPES}
    meta = read_metadata(bag)
    assert {t['topic_metadata']['name']: t['message_count'] for t in meta['topics_with_message_count']} == \
        {t: n for t in TYPES}
    assert 'ehss.recorder' in meta['custom_data']
    a, b = _read_back(bag)
    for topic in TYPES:
        assert len(a[topic]) == n and len(b[topic]) == n, topic
        assert all(fields_equal(x, y) for x, y in zip(sent[topic], a[topic], strict=True)), topic
        assert all(fields_equal(x, y) for x, y in zip(sent[topic], b[topic], strict=True)), topic
    # bit for bit: every stored payload decodes to the values published (floats by their bits: both
    # sides re-serialised canonically by rosbags, which zeroes the alignment padding DDS leaves as is)
    from rosbags.typesys import Stores, get_types_from_msg, get_typestore
    from test_bag import installed_msg

    ts = get_typestore(Stores.ROS2_KILTED)
    for ty in TYPES.values():
        if ty.startswith('ehss_msgs'):
            ts.register(get_types_from_msg(installed_msg(ty), ty))

    def canonical(ty: str, data: bytes) -> bytes:
        return bytes(ts.serialize_cdr(ts.deserialize_cdr(data, ty), ty))

    sizer = CdrSizer()
    stored: dict[str, list[bytes]] = {}
    for m in BagReader(bag).messages():
        assert len(m.data) == sizer.length(m.type, m.data)  # trimmed to the exact CDR length
        stored.setdefault(m.topic, []).append(canonical(m.type, m.data))
    for topic, ty in TYPES.items():
        want = [canonical(ty, sizer.trim(ty, serialize_message(x))) for x in sent[topic]]
        assert stored[topic] == want, topic


def test_recorder_sigkill_leaves_readable_bag(ros_context, tmp_bag_dir: Path) -> None:
    from rclpy.node import Node

    from ehss_record.bag import recover

    context, executor = ros_context
    bag = tmp_bag_dir / 'killed'
    proc = start_executable('ehss_record', 'recorder', ['--ros-args', '-p', f'output:={bag}',
                                                         '-p', 'chunk_interval:=0.2',
                                                         '-p', 'topics:=[valve_command]'], lifetime=90)
    try:
        assert _wait_output(proc, 'recorder_started', 30), proc.output()
        node = Node('test_pub_kill', namespace='/ehss', context=context)
        executor.add_node(node)
        pubs = {t: p for t, p in _publishers(node).items() if t == '/ehss/valve_command'}
        assert _wait_output(proc, 'recorder_ready', 30), proc.output()
        assert spin_until(executor, lambda: pubs['/ehss/valve_command'].get_subscription_count() >= 1, 20)
        n = 1500
        _publish_1khz(executor, pubs, n)
        time.sleep(1.0)  # > chunk_interval: everything received is in closed chunks
        proc.kill()
        proc.wait(10)
    finally:
        proc.stop()
    assert '{"recorder":' not in proc.output()  # really killed: no finalisation ran
    r = BagReader(bag)
    steps = [m.step for _raw, m in r.decoded()]
    # the recorder closes an open chunk only when the next message arrives after chunk_interval,
    # or on its 0.1 s poll: 1 s of silence means all n messages are in complete chunks
    assert steps == list(range(n))
    meta, _report = recover(bag)
    assert meta['message_count'] == n
    a, b = _read_back(bag)
    assert [m.step for m in a['/ehss/valve_command']] == list(range(n))
    assert [m.step for m in b['/ehss/valve_command']] == list(range(n))


def test_bag_recorder_in_process(ros_context, tmp_bag_dir: Path) -> None:
    """The library form the tuner uses: a BagRecorder on an existing node and executor."""
    from rclpy.node import Node

    from ehss_record.recorder_node import BagRecorder

    context, executor = ros_context
    rec_node = Node('rec', namespace='/ehss', context=context)
    pub_node = Node('pub', namespace='/ehss', context=context)
    executor.add_node(rec_node)
    executor.add_node(pub_node)
    pubs = _publishers(pub_node)
    from std_msgs.msg import String

    extra = pub_node.create_publisher(String, '/elsewhere/chatter', 10)
    rec = BagRecorder(rec_node, tmp_bag_dir / 'inproc', chunk_interval=0.2, all_topics=True)
    assert spin_until(executor, lambda: (rec.poll(), len(rec.stats) == len(TYPES) + 1)[1], 20)
    assert spin_until(executor, lambda: extra.get_subscription_count() >= 1, 20)
    extra.publish(String(data='not a lab topic'))
    assert spin_until(executor, lambda: all(p.get_subscription_count() >= 1 for p in pubs.values()), 20)
    n = 200
    for k in range(n):
        for topic, pub in pubs.items():
            pub.publish(make_message(TYPES[topic], k))
        executor.spin_once(timeout_sec=0)
    assert spin_until(executor, lambda: rec.writer.message_count == n * len(TYPES) + 1, 20)
    stats = rec.close()
    assert stats['messages'] == n * len(TYPES) + 1 and stats['step_gaps'] == 0
    a, b = _read_back(tmp_bag_dir / 'inproc')
    assert {t: len(v) for t, v in a.items()} == {**{t: n for t in TYPES}, '/elsewhere/chatter': 1}
    assert {t: len(v) for t, v in b.items()} == {**{t: n for t in TYPES}, '/elsewhere/chatter': 1}
    assert b['/elsewhere/chatter'][0].data == 'not a lab topic'

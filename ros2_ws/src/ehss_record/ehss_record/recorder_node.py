"""Recorder: subscribes to the lab's topics and writes them to a rosbag2/MCAP bag (``ros2 run
ehss_record recorder``), and :class:`BagRecorder`, the same recording attached to any node (used by
the tuner for confirmation episodes and by ``tools/ehss demo``).

Subscriptions are made when a topic's first publisher appears, with the publishers' QoS
(best-effort if any publisher is, so nothing is refused) and ``raw=True`` (the bytes go to the bag
untouched but trimmed to their exact CDR length). Lost messages are found, for ehss_msgs types with a
``step`` field, as gaps in the step sequence (``step_gaps``); ``received`` per topic can be compared with
what the publisher sent.

Parameters (see docs/recording.md): ``output`` bag folder, ``topics`` (names, relative ones resolved
in the node's namespace; default: everything the lab publishes), ``all_topics``, ``compression``,
``chunk_interval`` [s], ``chunk_size`` [bytes], ``overwrite``, ``duration`` [s, 0 = until SIGINT/SIGTERM],
``queue_depth``, ``executor``, ``plant_node`` (whose model parameters are stored in the bag's custom_data
for re-simulation). On exit it prints one JSON line ``{"recorder": {...stats}}``; ``kill -USR1`` dumps
the threads' stacks.
"""

from __future__ import annotations

import json
import struct
import sys
import time
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

from ehss_record.bag import BagError, BagWriter, QosSpec, message_class, normalize_type

PLANT_PARAMS_KEY = 'ehss.plant_parameters'  #: custom_data key of the plant parameter snapshot (JSON)

#: what the lab publishes (relative names resolve in the node's namespace, default /ehss)
LAB_TOPICS = ['joint_states', 'plant_state', 'valve_command', 'reference', 'controller_state', '/clock']
#: types of the lab's topics (used before a publisher tells the graph its type)
LAB_TYPES = {
    'joint_states': 'sensor_msgs/msg/JointState',
    'plant_state': 'ehss_msgs/msg/PlantState',
    'valve_command': 'ehss_msgs/msg/ValveCommand',
    'reference': 'ehss_msgs/msg/Reference',
    'controller_state': 'ehss_msgs/msg/ControllerState',
    'clock': 'rosgraph_msgs/msg/Clock',
}
#: ehss_msgs types whose field after the header is ``uint64 step`` (gap detection)
STEP_TYPES = {'ehss_msgs/msg/PlantState', 'ehss_msgs/msg/ValveCommand', 'ehss_msgs/msg/Reference',
              'ehss_msgs/msg/ControllerState'}


def step_of(data: bytes) -> int:
    """``step`` of a CDR message that starts with std_msgs/Header then uint64 step."""
    fmt = '<' if data[1] == 1 else '>'
    n = struct.unpack_from(fmt + 'I', data, 12)[0]  # frame_id length after stamp (8 bytes)
    pos = 8 + 4 + n
    pos = -(-pos // 8) * 8
    return struct.unpack_from(fmt + 'Q', data, 4 + pos)[0]


@dataclass
class TopicStats:
    """Per-topic recording figures."""

    type: str
    received: int = 0
    step_gaps: int = 0     #: missing steps between consecutive messages (ehss_msgs step types)
    repeats: int = 0       #: messages whose step did not increase (e.g. after a reset)
    last_step: int = -1


class BagRecorder:
    """Records topics of a graph into one bag through subscriptions of ``node``.

    Call :meth:`poll` periodically (it subscribes to topics whose publishers appeared and closes
    chunks older than the chunk interval); :meth:`close` finalises the bag and returns the stats.
    """

    def __init__(self, node: Any, output: str | Path, topics: list[str] | None = None, *,
                 all_topics: bool = False, compression: str = 'zstd', chunk_interval: float = 0.5,
                 chunk_size: int = 1 << 20, overwrite: bool = False, queue_depth: int = 10000,
                 use_node_clock: bool = False, custom_data: dict[str, str] | None = None,
                 plant_node: str | None = 'ehss_plant', snapshot_period: float = 5.0) -> None:
        self.node = node
        self.all_topics = all_topics
        self.queue_depth = int(queue_depth)
        self.use_node_clock = use_node_clock
        self.writer = BagWriter(output, {}, compression=compression, chunk_interval=chunk_interval,
                                chunk_size=chunk_size, overwrite=overwrite, custom_data=custom_data)
        self.path = self.writer.path
        ns = node.get_namespace().rstrip('/')
        names = LAB_TOPICS if topics is None else topics
        #: topic -> type (None: take it from the graph when a publisher appears)
        self.wanted: dict[str, str | None] = {
            (n if n.startswith('/') else f'{ns}/{n}'): None for n in names}
        #: plant node whose model parameters are snapshotted into custom_data (for re-simulation)
        self.plant_node = None if not plant_node else (
            plant_node if plant_node.startswith('/') else f'{ns}/{plant_node}')
        self.snapshot_period = float(snapshot_period)
        self._param_client = None
        self._param_future = None
        self._next_snapshot = 0.0
        self.stats: dict[str, TopicStats] = {}
        self._subs: dict[str, Any] = {}
        self.write_errors = 0
        self.error: str | None = None
        self.started = time.monotonic()
        self.poll()

    # -- discovery
    def poll(self) -> None:
        """Subscribe to newly published topics; close an old open chunk."""
        graph = dict(self.node.get_topic_names_and_types())
        if self.all_topics:
            for name, types in graph.items():
                if name not in self.wanted and not name.startswith(('/rosout', '/parameter_events')) \
                        and types and '/msg/' in types[0]:
                    self.wanted[name] = None
        for name, type_name in self.wanted.items():
            if name in self._subs:
                continue
            pubs = self.node.get_publishers_info_by_topic(name)
            if not pubs:
                continue
            t = (graph.get(name) or [type_name])[0]
            if t is None:
                continue
            self._subscribe(name, normalize_type(t), pubs)
        self._snapshot_plant_parameters()
        if not self.writer.closed:
            try:
                self.writer.maybe_flush()
            except BagError as exc:
                self._fail(exc)

    def _snapshot_plant_parameters(self) -> None:
        """Ask the plant node for its model parameters now and then (async; stored on answer)."""
        if self.plant_node is None or self.writer.closed or self._param_future is not None:
            return
        now = time.monotonic()
        if now < self._next_snapshot:
            return
        self._next_snapshot = now + self.snapshot_period
        try:
            from rclpy.parameter_client import AsyncParameterClient

            from ehss_plant.param_specs import PLANT_NAMES
        except ImportError:  # pragma: no cover - ehss_plant is an exec_depend
            self.plant_node = None
            return
        if self._param_client is None:
            self._param_client = AsyncParameterClient(self.node, self.plant_node)
        if not self._param_client.services_are_ready():
            return
        names = list(PLANT_NAMES) + ['mode']

        def done(fut: Any) -> None:
            from rclpy.parameter import parameter_value_to_python

            self._param_future = None
            try:
                values = fut.result().values
            except Exception as exc:  # noqa: BLE001 - a failed query only loses the snapshot
                self.node.get_logger().warning(f'plant parameter snapshot failed: {exc}')
                return
            got = {name: parameter_value_to_python(v) for name, v in zip(names, values, strict=False)
                   if v.type != 0}  # 0 = PARAMETER_NOT_SET
            if got and not self.writer.closed:
                text = plant_params_json(got)
                if self.writer.custom_data.get(PLANT_PARAMS_KEY) != text:
                    self.writer.custom_data[PLANT_PARAMS_KEY] = text
                    try:
                        self.writer.write_metadata()
                    except BagError as exc:
                        self._fail(exc)

        self._param_future = self._param_client.get_parameters(names, done)

    def _subscribe(self, name: str, type_name: str, pubs: list[Any]) -> None:
        from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

        offered = [QosSpec.from_rclpy(p.qos_profile) for p in pubs]
        best_effort = any(q.reliability == 'best_effort' for q in offered)
        transient = all(q.durability == 'transient_local' for q in offered)
        rel = ReliabilityPolicy.BEST_EFFORT if best_effort else ReliabilityPolicy.RELIABLE
        dur = DurabilityPolicy.TRANSIENT_LOCAL if transient else DurabilityPolicy.VOLATILE
        qos = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=self.queue_depth, reliability=rel,
                         durability=dur)
        try:
            cls = message_class(type_name)
            self.writer.add_topic(name, type_name, offered)
        except BagError as exc:
            self.node.get_logger().error(f'not recording {name}: {exc}')
            self._subs[name] = None
            return
        st = self.stats[name] = TopicStats(type_name)
        # no event callbacks: with the EventsExecutor a message-lost event handler can hang in
        # take_data (seen here under load); losses are found from step gaps instead
        self._subs[name] = self.node.create_subscription(cls, name, self._callback(name, st), qos, raw=True)

    def _callback(self, name: str, st: TopicStats):
        write = self.writer.write
        has_step = st.type in STEP_TYPES
        clock = self.node.get_clock() if self.use_node_clock else None

        def cb(data: bytes) -> None:
            t = clock.now().nanoseconds if clock is not None else time.time_ns()
            st.received += 1
            if has_step:
                k = step_of(data)
                if st.last_step >= 0:
                    if k > st.last_step + 1:
                        st.step_gaps += k - st.last_step - 1
                    elif k <= st.last_step:
                        st.repeats += 1
                st.last_step = k
            if self.error is None:
                try:
                    write(name, data, t)
                except BagError as exc:
                    self._fail(exc)

        return cb

    def _fail(self, exc: BagError) -> None:
        self.write_errors += 1
        if self.error is None:
            self.error = str(exc)
            self.node.get_logger().error(f'recording stopped: {exc}')

    # -- results
    def summary(self) -> dict[str, Any]:
        """Figures of the recording so far (per topic and totals)."""
        topics = {n: {k: v for k, v in asdict(s).items() if k != 'last_step'} for n, s in self.stats.items()}
        for n, s in topics.items():
            s['recorded'] = self.writer.topics[n].count if n in self.writer.topics else 0
        return {
            'path': str(self.path),
            'messages': self.writer.message_count,
            'step_gaps': sum(s.step_gaps for s in self.stats.values()),
            'wall_time': round(time.monotonic() - self.started, 3),
            'error': self.error,
            'topics': topics,
        }

    def drain(self, spin: Any, quiet: float = 0.2, limit: float = 3.0) -> None:
        """Before :meth:`close`: write what DDS still holds for us and finish the plant-parameter snapshot.

        ``spin(timeout_s)`` spins the node's executor once. Returns when no message arrived for ``quiet``
        seconds and no snapshot is pending, or after ``limit`` seconds.
        """
        t = last_t = time.monotonic()
        end, last_n = t + limit, self.writer.message_count
        while t < end and not self.writer.closed:
            want_snapshot = self.plant_node is not None and PLANT_PARAMS_KEY not in self.writer.custom_data
            if want_snapshot:  # none taken yet (a short run): ask now, and again until it is answered
                self._next_snapshot = 0.0
                self._snapshot_plant_parameters()
            spin(0.02)
            t = time.monotonic()
            if self.writer.message_count != last_n:
                last_n, last_t = self.writer.message_count, t
                continue
            plant_there = self._param_client is not None and self._param_client.services_are_ready()
            if t - last_t >= quiet and self._param_future is None and not (want_snapshot and plant_there):
                break

    def close(self) -> dict[str, Any]:
        """Destroy the subscriptions, finalise the bag (stats go to metadata custom_data)."""
        for sub in self._subs.values():
            if sub is not None:
                self.node.destroy_subscription(sub)
        if self._param_client is not None:
            self._param_client = None
        self._subs = {n: None for n in self._subs}
        s = self.summary()
        self.writer.custom_data['ehss.recorder'] = json.dumps(
            {k: v for k, v in s.items() if k != 'path'}, sort_keys=True)
        try:
            self.writer.close()
        except BagError as exc:
            s['error'] = s['error'] or str(exc)
        return s


def plant_params_json(values: dict[str, Any]) -> str:
    """custom_data text of a plant-parameter snapshot (:data:`PLANT_PARAMS_KEY`): the model parameters
    and ``mode`` of ``values`` (name -> Python value), as sorted JSON."""
    from ehss_plant.param_specs import PLANT_NAMES

    keep = set(PLANT_NAMES) | {'mode'}
    return json.dumps({k: list(v) if isinstance(v, list | tuple) or hasattr(v, 'tolist') else v
                       for k, v in values.items() if k in keep}, sort_keys=True)


def _declare(node: Any) -> dict[str, Any]:
    from rcl_interfaces.msg import ParameterDescriptor, ParameterType

    def d(name: str, default: Any, text: str, ptype: int | None = None) -> Any:
        desc = ParameterDescriptor(description=text)
        if ptype is not None:
            desc.type = ptype
        return node.declare_parameter(name, default, desc).value

    p = {
        'output': d('output', '', 'bag folder to create (default bags/rec_<UTC time>)'),
        'topics': d('topics', LAB_TOPICS, 'topics to record (relative names resolve in the namespace)',
                    ParameterType.PARAMETER_STRING_ARRAY),
        'all_topics': d('all_topics', False, 'also record every other message topic that appears'),
        'compression': d('compression', 'zstd', 'chunk compression: zstd | lz4 | none'),
        'chunk_interval': d('chunk_interval', 0.5, 'close a chunk after this many seconds [s] '
                            '(bounds what SIGKILL loses)'),
        'chunk_size': d('chunk_size', 1 << 20, 'close a chunk at this many uncompressed bytes'),
        'overwrite': d('overwrite', False, 'replace an existing bag folder'),
        'duration': d('duration', 0.0, 'stop after this many seconds [s] (0: until SIGINT/SIGTERM)'),
        'queue_depth': d('queue_depth', 10000, 'subscription queue depth (keep-last): how many messages per '
                         'topic may wait while the recorder is starved of CPU (10 s at 1 kHz)'),
        'executor': d('executor', 'events', 'events (rclpy EventsExecutor, least CPU) | single '
                      '(SingleThreadedExecutor)'),
        'plant_node': d('plant_node', 'ehss_plant', 'plant node whose model parameters are stored in '
                        'the bag for re-simulation (empty: none)'),
    }
    errors = []
    if p['compression'] not in ('zstd', 'lz4', 'none'):
        errors.append(f"compression must be zstd, lz4 or none, not {p['compression']!r}")
    if not p['chunk_interval'] > 0:
        errors.append(f"chunk_interval must be > 0 s, not {p['chunk_interval']}")
    if p['chunk_size'] < 1024:
        errors.append(f"chunk_size must be >= 1024 bytes, not {p['chunk_size']}")
    if p['executor'] not in ('events', 'single'):
        errors.append(f"executor must be events or single, not {p['executor']!r}")
    if p['duration'] < 0:
        errors.append(f"duration must be >= 0 s, not {p['duration']}")
    if p['queue_depth'] < 1:
        errors.append(f"queue_depth must be >= 1, not {p['queue_depth']}")
    if not p['topics'] and not p['all_topics']:
        errors.append('topics is empty and all_topics is false: nothing to record')
    if errors:
        raise ValueError('; '.join(errors))
    if not p['output']:
        p['output'] = time.strftime('bags/rec_%Y%m%d_%H%M%S', time.gmtime())
    return p


def main(argv: list[str] | None = None) -> int:
    """Run the recorder node until SIGINT/SIGTERM (or ``duration``), then finalise the bag."""
    import faulthandler
    import signal

    import rclpy
    from rclpy.exceptions import ParameterException
    from rclpy.executors import ExternalShutdownException
    from rclpy.node import Node
    from rclpy.signals import SignalHandlerOptions

    faulthandler.register(signal.SIGUSR1)  # `kill -USR1 PID` prints every thread's stack
    # SIGINT/SIGTERM end the loop but not the context, so what DDS has delivered is still written (drain)
    rclpy.init(args=argv if argv is not None else sys.argv, signal_handler_options=SignalHandlerOptions.NO)
    stop: list[int] = []
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda signum, _frame: stop.append(signum))
    node = Node('ehss_recorder', namespace='/ehss')
    rec = None
    rc = 0
    try:
        try:
            p = _declare(node)
            rec = BagRecorder(node, p['output'], list(p['topics']), all_topics=p['all_topics'],
                              compression=p['compression'], chunk_interval=p['chunk_interval'],
                              chunk_size=p['chunk_size'], overwrite=p['overwrite'],
                              queue_depth=p['queue_depth'], plant_node=p['plant_node'] or None,
                              use_node_clock=node.get_parameter('use_sim_time').value)
        except (ValueError, BagError, ParameterException) as exc:
            node.get_logger().error(str(exc))
            print(json.dumps({'recorder': {'error': str(exc)}}), flush=True)
            return 2
        node.get_logger().info(f'recording {sorted(rec.wanted)} to {rec.path}')
        print(json.dumps({'recorder_ready': str(rec.path)}), flush=True)
        if p['executor'] == 'events':
            from rclpy.experimental import EventsExecutor
            executor = EventsExecutor()
        else:
            from rclpy.executors import SingleThreadedExecutor
            executor = SingleThreadedExecutor()
        executor.add_node(node)
        t_end = time.monotonic() + p['duration'] if p['duration'] > 0 else float('inf')
        next_poll = 0.0
        try:
            while rclpy.ok() and not stop and time.monotonic() < t_end and rec.error is None:
                executor.spin_once(timeout_sec=0.05)
                now = time.monotonic()
                if now >= next_poll:
                    rec.poll()
                    next_poll = now + 0.1
        except (KeyboardInterrupt, ExternalShutdownException):
            pass
        if rclpy.ok():
            rec.drain(lambda timeout: executor.spin_once(timeout_sec=timeout))
        rc = 1 if rec.error else 0
    finally:
        if rec is not None:
            s = rec.close()
            print(json.dumps({'recorder': s}), flush=True)
            rc = 1 if s['error'] else rc
        node.destroy_node()
        rclpy.try_shutdown()
    return rc


if __name__ == '__main__':
    sys.exit(main())

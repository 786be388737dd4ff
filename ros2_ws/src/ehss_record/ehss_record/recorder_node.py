"""Recorder: subscribes to the lab's topics and writes them to a rosbag2/MCAP bag (``ros2 run
ehss_record recorder``), and :class:`BagRecorder`, the same recording attached to any node (used by
the tuner for confirmation episodes and by ``tools/ehss demo``).

Subscriptions are made when a topic's first publisher appears, with the publishers' QoS
(best-effort if any publisher is, so nothing is refused) and ``raw=True`` (the bytes go to the bag
untouched but trimmed to their exact CDR length). Lost messages are found, for ehss_msgs types with a
``step`` field, as gaps in the step sequence (``step_gaps``, counted on the topic's stride: a topic published
every 10th step misses nothing when its steps go 0, 10, 20); ``received`` per topic can be compared with
what the publisher sent.

The node's parameters are the table ``ehss_record.param_specs.RECORDER`` (docs/recording.md). On exit it
prints one JSON line ``{"recorder": {...stats}}``; bad start-up input exits 2 with one line on stderr;
``kill -USR1`` dumps the threads' stacks.
"""

from __future__ import annotations

import json
import math
import struct
import sys
import time
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

from rclpy.callback_groups import CallbackGroup
from rclpy.node import Node

from ehss_common.node_main import run_node
from ehss_common.parameters import StartupError, declare, watch
from ehss_common.qos import lab_qos
from ehss_common.rcl import take_all
from ehss_common.realtime import set_niceness
from ehss_record.bag import BagError, BagWriter, QosSpec, message_class, normalize_type
from ehss_record.param_specs import LAB_TOPICS, RECORDER, RUN_TOPICS
from ehss_record.snapshot import PLANT_PARAMS_KEY, plant_params_json

__all__ = ['LAB_TOPICS', 'PLANT_PARAMS_KEY', 'RUN_TOPICS', 'BagRecorder', 'RecorderNode', 'main',
           'plant_params_json', 'step_of']

#: types of the lab's topics (used before a publisher tells the graph its type)
#: exit code of a recording that holds no message (docs/reliability.md, "Exit and result codes")
EXIT_NOTHING_RECORDED = 4
#: exit code after a write error, or when another process removed or replaced the bag file
EXIT_WRITE_FAILED = 1
#: the longest drain after a stop signal [s]: what DDS still holds is written, and the process is gone
#: within about 2 s of the signal (the drain ends earlier once 0.2 s pass without a message)
STOP_DRAIN_S = 0.6

LAB_TYPES = {
    'joint_states': 'sensor_msgs/msg/JointState',
    'plant_state': 'ehss_msgs/msg/PlantState',
    'valve_command': 'ehss_msgs/msg/ValveCommand',
    'reference': 'ehss_msgs/msg/Reference',
    'controller_state': 'ehss_msgs/msg/ControllerState',
    'clock': 'rosgraph_msgs/msg/Clock',
    'fmu_outputs': 'ehss_msgs/msg/FmuOutputs',
}
#: ehss_msgs types whose field after the header is ``uint64 step`` (gap detection)
STEP_TYPES = {'ehss_msgs/msg/PlantState', 'ehss_msgs/msg/ValveCommand', 'ehss_msgs/msg/Reference',
              'ehss_msgs/msg/ControllerState', 'ehss_msgs/msg/FmuOutputs'}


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
    step_gaps: int = 0     #: messages missing between consecutive ones, on the topic's stride (step types)
    repeats: int = 0       #: messages whose step did not increase (e.g. after a reset)
    stride: int = 0        #: steps between messages: gcd of the increments (1 = every step; a divider)
    last_step: int = -1
    _span: int = 0         #: sum of the step increments
    _increments: int = 0   #: number of increments

    def add_step(self, k: int) -> None:
        """Account message step ``k``: gaps = increments' sum / stride - increments (retroactive when the
        stride shrinks), repeats when the step does not increase."""
        last = self.last_step
        if last >= 0:
            d = k - last
            if d > 0:
                self.stride = math.gcd(self.stride, d)
                self._span += d
                self._increments += 1
                self.step_gaps = self._span // self.stride - self._increments
            else:
                self.repeats += 1
        self.last_step = k


class BagRecorder:
    """Records topics of a graph into one bag through subscriptions of ``node``.

    Call :meth:`poll` periodically (it subscribes to topics whose publishers appeared and closes
    chunks older than the chunk interval); :meth:`close` finalises the bag and returns the stats.
    """

    def __init__(self, node: Any, output: str | Path, topics: list[str] | None = None, *,
                 all_topics: bool = False, compression: str = 'zstd', chunk_interval: float = 0.5,
                 chunk_size: int = 1 << 20, overwrite: bool = False, queue_depth: int = 10000,
                 use_node_clock: bool = False, custom_data: dict[str, str] | None = None,
                 plant_node: str | None = 'ehss_plant', snapshot_period: float = 5.0,
                 expect: list[str] | None = None, callback_group: Any = None,
                 reliability: str = 'match') -> None:
        self.node = node
        #: the subscriptions' callback group (None: the node's default, run by its executor)
        self.callback_group = callback_group
        self.all_topics = all_topics
        self.queue_depth = int(queue_depth)
        #: 'match' (the publishers' reliability) or 'best_effort' (always)
        self.reliability = reliability
        self.use_node_clock = use_node_clock
        self.writer = BagWriter(output, {}, compression=compression, chunk_interval=chunk_interval,
                                chunk_size=chunk_size, overwrite=overwrite, custom_data=custom_data)
        self.path = self.writer.path
        ns = node.get_namespace().rstrip('/')
        names = LAB_TOPICS if topics is None else topics
        #: topic -> type (None: take it from the graph when a publisher appears)
        self.wanted: dict[str, str | None] = {
            (n if n.startswith('/') else f'{ns}/{n}'): None for n in names}
        #: topics that must be matched before the recorder is ready (default: the run's topics it records)
        exp = RUN_TOPICS if expect is None else expect
        self.expected = [t for t in ((n if n.startswith('/') else f'{ns}/{n}') for n in exp if n)
                         if t in self.wanted or all_topics]
        #: plant node whose model parameters are snapshotted into custom_data (for re-simulation)
        self.plant_node = None if not plant_node else (
            plant_node if plant_node.startswith('/') else f'{ns}/{plant_node}')
        self.snapshot_period = float(snapshot_period)
        self._param_client = None
        self._param_future = None
        self._next_snapshot = 0.0
        self.stats: dict[str, TopicStats] = {}
        self._subs: dict[str, Any] = {}
        self._callbacks: dict[str, Any] = {}
        self.write_errors = 0
        self.error: str | None = None
        self.started = time.monotonic()
        try:
            self.poll()
        except BaseException:   # a stop signal while it subscribes: the bag is finished, not left open
            self._abandon()
            raise

    def _abandon(self) -> None:
        """Finish the (empty or short) bag of a recorder that is stopped before it runs."""
        try:
            self.writer.close()
        except Exception:  # noqa: BLE001 - best effort on the way out
            pass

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
            self._param_future = None
            self._store_snapshot(names, fut)

        self._param_future = self._param_client.get_parameters(names, done)

    def _store_snapshot(self, names: list[str], fut: Any) -> None:
        """The plant's answer: its parameters into custom_data (metadata.yaml rewritten if they changed)."""
        from rclpy.parameter import parameter_value_to_python

        try:
            values = fut.result().values
        except Exception as exc:  # noqa: BLE001 - a failed query only loses the snapshot
            self.node.get_logger().warning(f'plant parameter snapshot failed: {exc}')
            return
        got = {name: parameter_value_to_python(v) for name, v in zip(names, values, strict=False)
               if v.type != 0}  # 0 = PARAMETER_NOT_SET
        if not got or self.writer.closed:
            return
        text = plant_params_json(got)
        if self.writer.custom_data.get(PLANT_PARAMS_KEY) != text:
            self.writer.custom_data[PLANT_PARAMS_KEY] = text
            try:
                self.writer.write_metadata()
            except BagError as exc:
                self._fail(exc)

    def _subscribe(self, name: str, type_name: str, pubs: list[Any]) -> None:
        from rclpy.qos import DurabilityPolicy

        offered = [QosSpec.from_rclpy(p.qos_profile) for p in pubs]
        best_effort = (self.reliability == 'best_effort'
                       or any(q.reliability == 'best_effort' for q in offered))
        qos = lab_qos('best_effort' if best_effort else 'reliable', self.queue_depth)
        if all(q.durability == 'transient_local' for q in offered):
            qos.durability = DurabilityPolicy.TRANSIENT_LOCAL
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
        cb = self._callbacks[name] = self._callback(name, st)
        self._subs[name] = self.node.create_subscription(cls, name, cb, qos, raw=True,
                                                         callback_group=self.callback_group)

    def unmatched(self) -> list[str]:
        """Expected topics not matched yet (no subscription, or no publisher matched to it)."""
        return [t for t in self.expected
                if self._subs.get(t) is None or self._subs[t].get_publisher_count() < 1]

    def take_all(self) -> int:
        """Take every message queued in the subscriptions and write it (the executor-free path of
        ``ros2 run ehss_record recorder``: one wake-up drains all topics). Returns the number taken."""
        n = 0
        for name, sub in self._subs.items():
            if sub is None:
                continue
            cb = self._callbacks[name]
            for data in take_all(sub):
                cb(data)
                n += 1
        return n

    def _callback(self, name: str, st: TopicStats):
        write = self.writer.write
        has_step = st.type in STEP_TYPES
        clock = self.node.get_clock() if self.use_node_clock else None

        def cb(data: bytes, info: Any = None) -> None:  # executors: cb(data) (EventsExecutor fails with info)
            # log time: when the recorder took it (system clock). Not MessageInfo's received_timestamp:
            # here it jumped back by up to 1.2 s between consecutive messages of one topic
            t = clock.now().nanoseconds if clock is not None else time.time_ns()
            st.received += 1
            if has_step:
                st.add_step(step_of(data))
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
        topics = {n: {k: v for k, v in asdict(s).items() if k != 'last_step' and not k.startswith('_')}
                  for n, s in self.stats.items()}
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
        taken = self.writer.taken_over()
        try:
            self.writer.close()
        except BagError as exc:
            s['error'] = s['error'] or str(exc)
        if taken:
            s['error'] = s['error'] or taken
        return s


# ------------------------------------------------------------------------------------ the node


class _TakenByTheLoop(CallbackGroup):
    """A callback group no executor runs: the drain loop takes its subscriptions' messages itself
    (:meth:`BagRecorder.take_all`), so the executor's wait sees only the parameter services and the
    plant-parameter client."""

    def can_execute(self, entity: Any) -> bool:
        return False

    def beginning_execution(self, entity: Any) -> bool:
        return False

    def ending_execution(self, entity: Any) -> None:
        pass


class _Loop:
    """How the node takes its messages: ``drain`` (wait ``drain_period``, then take every queued message
    of every topic, no per-message wake-up) or an rclpy executor (``events`` / ``single``). The drain
    loop waits in the executor, which holds no subscription (:class:`_TakenByTheLoop`): a parameter
    request or the plant-parameter client's answer is served as it comes."""

    def __init__(self, node: Node, rec: BagRecorder, kind: str, period: float, executor: Any) -> None:
        self.rec, self.kind, self.period = rec, kind, period
        if kind == 'events':
            from rclpy.experimental import EventsExecutor

            executor = EventsExecutor()
            executor.add_node(node)  # moves the node from the executor it was in
        self.executor = executor
        self._next = time.monotonic()

    def once(self, timeout: float) -> None:
        """One wake-up: at most ``timeout`` s of waiting, then what is due."""
        if self.kind != 'drain':
            self.executor.spin_once(timeout_sec=timeout)
            return
        self._next += min(self.period, timeout)
        now = time.monotonic()
        if self._next < now - self.period:  # fell behind (CPU starvation): no burst of catch-up wake-ups
            self._next = now
        while (delay := self._next - now) > 0:
            self.executor.spin_once(timeout_sec=delay)  # returns early only to serve a request
            now = time.monotonic()
        self.rec.take_all()


def _lower_priority(node: Node, nice: int) -> None:
    """Nice ``nice`` for this process (and its session group, ``realtime.set_niceness``), saying what was
    done or refused."""
    if nice <= 0:
        return
    done, refused = set_niceness(nice)
    if done:
        node.get_logger().info(f'scheduling priority lowered: {done}')
    for why in refused:
        node.get_logger().warning(f'refused: {why}')


class RecorderNode(Node):
    """``ros2 run ehss_record recorder``: a :class:`BagRecorder` on its own node, configured by the
    parameter table ``RECORDER``; SIGINT/SIGTERM end the loop but not the context (:meth:`request_stop`),
    so what DDS has delivered is still written."""

    def __init__(self) -> None:
        super().__init__('ehss_recorder', namespace='/ehss')
        p = declare(self, RECORDER)
        watch(self, RECORDER, on_change=self._on_change)
        p['expect'] = [t for t in p['expect'] if t]
        p['topics'] = [t for t in p['topics'] if t]
        p['output'] = p['output'] or time.strftime('bags/rec_%Y%m%d_%H%M%S', time.gmtime())
        self.cfg = p
        self.stop: list[str] = []
        self.loop: _Loop | None = None
        from ehss_common.locks import Claim, ClaimError
        where = str(Path(p['output']).expanduser().resolve())
        try:   # one recorder per output folder: a second one would delete the first one's bag
            self.claim = Claim.take('bag', where, f'recorder {self.get_fully_qualified_name()}')
        except ClaimError as exc:
            self.destroy_node()
            raise StartupError(f'output {where} is being written: {exc}') from None
        try:
            self.rec = BagRecorder(
                self, p['output'], p['topics'], all_topics=p['all_topics'], compression=p['compression'],
                chunk_interval=p['chunk_interval'], chunk_size=p['chunk_size'], overwrite=p['overwrite'],
                queue_depth=p['queue_depth'], plant_node=p['plant_node'] or None,
                reliability=p['reliability'],
                use_node_clock=self.get_parameter('use_sim_time').value, expect=p['expect'],
                callback_group=_TakenByTheLoop() if p['executor'] == 'drain' else None)
        except BagError as exc:  # e.g. an output folder that cannot be created: bad start-up input
            self.claim.release()
            raise StartupError(str(exc)) from None

    def _on_change(self, changed: dict[str, Any]) -> None:
        self.cfg.update(changed)
        if 'drain_period' in changed and self.loop is not None:
            self.loop.period = float(changed['drain_period'])

    def request_stop(self, why: str = 'signal') -> None:
        """End the recording loop (the signal handler's hook); the bag is then finalised."""
        self.stop.append(why)

    def run(self, executor: Any) -> int:
        """Record until SIGINT/SIGTERM/SIGHUP, ``duration`` or a write error, drain, finalise; the exit
        code: 0, 1 after a write error or when another process took the bag file, 4 when no message was
        recorded (said on stderr)."""
        _lower_priority(self, self.cfg['nice'])
        rec = self.rec
        self.get_logger().info(f'recording {sorted(rec.wanted)} to {rec.path}')
        print(json.dumps({'recorder_started': str(rec.path), 'expect': rec.expected}), flush=True)
        self.loop = _Loop(self, rec, self.cfg['executor'], self.cfg['drain_period'], executor)
        try:
            self._record()
        finally:
            s = rec.close()
            self.claim.release()
            print(json.dumps({'recorder': s}), flush=True)
        if s['error']:
            print(f'ehss_recorder: {s["error"]}', file=sys.stderr, flush=True)
            return EXIT_WRITE_FAILED
        if not s['messages']:
            print(f'ehss_recorder: recorded no messages in {s["wall_time"]:g} s (topics '
                  f'{sorted(rec.wanted) or "all"}: no publisher, or a wrong namespace?)', file=sys.stderr,
                  flush=True)
            return EXIT_NOTHING_RECORDED
        return 0

    def _record(self) -> None:
        """The recording loop: take messages, poll the graph every 0.1 s, say "ready" once every expected
        topic is matched; then drain what DDS still holds."""
        from rclpy.executors import ExternalShutdownException

        rec, loop = self.rec, self.loop
        duration = self.cfg['duration']
        t_end = time.monotonic() + duration if duration > 0 else float('inf')
        next_poll = 0.0
        ready = _ReadyNote(rec)
        try:
            while self.context.ok() and not self.stop and time.monotonic() < t_end and rec.error is None:
                loop.once(0.05)
                now = time.monotonic()
                if now >= next_poll:
                    rec.poll()
                    next_poll = now + 0.1
                    ready.check(now)
        except (KeyboardInterrupt, ExternalShutdownException):
            pass
        if self.context.ok():   # after a signal at most STOP_DRAIN_S (the process must end soon), else 3 s
            rec.drain(loop.once, limit=STOP_DRAIN_S if self.stop else 3.0)


class _ReadyNote:
    """Prints ``{"recorder_ready": ...}`` once every expected topic is matched, and until then
    ``{"recorder_waiting_for": [...]}`` every 2 s."""

    def __init__(self, rec: BagRecorder) -> None:
        self.rec, self.ready, self.next_note = rec, False, 0.0

    def check(self, now: float) -> None:
        if self.ready:
            return
        missing = self.rec.unmatched()
        self.ready = not missing
        if self.ready:
            print(json.dumps({'recorder_ready': str(self.rec.path), 'matched': self.rec.expected}),
                  flush=True)
        elif now >= self.next_note:
            print(json.dumps({'recorder_waiting_for': missing}), flush=True)
            self.next_note = now + 2.0


def main(argv: list[str] | None = None) -> int:
    """Run the recorder node until SIGINT/SIGTERM (or ``duration``), then finalise the bag."""
    import faulthandler
    import signal

    faulthandler.register(signal.SIGUSR1)  # `kill -USR1 PID` prints every thread's stack
    return run_node('ehss_recorder', RecorderNode, spin=lambda node, executor: node.run(executor),
                    on_signal=lambda node: node.request_stop(), argv=argv)


if __name__ == '__main__':
    sys.exit(main())

"""Timed replay of a bag (``ros2 run ehss_record replay --ros-args -p bag:=PATH``): republishes the
recorded CDR bytes on their topics with their recorded types and QoS, at their original log-time
spacing divided by ``rate``, optionally looping and filtered by topic, and optionally publishing
``/clock`` from the bag's time so nodes with ``use_sim_time`` follow the log.

The schedule is pure (:func:`schedule`); the loop is an absolute-deadline loop (sleep, then a short
busy-wait) that checks ``rclpy.ok()``. On exit it prints one JSON line ``{"replay": {...}}`` with the
count per topic and the lateness of the publications against their deadlines. The node's parameters are
the table ``ehss_record.param_specs.REPLAY`` (docs/recording.md); bad start-up input exits 2 with one
line on stderr, a bag that was damaged or cut is replayed as far as it reads and exits 3.
"""

from __future__ import annotations

import json
import sys
import threading
import time
from collections.abc import Iterable, Sequence
from typing import Any

import numpy as np
from rclpy.node import Node

from ehss_common.node_main import run_node
from ehss_common.parameters import StartupError, declare, watch
from ehss_common.qos import lab_qos
from ehss_record.bag import BagError, BagReader, RawMessage, message_class
from ehss_record.param_specs import REPLAY

BUSY_WAIT = 0.0005  #: [s] spin before each deadline instead of sleeping
ACK_TIMEOUT = 5.0  #: [s] at the end, wait this long at most for subscribers to acknowledge every sample

#: exit code of a replay that finished on a damaged or cut bag (what could be read was published)
EXIT_DAMAGED = 3


def schedule(log_times: Sequence[int], rate: float, start: float = 0.0) -> np.ndarray:
    """Wall-clock offsets [s] at which to publish messages with these log times (ns) at ``rate``."""
    if not rate > 0:
        raise ValueError(f'rate must be > 0, not {rate}')
    t = np.asarray(log_times, dtype=np.int64)
    if t.size == 0:
        return np.zeros(0)
    return start + (t - t[0]).astype(np.float64) * 1e-9 / rate


def load_messages(bag: str | BagReader, topics: Iterable[str] | None = None) -> list[RawMessage]:
    """The bag's messages (optionally only ``topics``), sorted by log time (stable). Pass a
    :class:`BagReader` to keep its ``report`` of what was skipped."""
    reader = bag if isinstance(bag, BagReader) else BagReader(bag)
    msgs = list(reader.messages(list(topics) if topics else None))
    msgs.sort(key=lambda m: m.log_time)
    return msgs


def _sleep_until(deadline: float) -> None:
    while True:
        left = deadline - time.perf_counter()
        if left <= 0:
            return
        if left > BUSY_WAIT:
            time.sleep(left - BUSY_WAIT)


class Player:
    """Publishes a bag's messages on ``node`` (one publisher per topic, the recorded QoS)."""

    def __init__(self, node: Any, bag: str, *, rate: float = 1.0, topics: Iterable[str] | None = None,
                 loop: bool = False, clock_rate: float = 0.0) -> None:
        if not rate > 0:
            raise ValueError(f'rate must be > 0, not {rate}')
        if clock_rate < 0:
            raise ValueError(f'clock_rate must be >= 0, not {clock_rate}')
        self.node, self.rate, self.loop, self.clock_rate = node, rate, loop, clock_rate
        reader = BagReader(bag)
        infos = reader.topics()
        wanted = set(topics) if topics else None
        if wanted is not None and (unknown := wanted - set(infos)):
            raise BagError(f'topics {sorted(unknown)} are not in {bag} (it has {sorted(infos)})')
        self.messages = load_messages(reader, topics)
        self.report = reader.report  #: what reading the bag skipped (damaged or cut files)
        if not self.messages:
            raise BagError(f'{bag} holds no messages to replay')
        self.offsets = schedule([m.log_time for m in self.messages], rate)
        self.publishers: dict[str, Any] = {}
        for name, info in infos.items():
            if wanted is not None and name not in wanted:
                continue
            qos = info.qos[0].to_rclpy() if info.qos else lab_qos()
            self.publishers[name] = node.create_publisher(message_class(info.type), name, qos)
        self.clock_pub = None
        if clock_rate > 0:
            from rosgraph_msgs.msg import Clock

            self.clock_pub = node.create_publisher(Clock, '/clock', lab_qos())
        self.counts = {n: 0 for n in self.publishers}
        self.lateness: list[float] = []
        self.loops = 0

    def wait_for_subscribers(self, count: int, timeout: float, ok: Any) -> bool:
        """Wait until every publisher has ``count`` subscribers (or ``timeout`` s pass)."""
        deadline = time.monotonic() + timeout
        while ok() and time.monotonic() < deadline:
            if all(p.get_subscription_count() >= count for p in self.publishers.values()):
                return True
            time.sleep(0.02)
        return False

    def wait_acked(self, timeout: float) -> bool:
        """Wait (at most ``timeout`` s in all) until every reliable publisher's samples are acknowledged
        by its subscribers, so that none is lost when the node ends; False if some were not."""
        from rclpy.duration import Duration

        deadline = time.monotonic() + timeout
        pubs = [*self.publishers.values(), *([self.clock_pub] if self.clock_pub is not None else [])]
        acked = [p.wait_for_all_acked(Duration(seconds=max(0.0, deadline - time.monotonic()))) for p in pubs]
        return all(acked)

    def _publish_clock(self, t_ns: int) -> None:
        from rosgraph_msgs.msg import Clock

        c = Clock()
        c.clock.sec, c.clock.nanosec = divmod(int(t_ns), 1_000_000_000)
        self.clock_pub.publish(c)

    def run(self, ok: Any) -> None:
        """Replay (once, or until ``ok()`` turns false when looping)."""
        first = self.messages[0].log_time
        span = self.offsets[-1]
        clock_dt = 1.0 / self.clock_rate if self.clock_rate > 0 else None
        while ok():
            t0 = time.perf_counter()
            next_clock = 0.0
            for m, off in zip(self.messages, self.offsets, strict=True):
                if not ok():
                    return
                while clock_dt is not None and next_clock <= off:
                    _sleep_until(t0 + next_clock)
                    self._publish_clock(first + int(next_clock * self.rate * 1e9))
                    next_clock += clock_dt
                _sleep_until(t0 + off)
                self.lateness.append(time.perf_counter() - t0 - off)
                self.publishers[m.topic].publish(m.data)
                self.counts[m.topic] += 1
            self.loops += 1
            if not self.loop:
                return
            _sleep_until(t0 + span + (1.0 / self.clock_rate if self.clock_rate else 0.001))

    def summary(self) -> dict[str, Any]:
        """Counts per topic and lateness against the deadlines [ms]."""
        lat = np.asarray(self.lateness) * 1e3 if self.lateness else np.zeros(1)
        return {'published': dict(self.counts), 'loops': self.loops, 'rate': self.rate,
                'lateness_ms': {'p50': round(float(np.percentile(lat, 50)), 3),
                                'p99': round(float(np.percentile(lat, 99)), 3),
                                'max': round(float(lat.max()), 3)}}


class ReplayNode(Node):
    """``ros2 run ehss_record replay``: a :class:`Player` on its own node, configured by the parameter
    table ``REPLAY``. While it replays, a thread answers the node's parameter services."""

    def __init__(self) -> None:
        super().__init__('ehss_replay', namespace='/ehss')
        p = declare(self, REPLAY)
        watch(self, REPLAY)
        self.cfg = p
        topics = [t for t in p['topics'] if t]
        try:
            self.player = Player(self, p['bag'], rate=p['rate'], topics=topics or None, loop=p['loop'],
                                 clock_rate=p['clock_rate'])
        except BagError as exc:  # a bag that cannot be read at all: bad start-up input
            raise StartupError(str(exc)) from None
        self.stopping = threading.Event()   # SIGINT/SIGTERM/SIGHUP: the replay loop ends, then the node

    def ok(self) -> bool:
        """Replay goes on: no stop signal, the context up."""
        return not self.stopping.is_set() and self.context.ok()

    def run(self, executor: Any) -> int:
        """Replay (waiting for subscribers first if asked); the exit code: 3 when the bag was damaged."""
        from rclpy.executors import ExternalShutdownException

        player, rc = self.player, 0
        warning = player.report.warning()
        if warning:  # replay what could be read, say what was not, exit 3 (docs/recording.md)
            self.get_logger().warning(f'replaying only what could be read: {warning}')
            rc = EXIT_DAMAGED
        print(json.dumps({'replay_ready': self.cfg['bag'], 'messages': len(player.messages),
                          'bag_warning': warning}), flush=True)
        server = threading.Thread(target=_serve, args=(executor,), name='parameter services', daemon=True)
        server.start()
        try:
            self._replay()
        except (KeyboardInterrupt, ExternalShutdownException):
            pass
        finally:
            executor.shutdown(timeout_sec=1.0)
            server.join(2.0)
            print(json.dumps({'replay': {**player.summary(), 'bag': player.report.to_dict()}}), flush=True)
        return rc

    def _replay(self) -> None:
        wait_subs, ok = self.cfg['wait_for_subscribers'], self.ok
        if wait_subs > 0 and not self.player.wait_for_subscribers(wait_subs, self.cfg['wait_timeout'], ok):
            self.get_logger().warning(f'not every topic has {wait_subs} subscribers; replaying anyway')
        self.player.run(ok)
        if self.stopping.is_set():   # stopped: the process ends now, acknowledged or not
            return
        if not self.player.wait_acked(ACK_TIMEOUT):
            self.get_logger().warning(f'not every sample was acknowledged within {ACK_TIMEOUT:g} s: a '
                                      'subscriber may miss the last messages')


def _serve(executor: Any) -> None:
    """Spin ``executor`` (the node's parameter services: the node has no subscriptions) until it is shut
    down or the context ends."""
    from rclpy.executors import ExternalShutdownException

    try:
        executor.spin()
    except ExternalShutdownException:
        pass


def main(argv: list[str] | None = None) -> int:
    """Run the replay node (parameters: bag, rate, loop, topics, clock_rate, wait_for_subscribers,
    wait_timeout)."""
    # a stop signal only ends the replay loop: the context is shut down by run_node once the loop and the
    # parameter thread are done (rclpy's handler shut it down under a publish and could crash the node)
    return run_node('ehss_replay', ReplayNode, spin=lambda node, executor: node.run(executor), argv=argv,
                    on_signal=lambda node: node.stopping.set())


if __name__ == '__main__':
    sys.exit(main())

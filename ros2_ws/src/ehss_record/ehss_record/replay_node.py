"""Timed replay of a bag (``ros2 run ehss_record replay --ros-args -p bag:=PATH``): republishes the
recorded CDR bytes on their topics with their recorded types and QoS, at their original log-time
spacing divided by ``rate``, optionally looping and filtered by topic, and optionally publishing
``/clock`` from the bag's time so nodes with ``use_sim_time`` follow the log.

The schedule is pure (:func:`schedule`); the loop is an absolute-deadline loop (sleep, then a short
busy-wait) that checks ``rclpy.ok()``. On exit it prints one JSON line ``{"replay": {...}}`` with the
count per topic and the lateness of the publications against their deadlines.
"""

from __future__ import annotations

import json
import sys
import time
from collections.abc import Iterable, Sequence
from typing import Any

import numpy as np

from ehss_record.bag import BagError, BagReader, RawMessage, message_class

BUSY_WAIT = 0.0005  #: [s] spin before each deadline instead of sleeping


def schedule(log_times: Sequence[int], rate: float, start: float = 0.0) -> np.ndarray:
    """Wall-clock offsets [s] at which to publish messages with these log times (ns) at ``rate``."""
    if not rate > 0:
        raise ValueError(f'rate must be > 0, not {rate}')
    t = np.asarray(log_times, dtype=np.int64)
    if t.size == 0:
        return np.zeros(0)
    return start + (t - t[0]).astype(np.float64) * 1e-9 / rate


def load_messages(bag: str, topics: Iterable[str] | None = None) -> list[RawMessage]:
    """The bag's messages (optionally only ``topics``), sorted by log time (stable)."""
    msgs = list(BagReader(bag).messages(list(topics) if topics else None))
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
        infos = BagReader(bag).topics()
        wanted = set(topics) if topics else None
        if wanted is not None and (unknown := wanted - set(infos)):
            raise BagError(f'topics {sorted(unknown)} are not in {bag} (it has {sorted(infos)})')
        self.messages = load_messages(bag, topics)
        if not self.messages:
            raise BagError(f'{bag} holds no messages to replay')
        self.offsets = schedule([m.log_time for m in self.messages], rate)
        self.publishers: dict[str, Any] = {}
        for name, info in infos.items():
            if wanted is not None and name not in wanted:
                continue
            qos = info.qos[0].to_rclpy() if info.qos else 10
            self.publishers[name] = node.create_publisher(message_class(info.type), name, qos)
        self.clock_pub = None
        if clock_rate > 0:
            from rclpy.qos import QoSProfile
            from rosgraph_msgs.msg import Clock

            self.clock_pub = node.create_publisher(Clock, '/clock', QoSProfile(depth=10))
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


def main(argv: list[str] | None = None) -> int:
    """Run the replay node (parameters: bag, rate, loop, topics, clock_rate, wait_for_subscribers)."""
    import rclpy
    from rcl_interfaces.msg import ParameterDescriptor, ParameterType
    from rclpy.executors import ExternalShutdownException
    from rclpy.node import Node

    rclpy.init(args=argv if argv is not None else sys.argv)
    node = Node('ehss_replay', namespace='/ehss')

    def d(name: str, default: Any, text: str, ptype: int | None = None) -> Any:
        desc = ParameterDescriptor(description=text)
        if ptype is not None:
            desc.type = ptype
        return node.declare_parameter(name, default, desc).value

    rc = 0
    player = None
    try:
        bag = d('bag', '', 'bag folder (or .mcap file) to replay')
        rate = d('rate', 1.0, 'replay speed factor (2.0 = twice as fast)')
        loop = d('loop', False, 'start again at the end until stopped')
        topics = d('topics', [''], 'topics to replay (empty: all)', ParameterType.PARAMETER_STRING_ARRAY)
        clock_rate = d('clock_rate', 0.0, 'publish /clock from the bag time at this rate [Hz] (0: off)')
        wait_subs = d('wait_for_subscribers', 0, 'wait until each topic has this many subscribers')
        wait_timeout = d('wait_timeout', 10.0, 'give up waiting for subscribers after this long [s]')
        topics = [t for t in topics if t]
        try:
            if not bag:
                raise ValueError('parameter bag is required (-p bag:=PATH)')
            player = Player(node, bag, rate=rate, topics=topics or None, loop=loop, clock_rate=clock_rate)
        except (ValueError, BagError) as exc:
            node.get_logger().error(str(exc))
            print(json.dumps({'replay': {'error': str(exc)}}), flush=True)
            return 2
        print(json.dumps({'replay_ready': bag, 'messages': len(player.messages)}), flush=True)
        try:
            if wait_subs > 0 and not player.wait_for_subscribers(wait_subs, wait_timeout, rclpy.ok):
                node.get_logger().warning(f'not every topic has {wait_subs} subscribers; replaying anyway')
            player.run(rclpy.ok)
            time.sleep(0.2)  # let reliable publishers hand the last samples over
        except (KeyboardInterrupt, ExternalShutdownException):
            pass
    finally:
        if player is not None:
            print(json.dumps({'replay': player.summary()}), flush=True)
        node.destroy_node()
        rclpy.try_shutdown()
    return rc


if __name__ == '__main__':
    sys.exit(main())

"""The plant's ros2_control path: topic_based_ros2_control's ``JointStateTopicSystem`` protocol.

With ``joint_state_topic:=true`` the plant node also publishes ``sensor_msgs/JointState`` (``joint_name``;
position, velocity, effort = S x load pressure, as ``joint_states``) on ``joint_states_topic`` every
tick, and takes the valve current from the ``effort`` of ``sensor_msgs/JointState`` messages on
``joint_commands_topic`` (QoS depth 1, reliable: the interface's publisher). The message must name the
joint; position or velocity commands are refused with the reason (logged throttled, counted), as is a
message without an effort for the joint.

There are no step numbers on this path, so a command answers the state that was out when it arrived:

- realtime: a command that arrives during tick k (before its deadline, by its DDS arrival time) is on
  time for k (a second one is a duplicate: applied, latest wins); one that arrives after the deadline,
  before the loop woke, is late for k when k had none, else it counts for tick k + 1. Then the built-in
  rules apply (``PlantSession.rt_command``): the NaN / ``command_limit`` guard, the watchdog, the
  ``command_timing``.
- lockstep: a command while the plant waits answers step k (``PlantSession.ls_command``); any other is
  stale. With ``autostart`` the exchange starts once a publisher of the commands topic and a subscriber
  of the states topic are matched (as for ``valve_command`` / ``plant_state``), else when ``paused``
  goes false.
"""
from __future__ import annotations

import time

from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy
from rclpy.serialization import deserialize_message
from sensor_msgs.msg import JointState

from ehss_common.cdr import Layout

from .session import ANSWER, APPLY_REALTIME, BAD_ANSWER

COMMAND_QOS_DEPTH = 1   # JointStateTopicSystem publishes its commands with rclcpp::QoS(1)

#: why a JointState command is refused (counted per reason)
WRONG_JOINT, NOT_EFFORT, NO_EFFORT = 'wrong_joint', 'position_or_velocity', 'no_effort'


def command_current(msg: JointState, joint: str) -> tuple[float | None, str, str]:
    """The valve current [A] a JointState command carries for ``joint``: (u, '', '') or (None, kind,
    reason) when it is refused (pure: the protocol's rules)."""
    names = list(msg.name)
    if joint not in names:
        return None, WRONG_JOINT, f'names {names} do not include the joint {joint!r}'
    if len(msg.position) or len(msg.velocity):
        return None, NOT_EFFORT, ('position/velocity commands are not supported: the valve takes its current '
                                  'from the effort field (command interface "effort")')
    i = names.index(joint)
    if len(msg.effort) <= i:
        return None, NO_EFFORT, f'no effort value for the joint {joint!r} (effort has {len(msg.effort)})'
    return float(msg.effort[i]), '', ''


class JointStateTopic:
    """The JointStateTopicSystem protocol of a plant node (see the module docstring)."""

    def __init__(self, node, values: dict, qos) -> None:
        self.node = node
        self.joint = values['joint_name']
        self.layout = Layout(JointState, {'header.frame_id': '', 'name': [self.joint], 'position': 1,
                                          'velocity': 1, 'effort': 1})
        self.pub = node.create_publisher(JointState, values['joint_states_topic'], qos)
        cmd_qos = QoSProfile(depth=COMMAND_QOS_DEPTH, history=HistoryPolicy.KEEP_LAST,
                             reliability=ReliabilityPolicy.RELIABLE)
        # the loop takes commands itself (take); the callback serves the executor paths (services
        # dispatched between ticks, spin_lockstep_in), which may take one first: handled the same way
        self.sub = node.create_subscription(JointState, values['joint_commands_topic'],
                                            lambda data: self._handle(data, None, None), cmd_qos, raw=True)
        node._subs.append(self.sub)
        self.refused = {WRONG_JOINT: 0, NOT_EFFORT: 0, NO_EFFORT: 0}
        self.commands = 0
        self._pending: list[tuple[float, int]] = []   # realtime: arrived after a deadline, for the next tick
        self._late: list[tuple[float, int]] = []

    # ------------------------------------------------------------------ per tick (node.extensions)
    def published(self, sample: tuple, sec: int, nsec: int) -> None:
        """State k was published: the joint state on the states topic (as ``joint_states``)."""
        s = self.node.session
        self.pub.publish(self.layout.pack(sec, nsec, sample[2], sample[3], s.params.S * sample[4]))

    def take(self, deadline_ns: int | None = None) -> None:
        """Take the commands that arrived (before the realtime tick ends at ``deadline_ns``)."""
        node, s = self.node, self.node.session
        realtime = node.mode == 'realtime'
        if realtime:   # commands held from the previous wake answer the state that is out now
            pending, self._pending = self._pending, []
            for u, arrival in pending:
                self._apply_realtime(s.k, u, arrival)
        h, t = self.sub.handle, self.sub.msg_type
        while True:
            r = h.take_message(t, True)
            if r is None:
                return
            self._handle(*r, deadline_ns)

    def _handle(self, data: bytes, info: dict | None, deadline_ns: int | None) -> None:
        """One command as raw CDR (``info``: its DDS timestamps; None on the executor path: arrival now)."""
        node, s = self.node, self.node.session
        self.commands += 1
        u, kind, reason = command_current(deserialize_message(data, JointState), self.joint)
        if u is None:
            self._refuse(kind, reason)
            return
        if node.mode != 'realtime':
            self._apply_lockstep(u)
            return
        arrival = (time.monotonic_ns() if info is None else info['received_timestamp'] - node._wall_offset)
        if s.published and deadline_ns is not None and arrival >= deadline_ns:
            self._late.append((u, arrival))   # after tick k's deadline: see after_tick
        else:
            self._apply_realtime(s.k, u, arrival)

    def after_tick(self) -> None:
        """Realtime, tick k ended: a command that arrived after its deadline is late for k if k had no
        answer; otherwise it counts for tick k + 1 (taken at the next wake)."""
        s = self.node.session
        late, self._late = self._late, []
        for u, arrival in late:
            step = s.k - 1
            if step in s._unanswered:
                self._apply_realtime(step, u, arrival)
            else:
                self._pending.append((u, arrival))

    def _apply_realtime(self, step: int, u: float, arrival: int) -> None:
        node, s = self.node, self.node.session
        kind, good = s.rt_command(step, u, arrival)
        if not APPLY_REALTIME[kind]:
            node._log_refused(kind, step)
        if not good:
            node._log_bad(step, u)

    def _apply_lockstep(self, u: float) -> None:
        node, s = self.node, self.node.session
        bad0 = s.c['bad_commands']
        kind = s.ls_command(s.k if s.waiting else -1, u)
        if s.c['bad_commands'] != bad0:
            node._log_bad(s.k, u)
        if kind in (ANSWER, BAD_ANSWER):
            node._after_answer()

    def _refuse(self, kind: str, reason: str) -> None:
        self.refused[kind] += 1
        n = sum(self.refused.values())
        if n <= 5 or n % 1000 == 0:
            self.node.get_logger().warning(f'refused JointState command on {self.sub.topic_name}: {reason} '
                                           f'(#{n}; holding {self.node.session.u_good})')

    # ------------------------------------------------------------------ lockstep start
    def command_publishers(self) -> int:
        return self.sub.get_publisher_count()

    def matched(self) -> bool:
        """A client publishes commands and reads states: the lockstep exchange may start."""
        return self.sub.get_publisher_count() > 0 and self.pub.get_subscription_count() > 0

    # ------------------------------------------------------------------ reports
    def problems(self) -> tuple[list[str], list[str]]:
        """(errors, warnings): refused JointState commands are a warning."""
        n = sum(self.refused.values())
        if n > self._reported:
            self._reported = n
            return [], [f'JointState commands refused ({n} since start: {self.refused})']
        return [], []

    _reported = 0

    def summary(self) -> dict:
        return {'joint_commands': self.commands, 'joint_commands_refused': dict(self.refused)}

    def close(self) -> None:
        """Nothing to release (the node owns the publisher and subscription)."""

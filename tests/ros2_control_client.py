"""An rclpy stand-in for ros2_control's JointStateTopicSystem + pid_controller, run as its own process by
tests/test_ros2_control_protocol.py (and by hand: ``python tests/ros2_control_client.py --help``).

It behaves as the hardware interface does (joint_state_topic_hardware_interface.cpp, read()/write()):

- states: a subscription with SensorDataQoS (best effort, depth 5) on ``--states-topic``; read() copies
  the **latest** message, matched by joint name (position always, velocity / effort when present); no
  stamp is looked at; before the first message the state is 0.
- commands: a publisher with ``rclcpp::QoS(1)`` (reliable, keep last 1, volatile) on
  ``--commands-topic``; write() publishes ``JointState(name=[joint], effort=[u])`` stamped now, and
  skips it while |position state - position command| <= ``--trigger-threshold`` (the interface's
  ``trigger_joint_command_threshold``: the position command of an effort-only joint stays 0).
- it starts once both topics are matched and a first state has arrived (a controller manager would start
  on zeros; on a loaded machine the first state can come seconds after the match, and a PID integrating
  an error of a state it does not have winds up);
- the controller manager's loop at ``--rate`` Hz on absolute deadlines: read, update (pid_controller on
  position with the velocity state as the derivative: u = p e + i int(e) + d (r_dot - v), e = r - x,
  clamped to [u_min, u_max]), write.

With ``--send-bad`` it first sends, once each, what the plant must refuse or reject: a position command,
a command for another joint and a NaN effort. At the end it writes ``--out`` (JSON): per tick the
position read, the command sent, and counts.
"""
from __future__ import annotations

import argparse
import json
import math
import sys
import time


def _args(argv: list[str] | None) -> argparse.Namespace:
    ap = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    ap.add_argument('--states-topic', default='/robot_joint_states')
    ap.add_argument('--commands-topic', default='/robot_joint_commands')
    ap.add_argument('--joint', default='piston')
    ap.add_argument('--p', type=float, required=True)
    ap.add_argument('--i', type=float, default=0.0)
    ap.add_argument('--d', type=float, default=0.0)
    ap.add_argument('--u-max', type=float, default=math.inf)
    ap.add_argument('--u-min', type=float, default=-math.inf)
    ap.add_argument('--reference', type=float, default=0.2)
    ap.add_argument('--rate', type=float, default=1000.0)
    ap.add_argument('--duration', type=float, default=5.0, help='seconds of control after the match')
    ap.add_argument('--trigger-threshold', type=float, default=-1.0)
    ap.add_argument('--send-bad', action='store_true')
    ap.add_argument('--out', required=True)
    return ap.parse_args(argv)


class StandIn:
    """The hardware interface's two endpoints and the controller manager's read / update / write."""

    def __init__(self, a: argparse.Namespace) -> None:
        from rclpy.node import Node
        from rclpy.qos import QoSProfile, qos_profile_sensor_data
        from sensor_msgs.msg import JointState
        self.a = a
        self.JointState = JointState
        self.node = Node('ros2_control_stand_in')
        self.sub = self.node.create_subscription(JointState, a.states_topic, lambda _m: None,
                                                 qos_profile_sensor_data)
        self.pub = self.node.create_publisher(JointState, a.commands_topic, QoSProfile(depth=1))
        self.x = self.v = 0.0     # joint_states_ before the first message: 0 (the interface's initial value)
        self.integral = 0.0
        self.got = self.sent = self.skipped = 0

    def matched(self, timeout: float) -> bool:
        """Wait for both matches and the first state (anything published before a match is lost; on a
        loaded machine the first state can come seconds after the match)."""
        t_end = time.monotonic() + timeout
        while time.monotonic() < t_end:
            if self.pub.get_subscription_count() >= 1 and self.sub.get_publisher_count() >= 1:
                self.read()
                if self.got:
                    return True
            time.sleep(0.01)
        return False

    def command(self, name: str, effort=(), position=()) -> None:
        msg = self.JointState(name=[name], effort=list(effort), position=list(position))
        msg.header.stamp = self.node.get_clock().now().to_msg()
        self.pub.publish(msg)

    def read(self) -> None:
        """read(): the latest state wins (matched by joint name; no stamp looked at)."""
        latest = None
        h, mtype = self.sub.handle, self.sub.msg_type
        while (r := h.take_message(mtype, False)) is not None:
            latest = r[0]
            self.got += 1
        if latest is not None and self.a.joint in latest.name:
            j = list(latest.name).index(self.a.joint)
            self.x = latest.position[j]
            if len(latest.velocity):
                self.v = latest.velocity[j]

    def update(self, dt: float) -> float:
        """pid_controller, reference_and_state_interfaces [position, velocity]."""
        a = self.a
        e = a.reference - self.x
        self.integral += e * dt
        return min(max(a.p * e + a.i * self.integral + a.d * (0.0 - self.v), a.u_min), a.u_max)

    def write(self, u: float) -> None:
        """write(): skipped while |position state - position command (0)| <= the threshold."""
        if abs(self.x - 0.0) <= self.a.trigger_threshold:
            self.skipped += 1
            return
        self.command(self.a.joint, effort=[u])
        self.sent += 1


def main(argv: list[str] | None = None) -> int:
    a = _args(argv)
    import rclpy

    from ehss_common.realtime import sleep_until

    rclpy.init()
    c = StandIn(a)
    if not c.matched(60.0):
        print('no plant matched the topics', file=sys.stderr)
        return 1
    if a.send_bad:
        for bad in (dict(name=a.joint, position=[0.1]), dict(name='not_' + a.joint, effort=[0.01]),
                    dict(name=a.joint, effort=[math.nan])):
            c.command(**bad)
            time.sleep(0.05)
    period = int(round(1e9 / a.rate))
    dt = period * 1e-9
    xs, us = [], []
    deadline = time.monotonic_ns() + period
    for _ in range(int(round(a.duration * a.rate))):
        sleep_until(deadline, 0)
        deadline += period
        c.read()
        u = c.update(dt)
        c.write(u)
        xs.append(c.x)
        us.append(u)
    with open(a.out, 'w') as f:
        json.dump({'position': xs, 'command': us, 'states_received': c.got, 'sent': c.sent,
                   'skipped': c.skipped, 'dt': dt}, f)
    c.node.destroy_node()
    rclpy.try_shutdown()
    return 0


if __name__ == '__main__':
    sys.exit(main())

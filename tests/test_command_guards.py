"""Which commands a realtime plant applies, and who else publishes on a rig's topics (real DDS).

- A raw publisher of ValveCommand sends step 2^64-1 / far-future / far-too-old steps with 0.9 A into a
  realtime plant: all refused (counted by kind, WARN on /diagnostics, logged), the piston stays still;
  on-time answers sent alongside still drive it and the refused 0.9 A never reaches the valve.
- A real controller process stopped (SIGSTOP) for 1.5 s and continued: its backlog of old answers is
  refused, and the valve (closed by the watchdog) reopens only on an answer to the present state.
- Two plants in one namespace and a second publisher of valve_command: both plants report the other
  publisher (error log, /diagnostics ERROR, summary), the controller reports the second command
  publisher and the plant time jumping back.

Nothing asserts timing beyond liveness bounds; figures are printed (pytest -s) for docs/reliability.md.
"""
from __future__ import annotations

import json
import re
import signal
import time
from pathlib import Path

import pytest

from rosutil import spin_until, start_executable, wait_for_match

pytestmark = pytest.mark.ros

WARN, ERROR = b'\x01', b'\x02'   # diagnostic_msgs/DiagnosticStatus levels (bytes)
U64_MAX = 2**64 - 1


def _summary(output: str, name: str) -> dict:
    lines = [ln for ln in output.splitlines() if f'{name} summary: ' in ln]
    assert lines, output[-3000:]
    return json.loads(lines[-1].split('summary: ', 1)[1])


class _Probe:
    """Test-side node in ``ns``: records plant_state, valve_command and the plants' /diagnostics."""

    def __init__(self, context, ns: str, commands: bool = False) -> None:
        from diagnostic_msgs.msg import DiagnosticArray
        from rclpy.executors import SingleThreadedExecutor
        from rclpy.node import Node
        from rclpy.qos import QoSProfile

        from ehss_msgs.msg import PlantState, ValveCommand
        self.ex = SingleThreadedExecutor(context=context)
        self.node = Node('test_guards', namespace=ns, context=context)
        self.ex.add_node(self.node)
        self.states: list[tuple[float, PlantState]] = []
        self.commands: dict[int, tuple[float, float]] = {}   # step -> (current, monotonic receive time)
        self.diags: list[dict] = []
        self.ctl_diags: list[dict] = []
        qos = QoSProfile(depth=1000)
        self.node.create_subscription(PlantState, 'plant_state',
                                      lambda m: self.states.append((time.monotonic(), m)), qos)
        if commands:
            self.node.create_subscription(ValveCommand, 'valve_command',
                                          lambda m: self.commands.__setitem__(m.step, (m.current,
                                                                                       time.monotonic())),
                                          qos)
        self.node.create_subscription(DiagnosticArray, '/diagnostics', self._on_diag, 50)
        self.pub = self.node.create_publisher(ValveCommand, 'valve_command', QoSProfile(depth=100))
        self.ns = ns

    def _on_diag(self, arr) -> None:
        for st in arr.status:
            if not st.hardware_id.startswith(self.ns + '/'):
                continue
            d = {kv.key: kv.value for kv in st.values} | {'_level': st.level, '_message': st.message}
            if 'plant loop' in st.name:
                self.diags.append(d)
            elif 'control loop' in st.name:
                self.ctl_diags.append(d)

    def send(self, step: int, u: float) -> None:
        from ehss_msgs.msg import ValveCommand
        self.pub.publish(ValveCommand(step=step, current=u))

    def spin(self, pred, timeout: float) -> bool:
        return spin_until(self.ex, pred, timeout)

    def last(self):
        return self.states[-1][1] if self.states else None


def test_realtime_plant_refuses_future_and_too_old_steps(ros_context, tmp_path: Path) -> None:
    """Step 2^64-1, k+1000 and k-500 with 0.9 A (issue: 2^64-1 was applied, piston 218 m/s): refused,
    counted, WARN, logged; the valve stays closed and the piston still. Then on-time answers of 1 mA
    interleaved with the same bad steps: the valve opens on the 1 mA answers only."""
    context, _ = ros_context
    summary = tmp_path / 'plant.json'
    plant = start_executable('ehss_plant', 'plant', [
        '--ros-args', '-r', '__ns:=/guard1', '-p', 'mode:=realtime', '-p', 'watchdog_timeout:=0.1',
        '-p', 'diagnostics_period:=0.2', '-p', 'max_command_age:=20', '-p', f'summary_path:={summary}'],
        lifetime=120)
    p = _Probe(context, '/guard1')
    sent = {'future': 0, 'stale': 0}
    try:
        assert wait_for_match(p.ex, p.pub, 60), plant.output()
        assert p.spin(lambda: p.last() is not None and p.last().step > 600, 60), plant.output()
        t0 = time.monotonic()
        while time.monotonic() - t0 < 0.5:                       # phase 1: only bad steps
            k = p.last().step
            for step, kind in ((U64_MAX, 'future'), (k + 1000, 'future'), (k - 500, 'stale')):
                p.send(step, 0.9)
                sent[kind] += 1
            p.spin(lambda: False, 0.01)
        p.spin(lambda: False, 0.3)
        phase1 = [m for t, m in p.states if t >= t0]
        assert all(m.valve_closed_by_watchdog and m.current == 0.0 and m.current_commanded != 0.9
                   for m in phase1)
        assert max(abs(m.true_velocity) for m in phase1) < 1e-3   # (was 218 m/s with 2^64-1, 0.9 A)
        assert p.spin(lambda: bool(p.diags) and int(p.diags[-1]['refused_commands']) >= sum(sent.values()),
                      10), p.diags[-1:]
        d = p.diags[-1]
        assert int(d['future_commands']) >= sent['future'] and int(d['stale_commands']) >= sent['stale']
        assert any(x['_level'] == WARN and 'refused' in x['_message'] for x in p.diags)
        # phase 2: on-time answers (1 mA) with the same bad steps between them
        t1 = time.monotonic()

        def answer_and_check() -> bool:
            m = p.last()
            p.send(m.step, 0.001)
            p.send(U64_MAX, 0.9)
            p.send(m.step - 500, 0.9)
            sent['future'] += 1
            sent['stale'] += 1
            return any(t > t1 and not s.valve_closed_by_watchdog for t, s in p.states[-50:])
        assert p.spin(answer_and_check, 30), plant.output()[-2000:]
        t_open = time.monotonic()
        while time.monotonic() - t_open < 0.5:
            answer_and_check()
            p.spin(lambda: False, 0.002)
        opened = [m for t, m in p.states if t > t1 and not m.valve_closed_by_watchdog]
        assert opened and all(m.current_commanded == 0.001 and abs(m.current) <= 0.001 for m in opened)
    finally:
        rc = plant.stop()
    out = plant.output()
    assert rc == 0, out[-2000:]
    assert f'refused future command for step {U64_MAX}' in out and 'refused stale command for step' in out
    s = json.loads(summary.read_text())
    assert s['refused_commands'] == s['future_commands'] + s['stale_commands']
    assert s['future_commands'] >= sent['future'] and s['stale_commands'] >= sent['stale']
    assert s['accounting_consistent'] and s['bad_commands'] == 0
    print(f"\nrefused {s['refused_commands']} commands ({s['future_commands']} future, {s['stale_commands']} "
          f"stale) of {s['commands']}; piston |v| max {max(abs(m.true_velocity) for m in phase1):.2e} m/s "
          f'in phase 1')


def test_stopped_controller_backlog_is_refused_and_does_not_reopen_the_valve(ros_context,
                                                                              tmp_path: Path) -> None:
    """Controller SIGSTOP 1.5 s, SIGCONT: the plant refuses the backlog (answers 2..1000+ ticks old),
    the watchdog-closed valve reopens on an answer to the present state, not on an old one."""
    context, _ = ros_context
    summary = tmp_path / 'plant.json'
    plant = start_executable('ehss_plant', 'plant', [
        '--ros-args', '-r', '__ns:=/guard2', '-p', 'mode:=realtime', '-p', 'diagnostics_period:=0.2',
        '-p', f'summary_path:={summary}'], lifetime=150)
    ctl = start_executable('ehss_controller', 'controller', ['--ros-args', '-r', '__ns:=/guard2'],
                           lifetime=150)
    p = _Probe(context, '/guard2', commands=True)
    stopped = False
    try:
        def driving(after: float = 0.0) -> bool:
            return any(t > after and not m.valve_closed_by_watchdog and m.current != 0.0
                       for t, m in p.states[-20:])
        assert p.spin(driving, 90), plant.output()[-2000:] + ctl.output()[-2000:]
        p.spin(lambda: False, 1.0)
        ctl.send_signal(signal.SIGSTOP)
        stopped = True
        t_stop = time.monotonic()
        p.spin(lambda: False, 1.5)
        assert any(t > t_stop and m.valve_closed_by_watchdog for t, m in p.states)
        n_refused0 = int(p.diags[-1]['refused_commands'])
        k_cont = p.last().step          # the plant is at least here: answers to steps < k_cont - 1 are old
        ctl.send_signal(signal.SIGCONT)
        stopped = False
        t_cont = time.monotonic()
        assert p.spin(lambda: driving(t_cont), 60), plant.output()[-2000:]
        p.spin(lambda: False, 0.5)
        backlog = [k_cont - s for s, (_v, t) in p.commands.items() if t > t_cont and s < k_cont - 1]
        assert p.spin(lambda: int(p.diags[-1]['refused_commands']) - n_refused0 >= len(backlog), 5)
    finally:
        if stopped:
            ctl.send_signal(signal.SIGCONT)
        ctl.stop()
        rc = plant.stop()
    out = plant.output()
    assert rc == 0, out[-2000:]
    s = json.loads(summary.read_text())
    # the backlog the test itself saw is a lower bound (its own reader may drop some under load)
    assert s['refused_commands'] - n_refused0 >= max(len(backlog), 1) and s['accounting_consistent']
    ages = [int(a) for a in re.findall(r'refused stale command for step \d+ at step \d+ \((\d+) ticks', out)]
    assert ages and min(ages) > 1, ages
    # the valve reopened (after the stop) on an answer at most max_command_age = 1 tick old, not an old one
    reopened = re.findall(r'valve reopened by the answer to step (\d+) at step (\d+) \((\d+) ticks old', out)
    after = [(int(a), int(b), int(c)) for a, b, c in reopened if int(b) > k_cont]
    assert after and all(age <= 1 for _s, _k, age in after), reopened
    print(f'\nafter SIGCONT: backlog of {len(backlog)} answers {min(backlog, default=0)}-'
          f'{max(backlog, default=0)} ticks old '
          f"seen by the test; {s['refused_commands'] - n_refused0} answers refused by the plant; valve "
          f'reopened at step {after[0][1]} by the answer to step {after[0][0]}')


def test_two_plants_and_two_command_publishers_in_one_namespace_are_reported(ros_context,
                                                                             tmp_path: Path) -> None:
    """Two realtime plants (100 Hz) and one controller in /dup, plus a test publisher of valve_command:
    each plant logs an error naming the other publisher of plant_state and joint_states and reports
    ERROR on /diagnostics; the controller logs the second valve_command publisher and the plant time
    jumping back, reports both on /diagnostics (ERROR) and counts them in its summary."""
    context, executor = ros_context
    args = ['--ros-args', '-r', '__ns:=/dup', '-p', 'mode:=realtime', '-p', 'dt:=0.01', '-p',
            'diagnostics_period:=0.2']
    # the second plant starts once the first runs, so the two step counters differ by many ticks: two
    # plants started together tick in phase (same step, same time: the controller sees a repeat, never a
    # jump back; seen on a quiet machine)
    plants = [start_executable('ehss_plant', 'plant', args, lifetime=120, name='dup-plant-0')]
    assert spin_until(executor, lambda: 'ready:' in plants[0].output(), 60), plants[0].output()
    spin_until(executor, lambda: False, 0.3)   # 30 ticks at 100 Hz
    plants.append(start_executable('ehss_plant', 'plant', args, lifetime=120, name='dup-plant-1'))
    ctl = start_executable('ehss_controller', 'controller', ['--ros-args', '-r', '__ns:=/dup'], lifetime=120)
    p = _Probe(context, '/dup')
    try:
        def reported() -> bool:
            outs = [pl.output() for pl in plants] + [ctl.output()]
            return (all('other publisher(s) of /dup/plant_state' in o for o in outs[:2])
                    and 'other publisher(s) of /dup/valve_command' in outs[2]
                    and 'plant time jumped back' in outs[2])
        assert wait_for_match(p.ex, p.pub, 60, count=2)   # both plants' valve_command subscriptions
        assert p.spin(reported, 60), '\n---\n'.join(x.output()[-1500:] for x in (*plants, ctl))
        assert p.spin(lambda: sum(d['_level'] == ERROR and 'other publisher' in d['_message']
                                  for d in p.diags) >= 2, 10), p.diags[-2:]
        assert p.spin(lambda: any(d['_level'] == ERROR and 'other publisher(s) of /dup/valve_command'
                                  in d['_message'] and 'plant time jumped' in d['_message']
                                  for d in p.ctl_diags), 10), p.ctl_diags[-2:]
    finally:
        rcs = [ctl.stop()] + [pl.stop() for pl in plants]
    assert rcs == [0, 0, 0]
    for pl in plants:
        s = _summary(pl.output(), 'ehss_plant')
        assert s['publisher_conflicts'] >= 1
        assert 'other publisher(s) of /dup/joint_states' in pl.output()
    c = _summary(ctl.output(), 'ehss_controller')
    assert c['time_jumps'] > 0 and c['publisher_conflicts'] >= 1 and c['last_time_jump'] is not None
    print(f"\ncontroller: {c['time_jumps']} time jumps in {c['answered']} answers; plants: "
          f"{[_summary(pl.output(), 'ehss_plant')['refused_commands'] for pl in plants]} refused commands")

#!/usr/bin/env python3
"""Benchmark: the ehss recorder against a raw rclpy subscriber, over DDS between processes.

A publisher (this process) sends the lab's five 1 kHz topics (plant_state, valve_command, reference,
controller_state, joint_states) once per step on an absolute-deadline grid (1 kHz = the plant's rate =
5,000 messages/s; --rates for others). The receivers, each run in turn in the same run: the installed
recorder with its default drain loop (``executor:=drain``: wakes every 20 ms, takes every queued
message), the same recorder with the EventsExecutor loop it had before (``executor:=events``, a wake-up
per message), and the baseline: a process with raw subscriptions on an EventsExecutor that only counts.
Per receiver: messages recorded / sent, lost (step gaps), CPU per message [us] and CPU % of one core
over the publishing time (psutil); ratios to the baseline. Target: the recorder <= 15 % of a core.

    benchmarks/bench_recorder.py            # 3 repeats, 1000 steps/s, 4 s each
    benchmarks/bench_recorder.py --quick    # 1 repeat, 2 s each
Writes benchmarks/results/recorder.json.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import psutil

from ehss_lab import runtime

ROOT = Path(__file__).resolve().parents[1]
INSTALL = ROOT / 'ros2_ws' / 'install'
TOPICS = {
    '/ehss/plant_state': 'ehss_msgs/msg/PlantState',
    '/ehss/valve_command': 'ehss_msgs/msg/ValveCommand',
    '/ehss/reference': 'ehss_msgs/msg/Reference',
    '/ehss/controller_state': 'ehss_msgs/msg/ControllerState',
    '/ehss/joint_states': 'sensor_msgs/msg/JointState',
}
KINDS = ('baseline', 'recorder', 'recorder_events')

BASELINE = r'''
import sys, time, json, importlib
import rclpy
from rclpy.node import Node
from rclpy.qos import QoSProfile
from rclpy.experimental import EventsExecutor
topics = json.loads(sys.argv[1])
rclpy.init()
node = Node(sys.argv[2], namespace='/ehss')
counts = {t: 0 for t in topics}
def make(t):
    def cb(data):
        counts[t] += 1
    return cb
for t, ty in topics.items():
    pkg, ns, name = ty.split('/')
    cls = getattr(importlib.import_module(f'{pkg}.{ns}'), name)
    node.create_subscription(cls, t, make(t), QoSProfile(depth=1000), raw=True)
ex = EventsExecutor()
ex.add_node(node)
print('ready', flush=True)
try:
    while rclpy.ok():
        ex.spin_once(timeout_sec=0.05)
except BaseException:
    pass
print(json.dumps({'baseline': counts}), flush=True)
'''


def _messages():
    from rosgraph_msgs.msg import Clock
    from sensor_msgs.msg import JointState

    from ehss_msgs.msg import ControllerState, PlantState, Reference, ValveCommand

    def make(k: int) -> dict:
        cs = ControllerState(step=k, controller='backstepping', e1=1e-3 * k,
                             estimate_names=['theta1', 'theta2', 'theta3', 'theta_d'],
                             estimates=[0.1, 0.2, 0.3, 0.4])
        js = JointState(name=['piston'], position=[0.1], velocity=[0.0], effort=[1.0])
        c = Clock()
        c.clock.nanosec = (k % 1000) * 1_000_000
        return {'/ehss/plant_state': PlantState(step=k, position=0.1),
                '/ehss/valve_command': ValveCommand(step=k, current=0.001),
                '/ehss/reference': Reference(step=k, r=0.2, profile='step'),
                '/ehss/controller_state': cs, '/ehss/joint_states': js, '/clock': c}  # /clock: --clock
    return make


def _start(kind: str, env: dict, bag: Path, log: Path, name: str) -> subprocess.Popen:
    if kind.startswith('recorder'):
        argv = [str(INSTALL / 'ehss_record' / 'lib' / 'ehss_record' / 'recorder'), '--ros-args',
                '-r', f'__node:={name}', '-p', f'output:={bag}', '-p', "plant_node:=''",
                '-p', f'executor:={"events" if kind == "recorder_events" else "drain"}']
    else:
        argv = [sys.executable, '-c', BASELINE, json.dumps(TOPICS), name]
    return subprocess.Popen(argv, env=env, stdout=open(log, 'wb'), stderr=subprocess.STDOUT,  # noqa: SIM115
                            start_new_session=True)


def one(kind: str, rate: float, seconds: float, env: dict, tmp: Path, node, executor, make) -> dict:
    """Publish at `rate` steps/s for `seconds` to a fresh receiver of `kind`; return its figures."""
    from rclpy.qos import QoSProfile

    from ehss_record.bag import message_class

    bag = tmp / f'{kind}_{rate:g}_{time.monotonic_ns()}'
    log = tmp / f'{bag.name}.log'
    want = f'{kind}_{time.monotonic_ns()}'  # unique: a just-stopped receiver may linger in the graph
    proc = _start(kind, env, bag, log, want)
    pubs = {t: node.create_publisher(message_class(ty), t, QoSProfile(depth=1000))
            for t, ty in TOPICS.items()}
    try:
        deadline = time.monotonic() + 30
        def matched() -> bool:
            return all(any(i.node_name == want for i in node.get_subscriptions_info_by_topic(t)) and
                       p.get_subscription_count() >= 1 for t, p in pubs.items())

        while time.monotonic() < deadline and not matched():
            executor.spin_once(timeout_sec=0.02)
        if not matched():
            raise RuntimeError(f'{kind} did not subscribe: {log.read_text(errors="replace")[-2000:]}')
        time.sleep(0.5)
        ps = psutil.Process(proc.pid)
        c0 = sum(ps.cpu_times()[:2])
        n = int(rate * seconds)
        t0 = time.perf_counter()
        msgs = [make(k) for k in range(min(n, 1000))]
        for k in range(n):
            batch = msgs[k % len(msgs)]
            for t, p in pubs.items():
                p.publish(batch[t])
            d = t0 + (k + 1) / rate - time.perf_counter()
            if d > 0:
                time.sleep(d)
        pub_wall = time.perf_counter() - t0
        time.sleep(1.0)
        cpu = sum(ps.cpu_times()[:2]) - c0
        proc.send_signal(signal.SIGINT)
        proc.wait(30)
    finally:
        for p in pubs.values():
            node.destroy_publisher(p)
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    text = log.read_text(errors='replace')
    sent = n * len(TOPICS)
    if kind.startswith('recorder'):
        line = [ln for ln in text.splitlines() if ln.startswith('{"recorder":')][-1]
        st = json.loads(line)['recorder']
        got = st['messages']
        lost = st['step_gaps']
        shutil.rmtree(bag, ignore_errors=True)
    else:
        line = [ln for ln in text.splitlines() if ln.startswith('{"baseline":')][-1]
        got = sum(json.loads(line)['baseline'].values())
        lost = sent - got
    return {'sent': sent, 'received': got, 'lost': lost, 'cpu_s': cpu,
            'cpu_us_per_msg': cpu / max(got, 1) * 1e6, 'cpu_percent': 100 * cpu / (pub_wall + 1.0),
            'publish_rate_achieved': n / pub_wall}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split('\n')[0])
    ap.add_argument('--quick', action='store_true', help='1 repeat of 2 s')
    ap.add_argument('--rates', type=float, nargs='+', default=[1000.0], help='steps/s (default 1000)')
    args = ap.parse_args()
    repeats, seconds = (1, 2.0) if args.quick else (3, 4.0)
    rates = args.rates
    import rclpy
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.node import Node

    runtime.apply_containment()
    domain = runtime.use_run_domain()  # held until this process exits
    print(f'ROS_DOMAIN_ID {domain.domain_id} ({domain.source})', flush=True)
    load_start = os.getloadavg()
    env = runtime.ros_env()
    tmp = Path(tempfile.mkdtemp(prefix='ehss-bench-recorder-'))
    rclpy.init()
    node = Node('bench_pub', namespace='/ehss')
    executor = SingleThreadedExecutor()
    executor.add_node(node)
    make = _messages()
    results = []
    try:
        for rate in rates:
            runs: dict[str, list] = {k: [] for k in KINDS}
            for _ in range(repeats):
                for kind in KINDS:
                    runs[kind].append(one(kind, rate, seconds, env, tmp, node, executor, make))
            med = {k: {f: float(np.median([r[f] for r in v])) for f in v[0]} for k, v in runs.items()}
            base = max(med['baseline']['cpu_us_per_msg'], 1e-9)
            results.append({'steps_per_s': rate, 'messages_per_s': rate * len(TOPICS), 'median': med,
                            'runs': runs, 'ratio_cpu_per_msg': med['recorder']['cpu_us_per_msg'] / base,
                            'ratio_cpu_per_msg_events_loop': med['recorder_events']['cpu_us_per_msg'] / base,
                            'ratio_to_events_loop': med['recorder']['cpu_us_per_msg'] /
                            max(med['recorder_events']['cpu_us_per_msg'], 1e-9),
                            'target_cpu_percent': 15.0,
                            'meets_target': med['recorder']['cpu_percent'] <= 15.0})
    finally:
        executor.shutdown()
        node.destroy_node()
        rclpy.try_shutdown()
        shutil.rmtree(tmp, ignore_errors=True)
    print(f'{"steps/s":>8} {"receiver":<16} {"rec/sent":>15} {"lost":>5} {"us/msg":>7} {"CPU%":>5} '
          f'{"ratio to raw sub":>16}')
    for r in results:
        base = max(r['median']['baseline']['cpu_us_per_msg'], 1e-9)
        for kind in KINDS:
            a = r['median'][kind]
            print(f'{r["steps_per_s"]:8.0f} {kind:<16} {a["received"]:7.0f}/{a["sent"]:<7.0f} '
                  f'{a["lost"]:5.0f} {a["cpu_us_per_msg"]:7.1f} {a["cpu_percent"]:5.1f} '
                  f'{a["cpu_us_per_msg"] / base:16.2f}')
    out = ROOT / 'benchmarks' / 'results' / 'recorder.json'
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps({
        'name': 'recorder',
        'figure': 'recorder CPU per recorded message [us] and CPU % of a core (drain loop) vs its '
        'EventsExecutor loop and a raw rclpy subscription that only counts, same run',
        'repeats': repeats, 'seconds_per_run': seconds,
        'machine': runtime.machine(load_start),
        'results': results}, indent=1) + '\n')
    print(f'wrote {out}')
    return 0


if __name__ == '__main__':
    sys.exit(main())

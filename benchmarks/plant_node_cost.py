"""Node cost of the plant (part of ``bench plant``): the plant node in realtime and lockstep mode and two
nodes in one process, next to bare loops, a bare rclpy timer and raw rclpy ping-pongs measured in fresh
child processes (``CHILDREN``, run by ``run_child``). Also used by ``bench scale`` (``run_raw_pingpong``).
"""

from __future__ import annotations

import json
import math
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from ehss_lab import runtime

# containment first: the children (this module imported by ``python -c``) start rclpy in this process
runtime.apply_containment()

ROOT = Path(__file__).resolve().parents[1]
HERE = Path(__file__).resolve().parent
PLANT_EXE = ROOT / 'ros2_ws' / 'install' / 'ehss_plant' / 'lib' / 'ehss_plant' / 'plant'
PR_SET_TIMERSLACK = 29


def _pct(a: np.ndarray) -> dict:
    a = np.abs(np.asarray(a, dtype=float)) * 1e6
    return {'p50_us': float(np.percentile(a, 50)), 'p99_us': float(np.percentile(a, 99)),
            'max_us': float(a.max()), 'n': int(a.size)}


def _rt_settings(fifo: bool, slack_ns: int) -> str:
    sched = 'SCHED_OTHER'
    if slack_ns > 0:
        import ctypes
        ctypes.CDLL(None).prctl(PR_SET_TIMERSLACK, ctypes.c_ulong(slack_ns), 0, 0, 0)
    if fifo:
        try:
            os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(50))
            sched = 'SCHED_FIFO:50'
        except OSError as e:
            sched = f'SCHED_OTHER (FIFO refused: {e})'
    return sched


# ------------------------------------------------------------------------------------------ children
def child_rt_bare(duration: float, fifo: bool, busy_us: int, slack_ns: int) -> dict:
    """Bare absolute-deadline loop at 1 kHz: sleep (+ optional busy-wait) to each deadline, no work."""
    sched = _rt_settings(fifo, slack_ns)
    period = 1_000_000
    busy = busy_us * 1000
    n = int(duration * 1000)
    err = np.empty(n)
    mono = time.monotonic_ns
    cpu0, w0 = time.process_time(), time.monotonic()
    deadline = mono() + period
    for k in range(n):
        wait = deadline - mono()
        if wait > busy:
            time.sleep((wait - busy) * 1e-9)
        while mono() < deadline:
            pass
        err[k] = (mono() - deadline) * 1e-9
        deadline += period
    wall = time.monotonic() - w0
    return {**_pct(err), 'cpu_percent': 100 * (time.process_time() - cpu0) / wall, 'sched': sched,
            'rate_hz': n / wall}


def child_rt_timer(duration: float) -> dict:
    """Bare rclpy 1 kHz timer on a SingleThreadedExecutor (spin_once loop), no work in the callback."""
    import rclpy
    from rclpy.executors import SingleThreadedExecutor
    rclpy.init()
    node = rclpy.create_node('bench_timer')
    ex = SingleThreadedExecutor()
    ex.add_node(node)
    stamps: list[int] = []
    node.create_timer(0.001, lambda: stamps.append(time.monotonic_ns()))
    cpu0, w0 = time.process_time(), time.monotonic()
    end = w0 + duration
    while time.monotonic() < end:
        ex.spin_once(timeout_sec=0.01)
    wall = time.monotonic() - w0
    cpu = time.process_time() - cpu0
    t = np.array(stamps[1:], dtype=np.int64)
    rel = t - stamps[0]
    grid = np.round(rel / 1_000_000).astype(np.int64)
    err = (rel - grid * 1_000_000) * 1e-9
    missed = int(grid[-1] - len(grid)) if len(grid) else 0
    node.destroy_node()
    rclpy.shutdown()
    return {**_pct(err), 'cpu_percent': 100 * cpu / wall, 'rate_hz': len(stamps) / wall,
            'missed_periods': missed}


class _HandLoop:
    """Minimal rcl wait-set loop on one subscription (the technique the plant node uses)."""

    def __init__(self, node, sub) -> None:
        from rclpy.impl.implementation_singleton import rclpy_implementation as _rclpy
        self.sub = sub
        self._enter = [sub.handle.__enter__(), node.context.handle.__enter__()]
        self.ws = _rclpy.WaitSet(1, 0, 0, 0, 0, 0, node.context.handle)

    def wait_take(self, timeout_ns: int) -> list:
        ws = self.ws
        ws.clear_entities()
        ws.add_subscription(self.sub.handle)
        ws.wait(timeout_ns)
        out = []
        while True:
            r = self.sub.handle.take_message(self.sub.msg_type, self.sub.raw)
            if r is None:
                return out
            out.append(r[0])


def _qos():
    from rclpy.qos import QoSProfile
    return QoSProfile(depth=10)


def child_echo(duration: float, warmup: float) -> dict:
    """Trivial controller: answers every PlantState with a ValveCommand of the same step (hand loop).

    Measures the answered rate over ``duration`` s after the first message + ``warmup`` s."""
    import rclpy
    from rclpy.node import Node

    from ehss_msgs.msg import PlantState, ValveCommand
    rclpy.init()
    node = Node('bench_echo', namespace='/ehss')
    pub = node.create_publisher(ValveCommand, 'valve_command', _qos())
    sub = node.create_subscription(PlantState, 'plant_state', lambda m: None, _qos())
    loop = _HandLoop(node, sub)
    cmd = ValveCommand()
    n = 0
    t_first = None
    t_a = n_a = None
    t_stop = time.monotonic() + 60.0
    cpu0 = None
    while rclpy.ok() and time.monotonic() < t_stop:
        for msg in loop.wait_take(50_000_000):
            cmd.step = msg.step
            cmd.current = 1e-4 * (0.2 - msg.position)
            pub.publish(cmd)
            n += 1
        now = time.monotonic()
        if t_first is None and n:
            t_first = now
            t_stop = now + warmup + duration + 0.2
        if t_first is not None and t_a is None and now >= t_first + warmup:
            t_a, n_a, cpu0 = now, n, time.process_time()
        if t_a is not None and now >= t_a + duration:
            break
    res = {'answered': n}
    if t_a is not None:
        wall = time.monotonic() - t_a
        res.update(rate_hz=(n - n_a) / wall, cpu_percent=100 * (time.process_time() - cpu0) / wall)
    node.destroy_node()
    rclpy.try_shutdown()
    return res


def child_ping(duration: float, style: str) -> dict:
    """Raw ping-pong initiator: publish PlantState(step k), wait for ValveCommand(step k), repeat."""
    import rclpy
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.node import Node

    from ehss_msgs.msg import PlantState, ValveCommand
    rclpy.init()
    node = Node('bench_ping', namespace='/ehss')
    pub = node.create_publisher(PlantState, 'plant_state', _qos())
    got = []
    sub = node.create_subscription(ValveCommand, 'valve_command', got.append, _qos())
    ex = SingleThreadedExecutor()
    ex.add_node(node)
    t0 = time.monotonic()
    while (pub.get_subscription_count() < 1 or sub.get_publisher_count() < 1) and time.monotonic() - t0 < 20:
        ex.spin_once(timeout_sec=0.01)
    loop = _HandLoop(node, sub) if style == 'waitset' else None
    msg = PlantState()
    k = 0
    t_end = time.monotonic() + duration
    cpu0, w0 = time.process_time(), time.monotonic()
    while time.monotonic() < t_end and rclpy.ok():
        msg.step = k
        msg.position = 1e-6 * k
        pub.publish(msg)
        deadline = time.monotonic() + 1.0
        done = False
        while not done and time.monotonic() < deadline:
            if loop is not None:
                got.extend(loop.wait_take(100_000_000))
            else:
                ex.spin_once(timeout_sec=0.1)
            while got:
                if got.pop().step == k:
                    done = True
        k += 1
    wall = time.monotonic() - w0
    res = {'rate_hz': k / wall, 'cpu_percent': 100 * (time.process_time() - cpu0) / wall, 'cycles': k}
    node.destroy_node()
    rclpy.try_shutdown()
    return res


def child_inproc(duration: float, what: str, minimal: bool = False) -> dict:
    """Two nodes in one process on one EventsExecutor: plant + trivial controller, or raw ping-pong."""
    import rclpy
    from rclpy.experimental import EventsExecutor
    from rclpy.node import Node
    from rclpy.parameter import Parameter

    from ehss_msgs.msg import PlantState, ValveCommand
    rclpy.init()
    ex = EventsExecutor()
    ctl = Node('bench_ctl', namespace='/ehss')
    pub = ctl.create_publisher(ValveCommand, 'valve_command', _qos())
    cmd = ValveCommand()

    def answer(msg):
        cmd.step = msg.step
        cmd.current = 1e-4 * (0.2 - msg.position)
        pub.publish(cmd)
    ctl.create_subscription(PlantState, 'plant_state', answer, _qos())
    ex.add_node(ctl)
    w = {}
    if what == 'plant':
        from ehss_plant.plant_node import PlantNode
        overrides = [Parameter('mode', value='lockstep')]
        if minimal:  # plant_state only (no /clock, no joint_states)
            overrides += [Parameter('publish_clock', value=False),
                          Parameter('publish_joint_states', value=False)]
        plant = PlantNode(parameter_overrides=overrides)
        ex.add_node(plant)

        def stop():
            now = time.monotonic()
            if 'a' not in w and plant.session.k >= 500:
                w['a'], w['ka'], w['cpu'] = now, plant.session.k, time.process_time()
            return 'a' in w and now - w['a'] >= duration
        plant.spin_lockstep_in(ex, should_stop=stop)
        k_end = plant.session.k
    else:
        ping = Node('bench_ping', namespace='/ehss')
        ppub = ping.create_publisher(PlantState, 'plant_state', _qos())
        st = PlantState()
        state = {'k': 0}

        chunk = {'fut': None, 'deadline': 0.0}

        def on_cmd(c):
            if c.step == state['k']:
                state['k'] += 1
                st.step = state['k']
                ppub.publish(st)
                f = chunk['fut']
                if f is not None and time.monotonic() >= chunk['deadline'] and not f.done():
                    f.set_result(None)
        ping.create_subscription(ValveCommand, 'valve_command', on_cmd, _qos())
        ex.add_node(ping)
        t0 = time.monotonic()
        while ppub.get_subscription_count() < 1 and time.monotonic() - t0 < 10:
            ex.spin_once(timeout_sec=0.01)
        st.step = 0
        ppub.publish(st)
        from rclpy.task import Future
        while True:
            # the same chunked spin_until_future_complete as PlantNode.spin_lockstep_in
            chunk['fut'], chunk['deadline'] = Future(), time.monotonic() + 0.02
            ex.spin_until_future_complete(chunk['fut'], timeout_sec=0.02)
            now = time.monotonic()
            if 'a' not in w and state['k'] >= 500:
                w['a'], w['ka'], w['cpu'] = now, state['k'], time.process_time()
            if 'a' in w and now - w['a'] >= duration:
                break
        k_end = state['k']
    wall = time.monotonic() - w['a']
    res = {'rate_hz': (k_end - w['ka']) / wall, 'cpu_percent': 100 * (time.process_time() - w['cpu']) / wall}
    rclpy.try_shutdown()
    return res


CHILDREN = {'rt-bare': child_rt_bare, 'rt-timer': child_rt_timer, 'echo': child_echo, 'ping': child_ping,
            'inproc': child_inproc}


# ------------------------------------------------------------------------------------------ parent helpers
def _env() -> dict:
    env = runtime.ros_env()  # contained, on the run's ROS_DOMAIN_ID (main() reserves it)
    env.setdefault('ROS_LOG_DIR', tempfile.mkdtemp(prefix='bench-plant-ros-'))
    return env


def _spawn_child(name: str, kwargs: dict) -> subprocess.Popen:
    code = (f'import sys, json; sys.path.insert(0, {str(HERE)!r}); import plant_node_cost as b; '
            f'print("RESULT " + json.dumps(b.CHILDREN[{name!r}](**{kwargs!r})), flush=True)')
    return subprocess.Popen([sys.executable, '-c', code], env=_env(), stdout=subprocess.PIPE,
                            stderr=subprocess.DEVNULL, text=True, start_new_session=True)


def _result(proc: subprocess.Popen, timeout: float) -> dict:
    try:
        out, _ = proc.communicate(timeout=timeout)
    except subprocess.TimeoutExpired:
        proc.kill()
        out, _ = proc.communicate()
        return {'error': 'timeout'}
    for line in out.splitlines():
        if line.startswith('RESULT '):
            return json.loads(line[7:])
    return {'error': f'no result (rc {proc.returncode})'}


def run_child(name: str, timeout: float = 120.0, **kwargs) -> dict:
    return _result(_spawn_child(name, kwargs), timeout)


def _start_plant(args: list[str], summary: Path) -> subprocess.Popen:
    argv = [str(PLANT_EXE), '--ros-args', '-p', f'summary_path:={summary}', *args]
    return subprocess.Popen(argv, env=_env(), stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                            start_new_session=True)


def _stop(proc: subprocess.Popen) -> None:
    import signal
    for sig in (signal.SIGINT, signal.SIGTERM, signal.SIGKILL):
        if proc.poll() is not None:
            return
        proc.send_signal(sig)
        try:
            proc.wait(timeout=5)
        except subprocess.TimeoutExpired:
            continue


def run_plant_realtime(duration: float, extra: list[str]) -> dict:
    """Plant node in realtime mode with the trivial controller answering; period errors from 0.5 s after
    the loop starts (``stats_warmup``: start-up and DDS discovery are left out) until ``duration`` s after
    the controller's first answer."""
    summary = Path(tempfile.mkstemp(suffix='.json')[1])
    plant = _start_plant(['-p', 'mode:=realtime', '-p', 'watchdog_timeout:=0.0', '-p', 'stats_warmup:=0.5',
                          *extra], summary)
    e = run_child('echo', timeout=90, duration=duration, warmup=0.5)
    _stop(plant)
    try:
        s = json.loads(summary.read_text())
    except (OSError, json.JSONDecodeError):
        return {'error': 'no plant summary'}
    finally:
        summary.unlink(missing_ok=True)
    return {'p50_us': s['period_err_p50_us'], 'p99_us': s['period_err_p99_us'],
            'max_us': s['period_err_max_us'], 'cpu_percent': s['cpu_percent'],
            'rate_hz': s['achieved_rate_hz'],
            'ticks': s['ticks'], 'overruns': s['overruns'], 'missing_commands': s['missing_commands'],
            'late_commands': s['late_commands'], 'sched': s['sched'],
            'controller_answered': e.get('answered'), 'controller_rate_hz': e.get('rate_hz')}


def run_plant_lockstep(duration: float, extra: tuple[str, ...] = ()) -> dict:
    summary = Path(tempfile.mkstemp(suffix='.json')[1])
    plant = _start_plant(['-p', 'mode:=lockstep', '-p', 'lockstep_timeout:=2.0', *extra], summary)
    e = run_child('echo', timeout=60, duration=duration, warmup=0.5)
    _stop(plant)
    try:
        s = json.loads(summary.read_text())
    except (OSError, json.JSONDecodeError):
        s = {}
    summary.unlink(missing_ok=True)
    return {'rate_hz': e.get('rate_hz', math.nan), 'controller_cpu_percent': e.get('cpu_percent'),
            'plant_cpu_percent': s.get('cpu_percent'), 'lockstep_timeouts': s.get('lockstep_timeouts')}


def run_raw_pingpong(duration: float, style: str) -> dict:
    echo = _spawn_child('echo', {'duration': duration + 5, 'warmup': 0.0})
    r = run_child('ping', timeout=60, duration=duration, style=style)
    _stop(echo)
    return r

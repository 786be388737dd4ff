#!/usr/bin/env python3
"""Benchmark: the EHSS plant (model kernel and plant node) against baselines measured in the same run.

Figures (medians over repeats; each ROS measurement in fresh processes, interleaved with its baseline):
- realtime period error p50/p99/max [us] and CPU [% of one core] of the plant node at 1 kHz with a trivial
  controller answering in another process, next to a bare rclpy 1 kHz timer and a bare hand-written
  absolute-deadline loop (no ROS work); also with SCHED_FIFO + 100 us busy-wait + 1 ns timer slack
  next to the bare loop with the same settings.
- lockstep cycles/s: plant node + trivial controller (two processes) next to a raw rclpy ping-pong of the
  same messages between two processes (pinger with an executor, and with a hand wait-set loop).
- two nodes in one process (plant + trivial controller on one EventsExecutor) steps/s, next to a raw
  ping-pong of two trivial nodes on the same executor.
- 20 s closed-loop episode (PID, 1 kHz) cost: jitted kernel, batch of 256, Python loop calling the jitted
  tick, next to solve_ivp (DOP853 rtol 1e-10, the accuracy reference) and a plain-Python RK4 loop.

    tools/bench_plant.py            # 3 repeats (~3 min on a quiet 2 vCPU VM; solve_ivp 2 repeats)
    tools/bench_plant.py --quick    # 1 repeat, shorter runs

Needs the ehss environment (``. ./ehss-env.sh``). Writes bench/results/plant.json.
"""
from __future__ import annotations

import argparse
import json
import math
import os
import platform
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / 'ros2_ws' / 'src' / 'ehss_plant'))
PLANT_EXE = ROOT / 'ros2_ws' / 'install' / 'ehss_plant' / 'lib' / 'ehss_plant' / 'plant'
PR_SET_TIMERSLACK = 29


def machine() -> dict:
    cpu = ''
    try:
        for line in Path('/proc/cpuinfo').read_text().splitlines():
            if line.startswith('model name'):
                cpu = line.split(':', 1)[1].strip()
                break
    except OSError:
        pass
    import numba
    return {'node': platform.node(), 'cpu': cpu, 'cpus': os.cpu_count(), 'python': platform.python_version(),
            'numpy': np.__version__, 'numba': numba.__version__, 'platform': platform.platform(),
            'rmw': os.environ.get('RMW_IMPLEMENTATION', 'default'), 'loadavg_at_end': os.getloadavg()}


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
            if 'a' not in w and plant.k >= 500:
                w['a'], w['ka'], w['cpu'] = now, plant.k, time.process_time()
            return 'a' in w and now - w['a'] >= duration
        plant.spin_lockstep_in(ex, should_stop=stop)
        k_end = plant.k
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
    env = dict(os.environ)
    env.setdefault('ROS_DOMAIN_ID', '11')
    env['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
    env['ROS_LOCALHOST_ONLY'] = '1'
    env.setdefault('ROS_LOG_DIR', tempfile.mkdtemp(prefix='bench-plant-ros-'))
    return env


def _spawn_child(name: str, kwargs: dict) -> subprocess.Popen:
    code = (f'import sys, json; sys.path.insert(0, {str(ROOT / "tools")!r}); import bench_plant as b; '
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


# ------------------------------------------------------------------------------------------ episodes
def _episode_kernels():
    import numba

    from ehss_plant import model as m

    @numba.njit(cache=False)
    def episode(p, n, kp, ki, kd, r):
        x1 = x2 = x3 = x4 = 0.0
        integ = 0.0
        dt = p[m.P_DT]
        J = 0.0
        for k in range(n):
            e = r - x3
            integ += e * dt
            u = kp * e + ki * integ - kd * x2
            x1, x2, x3, x4 = m._tick(x1, x2, x3, x4, u, k * dt, p, 0.0)
            if (k + 1) % 10 == 0:
                J += (x3 - r) ** 2 + u * u
        return x3, J

    @numba.njit(cache=False, parallel=True)
    def episode_batch(X, p, n, kp, ki, kd, r):
        # prange over episodes, each running its whole tick loop (a parallel launch per tick costs more)
        N = X.shape[0]
        dt = p[m.P_DT]
        out = np.empty((N, 4))
        for j in numba.prange(N):
            x1, x2, x3, x4 = X[j, 0], X[j, 1], X[j, 2], X[j, 3]
            integ = 0.0
            for k in range(n):
                e = r[j] - x3
                integ += e * dt
                u = kp * e + ki * integ - kd * x2
                x1, x2, x3, x4 = m._tick(x1, x2, x3, x4, u, k * dt, p, 0.0)
            out[j, 0], out[j, 1], out[j, 2], out[j, 3] = x1, x2, x3, x4
        return out

    @numba.njit(cache=False)
    def episode_batch_per_tick(X, p, n, kp, ki, kd, r):
        # the same through plant_tick_batch once per tick (N plants stepped together)
        N = X.shape[0]
        integ = np.zeros(N)
        U = np.empty(N)
        D = np.zeros(N)
        dt = p[m.P_DT]
        for k in range(n):
            for j in range(N):
                e = r[j] - X[j, 2]
                integ[j] += e * dt
                U[j] = kp * e + ki * integ[j] - kd * X[j, 1]
            X = m.plant_tick_batch(X, U, k * dt, p, D)
        return X
    return episode, episode_batch, episode_batch_per_tick


def _python_rk4_episode(pp, n, kp, ki, kd, r):
    """Plain-Python baseline: the same equations and RK4 (contact load, delta_f) with floats and math."""
    P = pp
    Pd, S, mt, k_, al, ga = P.Pd, P.S, P.mt, P.k, P.alpha, P.gamma
    c4 = 4 * P.B / P.Vt
    th1, th2, th3 = P.theta

    def f(x1, x2, x3, u):
        rad = Pd - x1 if u > 0 else (Pd + x1 if u < 0 else Pd)
        rad = max(rad, 0.0)
        q = k_ * u * math.sqrt(rad) - al * x1 / (1 + ga * abs(u)) - S * x2
        beta = P.kl + P.dkl + th1 * x3 * x3 + th2 * x2 * x2 + th3 * x1 * x1
        s = x2 / P.v_ref
        b = P.b0 + P.F_max * math.tanh(s * s)
        return c4 * q, (S * x1 - b * x2 - beta * x3) / mt, x2

    x1 = x2 = x3 = 0.0
    integ = 0.0
    dt = P.dt
    h = dt / P.n_sub
    J = 0.0
    for k in range(n):
        e = r - x3
        integ += e * dt
        u = kp * e + ki * integ - kd * x2
        for _ in range(P.n_sub):
            a = f(x1, x2, x3, u)
            b = f(x1 + .5 * h * a[0], x2 + .5 * h * a[1], x3 + .5 * h * a[2], u)
            c = f(x1 + .5 * h * b[0], x2 + .5 * h * b[1], x3 + .5 * h * b[2], u)
            d = f(x1 + h * c[0], x2 + h * c[1], x3 + h * c[2], u)
            x1 += h / 6 * (a[0] + 2 * b[0] + 2 * c[0] + d[0])
            x2 += h / 6 * (a[1] + 2 * b[1] + 2 * c[1] + d[1])
            x3 += h / 6 * (a[2] + 2 * b[2] + 2 * c[2] + d[2])
        if (k + 1) % 10 == 0:
            J += (x3 - r) ** 2 + u * u
    return x3, J


def _ivp_episode(p, n, kp, ki, kd, r):
    from scipy.integrate import solve_ivp

    from ehss_plant import model as m
    x = np.zeros(4)
    integ = 0.0
    dt = p[m.P_DT]
    J = 0.0
    for k in range(n):
        e = r - x[2]
        integ += e * dt
        u = kp * e + ki * integ - kd * x[1]
        x[3] = u
        sol = solve_ivp(lambda t, y, u=u: m.derivative(t, y, u, p, 0.0), (k * dt, (k + 1) * dt), x,
                        method='DOP853', rtol=1e-10, atol=1e-13)
        x = sol.y[:, -1].copy()
        if (k + 1) % 10 == 0:
            J += (x[2] - r) ** 2 + u * u
    return x[2], J


def _python_loop_jitted_tick(p, n, kp, ki, kd, r):
    from ehss_plant import model as m
    x = np.zeros(4)
    integ = 0.0
    dt = p[m.P_DT]
    J = 0.0
    for k in range(n):
        e = r - x[2]
        integ += e * dt
        u = kp * e + ki * integ - kd * x[1]
        x = m.plant_tick(x, u, k * dt, p, 0.0)
        if (k + 1) % 10 == 0:
            J += (x[2] - r) ** 2 + u * u
    return x[2], J


def bench_episodes(repeats: int, quick: bool) -> dict:
    from ehss_plant.model import PlantParams
    pp = PlantParams()
    p = pp.pack()
    n = 20_000
    g = (0.02, 0.01, 2e-4, 0.2)
    episode, episode_batch, episode_batch_per_tick = _episode_kernels()
    episode(p, 10, *g)  # compile
    N = 256
    episode_batch(np.zeros((N, 4)), p, 2, g[0], g[1], g[2], np.full(N, 0.2))
    episode_batch_per_tick(np.zeros((N, 4)), p, 2, g[0], g[1], g[2], np.full(N, 0.2))

    def timed(fn, reps):
        ts, out = [], None
        for _ in range(reps):
            t = time.perf_counter()
            out = fn()
            ts.append(time.perf_counter() - t)
        return float(np.median(ts)), out

    t_jit, (x_jit, J_jit) = timed(lambda: episode(p, n, *g), max(5, repeats * 3))
    t_batch, Xb = timed(lambda: episode_batch(np.zeros((N, 4)), p, n, g[0], g[1], g[2], np.full(N, 0.2)),
                        repeats)
    t_bpt, Xt = timed(lambda: episode_batch_per_tick(np.zeros((N, 4)), p, n, g[0], g[1], g[2],
                                                     np.full(N, 0.2)), 1)
    t_pyj, (x_pyj, J_pyj) = timed(lambda: _python_loop_jitted_tick(p, n, *g), repeats)
    t_py, (x_py, J_py) = timed(lambda: _python_rk4_episode(pp, n, *g), repeats)
    t_ivp, (x_ivp, J_ivp) = timed(lambda: _ivp_episode(p, n if not quick else 5000, *g), min(repeats, 2))
    if quick:
        t_ivp *= 4.0  # 5 s episode scaled to 20 s
    return {
        'episode_jit_s': t_jit, 'episode_batch256_s': t_batch, 'episode_batch_per_episode_s': t_batch / N,
        'episode_batch256_plant_tick_batch_s': t_bpt,
        'episode_python_loop_jitted_tick_s': t_pyj, 'episode_plain_python_s': t_py,
        'episode_solve_ivp_s': t_ivp, 'objective_jit': J_jit, 'objective_plain_python': J_py,
        'objective_solve_ivp': None if quick else J_ivp, 'final_position_jit': x_jit,
        'final_position_batch0': float(Xb[0, 2]), 'final_position_solve_ivp': None if quick else x_ivp,
        'batch_equals_single': bool(float(Xb[0, 2]) == x_jit and float(Xt[0, 2]) == x_jit),
        'plain_python_vs_jit_objective_rel': abs(J_py / J_jit - 1),
        'solve_ivp_vs_jit_objective_rel': None if quick else abs(J_ivp / J_jit - 1),
    }


def _med(rows: list[dict], key: str) -> float:
    vals = [r[key] for r in rows if isinstance(r.get(key), int | float) and r.get(key) is not None]
    return float(np.median(vals)) if vals else math.nan


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument('--quick', action='store_true', help='1 repeat, shorter runs')
    ap.add_argument('--repeats', type=int, default=None)
    ap.add_argument('--out', default=str(ROOT / 'bench' / 'results' / 'plant.json'))
    args = ap.parse_args(argv)
    reps = args.repeats or (1 if args.quick else 3)
    rt_d = 2.0 if args.quick else 3.0
    ls_d = 1.5 if args.quick else 2.0
    t0 = time.monotonic()
    load_start = os.getloadavg()
    fifo_args = ['-p', 'rt_sched_fifo:=true', '-p', 'rt_busy_wait_us:=100', '-p', 'rt_timer_slack_ns:=1']
    raw: dict[str, list[dict]] = {k: [] for k in (
        'rt_bare', 'rt_timer', 'rt_plant', 'rt_bare_fifo', 'rt_plant_fifo', 'ls_raw_exec', 'ls_raw_waitset',
        'ls_plant', 'inproc_raw', 'inproc_plant', 'inproc_plant_min')}
    for r in range(reps):
        print(f'repeat {r + 1}/{reps}: realtime', flush=True)
        raw['rt_bare'].append(run_child('rt-bare', duration=rt_d, fifo=False, busy_us=0, slack_ns=0))
        raw['rt_timer'].append(run_child('rt-timer', duration=rt_d))
        raw['rt_plant'].append(run_plant_realtime(rt_d, []))
        raw['rt_bare_fifo'].append(run_child('rt-bare', duration=rt_d, fifo=True, busy_us=100, slack_ns=1))
        raw['rt_plant_fifo'].append(run_plant_realtime(rt_d, fifo_args))
        print(f'repeat {r + 1}/{reps}: lockstep', flush=True)
        raw['ls_raw_exec'].append(run_raw_pingpong(ls_d, 'executor'))
        raw['ls_raw_waitset'].append(run_raw_pingpong(ls_d, 'waitset'))
        raw['ls_plant'].append(run_plant_lockstep(ls_d))
        raw['inproc_raw'].append(run_child('inproc', duration=ls_d, what='raw'))
        raw['inproc_plant'].append(run_child('inproc', duration=ls_d, what='plant'))
        raw['inproc_plant_min'].append(run_child('inproc', duration=ls_d, what='plant', minimal=True))
    print('episodes', flush=True)
    ep = bench_episodes(reps, args.quick)

    keys = ('p50_us', 'p99_us', 'max_us', 'cpu_percent', 'rate_hz')
    m = {k: {f: _med(v, f) for f in keys} for k, v in raw.items()}
    fig = []

    def add(name, value, unit, baseline_name, baseline, target=None, better='lower'):
        ratio = value / baseline if baseline and not math.isnan(baseline) else math.nan
        ok = None
        if target is not None:  # 'ratio <= 1.1', 'value >= 20000', ...
            lhs, op, rhs = target.split()
            x = ratio if lhs == 'ratio' else value
            ok = bool(x <= float(rhs)) if op == '<=' else bool(x >= float(rhs))
        fig.append({'figure': name, 'value': value, 'unit': unit, 'baseline': baseline_name,
                    'baseline_value': baseline, 'ratio': ratio, 'target': target, 'pass': ok,
                    'better': better, 'repeats': reps})

    add('realtime p99 period error (plant node, SCHED_OTHER)', m['rt_plant']['p99_us'], 'us',
        'bare hand-written deadline loop', m['rt_bare']['p99_us'], 'ratio <= 1.1')
    add('realtime p99 period error (plant node, SCHED_OTHER) vs rclpy timer', m['rt_plant']['p99_us'], 'us',
        'bare rclpy 1 kHz timer (SingleThreadedExecutor)', m['rt_timer']['p99_us'])
    add('realtime p50 period error (plant node)', m['rt_plant']['p50_us'], 'us', 'bare deadline loop',
        m['rt_bare']['p50_us'])
    add('realtime max period error (plant node)', m['rt_plant']['max_us'], 'us', 'bare deadline loop',
        m['rt_bare']['max_us'])
    add('realtime CPU (plant node)', m['rt_plant']['cpu_percent'], '% of a core', 'bare rclpy 1 kHz timer',
        m['rt_timer']['cpu_percent'])
    add('realtime p99 period error (plant node, SCHED_FIFO+busy-wait 100us+slack 1ns)',
        m['rt_plant_fifo']['p99_us'], 'us', 'bare deadline loop, same settings', m['rt_bare_fifo']['p99_us'],
        'value <= 100')
    add('realtime CPU (plant node, SCHED_FIFO)', m['rt_plant_fifo']['cpu_percent'], '% of a core',
        'bare deadline loop, same settings', m['rt_bare_fifo']['cpu_percent'])
    add('realtime achieved rate (plant node)', m['rt_plant']['rate_hz'], 'Hz', 'nominal', 1000.0,
        better='closer')
    best_raw = max(m['ls_raw_exec']['rate_hz'], m['ls_raw_waitset']['rate_hz'])
    add('lockstep cycles/s, two processes (plant node + trivial controller)', m['ls_plant']['rate_hz'],
        'cycles/s', 'raw rclpy ping-pong, best of executor / wait-set pinger', best_raw, 'ratio >= 0.9',
        better='higher')
    add('lockstep cycles/s vs raw ping-pong with executor pinger', m['ls_plant']['rate_hz'], 'cycles/s',
        'raw rclpy ping-pong (SingleThreadedExecutor pinger)', m['ls_raw_exec']['rate_hz'], better='higher')
    add('lockstep cycles/s vs raw ping-pong with wait-set pinger', m['ls_plant']['rate_hz'], 'cycles/s',
        'raw rclpy ping-pong (hand wait-set pinger)', m['ls_raw_waitset']['rate_hz'], better='higher')
    add('two nodes in one process (plant + controller, EventsExecutor)', m['inproc_plant']['rate_hz'],
        'steps/s', 'raw in-process ping-pong, same executor and spin', m['inproc_raw']['rate_hz'],
        'value >= 20000', better='higher')
    add('two nodes in one process, plant_state only (no /clock, joint_states)',
        m['inproc_plant_min']['rate_hz'], 'steps/s', 'raw in-process ping-pong, same executor and spin',
        m['inproc_raw']['rate_hz'], 'value >= 20000', better='higher')
    add('20 s episode, jitted kernel', ep['episode_jit_s'], 's', 'solve_ivp DOP853 rtol 1e-10',
        ep['episode_solve_ivp_s'])
    add('20 s episode, jitted kernel vs plain Python RK4', ep['episode_jit_s'], 's', 'plain-Python RK4 loop',
        ep['episode_plain_python_s'])
    add('20 s episode, batch of 256 (per episode, prange over episodes)', ep['episode_batch_per_episode_s'],
        's', 'single jitted episode', ep['episode_jit_s'])
    add('20 s episode, batch of 256 via plant_tick_batch per tick (per episode)',
        ep['episode_batch256_plant_tick_batch_s'] / 256, 's', 'single jitted episode', ep['episode_jit_s'])
    add('20 s episode, Python loop calling jitted plant_tick (node path)',
        ep['episode_python_loop_jitted_tick_s'], 's', 'plain-Python RK4 loop', ep['episode_plain_python_s'])

    elapsed = time.monotonic() - t0
    print()
    print(f'{"figure":<78} {"value":>11} {"baseline":>11} {"ratio":>8}  target')
    for f in fig:
        tgt = '' if f['target'] is None else f"{f['target']} {'PASS' if f['pass'] else 'FAIL'}"
        print(f"{f['figure'][:78]:<78} {f['value']:>11.4g} {f['baseline_value']:>11.4g} "
              f"{f['ratio']:>8.3g}  {tgt}")
        print(f"{'   ' + f['unit'] + '; baseline: ' + f['baseline']:<78}")
    print(f'\nbench time {elapsed:.0f} s')
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps({
        'name': 'plant', 'date': time.strftime('%Y-%m-%dT%H:%M:%SZ', time.gmtime()),
        'machine': machine() | {'loadavg_at_start': load_start},
        'repeats': reps, 'durations_s': {'realtime': rt_d, 'lockstep': ls_d}, 'figures': fig,
        'medians': m, 'episodes': ep, 'raw': raw, 'elapsed_s': elapsed,
    }, indent=1, default=float) + '\n')
    print(f'wrote {out}')
    return 0


if __name__ == '__main__':
    sys.exit(main())

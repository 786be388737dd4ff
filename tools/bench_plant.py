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
- model kernel (the price of accuracy): 20 s PID episode (product kernel vs the previous 3-sub-step RK4
  on the same model, vs solve_ivp DOP853 rtol 1e-10, batch of 64, node path), the paper's backstepping at
  Table 2's optimum (bang-bang at 10 mA: closed-loop episode, and its commands replayed through the plant
  kernel and the RK4 baseline), bang-bang at the valve's rated current every tick, and a tick that spends
  its whole step budget (kernel and node path; target <= 50 us). Single-thread figures are process CPU
  time (robust on a shared VM); parallel ones wall time.

    tools/bench_plant.py                 # 3 repeats (~4 min on a quiet 2 vCPU VM)
    tools/bench_plant.py --quick         # 1 repeat, shorter runs
    tools/bench_plant.py --kernel-only   # the kernel figures only (no ROS), merged into the result file

Needs the ehss environment (``. ./ehss-env.sh``). Writes bench/results/plant.json.
"""
from __future__ import annotations

import argparse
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
from ehss_lab.bench import figure, figure_table, median_of

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / 'ros2_ws' / 'src' / 'ehss_plant'))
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


# ------------------------------------------------------------------------------------------ kernel
def _rk4_kernels():
    """The previous scheme's kernels (tools/plant_rk4.py; no longer in the product path)."""
    sys.path.insert(0, str(ROOT / 'tools'))
    import plant_rk4
    return plant_rk4.rk4_run, plant_rk4.pid_episode, plant_rk4.pid_batch


def rk4_run(x0: np.ndarray, U: np.ndarray, p: np.ndarray, n_sub: int = 3) -> np.ndarray:
    """States (n+1, 4) of ``n_sub`` RK4 sub-steps per tick (the pre-envelope scheme) on the same model."""
    return _rk4_kernels()[0](np.asarray(x0, dtype=float), np.asarray(U, dtype=float), p, int(n_sub))


def _ivp_pid_episode(p, n, kp, ki, kd, r):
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
        x[3] = m.limit_current(u, p)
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


def _timed(fn, reps: int, cpu: bool = True):
    """Median time over reps and the last result: process CPU time (survives load on a shared VM; single
    thread) or, cpu=False, wall time (parallel kernels, whose CPU time sums the threads)."""
    clock = time.process_time if cpu else time.perf_counter
    ts, out = [], None
    for _ in range(reps):
        t = clock()
        out = fn()
        ts.append(clock() - t)
    return float(np.median(ts)), out


def paper_optimum() -> tuple[str, dict]:
    """The paper's law and Table 2's optimum (lambda 13.5585, gamma1 1e-10, the other gains as the Table 2
    ABC run fixes them: ``ehss_controller.experiments.TABLE2``): bang-bang at the 10 mA controller limit."""
    from ehss_controller.experiments import TABLE2
    return TABLE2.law, dict(TABLE2.base_gains, **{'lambda': 13.5585, 'gamma1': 1e-10})


def _bsc_commands(duration: float):
    """The paper's backstepping at Table 2's optimum (``paper_optimum``) on the paper's first experiment
    (0.2 m step, d = 0.1 m/s: the episode of the Table 2 ABC run): closed-loop episode and its commands."""
    from ehss_controller import laws
    from ehss_controller.closed_loop import simulate
    from ehss_controller.experiments import EXPERIMENTS, TABLE2
    from ehss_controller.experiments import plant as experiment_plant
    law, gains = paper_optimum()
    plant = experiment_plant(TABLE2.experiment)
    ref = EXPERIMENTS[TABLE2.experiment].reference_text
    g = laws.gain_vector(law, gains)
    simulate(law, g, plant, ref, duration=0.01)  # compile

    def episode():
        return simulate(law, g, plant, ref, duration=duration)
    return plant, episode


def _relief_share(X: np.ndarray, att: np.ndarray, plant) -> dict:
    """Where the step attempts go: ticks that start or end with the relief valves open (|x1| > Pc)."""
    pc = plant.relief_crack * plant.Pd
    inside = np.maximum(np.abs(X[:-1, 0]), np.abs(X[1:, 0])) > pc
    return {'bsc_relief_tick_share': float(inside.mean()),
            'bsc_relief_attempt_share': float(att[inside].sum() / att.sum()),
            'bsc_attempts_in_relief_ticks': float(att[inside].mean()) if inside.any() else 0.0,
            'bsc_attempts_in_other_ticks': float(att[~inside].mean()) if (~inside).any() else 0.0}


def _error_components(m, t, tr, h, y, k1, i0, ul, c, p) -> np.ndarray:
    """|local error| of one Dormand-Prince step per state (x1, x2, x3), each over its own tolerance."""
    a = ((m._A21,), (m._A31, m._A32), (m._A41, m._A42, m._A43), (m._A51, m._A52, m._A53, m._A54),
         (m._A61, m._A62, m._A63, m._A64, m._A65), (m._B1, 0.0, m._B3, m._B4, m._B5, m._B6))
    cs = (m._C2, m._C3, m._C4, m._C5, 1.0, 1.0)
    ks = [np.asarray(k1)]
    for row, ci in zip(a, cs, strict=True):
        yi = y + h * sum(aij * kj for aij, kj in zip(row, ks, strict=True))
        ks.append(np.asarray(m._f(t, tr + ci * h, yi[0], yi[1], yi[2], i0, ul, c, p, 0.0)))
    e = (m._E1, 0.0, m._E3, m._E4, m._E5, m._E6, m._E7)
    err = np.abs(h * sum(ei * ki for ei, ki in zip(e, ks, strict=True)))
    tol = p[m.P_TOL]
    return err / np.array([tol * m.TOL_PRESSURE_PER_VELOCITY, tol, tol * m.TOL_POSITION_PER_VELOCITY])


def step_profile(plant, U: np.ndarray) -> dict:
    """Where the step attempts of an open-loop run go: the kernel's step-size control replayed attempt by
    attempt (the jitted ``_dp5_step``; error control as in ``_advance``, no forced steps), recording h, the
    pressure equation's local eigenvalue lambda = d(dx1/dt)/dx1 (central difference), the error component
    that decides, and whether the step crosses the relief valves' cracking pressure."""
    from ehss_plant import model as m
    p = plant.pack()
    c = m._rhs_consts(p)
    dt, pc = p[m.P_DT], p[m.P_RELIEF_PC]
    rows = []
    y = plant.initial_state()[:3].astype(float)
    for k, u in enumerate(U):
        ul = m.limit_current(float(u), p)
        t, tr, h, first = k * dt, 0.0, dt, True
        k1 = m._f(t, 0.0, y[0], y[1], y[2], ul, ul, c, p, 0.0)
        while tr < dt:
            last = h >= (dt - tr) * (1.0 - 1e-12)
            h = dt - tr if last else h
            z1, z2, z3, q1, q2, q3, err = m._dp5_step(t, tr, h, y[0], y[1], y[2], *k1, ul, ul, c, p, 0.0)
            e = 1.0
            lam = (m._rhs_c(t + tr, y[0] + e, y[1], y[2], ul, c, p, 0.0)[0]
                   - m._rhs_c(t + tr, y[0] - e, y[1], y[2], ul, c, p, 0.0)[0]) / (2 * e)
            dom = int(np.argmax(_error_components(m, t, tr, h, y, k1, ul, ul, c, p)))
            crack = (abs(y[0]) - pc) * (abs(z1) - pc) < 0.0
            rows.append((h, abs(lam) * h, dom, err <= 1.0, crack, first))
            first = False
            if err <= 1.0:
                tr = dt if last else tr + h
                y, k1 = np.array([z1, z2, z3]), (q1, q2, q3)
                h *= m._step_factor(err)
            else:
                h *= min(m._step_factor(err), 0.9)
    r = np.array(rows, dtype=float)
    acc, rej = r[:, 3] > 0, r[:, 3] == 0
    dom = r[:, 2].astype(int)
    crossing = r[:, 4] > 0
    return {'ticks': int(len(U)), 'attempts_per_tick': len(r) / len(U),
            'rejected_per_tick': float(rej.sum() / len(U)),
            'accepted_h_us_p10_p50_p90': [float(v) for v in np.percentile(r[acc, 0] * 1e6, [10, 50, 90])],
            'accepted_h_lambda_p10_p50_p90_p99':
                [float(v) for v in np.percentile(r[acc, 1], [10, 50, 90, 99])],
            'dp5_stability_limit_h_lambda': 3.3,
            'deciding_component_share_x1_x2_x3': [float(v) for v in np.bincount(dom, minlength=3) / len(r)],
            'rejections_deciding_component_share_x1_x2_x3':
                [float(v) for v in np.bincount(dom[rej], minlength=3) / max(1, rej.sum())],
            'attempts_crossing_crack_share': float(crossing.mean()),
            'crack_crossing_rejected_share': float(rej[crossing].mean()) if crossing.any() else 0.0,
            'rejections_that_are_the_whole_tick_first_attempt':
                float((rej & (r[:, 5] > 0)).sum() / max(1, rej.sum()))}


def bench_kernel(repeats: int, quick: bool) -> dict:
    """Kernel cost and accuracy next to the 3-sub-step RK4 baseline (same model): PID and backstepping
    episodes, the envelope's hardest ticks and a tick that spends its whole step budget."""
    from ehss_plant import model as m
    from ehss_plant.model import PlantParams
    rk4, pid_episode, pid_batch = _rk4_kernels()
    pp = PlantParams()
    p = pp.pack()
    n = 20_000
    g = (0.02, 0.01, 2e-4, 0.2)
    pid_episode(p, 10, *g, 0)
    pid_episode(p, 10, *g, 3)
    pid_batch(4, p, 10, *g)
    reps = max(5, repeats * 3)
    t_pid, (x_pid, J_pid) = _timed(lambda: pid_episode(p, n, *g, 0), reps)
    t_rk4, (x_rk4, J_rk4) = _timed(lambda: pid_episode(p, n, *g, 3), reps)
    N = 64
    t_pbatch, xb = _timed(lambda: pid_batch(N, p, n, *g), repeats, cpu=False)
    t_pid_wall, _ = _timed(lambda: pid_episode(p, n, *g, 0), reps, cpu=False)
    _, att_pid, _, _ = m.run_ticks_stats(np.zeros(4), np.zeros(1), 0.0, p, np.zeros(1))
    t_node, (x_node, _) = _timed(lambda: _python_loop_jitted_tick(p, n, *g), repeats)
    n_ivp = 5000 if quick else n
    t_ivp, (x_ivp, J_ivp) = _timed(lambda: _ivp_pid_episode(p, n_ivp, *g), 1)
    t_ivp *= n / n_ivp
    # backstepping optimum: closed loop (law + plant) and its commands replayed open loop (plant only)
    plant, episode = _bsc_commands(20.0)
    t_bsc, tr = _timed(episode, repeats, cpu=False)  # prange kernel (N = 1): wall time
    U = tr.u[0, :-1].copy()
    pb = plant.pack()
    x0 = plant.initial_state()
    m.run_ticks(x0, U[:10], 0.0, pb, np.zeros(10))
    t_bplant, (Xb, att_b, rej_b, frc_b) = _timed(lambda: m.run_ticks_stats(x0, U, 0.0, pb, np.zeros(U.size)),
                                                 repeats)
    rk4(x0, U[:10], pb, 3)
    t_brk4, Xo = _timed(lambda: rk4(x0, U, pb, 3), repeats)
    # the hardest envelope input (bang-bang at the rated current every tick) and a tick that spends the
    # whole budget (tolerance 1e-14: every tick runs max_substeps attempts)
    nb = 2000
    Ubang = pp.rated_current * (-1.0) ** np.arange(nb)
    t_bang, (_, att_bang, _, _) = _timed(lambda: m.run_ticks_stats(np.zeros(4), Ubang, 0.0, p, np.zeros(nb)),
                                         repeats)
    t_bang_rk4, _ = _timed(lambda: rk4(np.zeros(4), Ubang, p, 3), repeats)
    p_cap = pp.replace(tolerance=1e-14).pack()
    m.run_ticks(np.zeros(4), Ubang[:2], 0.0, p_cap, np.zeros(2))
    t_cap, (_, att_cap, _, _) = _timed(
        lambda: m.run_ticks_stats(np.zeros(4), Ubang, 0.0, p_cap, np.zeros(nb)), repeats)
    x_cap = np.array([0.5 * pp.Pd, 1.0, 0.1, 0.0])
    m.plant_tick(x_cap, pp.rated_current, 0.0, p_cap, 0.0)

    def node_worst():
        ts = np.empty(200)
        c = time.process_time()
        for k in range(200):
            t = time.perf_counter()
            m.plant_tick(x_cap, pp.rated_current, 0.0, p_cap, 0.0)
            ts[k] = time.perf_counter() - t
        return ts, (time.process_time() - c) / 200
    worst = [node_worst() for _ in range(repeats)]
    node_ts = np.concatenate([w[0] for w in worst])
    node_cpu = float(np.median([w[1] for w in worst]))
    return {
        'pid_episode_s': t_pid, 'pid_episode_rk4x3_s': t_rk4, 'pid_objective': J_pid,
        'pid_objective_rk4x3': J_rk4, 'pid_objective_solve_ivp': J_ivp if not quick else None,
        'pid_objective_rel_error': abs(J_pid / J_ivp - 1) if not quick else None,
        'pid_objective_rel_error_rk4x3': abs(J_rk4 / J_ivp - 1) if not quick else None,
        'pid_episode_solve_ivp_s': t_ivp, 'pid_batch64_per_episode_s': t_pbatch / N,
        'pid_episode_wall_s': t_pid_wall,
        'pid_batch_equals_single': bool(float(xb[0]) == x_pid), 'pid_node_path_s': t_node,
        'node_path_equals_kernel': bool(x_node == x_pid),
        'bsc_closed_loop_episode_s': t_bsc, 'bsc_plant_only_s': t_bplant, 'bsc_plant_only_rk4x3_s': t_brk4,
        'bsc_attempts_per_tick_mean': float(att_b.mean()), 'bsc_attempts_per_tick_max': int(att_b.max()),
        'bsc_forced_total': int(frc_b.sum()),
        'bsc_rejected_per_tick_mean': float(rej_b.mean()),
        **_relief_share(Xb, att_b, plant),
        'bsc_step_profile_first_1s': step_profile(plant, U[:1000]),
        'bsc_replay_equals_closed_loop': bool(np.array_equal(Xb[:, 2], tr.position[0])),
        'bsc_rk4x3_vs_kernel_max_dx3_m': float(np.nanmax(np.abs(Xo[:, 2] - Xb[:, 2]))),
        'bang_tick_s': t_bang / nb, 'bang_tick_rk4x3_s': t_bang_rk4 / nb,
        'bang_attempts_per_tick_mean': float(att_bang.mean()),
        'bang_attempts_per_tick_max': int(att_bang.max()),
        'budget_tick_s': t_cap / nb, 'budget_attempts': int(att_cap.max()),
        'node_worst_tick_p50_s': float(np.percentile(node_ts, 50)),
        'node_worst_tick_p99_s': float(np.percentile(node_ts, 99)),
        'node_worst_tick_max_s': float(node_ts.max()), 'node_worst_tick_cpu_s': node_cpu,
        'attempts_at_rest': int(att_pid[0]),
    }


def kernel_figures(kn: dict, reps: int) -> list[dict]:
    """Figure rows of ``bench_kernel``."""
    fig = []

    def add(name, value, unit, baseline_name, baseline, target=None, better='lower'):
        fig.append(figure(name, value, unit, baseline_name, baseline, repeats=reps, target=target,
                          better=better))
    add('20 s PID episode, jitted kernel (Dormand-Prince, error control)', kn['pid_episode_s'], 's',
        'same episode, 3 RK4 sub-steps per tick (the previous scheme)', kn['pid_episode_rk4x3_s'])
    add('20 s PID episode, jitted kernel vs solve_ivp DOP853 rtol 1e-10', kn['pid_episode_s'], 's',
        'solve_ivp DOP853 rtol 1e-10 (the accuracy reference)', kn['pid_episode_solve_ivp_s'])
    add('20 s PID episode, batch of 64 (per episode, prange over episodes; wall)',
        kn['pid_batch64_per_episode_s'], 's', 'single jitted episode, wall', kn['pid_episode_wall_s'])
    add('20 s PID episode, Python loop calling jitted plant_tick (node path)', kn['pid_node_path_s'], 's',
        'single jitted episode', kn['pid_episode_s'])
    add('20 s paper backstepping at Table 2 optimum, 0.2 m step (bang-bang 10 mA), closed loop (wall)',
        kn['bsc_closed_loop_episode_s'], 's', 'target', 0.02, 'value <= 0.02')
    add('20 s paper backstepping-optimum commands, plant only, jitted kernel', kn['bsc_plant_only_s'], 's',
        'same commands, 3 RK4 sub-steps per tick', kn['bsc_plant_only_rk4x3_s'])
    add('bang-bang at the rated current every tick, kernel per tick', kn['bang_tick_s'] * 1e6, 'us',
        '3 RK4 sub-steps per tick', kn['bang_tick_rk4x3_s'] * 1e6)
    add(f'tick spending its whole budget ({kn["budget_attempts"]} attempts), kernel',
        kn['budget_tick_s'] * 1e6, 'us', 'target', 50.0, 'value <= 50')
    add('tick spending its whole budget, node path (Python call of plant_tick), CPU time',
        kn['node_worst_tick_cpu_s'] * 1e6, 'us', 'target', 50.0, 'value <= 50')
    add('tick spending its whole budget, node path, wall p99 (includes preemption)',
        kn['node_worst_tick_p99_s'] * 1e6, 'us', 'node path CPU time', kn['node_worst_tick_cpu_s'] * 1e6)
    add('tick spending its whole budget, node path, max', kn['node_worst_tick_max_s'] * 1e6, 'us',
        'node path p50', kn['node_worst_tick_p50_s'] * 1e6)
    return fig


#: candidate changes against the bang-bang cost (docs/plant.md, "Where the bang-bang cost goes")
RELIEF_CANDIDATES = ({}, {'relief_flow': 0.0175}, {'relief_crack': 0.8},
                     {'relief_crack': 0.8, 'relief_flow': 0.0175}, {'relief_crack': 0.9},
                     {'relief_flow': 0.0})
TOLERANCE_CANDIDATES = (1e-8, 2e-8, 3e-8, 5e-8, 1e-7)


def _adversarial_commands(rated: float, n: int = 3000) -> list[np.ndarray]:
    """Bang-bang, hold-then-close/reverse, a 2.33 Hz square wave and 20 random telegraphs at the rating."""
    rng = np.random.default_rng(1)
    out = [rated * (-1.0) ** np.arange(n), np.r_[np.full(100, rated), np.zeros(n - 100)],
           np.r_[np.full(100, rated), np.full(n - 100, -rated)],
           rated * np.sign(np.sin(2 * np.pi * 2.33 * np.arange(n) * 1e-3) + 1e-9)]
    for _ in range(20):
        hold = int(rng.integers(1, 300))
        out.append(rated * np.repeat(rng.choice([-1.0, 0.0, 1.0], n // hold + 1), hold)[:n])
    return out


def _paper_episode(changes: dict, key: str) -> dict:
    """The paper's law at Table 2's optimum, 20 s on experiment ``key`` with plant ``changes``: objective,
    step attempts, peak |x1|, and the error of the first 2 s against the kernel at tolerance 1e-13."""
    from ehss_controller import laws
    from ehss_controller.closed_loop import simulate
    from ehss_controller.experiments import EXPERIMENTS
    from ehss_controller.experiments import plant as experiment_plant
    from ehss_controller.objective import objective
    from ehss_plant import model as m
    law, gains = paper_optimum()
    plant = experiment_plant(key, **changes)
    tr = simulate(law, laws.gain_vector(law, gains), plant, EXPERIMENTS[key].reference_text, duration=20.0)
    U, x0 = tr.u[0, :-1].copy(), plant.initial_state()
    X, att, _, _ = m.run_ticks_stats(x0, U, 0.0, plant.pack(), np.zeros(U.size))
    tight = plant.replace(tolerance=1e-13, max_substeps=100_000).pack()
    Xr = m.run_ticks(x0, U[:2000], 0.0, tight, np.zeros(2000))
    return {'objective': float(np.asarray(objective(tr.t, tr.e1, tr.u)).ravel()[0]),
            'attempts_per_tick': float(att.mean()),
            'max_abs_x1_over_Pd': float(np.abs(X[:, 0]).max() / plant.Pd),
            'dx1_over_Pd_2s': float(np.abs(X[:2001, 0] - Xr[:, 0]).max() / plant.Pd),
            'dx3_m_2s': float(np.abs(X[:2001, 2] - Xr[:, 2]).max())}


def relief_candidates() -> list[dict]:
    """Relief-valve sizings: the paper's optimum on the 0.2 m step and the sine, and the largest |x1| and step
    count over the adversarial command set (each sizing changes the model: commands are re-simulated)."""
    from ehss_plant import model as m
    rows = []
    for changes in RELIEF_CANDIDATES:
        base = m.PlantParams(**changes)
        pk = base.pack()
        peak, att_max = 0.0, 0
        for U in _adversarial_commands(base.rated_current):
            X, att, _, _ = m.run_ticks_stats(np.zeros(4), U, 0.0, pk, np.zeros(U.size))
            peak, att_max = max(peak, float(np.abs(X[:, 0]).max() / base.Pd)), max(att_max, int(att.max()))
        rows.append({'plant': changes, 'step_0.2': _paper_episode(changes, 'step_0.2'),
                     'sine': _paper_episode(changes, 'sine'), 'adversarial_max_abs_x1_over_Pd': peak,
                     'adversarial_max_attempts': att_max})
    return rows


def tolerance_candidates(U_by_key: dict) -> list[dict]:
    """Kernel tolerances on the paper's optimum commands (2 s each, the four experiments) and bang-bang at the
    rating: attempts per tick and the worst error against the kernel at tolerance 1e-13 (same model)."""
    from ehss_controller.experiments import plant as experiment_plant
    from ehss_plant import model as m
    cases = {k: (experiment_plant(k), U[:2000]) for k, U in U_by_key.items()}
    base = m.PlantParams()
    cases['bang-bang at the rating'] = (base, base.rated_current * (-1.0) ** np.arange(2000))
    refs = {k: m.run_ticks(pl.initial_state(), U, 0.0,
                           pl.replace(tolerance=1e-13, max_substeps=100_000).pack(), np.zeros(U.size))
            for k, (pl, U) in cases.items()}
    rows = []
    for tol in TOLERANCE_CANDIDATES:
        row = {'tolerance': tol, 'worst_dx1_over_Pd': 0.0, 'worst_dx3_m': 0.0, 'attempts_per_tick': {}}
        for k, (pl, U) in cases.items():
            X, att, _, _ = m.run_ticks_stats(pl.initial_state(), U, 0.0, pl.replace(tolerance=tol).pack(),
                                             np.zeros(U.size))
            row['worst_dx1_over_Pd'] = max(row['worst_dx1_over_Pd'],
                                           float(np.abs(X[:, 0] - refs[k][:, 0]).max() / pl.Pd))
            row['worst_dx3_m'] = max(row['worst_dx3_m'], float(np.abs(X[:, 2] - refs[k][:, 2]).max()))
            row['attempts_per_tick'][k] = float(att.mean())
        rows.append(row)
    return rows


def _paper_commands(keys=('step_0.2', 'step_0.3', 'sine', 'multisine'), duration: float = 2.0) -> dict:
    from ehss_controller import laws
    from ehss_controller.closed_loop import simulate
    from ehss_controller.experiments import EXPERIMENTS
    from ehss_controller.experiments import plant as experiment_plant
    law, gains = paper_optimum()
    g = laws.gain_vector(law, gains)
    return {k: simulate(law, g, experiment_plant(k), EXPERIMENTS[k].reference_text,
                        duration=duration).u[0, :-1] for k in keys}


def kernel_only(args: argparse.Namespace) -> int:
    """Run ``bench_kernel`` and replace the kernel figures of an existing result file (the ROS figures and
    their date stay; the kernel's own date and machine are recorded beside them)."""
    reps = args.repeats or (1 if args.quick else 3)
    load_start = os.getloadavg()
    kn = bench_kernel(reps, args.quick)
    if not args.quick:
        print('cost candidates (relief sizings, tolerances) ...', flush=True)
        kn['candidates'] = {'relief': relief_candidates(),
                            'tolerance': tolerance_candidates(_paper_commands())}
    fig = kernel_figures(kn, reps)
    print(figure_table(fig))
    out = Path(args.out)
    data = json.loads(out.read_text()) if out.is_file() else {'name': 'plant', 'figures': []}
    names = {f['figure'] for f in fig}
    old = [f for f in data.get('figures', [])
           if f['figure'] not in names and not f['figure'].startswith('20 s ')]
    data['figures'] = old + fig
    data.pop('episodes', None)
    data.update({'kernel': kn, 'kernel_repeats': reps,
                 'kernel_date': time.strftime('%Y-%m-%dT%H:%M:%SZ', time.gmtime()),
                 'kernel_machine': runtime.machine(load_start)})
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(data, indent=1, default=float) + '\n')
    print(f'wrote {out}')
    return 0


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument('--quick', action='store_true', help='1 repeat, shorter runs')
    ap.add_argument('--repeats', type=int, default=None)
    ap.add_argument('--out', default=str(ROOT / 'bench' / 'results' / 'plant.json'))
    ap.add_argument('--kernel-only', action='store_true',
                    help='only the model-kernel figures (no ROS processes): replaces them in --out, '
                         'keeps the rest')
    args = ap.parse_args(argv)
    if args.kernel_only:
        return kernel_only(args)
    runtime.apply_containment()
    domain = runtime.use_run_domain()  # held until this process exits
    print(f'ROS_DOMAIN_ID {domain.domain_id} ({domain.source})', flush=True)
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
    print('kernel', flush=True)
    kn = bench_kernel(reps, args.quick)

    keys = ('p50_us', 'p99_us', 'max_us', 'cpu_percent', 'rate_hz')
    m = {k: {f: median_of(v, f) for f in keys} for k, v in raw.items()}
    fig = []

    def add(name, value, unit, baseline_name, baseline, target=None, better='lower'):
        fig.append(figure(name, value, unit, baseline_name, baseline, repeats=reps, target=target,
                          better=better))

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
    fig += kernel_figures(kn, reps)

    elapsed = time.monotonic() - t0
    print()
    print(figure_table(fig))
    print(f'\nbench time {elapsed:.0f} s')
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps({
        'name': 'plant', 'date': time.strftime('%Y-%m-%dT%H:%M:%SZ', time.gmtime()),
        'machine': runtime.machine(load_start),
        'repeats': reps, 'durations_s': {'realtime': rt_d, 'lockstep': ls_d}, 'figures': fig,
        'medians': m, 'kernel': kn, 'raw': raw, 'elapsed_s': elapsed,
    }, indent=1, default=float) + '\n')
    print(f'wrote {out}')
    return 0


if __name__ == '__main__':
    sys.exit(main())

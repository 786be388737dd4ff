#!/usr/bin/env python3
"""Benchmark: what a live viewer costs the realtime loop.

A realtime plant (1 kHz) and a controller node run as separate processes, as in the demo, in three
configurations, interleaved in every repeat:

- ``none``: no bridge (the baseline, measured in the same run);
- ``bridge``: ``tools/ehss live`` running, nobody connected;
- ``viewer``: the bridge plus ``live_client``, a Foxglove protocol client that subscribes to every
  channel (all lab topics at the default 50 Hz per channel, /diagnostics, live/loop).

Per run, over a window after a warm-up, from the plant's own cumulative ``/diagnostics`` counters:
the on-time fraction ``(ticks - missing) / ticks``, late and missing commands; and the CPU of every
process (psutil). The figure is the on-time fraction with a viewer, next to the baseline's.

    benchmarks/bench_live.py            # 3 repeats x 3 configurations, 12 s windows
    benchmarks/bench_live.py --quick    # 1 repeat, 5 s windows
Writes benchmarks/results/live.json.
"""

from __future__ import annotations

import argparse
import fcntl
import json
import os
import platform
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import psutil

from ehss_live.launch import start_bridge, start_viewer

ROOT = Path(__file__).resolve().parents[1]
INSTALL = ROOT / 'ros2_ws' / 'install'
CONFIGS = ('none', 'bridge', 'viewer')


def _reserve_domain() -> tuple[int, object]:
    """A ROS domain id no other test run or benchmark holds (same lock files as the test set-up)."""
    lock_dir = Path(tempfile.gettempdir()) / 'ehss-ros-domains'
    lock_dir.mkdir(exist_ok=True)
    for i in range(232, 119, -1):
        fh = open(lock_dir / f'{i}.lock', 'w')  # noqa: SIM115 - held for the run
        try:
            fcntl.flock(fh, fcntl.LOCK_EX | fcntl.LOCK_NB)
            return i, fh
        except BlockingIOError:
            fh.close()
    raise RuntimeError('no free ROS_DOMAIN_ID')


def _start(argv: list[str], log: Path, env: dict) -> subprocess.Popen:
    return subprocess.Popen(argv, env=env, stdout=open(log, 'wb'), stderr=subprocess.STDOUT,  # noqa: SIM115
                            stdin=subprocess.DEVNULL, start_new_session=True)


def _stop(procs: list[subprocess.Popen]) -> None:
    for p in procs:
        if p.poll() is None:
            p.send_signal(signal.SIGINT)
    for p in procs:
        try:
            p.wait(timeout=10)
        except subprocess.TimeoutExpired:
            p.kill()
            p.wait()


class Diagnostics:
    """The plant's cumulative loop counters from /diagnostics (a 1 Hz subscription in this process)."""

    def __init__(self) -> None:
        import rclpy
        from diagnostic_msgs.msg import DiagnosticArray
        from rclpy.executors import SingleThreadedExecutor

        self.node = rclpy.create_node('bench_live_diag')
        self.executor = SingleThreadedExecutor()
        self.executor.add_node(self.node)
        self.last: dict[str, float] | None = None
        self._type = DiagnosticArray
        self.sub = None

    def fresh(self) -> None:
        """A new subscription: reports still queued from the previous run's plant are dropped."""
        if self.sub is not None:
            self.node.destroy_subscription(self.sub)
        self.sub = self.node.create_subscription(self._type, '/diagnostics', self._on, 10)

    def _on(self, arr) -> None:
        for st in arr.status:
            if st.hardware_id == '/ehss/ehss_plant':
                vals = {kv.key: kv.value for kv in st.values}
                try:
                    self.last = {k: float(vals[k]) for k in ('ticks', 'late_commands', 'missing_commands',
                                                             'commands')}
                except (KeyError, ValueError):
                    pass

    def wait_next(self, timeout: float) -> dict[str, float] | None:
        self.last = None
        end = time.monotonic() + timeout
        while self.last is None and time.monotonic() < end:
            self.executor.spin_once(timeout_sec=0.1)
        return self.last


def one(config: str, window: float, warmup: float, env: dict, logs: Path, diag: Diagnostics) -> dict:
    """One run of plant + controller (+ bridge, + viewer); counters over ``window`` seconds."""
    procs: dict[str, subprocess.Popen] = {}
    diag.fresh()
    tag = f'{config}-{time.monotonic_ns()}'
    procs['controller'] = _start([str(INSTALL / 'ehss_controller/lib/ehss_controller/controller'),
                                  '--ros-args', '-p', 'controller:=pid'], logs / f'{tag}-controller.log', env)
    procs['plant'] = _start([str(INSTALL / 'ehss_plant/lib/ehss_plant/plant'), '--ros-args',
                             '-p', 'mode:=realtime', '-p', 'diagnostics_period:=0.5'],
                            logs / f'{tag}-plant.log', env)
    try:
        if config != 'none':
            bridge = start_bridge(INSTALL, logs / f'{tag}-bridge.log', env, port=0, http_port=-1)
            procs['bridge'] = bridge.proc
        if config == 'viewer':
            procs['viewer'] = start_viewer(INSTALL, bridge.urls['ws'], warmup + window + 30,
                                           logs / f'{tag}-viewer.log', env)
        _wait_loop_closed(diag, logs)
        time.sleep(warmup)
        a = diag.wait_next(5.0)
        cpu0 = {k: _cpu(p.pid) for k, p in procs.items()}
        t0 = time.monotonic()
        time.sleep(window)
        b = diag.wait_next(5.0)
        dt = time.monotonic() - t0
        cpu = {k: 100.0 * (_cpu(p.pid) - cpu0[k]) / dt for k, p in procs.items()}
    finally:
        _stop([procs[k] for k in ('viewer', 'bridge', 'plant', 'controller') if k in procs])
    ticks = b['ticks'] - a['ticks']
    missing = b['missing_commands'] - a['missing_commands']
    return {'config': config, 'ticks': ticks, 'late': b['late_commands'] - a['late_commands'],
            'missing': missing, 'on_time_fraction': (ticks - missing) / ticks if ticks else float('nan'),
            'cpu_percent': cpu, 'load_average': os.getloadavg()[0]}


def _wait_loop_closed(diag: Diagnostics, logs: Path, timeout: float = 120.0) -> None:
    """Wait until the controller answers (the plant's command count grows between two reports)."""
    end = time.monotonic() + timeout
    prev = None
    while time.monotonic() < end:
        cur = diag.wait_next(5.0)
        if cur is not None and prev is not None and cur['commands'] - prev['commands'] > 100:
            return
        prev = cur or prev
    raise RuntimeError(f'the loop did not close within {timeout} s; see {logs}')


def _cpu(pid: int) -> float:
    """CPU seconds of a process and its children."""
    try:
        p = psutil.Process(pid)
        procs = [p, *p.children(recursive=True)]
        return sum(sum(q.cpu_times()[:2]) for q in procs)
    except psutil.Error:
        return 0.0


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split('\n')[0])
    ap.add_argument('--quick', action='store_true')
    args = ap.parse_args()
    repeats, window, warmup = (1, 5.0, 2.0) if args.quick else (3, 12.0, 3.0)
    domain, _lock = _reserve_domain()
    env = dict(os.environ, ROS_AUTOMATIC_DISCOVERY_RANGE='LOCALHOST', ROS_LOCALHOST_ONLY='1',
               ROS_DOMAIN_ID=str(domain), PYTHONUNBUFFERED='1')
    os.environ.update(env)
    logs = Path(tempfile.mkdtemp(prefix='ehss-bench-live-'))
    env['ROS_LOG_DIR'] = str(logs / 'ros')
    import rclpy

    rclpy.init()
    diag = Diagnostics()
    runs: dict[str, list[dict]] = {c: [] for c in CONFIGS}
    load0 = os.getloadavg()
    try:
        for r in range(repeats):
            for config in CONFIGS[r % 3:] + CONFIGS[:r % 3]:   # rotate the order between repeats
                res = one(config, window, warmup, env, logs, diag)
                runs[config].append(res)
                print(f'  repeat {r + 1} {config:>6}: on time {100 * res["on_time_fraction"]:6.2f} %  '
                      f'late {res["late"]:5.0f}  missing {res["missing"]:5.0f}  '
                      f'load {res["load_average"]:.1f}',
                      flush=True)
    finally:
        diag.node.destroy_node()
        rclpy.try_shutdown()
    med = {c: {'on_time_fraction': float(np.median([x['on_time_fraction'] for x in v])),
               'late': float(np.median([x['late'] for x in v])),
               'missing': float(np.median([x['missing'] for x in v])),
               'cpu_percent': {k: float(np.median([x['cpu_percent'].get(k, 0.0) for x in v]))
                               for k in v[0]['cpu_percent']}} for c, v in runs.items()}
    base = med['none']['on_time_fraction']
    figures = {c: {'value': med[c]['on_time_fraction'], 'baseline': base,
                   'ratio': med[c]['on_time_fraction'] / base if base else float('nan')} for c in CONFIGS[1:]}
    print(f'\n{"config":>8} | {"on time %":>9} {"ratio":>6} | {"late":>6} {"missing":>7} | CPU % (median)')
    for c in CONFIGS:
        cpu = ', '.join(f'{k} {v:.0f}' for k, v in med[c]['cpu_percent'].items())
        ratio = figures[c]['ratio'] if c in figures else 1.0
        print(f'{c:>8} | {100 * med[c]["on_time_fraction"]:9.2f} {ratio:6.3f} | {med[c]["late"]:6.0f} '
              f'{med[c]["missing"]:7.0f} | {cpu}')
    out = ROOT / 'benchmarks' / 'results' / 'live.json'
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps({
        'name': 'live', 'figure': 'realtime on-time fraction with the live bridge (idle / with a viewer '
                                  'taking every channel) vs without it, same run',
        'repeats': repeats, 'window_s': window, 'warmup_s': warmup, 'figures': figures, 'median': med,
        'runs': runs, 'machine': {'platform': platform.platform(), 'cpus': os.cpu_count(),
                                  'python': platform.python_version(), 'load_average_at_start': load0,
                                  'load_average_at_end': os.getloadavg()}}, indent=1) + '\n')
    print(f'wrote {out}')
    return 0


if __name__ == '__main__':
    sys.exit(main())

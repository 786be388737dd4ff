"""Helpers for launch-free ROS 2 tests: environment, executors, managed subprocesses.

No mocks: these start real rclpy nodes over real DDS (Fast DDS, localhost discovery only).
"""

from __future__ import annotations

import os
import signal
import subprocess
import threading
import time
from collections.abc import Callable, Iterable
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
INSTALL = ROOT / 'ros2_ws' / 'install'

#: environment every ROS process of the test run gets (DDS discovery stays on this machine)
CONTAINMENT_ENV = {
    'ROS_AUTOMATIC_DISCOVERY_RANGE': 'LOCALHOST',
    'ROS_LOCALHOST_ONLY': '1',
    'RMW_IMPLEMENTATION': 'rmw_fastrtps_cpp',
}


def ros_env(extra: dict[str, str] | None = None) -> dict[str, str]:
    """Environment for a ROS subprocess: the current one plus containment settings and `extra`."""
    env = dict(os.environ)
    env.update(CONTAINMENT_ENV)
    env.setdefault('PYTHONUNBUFFERED', '1')
    if extra:
        env.update(extra)
    return env


def executable_path(pkg: str, exe: str) -> Path:
    """Path of an installed executable in the ament layout that `ros2 run pkg exe` uses."""
    return INSTALL / pkg / 'lib' / pkg / exe


def spin_until(executor, predicate: Callable[[], bool], timeout: float, step: float = 0.01) -> bool:
    """Spin `executor` until `predicate()` is true or `timeout` seconds pass; return the predicate."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if predicate():
            return True
        executor.spin_once(timeout_sec=step)
    return bool(predicate())


def wait_for_match(executor, endpoint, timeout: float = 10.0, count: int = 1) -> bool:
    """Spin until a publisher has `count` subscriptions (or a subscription `count` publishers)."""
    if hasattr(endpoint, 'get_subscription_count'):
        return spin_until(executor, lambda: endpoint.get_subscription_count() >= count, timeout)
    return spin_until(executor, lambda: endpoint.get_publisher_count() >= count, timeout)


def call_service(executor, client, request, timeout: float = 10.0):
    """Call a service and spin until the answer arrives; raise TimeoutError otherwise."""
    if not client.wait_for_service(timeout_sec=timeout):
        raise TimeoutError(f'service {client.srv_name} not available after {timeout} s')
    future = client.call_async(request)
    if not spin_until(executor, future.done, timeout):
        raise TimeoutError(f'service {client.srv_name} did not answer within {timeout} s')
    return future.result()


class ManagedProcess:
    """A subprocess with a bounded lifetime and a clean, escalating shutdown.

    `stop()` sends SIGINT, then SIGTERM, then SIGKILL, waiting `grace` seconds between them. A
    watchdog kills the process when `lifetime` seconds pass, so a hung node never outlives its test.
    """

    def __init__(self, argv: list[str], env: dict[str, str], log_path: Path, lifetime: float,
                 cwd: Path | None = None):
        self.argv = argv
        self.log_path = log_path
        log_path.parent.mkdir(parents=True, exist_ok=True)
        self._log = open(log_path, 'wb')  # noqa: SIM115 - closed in stop()
        self.proc = subprocess.Popen(argv, env=env, stdout=self._log, stderr=subprocess.STDOUT,
                                     stdin=subprocess.DEVNULL, cwd=cwd, start_new_session=True)
        self.pid = self.proc.pid
        self.killed_by_watchdog = False
        self._timer = threading.Timer(lifetime, self._expire)
        self._timer.daemon = True
        self._timer.start()

    def _expire(self) -> None:
        if self.proc.poll() is None:
            self.killed_by_watchdog = True
            self.proc.kill()

    def poll(self) -> int | None:
        return self.proc.poll()

    def send_signal(self, sig: int) -> None:
        if self.proc.poll() is None:
            self.proc.send_signal(sig)

    def kill(self) -> None:
        self.send_signal(signal.SIGKILL)

    def wait(self, timeout: float) -> int | None:
        try:
            return self.proc.wait(timeout=timeout)
        except subprocess.TimeoutExpired:
            return None

    def stop(self, grace: float = 5.0) -> int:
        """Stop the process (SIGINT → SIGTERM → SIGKILL) and return its exit code."""
        for sig in (signal.SIGINT, signal.SIGTERM, signal.SIGKILL):
            if self.proc.poll() is not None:
                break
            self.proc.send_signal(sig)
            try:
                self.proc.wait(timeout=grace)
            except subprocess.TimeoutExpired:
                continue
        self._timer.cancel()
        rc = self.proc.wait()
        self._log.close()
        return rc

    def output(self) -> str:
        """Everything the process printed so far (stdout and stderr)."""
        if not self._log.closed:
            self._log.flush()
        return self.log_path.read_text(errors='replace')

    def __enter__(self) -> ManagedProcess:
        return self

    def __exit__(self, *exc) -> None:
        self.stop()


def start_executable(pkg: str, exe: str, args: Iterable[str] = (), env: dict[str, str] | None = None,
                     lifetime: float = 180.0, log_dir: Path | None = None) -> ManagedProcess:
    """Start `install/<pkg>/lib/<pkg>/<exe>` (the `ros2 run` layout) as a managed subprocess."""
    path = executable_path(pkg, exe)
    if not os.access(path, os.X_OK):
        raise FileNotFoundError(f'{path} is not an installed executable (run tools/setup.sh)')
    log_dir = log_dir or Path(os.environ.get('ROS_LOG_DIR', '/tmp')) / 'procs'
    log_path = log_dir / f'{pkg}-{exe}-{time.monotonic_ns()}.log'
    return ManagedProcess([str(path), *args], ros_env(env), log_path, lifetime)


def start_python(code_or_argv: str | list[str], env: dict[str, str] | None = None,
                 lifetime: float = 120.0, log_dir: Path | None = None) -> ManagedProcess:
    """Start a Python subprocess (code string for `-c`, or an argv after the interpreter)."""
    import sys

    argv = [sys.executable, '-c', code_or_argv] if isinstance(code_or_argv, str) else [
        sys.executable, *code_or_argv]
    log_dir = log_dir or Path(os.environ.get('ROS_LOG_DIR', '/tmp')) / 'procs'
    return ManagedProcess(argv, ros_env(env), log_dir / f'python-{time.monotonic_ns()}.log', lifetime)

"""Helpers for launch-free ROS 2 tests: executors, services, and (from ``ehss_lab.runtime``, the one
runtime of tools and tests) the contained environment and managed subprocesses.

No mocks: these start real rclpy nodes over real DDS (Fast DDS, localhost discovery only).
"""

from __future__ import annotations

import time
from collections.abc import Callable
from pathlib import Path

from ehss_lab.runtime import (  # noqa: F401 - the tests' names for the runtime
    CONTAINMENT_ENV,
    ManagedProcess,
    ros_env,
    start_executable,
    start_python,
)

ROOT = Path(__file__).resolve().parents[1]
INSTALL = ROOT / 'ros2_ws' / 'install'
#: lifetime [s] of the processes a module-scoped fixture starts: longer than any module runs on a slow
#: host (conftest kills what a module leaves behind, so this only bounds a hung run). A fixed few minutes
#: killed the rigs and the tuner of tests/test_tuner_rigs.py in the middle of its later tests when the
#: module ran longer than that (a fresh clone compiling its kernels on a loaded machine).
MODULE_LIFETIME = 1800.0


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
    """Call a service and spin until the answer arrives; raise TimeoutError otherwise (a read-only request
    is sent again: ``ehss_common.services.call``)."""
    from ehss_common.services import call
    if not client.wait_for_service(timeout_sec=timeout):
        raise TimeoutError(f'service {client.srv_name} not available after {timeout} s')
    res = call(client, request, lambda fut, t: spin_until(executor, fut.done, t), timeout)
    if res is None:
        raise TimeoutError(f'service {client.srv_name} did not answer within {timeout} s')
    return res


def param_msg(name: str, value):
    """rcl_interfaces/Parameter message of a Python value, typed by the value (bool, int, float, str)."""
    from rcl_interfaces.msg import Parameter, ParameterType, ParameterValue

    if isinstance(value, bool):
        v = ParameterValue(type=ParameterType.PARAMETER_BOOL, bool_value=value)
    elif isinstance(value, int):
        v = ParameterValue(type=ParameterType.PARAMETER_INTEGER, integer_value=value)
    elif isinstance(value, float):
        v = ParameterValue(type=ParameterType.PARAMETER_DOUBLE, double_value=value)
    else:
        v = ParameterValue(type=ParameterType.PARAMETER_STRING, string_value=value)
    return Parameter(name=name, value=v)

"""pytest set-up for the whole repository.

- Reserves a free ROS_DOMAIN_ID for this test run (a lock file per id, held for the session), so
  concurrent test runs on one machine never see each other's nodes.
- Keeps DDS discovery on localhost and puts ROS logs in a per-run folder.
- `ros_context` fixture: a fresh rclpy Context and SingleThreadedExecutor per test, torn down cleanly.
"""

from __future__ import annotations

import fcntl
import os
import sys
import tempfile
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).resolve().parent))

from rosutil import CONTAINMENT_ENV  # noqa: E402

DOMAIN_RANGE = range(120, 233)  # ROS_DOMAIN_ID must be <= 232 here
_domain_lock = None


def _reserve_domain() -> int:
    """Take the first domain id in DOMAIN_RANGE whose lock file no other process holds."""
    global _domain_lock
    lock_dir = Path(tempfile.gettempdir()) / 'ehss-ros-domains'
    lock_dir.mkdir(exist_ok=True)
    start = os.getpid() % len(DOMAIN_RANGE)
    ids = list(DOMAIN_RANGE)
    for i in ids[start:] + ids[:start]:
        fh = open(lock_dir / f'{i}.lock', 'w')  # noqa: SIM115 - held for the session
        try:
            fcntl.flock(fh, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            fh.close()
            continue
        _domain_lock = fh
        return i
    raise RuntimeError(f'no free ROS_DOMAIN_ID in {DOMAIN_RANGE}')


def pytest_configure(config: pytest.Config) -> None:
    os.environ.update(CONTAINMENT_ENV)
    if 'EHSS_TEST_DOMAIN_RESERVED' not in os.environ:
        os.environ['ROS_DOMAIN_ID'] = str(_reserve_domain())
        os.environ['EHSS_TEST_DOMAIN_RESERVED'] = '1'
    log_dir = Path(tempfile.mkdtemp(prefix=f'ehss-test-{os.environ["ROS_DOMAIN_ID"]}-'))
    os.environ['ROS_LOG_DIR'] = str(log_dir / 'ros')
    os.environ['EHSS_TEST_TMP'] = str(log_dir)


def pytest_report_header(config: pytest.Config) -> list[str]:
    return [f'ROS_DOMAIN_ID={os.environ.get("ROS_DOMAIN_ID")} '
            f'ROS_AUTOMATIC_DISCOVERY_RANGE={os.environ.get("ROS_AUTOMATIC_DISCOVERY_RANGE")} '
            f'logs={os.environ.get("EHSS_TEST_TMP")}']


@pytest.fixture
def ros_context():
    """A fresh rclpy Context + SingleThreadedExecutor; nodes added to it are destroyed at teardown."""
    import rclpy
    from rclpy.executors import SingleThreadedExecutor

    context = rclpy.Context()
    rclpy.init(context=context)
    executor = SingleThreadedExecutor(context=context)
    try:
        yield context, executor
    finally:
        for node in list(executor.get_nodes()):
            executor.remove_node(node)
            node.destroy_node()
        executor.shutdown()
        rclpy.try_shutdown(context=context)


@pytest.fixture
def tmp_bag_dir(tmp_path: Path) -> Path:
    """A folder for bags written by a test."""
    d = tmp_path / 'bags'
    d.mkdir()
    return d

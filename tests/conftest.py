"""pytest set-up for the whole repository.

- Reserves a free ROS_DOMAIN_ID for this test run (``ehss_lab.runtime``: a lock file per id, held for
  the session), so concurrent test runs, demos and benchmarks on one machine never see each other's
  nodes. A nested run (a test that runs pytest or a tool) inherits the id through ``EHSS_DOMAIN_LEASE``.
- Keeps DDS discovery on localhost and puts ROS logs in a per-run folder.
- `ros_context` fixture: a fresh rclpy Context and SingleThreadedExecutor per test, torn down cleanly.
- No process outlives its test module: after each module, a process that still carries this run's
  ``EHSS_TEST_TMP`` in its environment (a node or tool the module started) is killed and the module
  errors (an orphaned replay node once kept publishing into the later tests' domain); then, and at the
  start of the run, the Fast DDS shared-memory files no process uses any more (SIGKILLed nodes') are
  removed, at moments when this run has no participant alive (``ehss_common.dds_shm``).
- SIGINT is handled even when the suite was started as a script's background job (which starts with
  SIGINT ignored, and every child would inherit that): the tests send SIGINT to the tools they start,
  as a terminal's Ctrl-C does.
"""

from __future__ import annotations

import os
import signal
import sys
import tempfile
import time
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).resolve().parent))

from ehss_common.dds_shm import remove_unused  # noqa: E402
from ehss_lab import runtime  # noqa: E402

_domain: runtime.DomainChoice | None = None  # holds the lease for the session


def pytest_configure(config: pytest.Config) -> None:
    global _domain
    if signal.getsignal(signal.SIGINT) is signal.SIG_IGN:
        signal.signal(signal.SIGINT, signal.default_int_handler)
    remove_unused()   # what earlier runs' SIGKILLed nodes left (no participant of this run exists yet)
    runtime.apply_containment()
    # a test run always takes its own id (an id exported in the shell is someone's rig, not ours)
    _domain = runtime.use_run_domain(honour_explicit=False)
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


def _processes_of_this_run() -> dict[int, str]:
    """pid -> command line of every live process started under this test run (its environment carries
    this run's ``EHSS_TEST_TMP``), this process excepted, and so are its own multiprocessing helpers
    (the resource tracker / forkserver live as long as the pytest process, by design)."""
    marker = f'EHSS_TEST_TMP={os.environ.get("EHSS_TEST_TMP", "")}'.encode()
    out = {}
    for d in os.listdir('/proc'):
        if not d.isdigit() or int(d) == os.getpid():
            continue
        try:
            with open(f'/proc/{d}/environ', 'rb') as f:
                if marker not in f.read().split(b'\0'):
                    continue
            with open(f'/proc/{d}/cmdline', 'rb') as f:
                cmd = f.read().replace(b'\0', b' ').decode(errors='replace').strip()
            if _own_multiprocessing_helper(int(d), cmd):
                continue
            out[int(d)] = cmd[:200]
        except OSError:
            continue
    return out


def _own_multiprocessing_helper(pid: int, cmd: str) -> bool:
    """A multiprocessing resource tracker or forkserver whose parent is this pytest process."""
    if 'from multiprocessing.' not in cmd:
        return False
    try:
        with open(f'/proc/{pid}/stat') as f:
            ppid = int(f.read().rsplit(')', 1)[1].split()[1])
    except (OSError, ValueError, IndexError):
        return False
    return ppid == os.getpid()


@pytest.fixture(scope='module', autouse=True)
def no_process_outlives_its_module(request):
    """After the module (its own fixtures already torn down): nothing it started may still run; then the
    Fast DDS shared-memory files its SIGKILLed nodes left are removed (``ehss_common.dds_shm``: a later
    participant that reopens one can crash in Fast DDS), while none of this run's nodes is starting."""
    yield
    deadline = time.monotonic() + 10.0   # a process told to stop may take a moment
    left = _processes_of_this_run()
    while left and time.monotonic() < deadline:
        time.sleep(0.2)
        left = _processes_of_this_run()
    if not left:
        remove_unused()
        return
    for pid in left:
        try:
            os.kill(pid, signal.SIGKILL)
        except ProcessLookupError:
            pass
    pytest.fail(f'{request.module.__name__}: {len(left)} process(es) outlived the module and were killed: '
                + '; '.join(f'{pid}: {cmd}' for pid, cmd in left.items()), pytrace=False)

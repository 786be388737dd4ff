"""What a SIGKILLed node leaves in /dev/shm, and its removal: a real plant node is SIGKILLed and its Fast
DDS shared-memory files stay behind (no process uses them); ``ehss_common.dds_shm.remove_unused`` (what
the suite runs after every module, with no participant of the run alive) removes them, each segment with
its lock files, and the plant started next answers over DDS."""
from __future__ import annotations

import os
import signal
import time
from pathlib import Path

import pytest

from rosutil import call_service, start_executable

SHM = '/dev/shm/'


def _shm_files(pid: int) -> set[str]:
    """The Fast DDS files in /dev/shm that process ``pid`` has open or mapped."""
    out = set()
    fd_dir = Path(f'/proc/{pid}/fd')
    try:
        fds = os.listdir(fd_dir)
        maps = Path(f'/proc/{pid}/maps').read_text()
    except OSError:   # gone meanwhile
        return out
    for fd in fds:
        try:
            t = os.readlink(fd_dir / fd)
        except OSError:
            continue
        if t.startswith(SHM + 'fastdds_'):
            out.add(t)
    for line in maps.splitlines():
        i = line.find(SHM + 'fastdds_')
        if i >= 0:
            out.add(line[i:].removesuffix(' (deleted)'))
    return out


def _wait_files(pid: int, timeout: float = 30.0) -> set[str]:
    t_end = time.monotonic() + timeout
    while time.monotonic() < t_end:
        files = _shm_files(pid)
        if any('_port' in f for f in files) and any('_el' in f for f in files):
            return files
        time.sleep(0.2)
    raise AssertionError(f'process {pid} opened no Fast DDS shared-memory port in {timeout} s')


@pytest.mark.ros
def test_a_killed_nodes_shared_memory_is_removed_and_the_next_node_answers() -> None:
    from ehss_common import dds_shm
    a = start_executable('ehss_plant', 'plant', ['--ros-args', '-p', 'mode:=lockstep', '-r', '__ns:=/shm'],
                         lifetime=120)
    try:
        left = _wait_files(a.proc.pid)
        a.send_signal(signal.SIGKILL)
        assert a.wait(20) == -signal.SIGKILL
    finally:
        a.stop()
    assert left and all(os.path.exists(f) for f in left), 'SIGKILL left nothing behind: premise gone'
    unused = {str(p) for p in dds_shm.unused_files()[0]}
    assert left <= unused, f'a dead node\'s files taken for used: {sorted(left - unused)}'
    cleaned = dds_shm.remove_unused()
    assert cleaned.files >= len(left)
    assert not [f for f in left if os.path.exists(f)]

    import rclpy
    from rclpy.executors import SingleThreadedExecutor

    from ehss_msgs.srv import GetPlantState
    context = rclpy.Context()
    rclpy.init(context=context)
    executor = SingleThreadedExecutor(context=context)
    b = start_executable('ehss_plant', 'plant', ['--ros-args', '-p', 'mode:=lockstep', '-r', '__ns:=/shm'],
                         lifetime=120)
    try:
        me = rclpy.create_node('dds_shm_probe', namespace='shm', context=context)
        executor.add_node(me)
        cli = me.create_client(GetPlantState, 'ehss_plant/get_state')
        assert call_service(executor, cli, GetPlantState.Request(), timeout=30.0) is not None
        theirs = _wait_files(b.proc.pid)
        assert theirs and not theirs & {str(p) for p in dds_shm.unused_files()[0]}   # a live node's: used
    finally:
        assert b.stop() == 0, b.output()[-1500:]
        executor.shutdown()
        me.destroy_node()
        rclpy.try_shutdown(context=context)

"""What a SIGKILLed node leaves in /dev/shm, and who removes it: a real plant node is SIGKILLed and its
Fast DDS shared-memory files stay behind (no process uses them); the next lab node removes them as it
starts (``ehss_common.dds_shm``, called before ``rclpy.init``), while every live participant's files
(that node's own, this test process's) stay, and it answers over DDS."""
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
    for fd in os.listdir(fd_dir):
        try:
            t = os.readlink(fd_dir / fd)
        except OSError:
            continue
        if t.startswith(SHM + 'fastdds_'):
            out.add(t)
    for line in Path(f'/proc/{pid}/maps').read_text().splitlines():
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
def test_a_killed_nodes_shared_memory_is_removed_by_the_next_node(ros_context) -> None:
    from ehss_msgs.srv import GetPlantState
    context, executor = ros_context
    import rclpy
    me = rclpy.create_node('dds_shm_probe', namespace='ehss', context=context)
    executor.add_node(me)
    executor.spin_once(timeout_sec=0.5)
    mine = _wait_files(os.getpid())

    a = start_executable('ehss_plant', 'plant', ['--ros-args', '-p', 'mode:=lockstep'], lifetime=120)
    try:
        left = _wait_files(a.proc.pid) - mine
        a.send_signal(signal.SIGKILL)
        assert a.wait(20) == -signal.SIGKILL
    finally:
        a.stop()
    assert left and all(os.path.exists(f) for f in left), 'SIGKILL left nothing behind: premise gone'

    b = start_executable('ehss_plant', 'plant', ['--ros-args', '-p', 'mode:=lockstep'], lifetime=120)
    try:
        cli = me.create_client(GetPlantState, 'ehss_plant/get_state')
        res = call_service(executor, cli, GetPlantState.Request(), timeout=30.0)
        assert res is not None
        theirs = _wait_files(b.proc.pid)
        gone = [f for f in left if os.path.exists(f) and f not in theirs]
        assert not gone, f'the killed node\'s files are still there: {gone}'
        assert all(os.path.exists(f) for f in theirs | _shm_files(os.getpid()))
        # still talking after the clean-up
        assert call_service(executor, cli, GetPlantState.Request(), timeout=10.0) is not None
    finally:
        assert b.stop() == 0, b.output()[-1500:]

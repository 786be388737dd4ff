"""A real Dask cluster for tests: ``dask scheduler`` and ``dask worker`` processes on 127.0.0.1 (the pinned
``distributed`` CLIs), the scheduler's port picked by itself and read from ``--scheduler-file``; every
process is ended by its PID (``ManagedProcess.stop``)."""

from __future__ import annotations

import json
import shutil
import sys
import time
from pathlib import Path

from rosutil import ManagedProcess, ros_env


def dask_exe() -> str:
    exe = Path(sys.executable).parent / 'dask'
    return str(exe) if exe.exists() else shutil.which('dask')


class Cluster:
    """A scheduler and its workers, each a separate process."""

    def __init__(self, folder: Path) -> None:
        self.folder = folder
        self.env = ros_env({'PYTHONUNBUFFERED': '1'})
        sfile = folder / 'scheduler.json'
        self.scheduler = ManagedProcess([dask_exe(), 'scheduler', '--host', '127.0.0.1', '--port', '0',
                                         '--no-dashboard', '--scheduler-file', str(sfile),
                                         '--idle-timeout', '600'], self.env, folder / 'scheduler.log', 300)
        end = time.monotonic() + 60
        while not sfile.exists() and time.monotonic() < end:
            time.sleep(0.1)
        self.address = json.loads(sfile.read_text())['address']
        self.workers: list[ManagedProcess] = []

    def add_worker(self, lifetime: float = 300) -> ManagedProcess:
        i = len(self.workers)
        argv = [dask_exe(), 'worker', self.address, '--nthreads', '1', '--no-nanny', '--no-dashboard',
                '--host', '127.0.0.1', '--name', f'w{i}', '--death-timeout', '60']
        w = ManagedProcess(argv, self.env, self.folder / f'worker{i}.log', lifetime)
        self.workers.append(w)
        return w

    def wait_for_workers(self, n: int, timeout: float = 120) -> None:
        from distributed import Client
        with Client(self.address, timeout=30, set_as_default=False) as client:
            client.wait_for_workers(n, timeout=timeout)

    def stop(self) -> None:
        for p in [*self.workers, self.scheduler]:
            p.stop(grace=5)

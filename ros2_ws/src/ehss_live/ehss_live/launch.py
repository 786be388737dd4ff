"""Starting the bridge and a viewer as processes, for tools (the demo's ``--live``, benchmarks).

``start_bridge`` runs the installed ``lib/ehss_live/bridge`` (low priority) and waits for the line it
prints when its servers are up; ``start_viewer`` runs ``lib/ehss_live/live_client``, which subscribes
to every channel (the load of a Foxglove window with every panel open). Stop both with SIGINT.
"""

from __future__ import annotations

import json
import os
import subprocess
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from ehss_common import containment


def executable(install: Path, exe: str) -> Path:
    """``install/ehss_live/lib/ehss_live/<exe>`` (the ``ros2 run ehss_live <exe>`` layout)."""
    return Path(install) / 'ehss_live' / 'lib' / 'ehss_live' / exe


@dataclass
class Bridge:
    """A running bridge process and what it printed when ready (``ws``, ``dashboard`` URLs)."""

    proc: subprocess.Popen
    urls: dict[str, Any]
    log: Path


def start_bridge(install: Path, log: Path, env: dict[str, str] | None = None, *, port: int = 8765,
                 http_port: int = 8766, namespace: str = '/ehss', rate: float | None = None,
                 nice: int = 10, timeout: float = 60.0, cpus: str | None = None) -> Bridge:
    """Start the bridge; return once it is serving (``RuntimeError`` with its output otherwise).
    ``cpus``: a ``taskset -c`` CPU list the process (every thread) is started on."""
    argv = [str(executable(install, 'bridge')), '--nice', str(nice), '--ros-args', '-r', f'__ns:={namespace}',
            '-p', f'port:={port}', '-p', f'http_port:={http_port}']
    if cpus is not None:
        argv = ['taskset', '-c', cpus, *argv]
    if rate is not None:
        argv += ['-p', f'rate:={float(rate)}']
    log.parent.mkdir(parents=True, exist_ok=True)
    with open(log, 'wb') as out:
        proc = containment.popen(argv, env=env or dict(os.environ), stdout=out, stderr=subprocess.STDOUT,
                                 stdin=subprocess.DEVNULL, start_new_session=True)
    end = time.monotonic() + timeout
    try:
        while time.monotonic() < end:
            for line in log.read_text(errors='replace').splitlines():
                if line.startswith('{"live"'):
                    return Bridge(proc, json.loads(line)['live'], log)
            if proc.poll() is not None:
                break
            time.sleep(0.05)
    except BaseException:   # interrupted while it starts: it ends with us
        proc.terminate()
        proc.wait()
        raise
    if proc.poll() is None:
        proc.kill()
        proc.wait()
    raise RuntimeError(f'the live bridge did not start:\n{log.read_text(errors="replace")[-2000:]}')


def start_viewer(install: Path, url: str, seconds: float, log: Path,
                 env: dict[str, str] | None = None) -> subprocess.Popen:
    """Start ``live_client`` on ``url`` for ``seconds`` (it prints its counts as one JSON line)."""
    log.parent.mkdir(parents=True, exist_ok=True)
    with open(log, 'wb') as out:
        return containment.popen([str(executable(install, 'live_client')), '--url', url, '--seconds',
                                  str(float(seconds))], env=env or dict(os.environ), stdout=out,
                                 stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL, start_new_session=True)

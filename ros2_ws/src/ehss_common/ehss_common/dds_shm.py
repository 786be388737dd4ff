"""Fast DDS shared-memory files that no process uses any more, and their removal.

Fast DDS keeps its shared-memory transport in ``/dev/shm``: a segment per participant
(``fastdds_<16 hex>``), a segment per port (``fastdds_port<N>``) and their lock files (``..._el``,
``..._sl``). A participant that ends cleanly removes what it owns; one that is SIGKILLed (a crash, an
OOM kill, a supervisor's last resort) leaves its files behind, and a later participant that reopens
such a port segment can crash inside Fast DDS while it checks the segment (a segmentation fault in
``SharedMemGlobal::open_port_internal``, eProsima/Fast-DDS issue #6501; seen here once as a node that
died with SIGSEGV before its first line of output).

A segment is *unused* when no process has it or one of its lock files open or mapped (``/proc/<pid>/fd``
and ``/proc/<pid>/maps``); a segment and its lock files are removed together or not at all (Fast DDS
tells a dead port from a live one by its lock file: a port segment still mapped by a live writer but
without its lock file would be reopened as live, and the next node on that port never hears from it):
a process creating a segment holds its descriptor from the moment the file exists until it is
mapped, and keeps the mapping (and the lock file's descriptor) while it uses it, so removing unused
files cannot take anything from a live participant. Only files of this user are touched. Named
semaphores (``sem.fastdds_*``) are left alone: Fast DDS holds them only while it opens a port, so
"not open now" does not mean "not about to be locked".

Call it only when no participant that talked to the dead ones is alive: the test suite does, at its
start and at the end of every module (tests/conftest.py, once the module's processes are gone). Removing
a dead node's files while a participant that knew it lives on was seen to cut that participant off from
the node started next in its place (seen while writing tests/test_dds_shm.py: with the test's own
participant alive through the clean-up, the new plant's services never answered; without the clean-up
they did), for a reason inside Fast DDS not pinned down here; a first
version that cleaned at every node's start failed a CI run that way. So the lab's tools and nodes do not
call it.
"""

from __future__ import annotations

import os
import re
from dataclasses import dataclass
from pathlib import Path

SHM_DIR = Path('/dev/shm')
#: segment, port and lock-file names of Fast DDS 3 (``fastdds_``) and 2 (``fastrtps_``)
NAME = re.compile(r'^(fastdds|fastrtps)_(port\d+|[0-9a-f]{16})(_el|_sl)?$')


@dataclass(frozen=True)
class Cleaned:
    """What ``remove_unused`` removed: file count and bytes (of ``scanned`` Fast DDS files)."""
    files: int
    bytes: int
    scanned: int


def _in_use(shm_dir: Path, proc: Path = Path('/proc')) -> set[str]:
    """Paths in ``shm_dir`` that some process has open or mapped (processes we cannot read are skipped:
    they are other users', and Fast DDS files are not shared between users)."""
    prefix = str(shm_dir).rstrip('/') + '/'
    used: set[str] = set()
    for pid in os.listdir(proc):
        if not pid.isdigit():
            continue
        fd_dir = proc / pid / 'fd'
        try:
            for fd in os.listdir(fd_dir):
                try:
                    target = os.readlink(fd_dir / fd)
                except OSError:
                    continue
                if target.startswith(prefix):
                    used.add(target.removesuffix(' (deleted)'))
            with open(proc / pid / 'maps', encoding='utf-8', errors='replace') as fh:
                for line in fh:
                    i = line.find(prefix)
                    if i >= 0:
                        used.add(line[i:].rstrip('\n').removesuffix(' (deleted)'))
        except OSError:   # gone meanwhile, or not ours to read
            continue
    return used


def unused_files(shm_dir: Path = SHM_DIR) -> tuple[list[Path], int]:
    """(this user's Fast DDS files in ``shm_dir`` that no process has open or mapped, number scanned)."""
    try:
        matches = [m for m in map(NAME.match, os.listdir(shm_dir)) if m]
    except OSError:
        return [], 0
    if not matches:
        return [], 0
    groups: dict[str, list[Path]] = {}   # a segment and its lock files go together
    for m in matches:
        groups.setdefault(m.group(1) + m.group(2), []).append(shm_dir / m.string)
    used = _in_use(shm_dir)
    uid = os.getuid()
    out = []
    for files in groups.values():
        try:
            if any(p.stat().st_uid != uid for p in files):
                continue
        except OSError:
            continue
        if not any(str(p) in used for p in files):
            out.extend(files)
    return out, len(matches)


def remove_unused(shm_dir: Path = SHM_DIR) -> Cleaned:
    """Remove this user's Fast DDS shared-memory files that no process uses (see the module docstring);
    never raises."""
    files, scanned = unused_files(shm_dir)
    n = size = 0
    for p in files:
        try:
            s = p.stat().st_size
            p.unlink()
        except OSError:
            continue
        n += 1
        size += s
    return Cleaned(n, size, scanned)

"""``ehss_common.dds_shm``: Fast DDS shared-memory files no process uses are removed, files that a live
process has open or mapped are kept, each with the rest of its segment's files (a port segment is never
left without its lock file); real child processes hold them, a directory of the test's own stands in
for /dev/shm."""
from __future__ import annotations

import os
import subprocess
import sys
import textwrap
from pathlib import Path

from ehss_common import dds_shm

NAMES = ['fastdds_0123456789abcdef', 'fastdds_0123456789abcdef_el', 'fastdds_port7411', 'fastdds_port7411_el',
         'fastrtps_port7400_sl', 'fastdds_fedcba9876543210']
OTHER = ['sem.fastdds_port7411_mutex', 'fastdds_notaport', 'mine.txt']


def _holder(code: str) -> subprocess.Popen:
    """A child that runs ``code`` (holding files), prints 'ready' and waits for stdin to close."""
    return subprocess.Popen([sys.executable, '-c', textwrap.dedent(code) + '\nprint("ready", flush=True)\n'
                             'import sys; sys.stdin.read()'], stdin=subprocess.PIPE, stdout=subprocess.PIPE,
                            text=True)


def test_unused_files_go_files_in_use_stay(tmp_path: Path) -> None:
    for n in NAMES + OTHER:
        (tmp_path / n).write_bytes(b'\0' * 4096)
    held = tmp_path / 'fastdds_0123456789abcdef_el'       # open (a held lock file): its segment stays too
    mapped = tmp_path / 'fastdds_port7411'                # mapped, its descriptor closed: its lock file stays
    child = _holder(f'''
        import mmap, os
        fd = os.open({str(held)!r}, os.O_RDONLY)
        m_fd = os.open({str(mapped)!r}, os.O_RDWR)
        m = mmap.mmap(m_fd, 4096)
        os.close(m_fd)
    ''')
    kept = {held.name, 'fastdds_0123456789abcdef', mapped.name, 'fastdds_port7411_el'}
    try:
        assert child.stdout.readline().strip() == 'ready'
        unused, scanned = dds_shm.unused_files(tmp_path)
        assert scanned == len(NAMES)
        assert sorted(p.name for p in unused) == sorted(set(NAMES) - kept)
        cleaned = dds_shm.remove_unused(tmp_path)
        n = len(NAMES) - len(kept)
        assert (cleaned.files, cleaned.bytes, cleaned.scanned) == (n, 4096 * n, len(NAMES))
        assert sorted(os.listdir(tmp_path)) == sorted(OTHER + list(kept))
    finally:
        child.stdin.close()
        child.wait(10)
    # the holder has gone: what it held is unused now, each segment with its lock file
    assert dds_shm.remove_unused(tmp_path).files == len(kept)
    assert sorted(os.listdir(tmp_path)) == sorted(OTHER)


def test_nothing_to_do(tmp_path: Path) -> None:
    assert dds_shm.remove_unused(tmp_path) == dds_shm.Cleaned(0, 0, 0)
    assert dds_shm.remove_unused(tmp_path / 'missing') == dds_shm.Cleaned(0, 0, 0)

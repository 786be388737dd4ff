"""Exclusive claims between processes of one machine: a rig namespace, a recorder's output path (pure).

The lab runs on loopback only (``ROS_LOCALHOST_ONLY=1``), so every process that could drive a rig or
write a bag is on this machine: an advisory ``flock`` on a file under ``LOCK_DIR`` settles who owns a
thing at once and without a race (DDS discovery would take time and can miss a peer that starts in the
same instant). The kernel releases the lock when its holder dies, even by SIGKILL: no stale claims.

::

    claim = Claim.take('rig', f'{domain}:{namespace}', 'tuner pid 123 tune goal')   # ClaimError if held
    ...
    claim.release()
"""
from __future__ import annotations

import fcntl
import hashlib
import os
import re
from pathlib import Path

#: where the lock files live (one per claimed thing; small, left in place)
LOCK_DIR = Path(os.environ.get('EHSS_LOCK_DIR', '/tmp/ehss-locks'))


class ClaimError(RuntimeError):
    """The thing is claimed by another process; ``str(exc)`` says by whom."""


def domain_key(name: str) -> str:
    """``name`` qualified by this process's ROS domain (two domains never share a rig or a topic)."""
    return f'domain{os.environ.get("ROS_DOMAIN_ID", "0")}:{name}'


class Claim:
    """An exclusive claim on ``kind``/``key``, held until :meth:`release` or the process ends."""

    def __init__(self, path: Path, fd: int) -> None:
        self.path, self._fd = path, fd

    @staticmethod
    def file_for(kind: str, key: str) -> Path:
        safe = re.sub(r'[^A-Za-z0-9_.-]+', '_', key)[-80:]
        digest = hashlib.sha1(key.encode()).hexdigest()[:12]
        return LOCK_DIR / f'{kind}-{safe}-{digest}.lock'

    @classmethod
    def take(cls, kind: str, key: str, holder: str) -> Claim:
        """Claim ``key`` (e.g. a namespace or a resolved path); ClaimError naming the holder if taken."""
        path = cls.file_for(kind, key)
        path.parent.mkdir(parents=True, exist_ok=True)
        fd = os.open(path, os.O_RDWR | os.O_CREAT | os.O_CLOEXEC, 0o666)
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:
            try:
                who = os.pread(fd, 512, 0).decode(errors='replace').strip() or 'another process'
            finally:
                os.close(fd)
            raise ClaimError(f'{kind} {key} is claimed by {who}') from None
        os.ftruncate(fd, 0)
        os.pwrite(fd, f'{holder} (pid {os.getpid()})\n'.encode(), 0)
        return cls(path, fd)

    def release(self) -> None:
        """Give the claim up (idempotent)."""
        if self._fd >= 0:
            try:
                os.ftruncate(self._fd, 0)
                fcntl.flock(self._fd, fcntl.LOCK_UN)
            finally:
                os.close(self._fd)
                self._fd = -1

    def __enter__(self) -> Claim:
        return self

    def __exit__(self, *exc) -> None:
        self.release()

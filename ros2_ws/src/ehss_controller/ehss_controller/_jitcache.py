"""Keep numba's on-disk cache honest across modules.

numba's ``cache=True`` invalidates a cached function only when *its own* source file changes; a kernel
that inlines functions from other files (``closed_loop._run_batch`` calls the plant's ``plant_tick`` and
``laws.control_step``; ``control_step`` calls every law) would silently keep running stale machine code
after those files change. ``refresh(dispatchers, files)`` hashes the dependency sources and, when the hash
differs from the one recorded next to the cache, flushes the caches of ``dispatchers`` so they recompile.
"""
from __future__ import annotations

import hashlib
import os
from collections.abc import Iterable
from pathlib import Path


def jitted_in(*modules) -> list:
    """All numba dispatchers (``@njit`` functions) defined in ``modules``."""
    from numba.core.registry import CPUDispatcher

    out = []
    for mod in modules:
        for obj in vars(mod).values():
            if isinstance(obj, CPUDispatcher) and getattr(obj, '__module__', None) == mod.__name__:
                out.append(obj)
    return out


def refresh(dispatchers: Iterable, files: Iterable[str | Path], tag: str) -> bool:
    """Flush the disk caches of ``dispatchers`` if ``files`` changed since the last call; True if flushed."""
    digest = hashlib.sha256()
    for f in sorted(str(Path(x).resolve()) for x in files):
        try:
            digest.update(Path(f).read_bytes())
        except OSError:
            digest.update(f.encode())
    h = digest.hexdigest()
    disps = [d for d in dispatchers if getattr(d, '_cache', None) is not None]
    if not disps:
        return False
    try:
        stamp = Path(disps[0]._cache.cache_path) / f'{tag}.deps-sha256'
        if stamp.is_file() and stamp.read_text().strip() == h:
            return False
        for d in disps:
            d._cache.flush()
        stamp.parent.mkdir(parents=True, exist_ok=True)
        tmp = stamp.with_suffix(f'.{os.getpid()}.tmp')
        tmp.write_text(h)
        os.replace(tmp, stamp)
        return True
    except (OSError, AttributeError):  # read-only cache dir or a numba without these internals: no-op
        return False

"""Compile (or load) every numba kernel the plant and controller nodes run (and the tuner's lane-parallel
evaluator), into numba's disk cache.

``python -m ehss_controller.warm_caches [--if-stale]`` (tools/setup.sh runs it with ``--if-stale`` after the
build: it returns at once when the cache was warmed from the same sources): the nodes then load
machine code from ``NUMBA_CACHE_DIR`` at start-up instead of compiling it (tens of seconds on this VM),
so the first run after a fresh clone performs like the later ones. It runs the nodes' own warm-up paths
(``PlantNode.warm_up``'s kernels, ``controller_node.warm_session``) without ROS, with the argument types
the nodes use, and prints how many signatures each module has and how long it took.
"""
from __future__ import annotations

import hashlib
import os
import sys
import time
from pathlib import Path

_STAMP = 'ehss-nodes-warm.sha256'


def _cache_dir() -> Path | None:
    d = os.environ.get('NUMBA_CACHE_DIR')
    return Path(d) if d else None


def _sources_digest() -> str:
    """Hash of every source the nodes' kernels come from (and the numba version), without importing them."""
    here = Path(__file__).resolve().parent
    plant = here.parent.parent / 'ehss_plant' / 'ehss_plant'
    if not plant.is_dir():   # installed (not a source checkout): locate the plant package by import spec
        import importlib.util
        plant = Path(importlib.util.find_spec('ehss_plant').origin).resolve().parent
    h = hashlib.sha256()
    for f in sorted([*plant.glob('*.py'), *here.glob('*.py'), *(here / 'laws').glob('*.py')]):
        h.update(f.name.encode())
        h.update(f.read_bytes())
    try:
        from importlib.metadata import version
        h.update(version('numba').encode())
    except Exception:  # noqa: BLE001 - no metadata: the sources alone decide
        pass
    return h.hexdigest()


def warm() -> dict:
    """Warm the caches; returns {'seconds': s, 'signatures': {dispatcher: n}}."""
    t0 = time.monotonic()
    from ehss_plant import model as m
    from ehss_plant.model import PlantParams
    from ehss_plant.session import PlantSession

    from .controller_node import _law_modules, warm_session
    from .session import ControllerSession

    plant = PlantSession(PlantParams(), mode='lockstep')
    x = plant.x.copy()
    m.plant_tick_carry(x, 0.0, 0.0, plant.p, 0.0, 0.0)
    m.plant_advance_carry(x, 0.0, 0.0, 0.5 * plant.dt, plant.p, 0.0, 0.0)
    plant.sample()
    warm_session(ControllerSession())
    # the tuner's lane-parallel evaluator (both stage-loop variants compile with advance_lanes)
    from ehss_plant import lanes as plant_lanes

    from . import lanes
    lanes.objective_lanes('pid', None, PlantParams(), duration=0.002)
    from ehss_common.realtime import JitLedger
    sig = JitLedger([m, plant_lanes, lanes, *_law_modules()]).counts()
    return {'seconds': time.monotonic() - t0, 'signatures': {k: v for k, v in sig.items() if v}}


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    cache = _cache_dir()
    digest = _sources_digest()
    stamp = cache / _STAMP if cache is not None else None
    if '--if-stale' in argv and stamp is not None and stamp.is_file() and stamp.read_text().strip() == digest:
        return 0
    r = warm()
    if stamp is not None:
        stamp.parent.mkdir(parents=True, exist_ok=True)
        stamp.write_text(digest + '\n')
    n = sum(r['signatures'].values())
    print(f'[warm_caches] {n} kernel signatures of the plant and controller nodes compiled or loaded in '
          f'{r["seconds"]:.1f} s', flush=True)
    return 0


if __name__ == '__main__':
    sys.exit(main())

"""The independent runs of the reproduction: keys, the store of finished results, where they run
(in-process or on a Dask cluster) and the overall progress line (pure: no rclpy).

- A :class:`Run` is one independent unit of work (an ABC run, a model episode, a HIL episode) named by
  its stage and a file stem, with every input that determines its result (``inputs``: JSON, seeds
  explicit) and an estimate of its cost (``work``).  Its key hashes the inputs and the code's
  fingerprint digest (``ehss_lab.fingerprint.digest``), so a result is reused only for the same inputs
  on the same code.
- :class:`Store` keeps each finished run's result as ``OUT/runs/STAGE/NAME.json`` (written atomically:
  a killed reproduction leaves whole files or none); with ``resume`` it hands back the results whose key
  matches.
- :class:`DaskRuns` sends whole runs to a Dask cluster (``distributed``), one task per run; a run
  computes the same bits wherever it runs (its seeds are in its inputs; the model evaluator's result does
  not depend on its thread count: ``ehss_tuner.dask_pool``), so the result equals the local one bit for
  bit.  Workers need ``ehss_lab`` and its dependencies importable (the same overlay and venv:
  ``ehss-env.sh``).
- :class:`Progress` is the overall progress line: stage, runs done / total (resumed), share of the
  work, elapsed time and ETA; rewritten in place on a terminal, a line every ``interval`` seconds
  otherwise.
"""

from __future__ import annotations

import hashlib
import json
import os
import sys
import time
import uuid
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, TextIO

#: relative wall cost of one simulated episode-second per kind of run: the share of the work on the
#: progress line, and the ETA of a kind before its own rate is measured (a lockstep HIL episode runs plant
#: and controller nodes over DDS, which costs far more than the model)
WORK_WEIGHT = {'abc': 1.0, 'model': 1.0, 'hil': 100.0}


@dataclass(frozen=True)
class Run:
    """One independent run: ``stage`` / ``name`` (its file), ``kind`` ('abc' | 'model' | 'hil'),
    ``inputs`` (JSON-ready; determine the result) and ``work`` (simulated episode-seconds)."""

    stage: str
    name: str
    kind: str
    inputs: dict = field(hash=False)
    work: float = 1.0

    def key(self, code: str) -> str:
        """Hash of kind, inputs and the code's fingerprint digest ``code``."""
        text = json.dumps({'kind': self.kind, 'inputs': self.inputs, 'code': code}, sort_keys=True)
        return hashlib.sha256(text.encode()).hexdigest()[:24]

    @property
    def weighted(self) -> float:
        return self.work * WORK_WEIGHT.get(self.kind, 1.0)


def write_json_atomic(path: Path, data: Any) -> None:
    """Write ``data`` as JSON to ``path`` via a temporary file and a rename (never a half file)."""
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f'.{path.name}.{os.getpid()}.tmp')
    tmp.write_text(json.dumps(data, indent=1) + '\n')
    os.replace(tmp, path)


class Store:
    """Finished runs' results under ``folder`` (``STAGE/NAME.json``: key, kind, inputs, result)."""

    def __init__(self, folder: Path, code: str, resume: bool) -> None:
        self.folder = Path(folder)
        self.code = code
        self.resume = resume

    def path(self, run: Run) -> Path:
        return self.folder / run.stage / f'{run.name}.json'

    def get(self, run: Run) -> dict | None:
        """The stored result of ``run`` if resuming and its key matches (None otherwise)."""
        if not self.resume:
            return None
        p = self.path(run)
        try:
            data = json.loads(p.read_text())
        except (OSError, ValueError):
            return None
        return data['result'] if data.get('key') == run.key(self.code) else None

    def put(self, run: Run, result: dict, where: str = 'local') -> None:
        """Store ``run``'s result (``where``: 'local' or the Dask worker that computed it)."""
        write_json_atomic(self.path(run), {'key': run.key(self.code), 'kind': run.kind, 'stage': run.stage,
                                           'name': run.name, 'where': where, 'inputs': run.inputs,
                                           'result': result})


def _hms(seconds: float) -> str:
    s = int(round(max(0.0, seconds)))
    h, rem = divmod(s, 3600)
    m, s = divmod(rem, 60)
    return f'{h}h{m:02d}m{s:02d}s' if h else f'{m}m{s:02d}s'


class Progress:
    """The overall progress line of a reproduction (see the module docstring)."""

    def __init__(self, runs: Iterable[Run], *, stream: TextIO | None = None, interval: float = 5.0,
                 clock: Callable[[], float] = time.monotonic) -> None:
        self.runs = {(r.stage, r.name): r for r in runs}
        self.total_work = sum(r.weighted for r in self.runs.values()) or 1.0
        self.stream = stream or sys.stdout
        self.tty = bool(getattr(self.stream, 'isatty', lambda: False)())
        self.interval = float(interval)
        self.clock = clock
        self.t0 = clock()
        self.stage_text = ''
        self.done: set[tuple[str, str]] = set()
        self.resumed = 0
        self.resumed_work = 0.0
        self.computed_work = 0.0
        self.partial: dict[tuple[str, str], float] = {}
        self.first_compute: float | None = None
        self.kind_span: dict[str, list[float]] = {}   # kind -> [first start, last event] [s]
        self.kind_done: dict[str, float] = {}         # kind -> computed work (unweighted) finished
        self._last_line = -1e300
        self._drawn = False

    # ----------------------------------------------------------------- events
    def stage(self, text: str) -> None:
        self.stage_text = text
        self.render(force=True)

    def start(self, run: Run) -> None:
        now = self.clock()
        if self.first_compute is None:
            self.first_compute = now
        self.kind_span.setdefault(run.kind, [now, now])
        self.partial[(run.stage, run.name)] = 0.0

    def advance(self, run: Run, fraction: float) -> None:
        """A running run is ``fraction`` done (local ABC runs report every cycle)."""
        self.partial[(run.stage, run.name)] = min(1.0, max(0.0, float(fraction)))
        if run.kind in self.kind_span:
            self.kind_span[run.kind][1] = self.clock()
        self.render()

    def finish(self, run: Run, resumed: bool = False) -> None:
        k = (run.stage, run.name)
        self.partial.pop(k, None)
        if k in self.done:
            return
        self.done.add(k)
        if resumed:
            self.resumed += 1
            self.resumed_work += run.weighted
        else:
            self.computed_work += run.weighted
            self.kind_done[run.kind] = self.kind_done.get(run.kind, 0.0) + run.work
            if run.kind in self.kind_span:
                self.kind_span[run.kind][1] = self.clock()
        self.render()

    def note(self, msg: str) -> None:
        """A log line (above the progress line on a terminal)."""
        if self.tty and self._drawn:
            self.stream.write('\r\x1b[K')
        self.stream.write(f'[reproduce {time.strftime("%H:%M:%S")}] {msg}\n')
        self._drawn = False
        if self.tty:
            self.render(force=True)
        self.stream.flush()

    # ----------------------------------------------------------------- the line
    def fraction(self) -> float:
        part = sum(self.runs[k].weighted * f for k, f in self.partial.items() if k in self.runs)
        return min(1.0, (self.resumed_work + self.computed_work + part) / self.total_work)

    def _rates(self) -> dict[str, float]:
        """Measured wall seconds per unit of work of each kind computed so far (its runs' time span over
        its finished and partial work; runs of a kind run together, in-process or on Dask)."""
        rates = {}
        now = self.clock()
        for kind, (t0, t1) in self.kind_span.items():
            running = any(self.runs[k].kind == kind for k in self.partial if k in self.runs)
            done = self.kind_done.get(kind, 0.0) + sum(self.runs[k].work * f for k, f in self.partial.items()
                                                       if k in self.runs and self.runs[k].kind == kind)
            spent = (now if running else t1) - t0
            if done > 0 and spent > 0:
                rates[kind] = spent / done
        return rates

    def eta(self) -> float | None:
        """Seconds left: each kind's work left at its measured rate; a kind not measured yet at the rate of
        one that is, scaled by WORK_WEIGHT (None: nothing measured yet)."""
        rates = self._rates()
        if not rates:
            return None
        ref_kind, ref_rate = next(iter(rates.items()))
        left = 0.0
        for k, r in self.runs.items():
            if k in self.done:
                continue
            rate = rates.get(r.kind, ref_rate * WORK_WEIGHT.get(r.kind, 1.0) / WORK_WEIGHT.get(ref_kind, 1.0))
            left += r.work * (1.0 - self.partial.get(k, 0.0)) * rate
        return left

    def line(self) -> str:
        eta = self.eta()
        resumed = f' ({self.resumed} resumed)' if self.resumed else ''
        return (f'reproduce | {self.stage_text} | runs {len(self.done)}/{len(self.runs)}{resumed} | '
                f'{100 * self.fraction():.0f} % of the work | {_hms(self.clock() - self.t0)} elapsed | '
                f'ETA {_hms(eta) if eta is not None else "?"}')

    def render(self, force: bool = False) -> None:
        now = self.clock()
        if self.tty:
            if force or now - self._last_line >= 0.2:
                self.stream.write('\r\x1b[K' + self.line())
                self.stream.flush()
                self._drawn = True
                self._last_line = now
        elif force or now - self._last_line >= self.interval:
            self.stream.write(self.line() + '\n')
            self.stream.flush()
            self._last_line = now

    def close(self) -> None:
        self.render(force=True)
        if self.tty:
            self.stream.write('\n')
            self.stream.flush()
            self._drawn = False


class DaskRuns:
    """Whole runs as tasks on a Dask cluster given by address (``tcp://HOST:PORT``)."""

    def __init__(self, address: str, *, connect_timeout: float = 20.0) -> None:
        from distributed import Client

        from ehss_tuner.episodes import EpisodeError

        try:
            self.client = Client(address, timeout=connect_timeout, set_as_default=False)
        except (OSError, TimeoutError, ValueError) as exc:
            raise EpisodeError(f'cannot reach the Dask scheduler at {address}: {exc}') from exc
        try:
            self.client.wait_for_workers(1, timeout=connect_timeout)
        except (OSError, TimeoutError) as exc:
            self.close()
            raise EpisodeError(f'the Dask scheduler at {address} has no worker '
                               f'(waited {connect_timeout:g} s)') from exc
        self.address = address

    def workers(self) -> int:
        return len(self.client.nthreads())

    def map(self, fn: Callable[[str, dict], Any], runs: list[Run], *, on_done: Callable[[Run, Any], None],
            poll: float = 1.0, idle: Callable[[], None] | None = None) -> None:
        """Run ``fn(run.kind, run.inputs)`` for every run on the cluster; ``on_done(run, result)`` in the
        order they finish; ``idle()`` every ``poll`` s while waiting."""
        futs = {self.client.submit(fn, r.kind, r.inputs, pure=False,
                                   key=f'{r.stage}-{r.name}-{uuid.uuid4().hex}'): r for r in runs}
        pending = list(futs)
        last_idle = time.monotonic()
        try:
            while pending:
                ended = [f for f in pending if f.status in ('finished', 'error', 'cancelled')]
                for f in ended:
                    pending.remove(f)
                    on_done(futs[f], f.result())  # raises the task's exception
                if not ended:
                    time.sleep(0.05)
                if idle is not None and time.monotonic() - last_idle >= poll:
                    idle()
                    last_idle = time.monotonic()
        finally:
            if pending:
                self.client.cancel(pending)

    def close(self) -> None:
        try:
            self.client.close(timeout=5)
        except Exception:  # noqa: BLE001 - closing a client of a dead scheduler must not raise
            pass


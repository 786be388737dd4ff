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
- :class:`Journal` keeps the told phases of an ABC run in progress (``OUT/runs/STAGE/NAME.journal``), so
  that a run killed in its 60th cycle resumes there, not at its first: the run is replayed from its seed
  and the journalled phases are answered from the file (ABC's decisions depend only on the values it is
  told), then it goes on computing.  What a kill loses is the phase in progress (at most 25 episodes on
  the paper's colony).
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
import threading
import time
import uuid
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, TextIO

import numpy as np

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

    @property
    def group(self) -> str:
        """Runs of one cost: the kind and the law (a bang-bang law's episode costs many times a smooth
        one's, so the progress line measures a rate per law)."""
        law = self.inputs.get('law') if isinstance(self.inputs, dict) else None
        return f'{self.kind}:{law}' if law else self.kind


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
        if data.get('key') != run.key(self.code):
            return None
        self.journal_path(run).unlink(missing_ok=True)  # a kill between the result and this removal
        return data['result']

    def put(self, run: Run, result: dict, where: str = 'local') -> None:
        """Store ``run``'s result (``where``: 'local' or the Dask worker that computed it); its journal, if
        any, is removed (the result replaces it)."""
        write_json_atomic(self.path(run), {'key': run.key(self.code), 'kind': run.kind, 'stage': run.stage,
                                           'name': run.name, 'where': where, 'inputs': run.inputs,
                                           'result': result})
        self.journal_path(run).unlink(missing_ok=True)

    def journal_path(self, run: Run) -> Path:
        return self.folder / run.stage / f'{run.name}.journal'

    def journal(self, run: Run) -> Journal:
        """The journal of ``run`` in progress: with ``resume`` its phases stored by an interrupted run of
        the same key are replayed; otherwise it starts empty."""
        return Journal(self.journal_path(run), run.key(self.code), resume=self.resume)


def _candidates_digest(X: np.ndarray) -> str:
    return hashlib.sha256(np.ascontiguousarray(X, dtype=np.float64).tobytes()).hexdigest()[:32]


class Journal:
    """Told phases of one ABC run in progress (see the module docstring).

    The file is JSON lines: a header ``{"key": ...}``, then per phase ``{"x": digest of the candidates,
    "f": values as float.hex}``; each line is flushed and synced as soon as the phase is scored, and a torn
    last line (a kill while writing) is ignored.  ``wrap(evaluate)`` gives the objective the optimiser
    calls: a phase whose candidates match the next journalled one is answered from the file (counted in
    ``replayed`` / ``replayed_episodes``), any other is computed by ``evaluate`` and journalled.
    """

    def __init__(self, path: Path, key: str, resume: bool) -> None:
        self.path = Path(path)
        self.key = key
        self.entries: list[tuple[str, list[float]]] = []
        if resume:
            self._load()
        self.pos = 0
        self.replayed = 0
        self.replayed_episodes = 0
        self._fh: TextIO | None = None

    def _load(self) -> None:
        try:
            lines = self.path.read_text().splitlines()
        except OSError:
            return
        try:
            if not lines or json.loads(lines[0]).get('key') != self.key:
                return
        except (ValueError, AttributeError):
            return
        for line in lines[1:]:
            try:
                e = json.loads(line)
                self.entries.append((str(e['x']), [float.fromhex(v) for v in e['f']]))
            except (ValueError, KeyError, TypeError):
                break  # a torn last line

    @property
    def replaying(self) -> bool:
        """True while the next phase would still come from the file."""
        return self.pos < len(self.entries)

    def wrap(self, evaluate: Callable[[np.ndarray], Any]) -> Callable[[np.ndarray], np.ndarray]:
        def objective(X: np.ndarray) -> np.ndarray:
            X = np.asarray(X, dtype=np.float64)
            d = _candidates_digest(X)
            if self.pos < len(self.entries):
                dig, vals = self.entries[self.pos]
                if dig == d and len(vals) == X.shape[0]:
                    self.pos += 1
                    self.replayed += 1
                    self.replayed_episodes += len(vals)
                    return np.array(vals, dtype=np.float64)
                del self.entries[self.pos:]  # not this run's next phase: compute from here on
            f = np.asarray(evaluate(X), dtype=np.float64).ravel()
            self._append(d, f)
            return f
        return objective

    def _append(self, digest: str, f: np.ndarray) -> None:
        if self._fh is None:  # first computed phase: rewrite the file with the phases replayed so far
            self.path.parent.mkdir(parents=True, exist_ok=True)
            tmp = self.path.with_name(f'.{self.path.name}.{os.getpid()}.tmp')
            with tmp.open('w') as fh:
                fh.write(json.dumps({'key': self.key}) + '\n')
                for dig, vals in self.entries[:self.pos]:
                    fh.write(json.dumps({'x': dig, 'f': [float(v).hex() for v in vals]}) + '\n')
            os.replace(tmp, self.path)
            self._fh = self.path.open('a')
        self.entries[self.pos:] = [(digest, [float(v) for v in f])]
        self.pos += 1
        self._fh.write(json.dumps({'x': digest, 'f': [float(v).hex() for v in f]}) + '\n')
        self._fh.flush()
        os.fsync(self._fh.fileno())

    def close(self) -> None:
        if self._fh is not None:
            self._fh.close()
            self._fh = None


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
        self.base: dict[tuple[str, str], float] = {}  # share of a running run replayed from its journal
        self.first_compute: float | None = None
        # per kind and per group (Run.group): [first start, last event] [s] and computed work finished
        self.kind_span: dict[str, list[float]] = {}
        self.kind_done: dict[str, float] = {}
        self._last_line = -1e300
        self._last_event: float | None = None
        self._drawn = False
        self._lock = threading.RLock()
        self._ticker: threading.Thread | None = None
        self._stop = threading.Event()

    def start_ticker(self) -> None:
        """Redraw the line every ``interval`` s (every second on a terminal) between events, so that the
        elapsed time and the ETA keep moving during a long ABC cycle or HIL episode."""
        period = 1.0 if self.tty else self.interval

        def tick() -> None:
            while not self._stop.wait(period):
                self.render(force=True)
        self._ticker = threading.Thread(target=tick, name='reproduce-progress', daemon=True)
        self._ticker.start()

    # ----------------------------------------------------------------- events
    def stage(self, text: str) -> None:
        self.stage_text = text
        self.render(force=True)

    def start(self, run: Run) -> None:
        now = self.clock()
        self._last_event = now
        if self.first_compute is None:
            self.first_compute = now
        for g in self._keys(run):
            self.kind_span.setdefault(g, [now, now])
        self.partial[(run.stage, run.name)] = 0.0

    def advance(self, run: Run, fraction: float, resumed: bool = False) -> None:
        """A running run is ``fraction`` done (local ABC runs report every cycle); ``resumed``: that far
        it came from its journal (counts as resumed work, not into the measured rate)."""
        k = (run.stage, run.name)
        self.partial[k] = min(1.0, max(0.0, float(fraction)))
        self._last_event = self.clock()
        if resumed:
            self.base[k] = self.partial[k]
            for g in self._keys(run):
                if g in self.kind_span and not self.kind_done.get(g):
                    self.kind_span[g][0] = self.clock()  # the rate is measured from the computing on
        for g in self._keys(run):
            if g in self.kind_span:
                self.kind_span[g][1] = self.clock()
        self.render()

    def finish(self, run: Run, resumed: bool = False) -> None:
        k = (run.stage, run.name)
        self.partial.pop(k, None)
        base = self.base.pop(k, 0.0)
        self._last_event = self.clock()
        if k in self.done:
            return
        self.done.add(k)
        if resumed:
            self.resumed += 1
            self.resumed_work += run.weighted
        else:
            self.resumed_work += run.weighted * base
            self.computed_work += run.weighted * (1.0 - base)
            for g in self._keys(run):
                self.kind_done[g] = self.kind_done.get(g, 0.0) + run.work * (1.0 - base)
                if g in self.kind_span:
                    self.kind_span[g][1] = self.clock()
        self.render()

    def note(self, msg: str) -> None:
        """A log line (above the progress line on a terminal)."""
        with self._lock:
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

    @staticmethod
    def _keys(run: Run) -> tuple[str, ...]:
        return (run.kind,) if run.group == run.kind else (run.kind, run.group)

    def _rates(self) -> dict[str, float]:
        """Measured wall seconds per unit of work of each kind and group computed so far (their runs' time
        span up to their last event over their finished and partial work; runs of a kind run together,
        in-process or on Dask)."""
        rates = {}
        for g, (t0, t1) in self.kind_span.items():
            mine = [k for k in self.partial if k in self.runs and g in self._keys(self.runs[k])]
            done = self.kind_done.get(g, 0.0) + sum(
                self.runs[k].work * (self.partial[k] - self.base.get(k, 0.0)) for k in mine)
            if done > 0 and t1 - t0 > 0:
                rates[g] = (t1 - t0) / done
        return rates

    def eta(self) -> float | None:
        """Seconds left: each run's work left at the measured rate of its group (its law), else of its kind,
        else of a kind that is measured, scaled by WORK_WEIGHT (None: nothing measured yet)."""
        rates = self._rates()
        if not rates:
            return None
        ref_kind, ref_rate = next((g, v) for g, v in rates.items() if ':' not in g)
        left = 0.0
        for k, r in self.runs.items():
            if k in self.done:
                continue
            rate = rates.get(r.group) or rates.get(r.kind) or (
                ref_rate * WORK_WEIGHT.get(r.kind, 1.0) / WORK_WEIGHT.get(ref_kind, 1.0))
            left += r.work * (1.0 - self.partial.get(k, 0.0)) * rate
        if self.partial and self._last_event is not None:  # counts down between events
            left = max(0.0, left - (self.clock() - self._last_event))
        return left

    def line(self) -> str:
        eta = self.eta()
        resumed = f' ({self.resumed} resumed)' if self.resumed else ''
        return (f'reproduce | {self.stage_text} | runs {len(self.done)}/{len(self.runs)}{resumed} | '
                f'{100 * self.fraction():.0f} % of the work | {_hms(self.clock() - self.t0)} elapsed | '
                f'ETA {_hms(eta) if eta is not None else "?"}')

    def render(self, force: bool = False) -> None:
        with self._lock:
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
        self._stop.set()
        if self._ticker is not None:
            self._ticker.join(5)
        with self._lock:
            self.render(force=True)
            if self.tty:
                self.stream.write('\n')
                self.stream.flush()
                self._drawn = False


class DaskRuns:
    """Whole runs as tasks on a Dask cluster given by address (``tcp://HOST:PORT``)."""

    def __init__(self, address: str, *, connect_timeout: float = 20.0) -> None:
        from ehss_tuner.dask_pool import connect
        from ehss_tuner.episodes import EpisodeError

        self.client = connect(address, connect_timeout)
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


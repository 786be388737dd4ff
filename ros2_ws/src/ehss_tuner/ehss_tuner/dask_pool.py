"""The model evaluator on a Dask cluster (``distributed``), given by address or as a ``Client``.

- The job (episode spec with its plant, and the gains layout) goes to the workers **once**: it is
  scattered (broadcast to every worker) when the pool opens; each task then carries only its chunk of
  candidates (m x D floats) and a reference to the scattered job.  A worker that joins later fetches the
  job from a peer; if every copy is gone it is scattered again.
- Workers run one numba thread each and return only the metric arrays.  Episodes are independent and
  the kernel is deterministic, so chunking changes no bit: same seed -> same result as the local run.
- Losses: a worker that leaves the cluster during a batch (killed, crashed, network) has its chunks
  recomputed by the scheduler on the others (same numbers); every loss is recorded in ``lost`` and
  logged.  With no worker left for ``no_worker_timeout`` seconds the unfinished chunks are scored
  in-process (said in the log), so the tune still completes with the same result.
- ``cancel()`` is checked every ``poll`` seconds while a batch runs; the batch's tasks are then cancelled
  on the cluster and :class:`~ehss_tuner.episodes.Cancelled` is raised.

Workers must be able to import ``ehss_tuner`` and its dependencies (the same overlay and venv as here,
e.g. ``PYTHONPATH`` of ``ehss-env.sh``).
"""

from __future__ import annotations

import time
from collections.abc import Callable

import numpy as np

from .episodes import Cancelled, EpisodeError, ModelJob, merge, score_chunk_single_thread, split_rows

__all__ = ['DaskPool', 'connect']


def connect(address: str, timeout: float):
    """A ``distributed.Client`` of the scheduler at ``address`` (``tcp://HOST:PORT``), waiting at most
    ``timeout`` [s]. EpisodeError with the reason when it cannot be reached; a port where nothing listens
    is told at once (Dask itself retries a refused connection until the timeout)."""
    import socket
    from urllib.parse import urlsplit

    from distributed import Client
    try:
        url = urlsplit(address)
        host, port = url.hostname, url.port
    except ValueError as exc:
        raise EpisodeError(f'cannot reach the Dask scheduler at {address}: {exc}') from exc
    if url.scheme == 'tcp' and host and port:
        try:
            socket.create_connection((host, port), timeout=timeout).close()
        except OSError as exc:
            raise EpisodeError(f'cannot reach the Dask scheduler at {address}: {exc}') from exc
    try:
        return Client(address, timeout=timeout, set_as_default=False)
    except (OSError, TimeoutError, ValueError) as exc:
        raise EpisodeError(f'cannot reach the Dask scheduler at {address}: {exc}') from exc


class DaskPool:
    """Chunks of a batch on a Dask cluster, the job scattered once."""

    def __init__(self, dask, job: ModelJob, *, cancel: Callable[[], bool] | None = None,
                 log: Callable[[str], None] | None = None, connect_timeout: float = 10.0,
                 no_worker_timeout: float = 30.0, poll: float = 0.2) -> None:
        self.cancel = cancel or (lambda: False)
        self.log = log or (lambda text: None)
        self.no_worker_timeout = float(no_worker_timeout)
        self.poll = float(poll)
        self.job = job
        self.lost: list[str] = []
        self.batches = 0
        self.local_chunks = 0           # chunks scored in-process because no worker was left
        self._own = isinstance(dask, str)
        if self._own:
            self.client = connect(dask, connect_timeout)
        else:
            self.client = dask
        self.address = self.client.scheduler.address
        try:
            self.client.wait_for_workers(1, timeout=connect_timeout)
        except (OSError, TimeoutError) as exc:
            self.close()
            raise EpisodeError(f'the Dask scheduler at {self.address} has no worker '
                               f'(waited {connect_timeout:g} s)') from exc
        self._workers = self._current_workers()
        self._job_future = self._scatter()

    # ----------------------------------------------------------------- cluster state
    def _current_workers(self) -> dict[str, int]:
        return dict(self.client.nthreads())

    def _scatter(self):
        return self.client.scatter(self.job, broadcast=True, hash=False)

    def _ensure_job(self) -> bool:
        """The job is on the cluster (scattered again if every copy went with its worker); False if it
        cannot be (no worker)."""
        if self._job_future is not None and self._job_future.status not in ('lost', 'cancelled', 'error'):
            return True  # in memory on the cluster (or about to be: 'pending' right after the scatter)
        if not self._workers:  # scatter would wait for a worker
            return False
        try:
            self._job_future = self._scatter()
            return True
        except (TimeoutError, OSError):
            self._job_future = None
            return False

    def _check_workers(self) -> dict[str, int]:
        """Record workers that left since the last look (and take note of new ones)."""
        now = self._current_workers()
        for addr in sorted(set(self._workers) - set(now)):
            note = (f'Dask worker {addr} left the cluster during batch {self.batches}; '
                    'its chunks are recomputed')
            self.lost.append(note)
            self.log(note)
        self._workers = now
        return now

    # ----------------------------------------------------------------- batches
    def evaluate(self, X: np.ndarray, objective_only: bool, chunk_rows: int) -> dict[str, np.ndarray]:
        """Score the rows of X on the cluster (chunks: one per worker thread, at most ``chunk_rows`` rows)."""
        self.batches += 1
        threads = sum(self._check_workers().values()) or 1
        chunks = split_rows(X, max(threads, -(-X.shape[0] // max(1, chunk_rows))))
        futs = self._submit(chunks, objective_only) if self._ensure_job() else [None] * len(chunks)
        parts: list = [None] * len(chunks)
        idle_since = None
        while any(p is None for p in parts):
            if self.cancel():
                self.client.cancel([f for f in futs if f is not None])
                raise Cancelled('cancelled')
            self._collect(futs, parts, chunks, objective_only)
            if all(p is not None for p in parts):
                break
            time.sleep(self.poll)
            workers = self._check_workers()
            if workers:
                idle_since = None
            elif idle_since is None:
                idle_since = time.monotonic()
            elif time.monotonic() - idle_since > self.no_worker_timeout:
                self._score_locally(futs, parts, chunks, objective_only)
        return merge(parts)

    def _submit(self, chunks: list[np.ndarray], objective_only: bool) -> list:
        k = len(chunks)
        return self.client.map(score_chunk_single_thread, [self._job_future] * k, chunks,
                               [objective_only] * k, pure=False)

    def _collect(self, futs: list, parts: list, chunks: list, objective_only: bool) -> None:
        """Take finished chunks; resubmit those whose job copy (or result) was lost with their worker."""
        for i, f in enumerate(futs):
            if parts[i] is not None:
                continue
            if f is None:  # not on the cluster yet (no worker had the job)
                if self._ensure_job():
                    futs[i] = self._submit([chunks[i]], objective_only)[0]
                continue
            if f.status == 'finished':
                parts[i] = f.result()
            elif f.status == 'error':
                exc = f.exception()
                if type(exc).__name__ == 'KilledWorker':  # the scheduler gave up on it: score it here
                    self.log(f'Dask: chunk {i} killed {type(exc).__name__}; scored in-process')
                    parts[i] = self._local(chunks[i], objective_only)
                else:
                    raise EpisodeError(f'Dask worker failed on chunk {i}: '
                                       f'{type(exc).__name__}: {exc}') from exc
            elif f.status in ('lost', 'cancelled'):
                self.log(f'Dask: chunk {i} was {f.status} (its data went with a worker); resubmitted')
                futs[i] = self._submit([chunks[i]], objective_only)[0] if self._ensure_job() else None

    def _local(self, X: np.ndarray, objective_only: bool) -> dict[str, np.ndarray]:
        self.local_chunks += 1
        return self.job.score(X, objective_only)

    def _score_locally(self, futs: list, parts: list, chunks: list, objective_only: bool) -> None:
        left = [i for i, p in enumerate(parts) if p is None]
        note = (f'no Dask worker for {self.no_worker_timeout:g} s: {len(left)} chunk(s) of batch '
                f'{self.batches} scored in-process')
        self.lost.append(note)
        self.log(note)
        self.client.cancel([futs[i] for i in left if futs[i] is not None])
        for i in left:
            parts[i] = self._local(chunks[i], objective_only)

    def close(self) -> None:
        """Release the scattered job; close the client if this pool opened it."""
        try:
            if getattr(self, '_job_future', None) is not None:
                self._job_future.release()
        except Exception:  # noqa: BLE001 - the cluster may be gone already
            pass
        self._job_future = None
        if self._own:
            try:
                self.client.close(timeout=5)
            except Exception:  # noqa: BLE001 - closing a client of a dead scheduler must not raise
                pass

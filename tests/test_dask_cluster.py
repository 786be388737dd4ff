"""The model evaluator on a real Dask cluster: scheduler and two workers as separate processes.

``dask scheduler`` and two ``dask worker`` processes (the pinned ``distributed`` CLIs) on 127.0.0.1 with
ports the scheduler picks itself (its address is read from ``--scheduler-file``); the tuner connects by
address, as ``tools/ehss tune --dask tcp://HOST:PORT`` does.  Checked: the same seed gives the local
run's result bit for bit (best point, value, the whole history); the job (episode spec with the plant,
gains layout) reaches each worker once however many chunks follow; a worker SIGKILLed while it scores
a chunk costs nothing but time (same result) and is reported; with no worker left the chunks are
scored in-process (same result, reported); an unreachable scheduler is a clear error.
"""

from __future__ import annotations

import json
import os
import signal
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest

from daskutil import Cluster
from ehss_tuner.abc import ABC
from ehss_tuner.episodes import EpisodeError, EpisodeSpec, ModelJob
from ehss_tuner.evaluators import ModelEvaluator

NAMES = ['lambda', 'gamma1']
LOWER, UPPER = [9.0, 1e-10], [16.0, 1e-7]
# 10 s episodes, 10 candidates a phase: chunks long enough to be caught mid-run
SPEC = EpisodeSpec(law='backstepping', duration=10.0, seed=4)


def _optimiser() -> ABC:
    return ABC(LOWER, UPPER, seed=11, colony_size=20, max_cycles=3, log_scale=[False, True])


@pytest.fixture(scope='module')
def cluster(tmp_path_factory):
    c = Cluster(tmp_path_factory.mktemp('dask'))
    try:
        c.add_worker()
        c.add_worker()
        from distributed import Client
        with Client(c.address, timeout=30, set_as_default=False) as client:
            client.wait_for_workers(2, timeout=120)
        yield c
    finally:
        c.stop()


@pytest.fixture(scope='module')
def local_result():
    ev = ModelEvaluator(NAMES, SPEC)
    return _optimiser().run(ev), ev.evaluations


def _same(a, b) -> None:
    assert a.f == b.f and np.array_equal(a.x, b.x) and a.evaluations == b.evaluations
    assert [(h.best_f, h.best_x, h.mean_f, h.evaluations) for h in a.history] == \
        [(h.best_f, h.best_x, h.mean_f, h.evaluations) for h in b.history]  # every cycle, bit for bit


def test_dask_by_address_equals_the_local_run_and_the_job_travels_once(cluster, local_result):
    from distributed import Client
    local, n_local = local_result
    with Client(cluster.address, set_as_default=False) as client:
        loads0, dumps0 = client.run(lambda: ModelJob.loads), ModelJob.dumps
        ev = ModelEvaluator(NAMES, SPEC, dask=cluster.address)  # by address, as --dask does
        t0 = time.perf_counter()
        res = _optimiser().run(ev)
        wall = time.perf_counter() - t0
        batches = ev._dask.batches
        ev.close()
        loads = client.run(lambda: ModelJob.loads)
        sent = ModelJob.dumps - dumps0
    _same(res, local)
    assert ev.evaluations == n_local and ev.lost == []
    # the tuner pickled the job once (the scatter), though every batch sent each worker a chunk; each
    # worker unpickled it once (twice at most: once in a loaded suite run the scheduler's replication
    # delivered a second copy to one worker)
    got = {w: loads[w] - loads0.get(w, 0) for w in loads}
    assert sent == 1 and len(got) == 2 and all(1 <= n <= 2 for n in got.values()), (sent, got)
    assert batches >= 5
    print(f'\nDask (2 workers) {ev.evaluations} episodes in {wall:.1f} s, {batches} batches, '
          f'job sent {sent}x, loads per worker: {sorted(got.values())}')


def test_tools_ehss_tune_dask_writes_the_same_results_as_the_local_run(cluster, tmp_path, capsys):
    """`tools/ehss tune --dask tcp://HOST:PORT` (the CLI's code, in-process) against the local CLI run."""
    sys.path.insert(0, str(Path(__file__).resolve().parents[1] / 'tools'))
    from ehss_cli.main import main
    args = ['tune', '--colony', '10', '--cycles', '2', '--duration', '5', '--seed', '3', '--quiet']
    assert main([*args, '--out', str(tmp_path / 'local')]) == 0
    assert main([*args, '--out', str(tmp_path / 'dask'), '--dask', cluster.address]) == 0
    out = capsys.readouterr().out
    assert f'Dask at {cluster.address}' in out
    a, b = (json.loads((tmp_path / d / 'history.json').read_text()) for d in ('local', 'dask'))
    assert a == b
    assert (tmp_path / 'local' / 'params.yaml').read_text() == (tmp_path / 'dask' / 'params.yaml').read_text()


def test_unreachable_scheduler_is_a_clear_error():
    t0 = time.monotonic()
    with pytest.raises(EpisodeError, match='cannot reach the Dask scheduler at tcp://127.0.0.1:9'):
        ModelEvaluator(NAMES, SPEC, dask='tcp://127.0.0.1:9', dask_timeout=2.0)
    assert time.monotonic() - t0 < 30


def _kill_while_busy(client, victims: dict[str, int], after_batches, done: threading.Event) -> dict:
    """Background: SIGKILL the first of ``victims`` (address -> pid) seen holding a chunk once the first
    batch has run (``seen['victim']`` is its address).  Any worker of the list will do, and every later
    batch is a chance: on a noisy machine one chosen worker was not caught busy in the last batches."""
    seen = {}

    def run() -> None:
        while not done.is_set():
            if after_batches() >= 1:
                try:
                    busy = client.processing(workers=list(victims))
                except Exception:  # noqa: BLE001 - a worker is going away
                    busy = {}
                for addr, tasks in busy.items():
                    if tasks and addr in victims:
                        os.kill(victims[addr], signal.SIGKILL)
                        seen['victim'], seen['killed_during'] = addr, list(tasks)
                        return
            time.sleep(0.003)
    t = threading.Thread(target=run, daemon=True)
    t.start()
    seen['thread'] = t
    return seen


def test_a_worker_killed_mid_run_costs_nothing_and_is_reported(cluster, local_result):
    from distributed import Client
    local, _ = local_result
    with Client(cluster.address, set_as_default=False) as client:
        pids = client.run(os.getpid)
        ev = ModelEvaluator(NAMES, SPEC, dask=cluster.address, log=print)
        done = threading.Event()
        seen = _kill_while_busy(client, pids, lambda: ev._dask.batches, done)
        try:
            res = _optimiser().run(ev)
        finally:
            done.set()
            seen['thread'].join(5)
            ev.close()
    assert seen.get('killed_during'), 'no worker was ever caught holding a chunk'
    victim = seen['victim']
    _same(res, local)  # the killed worker's chunk was recomputed on the other: same bits
    assert len(ev.lost) == 1 and victim in ev.lost[0] and 'left the cluster' in ev.lost[0], ev.lost
    print(f'\nkilled {victim} while it scored {seen["killed_during"]}; reported: {ev.lost[0]}')


def test_with_no_worker_left_the_chunks_are_scored_in_process(cluster, local_result):
    """The last worker killed mid-run: after no_worker_timeout the rest is scored here, same result."""
    from distributed import Client
    local, _ = local_result
    with Client(cluster.address, set_as_default=False) as client:
        pids = client.run(os.getpid)
        assert len(pids) == 1  # the previous test killed the other one
        (last, pid), = pids.items()
        ev = ModelEvaluator(NAMES, SPEC, dask=cluster.address, log=print)
        ev._dask.no_worker_timeout = 1.0
        done = threading.Event()
        seen = _kill_while_busy(client, {last: pid}, lambda: ev._dask.batches, done)
        try:
            res = _optimiser().run(ev)
        finally:
            done.set()
            seen['thread'].join(5)
            ev.close()
    assert seen.get('killed_during')
    _same(res, local)
    assert any('scored in-process' in n for n in ev.lost) and any(last in n for n in ev.lost), ev.lost


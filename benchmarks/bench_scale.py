#!/usr/bin/env python3
"""Benchmark: tuning scaled out -- the model evaluator on Dask, HIL episodes on one and two rigs.

Figures (medians of ``--repeats``; every baseline measured in the same run, on this machine with the core
count it reports):
- model evaluator: wall time of the same ABC tune (colony 50, ``--cycles`` cycles, the paper's 20 s
  episodes) on a Dask cluster of a scheduler and two single-threaded workers (separate ``dask`` processes
  on 127.0.0.1) next to the in-process run (numba threads over the cores); the two results must be equal
  bit for bit (reported).
- HIL: a batch of ``--episodes`` lockstep episodes of ``--duration`` s through ``ehss_tuner.hil``
  (the tuner's own evaluator) on one rig and spread over two rigs: episodes/s and lockstep steps/s, two
  rigs against one (the objectives must agree bit for bit); and the lockstep rate of one rig while the
  tuner collects its episode, next to the raw rclpy ping-pong of the same messages between two processes
  (``bench_plant``'s pinger; best of executor and wait-set pinger) -- target ratio >= 0.9.
- HIL, in one run, the same episodes (objectives compared bit for bit) and the raw ping-pong interleaved
  in every repeat: (a) one rig of plant + controller processes over DDS against the ping-pong (target
  ratio >= 0.9); (b) one composed rig (``ehss_controller rig``: plant and controller in one process,
  target >= 20,000 lockstep steps/s); (c) two composed rigs against one. Also the rig processes' CPU per
  step (/proc; survives load better than wall time); (d) the plant and controller nodes composed inside
  the evaluator's own process (``hil_rig: in_process``), target >= 20,000 lockstep steps/s.
- ``--skip dask`` keeps the previous result's Dask figures (marked with their run's date).

    benchmarks/bench_scale.py            # ~3 min on the 2-vCPU VM
    benchmarks/bench_scale.py --quick    # 1 repeat, smaller

Writes benchmarks/results/scale.json.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import signal
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from ehss_lab import runtime
from ehss_lab.bench import Run, figure, figure_table, median

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / 'tools'))

NAMES = ['lambda', 'gamma1']
LOWER, UPPER = [9.0, 1e-10], [16.0, 1e-7]


# ------------------------------------------------------------------------------------------ Dask
def _dask_cluster(folder: Path, workers: int) -> tuple[str, list]:
    """A scheduler and ``workers`` single-threaded workers as separate processes; (address, processes)."""
    exe = str(Path(sys.executable).parent / 'dask')
    sfile = folder / 'scheduler.json'
    argv = [exe, 'scheduler', '--host', '127.0.0.1', '--port', '0', '--no-dashboard', '--scheduler-file',
            str(sfile), '--idle-timeout', '900']
    procs = [runtime.ManagedProcess(argv, runtime.ros_env(), folder / 'scheduler.log', 1800,
                                    name='dask-scheduler')]
    end = time.monotonic() + 60
    while not sfile.exists() and time.monotonic() < end:
        time.sleep(0.1)
    addr = json.loads(sfile.read_text())['address']
    for i in range(workers):
        argv = [exe, 'worker', addr, '--nthreads', '1', '--no-nanny', '--no-dashboard', '--host', '127.0.0.1',
                '--death-timeout', '60']
        procs.append(runtime.ManagedProcess(argv, runtime.ros_env(), folder / f'worker{i}.log', 1800,
                                            name=f'dask-worker{i}'))
    from distributed import Client
    with Client(addr, timeout=60, set_as_default=False) as c:
        c.wait_for_workers(workers, timeout=120)
    return addr, procs


def _tune(dask, cycles: int) -> tuple[float, float, object]:
    """(wall s, CPU s of this process, result) of the model tune, in-process (dask None) or on Dask."""
    from ehss_controller.closed_loop import paper_step_plant
    from ehss_tuner.abc import ABC
    from ehss_tuner.episodes import EpisodeSpec
    from ehss_tuner.evaluators import ModelEvaluator
    ev = ModelEvaluator(NAMES, EpisodeSpec(plant=paper_step_plant(), duration=20.0, seed=0), dask=dask)
    ev(np.array([[13.5585, 1e-10]]))  # JIT / cache load and (Dask) the job's first trip, not timed
    opt = ABC(LOWER, UPPER, seed=1, colony_size=50, max_cycles=cycles, log_scale=[False, True])
    t, c = time.perf_counter(), time.process_time()
    res = opt.run(ev)
    wall, cpu = time.perf_counter() - t, time.process_time() - c
    ev.close()
    return wall, cpu, res


def bench_dask(reps: int, cycles: int) -> tuple[list[dict], dict]:
    folder = Path(tempfile.mkdtemp(prefix='bench-scale-dask-'))
    addr, procs = _dask_cluster(folder, 2)
    local, dask, same = [], [], []
    try:
        for r in range(reps):
            print(f'repeat {r + 1}/{reps}: model tune in-process and on Dask ({cycles} cycles)', flush=True)
            wl, _, rl = _tune(None, cycles)
            wd, _, rd = _tune(addr, cycles)
            local.append(wl)
            dask.append(wd)
            same.append(bool(rl.f == rd.f and np.array_equal(rl.x, rd.x) and rl.history == rd.history))
            print(f'  in-process {wl:.2f} s, Dask {wd:.2f} s, same result: {same[-1]} '
                  f'({rl.evaluations} episodes)', flush=True)
    finally:
        runtime.stop_all(reversed(procs))
    fig = [figure(f'model tune wall time on Dask, 2 single-thread workers ({cycles} cycles, colony 50, 20 s)',
                  None, 's', f'in-process, numba threads over {os.cpu_count()} cores', None, repeats=reps,
                  samples=dask, baseline_samples=local)]
    return fig, {'same_result_bit_for_bit': same, 'episodes': rl.evaluations, 'cycles': cycles,
                 'dask_workers': 2, 'dask_threads_per_worker': 1}


# ------------------------------------------------------------------------------------------ rigs
def _cpu_s(pids: list[int]) -> float:
    """User + system CPU seconds of the processes ``pids`` so far (/proc)."""
    tick = os.sysconf('SC_CLK_TCK')
    total = 0.0
    for pid in pids:
        try:
            f = Path(f'/proc/{pid}/stat').read_text().rsplit(')', 1)[1].split()
            total += (int(f[11]) + int(f[12])) / tick
        except (OSError, IndexError, ValueError):
            pass
    return total


def _hil_batch(context, spaces: list[str], X: np.ndarray, duration: float, pids: list[int],
               in_process: bool = False) -> dict:
    from ehss_tuner.episodes import EpisodeSpec
    from ehss_tuner.hil import HilEvaluator
    ev = HilEvaluator(NAMES, EpisodeSpec(duration=duration, seed=0), rigs=spaces, context=context,
                      timeout=20.0, in_process=in_process)
    try:
        ev.open(wait=60.0)
        ev(X[:len(spaces)])  # each rig's first episode loads the controller's JIT cache: not timed
        t, c = time.perf_counter(), _cpu_s(pids)
        obj = ev(X)
        wall, cpu = time.perf_counter() - t, _cpu_s(pids) - c
        rows = ev.rows
        # the same rig, the collector idle (an in-process rig has no collector)
        alone = math.nan if in_process else ev.rigs[0].step_rate(int(round(duration * 1000)))
    finally:
        ev.close()
    steps = sum(int(r['steps']) for r in rows)
    return {'wall_s': wall, 'episodes_per_s': len(rows) / wall, 'steps_per_s': steps / wall,
            'lockstep_steps_per_s': median(int(r['steps']) / r['lockstep_s'] for r in rows),
            'collector_cpu_percent': median(100 * r['collect_cpu_s'] / r['lockstep_s'] for r in rows),
            'rig_cpu_us_per_step': 1e6 * cpu / steps, 'rig_alone_steps_per_s': alone,
            'per_rig': {ns: sum(r['rig'] == ns for r in rows) for ns in spaces},
            'objectives': [float(v) for v in obj], 'failed': list(ev.errors), 'lost': list(ev.lost)}


def _ping(duration: float) -> float:
    import plant_node_cost
    return max(plant_node_cost.run_raw_pingpong(duration, style).get('rate_hz', float('nan'))
               for style in ('executor', 'waitset'))


def _start(logs: Path) -> tuple[dict, list]:
    """One plant + controller rig and two composed rigs; ({kind: (namespaces, pids)}, processes)."""
    from ehss_cli.tune import start_rigs
    sep, p1 = start_rigs(1, prefix='/bench_sep', log_dir=logs, composed=False)
    try:
        cmp_, p2 = start_rigs(2, prefix='/bench_cmp', log_dir=logs, composed=True)
    except BaseException:
        runtime.stop_all(p1)
        raise
    kinds = {'separate': (sep, [p.pid for p in p1]), 'composed': (cmp_, [p.pid for p in p2[:1]]),
             'composed2': (cmp_, [p.pid for p in p2]),
             'in_process': (['/bench_inproc'], [os.getpid()])}  # nodes composed inside this process
    return kinds, p1 + p2


def _rig_figures(runs: dict, ping: list[float], reps: int, episodes: int, duration: float) -> list[dict]:
    col = {k: [r['lockstep_steps_per_s'] for r in v] for k, v in runs.items()}
    return [
        figure('(a) HIL lockstep steps/s of one rig during its episodes (plant + controller processes)', None,
               'steps/s', 'raw rclpy ping-pong of PlantState/ValveCommand, two processes (best of executor / '
               'wait-set), same run, interleaved', None, repeats=reps, target='ratio >= 0.9', better='higher',
               samples=col['separate'], baseline_samples=ping),
        figure('(a) plant + controller rig while the tuner collects its episode', None, 'steps/s',
               'the same rig running the same number of steps, the collector idle', None, repeats=reps,
               better='higher', samples=col['separate'],
               baseline_samples=[r['rig_alone_steps_per_s'] for r in runs['separate']]),
        figure('(b) HIL lockstep steps/s of one composed rig (ehss_controller rig) during its episodes', None,
               'steps/s', 'the plant + controller rig, same episodes, same run', None, repeats=reps,
               target='value >= 20000', better='higher', samples=col['composed'],
               baseline_samples=col['separate']),
        figure('(b) rig CPU per lockstep step, composed', None, 'us/step', 'plant + controller processes',
               None, repeats=reps, samples=[r['rig_cpu_us_per_step'] for r in runs['composed']],
               baseline_samples=[r['rig_cpu_us_per_step'] for r in runs['separate']]),
        figure("(d) HIL lockstep steps/s, plant + controller nodes composed in the tuner's process "
               '(hil_rig in_process)', None, 'steps/s', 'one composed rig process, same episodes, same run',
               None, repeats=reps, target='value >= 20000', better='higher', samples=col['in_process'],
               baseline_samples=col['composed']),
        figure("(d) tuner's process CPU per lockstep step, in-process rig", None, 'us/step',
               'one composed rig process', None, repeats=reps,
               samples=[r['rig_cpu_us_per_step'] for r in runs['in_process']],
               baseline_samples=[r['rig_cpu_us_per_step'] for r in runs['composed']]),
        figure(f'(c) HIL episodes/s on 2 composed rigs ({episodes} episodes of {duration:g} s, '
               f'{os.cpu_count()} cores)', None, 'episodes/s', 'the same batch on 1 composed rig', None,
               repeats=reps, better='higher', samples=[r['episodes_per_s'] for r in runs['composed2']],
               baseline_samples=[r['episodes_per_s'] for r in runs['composed']]),
        figure('(c) HIL lockstep steps/s, 2 composed rigs together', None, 'steps/s',
               'the same batch on 1 composed rig', None, repeats=reps, better='higher',
               samples=[r['steps_per_s'] for r in runs['composed2']],
               baseline_samples=[r['steps_per_s'] for r in runs['composed']]),
    ]


def bench_rigs(reps: int, episodes: int, duration: float) -> tuple[list[dict], dict]:
    """The same batch of episodes on a plant + controller rig, one composed rig and two composed rigs, and
    the raw ping-pong, interleaved in every repeat (so all see the same load)."""
    import rclpy

    from ehss_cli.tune import wait_rigs
    logs = Path(tempfile.mkdtemp(prefix='bench-scale-rigs-'))
    kinds, procs = _start(logs)
    context = rclpy.Context()
    rclpy.init(context=context)
    rng = np.random.default_rng(0)
    X = np.c_[rng.uniform(9.0, 16.0, episodes), 10 ** rng.uniform(-10, -7, episodes)]
    runs = {k: [] for k in kinds}
    ping = []
    try:
        missing = wait_rigs(context, sorted({ns for k, (spaces, _) in kinds.items() if k != 'in_process'
                                             for ns in spaces}), timeout=120.0)
        if missing:
            raise RuntimeError(f'rigs {missing} did not come up (logs in {logs})')
        for r in range(reps):
            print(f'repeat {r + 1}/{reps}: raw ping-pong, then {episodes} HIL episodes of {duration:g} s on '
                  'each rig kind', flush=True)
            ping.append(_ping(2.0))  # the rigs are paused meanwhile
            for kind, (spaces, pids) in kinds.items():
                runs[kind].append(_hil_batch(context, spaces[:1] if kind == 'composed' else spaces, X,
                                             duration, pids, in_process=kind == 'in_process'))
            print(f'  ping-pong {ping[-1]:.0f}/s; ' + '; '.join(
                f'{k} {v[-1]["lockstep_steps_per_s"]:.0f} steps/s ({v[-1]["episodes_per_s"]:.2f} episodes/s, '
                f'{v[-1]["rig_cpu_us_per_step"]:.0f} us CPU/step)' for k, v in runs.items()), flush=True)
    finally:
        rclpy.try_shutdown(context=context)
        runtime.stop_all(reversed(procs))
    ref = runs['separate']
    same = {k: [a['objectives'] == b['objectives'] for a, b in zip(ref, v, strict=True)]
            for k, v in runs.items() if k != 'separate'}
    return _rig_figures(runs, ping, reps, episodes, duration), {
        'kinds': {'separate': 'plant + controller processes (/bench_sep1)',
                  'composed': 'one ehss_controller rig process (/bench_cmp1)',
                  'composed2': 'two ehss_controller rig processes (/bench_cmp1, /bench_cmp2)',
                  'in_process': "plant + controller nodes composed in the evaluator's process "
                                '(ehss_tuner.inprocess; no DDS in the loop)'},
        'episodes': episodes, 'duration_s': duration, 'runs': runs, 'ping_pong_hz': ping,
        'equal_to_separate_bit_for_bit': same}


def _carry(out: str, key: str, prefix: str) -> tuple[list[dict], dict | None]:
    """Figures (names starting with ``prefix``) and details[key] of the previous result file, for a part
    left out of this run; marked with that run's date."""
    try:
        old = json.loads(Path(out).read_text())
    except (OSError, ValueError):
        return [], None
    figs = [{**f, 'from_run': old.get('date')} for f in old.get('figures', [])
            if f['figure'].startswith(prefix)]
    det = old.get('details', {}).get(key)
    return figs, (None if det is None else {**det, 'from_run': det.get('from_run', old.get('date'))})


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument('--quick', action='store_true', help='1 repeat, fewer cycles and episodes')
    ap.add_argument('--repeats', type=int, default=None, help='repeats of each figure (default 3, quick 1)')
    ap.add_argument('--cycles', type=int, default=None, help='ABC cycles of the model tune (default 10)')
    ap.add_argument('--episodes', type=int, default=None, help='HIL episodes per batch (default 8)')
    ap.add_argument('--duration', type=float, default=2.0, help='HIL episode length [s]')
    ap.add_argument('--skip', choices=('dask', 'rigs'), action='append', default=[], help='leave a part out')
    ap.add_argument('--out', default=str(ROOT / 'benchmarks' / 'results' / 'scale.json'))
    args = ap.parse_args(argv)
    signal.signal(signal.SIGTERM, lambda *_: sys.exit(143))  # SIGTERM: stop the started processes too
    runtime.apply_containment()
    domain = runtime.use_run_domain()  # held until this process exits
    print(f'ROS_DOMAIN_ID {domain.domain_id} ({domain.source}), {os.cpu_count()} cores', flush=True)
    reps = args.repeats or (1 if args.quick else 3)
    run = Run('scale', args.out)
    figures, details = [], {}
    if 'dask' not in args.skip:
        f, details['dask'] = bench_dask(reps, args.cycles or (3 if args.quick else 10))
        figures += f
    else:  # keep the previous run's Dask figures, marked with their date
        f, d = _carry(args.out, 'dask', 'model tune wall time on Dask')
        figures += f
        if d is not None:
            details['dask'] = d
    if 'rigs' not in args.skip:
        f, details['rigs'] = bench_rigs(reps, args.episodes or (4 if args.quick else 8), args.duration)
        figures += f
    print('\n' + figure_table(figures))
    run.write({'figures': figures, 'details': details, 'repeats': reps})
    return 0


if __name__ == '__main__':
    sys.exit(main())

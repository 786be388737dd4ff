#!/usr/bin/env python3
"""Benchmark: the EHSS plant (model kernel and plant node) against baselines measured in the same run.

Figures (medians over repeats; each ROS measurement in fresh processes, interleaved with its baseline):
- realtime period error p50/p99/max [us] and CPU [% of one core] of the plant node at 1 kHz with a trivial
  controller answering in another process, next to a bare rclpy 1 kHz timer and a bare hand-written
  absolute-deadline loop (no ROS work); also with SCHED_FIFO + 100 us busy-wait + 1 ns timer slack
  next to the bare loop with the same settings.
- lockstep cycles/s: plant node + trivial controller (two processes) next to a raw rclpy ping-pong of the
  same messages between two processes (pinger with an executor, and with a hand wait-set loop).
- two nodes in one process (plant + trivial controller on one EventsExecutor) steps/s, next to a raw
  ping-pong of two trivial nodes on the same executor.
- model kernel (the price of accuracy): 20 s PID episode (product kernel vs the previous 3-sub-step RK4
  on the same model, vs solve_ivp DOP853 rtol 1e-10, batch of 64, node path), the paper's backstepping at
  Table 2's optimum (bang-bang at 10 mA: closed-loop episode, and its commands replayed through the plant
  kernel and the RK4 baseline), bang-bang at the valve's rated current every tick, and a tick that spends
  its whole step budget (kernel and node path; target <= 50 us). Single-thread figures are process CPU
  time (robust on a shared VM); parallel ones wall time.

    benchmarks/bench_plant.py                 # 3 repeats (~4 min on a quiet 2 vCPU VM)
    benchmarks/bench_plant.py --quick         # 1 repeat, shorter runs
    benchmarks/bench_plant.py --kernel-only   # the kernel figures only (no ROS), merged into the result file

Needs the ehss environment (``. ./ehss-env.sh``). Writes benchmarks/results/plant.json.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

from plant_kernel_accuracy import _paper_commands, relief_candidates, tolerance_candidates
from plant_kernel_speed import bench_kernel, kernel_figures
from plant_node_cost import run_child, run_plant_lockstep, run_plant_realtime, run_raw_pingpong

from ehss_lab import runtime
from ehss_lab.bench import figure, figure_table, median_of

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / 'ros2_ws' / 'src' / 'ehss_plant'))


def kernel_only(args: argparse.Namespace) -> int:
    """Run ``bench_kernel`` and replace the kernel figures of an existing result file (the ROS figures and
    their date stay; the kernel's own date and machine are recorded beside them)."""
    reps = args.repeats or (1 if args.quick else 3)
    load_start = os.getloadavg()
    kn = bench_kernel(reps, args.quick)
    if not args.quick:
        print('cost candidates (relief sizings, tolerances) ...', flush=True)
        kn['candidates'] = {'relief': relief_candidates(),
                            'tolerance': tolerance_candidates(_paper_commands())}
    fig = kernel_figures(kn, reps)
    print(figure_table(fig))
    out = Path(args.out)
    data = json.loads(out.read_text()) if out.is_file() else {'name': 'plant', 'figures': []}
    names = {f['figure'] for f in fig}
    old = [f for f in data.get('figures', [])
           if f['figure'] not in names and not f['figure'].startswith('20 s ')]
    data['figures'] = old + fig
    data.pop('episodes', None)
    data.update({'kernel': kn, 'kernel_repeats': reps,
                 'kernel_date': time.strftime('%Y-%m-%dT%H:%M:%SZ', time.gmtime()),
                 'kernel_machine': runtime.machine(load_start)})
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(data, indent=1, default=float) + '\n')
    print(f'wrote {out}')
    return 0


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument('--quick', action='store_true', help='1 repeat, shorter runs')
    ap.add_argument('--repeats', type=int, default=None)
    ap.add_argument('--out', default=str(ROOT / 'benchmarks' / 'results' / 'plant.json'))
    ap.add_argument('--kernel-only', action='store_true',
                    help='only the model-kernel figures (no ROS processes): replaces them in --out, '
                         'keeps the rest')
    args = ap.parse_args(argv)
    if args.kernel_only:
        return kernel_only(args)
    runtime.apply_containment()
    domain = runtime.use_run_domain()  # held until this process exits
    print(f'ROS_DOMAIN_ID {domain.domain_id} ({domain.source})', flush=True)
    reps = args.repeats or (1 if args.quick else 3)
    rt_d = 2.0 if args.quick else 3.0
    ls_d = 1.5 if args.quick else 2.0
    t0 = time.monotonic()
    load_start = os.getloadavg()
    fifo_args = ['-p', 'rt_sched_fifo:=true', '-p', 'rt_busy_wait_us:=100', '-p', 'rt_timer_slack_ns:=1']
    raw: dict[str, list[dict]] = {k: [] for k in (
        'rt_bare', 'rt_timer', 'rt_plant', 'rt_bare_fifo', 'rt_plant_fifo', 'ls_raw_exec', 'ls_raw_waitset',
        'ls_plant', 'inproc_raw', 'inproc_plant', 'inproc_plant_min')}
    for r in range(reps):
        print(f'repeat {r + 1}/{reps}: realtime', flush=True)
        raw['rt_bare'].append(run_child('rt-bare', duration=rt_d, fifo=False, busy_us=0, slack_ns=0))
        raw['rt_timer'].append(run_child('rt-timer', duration=rt_d))
        raw['rt_plant'].append(run_plant_realtime(rt_d, []))
        raw['rt_bare_fifo'].append(run_child('rt-bare', duration=rt_d, fifo=True, busy_us=100, slack_ns=1))
        raw['rt_plant_fifo'].append(run_plant_realtime(rt_d, fifo_args))
        print(f'repeat {r + 1}/{reps}: lockstep', flush=True)
        raw['ls_raw_exec'].append(run_raw_pingpong(ls_d, 'executor'))
        raw['ls_raw_waitset'].append(run_raw_pingpong(ls_d, 'waitset'))
        raw['ls_plant'].append(run_plant_lockstep(ls_d))
        raw['inproc_raw'].append(run_child('inproc', duration=ls_d, what='raw'))
        raw['inproc_plant'].append(run_child('inproc', duration=ls_d, what='plant'))
        raw['inproc_plant_min'].append(run_child('inproc', duration=ls_d, what='plant', minimal=True))
    print('kernel', flush=True)
    kn = bench_kernel(reps, args.quick)

    keys = ('p50_us', 'p99_us', 'max_us', 'cpu_percent', 'rate_hz')
    m = {k: {f: median_of(v, f) for f in keys} for k, v in raw.items()}
    fig = []

    def add(name, value, unit, baseline_name, baseline, target=None, better='lower'):
        fig.append(figure(name, value, unit, baseline_name, baseline, repeats=reps, target=target,
                          better=better))

    add('realtime p99 period error (plant node, SCHED_OTHER)', m['rt_plant']['p99_us'], 'us',
        'bare hand-written deadline loop', m['rt_bare']['p99_us'], 'ratio <= 1.1')
    add('realtime p99 period error (plant node, SCHED_OTHER) vs rclpy timer', m['rt_plant']['p99_us'], 'us',
        'bare rclpy 1 kHz timer (SingleThreadedExecutor)', m['rt_timer']['p99_us'])
    add('realtime p50 period error (plant node)', m['rt_plant']['p50_us'], 'us', 'bare deadline loop',
        m['rt_bare']['p50_us'])
    add('realtime max period error (plant node)', m['rt_plant']['max_us'], 'us', 'bare deadline loop',
        m['rt_bare']['max_us'])
    add('realtime CPU (plant node)', m['rt_plant']['cpu_percent'], '% of a core', 'bare rclpy 1 kHz timer',
        m['rt_timer']['cpu_percent'])
    add('realtime p99 period error (plant node, SCHED_FIFO+busy-wait 100us+slack 1ns)',
        m['rt_plant_fifo']['p99_us'], 'us', 'bare deadline loop, same settings', m['rt_bare_fifo']['p99_us'],
        'value <= 100')
    add('realtime CPU (plant node, SCHED_FIFO)', m['rt_plant_fifo']['cpu_percent'], '% of a core',
        'bare deadline loop, same settings', m['rt_bare_fifo']['cpu_percent'])
    add('realtime achieved rate (plant node)', m['rt_plant']['rate_hz'], 'Hz', 'nominal', 1000.0,
        better='closer')
    best_raw = max(m['ls_raw_exec']['rate_hz'], m['ls_raw_waitset']['rate_hz'])
    add('lockstep cycles/s, two processes (plant node + trivial controller)', m['ls_plant']['rate_hz'],
        'cycles/s', 'raw rclpy ping-pong, best of executor / wait-set pinger', best_raw, 'ratio >= 0.9',
        better='higher')
    add('lockstep cycles/s vs raw ping-pong with executor pinger', m['ls_plant']['rate_hz'], 'cycles/s',
        'raw rclpy ping-pong (SingleThreadedExecutor pinger)', m['ls_raw_exec']['rate_hz'], better='higher')
    add('lockstep cycles/s vs raw ping-pong with wait-set pinger', m['ls_plant']['rate_hz'], 'cycles/s',
        'raw rclpy ping-pong (hand wait-set pinger)', m['ls_raw_waitset']['rate_hz'], better='higher')
    add('two nodes in one process (plant + controller, EventsExecutor)', m['inproc_plant']['rate_hz'],
        'steps/s', 'raw in-process ping-pong, same executor and spin', m['inproc_raw']['rate_hz'],
        'value >= 20000', better='higher')
    add('two nodes in one process, plant_state only (no /clock, joint_states)',
        m['inproc_plant_min']['rate_hz'], 'steps/s', 'raw in-process ping-pong, same executor and spin',
        m['inproc_raw']['rate_hz'], 'value >= 20000', better='higher')
    fig += kernel_figures(kn, reps)

    elapsed = time.monotonic() - t0
    print()
    print(figure_table(fig))
    print(f'\nbench time {elapsed:.0f} s')
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps({
        'name': 'plant', 'date': time.strftime('%Y-%m-%dT%H:%M:%SZ', time.gmtime()),
        'machine': runtime.machine(load_start),
        'repeats': reps, 'durations_s': {'realtime': rt_d, 'lockstep': ls_d}, 'figures': fig,
        'medians': m, 'kernel': kn, 'raw': raw, 'elapsed_s': elapsed,
    }, indent=1, default=float) + '\n')
    print(f'wrote {out}')
    return 0


if __name__ == '__main__':
    sys.exit(main())

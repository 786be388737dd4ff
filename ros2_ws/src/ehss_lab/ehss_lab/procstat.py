"""Per-thread CPU and wake-up breakdown of running processes, from ``/proc`` (pure: no rclpy, Linux only).

``snapshot(pid)`` reads every thread of a process (``/proc/PID/task/TID/{comm,stat,schedstat,status}``):
user and system CPU (clock ticks), time on the CPU and waiting on a run queue (schedstat, ns), time slices,
voluntary context switches (the thread went to sleep: each one is a later wake-up) and non-voluntary ones
(preempted). ``breakdown(before, after, wall_s, ticks)`` turns two snapshots per process into per-thread
figures grouped by thread name (``comm``, digits folded to ``#`` so that Fast DDS's per-port thread names
of different runs agree): % of a core, µs on the CPU per tick, wake-ups and preemptions per tick.
Threads that started between the snapshots count from zero; threads that ended are left out (their
time is in neither snapshot's sum: ``ended_threads`` says how many).
"""

from __future__ import annotations

import os
import re
from dataclasses import dataclass

_CLK_TCK = os.sysconf('SC_CLK_TCK') if hasattr(os, 'sysconf') else 100


@dataclass(frozen=True)
class ThreadSample:
    """One thread's counters at one instant."""

    comm: str
    cpu_s: float        #: utime + stime [s] (clock-tick resolution)
    run_ns: int         #: schedstat: time on the CPU [ns]
    wait_ns: int        #: schedstat: time runnable, waiting for a CPU [ns]
    slices: int         #: schedstat: time slices run
    voluntary: int      #: voluntary context switches (went to sleep / blocked)
    nonvoluntary: int   #: non-voluntary context switches (preempted)


def _read(path: str) -> str:
    with open(path) as fh:
        return fh.read()


def thread_sample(pid: int, tid: int) -> ThreadSample | None:
    """The counters of thread ``tid`` of ``pid`` (None once it has ended)."""
    base = f'/proc/{pid}/task/{tid}'
    try:
        comm = _read(f'{base}/comm').strip()
        stat = _read(f'{base}/stat')
        sched = _read(f'{base}/schedstat').split()
        status = _read(f'{base}/status')
    except (FileNotFoundError, ProcessLookupError, PermissionError):
        return None
    fields = stat[stat.rindex(')') + 2:].split()   # after "pid (comm) ": state is fields[0]
    utime, stime = int(fields[11]), int(fields[12])
    vol = nonvol = 0
    for line in status.splitlines():
        if line.startswith('voluntary_ctxt_switches:'):
            vol = int(line.split()[1])
        elif line.startswith('nonvoluntary_ctxt_switches:'):
            nonvol = int(line.split()[1])
    return ThreadSample(comm=comm, cpu_s=(utime + stime) / _CLK_TCK, run_ns=int(sched[0]),
                        wait_ns=int(sched[1]), slices=int(sched[2]), voluntary=vol, nonvoluntary=nonvol)


def snapshot(pid: int) -> dict[int, ThreadSample]:
    """Every thread of ``pid`` by thread id (empty when the process is gone)."""
    try:
        tids = [int(t) for t in os.listdir(f'/proc/{pid}/task')]
    except (FileNotFoundError, ProcessLookupError, PermissionError):
        return {}
    out = {}
    for tid in tids:
        s = thread_sample(pid, tid)
        if s is not None:
            out[tid] = s
    return out


def thread_group(comm: str) -> str:
    """The name threads are grouped by: ``comm`` with every run of digits as ``#``."""
    return re.sub(r'\d+', '#', comm)


def breakdown(before: dict[int, ThreadSample], after: dict[int, ThreadSample], wall_s: float,
              ticks: int) -> dict:
    """Per thread group of one process between two snapshots: threads, % of a core (schedstat run time),
    µs on the CPU, µs waiting for a CPU, wake-ups (voluntary switches) and preemptions per tick; and the
    process total."""
    zero = ThreadSample('', 0.0, 0, 0, 0, 0, 0)
    groups: dict[str, dict] = {}
    for tid, a in after.items():
        b = before.get(tid, zero)
        g = groups.setdefault(thread_group(a.comm), {'threads': 0, 'run_ns': 0, 'wait_ns': 0, 'voluntary': 0,
                                                     'nonvoluntary': 0, 'slices': 0, 'cpu_s': 0.0})
        g['threads'] += 1
        g['run_ns'] += a.run_ns - b.run_ns
        g['wait_ns'] += a.wait_ns - b.wait_ns
        g['voluntary'] += a.voluntary - b.voluntary
        g['nonvoluntary'] += a.nonvoluntary - b.nonvoluntary
        g['slices'] += a.slices - b.slices
        g['cpu_s'] += a.cpu_s - b.cpu_s
    ticks = max(int(ticks), 1)

    def figures(g: dict) -> dict:
        return {'threads': g['threads'],
                'cpu_percent': 100.0 * g['run_ns'] * 1e-9 / wall_s if wall_s > 0 else None,
                'cpu_us_per_tick': g['run_ns'] * 1e-3 / ticks,
                'runqueue_wait_us_per_tick': g['wait_ns'] * 1e-3 / ticks,
                'wakeups_per_tick': g['voluntary'] / ticks,
                'preemptions_per_tick': g['nonvoluntary'] / ticks,
                'stat_cpu_percent': 100.0 * g['cpu_s'] / wall_s if wall_s > 0 else None}

    total = {k: sum(g[k] for g in groups.values()) for k in ('threads', 'run_ns', 'wait_ns', 'voluntary',
                                                              'nonvoluntary', 'slices', 'cpu_s')}
    rows = {name: figures(g) for name, g in sorted(groups.items(), key=lambda kv: -kv[1]['run_ns'])}
    return {'threads': rows, 'total': figures(total),
            'ended_threads': sum(1 for tid in before if tid not in after)}


def snapshot_all(pids: dict[str, int]) -> dict[str, dict[int, ThreadSample]]:
    """``snapshot`` of each named process."""
    return {name: snapshot(pid) for name, pid in pids.items()}


def breakdown_all(before: dict[str, dict], after: dict[str, dict], wall_s: float, ticks: int) -> dict:
    """``breakdown`` of each process present in both snapshots, by name."""
    return {name: breakdown(before[name], after[name], wall_s, ticks)
            for name in before if name in after and after[name]}


def table(per_process: dict, min_percent: float = 0.5) -> str:
    """A markdown table of ``breakdown_all``'s result (thread groups under ``min_percent`` folded)."""
    lines = ['| process | thread | n | CPU % | CPU us/tick | run-queue wait us/tick | wake-ups/tick | '
             'preempted/tick |', '|---|---|---|---|---|---|---|---|']

    def row(proc: str, name: str, f: dict) -> str:
        return (f"| {proc} | {name} | {f['threads']} | {f['cpu_percent']:.1f} | {f['cpu_us_per_tick']:.1f} | "
                f"{f['runqueue_wait_us_per_tick']:.1f} | {f['wakeups_per_tick']:.2f} | "
                f"{f['preemptions_per_tick']:.3f} |")

    for proc, b in per_process.items():
        rest = {'threads': 0, 'cpu_percent': 0.0, 'cpu_us_per_tick': 0.0, 'runqueue_wait_us_per_tick': 0.0,
                'wakeups_per_tick': 0.0, 'preemptions_per_tick': 0.0}
        for name, f in b['threads'].items():
            if (f['cpu_percent'] or 0.0) >= min_percent or f['wakeups_per_tick'] >= 0.05:
                lines.append(row(proc, name, f))
            else:
                for k in rest:
                    rest[k] += f[k] or 0
        if rest['threads']:
            lines.append(row(proc, '(others)', rest))
        lines.append(row(proc, '**total**', b['total']))
    return '\n'.join(lines)

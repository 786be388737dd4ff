#!/usr/bin/env python3
"""Soak: the realtime plant + controller + recorder at 1 kHz for a long run (default 600 s).

Starts the three installed executables (``lib/<pkg>/<exe>``, the ``ros2 run`` layout) as separate
processes with the main job's realtime settings (``tools/ehss demo`` without --rt: ``--placement``, plant
and recorder niceness, 1 ns timer slack), waits until the controller drives the plant and the recorder
records, then for ``--duration`` seconds samples every ``--sample`` seconds:

- the plant's ``/diagnostics`` (step counter, achieved rate, period error, late/missing commands,
  overruns, skipped ticks, watchdog trips) -> tick-rate drift: the least-squares slope of the plant
  step counter against wall time, per-minute rates, first half vs second half;
- RSS and CPU of each process (psutil) -> memory growth: least-squares RSS slope after a warm-up;
- at the end the recorder's own JSON summary (received, recorded, step gaps per topic) -> dropped
  messages = steps missing in the recorded sequences (published by the plant/controller, never
  received) + received but not written.

Prints a table and writes ``benchmarks/results/soak.json``. Baselines are the ideal figures (1000 Hz,
0 drift, 0 growth, 0 drops); nothing here asserts: it reports.

    benchmarks/soak.py                  # 10 minutes
    benchmarks/soak.py --duration 120   # shorter

Needs the ehss environment (``. ./ehss-env.sh``). DDS discovery stays on localhost; the run reserves
a ROS_DOMAIN_ID of its own (``--domain`` or an exported ROS_DOMAIN_ID overrides).
"""
from __future__ import annotations

import argparse
import json
import os
import shutil
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from ehss_lab import runtime
from ehss_lab.bench import results_dir
from ehss_lab.runtime import ManagedProcess, executable

# containment first: before rclpy (imported in run()) reads the environment
runtime.apply_containment()


def _proc(name: str, argv: list[str], log_dir: Path) -> ManagedProcess:
    return ManagedProcess(argv, runtime.ros_env(), log_dir / f'{name}.log', name=name)


def _json_line(text: str, key: str) -> dict | None:
    for line in reversed(text.splitlines()):
        line = line.strip()
        if line.startswith('{') and f'"{key}"' in line:
            try:
                return json.loads(line)[key]
            except (ValueError, KeyError):
                continue
        if line.startswith(f'{key} summary: '):
            return json.loads(line.split(': ', 1)[1])
    return None


def _slope(t: np.ndarray, y: np.ndarray) -> float:
    if t.size < 2 or np.ptp(t) == 0:
        return float('nan')
    return float(np.polyfit(t, y, 1)[0])


def _start(procs: dict[str, ManagedProcess], work: Path, bag: Path, plant_summary: Path,
           placement: str = 'auto') -> None:
    """Plant (realtime, 1 s diagnostics), controller and recorder into ``procs`` (as each starts, so a
    failed start still stops the others), each logging into ``work``, with the main job's realtime
    settings (``tools/ehss demo`` without --rt): CPU ``placement``, the plant at nice PLANT_NICE, the
    recorder at nice RT_RECORDER_NICE, 1 ns timer slack."""
    from ehss_lab.orchestration import PLANT_NICE, REALTIME_ARGS, lower_priority, pinned, placement_cpus
    cpu_rec, cpu_plant, cpu_ctrl = placement_cpus(placement)
    procs['plant'] = _proc('plant', pinned(cpu_plant, [
        executable('ehss_plant', 'plant'), '--ros-args',
        '-p', 'mode:=realtime', '-p', 'diagnostics_period:=1.0', '-p', 'stats_warmup:=2.0',
        '-p', f'summary_path:={plant_summary}', *REALTIME_ARGS]), work)
    lower_priority(procs['plant'], PLANT_NICE)   # its session group too, as the demo does
    procs['controller'] = _proc('controller', pinned(cpu_ctrl, [
        executable('ehss_controller', 'controller'), '--ros-args', *REALTIME_ARGS]), work)
    procs['recorder'] = _proc('recorder', pinned(cpu_rec, [
        executable('ehss_record', 'recorder'), '--ros-args', '-p', f'output:={bag}',
        '-p', 'overwrite:=true']), work)
    lower_priority(procs['recorder'])


def _wait_ready(orch, procs: dict[str, ManagedProcess], diags: list) -> None:
    """Until the recorder says so, diagnostics flow and the controller drives (watchdog open)."""
    def ready() -> bool:
        return ('recorder_ready' in procs['recorder'].output() and bool(diags)
                and diags[-1][1].get('valve_closed_by_watchdog') == 'False')
    if not orch.spin_for(60.0, ready):
        for p in procs.values():
            if not p.alive():
                raise RuntimeError(f'{p.name} exited early:\n{p.output()[-2000:]}')
        last = str(diags[-1][1]) if diags else 'no diagnostics'
        raise RuntimeError(f'rig not ready after 60 s: {last}')
    orch.spin_for(2.0)  # let the recorder subscribe to every topic


def _sample(ps: dict, t0: float, diags: list) -> dict:
    """RSS and CPU of each process, the load average and the plant's step now."""
    import psutil

    s = {'t': time.monotonic() - t0, 'loadavg_1min': os.getloadavg()[0]}
    for n, p in ps.items():
        try:
            s[f'{n}_rss_mb'] = p.memory_info().rss / 2**20
            s[f'{n}_cpu'] = p.cpu_percent(None)
        except psutil.Error:
            s[f'{n}_rss_mb'] = float('nan')
            s[f'{n}_cpu'] = float('nan')
    if diags:
        s['step'] = int(diags[-1][1]['step'])
    return s


def _progress(s: dict, diags: list) -> None:
    d = diags[-1][1] if diags else {}
    print(f'  t={s["t"]:6.0f} s  step {d.get("step")}  rate {d.get("achieved_rate_hz")} Hz  '
          f'p99 {d.get("period_err_p99_us")} us  rss plant/ctl/rec '
          f'{s["plant_rss_mb"]:.1f}/{s["controller_rss_mb"]:.1f}/{s["recorder_rss_mb"]:.1f} MB', flush=True)


def _soak(orch, procs: dict[str, ManagedProcess], diags: list, args: argparse.Namespace,
          result: dict) -> tuple[list[dict], float, float, int]:
    """Sample every ``args.sample`` s for ``args.duration`` s (or until a process dies: result['died']);
    returns the samples, start and end time, and the index of the first diagnostics of the run."""
    import psutil

    ps = {n: psutil.Process(p.pid) for n, p in procs.items()}
    for p in ps.values():
        p.cpu_percent(None)
    samples: list[dict] = []
    d0 = len(diags)
    t0 = time.monotonic()
    print(f'soak: plant {procs["plant"].pid}, controller {procs["controller"].pid}, recorder '
          f'{procs["recorder"].pid}; {args.duration:.0f} s, sampling every {args.sample:.0f} s', flush=True)
    next_print = t0 + 60.0
    while time.monotonic() - t0 < args.duration:
        orch.spin_for(min(args.sample, max(0.0, args.duration - (time.monotonic() - t0))))
        dead = [n for n, p in procs.items() if not p.alive()]
        samples.append(_sample(ps, t0, diags))
        if dead:
            result['died'] = dead
            print(f'soak: {dead} exited early', flush=True)
            break
        if time.monotonic() >= next_print:
            next_print += 60.0
            _progress(samples[-1], diags)
    return samples, t0, time.monotonic(), d0


def run(args: argparse.Namespace) -> dict:
    from ehss_lab.orchestration import PLANT_NICE, RT_RECORDER_NICE, Orchestrator, placement_cpus

    work = Path(tempfile.mkdtemp(prefix='ehss-soak-'))
    os.environ.setdefault('ROS_LOG_DIR', str(work / 'ros'))
    bag = Path(args.bag) if args.bag else work / 'soak_bag'
    plant_summary = work / 'plant_summary.json'
    procs: dict[str, ManagedProcess] = {}
    diags: list[tuple[float, dict]] = []

    def on_diag(arr) -> None:
        for st in arr.status:
            if 'plant loop' in st.name:
                diags.append((time.monotonic(), {kv.key: kv.value for kv in st.values}))
    orch = Orchestrator('ehss_soak_monitor', on_diagnostics=on_diag, diagnostics_depth=50)
    result: dict = {'settings': {'placement': args.placement, 'cpus': list(placement_cpus(args.placement)),
                                 'plant_nice': PLANT_NICE, 'recorder_nice': RT_RECORDER_NICE}}
    try:
        _start(procs, work, bag, plant_summary, args.placement)
        _wait_ready(orch, procs, diags)
        samples, t0, t_end, d0 = _soak(orch, procs, diags, args, result)
        window = [(t, d) for t, d in diags[d0:] if t <= t_end]
    finally:
        # recorder first (it finalises the bag while everything still runs), then controller, plant
        rcs = {n: procs[n].stop(20.0) for n in ('recorder', 'controller', 'plant') if n in procs}
        outputs = {n: p.output() for n, p in procs.items()}
        orch.close()
    rec = _json_line(outputs.get('recorder', ''), 'recorder') or {}
    plant = json.loads(plant_summary.read_text()) if plant_summary.exists() else {}
    result.update(figures(window, samples, rec, plant, t_end - t0, args))
    result['exit_codes'] = rcs
    result['bag_bytes'] = sum(f.stat().st_size for f in bag.glob('*')) if bag.exists() else 0
    if not args.bag and not args.keep_bag:
        shutil.rmtree(work, ignore_errors=True)
    else:
        result['bag'] = str(bag)
    return result


def figures(window: list[tuple[float, dict]], samples: list[dict], rec: dict, plant: dict, wall: float,
            args: argparse.Namespace) -> dict:
    """Drift, RSS growth and drop figures from the sampled data."""
    out: dict = {'duration_s': round(wall, 3), 'requested_duration_s': args.duration,
                 'sample_period_s': args.sample}
    if len(window) >= 2:
        t = np.array([w[0] for w in window])
        k = np.array([float(w[1]['step']) for w in window])
        rate = _slope(t - t[0], k)
        half = t[0] + (t[-1] - t[0]) / 2
        a, b = t <= half, t >= half
        r1, r2 = _slope(t[a], k[a]), _slope(t[b], k[b])
        per_min = []
        for m0 in np.arange(t[0], t[-1] - 30.0, 60.0):
            sel = (t >= m0) & (t <= m0 + 60.0)
            if sel.sum() >= 2:
                per_min.append(round(_slope(t[sel], k[sel]), 3))
        first, last = window[0][1], window[-1][1]

        def delta(key: str) -> int:
            return int(last.get(key, 0)) - int(first.get(key, 0))
        p99 = [float(w[1]['period_err_p99_us']) for w in window if w[1].get('period_err_p99_us') not in
               (None, 'nan')]
        mx = [float(w[1]['period_err_max_us']) for w in window if w[1].get('period_err_max_us') not in
              (None, 'nan')]
        out['tick_rate'] = {
            'ideal_hz': 1000.0, 'mean_hz': rate, 'drift_ppm': (rate / 1000.0 - 1.0) * 1e6,
            'first_half_hz': r1, 'second_half_hz': r2, 'half_to_half_change_ppm': (r2 / r1 - 1.0) * 1e6,
            'per_minute_hz': per_min,
            'ticks': int(k[-1] - k[0]), 'ideal_ticks': int(round((t[-1] - t[0]) * 1000.0)),
            'period_err_p99_us_median_of_1s': float(np.median(p99)) if p99 else None,
            'period_err_p99_us_worst_1s': float(np.max(p99)) if p99 else None,
            'period_err_max_us': float(np.max(mx)) if mx else None,
            'overruns': delta('overruns'), 'skipped_ticks': delta('skipped_ticks'),
            'late_commands': delta('late_commands'), 'missing_commands': delta('missing_commands'),
            'bad_commands': delta('bad_commands'), 'watchdog_trips': delta('watchdog_trips'),
        }
    warm = min(60.0, 0.1 * wall)
    mem = {}
    for n in ('plant', 'controller', 'recorder'):
        ts = np.array([s['t'] for s in samples if s['t'] >= warm])
        rs = np.array([s[f'{n}_rss_mb'] for s in samples if s['t'] >= warm])
        cpu = np.array([s[f'{n}_cpu'] for s in samples])
        if rs.size:
            mem[n] = {'rss_first_mb': float(rs[0]), 'rss_last_mb': float(rs[-1]),
                      'rss_max_mb': float(rs.max()), 'rss_slope_mb_per_h': _slope(ts, rs) * 3600.0,
                      'cpu_percent_mean': float(np.nanmean(cpu))}
    out['memory'] = {'warmup_excluded_s': warm, 'samples': len(samples), **mem}
    topics = rec.get('topics', {})
    out['recording'] = {
        'error': rec.get('error'), 'messages': rec.get('messages'),
        'topics': {t: {k: v for k, v in s.items() if k != 'type'} for t, s in topics.items()},
        'step_gaps': sum(s.get('step_gaps', 0) for s in topics.values()),
        'received_not_recorded': sum(s.get('received', 0) - s.get('recorded', 0) for s in topics.values()),
        'note': ('step gaps on plant_state = plant messages the recorder lost (joint_states has no step '
                 'field: its gaps are not detectable, 0 there means unknown); equal gaps on '
                 'valve_command, reference and controller_state (published together per answered state) = '
                 'plant states the controller never answered (its keep-last queue overflowed while it was '
                 'starved), which the plant counts as missing commands'),
    }
    lab = {t: s for t, s in topics.items()}
    ps = next((s for t, s in lab.items() if t.endswith('/plant_state')), {})
    vc = next((s for t, s in lab.items() if t.endswith('/valve_command')), {})
    out['recording']['plant_state_gaps'] = ps.get('step_gaps')
    out['recording']['controller_unanswered_steps'] = vc.get('step_gaps')
    out['plant_summary'] = plant
    out['samples'] = [{k: (round(v, 3) if isinstance(v, float) else v) for k, v in s.items()}
                      for s in samples]
    return out


def table(res: dict) -> str:
    rows = [('figure', 'value', 'ideal')]
    tr = res.get('tick_rate', {})

    def f(v, fmt='{:.3f}'):
        return 'n/a' if v is None else fmt.format(v)
    if tr:
        rows += [
            ('tick rate, mean [Hz]', f(tr['mean_hz']), '1000'),
            ('drift [ppm]', f(tr['drift_ppm'], '{:.0f}'), '0'),
            ('rate 1st / 2nd half [Hz]', f'{tr["first_half_hz"]:.3f} / {tr["second_half_hz"]:.3f}', 'equal'),
            ('ticks / ideal', f'{tr["ticks"]} / {tr["ideal_ticks"]}', 'equal'),
            ('period error p99, median of 1 s windows [us]',
             f(tr['period_err_p99_us_median_of_1s'], '{:.0f}'), '-'),
            ('period error p99, worst 1 s window [us]', f(tr['period_err_p99_us_worst_1s'], '{:.0f}'), '-'),
            ('period error max [us]', f(tr['period_err_max_us'], '{:.0f}'), '-'),
            ('overruns / skipped ticks', f'{tr["overruns"]} / {tr["skipped_ticks"]}', '0 / 0'),
            ('late / missing commands', f'{tr["late_commands"]} / {tr["missing_commands"]}', '0 / 0'),
            ('watchdog trips / bad commands', f'{tr["watchdog_trips"]} / {tr["bad_commands"]}', '0 / 0'),
        ]
    for n, m in res.get('memory', {}).items():
        if isinstance(m, dict):
            rows.append((f'{n} RSS first/last/max [MB]',
                         f'{m["rss_first_mb"]:.1f} / {m["rss_last_mb"]:.1f} / {m["rss_max_mb"]:.1f}', 'flat'))
            rows.append((f'{n} RSS slope [MB/h] / CPU [%]',
                         f'{m["rss_slope_mb_per_h"]:.2f} / {m["cpu_percent_mean"]:.0f}', '0 / -'))
    rc = res.get('recording', {})
    for t, s in rc.get('topics', {}).items():
        rows.append((f'recorded {t}', f'{s.get("recorded")} (gaps {s.get("step_gaps")}, '
                     f'repeats {s.get("repeats")})', 'gaps 0'))
    rows.append(('recorder lost plant_state (gaps)', str(rc.get('plant_state_gaps')), '0'))
    rows.append(('controller unanswered steps (valve_command gaps)',
                 str(rc.get('controller_unanswered_steps')), '0'))
    rows.append(('all topics: step gaps / received-not-written',
                 f'{rc.get("step_gaps")} / {rc.get("received_not_recorded")}', '0 / 0'))
    rows.append(('recorder error', str(rc.get('error')), 'None'))
    w = [max(len(r[i]) for r in rows) for i in range(3)]
    lines = [' | '.join(c.ljust(w[i]) for i, c in enumerate(r)) for r in rows]
    lines.insert(1, '-+-'.join('-' * x for x in w))
    return '\n'.join(lines)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    ap.add_argument('--duration', type=float, default=600.0, help='soak length [s] (default 600)')
    ap.add_argument('--placement', default='auto', choices=['auto', 'none', 'pair', 'split'],
                    help='CPU placement of plant, controller, recorder as in tools/ehss demo '
                         '(default auto: pair on 2+ CPUs)')
    ap.add_argument('--sample', type=float, default=5.0, help='RSS/CPU sampling period [s] (default 5)')
    ap.add_argument('--output', type=Path, default=None,
                    help='JSON result file (default benchmarks/results/soak.json)')
    ap.add_argument('--bag', default='', help='keep the recorded bag at this folder (default: temporary)')
    ap.add_argument('--keep-bag', action='store_true', help='do not delete the temporary bag')
    ap.add_argument('--domain', type=int, default=None,
                    help='ROS_DOMAIN_ID (default: a free one, reserved like the test suite does)')
    args = ap.parse_args(argv)
    if args.duration <= 0 or args.sample <= 0:
        ap.error('--duration and --sample must be > 0')
    if args.domain is not None:
        if not 0 <= args.domain <= runtime.MAX_DOMAIN_ID:
            ap.error(f'--domain must be in 0..{runtime.MAX_DOMAIN_ID}')
        os.environ['ROS_DOMAIN_ID'] = str(args.domain)
    try:
        domain = runtime.use_run_domain()
    except (ValueError, RuntimeError) as exc:
        ap.error(str(exc))
    output = args.output or results_dir() / 'soak.json'
    load_start = os.getloadavg()
    t_start = time.strftime('%Y-%m-%dT%H:%M:%SZ', time.gmtime())
    try:
        res = run(args)
    finally:
        if domain.lease is not None:
            domain.lease.release()
    res = {'benchmark': 'soak', 'started_utc': t_start, 'machine': runtime.machine(load_start), **res}
    print(table(res))
    output.parent.mkdir(parents=True, exist_ok=True)
    output.write_text(json.dumps(res, indent=1) + '\n')
    print(f'wrote {output}')
    return 1 if res.get('died') else 0


if __name__ == '__main__':
    sys.exit(main())

#!/usr/bin/env python3
"""Benchmark: the lab's main job in real time (``tools/ehss demo``: plant + controller + recorder, the
paper's 0.2 m step, d = 0.1 m/s), N consecutive runs per configuration.

Configurations (``--configs``, default ``default,old,rt,composed``):

- ``default``: ``tools/ehss demo`` as a user runs it (separate processes over DDS).
- ``rt``: ``tools/ehss demo --rt`` (SCHED_FIFO, timer slack, plant busy-wait where permitted; recorder at
  a lower priority).
- ``composed``: ``tools/ehss demo --composed`` (plant and controller in one process).
- ``none``: ``tools/ehss demo --placement none`` (the default without its CPU placement -- plant and
  controller on one CPU, the recorder on the other -- and the kernel deciding: what the placement buys).
- ``old``: the loop before issue 25 (``EHSS_FASTDDS_PROFILE=none``, ``joint_states_divider:=1``,
  ``publish_divider:=1``, reliable subscriptions in plant, controller and recorder: every topic every
  tick over Fast DDS's default transports), the same-run
  baseline (``--baseline``) every other configuration is compared with, figure by figure: on-time
  fraction, late + missing, messages per tick, and per process CPU %, CPU us per tick and wake-ups per tick.
- ``noprofile`` / ``fullrate`` / ``reliablesubs`` / ``besteffortsubs``: one lever at a time (the defaults
  without the Fast DDS profile; with every topic every tick; with the recorder's subscriptions reliable
  too; with the loop's readers -- plant and controller -- best effort, the default of 2026-12-23).
- any ``NAME=FLAGS`` adds a configuration with those demo flags, e.g. ``split=--placement split``.

Per run (from the demo's summary.json): on-time fraction, late, missing, ticks (on time + late + missing =
ticks is checked), objective next to the lockstep objective of the same law and their ratio, per-process
CPU % over the run (psutil), plant period error p50/p99/max, the per-tick latency breakdown (plant
publish -> controller receive -> command publish -> plant receive, from DDS's own timestamps), CPU per
tick of plant and controller, and whether anything was compiled after the nodes said ready.

``--cold setup`` clears the numba cache and re-warms it as tools/setup.sh does before the first run (a
fresh clone); ``--cold empty`` clears it and lets the first run's nodes compile before they report ready.
``--with-live [CMD]`` keeps the live view running during every run, in the runs' ROS domain: by default
the bridge (``tools/ehss live`` on a free port, no dashboard) and a viewer subscribed to every channel
(``ehss_live live_client``), or the command CMD.

    benchmarks/bench_realtime.py --cold setup --interleave   # 5 x 20 s per configuration (the final run)
    benchmarks/bench_realtime.py --quick               # 2 x 5 s per configuration
    benchmarks/bench_realtime.py --configs default,split='--placement split' --runs 3 --duration 10

Writes benchmarks/results/realtime.json (``--out`` elsewhere): per configuration the runs, the medians and
worst cases, every target with PASS/FAIL, by how much it is missed, and the remaining per-tick cost.
"""

from __future__ import annotations

import argparse
import json
import os
import re
import shlex
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / 'tools'))

from ehss_lab import bench, runtime  # noqa: E402

#: the loop before issue 25 (every topic every tick, Fast DDS's default transports): the same-run baseline
OLD_FLAGS = ['EHSS_FASTDDS_PROFILE=none', '--plant-param', 'joint_states_divider:=1',
             '--controller-param', 'publish_divider:=1',
             '--plant-param', 'qos_subscription_reliability:=reliable',
             '--controller-param', 'qos_subscription_reliability:=reliable',
             '--recorder-param', 'reliability:=match']
#: reliable subscriptions in plant, controller and recorder (the loop's are reliable by default: the
#: defaults with the recorder's subscriptions reliable too)
RELIABLE_SUBS = ['--plant-param', 'qos_subscription_reliability:=reliable',
                 '--controller-param', 'qos_subscription_reliability:=reliable',
                 '--recorder-param', 'reliability:=match']
#: the loop's readers best effort (plant and controller; the default of 2026-12-23, issue 25)
BEST_EFFORT_SUBS = ['--plant-param', 'qos_subscription_reliability:=best_effort',
                    '--controller-param', 'qos_subscription_reliability:=best_effort']
CONFIGS = {'default': [], 'rt': ['--rt'], 'composed': ['--composed'], 'none': ['--placement', 'none'],
           'old': OLD_FLAGS,
           # one lever at a time: the decimated topics without the profile, the profile at full rate,
           # reliable subscriptions
           'noprofile': ['EHSS_FASTDDS_PROFILE=none'],
           'reliablesubs': RELIABLE_SUBS,
           'besteffortsubs': BEST_EFFORT_SUBS,
           'fullrate': ['--plant-param', 'joint_states_divider:=1',
                        '--controller-param', 'publish_divider:=1']}
DEFAULT_CONFIGS = 'default,old,rt,composed'
#: targets (2-vCPU VM, recorder running, every one of the runs): min on-time fraction, 0 missing,
#: |objective / lockstep - 1| <= 0.5 %, each process <= 15 % of a core (issue 25)
TARGET_ON_TIME = {'default': 0.998, 'rt': 0.9999, 'composed': 1.0}
TARGET_RATIO = 0.005
TARGET_CPU = 15.0
TICK_US = 1000.0


def _config_flags(spec: str) -> tuple[str, list[str]]:
    """``NAME=[VAR=value ...] DEMO_FLAGS``: leading upper-case assignments become the run's environment."""
    if '=' in spec and spec.split('=', 1)[0] not in CONFIGS:
        name, flags = spec.split('=', 1)
        return name, shlex.split(flags)
    if '=' in spec:
        raise SystemExit(f'configuration {spec!r}: {spec.split("=", 1)[0]!r} is a built-in name; '
                         'pick another')
    if spec not in CONFIGS:
        raise SystemExit(f'unknown configuration {spec!r}: use one of {sorted(CONFIGS)} or NAME=FLAGS')
    return spec, CONFIGS[spec]


def _numba_cache() -> Path:
    return Path(os.environ.get('NUMBA_CACHE_DIR', ROOT / '.venv' / 'numba-cache'))


def _clear_cache(warm: bool) -> dict:
    cache = _numba_cache()
    shutil.rmtree(cache, ignore_errors=True)
    out = {'cleared': str(cache), 'warmed': warm}
    if warm:
        t0 = time.monotonic()
        subprocess.run([sys.executable, '-m', 'ehss_controller.warm_caches'], check=True)
        out['warm_s'] = time.monotonic() - t0
    return out


LIVE_DEFAULT = 'bridge+client'


def _free_port() -> int:
    import socket
    with socket.socket() as s:
        s.bind(('127.0.0.1', 0))
        return s.getsockname()[1]


def _live_commands(cmd: str, seconds: float) -> list[list[str]]:
    """The live view of a run: the bridge (``tools/ehss live``) and a viewer (``live_client``) on every
    channel, or the user's command."""
    if cmd != LIVE_DEFAULT:
        return [shlex.split(cmd)]
    port = _free_port()
    client = runtime.executable('ehss_live', 'live_client')
    return [[sys.executable, str(ROOT / 'tools' / 'ehss_cli' / 'main.py'), 'live', '--port', str(port),
             '--http-port', '-1'],
            [client, '--url', f'ws://127.0.0.1:{port}', '--seconds', str(int(seconds))]]


def _start_live(cmd: str | None, log: Path, seconds: float):
    if not cmd:
        return None
    procs = []
    for i, argv in enumerate(_live_commands(cmd, seconds)):
        fh = open(log.with_suffix(f'.{i}.log'), 'wb')  # noqa: SIM115 - closed with the process
        procs.append((subprocess.Popen(argv, cwd=ROOT, stdout=fh, stderr=subprocess.STDOUT,
                                       start_new_session=True), fh))
        time.sleep(2.0 if i == 0 else 0.0)   # the bridge listens before the client connects
    return procs


def _stop_live(live) -> None:
    for p, fh in reversed(live or []):
        for sig in (signal.SIGINT, signal.SIGTERM, signal.SIGKILL):
            if p.poll() is not None:
                break
            p.send_signal(sig)
            try:
                p.wait(timeout=5)
            except subprocess.TimeoutExpired:
                continue
        fh.close()


def run_once(name: str, flags: list[str], i: int, duration: float, out: Path, live_cmd: str | None) -> dict:
    """One demo run of a configuration; its figures (or the error)."""
    run_dir = out / f'{name}_{i}'
    shutil.rmtree(run_dir, ignore_errors=True)
    run_dir.mkdir(parents=True)
    live = _start_live(live_cmd, run_dir / 'live.log', duration * 6 + 600)
    t0 = time.monotonic()
    env = dict(os.environ)
    assigned = {}
    while flags and re.match(r'^[A-Z_][A-Z0-9_]*=', flags[0]):
        k, v = flags[0].split('=', 1)
        env[k] = assigned[k] = v
        flags = flags[1:]
    try:
        cmd = [sys.executable, str(ROOT / 'tools' / 'ehss_cli' / 'main.py'), 'demo',
               '--duration', str(duration), '--out', str(run_dir), *flags]
        proc = subprocess.run(cmd, cwd=ROOT, env=env, capture_output=True, text=True,
                              timeout=duration * 6 + 600)
    finally:
        _stop_live(live)
    (run_dir / 'demo.out').write_text(proc.stdout + proc.stderr)
    row = {'config': name, 'run': i, 'flags': flags, 'env': assigned, 'wall_s': time.monotonic() - t0,
           'exit': proc.returncode,
           'loadavg_after': os.getloadavg()}
    if proc.returncode != 0 or not (run_dir / 'summary.json').is_file():
        row['error'] = (proc.stderr or proc.stdout)[-1500:]
        return row
    row.update(figures(json.loads((run_dir / 'summary.json').read_text())))
    return row


def _lat(d: dict, key: str) -> dict:
    v = (d or {}).get(key) or {}
    return {k: v.get(k) for k in ('p50', 'p99', 'max')}


def figures(s: dict) -> dict:
    """The benchmark's figures of one demo summary.json."""
    pl, ct = s.get('plant') or {}, s.get('controller_summary') or {}
    ticks = pl.get('ticks') or 0
    on, late, miss = pl.get('on_time_commands'), pl.get('late_commands'), pl.get('missing_commands')
    lat_p, lat_c = pl.get('latency_us') or {}, ct.get('latency_us') or {}
    return {
        'on_time_fraction': pl.get('on_time_fraction'), 'on_time': on, 'late': late, 'missing': miss,
        'ticks': ticks, 'accounting_consistent': None if on is None else on + late + miss == ticks,
        'objective': (s.get('score') or {}).get('objective'),
        'lockstep_objective': s.get('lockstep_objective'),
        'objective_ratio': s.get('objective_ratio'),
        'cpu_percent': s.get('cpu_percent') or {},
        'plant_cpu_us_per_tick': pl.get('cpu_us_per_tick'),
        'controller_cpu_us_per_state': ct.get('cpu_us_per_state'),
        'period_error_us': {'p50': pl.get('period_err_p50_us'), 'p99': pl.get('period_err_p99_us'),
                            'max': pl.get('period_err_max_us')},
        'overruns': pl.get('overruns'), 'watchdog_trips': pl.get('watchdog_trips'),
        'refused_commands': pl.get('refused_commands'),
        'latency_us': {'state_published_to_controller_received': _lat(lat_c, 'state_transport'),
                       'controller_received_to_taken': _lat(lat_c, 'wake'),
                       'controller_taken_to_command_published': _lat(lat_c, 'compute'),
                       'command_published_to_plant_received': _lat(lat_p, 'command_transport'),
                       'round_trip': _lat(lat_p, 'round_trip'),
                       'slack_to_deadline': _lat(lat_p, 'slack_to_deadline')},
        'compiled_after_ready': {'plant': pl.get('jit_compiled_after_ready'),
                                 'controller': ct.get('jit_compiled_after_ready')},
        'ready': s.get('ready'), 'sched': {'plant': pl.get('sched'), 'controller': ct.get('sched')},
        'rt_refused': {'plant': pl.get('rt_refused'), 'controller': ct.get('rt_refused')},
        'recorded_step_gaps': (s.get('recorder') or {}).get('step_gaps'),
        'recorded_messages': (s.get('recorder') or {}).get('messages'),
        'messages_per_tick': messages_per_tick(s.get('recorder') or {}),
        'threads': s.get('threads') or {},
    }


def messages_per_tick(rec: dict) -> dict:
    """Messages the recorder received per topic, per plant_state received (= per tick), and their sum."""
    topics = rec.get('topics') or {}
    ticks = next((v.get('received') for k, v in topics.items() if k.endswith('/plant_state')), None)
    if not ticks:
        return {}
    out = {k.rsplit('/', 1)[-1]: round(v.get('received', 0) / ticks, 4) for k, v in topics.items()}
    out['total'] = round(sum(out.values()), 4)
    return out


def thread_medians(rows: list[dict]) -> dict:
    """Per process and thread group, the median over the runs of each per-thread figure."""
    acc: dict = {}
    for r in rows:
        for proc, b in (r.get('threads') or {}).items():
            for name, f in [*b.get('threads', {}).items(), ('**total**', b.get('total') or {})]:
                d = acc.setdefault(proc, {}).setdefault(name, {})
                for k, v in f.items():
                    if isinstance(v, int | float):
                        d.setdefault(k, []).append(v)
    out = {}
    for proc, groups in acc.items():
        total = groups.pop('**total**', {})
        out[proc] = {'threads': {n: {k: bench.median(v) for k, v in d.items()} for n, d in groups.items()},
                     'total': {k: bench.median(v) for k, v in total.items()}}
    return out


def _worst(rows: list[dict], key: str, fn=min):
    vals = [r[key] for r in rows if isinstance(r.get(key), int | float)]
    return fn(vals) if vals else None


def assess(name: str, rows: list[dict]) -> dict:
    """Targets of one configuration over its runs: pass/fail, by how much, the remaining cost."""
    ok = [r for r in rows if 'error' not in r]
    on = [r['on_time_fraction'] for r in ok if r.get('on_time_fraction') is not None]
    ratios = [abs(r['objective_ratio'] - 1.0) for r in ok if r.get('objective_ratio') is not None]
    cpu = {}
    for r in ok:
        for proc, v in (r.get('cpu_percent') or {}).items():
            cpu.setdefault(proc, []).append(v)
    tgt_on = TARGET_ON_TIME.get(name, TARGET_ON_TIME['default'])
    worst_on = min(on) if on else None
    worst_ratio = max(ratios) if ratios else None
    missing = [r.get('missing') or 0 for r in ok]
    targets = {
        'runs_completed': {'value': len(ok), 'target': len(rows), 'pass': len(ok) == len(rows)},
        'on_time_fraction_every_run': {
            'value': worst_on, 'target': f'>= {tgt_on}', 'pass': worst_on is not None and worst_on >= tgt_on,
            'missed_by': None if worst_on is None else max(0.0, tgt_on - worst_on)},
        'objective_within_0.5pct_of_lockstep_every_run': {
            'value': worst_ratio, 'target': f'<= {TARGET_RATIO}',
            'pass': worst_ratio is not None and worst_ratio <= TARGET_RATIO,
            'missed_by': None if worst_ratio is None else max(0.0, worst_ratio - TARGET_RATIO)},
        'accounting_consistent_every_run': {'value': all(r.get('accounting_consistent') for r in ok),
                                            'pass': all(r.get('accounting_consistent') for r in ok)},
        'nothing_compiled_after_ready': {
            'value': [r['compiled_after_ready'] for r in ok],
            'pass': all(not any(r['compiled_after_ready'].get(k) for k in ('plant', 'controller'))
                        for r in ok)},
    }
    gaps = [r.get('recorded_step_gaps') for r in ok]
    targets['nothing_lost_in_the_bag_every_run'] = {'value': gaps, 'target': 'recorder step gaps == 0',
                                                    'pass': all(g == 0 for g in gaps)}
    if name == 'default':
        targets['zero_missing_every_run'] = {'value': max(missing) if missing else None, 'target': '== 0',
                                             'pass': bool(missing) and max(missing) == 0}
    for proc, vals in cpu.items():
        worst = max(vals)
        targets[f'cpu_{proc}_percent'] = {
            'value': worst, 'median': bench.median(vals), 'target': f'<= {TARGET_CPU}',
            'pass': worst <= TARGET_CPU, 'missed_by': max(0.0, worst - TARGET_CPU),
            'remaining_cost_us_per_tick': worst * TICK_US / 100.0}
    lat = {}
    for r in ok:
        for k, v in (r.get('latency_us') or {}).items():
            lat.setdefault(k, []).append(v.get('p50'))
    return {'targets': targets, 'pass': all(t['pass'] for t in targets.values()),
            'medians': {'on_time_fraction': bench.median(on), 'objective_ratio': bench.median(
                [r['objective_ratio'] for r in ok if r.get('objective_ratio') is not None]),
                'plant_cpu_us_per_tick': bench.median_of(ok, 'plant_cpu_us_per_tick'),
                'controller_cpu_us_per_state': bench.median_of(ok, 'controller_cpu_us_per_state'),
                'latency_p50_us': {k: bench.median(v) for k, v in lat.items()},
                'messages_per_tick': {k: bench.median([r['messages_per_tick'][k] for r in ok
                                                       if k in (r.get('messages_per_tick') or {})])
                                      for k in (ok[0].get('messages_per_tick') or {}) if ok},
                'threads': thread_medians(ok)}}


def _proc_total(r: dict, proc: str, key: str):
    return (((r.get('threads') or {}).get(proc) or {}).get('total') or {}).get(key)


def versus_baseline(rows: list[dict], name: str, base: str) -> list[dict]:
    """Figure rows of configuration ``name`` against ``base`` measured in the same run (medians over each
    one's runs): on-time fraction, late + missing per run, and per process CPU %, CPU us per tick and
    wake-ups per tick (the per-thread breakdown's totals); messages per tick the recorder received."""
    a = [r for r in rows if r['config'] == name and 'error' not in r]
    b = [r for r in rows if r['config'] == base and 'error' not in r]
    if not a or not b:
        return []
    n = min(len(a), len(b))
    bl = f'{base} (same run, interleaved)'
    out = [bench.figure(f'{name}: on-time fraction', None, 'fraction of ticks', bl, None, repeats=n,
                        better='higher', samples=[r.get('on_time_fraction') for r in a],
                        baseline_samples=[r.get('on_time_fraction') for r in b]),
           bench.figure(f'{name}: late + missing answers per run', None, 'answers', bl, None, repeats=n,
                        samples=[(r.get('late') or 0) + (r.get('missing') or 0) for r in a],
                        baseline_samples=[(r.get('late') or 0) + (r.get('missing') or 0) for r in b]),
           bench.figure(f'{name}: messages per tick (recorder)', None, 'messages', bl, None, repeats=n,
                        samples=[(r.get('messages_per_tick') or {}).get('total') for r in a],
                        baseline_samples=[(r.get('messages_per_tick') or {}).get('total') for r in b])]
    procs = sorted({p for r in a for p in (r.get('cpu_percent') or {})})
    for proc in procs:
        out.append(bench.figure(f'{name}: {proc} CPU', None, '% of a core', bl, None, repeats=n,
                                target=f'value <= {TARGET_CPU}',
                                samples=[(r.get('cpu_percent') or {}).get(proc) for r in a],
                                baseline_samples=[(r.get('cpu_percent') or {}).get(proc) for r in b]))
        for key, unit in (('cpu_us_per_tick', 'us of CPU per tick (all threads)'),
                          ('wakeups_per_tick', 'wake-ups per tick (voluntary switches, all threads)')):
            out.append(bench.figure(f'{name}: {proc} {key.replace("_", " ")}', None, unit, bl, None,
                                    repeats=n, samples=[_proc_total(r, proc, key) for r in a],
                                    baseline_samples=[_proc_total(r, proc, key) for r in b]))
    return out


def print_versus(rows: list[dict], names: list[str], base: str) -> dict[str, list[dict]]:
    """``versus_baseline`` of every configuration but ``base`` (when ``base`` ran), printed as one table."""
    if base not in names:
        return {}
    versus = {name: versus_baseline(rows, name, base) for name in names if name != base}
    figs = [f for v in versus.values() for f in v]
    if figs:
        print(f'\nagainst {base} (medians of the runs; load average '
              f'{" ".join(f"{x:.2f}" for x in os.getloadavg())}):', flush=True)
        print(bench.figure_table(figs, width=60), flush=True)
    return versus


def _print_row(r: dict) -> None:
    if 'error' in r:
        print(f"  {r['config']} #{r['run']}: FAILED ({r['error'][-300:]})", flush=True)
        return
    cpu = ', '.join(f'{k} {v:.0f} %' for k, v in r['cpu_percent'].items())
    f = r.get('on_time_fraction')
    ratio = r.get('objective_ratio')
    print(f"  {r['config']} #{r['run']}: on time {100 * f if f is not None else float('nan'):.3f} % "
          f"(late {r['late']}, missing {r['missing']} of {r['ticks']}), objective {r['objective']:.4g} / "
          f"lockstep {r['lockstep_objective']:.4g} = {ratio if ratio is not None else float('nan'):.4f}; "
          f"CPU {cpu}; p99 period error {r['period_error_us']['p99']:.0f} us; "
          f"bag step gaps {r.get('recorded_step_gaps')}", flush=True)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    ap.add_argument('--runs', type=int, default=5, help='consecutive runs per configuration (default 5)')
    ap.add_argument('--duration', type=float, default=20.0, help='seconds per run (default 20)')
    ap.add_argument('--configs', default=DEFAULT_CONFIGS,
                    help=f'comma-separated configurations (default {DEFAULT_CONFIGS}): default, old '
                         '(the loop '
                         'before issue 25: every topic every tick, no Fast DDS profile), rt, composed, none '
                         '(the default without its CPU placement), noprofile, fullrate, reliablesubs, '
                         'besteffortsubs, or NAME=DEMO_FLAGS')
    ap.add_argument('--baseline', default='old',
                    help='configuration the others are compared with, figure by figure (default old; '
                         'with --interleave it runs under the same load)')
    ap.add_argument('--cold', choices=('none', 'setup', 'empty'), default='none',
                    help='before the first run: clear the numba cache and re-warm it as set-up does '
                         '(setup: a fresh clone), or leave it empty (empty)')
    ap.add_argument('--with-live', nargs='?', const=LIVE_DEFAULT, default=None, metavar='CMD',
                    help='keep the live view running during every run: the bridge (tools/ehss live) and a '
                         'viewer on every channel (ehss_live live_client), or CMD')
    ap.add_argument('--interleave', action='store_true',
                    help='cycle through the configurations run by run (A/B comparisons under a varying load)')
    ap.add_argument('--quick', action='store_true', help='2 runs of 5 s per configuration')
    ap.add_argument('--out', type=Path, default=None,
                    help='result JSON (default benchmarks/results/realtime.json)')
    args = ap.parse_args(argv)
    if args.quick:
        args.runs, args.duration = 2, 5.0
    runtime.apply_containment()
    choice = runtime.use_run_domain()   # every run and the live client on this one domain
    configs = [_config_flags(c) for c in args.configs.split(',') if c]
    work = ROOT / 'runs' / 'bench_realtime'
    result = bench.Run('realtime', args.out)
    cold = _clear_cache(args.cold == 'setup') if args.cold != 'none' else None
    rows = []
    order = ([(i, c) for i in range(1, args.runs + 1) for c in configs] if args.interleave else
             [(i, c) for c in configs for i in range(1, args.runs + 1)])
    try:
        for i, (name, flags) in order:
            if i == 1 or args.interleave:
                print(f'== {name} #{i}: tools/ehss demo {" ".join(flags)} ({args.duration:g} s)', flush=True)
            rows.append(run_once(name, flags, i, args.duration, work, args.with_live))
            _print_row(rows[-1])
    finally:
        if choice.lease is not None:
            choice.lease.release()
    per = {name: assess(name, [r for r in rows if r['config'] == name]) for name, _ in configs}
    from ehss_lab import procstat
    for name, a in per.items():   # the per-thread breakdown (medians over the runs) and messages per tick
        print(f"\n{name}: per-thread breakdown (median of the runs); messages per tick "
              f"{a['medians'].get('messages_per_tick')}", flush=True)
        if a['medians'].get('threads'):
            print(procstat.table(a['medians']['threads']), flush=True)
    versus = print_versus(rows, [n for n, _ in configs], args.baseline)
    for name, a in per.items():
        print(f'{name}: {"PASS" if a["pass"] else "FAIL"}  ' + ', '.join(
            f'{k} {"ok" if t["pass"] else "MISSED"}' for k, t in a['targets'].items()), flush=True)
    result.write({'what': __doc__.split('\n\n')[0], 'runs_per_config': args.runs, 'duration_s': args.duration,
                  'cold_start': cold, 'with_live': args.with_live, 'configs': {n: f for n, f in configs},
                  'targets': {'on_time_fraction': TARGET_ON_TIME, 'objective_ratio_deviation': TARGET_RATIO,
                              'cpu_percent_per_process': TARGET_CPU, 'missing_default': 0},
                  'assessment': per, 'baseline': args.baseline, 'versus_baseline': versus,
                  'interleaved': args.interleave, 'runs': rows,
                  'note': 'wall-clock figures depend on what else runs on the machine (see machine.loadavg); '
                          'CPU per tick and the latency breakdown are the per-tick costs'})
    return 0


if __name__ == '__main__':
    sys.exit(main())

"""`tools/ehss demo`: the paper's first experiment over real ROS 2 topics, recorded and plotted.

Starts the recorder, the plant (``install/ehss_plant/lib/ehss_plant/plant``) and the controller
(``install/ehss_controller/lib/ehss_controller/controller``) as separate processes talking over DDS,
waits until every topic is matched (so the bag holds the run from step 0), resets plant and controller,
runs the 0.2 m step with the velocity disturbance d = 0.1 m/s for 20 s at 1 kHz (realtime by default,
``--lockstep`` for the deterministic, as-fast-as-possible mode), stops everything cleanly, then writes
the figure and prints a one-screen summary: objective (eq. 5.1), errors, loop timing, recorder figures,
re-simulation deviation, and where the bag and the PNG are.
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import sys
import time
from pathlib import Path

HELP = "run the paper's 0.2 m step over ROS 2 (plant + controller processes), record, plot, summarise"
ROOT = Path(__file__).resolve().parents[2]
#: exit codes (docs/reliability.md, "Exit and result codes")
EXIT_OK = 0              # the run was recorded, scored and summarised
EXIT_FAILED = 1          # a process failed or did not get ready, or the bag cannot be scored (reason said)
EXIT_BAD_INPUT = 2       # bad options (--duration, the domain)
EXIT_INTERRUPTED = 130   # SIGINT/SIGTERM/SIGHUP: every process stopped, the plant paused first


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument('--lockstep', action='store_true',
                        help='plant in lockstep mode (deterministic, as fast as the loop allows)')
    parser.add_argument('--duration', type=float, default=20.0, help='episode length [s] (default 20)')
    parser.add_argument('--controller', default='backstepping',
                        help='backstepping | smc | pid | backstepping_dt')
    parser.add_argument('--reference', default=None,
                        help="controller reference spec (default: the controller's, step:0.2)")
    parser.add_argument('--disturbance', type=float, default=0.1,
                        help='constant velocity disturbance d [m/s] (default 0.1, as the paper)')
    parser.add_argument('--plant-param', action='append', default=[], metavar='NAME:=VALUE',
                        help='extra plant parameter (ROS syntax), repeatable')
    parser.add_argument('--controller-param', action='append', default=[], metavar='NAME:=VALUE',
                        help='extra controller parameter (ROS syntax), repeatable')
    parser.add_argument('--recorder-param', action='append', default=[], metavar='NAME:=VALUE',
                        help='extra recorder parameter (ROS syntax), repeatable (realtime runs default to '
                             'reliability:=best_effort)')
    parser.add_argument('--out', type=Path, default=None,
                        help='output folder (default runs/demo_<mode>_<UTC time>)')
    parser.add_argument('--compare', nargs='+', default=[], metavar='LAW',
                        help='also run these controllers (e.g. smc pid) and overlay them in the plot/table')
    parser.add_argument('--timeout', type=float, default=None,
                        help='give up after this many seconds of run (default: generous, from the duration)')
    parser.add_argument('--rt', action='store_true',
                        help='real-time settings for plant and controller (SCHED_FIFO, timer slack, plant '
                             'busy-wait) and a lower priority for the recorder, where permitted: the nodes '
                             'log what was refused and why')
    parser.add_argument('--composed', action='store_true',
                        help='plant and controller in one process (ehss_controller rig): no transport in the '
                             'loop, every answer on time; topics are still published and recorded')
    parser.add_argument('--placement', choices=('auto', 'none', 'pair', 'split'), default='auto',
                        help='CPU placement (taskset): pair = plant and controller on one CPU, recorder on '
                             'another; split = plant on one, controller and recorder on another; none = the '
                             'kernel decides; auto (default) = pair on a machine with 2 or more CPUs')
    parser.add_argument('--live', action='store_true',
                        help='also serve the live view during the run (Foxglove bridge + dashboard, as '
                             '`tools/ehss live`; low priority, on the recorder\'s CPU): the URLs are printed')
    parser.add_argument('--live-port', type=int, default=8765, metavar='PORT',
                        help='--live: WebSocket port (the dashboard page on PORT + 1; 0: any free ports)')
    parser.add_argument('--command-timing', choices=('tick', 'arrival'), default='tick',
                        help='realtime plant: apply an answer over its whole tick (tick, the sampled-data '
                             'model, default) or from its arrival instant on (arrival)')


def _environment(logs: Path):
    """Contained environment of the run's processes on a ROS_DOMAIN_ID of its own (reserved unless the
    user exported one); returns (child environment, domain choice)."""
    from ehss_lab import runtime

    runtime.apply_containment()
    choice = runtime.use_run_domain()
    os.environ.setdefault('ROS_LOG_DIR', str(logs / 'ros'))
    return runtime.ros_env(log_dir=logs / 'ros'), choice


def _start_live(args: argparse.Namespace, env: dict, logs: Path):
    """--live: the bridge in the run's domain at nice 10, started on the recorder's CPU."""
    from ehss_lab.orchestration import placement_cpus
    from ehss_live.launch import start_bridge

    port = int(args.live_port)
    bridge = start_bridge(ROOT / 'ros2_ws' / 'install', logs / 'live.log', env,
                          cpus=placement_cpus(args.placement or 'none')[0], port=port,
                          http_port=port + 1 if port else 0)
    urls = ', '.join(f'{k} {v}' for k, v in bridge.urls.items() if isinstance(v, str))
    print(f'  live view: {urls}', flush=True)
    return bridge


def _stop_live(bridge) -> None:
    import subprocess
    if bridge.proc.poll() is None:
        bridge.proc.send_signal(signal.SIGINT)
    try:
        bridge.proc.wait(10)
    except subprocess.TimeoutExpired:
        bridge.proc.kill()
        bridge.proc.wait()


def _run_episodes(args, mode: str, out: Path, bag: Path, logs: Path, env: dict, domain):
    """The recorded episodes (the main one, then ``--compare``): (first result, bags, labels), or an exit
    code. SIGINT/SIGTERM/SIGHUP (``KeyboardInterrupt`` from tools/ehss main) stop every process, the
    plant paused first."""
    from ehss_lab.orchestration import run_episode_full
    bags, labels = [bag], [args.controller]
    bridge = None
    try:
        bridge = _start_live(args, env, logs) if args.live else None
        def on_stop() -> None:   # the bridge stops together with the rig's processes
            if bridge is not None and bridge.proc.poll() is None:
                bridge.proc.send_signal(signal.SIGINT)
        result = run_episode_full(args, args.controller, mode, bag, logs, env, on_stop=on_stop)
        for law in args.compare:
            run_episode_full(args, law, mode, out / f'bag_{law}', out / f'logs_{law}', env, on_stop=on_stop)
            bags.append(out / f'bag_{law}')
            labels.append(law)
    except KeyboardInterrupt:
        print(f'tools/ehss demo: interrupted: plant paused, processes stopped; the bag {bag} holds what was '
              f'recorded\nlogs: {logs}', file=sys.stderr)
        return EXIT_INTERRUPTED
    except RuntimeError as exc:
        print(f'tools/ehss demo: {exc}', file=sys.stderr)
        print(f'logs: {logs}', file=sys.stderr)
        return EXIT_FAILED
    finally:
        if bridge is not None:
            _stop_live(bridge)
        if domain.lease is not None:
            domain.lease.release()
    return result, bags, labels


def run(args: argparse.Namespace) -> int:
    sys.path.insert(0, str(Path(__file__).resolve().parent.parent))
    from ehss_cli.plot import make_report, summary_table
    from ehss_lab.orchestration import format_summary, resim_text, summary_record
    from ehss_record.bag import BagError, read_metadata

    if not args.duration > 0:
        print('tools/ehss demo: --duration must be > 0', file=sys.stderr)
        return EXIT_BAD_INPUT
    mode = 'lockstep' if args.lockstep else 'realtime'
    out = args.out or ROOT / 'runs' / time.strftime(f'demo_{mode}_%Y%m%d_%H%M%S', time.gmtime())
    out = out.resolve()
    bag = out / 'bag'
    logs = out / 'logs'
    logs.mkdir(parents=True, exist_ok=True)
    try:
        env, domain = _environment(logs)
    except (ValueError, RuntimeError) as exc:
        print(f'tools/ehss demo: {exc}', file=sys.stderr)
        return EXIT_BAD_INPUT
    print(f'ehss demo: {mode}, controller {args.controller}, d = {args.disturbance} m/s, '
          f'{args.duration:g} s at 1 kHz (ROS_DOMAIN_ID {env["ROS_DOMAIN_ID"]}); output {out}', flush=True)
    runs = _run_episodes(args, mode, out, bag, logs, env, domain)
    if isinstance(runs, int):
        return runs
    result, bags, labels = runs
    pl, rc, t_run = result['plant'], result['recorder'], result['wall_time']

    # figure, score, re-simulation
    ref = args.reference or 'step:0.2'
    try:
        png, rows = make_report(bags, labels, out / 'demo.png',
                                f'reference {ref}, d = {args.disturbance} m/s, {mode}', args.duration)
    except BagError as exc:
        print(f'tools/ehss demo: the run cannot be scored: {exc}\n'
              f'plant: {pl}\nrecorder: {rc}\nlogs: {logs}', file=sys.stderr)
        return EXIT_FAILED
    sc = rows[0]['score']
    rs_text = resim_text(bag, mode)
    meta = read_metadata(bag)
    lockstep = _lockstep_objective(args, meta, sc)
    lines = format_summary(args, mode, sc, pl, rc, t_run, rs_text, bag, png, logs, meta['message_count'],
                           rows[0]['info'], lockstep=lockstep)
    gains = (result.get('controller') or {}).get('gains')
    if gains:   # which law and gains this run measured (the controller's own summary)
        at = next((i for i, s in enumerate(lines) if s.startswith('objective (eq. 5.1)')), len(lines))
        lines.insert(at, f"controller            {args.controller}: "
                        + ', '.join(f'{k} {v:.6g}' for k, v in gains.items()))
    if len(rows) > 1:
        lines[-1:-1] = ['compared (same plot and table):', summary_table(rows)]
    text = '\n'.join(lines)
    print(text)
    (out / 'summary.txt').write_text(text.strip() + '\n')
    record = summary_record(args, mode, sc, pl, rc, rs_text, t_run, bag, png, bags[1:])
    obj = sc.get('objective')
    record.update(controller_summary=result['controller'], cpu_percent=result['cpu_percent'],
                  threads=result.get('threads') or {},
                  ready=result['ready'], lockstep_objective=lockstep,
                  objective_ratio=obj / lockstep if lockstep and obj is not None else None,
                  options={k: getattr(args, k) for k in ('rt', 'composed', 'placement', 'command_timing')})
    (out / 'summary.json').write_text(json.dumps(record, indent=1, default=float) + '\n')
    return EXIT_OK


def _lockstep_objective(args: argparse.Namespace, meta: dict, sc: dict) -> float | None:
    """The lockstep objective of the same law, plant (as the bag stores it) and duration."""
    from ehss_controller.lockstep_reference import lockstep_objective
    from ehss_record.recorder_node import PLANT_PARAMS_KEY

    try:
        plant = json.loads((meta.get('custom_data') or {}).get(PLANT_PARAMS_KEY) or '{}')
        ctrl = dict(p.split(':=', 1) for p in args.controller_param if ':=' in p)
        ctrl = {k: _number(v) for k, v in ctrl.items()}
        if args.reference:
            ctrl['reference'] = args.reference
        return lockstep_objective(args.controller, plant, ctrl, float(sc['duration']))
    except (ValueError, KeyError, TypeError) as exc:
        print(f'  warning: no lockstep reference objective: {exc}', flush=True)
        return None


def _number(v: str):
    try:
        return float(v)
    except ValueError:
        return v

"""`tools/ehss tune`: tune controller gains with ABC.

Default: in-process on the model evaluator (no ROS needed), e.g. the paper's run::

    tools/ehss tune --gain lambda=9:16 --gain gamma1=1e-10:1e-7:log --colony 50 --cycles 100 --out runs/paper

``--ros`` sends the same request as an ``ehss_tuner/tune`` action goal to a running tuner node
(``ros2 run ehss_tuner tuner``) and prints its per-cycle feedback; ``--evaluator hil`` then runs every
candidate as a lockstep episode over ROS.  Results: OUT/params.yaml (load it into the controller with
``--ros-args --params-file OUT/params.yaml``), OUT/history.json, OUT/history.csv.
"""

from __future__ import annotations

import argparse
import math
import sys
import time
from pathlib import Path

HELP = 'tune controller gains with ABC (model evaluator in-process, or the tune action of a tuner node)'


def _gain(text: str) -> tuple[str, float, float, bool]:
    try:
        name, rng = text.split('=', 1)
        parts = rng.split(':')
        lo, hi = float(parts[0]), float(parts[1])
        log = len(parts) > 2 and parts[2] == 'log'
        if len(parts) > 3 or (len(parts) == 3 and not log):
            raise ValueError
    except (ValueError, IndexError) as exc:
        raise argparse.ArgumentTypeError(f'--gain expects NAME=LO:HI[:log], got {text!r}') from exc
    return name.strip(), lo, hi, log


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument('--controller', default='backstepping', help='law whose gains are tuned')
    parser.add_argument('--gain', type=_gain, action='append', metavar='NAME=LO:HI[:log]',
                        help='a tuned gain and its bounds (repeat); default: the paper\'s lambda and gamma1')
    parser.add_argument('--reference', default='', help='reference spec, e.g. step:0.3, sine:0.05,1 '
                        '(default: '
                        'the paper\'s 0.2 m step)')
    parser.add_argument('--duration', type=float, default=20.0, help='episode length [s]')
    parser.add_argument('--colony', type=int, default=50, help='colony size (food sources = colony / 2)')
    parser.add_argument('--cycles', type=int, default=100, help='ABC cycles')
    parser.add_argument('--limit', type=int, default=0,
                        help='abandonment limit (0: food sources x dimensions)')
    parser.add_argument('--max-evaluations', type=int, default=0, help='strict budget (0: from the cycles)')
    parser.add_argument('--variant', choices=('abc', 'gabc'), default='abc')
    parser.add_argument('--phi-paper', action='store_true', help="the paper's phi in [0, 1] (eq. 4.1)")
    parser.add_argument('--seed', type=int, default=0)
    parser.add_argument('--evaluator', choices=('model', 'hil'), default='model')
    parser.add_argument('--dask', default='', help='Dask scheduler address for the model evaluator')
    parser.add_argument('--parallel', choices=('threads', 'processes'), default='threads')
    parser.add_argument('--ros', action='store_true', help='send a Tune goal to a running tuner node')
    parser.add_argument('--namespace', default='/ehss', help='namespace of the tuner node (with --ros)')
    parser.add_argument('--out', default='tuner_runs/latest', help='output folder')
    parser.add_argument('--quiet', action='store_true', help='no per-cycle progress lines')


def _bar(done: int, total: int, width: int = 24) -> str:
    k = int(width * min(done, total) / max(total, 1))
    return '[' + '#' * k + '.' * (width - k) + ']'


def run(args: argparse.Namespace) -> int:
    gains = args.gain or [('lambda', 9.0, 16.0, False), ('gamma1', 1e-10, 1e-7, True)]
    names = [g[0] for g in gains]
    lo, hi, logs = [g[1] for g in gains], [g[2] for g in gains], [g[3] for g in gains]
    if args.ros or args.evaluator == 'hil':
        return _run_ros(args, names, lo, hi, logs)
    from ehss_tuner.abc import ABC, save_history
    from ehss_tuner.evaluators import EpisodeSpec, ModelEvaluator, reference_text, validate_gains
    from ehss_tuner.tuner_node import params_yaml
    why = validate_gains(args.controller, names)
    if why:
        print(f'tools/ehss tune: {why}', file=sys.stderr)
        return 2
    try:
        ref = reference_text(args.reference) if args.reference else ''
        opt = ABC(lo, hi, seed=args.seed, colony_size=args.colony, limit=args.limit or None,
                  max_cycles=args.cycles, max_evaluations=args.max_evaluations or None, log_scale=logs,
                  variant=args.variant, phi_paper=args.phi_paper)
        ev = ModelEvaluator(names, EpisodeSpec(law=args.controller, reference=ref, duration=args.duration,
                                               seed=args.seed),
                            parallel=args.parallel, dask=args.dask or None)
    except ValueError as exc:
        print(f'tools/ehss tune: {exc}', file=sys.stderr)
        return 2
    t0 = time.perf_counter()

    def progress(rec) -> None:
        if args.quiet:
            return
        g = '  '.join(f'{n}={v:.6g}' for n, v in zip(names, rec.best_x, strict=True))
        el = time.perf_counter() - t0
        eta = el / max(rec.evaluations, 1) * (opt.max_evaluations - rec.evaluations)
        tty = sys.stdout.isatty()
        print(('\r' if tty else '') + f'{_bar(rec.cycle, opt.max_cycles or 1)} '
              f'cycle {rec.cycle}/{opt.max_cycles} '
              f'evals {rec.evaluations}/{opt.max_evaluations} best {rec.best_f:.6g} {g}  {el:.0f} s '
              f'(eta {eta:.0f} s)', end='' if tty else '\n', flush=True)

    try:
        res = opt.run(ev, callback=progress)
    except KeyboardInterrupt:
        opt.stop('interrupted')
        res = opt.result()
    finally:
        ev.close()
    print()
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    save_history(res, out / 'history.json', names)
    save_history(res, out / 'history.csv', names)
    if all(math.isfinite(v) for v in res.x):
        text = params_yaml(args.controller, names, [float(v) for v in res.x], comment=(
            f'tools/ehss tune: best of {res.evaluations} model evaluations, objective {res.f!r}'))
        (out / 'params.yaml').write_text(text)
    print(f'best objective {res.f:.8g} at '
          + ', '.join(f'{n} = {v:.8g}' for n, v in zip(names, res.x, strict=True))
          + f' ({res.evaluations} evaluations, {res.cycles} cycles, stop: {res.stop_reason}, '
          f'{time.perf_counter() - t0:.1f} s)\nwrote {out}/params.yaml, history.json, history.csv')
    return 0


def _run_ros(args, names, lo, hi, logs) -> int:
    import rclpy
    from rclpy.action import ActionClient
    from rclpy.node import Node

    from ehss_msgs.action import Tune
    rclpy.init()
    node = Node('ehss_tune_cli')
    try:
        ac = ActionClient(node, Tune, f'{args.namespace.rstrip("/")}/ehss_tuner/tune')
        if not ac.wait_for_server(timeout_sec=10.0):
            print(f'tools/ehss tune: no tuner node at {args.namespace} (ros2 run ehss_tuner tuner)',
                  file=sys.stderr)
            return 3
        goal = Tune.Goal(controller=args.controller, gain_names=names, lower=lo, upper=hi, log_scale=logs,
                         reference=args.reference, duration=args.duration, colony_size=args.colony,
                         max_cycles=args.cycles, limit=args.limit, max_evaluations=args.max_evaluations,
                         variant=args.variant, phi_paper=args.phi_paper, seed=args.seed,
                         evaluator=args.evaluator, output_dir=str(Path(args.out).resolve()))

        def fb(msg) -> None:
            f = msg.feedback
            if not args.quiet:
                g = '  '.join(f'{n}={v:.6g}' for n, v in zip(f.gain_names, f.best_gains, strict=True))
                print(f'{_bar(f.cycle, args.cycles)} cycle {f.cycle} evals {f.evaluations} best '
                      f'{f.best_objective:.6g} {g}', flush=True)

        fut = ac.send_goal_async(goal, feedback_callback=fb)
        rclpy.spin_until_future_complete(node, fut)
        gh = fut.result()
        rf = gh.get_result_async()
        try:
            rclpy.spin_until_future_complete(node, rf)
        except KeyboardInterrupt:
            print('cancelling ...', flush=True)
            cf = gh.cancel_goal_async()
            rclpy.spin_until_future_complete(node, cf, timeout_sec=10)
            rclpy.spin_until_future_complete(node, rf, timeout_sec=60)
        r = rf.result().result
        if r.result.result != 1:
            print(f'tools/ehss tune: {r.result.error_message}', file=sys.stderr)
            return 1
        print(f'best objective {r.best_objective:.8g} at ' + ', '.join(
            f'{n} = {v:.8g}' for n, v in zip(r.gain_names, r.best_gains, strict=True))
            + f'; confirmed (HIL) {r.confirmed_objective:.8g}\nparams {r.params_file}'
            + f'\nhistory {r.history_file}'
            + (f'\nconfirmation bag {r.record_path}' if r.record_path else '')
            + (f'\nnote: {r.result.error_message}' if r.result.error_message else ''))
        return 0
    finally:
        node.destroy_node()
        rclpy.try_shutdown()

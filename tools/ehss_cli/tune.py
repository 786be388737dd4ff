"""`tools/ehss tune`: tune controller gains with ABC.

Default: in-process on the model evaluator (no ROS needed), e.g. the paper's run::

    tools/ehss tune --gain lambda=9:16 --gain gamma1=1e-10:1e-7:log --colony 50 --cycles 100 --out runs/paper
    tools/ehss tune --dask tcp://10.0.0.5:8786 ...        # the same run on a Dask cluster (same result)

``--ros`` sends the same request as an ``ehss_tuner/tune`` action goal to a tuner node and prints its
feedback; ``--evaluator hil`` (implies ``--ros``) runs every candidate as a lockstep episode over ROS::

    tools/ehss tune --evaluator hil --rigs 2 --cycles 2 --colony 4 --duration 1   # starts 2 rigs (+ a tuner)
    tools/ehss tune --evaluator hil --rigs /rigA,/rigB ...                         # attaches to running rigs
    tools/ehss tune --evaluator hil --in-process ...   # plant + controller nodes inside the tuner, no DDS

``--rigs N`` starts N rigs in namespaces /rig1 .. /rigN (lockstep plant with the paper's d = 0.1 m/s and a
controller; one ``ehss_controller rig`` process each when that composed entry point is installed) and a
tuner node when none answers at ``--namespace``; all of them are stopped at the end.  Results:
OUT/params.yaml (load it into the controller with ``--ros-args --params-file OUT/params.yaml``),
OUT/history.json, OUT/history.csv.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

HELP = ('tune controller gains with ABC (model evaluator in-process or on Dask, or the tune action of a '
        'tuner node)')
# publish_clock off: /clock is one global topic, N rigs would publish N interleaved clocks
RIG_PLANT = ['-p', 'mode:=lockstep', '-p', 'paused:=true', '-p', 'autostart:=false',
             '-p', 'publish_clock:=false', '-p', 'disturbance:=constant', '-p', 'dist_amplitude:=0.1']
#: how long the goal's acceptance is awaited before the handle is built from the goal's own id [s]
GOAL_RESPONSE_S = 10.0
#: exit codes (docs/reliability.md, "Exit and result codes"): 0 a finite best found and written
EXIT_OK = 0            # a finite best found, params.yaml written (a partial failure: counted in the output)
EXIT_FAILED = 1        # the run failed: no finite objective, every episode failed, the tuner refused
EXIT_BAD_INPUT = 2     # options or goal refused before anything ran
EXIT_NOT_READY = 3     # rigs or tuner not there / not ready
EXIT_INTERRUPTED = 130  # SIGINT/SIGTERM/SIGHUP: the run was cancelled; the best so far is printed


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


def _rigs(text: str) -> int | list[str]:
    """``--rigs``: a count (start that many) or namespaces separated by commas (attach)."""
    text = text.strip()
    if text.isdigit():
        n = int(text)
        if not 1 <= n <= 16:
            raise argparse.ArgumentTypeError(f'--rigs N needs 1 <= N <= 16 (got {n})')
        return n
    names = [t.strip() for t in text.split(',') if t.strip()]
    if not names:
        raise argparse.ArgumentTypeError('--rigs expects a count or namespaces, e.g. /rig1,/rig2')
    return names


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument('--controller', default='backstepping_paper',
                        help="law whose gains are tuned (default: the paper's law, as in its Table 2; "
                             'ehss_controller.experiments.TABLE2)')
    parser.add_argument('--gain', type=_gain, action='append', metavar='NAME=LO:HI[:log]',
                        help="a tuned gain and its bounds (repeat); default: the paper's lambda and gamma1")
    parser.add_argument('--reference', default='',
                        help="reference spec, e.g. step:0.3, sine:0.05,1 (default: the paper's 0.2 m step)")
    parser.add_argument('--duration', type=float, default=20.0, help='episode length [s]')
    parser.add_argument('--colony', type=int, default=50, help='colony size (food sources = colony / 2)')
    parser.add_argument('--cycles', type=int, default=100, help='ABC cycles')
    parser.add_argument('--limit', type=int, default=0,
                        help='abandonment limit (0: food sources x dimensions)')
    parser.add_argument('--max-evaluations', type=int, default=0, help='strict budget (0: from the cycles)')
    parser.add_argument('--variant', choices=('abc', 'gabc'), default='abc',
                        help='canonical ABC or gbest-guided ABC')
    parser.add_argument('--phi-paper', action='store_true', help="the paper's phi in [0, 1] (eq. 4.1)")
    parser.add_argument('--seed', type=int, default=0, help='seed of the optimiser and the episodes')
    parser.add_argument('--evaluator', choices=('model', 'hil'), default='model',
                        help='model (in-process kernels) or hil (lockstep episodes over ROS; implies --ros)')
    parser.add_argument('--dask', default='', metavar='tcp://HOST:PORT',
                        help='run the model evaluator on this Dask scheduler (its workers need this overlay)')
    parser.add_argument('--parallel', choices=('threads', 'processes'), default='threads',
                        help='in-process model evaluator: numba threads or a process pool')
    parser.add_argument('--ros', action='store_true', help='send a Tune goal to a tuner node')
    parser.add_argument('--namespace', default='/ehss', help='namespace of the tuner node (with --ros)')
    parser.add_argument('--rigs', type=_rigs, default=None, metavar='N|NS,NS',
                        help='hil: start N rigs (/rig1 .. /rigN) or use the rigs in these namespaces')
    parser.add_argument('--in-process', action='store_true',
                        help="hil: a plant and a controller node composed inside the tuner's process (no DDS "
                             "in the loop; the tuner's hil_rig:=in_process) instead of rigs")
    parser.add_argument('--rig-param', action='append', default=[], metavar='NAME:=VALUE',
                        help='extra parameter for the rigs --rigs N starts (ROS syntax), repeatable')
    parser.add_argument('--timeout', type=float, default=None, metavar='SECONDS',
                        help='with --ros: cancel the run if it has not ended after this long')
    parser.add_argument('--out', default='tuner_runs/latest', help='output folder')
    parser.add_argument('--quiet', action='store_true', help='no per-cycle progress lines')


def _bar(done: int, total: int, width: int = 24) -> str:
    k = int(width * min(done, total) / max(total, 1))
    return '[' + '#' * k + '.' * (width - k) + ']'


def run(args: argparse.Namespace) -> int:
    if args.gain:
        gains = args.gain
    else:  # the paper's Table 2 box (lambda, gamma1)
        from ehss_controller.experiments import TABLE2
        gains = list(zip(TABLE2.names, TABLE2.lower, TABLE2.upper, TABLE2.log_scale, strict=True))
    names = [g[0] for g in gains]
    lo, hi, logs = [g[1] for g in gains], [g[2] for g in gains], [g[3] for g in gains]
    if args.in_process and (args.evaluator != 'hil' or args.rigs is not None):
        print('tools/ehss tune: --in-process is for --evaluator hil, without --rigs (the rig is composed '
              "inside the tuner's process)", file=sys.stderr)
        return 2
    if args.ros or args.evaluator == 'hil':
        if args.dask:
            print('tools/ehss tune: --dask is for the in-process run; a tuner node takes it as its '
                  'dask_address parameter', file=sys.stderr)
            return 2
        return _run_ros(args, names, lo, hi, logs)
    if args.rigs is not None:
        print('tools/ehss tune: --rigs needs --evaluator hil', file=sys.stderr)
        return 2
    return _run_local(args, names, lo, hi, logs)


# ---------------------------------------------------------------------------------------- in-process
def _run_local(args, names, lo, hi, logs) -> int:
    from ehss_tuner.abc import ABC
    from ehss_tuner.episodes import EpisodeError, EpisodeSpec, validate_gains
    from ehss_tuner.evaluators import ModelEvaluator, reference_text
    from ehss_tuner.results import write_results
    why = validate_gains(args.controller, names)
    if why:
        print(f'tools/ehss tune: {why}', file=sys.stderr)
        return 2
    try:
        from ehss_controller.reference import problem
        try:
            ref = reference_text(args.reference) if args.reference else ''
            why = problem(ref) if ref else ''   # finite, inside the envelope, its CSV loads
        except ValueError as exc:
            why = str(exc)
        if why:
            raise ValueError(f'bad reference {args.reference!r}: {why}')
        opt = ABC(lo, hi, seed=args.seed, colony_size=args.colony, limit=args.limit or None,
                  max_cycles=args.cycles, max_evaluations=args.max_evaluations or None, log_scale=logs,
                  variant=args.variant, phi_paper=args.phi_paper)
        ev = ModelEvaluator(names, EpisodeSpec(law=args.controller, reference=ref, duration=args.duration,
                                               seed=args.seed),
                            parallel=args.parallel, dask=args.dask or None,
                            log=lambda text: print(f'\n{text}', flush=True))
    except (ValueError, EpisodeError) as exc:
        print(f'tools/ehss tune: {exc}', file=sys.stderr)
        return 2
    t0 = time.perf_counter()
    try:
        res = opt.run(ev, callback=lambda rec: _progress(args, opt, names, rec, t0))
    except KeyboardInterrupt:
        opt.stop('interrupted')
        res = opt.result()
    finally:
        ev.close()
    print()
    files = write_results(args.out, res, args.controller, names,
                          comment=f'tools/ehss tune: best of {res.evaluations} model evaluations, '
                                  f'objective {res.f!r}')
    where = f'Dask at {args.dask}' if args.dask else 'in-process'
    best = ', '.join(f'{n} = {v:.8g}' for n, v in zip(names, res.x, strict=True))
    wrote = ', '.join(Path(f).name for f in files.values())
    print(f'best objective {res.f:.8g} at {best}'
          + f' ({res.evaluations} evaluations {where}, {res.cycles} cycles, stop: {res.stop_reason}, '
          f'{time.perf_counter() - t0:.1f} s)\nwrote {wrote} in {args.out}')
    for note in ev.lost:
        print(f'lost: {note}')
    if 'params' not in files:
        print(f'tools/ehss tune: no candidate gave a finite objective (best {res.f}): no params.yaml written',
              file=sys.stderr)
        return EXIT_FAILED
    return EXIT_INTERRUPTED if res.stop_reason == 'interrupted' else 0


def _progress(args, opt, names, rec, t0: float) -> None:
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


# ---------------------------------------------------------------------------------------- rigs
def start_rigs(n: int, *, prefix: str = '/rig', params: list[str] = (), log_dir: Path | None = None,
               composed: bool | None = None) -> tuple[list[str], list]:
    """Start ``n`` lockstep rigs in ``prefix1`` .. ``prefixN``: one ``ehss_controller rig`` process each (the
    composed plant + controller) when installed and ``composed`` is not False, else a plant and a controller
    process.  Returns (namespaces, managed processes)."""
    from ehss_lab import runtime
    if composed is None:
        composed = runtime.executable_path('ehss_controller', 'rig').exists()
    extra = [a for p in params for a in ('-p', p)]
    spaces, procs = [f'{prefix}{i + 1}' for i in range(n)], []
    try:
        for ns in spaces:
            ros = ['--ros-args', '-r', f'__ns:={ns}']
            if composed:
                procs.append(runtime.start_executable('ehss_controller', 'rig', [*ros, *RIG_PLANT, *extra],
                                                      lifetime=None, log_dir=log_dir, name=f'rig{ns}'))
                continue
            procs.append(runtime.start_executable('ehss_plant', 'plant', [*ros, *RIG_PLANT, *extra],
                                                  lifetime=None, log_dir=log_dir,
                                                  name=f'plant{ns.replace("/", "_")}'))
            procs.append(runtime.start_executable('ehss_controller', 'controller', ros, lifetime=None,
                                                  log_dir=log_dir, name=f'controller{ns.replace("/", "_")}'))
    except BaseException:
        runtime.stop_all(procs)
        raise
    return spaces, procs


def wait_rigs(context, spaces: list[str], timeout: float = 60.0) -> dict[str, str]:
    """The rigs of ``spaces`` that are not ready within ``timeout`` s (services up, both nodes said
    ``ready``): namespace -> reason."""
    from ehss_tuner.hil import Rig
    rigs = [Rig(ns, context=context) for ns in spaces]
    try:
        end = time.monotonic() + timeout
        why = {}
        for r in rigs:
            left = max(0.1, end - time.monotonic())
            why[r.name] = r.not_ready(timeout=left, startup=left)
        return {k: v for k, v in why.items() if v}
    finally:
        for r in rigs:
            r.close()


# ---------------------------------------------------------------------------------------- over ROS
class _Feedback:
    """Prints the Tune feedback: a line per cycle, a refreshed per-rig line on a terminal, every loss."""

    def __init__(self, args) -> None:
        self.args, self.tty, self.lost, self.last = args, sys.stdout.isatty(), 0, 0.0

    def __call__(self, msg) -> None:
        f = msg.feedback
        for text in list(f.lost)[self.lost:]:
            print(f'\nlost: {text}', flush=True)
        self.lost = max(self.lost, len(f.lost))
        if self.args.quiet:
            return
        if f.cycle_end:
            g = '  '.join(f'{n}={v:.6g}' for n, v in zip(f.gain_names, f.best_gains, strict=True))
            print(('\r' if self.tty else '') + f'{_bar(f.cycle, self.args.cycles)} cycle {f.cycle} evals '
                  f'{f.evaluations} best {f.best_objective:.6g} {g}' + ' ' * 20, flush=True)
        elif self.tty and f.rig_names and time.monotonic() - self.last > 0.25:
            self.last = time.monotonic()
            rigs = '  '.join(f'{n} {s} {st}/{ns} ({e} done)' for n, s, st, ns, e in zip(
                f.rig_names, f.rig_states, f.rig_steps, f.rig_episode_steps, f.rig_episodes, strict=True))
            print(f'\r  phase {f.phase_done}/{f.phase_size}  {rigs}', end='', flush=True)


def _ensure_tuner(node, ac, args, started: list) -> bool:
    """The tuner's action server answers (a tuner is started when this run started the rigs, or for
    ``--in-process``)."""
    if ac.wait_for_server(timeout_sec=3.0):
        return True
    if not (isinstance(args.rigs, int) or args.in_process):
        return ac.wait_for_server(timeout_sec=7.0)
    from ehss_lab import runtime
    print(f'starting a tuner node in {args.namespace}', flush=True)
    argv = ['--ros-args', '-r', f'__ns:={args.namespace}', '-p', 'progress:=false']
    if args.in_process:
        argv += ['-p', 'hil_rig:=in_process']
    started.append(runtime.start_executable('ehss_tuner', 'tuner', argv, lifetime=None))
    return ac.wait_for_server(timeout_sec=60.0)


def _tuner_hil_rig(node, args) -> str:
    """The running tuner's ``hil_rig`` parameter ('' when it does not answer)."""
    from rcl_interfaces.srv import GetParameters

    from ehss_common import services
    client = node.create_client(GetParameters, f'{args.namespace.rstrip("/")}/ehss_tuner/get_parameters')
    try:
        if not client.wait_for_service(timeout_sec=5.0):
            return ''

        def wait(fut, seconds: float) -> bool:
            import rclpy
            rclpy.spin_until_future_complete(node, fut, timeout_sec=seconds)
            return fut.done()
        res = services.call(client, GetParameters.Request(names=['hil_rig']), wait, 10.0)
        return str(res.values[0].string_value) if res is not None and res.values else ''
    finally:
        node.destroy_client(client)


def _goal(args, names, lo, hi, logs, rigs: list[str]):
    from ehss_msgs.action import Tune
    return Tune.Goal(controller=args.controller, gain_names=names, lower=lo, upper=hi, log_scale=logs,
                     reference=args.reference, duration=args.duration, colony_size=args.colony,
                     max_cycles=args.cycles, limit=args.limit, max_evaluations=args.max_evaluations,
                     variant=args.variant, phi_paper=args.phi_paper, seed=args.seed, evaluator=args.evaluator,
                     output_dir=str(Path(args.out).resolve()), rigs=rigs)


def _wait_result(node, ac, rf, timeout: float | None) -> str:
    """Spin until the result arrives: '' when it did, else why not (the tuner went away, the time is up)."""
    import rclpy
    end = None if timeout is None else time.monotonic() + timeout
    gone = None
    while not rf.done():
        rclpy.spin_until_future_complete(node, rf, timeout_sec=0.2)  # a signal is seen within 0.2 s
        if end is not None and time.monotonic() > end:
            return f'no result within --timeout {timeout:g} s'
        gone = None if ac.server_is_ready() else (gone or time.monotonic())
        if gone is not None and time.monotonic() - gone > 10.0:
            return 'the tuner node went away'
    return ''


def _goal_handle(node, ac, goal, args):
    """Send the goal; its handle once accepted, else None (said on stderr).

    A tuner started a moment ago may not yet have discovered this client's response reader, and Fast DDS
    then drops the goal's response (the tuner logs "failed to send response (timeout)") although the goal
    runs.  The goal's id is ours, so without a response after ``GOAL_RESPONSE_S`` the handle is built
    from it: asking for the result of a goal the tuner never received answers STATUS_UNKNOWN at once."""
    import uuid

    import rclpy
    from rclpy.action.client import ClientGoalHandle
    from unique_identifier_msgs.msg import UUID

    from ehss_msgs.action import Tune
    goal_id = UUID(uuid=list(uuid.uuid4().bytes))
    fut = ac.send_goal_async(goal, feedback_callback=_Feedback(args), goal_uuid=goal_id)
    rclpy.spin_until_future_complete(node, fut, timeout_sec=GOAL_RESPONSE_S)
    if fut.done():
        gh = fut.result()
        if gh is not None and gh.accepted:
            return gh
        print('tools/ehss tune: the tuner refused the goal', file=sys.stderr)
        return None
    print(f'tools/ehss tune: no answer to the goal within {GOAL_RESPONSE_S:g} s; asking the tuner for its '
          'result', flush=True)
    return ClientGoalHandle(ac, goal_id, Tune.Impl.SendGoalService.Response(accepted=True))


def _send(node, ac, goal, args):
    """Send the goal, print feedback, cancel on Ctrl-C or at --timeout; returns the result message."""
    import rclpy
    from action_msgs.msg import GoalStatus
    gh = _goal_handle(node, ac, goal, args)
    if gh is None:
        return None, False
    rf = gh.get_result_async()
    interrupted = False
    try:
        why = _wait_result(node, ac, rf, args.timeout)
    except KeyboardInterrupt:   # SIGINT, SIGTERM, SIGHUP (tools/ehss main): cancel, report the best so far
        why, interrupted = 'interrupted', True
    if why:
        print(f'\n{why}: cancelling ...', flush=True)
        cf = gh.cancel_goal_async()
        rclpy.spin_until_future_complete(node, cf, timeout_sec=10)
        rclpy.spin_until_future_complete(node, rf, timeout_sec=60)
    if not rf.done():
        return None, interrupted
    if rf.result().status == GoalStatus.STATUS_UNKNOWN:
        print('tools/ehss tune: the tuner does not know the goal (it never arrived)', file=sys.stderr)
        rclpy.spin_until_future_complete(node, gh.cancel_goal_async(), timeout_sec=5)  # should it arrive late
        return None, interrupted
    return rf.result().result, interrupted


def _report(r, interrupted: bool = False) -> int:
    """Print the result; the exit code (``EXIT_*``)."""
    import math

    from ehss_msgs.msg import Result
    if r is None:
        print('tools/ehss tune: no result from the tuner', file=sys.stderr)
        return EXIT_FAILED
    for text in r.lost:
        print(f'lost: {text}')
    best = (', '.join(f'{n} = {v:.8g}' for n, v in zip(r.gain_names, r.best_gains, strict=True))
            if len(r.best_gains) == len(r.gain_names) else '')
    have_best = math.isfinite(r.best_objective) and bool(r.params_file)
    if r.result.result != Result.RESULT_OK:
        print(f'tools/ehss tune: {r.result.error_message}', file=sys.stderr)
        if have_best:   # cancelled or stopped: what was found so far
            print(f'best so far {r.best_objective:.8g} at {best} ({r.evaluations} evaluations)\n'
                  f'params {r.params_file}\nhistory {r.history_file}')
        if interrupted:
            return EXIT_INTERRUPTED
        return {Result.RESULT_INCORRECT_STATE: EXIT_NOT_READY}.get(r.result.result, EXIT_FAILED)
    print(f'\nbest objective {r.best_objective:.8g} at {best}'
          + f'; confirmed (HIL) {r.confirmed_objective:.8g}\nparams {r.params_file}\nhistory {r.history_file}'
          + (f'\nconfirmation bag {r.record_path}' if r.record_path else '')
          + (f'\n{r.failed_evaluations} of {r.evaluations} evaluations failed'
             if r.failed_evaluations else '')
          + (f'\nnote: {r.result.error_message}' if r.result.error_message else ''))
    return 0


def _run_ros(args, names, lo, hi, logs) -> int:
    import rclpy
    from rclpy.action import ActionClient
    from rclpy.node import Node
    from rclpy.signals import SignalHandlerOptions

    from ehss_lab import runtime
    from ehss_msgs.action import Tune
    started: list = []
    rclpy.init(signal_handler_options=SignalHandlerOptions.NO)  # SIGINT/TERM/HUP: KeyboardInterrupt
    node = Node('ehss_tune_cli')
    try:
        rigs = list(args.rigs) if isinstance(args.rigs, list) else []
        if isinstance(args.rigs, int):
            rigs, procs = start_rigs(args.rigs, params=args.rig_param)
            started += procs
            print(f'started {len(rigs)} rig(s): {", ".join(rigs)}', flush=True)
        missing = wait_rigs(node.context, rigs) if rigs else []
        if missing:
            print('tools/ehss tune: rig(s) not ready: '
                  + '; '.join(f'{ns}: {why}' for ns, why in missing.items()), file=sys.stderr)
            return 3
        ac = ActionClient(node, Tune, f'{args.namespace.rstrip("/")}/ehss_tuner/tune')
        if not _ensure_tuner(node, ac, args, started):
            print(f'tools/ehss tune: no tuner node at {args.namespace} (ros2 run ehss_tuner tuner)',
                  file=sys.stderr)
            return 3
        if args.in_process and not started and _tuner_hil_rig(node, args) != 'in_process':
            print(f'tools/ehss tune: the tuner at {args.namespace} runs HIL on rigs over DDS (hil_rig is not '
                  'in_process): set its parameter hil_rig to in_process, or stop it and run this again',
                  file=sys.stderr)
            return 2
        return _report(*_send(node, ac, _goal(args, names, lo, hi, logs, rigs), args))
    finally:
        node.destroy_node()
        rclpy.try_shutdown()
        runtime.stop_together(started)   # rigs and tuner at once: gone within one grace period

"""The tuner node: ``ros2 run ehss_tuner tuner`` (node ``ehss_tuner``, namespace ``/ehss``).

Thin wrapper around the pure core (``abc``, ``evaluators``, ``requests``, ``results``) and the HIL client
(``hil``):

- service ``ehss_tuner/run_episode`` (ehss_msgs/srv/RunEpisode): one episode, ``model`` or ``hil``
  (empty evaluator field: ``hil``), optionally recorded to a rosbag2/MCAP folder;
- action ``ehss_tuner/tune`` (ehss_msgs/action/Tune): a whole ABC run (empty evaluator: ``model``) driven
  by ``ABC.run`` with a cancel check; feedback after every cycle and, over HIL, after every episode with
  per-rig progress.  Results in ``output_dir``: ``params.yaml``, ``history.json`` / ``history.csv``, and
  for ``model`` runs the HIL confirmation bag ``confirm_bag/``.
- every request is answered (OK, or an error ``Result`` with the reason); a request the tuner cannot
  serve changes nothing; every HIL run puts the rigs' ``paused`` / ``max_steps`` and the controller's
  law, reference and gains back as it found them, also when it fails, is cancelled or the node is
  stopped with SIGINT / SIGTERM.

One request runs at a time (a second one gets RESULT_INCORRECT_STATE).
"""

from __future__ import annotations

import math
import sys
import threading
import time
import traceback
from pathlib import Path

import numpy as np
from rclpy.action import ActionServer, CancelResponse, GoalResponse
from rclpy.callback_groups import ReentrantCallbackGroup
from rclpy.executors import MultiThreadedExecutor
from rclpy.node import Node

from ehss_common.node_main import run_node
from ehss_common.parameters import StartupError, declare, watch
from ehss_common.throttle import Throttle
from ehss_msgs.action import Tune
from ehss_msgs.msg import Result
from ehss_msgs.srv import RunEpisode

from .episodes import Cancelled, EpisodeError, EpisodeSpec, validate_gains
from .evaluators import ModelEvaluator, metric_lists
from .hil import HilEvaluator, Rig
from .param_specs import TABLE, split_rigs
from .requests import Limits, NotFound, Refused, TunePlan, Unsupported, episode_plan, parse_rigs, tune_plan
from .results import record_model_episode, write_results
from .rigs import RigUnusable


class AllFailed(EpisodeError):
    """Every episode of the first batch failed: the run stops (the reason says why)."""


def _code(exc: Exception) -> int:
    if isinstance(exc, RigUnusable):
        return Result.RESULT_INCORRECT_STATE
    if isinstance(exc, Unsupported):
        return Result.RESULT_FEATURE_UNSUPPORTED
    if isinstance(exc, NotFound):
        return Result.RESULT_NOT_FOUND
    return Result.RESULT_OPERATION_FAILED


class TunerNode(Node):
    """Runs episodes and ABC tuning runs on request."""

    def __init__(self, **kwargs) -> None:
        super().__init__('ehss_tuner', namespace=kwargs.pop('namespace', '/ehss'), **kwargs)
        declare(self, TABLE)   # start-up values validated (StartupError -> exit 2 with the reason)
        self._claim = self._claim_name()   # after the values: a bad value is refused for itself
        watch(self, TABLE)     # run-time changes validated with a reason; values are read when used
        self._busy = threading.Lock()
        self.stopping = threading.Event()   # set on SIGINT/SIGTERM: running work stops and restores the lab
        self._cg = ReentrantCallbackGroup()
        self.create_service(RunEpisode, 'ehss_tuner/run_episode', self._srv_run_episode,
                            callback_group=self._cg)
        self._action = ActionServer(self, Tune, 'ehss_tuner/tune', execute_callback=self._execute_tune,
                                    goal_callback=lambda g: GoalResponse.ACCEPT,
                                    cancel_callback=lambda g: CancelResponse.ACCEPT, callback_group=self._cg)
        self.get_logger().info('tuner ready: service ehss_tuner/run_episode, action ehss_tuner/tune')

    def _claim_name(self):
        """One tuner per name in a domain: two would both accept every goal and drive the same rigs
        (``ehss_common.locks``; released when this process ends, however it ends). StartupError (exit 2)
        naming the running one."""
        from ehss_common.locks import Claim, ClaimError, domain_key
        fqn = self.get_fully_qualified_name()
        try:
            return Claim.take('tuner', domain_key(fqn), f'tuner {fqn}')
        except (ClaimError, OSError) as exc:
            super().destroy_node()
            raise StartupError(f'another tuner runs as {fqn} in this ROS domain ({exc}): two tuners of one '
                               'name would both take every goal; stop it, or start this one under another '
                               'name or namespace') from None

    def destroy_node(self) -> None:
        claim = getattr(self, '_claim', None)
        if claim is not None:
            claim.release()
        super().destroy_node()

    # ------------------------------------------------------------------ parameters
    def _p(self, name: str):
        return self.get_parameter(name).value

    def busy(self) -> bool:
        """True while a request runs."""
        return self._busy.locked()

    def _why_busy(self) -> str:
        return 'tuner is shutting down' if self.stopping.is_set() else 'tuner busy with another run'

    def _rigs(self, override: list[str] | None = None) -> list[str]:
        if override:
            return override
        listed = parse_rigs(split_rigs(self._p('rigs')))
        return listed or [self._p('plant_namespace') or self.get_namespace()]

    def _limits(self) -> Limits:
        return Limits(max_episode_steps=int(self._p('max_episode_steps')),
                      dt=min(0.001, 1.0 / float(self._p('control_rate_hz'))))

    def _spec(self, law: str, ref: str, duration: float, seed: int) -> EpisodeSpec:
        return EpisodeSpec(law=law, reference=ref, duration=duration, seed=seed,
                           gamma1=float(self._p('gamma1')), gamma2=float(self._p('gamma2')),
                           control_rate_hz=float(self._p('control_rate_hz')))

    def _hil(self, names, spec: EpisodeSpec, rigs: list[str], cancel=None) -> HilEvaluator:
        """The HIL evaluator on ``rigs``, or (``hil_rig: in_process``) on one rig composed in this process
        whose plant is the model evaluator's (``model_plant``)."""
        in_process = self._p('hil_rig') == 'in_process'
        if in_process:
            from .inprocess import DEFAULT_NAMESPACE
            spec.plant, src = self._model_plant()
            rigs = [self.get_namespace().rstrip('/') + DEFAULT_NAMESPACE]
            self.get_logger().info(f'HIL on a plant + controller composed in this process ({src} plant)')
        return HilEvaluator(names, spec, rigs=rigs, context=self.context,
                            timeout=float(self._p('episode_timeout')),
                            step_timeout=float(self._p('step_timeout')),
                            cancel=cancel or self.stopping.is_set,
                            max_steps=int(self._p('max_episode_steps')), in_process=in_process,
                            holder=f'tuner {self.get_fully_qualified_name()}', hurry=self.stopping.is_set)

    def _model_plant(self):
        """(PlantParams, where it came from) according to parameter model_plant."""
        from ehss_controller.closed_loop import paper_step_plant
        from ehss_plant.param_specs import params_from_values
        mode = self._p('model_plant')
        if mode == 'paper':
            return paper_step_plant(), 'paper'
        rig = Rig(self._rigs()[0], context=self.context, timeout=min(5.0, float(self._p('episode_timeout'))))
        try:
            if rig.cli_plant_get.wait_for_service(timeout_sec=1.0 if mode == 'auto' else 5.0):
                return params_from_values(rig.plant_parameters()), 'plant node'
        except EpisodeError as exc:
            if mode == 'node':
                raise
            self.get_logger().warning(f'model plant: {exc}; using the paper plant')
        finally:
            rig.close()
        if mode == 'node':
            raise EpisodeError('model_plant is node but the plant node does not answer')
        return paper_step_plant(), 'paper'

    def _model(self, names, spec: EpisodeSpec, cancel=None, *, parallel: bool = False) -> ModelEvaluator:
        spec.plant, src = self._model_plant()
        self.get_logger().info(f'model evaluator on the {src} plant')
        if not parallel:
            return ModelEvaluator(names, spec, cancel=cancel)
        return ModelEvaluator(names, spec, parallel=self._p('model_parallel'),
                              workers=int(self._p('model_workers')) or None,
                              dask=self._p('dask_address') or None,
                              cancel=cancel, log=self.get_logger().warning)

    # ------------------------------------------------------------------ run_episode
    def _srv_run_episode(self, req: RunEpisode.Request, resp: RunEpisode.Response) -> RunEpisode.Response:
        """Answer every request: OK with the episode, or an error Result with the reason."""
        t0 = time.perf_counter()
        resp.objective = math.nan
        try:
            plan = episode_plan(req, self._limits())
        except Refused as exc:
            resp.result = Result(result=_code(exc), error_message=str(exc))
            return resp
        if self.stopping.is_set() or not self._busy.acquire(blocking=False):
            resp.result = Result(result=Result.RESULT_INCORRECT_STATE, error_message=self._why_busy())
            return resp
        try:
            m, note = self._run_episode(plan)
            resp.objective = float(m['objective'])
            resp.metric_names, resp.metric_values = metric_lists(m)
            resp.steps = int(m['steps'])
            resp.record_path = plan.record_path
            resp.result = Result(result=Result.RESULT_OK, error_message=note)
        except (Refused, EpisodeError, Cancelled, ValueError, OSError) as exc:
            resp.result = Result(result=_code(exc), error_message=str(exc) or type(exc).__name__)
        except Exception as exc:  # noqa: BLE001 - a service answers every request; the trace goes to the log
            self.get_logger().error(f'run_episode failed:\n{traceback.format_exc()}')
            resp.result = Result(result=Result.RESULT_OPERATION_FAILED,
                                 error_message=f'{type(exc).__name__}: {exc}')
        finally:
            self._busy.release()
        resp.wall_time = time.perf_counter() - t0
        return resp

    def _run_episode(self, plan) -> tuple[dict, str]:
        spec = self._spec(plan.controller, plan.reference, plan.duration, plan.seed)
        if plan.evaluator == 'model':
            ev = self._model(plan.names, spec, cancel=self.stopping.is_set)
            m = ev.evaluate(np.asarray(plan.values, dtype=float)[None, :] if plan.names else np.zeros((1, 0)))
            m = {k: float(np.asarray(v)[0]) for k, v in m.items()}
            m['steps'] = spec.ticks()
            if plan.record_path:
                record_model_episode(ev, plan.values, plan.record_path, self._rigs()[0])
            return m, ''
        hil = self._hil(plan.names, spec, self._rigs()[:1])
        try:
            if not spec.law:  # empty controller field: the controller node's present law
                spec.law = hil.rigs[0].controller_law()
                why = validate_gains(spec.law, plan.names, plan.values)
                if why:
                    raise NotFound(why) if 'unknown' in why else Refused(why)
            hil.open()
            m = hil.run_episode(plan.values, record_path=plan.record_path)
        finally:
            note = hil.close()
        return m, note

    # ------------------------------------------------------------------ tune
    def _tune_result(self, code: int, why: str) -> Tune.Result:
        res = Tune.Result()
        res.result = Result(result=code, error_message=why)
        res.best_objective = math.nan
        res.confirmed_objective = math.nan
        return res

    def _execute_tune(self, goal_handle) -> Tune.Result:
        """Answer every goal: refused (ABORTED with the reason), or run it to SUCCEEDED / CANCELED."""
        try:
            plan = tune_plan(goal_handle.request, self._limits(), self._p('output_dir'))
        except Refused as exc:
            self.get_logger().error(f'tune refused: {exc}')
            goal_handle.abort()
            return self._tune_result(_code(exc), str(exc))
        if self.stopping.is_set() or not self._busy.acquire(blocking=False):
            goal_handle.abort()
            return self._tune_result(Result.RESULT_INCORRECT_STATE, self._why_busy())
        code = Result.RESULT_OPERATION_FAILED
        try:
            return TuneRun(self, goal_handle, plan).run()
        except (Refused, EpisodeError, ValueError, OSError) as exc:
            why, code = str(exc) or type(exc).__name__, _code(exc)
        except Exception as exc:  # noqa: BLE001 - an action answers every goal; the trace goes to the log
            self.get_logger().error(f'tune failed:\n{traceback.format_exc()}')
            why = f'{type(exc).__name__}: {exc}'
        finally:
            self._busy.release()
        self.get_logger().error(f'tune failed: {why}')
        goal_handle.abort()
        return self._tune_result(code, why)


class TuneRun:
    """One Tune goal: evaluator, ``ABC.run`` with a cancel check, feedback, results, confirmation."""

    def __init__(self, node: TunerNode, goal_handle, plan: TunePlan) -> None:
        self.node, self.gh, self.plan = node, goal_handle, plan
        self.opt = plan.optimiser
        self.t0 = time.perf_counter()
        self.ev = None
        self._last_fb = 0.0
        self._lost_logged = 0
        self.failed = 0                 # evaluations that failed (scored +inf)
        self.last_error = ''
        self.all_failed = ''             # why the run stopped early: the first batch failed entirely
        self._batches = 0
        self._fail_log = Throttle()

    def cancel(self) -> bool:
        return self.gh.is_cancel_requested or self.node.stopping.is_set()

    def run(self) -> Tune.Result:
        p, node = self.plan, self.node
        out_dir = Path(p.output_dir).expanduser()
        out_dir.mkdir(parents=True, exist_ok=True)  # before the lab is touched: a bad folder changes nothing
        spec = node._spec(p.controller, p.reference, p.duration, p.seed)
        self.ev = self._evaluator(spec)
        cancelled = False
        try:
            self.opt.run(self._scored, callback=self._cycle_done, cancel=self.cancel)
        except Cancelled:
            self.opt.stop('cancelled')
        except AllFailed as exc:
            self.opt.stop('every episode failed')
            self.all_failed = str(exc)
        finally:
            cancelled = self.opt.stop_reason == 'cancelled'
            note = self.ev.close() or ''
            lost = self._lost()
        result = self.opt.result()
        files = write_results(out_dir, result, p.controller, p.names, comment=(
            f'ehss_tuner: best of {result.evaluations} evaluations ({p.evaluator}), objective {result.f!r}\n'
            f'reference {p.reference or "default"}, duration {p.duration} s, seed {p.seed}, '
            f'stop: {result.stop_reason}'))
        res = self._result(result, files, lost)
        notes = [note] if note else []
        if (p.evaluator == 'model' and not cancelled and node._p('confirm') and np.all(np.isfinite(result.x))
                and math.isfinite(result.f)):
            notes += self._confirm(spec, result.x, out_dir, res)
        return self._finish(res, cancelled, notes, result)

    # ----------------------------------------------------------------- pieces
    def _evaluator(self, spec: EpisodeSpec):
        p, node = self.plan, self.node
        if p.evaluator == 'model':
            ev = node._model(p.names, spec, cancel=self.cancel, parallel=True)
            node.get_logger().info(f'tune {p.controller} {p.names} on the model, budget '
                                   f'{self.opt.max_evaluations} evaluations')
            return ev
        ev = node._hil(p.names, spec, node._rigs(p.rigs), cancel=self.cancel)
        try:
            ev.open()
        except BaseException:
            ev.close()
            raise
        ev.on_progress = self._episode_done
        node.get_logger().info(f'tune {p.controller} {p.names} over HIL on {len(ev.live)} rig(s) '
                               f'{[r.name for r in ev.live]}, budget {self.opt.max_evaluations} episodes')
        return ev

    def _scored(self, X: np.ndarray) -> np.ndarray:
        vals = self.ev(X)
        errors = getattr(self.ev, 'errors', None) or []
        self._batches += 1
        if self._batches == 1 and len(errors) >= len(vals) > 0:
            self.failed += len(errors)
            self.last_error = str(errors[-1])
            self._lost()
            raise AllFailed(f'all {len(vals)} episodes of the first batch failed, the run was stopped; '
                            f'last: {errors[-1]}')
        for err in errors:  # HIL: failed episodes score +inf
            self.failed += 1
            self.last_error = str(err)
            note = self._fail_log()
            if note is not None:
                self.node.get_logger().warning(f'episode failed (scored +inf; tuning carries on; '
                                               f'{self.failed} failed so far): {err}{note}')
        self._lost()
        return vals

    def _lost(self) -> list[str]:
        if isinstance(self.ev, HilEvaluator):
            lost = [f'rig {ns}: {why}' for ns, why in self.ev.lost] + list(self.ev.notes)
        else:
            lost = self.ev.lost
        for text in lost[self._lost_logged:]:
            self.node.get_logger().warning(text)
        self._lost_logged = len(lost)
        return lost

    def _feedback(self, cycle_end: bool) -> Tune.Feedback:
        opt = self.opt
        fb = Tune.Feedback(cycle=opt.cycle, evaluations=opt.evaluations, best_objective=float(opt.best_f),
                           gain_names=self.plan.names, best_gains=[float(v) for v in opt.best_x],
                           cycle_end=cycle_end, lost=self._lost())
        if isinstance(self.ev, HilEvaluator):
            prog = self.ev.progress()
            fb.phase_done, fb.phase_size = self.ev.batch_done, self.ev.batch_size
            fb.rig_names = [r.namespace for r in prog]
            fb.rig_states = [r.state for r in prog]
            fb.rig_episodes = [r.episodes for r in prog]
            fb.rig_steps = [r.step for r in prog]
            fb.rig_episode_steps = [r.steps for r in prog]
        return fb

    def _episode_done(self) -> None:
        now = time.monotonic()
        if now - self._last_fb >= 0.25:
            self._last_fb = now
            self.gh.publish_feedback(self._feedback(False))

    def _cycle_done(self, rec) -> None:
        self.gh.publish_feedback(self._feedback(True))
        if self.node._p('progress'):
            opt, names = self.opt, self.plan.names
            gains = '  '.join(f'{n}={v:.6g}' for n, v in zip(names, rec.best_x, strict=True))
            print(f'[ehss_tuner] cycle {rec.cycle:4d}/{opt.max_cycles}  evals {rec.evaluations:6d}/'
                  f'{opt.max_evaluations}  best {rec.best_f:.6g}  {gains}  '
                  f'{time.perf_counter() - self.t0:7.1f} s',
                  flush=True)

    def _result(self, result, files: dict, lost: list[str]) -> Tune.Result:
        res = Tune.Result()
        res.gain_names = self.plan.names
        res.best_gains = [float(v) for v in result.x]
        res.best_objective = float(result.f)
        res.evaluations = int(result.evaluations)
        res.cycles = int(result.cycles)
        res.history_file = str(files['history_json'])
        res.params_file = str(files.get('params', ''))
        res.confirmed_objective = math.nan
        res.lost = lost
        res.failed_evaluations = int(self.failed)
        return res

    def _confirm(self, spec: EpisodeSpec, x: np.ndarray, out_dir: Path, res: Tune.Result) -> list[str]:
        """Re-run the best model candidate as a recorded HIL episode (notes for the result message)."""
        node = self.node
        hil = node._hil(self.plan.names, spec, node._rigs(self.plan.rigs)[:1])
        note = ''
        try:
            if hil.rigs[0].available(timeout=2.0):
                hil.open(wait=2.0)
                bag = out_dir / 'confirm_bag'
                if bag.exists():
                    bag = out_dir / f'confirm_bag_{time.strftime("%Y%m%d_%H%M%S")}'
                m = hil.run_episode(x, record_path=str(bag))
                res.confirmed_objective = float(m['objective'])
                res.record_path = str(bag)
            else:
                note = 'HIL confirmation skipped: plant/controller nodes not available'
        except (EpisodeError, Cancelled) as exc:
            note = f'HIL confirmation failed: {exc}'
        finally:
            restore = hil.close()
        notes = [n for n in (note, restore) if n]
        for n in notes:
            node.get_logger().warning(n)
        return notes

    def _finish(self, res: Tune.Result, cancelled: bool, notes: list[str], result) -> Tune.Result:
        """The outcome: OK (SUCCEEDED) only when a finite best exists and the run was not cut short; a
        partial failure says how many evaluations failed; a run with no finite objective fails."""
        node = self.node
        n = int(result.evaluations) + (self.failed if self.all_failed else 0)
        failed = (f'{self.failed} of {n} evaluations failed (scored +inf; last: {self.last_error})'
                  if self.failed else '')
        partial = [failed] if failed else []
        best = f'best so far {result.f:.6g} after {result.evaluations} evaluations'
        if cancelled and node.stopping.is_set():
            why = '; '.join(['tuner stopped (SIGINT/SIGTERM): ' + best, *notes, *partial])
            res.result = Result(result=Result.RESULT_OPERATION_FAILED, error_message=why)
            self.gh.abort()
        elif cancelled:
            why = '; '.join(['cancelled: ' + best, *notes, *partial])
            res.result = Result(result=Result.RESULT_OPERATION_FAILED, error_message=why)
            self.gh.canceled()
        elif self.all_failed or not math.isfinite(result.f):
            why = self.all_failed or (f'no evaluation succeeded: {failed}' if failed else
                                      f'no candidate of {n} evaluations gave a finite objective '
                                      f'(best {result.f}); nothing to report')
            res.result = Result(result=Result.RESULT_OPERATION_FAILED,
                                error_message='; '.join([why, *notes]))
            self.gh.abort()
        else:
            res.result = Result(result=Result.RESULT_OK,
                                error_message='; '.join([*partial, *notes]))
            self.gh.succeed()
        best = dict(zip(self.plan.names, res.best_gains, strict=True))
        node.get_logger().info(f'tune done ({result.stop_reason}): best {result.f:.6g} at {best}, '
                               f'{result.evaluations} evaluations, {time.perf_counter() - self.t0:.1f} s')
        return res


def _spin(node: TunerNode, executor) -> None:
    """Serve until SIGINT/SIGTERM; then stop the running request (it restores its rigs) and exit."""
    while node.context.ok() and not node.stopping.is_set():
        executor.spin_once(timeout_sec=0.1)
    deadline = time.monotonic() + 30.0
    while node.busy() and time.monotonic() < deadline and node.context.ok():
        executor.spin_once(timeout_sec=0.05)
    if node.busy():
        print('ehss_tuner: a request did not stop within 30 s; exiting anyway', file=sys.stderr)
    grace = time.monotonic() + 0.5  # the action server sends the result after execute returns
    while time.monotonic() < grace and node.context.ok():
        executor.spin_once(timeout_sec=0.05)


def _on_signal(node: TunerNode) -> None:
    """SIGINT/SIGTERM/SIGHUP: stop the running request (bounded calls from now on: ``hil.HURRY_S``)."""
    if not node.stopping.is_set():
        print('ehss_tuner: stopping (signal): the running request ends and restores its rigs',
              file=sys.stderr, flush=True)
    node.stopping.set()


def main(argv: list[str] | None = None) -> int:
    """Start the node (``ros2 run ehss_tuner tuner [--ros-args ...]``).

    SIGINT / SIGTERM stop a running request (its rigs are restored while ROS still works), then exit 0.
    """
    return run_node('ehss_tuner', TunerNode, spin=_spin, argv=argv,
                    on_signal=_on_signal,
                    executor_factory=lambda: MultiThreadedExecutor(num_threads=4))


if __name__ == '__main__':
    sys.exit(main())

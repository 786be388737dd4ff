"""The tuner node: ``ros2 run ehss_tuner tuner`` (node ``ehss_tuner``, namespace ``/ehss``).

Thin wrapper around the pure core (``abc``, ``objective``, ``evaluators``):

- service ``ehss_tuner/run_episode`` (ehss_msgs/srv/RunEpisode): one episode, ``model`` or ``hil``
  (empty evaluator field: ``hil``), optionally recorded to a rosbag2/MCAP folder;
- action ``ehss_tuner/tune`` (ehss_msgs/action/Tune): a whole ABC run (empty evaluator: ``model``),
  feedback after every cycle, cancel honoured between ABC phases (model) or episodes (hil).  Results in
  ``output_dir``: ``params.yaml`` (the controller node loads it with ``--params-file``),
  ``history.json`` / ``history.csv``, and for ``model`` runs the HIL confirmation bag ``confirm_bag/``.
- bad requests (unknown controller or gain, empty/inverted bounds, zero budget, duration <= 0, ...) are
  answered with ``Result`` != OK and a reason; nothing is changed on any node.

One request runs at a time (a second one gets RESULT_INCORRECT_STATE).
"""

from __future__ import annotations

import math
import sys
import threading
import time
from pathlib import Path

import numpy as np
import rclpy
from rcl_interfaces.msg import FloatingPointRange, IntegerRange, ParameterDescriptor, SetParametersResult
from rclpy.action import ActionServer, CancelResponse, GoalResponse
from rclpy.callback_groups import ReentrantCallbackGroup
from rclpy.exceptions import ParameterException
from rclpy.executors import ExternalShutdownException, MultiThreadedExecutor
from rclpy.node import Node

from ehss_msgs.action import Tune
from ehss_msgs.msg import Result
from ehss_msgs.srv import RunEpisode

from .abc import ABC, save_history
from .evaluators import (
    Cancelled,
    EpisodeError,
    EpisodeSpec,
    HilEvaluator,
    ModelEvaluator,
    metric_lists,
    reference_text,
    validate_gains,
)

PARAMS = {
    # name: (default, description, range or None)
    'gamma1': (1.0, 'weight G1 of e1^2 in the objective (eq. 5.1)', (0.0, 1e12)),
    'gamma2': (1.0, 'weight G2 of u^2 in the objective (eq. 5.1)', (0.0, 1e12)),
    'control_rate_hz': (1000.0, 'model evaluator: control rate [Hz]', (1.0, 1e6)),
    'model_parallel': ('threads', "model evaluator parallelism: 'threads' (numba prange) | 'processes'",
                       None),
    'model_workers': (0, 'model evaluator processes (0: CPU count)', (0, 256)),
    'dask_address': ('', 'Dask scheduler address for the model evaluator (empty: in-process)', None),
    'model_plant': ('auto', "model plant: 'auto' (the plant node's parameters when it answers, else the "
                    "paper's), 'paper' (Table 1, d = 0.1 m/s), 'node' (the plant node's, required)", None),
    'confirm': (True, 'confirm the best candidate of a model run with a recorded HIL episode', None),
    'output_dir': ('tuner_runs', 'default folder for results when the goal gives none', None),
    'plant_namespace': ('', 'namespace of the plant/controller nodes (empty: this node\'s namespace)', None),
    'episode_timeout': (10.0, 'HIL: service and start-up timeout per episode [s]', (0.1, 3600.0)),
    'step_timeout': (0.02, 'HIL: extra time allowed per lockstep step [s]', (1e-5, 10.0)),
    'progress': (True, 'print a progress line per ABC cycle on the terminal', None),
}
_CHOICES = {'model_parallel': ('threads', 'processes'), 'model_plant': ('auto', 'paper', 'node')}


def _fmt_float(v: float) -> str:
    """A float literal that YAML and the rcl params parser both read as a double."""
    s = repr(float(v))
    if 'e' in s and '.' not in s.split('e')[0]:
        a, b = s.split('e')
        s = f'{a}.0e{b}'
    elif '.' not in s and 'e' not in s and s not in ('inf', '-inf', 'nan'):
        s += '.0'
    return s


def params_yaml(law: str, names: list[str], values: list[float], comment: str = '') -> str:
    """A ROS 2 params file for the controller node (any namespace): law + tuned gains."""
    from ehss_controller import laws
    specs = {g.name: g for g in laws.GAIN_TABLE[law]}
    lines = [f'# {line}' for line in comment.splitlines()] + [
        '/**/ehss_controller:', '  ros__parameters:', f'    controller: {law}']
    for n, v in zip(names, values, strict=True):
        lines.append(f'    {law}.{n}: ' + (str(int(round(v))) if specs[n].integer else _fmt_float(v)))
    return '\n'.join(lines) + '\n'


class TunerNode(Node):
    """Runs episodes and ABC tuning runs on request."""

    def __init__(self, **kwargs) -> None:
        super().__init__('ehss_tuner', namespace=kwargs.pop('namespace', '/ehss'), **kwargs)
        for name, (default, desc, rng) in PARAMS.items():
            d = ParameterDescriptor(description=desc)
            if name in _CHOICES:
                d.additional_constraints = 'one of: ' + ', '.join(_CHOICES[name])
            if rng is not None and isinstance(default, float):
                d.floating_point_range = [FloatingPointRange(from_value=rng[0], to_value=rng[1], step=0.0)]
            elif rng is not None and isinstance(default, int) and not isinstance(default, bool):
                d.integer_range = [IntegerRange(from_value=rng[0], to_value=rng[1], step=1)]
            self.declare_parameter(name, default, d)
        self.add_on_set_parameters_callback(self._on_set_parameters)
        why = self._check_params({n: self.get_parameter(n).value for n in PARAMS})
        if why:
            raise ValueError(why)
        self._busy = threading.Lock()
        self._cg = ReentrantCallbackGroup()
        self.create_service(RunEpisode, 'ehss_tuner/run_episode', self._srv_run_episode,
                            callback_group=self._cg)
        self._action = ActionServer(self, Tune, 'ehss_tuner/tune', execute_callback=self._execute_tune,
                                    goal_callback=lambda g: GoalResponse.ACCEPT,
                                    cancel_callback=lambda g: CancelResponse.ACCEPT, callback_group=self._cg)
        self._hil: HilEvaluator | None = None
        self.get_logger().info('tuner ready: service ehss_tuner/run_episode, action ehss_tuner/tune')

    # ------------------------------------------------------------------ parameters
    @staticmethod
    def _check_params(values: dict) -> str:
        for name, choices in _CHOICES.items():
            if name in values and values[name] not in choices:
                return f'{name} must be one of {choices} (got {values[name]!r})'
        if 'output_dir' in values and not str(values['output_dir']).strip():
            return 'output_dir must not be empty'
        return ''

    def _on_set_parameters(self, params) -> SetParametersResult:
        why = self._check_params({p.name: p.value for p in params})
        return SetParametersResult(successful=not why, reason=why)

    def _p(self, name: str):
        return self.get_parameter(name).value

    def _ns(self) -> str:
        return self._p('plant_namespace') or self.get_namespace()

    def _hil_evaluator(self, names, spec: EpisodeSpec, cancel=None) -> HilEvaluator:
        ev = HilEvaluator(names, spec, context=self.context, namespace=self._ns(),
                          timeout=float(self._p('episode_timeout')),
                          step_timeout=float(self._p('step_timeout')),
                          cancel=cancel)
        return ev

    def _model_plant(self, names, spec: EpisodeSpec):
        """(PlantParams, where it came from) according to parameter model_plant."""
        from ehss_controller.closed_loop import paper_step_plant
        mode = self._p('model_plant')
        if mode == 'paper':
            return paper_step_plant(), 'paper'
        ev = self._hil_evaluator(names, spec)
        try:
            if ev.cli_plant_get.wait_for_service(timeout_sec=1.0 if mode == 'auto' else 5.0):
                from ehss_plant.param_specs import params_from_values
                return params_from_values(ev.plant_parameters()), 'plant node'
        except EpisodeError as exc:
            if mode == 'node':
                raise
            self.get_logger().warning(f'model plant: {exc}; using the paper plant')
        finally:
            ev.close()
        if mode == 'node':
            raise EpisodeError('model_plant is node but the plant node does not answer')
        return paper_step_plant(), 'paper'

    # ------------------------------------------------------------------ validation
    @staticmethod
    def _validate_common(controller: str, names, duration: float, evaluator: str) -> tuple[int, str]:
        if evaluator not in ('model', 'hil'):
            return Result.RESULT_FEATURE_UNSUPPORTED, f"unknown evaluator {evaluator!r} (model | hil)"
        why = validate_gains(controller, list(names))
        if why:
            return Result.RESULT_NOT_FOUND, why
        if not (duration > 0 and math.isfinite(duration)):
            return Result.RESULT_OPERATION_FAILED, f'duration must be > 0 s (got {duration})'
        return Result.RESULT_OK, ''

    # ------------------------------------------------------------------ run_episode
    def _srv_run_episode(self, req: RunEpisode.Request, resp: RunEpisode.Response) -> RunEpisode.Response:
        t0 = time.perf_counter()
        evaluator = req.evaluator or 'hil'
        controller = req.controller or 'backstepping'
        if not req.controller and evaluator == 'hil':  # empty: the controller node's present law
            probe = self._hil_evaluator([], EpisodeSpec())
            try:
                controller = probe.controller_law()
            except EpisodeError as exc:
                resp.result = Result(result=Result.RESULT_OPERATION_FAILED, error_message=str(exc))
                resp.objective = math.nan
                return resp
            finally:
                probe.close()
        code, why = self._validate_common(controller, req.gain_names, float(req.duration), evaluator)
        if code == Result.RESULT_OK:
            why = validate_gains(controller, list(req.gain_names), list(req.gain_values)) or ''
            code = Result.RESULT_OPERATION_FAILED if why else code
        if code == Result.RESULT_OK:
            try:
                ref = reference_text(req.reference, list(req.reference_args))
            except (ValueError, FileNotFoundError) as exc:
                code, why = Result.RESULT_OPERATION_FAILED, f'bad reference: {exc}'
        if code == Result.RESULT_OK and req.record_path and Path(req.record_path).exists():
            code = Result.RESULT_OPERATION_FAILED
            why = f'record_path {req.record_path} exists (not overwritten)'
        if code != Result.RESULT_OK:
            resp.result = Result(result=code, error_message=why)
            resp.objective = math.nan
            return resp
        if not self._busy.acquire(blocking=False):
            resp.result = Result(result=Result.RESULT_INCORRECT_STATE,
                                 error_message='tuner busy with another run')
            resp.objective = math.nan
            return resp
        try:
            spec = EpisodeSpec(law=controller, reference=ref, duration=float(req.duration),
                               seed=int(req.seed),
                               gamma1=float(self._p('gamma1')), gamma2=float(self._p('gamma2')),
                               control_rate_hz=float(self._p('control_rate_hz')))
            names, values = list(req.gain_names), list(req.gain_values)
            if evaluator == 'model':
                spec.plant, src = self._model_plant(names, spec)
                ev = ModelEvaluator(names, spec)
                m = ev.evaluate(np.asarray(values, dtype=float)[None, :] if names else np.zeros((1, 0)))
                m = {k: float(np.asarray(v)[0]) for k, v in m.items()}
                steps = int(round(spec.duration * spec.control_rate_hz))
                if req.record_path:
                    self._record_model_episode(ev, values, req.record_path)
                    resp.record_path = req.record_path
            else:
                ev = self._hil_evaluator(names, spec)
                try:
                    m = ev.run_episode(values, record_path=req.record_path)
                finally:
                    ev.close()
                steps = int(m['steps'])
                resp.record_path = req.record_path
            resp.objective = float(m['objective'])
            resp.metric_names, resp.metric_values = metric_lists(m)
            resp.steps = steps
            resp.result = Result(result=Result.RESULT_OK)
        except (EpisodeError, ValueError) as exc:
            resp.result = Result(result=Result.RESULT_OPERATION_FAILED, error_message=str(exc))
            resp.objective = math.nan
        finally:
            self._busy.release()
        resp.wall_time = time.perf_counter() - t0
        return resp

    def _record_model_episode(self, ev: ModelEvaluator, values, path: str) -> None:
        """Write the simulated episode as plant_state / valve_command messages into a bag."""
        from ehss_msgs.msg import PlantState, ValveCommand
        from ehss_record.bag import BagWriter
        tr, _ = ev.episode(values)
        ns = self._ns().rstrip('/')
        ts, tc = f'{ns}/plant_state', f'{ns}/valve_command'
        with BagWriter(path, {ts: ('ehss_msgs/msg/PlantState', None),
                              tc: ('ehss_msgs/msg/ValveCommand', None)}) as bag:
            for k in range(tr.t.size):
                t_ns = int(round(tr.t[k] * 1e9))
                s = PlantState(step=k, time=float(tr.t[k]), position=float(tr.position[0, k]),
                               velocity=float(tr.velocity[0, k]), load_pressure=float(tr.pressure[0, k]),
                               current=float(tr.u[0, k - 1]) if k else 0.0)
                s.header.stamp.sec, s.header.stamp.nanosec = t_ns // 10 ** 9, t_ns % 10 ** 9
                c = ValveCommand(step=k, current=float(tr.u[0, k]))
                c.header.stamp = s.header.stamp
                bag.write(ts, s, t_ns)
                bag.write(tc, c, t_ns)

    # ------------------------------------------------------------------ tune
    def _tune_fail(self, goal_handle, code: int, why: str) -> Tune.Result:
        self.get_logger().error(f'tune refused: {why}')
        res = Tune.Result()
        res.result = Result(result=code, error_message=why)
        res.best_objective = math.nan
        res.confirmed_objective = math.nan
        goal_handle.abort()
        return res

    def _execute_tune(self, goal_handle) -> Tune.Result:
        g = goal_handle.request
        evaluator = g.evaluator or 'model'
        controller = g.controller or 'backstepping'
        names = list(g.gain_names)
        code, why = self._validate_common(controller, names, float(g.duration), evaluator)
        if code == Result.RESULT_OK and not names:
            code, why = Result.RESULT_OPERATION_FAILED, 'no gains to tune (gain_names is empty)'
        if code == Result.RESULT_OK:
            lo, hi = list(g.lower), list(g.upper)
            if len(lo) != len(names) or len(hi) != len(names):
                code, why = Result.RESULT_OPERATION_FAILED, (f'{len(names)} gains but {len(lo)} lower and '
                                                             f'{len(hi)} upper bounds')
            elif g.log_scale and len(g.log_scale) != len(names):
                code, why = Result.RESULT_OPERATION_FAILED, f'log_scale needs {len(names)} entries'
            elif g.colony_size < 4:
                code, why = Result.RESULT_OPERATION_FAILED, f'colony_size must be >= 4 (got {g.colony_size})'
            elif g.max_cycles == 0:
                code, why = Result.RESULT_OPERATION_FAILED, 'max_cycles must be >= 1 (zero budget)'
            elif g.variant not in ('', 'abc', 'gabc'):
                code, why = Result.RESULT_FEATURE_UNSUPPORTED, f"unknown variant {g.variant!r} (abc | gabc)"
            else:
                for n, a, b in zip(names, lo, hi, strict=True):
                    if not (math.isfinite(a) and math.isfinite(b)) or b <= a:
                        code = Result.RESULT_OPERATION_FAILED
                        why = f'bounds of {n} empty or inverted: [{a}, {b}]'
                        break
                    w1 = validate_gains(controller, [n], [a])
                    w2 = validate_gains(controller, [n], [b])
                    if w1 or w2:
                        code, why = Result.RESULT_OPERATION_FAILED, f'bounds of {n}: {w1 or w2}'
                        break
        ref = ''
        if code == Result.RESULT_OK:
            try:
                ref = reference_text(g.reference, list(g.reference_args))
            except (ValueError, FileNotFoundError) as exc:
                code, why = Result.RESULT_OPERATION_FAILED, f'bad reference: {exc}'
        if code != Result.RESULT_OK:
            return self._tune_fail(goal_handle, code, why)
        if not self._busy.acquire(blocking=False):
            return self._tune_fail(goal_handle, Result.RESULT_INCORRECT_STATE, 'tuner busy with another run')
        try:
            return self._run_tune(goal_handle, g, controller, names, ref, evaluator)
        except (EpisodeError, ValueError, OSError) as exc:
            return self._tune_fail(goal_handle, Result.RESULT_OPERATION_FAILED, str(exc))
        finally:
            self._busy.release()

    def _run_tune(self, goal_handle, g, controller, names, ref, evaluator) -> Tune.Result:
        out_dir = Path(g.output_dir or self._p('output_dir')).expanduser()
        out_dir.mkdir(parents=True, exist_ok=True)
        spec = EpisodeSpec(law=controller, reference=ref, duration=float(g.duration), seed=int(g.seed),
                           gamma1=float(self._p('gamma1')), gamma2=float(self._p('gamma2')),
                           control_rate_hz=float(self._p('control_rate_hz')))
        opt = ABC(list(g.lower), list(g.upper), seed=int(g.seed), colony_size=int(g.colony_size),
                  limit=int(g.limit) or None, max_cycles=int(g.max_cycles),
                  max_evaluations=int(g.max_evaluations) or None, log_scale=list(g.log_scale) or None,
                  variant=g.variant or 'abc', phi_paper=bool(g.phi_paper))
        def cancel() -> bool:
            return goal_handle.is_cancel_requested

        if evaluator == 'model':
            spec.plant, src = self._model_plant(names, spec)
            dask = self._p('dask_address') or None
            ev = ModelEvaluator(names, spec, parallel=self._p('model_parallel'),
                                workers=int(self._p('model_workers')) or None, dask=dask)
            self.get_logger().info(f'tune {controller} {names} on the model ({src} plant), budget '
                                   f'{opt.max_evaluations} evaluations')
        else:
            ev = self._hil_evaluator(names, spec, cancel=cancel)
            if not ev.available(timeout=5.0):
                ev.close()
                raise EpisodeError(f'plant/controller services under {self._ns()} not available for HIL')
            self.get_logger().info(f'tune {controller} {names} over HIL, budget '
                                   f'{opt.max_evaluations} episodes')
        t0 = time.perf_counter()
        cancelled = False
        reported = [0]

        def report() -> None:  # feedback (+ progress line) once per finished cycle
            if opt.cycle == reported[0]:
                return
            reported[0] = opt.cycle
            goal_handle.publish_feedback(Tune.Feedback(
                cycle=opt.cycle, evaluations=opt.evaluations, best_objective=float(opt.best_f),
                gain_names=names, best_gains=[float(v) for v in opt.best_x]))
            if self._p('progress'):
                gains = '  '.join(f'{n}={v:.6g}' for n, v in zip(names, opt.best_x, strict=True))
                print(f'[ehss_tuner] cycle {opt.cycle:4d}/{opt.max_cycles}  evals {opt.evaluations:6d}/'
                      f'{opt.max_evaluations}  best {opt.best_f:.6g}  {gains}  '
                      f'{time.perf_counter() - t0:7.1f} s',
                      flush=True)

        try:
            while not opt.done:
                if goal_handle.is_cancel_requested:
                    cancelled = True
                    break
                X = opt.ask()
                report()  # ask() may close a cycle that had no scout
                if X.shape[0] == 0:
                    break
                try:
                    vals = ev(X)
                except Cancelled:
                    cancelled = True
                    break
                for err in getattr(ev, 'errors', None) or []:  # HIL: failed episodes score +inf
                    self.get_logger().warning(f'episode failed (scored +inf; tuning carries on): {err}')
                opt.tell(vals)
                report()
        finally:
            ev.close()
        if cancelled:
            opt.stop('cancelled')
        result = opt.result()
        hist_json = save_history(result, out_dir / 'history.json', names)
        save_history(result, out_dir / 'history.csv', names)
        res = Tune.Result()
        res.gain_names = names
        res.best_gains = [float(v) for v in result.x]
        res.best_objective = float(result.f)
        res.evaluations = int(result.evaluations)
        res.cycles = int(result.cycles)
        res.history_file = str(hist_json)
        res.confirmed_objective = math.nan
        note = ''
        if np.all(np.isfinite(result.x)):
            pfile = out_dir / 'params.yaml'
            pfile.write_text(params_yaml(controller, names, res.best_gains, comment=(
                f'ehss_tuner: best of {result.evaluations} evaluations ({evaluator}), '
                f'objective {result.f!r}\n'
                f'reference {ref or "default"}, duration {g.duration} s, seed {g.seed}, '
                f'stop: {result.stop_reason}')))
            res.params_file = str(pfile)
        if evaluator == 'model' and not cancelled and self._p('confirm') and np.all(np.isfinite(result.x)):
            hil = self._hil_evaluator(names, spec)
            try:
                if hil.available(timeout=2.0):
                    bag = out_dir / 'confirm_bag'
                    if bag.exists():
                        bag = out_dir / f'confirm_bag_{time.strftime("%Y%m%d_%H%M%S")}'
                    m = hil.run_episode(result.x, record_path=str(bag))
                    res.confirmed_objective = float(m['objective'])
                    res.record_path = str(bag)
                else:
                    note = 'HIL confirmation skipped: plant/controller nodes not available'
            except EpisodeError as exc:
                note = f'HIL confirmation failed: {exc}'
            finally:
                hil.close()
            if note:
                self.get_logger().warning(note)
        if cancelled:
            res.result = Result(result=Result.RESULT_OPERATION_FAILED, error_message='cancelled')
            goal_handle.canceled()
        else:
            res.result = Result(result=Result.RESULT_OK, error_message=note)
            goal_handle.succeed()
        self.get_logger().info(f'tune done ({result.stop_reason if not cancelled else "cancelled"}): best '
                               f'{result.f:.6g} at {dict(zip(names, res.best_gains, strict=True))}, '
                               f'{result.evaluations} evaluations, {time.perf_counter() - t0:.1f} s')
        return res


def main(argv: list[str] | None = None) -> int:
    """Start the node (``ros2 run ehss_tuner tuner [--ros-args ...]``)."""
    rclpy.init(args=argv if argv is not None else sys.argv)
    node = None
    try:
        node = TunerNode()
        executor = MultiThreadedExecutor(num_threads=4)
        executor.add_node(node)
        while rclpy.ok():
            executor.spin_once(timeout_sec=0.1)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    except (ValueError, ParameterException) as exc:  # bad start-up parameters (range, type): say why
        print(f'ehss_tuner: {exc}', file=sys.stderr)
        return 2
    finally:
        if node is not None:
            node.destroy_node()
        rclpy.try_shutdown()
    return 0


if __name__ == '__main__':
    sys.exit(main())

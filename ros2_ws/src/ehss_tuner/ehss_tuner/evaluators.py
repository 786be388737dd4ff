"""Evaluators: candidate gains -> objective of eq. (5.1) (+ metrics).

- :class:`ModelEvaluator` (``model``): the plant and control-law kernels themselves, through
  ``ehss_controller.closed_loop.simulate_batch`` -- a whole ABC phase is one batch.  Parallelism:
  ``parallel='threads'`` (default) runs the batch in one numba kernel whose ``prange`` spreads the
  episodes over the cores; ``'processes'`` splits the batch over a spawn-based process pool (numba's
  thread pool is not fork-safe);
  ``dask_address`` (or a ``distributed.Client``) spreads chunks over a Dask cluster.  Workers score their
  episodes locally and return only the metrics (no traces over the wire).
- :class:`HilEvaluator` (``hil``): every candidate is a lockstep episode over ROS with the plant and
  controller nodes; rclpy is imported only when one is created, so the rest of the module stays pure.

All candidates of one evaluation use the same scenario seed (common random numbers): differences in
objective come from the gains, not from the noise draw.
"""

from __future__ import annotations

import math
import os
from collections.abc import Sequence
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass, field

import numpy as np

from .objective import METRIC_NAMES, metrics, objective

__all__ = ['EpisodeSpec', 'ModelEvaluator', 'score_batch', 'gain_matrix', 'validate_gains']


@dataclass
class EpisodeSpec:
    """Everything but the tuned gains that defines an episode (picklable; sent to workers)."""

    law: str = 'backstepping'
    base_gains: dict[str, float] = field(default_factory=dict)  # fixed gains (others at law defaults)
    plant: object | None = None          # ehss_plant.model.PlantParams (None: paper_step_plant())
    reference: str = ''                  # ReferenceSpec text ('' : the paper's 0.2 m step)
    duration: float = 20.0               # [s]
    control_rate_hz: float = 1000.0
    seed: int = 0
    gamma1: float = 1.0
    gamma2: float = 1.0

    def resolved_plant(self):
        if self.plant is not None:
            return self.plant
        from ehss_controller.closed_loop import paper_step_plant
        return paper_step_plant()


def validate_gains(law: str, names: Sequence[str], values: Sequence[float] | None = None) -> str | None:
    """Reason why (law, gain names[, values]) is not acceptable, or None when it is."""
    from ehss_controller import laws
    if law not in laws.GAIN_TABLE:
        return f'unknown controller {law!r} (known: {", ".join(laws.GAIN_TABLE)})'
    known = laws.gain_names(law)
    for n in names:
        if n not in known:
            return f'unknown gain {n!r} for {law} (known: {", ".join(known)})'
    if len(set(names)) != len(names):
        return f'duplicate gain names in {list(names)}'
    if values is not None:
        if len(values) != len(names):
            return f'{len(names)} gain names but {len(values)} values'
        for n, v in zip(names, values, strict=True):
            why = laws.check_gain(law, n, float(v))
            if why:
                return why
    return None


def gain_matrix(law: str, names: Sequence[str], X: np.ndarray, base: dict[str, float] | None = None
                ) -> np.ndarray:
    """Full gain rows (m, G) for ``law``: law defaults, then ``base``, then column ``names[j]`` = X[:, j]."""
    from ehss_controller import laws
    base_row = laws.gain_vector(law, dict(base or {}))
    X = np.atleast_2d(np.asarray(X, dtype=float))
    order = laws.gain_names(law)
    G = np.repeat(base_row[None, :], X.shape[0], axis=0)
    for j, n in enumerate(names):
        G[:, order.index(n)] = X[:, j]
    return G


def score_batch(spec: EpisodeSpec, G: np.ndarray, objective_only: bool = False) -> dict[str, np.ndarray]:
    """Simulate the episodes of gain rows ``G`` (m, G) and return objective + metrics arrays (m,)
    (``objective_only``: just ``objective`` and ``diverged``, ~10x cheaper scoring for the optimiser)."""
    from ehss_controller.closed_loop import simulate_batch
    tr = simulate_batch(spec.law, np.ascontiguousarray(G, dtype=float), spec.resolved_plant(),
                        spec.reference or None, spec.duration, spec.control_rate_hz, int(spec.seed),
                        record_estimates=False)  # the objective needs no estimate traces
    if objective_only:
        out = {'objective': objective(tr.t, tr.e1, tr.u, spec.gamma1, spec.gamma2)}
    else:
        out = metrics(tr.t, tr.e1, tr.u, r=tr.r, saturated=tr.saturated, current_limit=tr.current_limit,
                      gamma1=spec.gamma1, gamma2=spec.gamma2)
    out['diverged'] = tr.diverged.astype(float)
    return out


def _single_thread() -> None:
    import numba
    numba.set_num_threads(1)


def _score_chunk_single_thread(spec: EpisodeSpec, G: np.ndarray, objective_only: bool = False
                               ) -> dict[str, np.ndarray]:
    _single_thread()
    return score_batch(spec, G, objective_only)


def _merge(parts: list[dict[str, np.ndarray]]) -> dict[str, np.ndarray]:
    return {k: np.concatenate([np.atleast_1d(p[k]) for p in parts]) for k in parts[0]}


class ModelEvaluator:
    """Batch evaluator on the in-process model.  Call with X (m, D) -> objectives (m,).

    ``names``: the tuned gains (columns of X), ``spec``: the episode; ``parallel``: 'threads' | 'processes';
    ``workers``: pool size (default: CPU count); ``dask``: address string or a ``distributed.Client``.
    """

    def __init__(self, names: Sequence[str], spec: EpisodeSpec | None = None, *, parallel: str = 'threads',
                 workers: int | None = None, dask=None) -> None:
        self.spec = spec or EpisodeSpec()
        why = validate_gains(self.spec.law, list(names))
        if why:
            raise ValueError(why)
        if parallel not in ('threads', 'processes'):
            raise ValueError(f"parallel must be 'threads' or 'processes' (got {parallel!r})")
        if not self.spec.duration > 0:
            raise ValueError(f'duration must be > 0 (got {self.spec.duration})')
        self.names = list(names)
        self.parallel = parallel
        self.workers = int(workers or os.cpu_count() or 1)
        self._pool: ProcessPoolExecutor | None = None
        self._client = None
        self._own_client = False
        if dask is not None:
            from distributed import Client
            if isinstance(dask, str):
                self._client = Client(dask)
                self._own_client = True
            else:
                self._client = dask
        self.last: dict[str, np.ndarray] = {}
        self.evaluations = 0

    # ----------------------------------------------------------------- evaluation
    def evaluate(self, X: np.ndarray, objective_only: bool = False) -> dict[str, np.ndarray]:
        """Objective and metrics for every row of X (natural units of ``names``)."""
        G = gain_matrix(self.spec.law, self.names, X, self.spec.base_gains)
        m = G.shape[0]
        if m == 0:
            return {k: np.empty(0) for k in ('objective', *METRIC_NAMES, 'diverged')}
        if self._client is not None:
            chunks = self._split(G, max(1, len(self._client.nthreads())))
            k = len(chunks)
            futs = self._client.map(_score_chunk_single_thread, [self.spec] * k, chunks, [objective_only] * k,
                                    pure=False)
            out = _merge(self._client.gather(futs))
        elif self.parallel == 'processes' and self.workers > 1 and m > 1:
            if self._pool is None:
                import multiprocessing as mp
                # spawn, not fork: numba's thread pool (used by the prange kernel) is not fork-safe
                self._pool = ProcessPoolExecutor(self.workers, mp_context=mp.get_context('spawn'),
                                                 initializer=_single_thread)
            chunks = self._split(G, self.workers)
            k = len(chunks)
            out = _merge(list(self._pool.map(_score_chunk_single_thread, [self.spec] * k, chunks,
                                             [objective_only] * k)))
        else:
            out = score_batch(self.spec, G, objective_only)
        self.evaluations += m
        self.last = out
        return out

    def __call__(self, X: np.ndarray) -> np.ndarray:
        """Objectives only (what the optimiser needs); :meth:`evaluate` gives the metrics too."""
        return self.evaluate(X, objective_only=True)['objective']

    @staticmethod
    def _split(G: np.ndarray, n: int) -> list[np.ndarray]:
        n = max(1, min(n, G.shape[0]))
        return [c for c in np.array_split(G, n) if c.shape[0]]

    def episode(self, gains: Sequence[float]):
        """One episode of the candidate ``gains`` (values of ``names``): (Traces, metrics dict of floats)."""
        from ehss_controller.closed_loop import simulate
        row = np.asarray(gains, dtype=float)[None, :]
        G = gain_matrix(self.spec.law, self.names, row, self.spec.base_gains)
        tr = simulate(self.spec.law, G[0], self.spec.resolved_plant(), self.spec.reference or None,
                      self.spec.duration, self.spec.control_rate_hz, int(self.spec.seed))
        m = metrics(tr.t, tr.e1[0], tr.u[0], r=tr.r, saturated=tr.saturated[0],
                    current_limit=tr.current_limit,
                    gamma1=self.spec.gamma1, gamma2=self.spec.gamma2)
        return tr, {k: float(v) for k, v in m.items()}

    def close(self) -> None:
        """Shut down the process pool / the Dask client this evaluator opened."""
        if self._pool is not None:
            self._pool.shutdown(cancel_futures=True)
            self._pool = None
        if self._client is not None and self._own_client:
            self._client.close()
        self._client = None

    def __enter__(self) -> ModelEvaluator:
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def metric_lists(m: dict[str, np.ndarray | float], index: int | None = None) -> tuple[list[str], list[float]]:
    """(names, values) in METRIC_NAMES order (+ diverged if present) for messages; NaN stays NaN."""
    names = [k for k in METRIC_NAMES if k in m] + (['diverged'] if 'diverged' in m else [])
    vals = []
    for k in names:
        v = m[k] if index is None else np.asarray(m[k])[index]
        vals.append(float(v) if v is not None else math.nan)
    return names, vals


def reference_text(name: str, args: Sequence[float] = ()) -> str:
    """ReferenceSpec text from a profile name and positional float args (RunEpisode/Tune fields).

    ``multisine``: args = amplitude, omega_1, omega_2, ...; a name that already holds ``:`` or ``(`` is
    taken as a full spec (e.g. ``csv:/data/r.csv``).  Raises ValueError for an unknown profile."""
    from ehss_controller.reference import ReferenceSpec
    name = (name or '').strip()
    if not name:
        if len(args):
            raise ValueError('reference_args given without a reference profile')
        return ''
    if ':' in name or '(' in name:
        text = name
    elif name == 'multisine' and len(args) > 1:
        text = f'multisine:{args[0]!r},' + ';'.join(repr(float(a)) for a in args[1:])
    else:
        text = name + (':' + ','.join(repr(float(a)) for a in args) if len(args) else '')
    return str(ReferenceSpec.parse(text))


# ---------------------------------------------------------------------------------------------- HIL
class EpisodeError(RuntimeError):
    """A HIL episode could not be run (node missing, refused parameter, timeout, lost samples)."""


class Cancelled(RuntimeError):
    """The run was cancelled between or during episodes."""


def _float_param(name: str, value):
    from rclpy.parameter import Parameter
    if isinstance(value, bool):
        return Parameter(name, Parameter.Type.BOOL, value).to_parameter_msg()
    if isinstance(value, int) and not isinstance(value, bool):
        return Parameter(name, Parameter.Type.INTEGER, int(value)).to_parameter_msg()
    if isinstance(value, str):
        return Parameter(name, Parameter.Type.STRING, value).to_parameter_msg()
    return Parameter(name, Parameter.Type.DOUBLE, float(value)).to_parameter_msg()


class HilEvaluator:
    """Each candidate = one lockstep episode over ROS with the plant and controller nodes.

    Per episode: pause the plant; set the controller's ``controller``, ``reference`` and
    ``<law>.<gain>`` parameters (standard ``set_parameters`` service, all-or-nothing); reset the
    controller (``ehss_controller/reset``) and the plant (``ehss_plant/reset``, seed offset = episode
    seed); set ``max_steps`` = n and unpause; collect ``plant_state`` and ``valve_command`` for steps
    0..n; score them with :func:`ehss_tuner.objective.metrics` (e1 = measured position - r(t), r from
    the same reference spec).  Uses a private node + executor in ``context`` and spins it itself, so it
    can be called from any thread (e.g. an action's execute callback).
    """

    def __init__(self, names: Sequence[str], spec: EpisodeSpec, *, context=None, namespace: str = '/ehss',
                 timeout: float = 10.0, step_timeout: float = 0.02, cancel=None) -> None:
        import rclpy
        from rcl_interfaces.srv import GetParameters, SetParameters
        from rclpy.executors import SingleThreadedExecutor
        from rclpy.node import Node
        from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy
        from std_srvs.srv import Trigger

        from ehss_msgs.msg import ControllerState, PlantState, Reference, ValveCommand
        from ehss_msgs.srv import ResetPlant

        self.names = list(names)
        self.spec = spec
        self.timeout = float(timeout)
        self.step_timeout = float(step_timeout)
        self.cancel = cancel or (lambda: False)
        ns = '/' + namespace.strip('/') if namespace.strip('/') else ''
        self._ns = ns
        self._rclpy = rclpy
        self.node = Node('ehss_tuner_hil', namespace=ns or '/', context=context)
        self.executor = SingleThreadedExecutor(context=context)
        self.executor.add_node(self.node)
        n = self.node
        self.cli_ctrl_set = n.create_client(SetParameters, f'{ns}/ehss_controller/set_parameters')
        self.cli_plant_set = n.create_client(SetParameters, f'{ns}/ehss_plant/set_parameters')
        self.cli_plant_get = n.create_client(GetParameters, f'{ns}/ehss_plant/get_parameters')
        self.cli_ctrl_get = None
        self.cli_ctrl_reset = n.create_client(Trigger, f'{ns}/ehss_controller/reset')
        self.cli_plant_reset = n.create_client(ResetPlant, f'{ns}/ehss_plant/reset')
        qos = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=5000, reliability=ReliabilityPolicy.RELIABLE)
        self._states: dict[int, object] = {}
        self._cmds: dict[int, object] = {}
        self._collect = False
        self.sub_state = n.create_subscription(PlantState, f'{ns}/plant_state', self._on_state, qos)
        self.sub_cmd = n.create_subscription(ValveCommand, f'{ns}/valve_command', self._on_cmd, qos)
        # reference and controller_state are only recorded (with record_path), never scored
        self.sub_ref = n.create_subscription(Reference, f'{ns}/reference', self._recorded('reference'), qos)
        self.sub_cst = n.create_subscription(ControllerState, f'{ns}/controller_state',
                                             self._recorded('controller_state'), qos)
        self._ResetPlant = ResetPlant
        self._Trigger = Trigger
        self._SetParameters = SetParameters
        self._GetParameters = GetParameters
        self.evaluations = 0
        self.last: dict[str, np.ndarray] = {}
        self.recorder = None  # (writer, topic names) while recording

    # ----------------------------------------------------------------- plumbing
    def _on_state(self, msg) -> None:
        if self._collect:
            self._states[int(msg.step)] = msg
            if self.recorder is not None:
                self.recorder[0].write(self.recorder[1]['plant_state'], msg, int(msg.step * self._dt * 1e9))

    def _on_cmd(self, msg) -> None:
        if self._collect:
            self._cmds[int(msg.step)] = msg
            if self.recorder is not None:
                self.recorder[0].write(self.recorder[1]['valve_command'], msg, int(msg.step * self._dt * 1e9))

    def _recorded(self, name: str):
        def cb(msg) -> None:
            if self._collect and self.recorder is not None:
                self.recorder[0].write(self.recorder[1][name], msg, int(msg.step * self._dt * 1e9))
                self._recorded_last[name] = max(self._recorded_last.get(name, -1), int(msg.step))
        return cb

    def _spin_until(self, pred, timeout: float) -> bool:
        import time
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            if pred():
                return True
            if self.cancel():
                raise Cancelled('cancelled')
            if not self.node.context.ok():
                raise EpisodeError('ROS context shut down')
            self.executor.spin_once(timeout_sec=0.005)
        return bool(pred())

    def _call(self, client, request, what: str):
        if not client.wait_for_service(timeout_sec=min(self.timeout, 5.0)):
            raise EpisodeError(f'{what}: service {client.srv_name} not available')
        fut = client.call_async(request)
        if not self._spin_until(fut.done, self.timeout):
            raise EpisodeError(f'{what}: no answer from {client.srv_name} within {self.timeout} s')
        return fut.result()

    def _set(self, client, params: dict, what: str) -> None:
        req = self._SetParameters.Request(parameters=[_float_param(k, v) for k, v in params.items()])
        res = self._call(client, req, what)
        bad = [(k, r.reason) for k, r in zip(params, res.results, strict=False) if not r.successful]
        if bad:
            raise EpisodeError(f'{what}: refused ' + '; '.join(f'{k}: {why}' for k, why in bad))

    def available(self, timeout: float = 2.0) -> bool:
        """True when the plant and controller services answer within ``timeout``."""
        return all(c.wait_for_service(timeout_sec=timeout) for c in (
            self.cli_ctrl_set, self.cli_plant_set, self.cli_ctrl_reset, self.cli_plant_reset))

    def plant_parameters(self) -> dict:
        """Parameter values of the plant node (name -> value) for the model plant / the episode."""
        from rclpy.parameter import parameter_value_to_python

        from ehss_plant.param_specs import ALL_SPECS
        names = list(ALL_SPECS)
        req = self._GetParameters.Request(names=names)
        res = self._call(self.cli_plant_get, req, 'read plant parameters')
        return {k: parameter_value_to_python(v) for k, v in zip(names, res.values, strict=True)}

    def controller_law(self) -> str:
        """The controller node's present law (its ``controller`` parameter)."""
        from rclpy.parameter import parameter_value_to_python
        if self.cli_ctrl_get is None:
            self.cli_ctrl_get = self.node.create_client(self._GetParameters,
                                                        f'{self._ns}/ehss_controller/get_parameters')
        req = self._GetParameters.Request(names=['controller'])
        res = self._call(self.cli_ctrl_get, req, 'read controller')
        return str(parameter_value_to_python(res.values[0]))

    # ----------------------------------------------------------------- episodes
    def run_episode(self, gains: Sequence[float], *, seed: int | None = None, record_path: str = '',
                    controller: str | None = None) -> dict:
        """One HIL episode of ``gains`` (values of ``names``): metrics dict (floats) + steps, wall_time."""
        import time
        t_wall = time.perf_counter()
        pp = self.plant_parameters()
        if pp.get('mode') != 'lockstep':
            raise EpisodeError(f"plant mode is {pp.get('mode')!r}; HIL episodes need mode:=lockstep")
        self._dt = dt = float(pp['dt'])
        n = int(round(self.spec.duration / dt))
        law = controller or self.spec.law
        seed = int(self.spec.seed if seed is None else seed)
        self._set(self.cli_plant_set, {'paused': True}, 'pause plant')
        from ehss_controller import laws
        from ehss_controller.reference import DEFAULT_REFERENCE, ReferenceSpec, evaluate
        ref_spec = ReferenceSpec.parse(self.spec.reference) if self.spec.reference else DEFAULT_REFERENCE
        cparams: dict = {'controller': law, 'reference': str(ref_spec)}
        base = laws.gain_vector(law, dict(self.spec.base_gains))
        order = laws.gain_names(law)
        specs = {g.name: g for g in laws.GAIN_TABLE[law]}
        vals = dict(zip(order, base.tolist(), strict=True))
        for k, v in zip(self.names, gains, strict=True):
            vals[k] = float(v)
        for k, v in vals.items():
            cparams[f'{law}.{k}'] = int(round(v)) if specs[k].integer else float(v)
        self._set(self.cli_ctrl_set, cparams, 'set controller parameters')
        # Priming exchange: the controller node re-initialises bumplessly (towards its last output) on the
        # first state after a gain change, even after ehss_controller/reset; two throw-away steps consume
        # that, then both nodes are reset again, so every episode starts from the same clean state.
        self._reset_both(seed)
        self._collect = True
        self._set(self.cli_plant_set, {'max_steps': 1, 'paused': False}, 'prime plant')
        primed = self._spin_until(lambda: 1 in self._states and 1 in self._cmds, self.timeout)
        self._collect = False
        if not primed:
            raise EpisodeError(f'priming exchange timed out after {self.timeout} s '
                               '(is a controller running?)')
        self._set(self.cli_plant_set, {'paused': True}, 'pause plant')
        self._reset_both(seed)
        writer = None
        self._recorded_last: dict[str, int] = {}
        if record_path:
            writer = self._open_bag(record_path, pp, seed)
        self._collect = True
        try:
            self._set(self.cli_plant_set, {'max_steps': n, 'paused': False}, 'start plant')
            budget = self.timeout + n * self.step_timeout
            ok = self._spin_until(lambda: n in self._states and n in self._cmds, budget)
            if ok and writer is not None:  # the controller publishes reference/controller_state after
                self._spin_until(lambda: min(self._recorded_last.values(), default=-1) >= n  # its answer
                                 and len(self._recorded_last) == 2, 1.0)
        finally:
            self._collect = False
            if writer is not None:
                writer.close()
                self.recorder = None
        if not ok:
            try:  # best effort: a timed-out plant must not go on stepping until the next episode
                self._set(self.cli_plant_set, {'paused': True}, 'pause plant')
            except EpisodeError:
                pass
            raise EpisodeError(f'episode timed out after {budget:.1f} s: {len(self._states)} of {n + 1} '
                               f'states, {len(self._cmds)} commands')
        steps = np.arange(n + 1)
        missing = [k for k in range(n + 1) if k not in self._states or k not in self._cmds]
        if missing:
            raise EpisodeError(f'lost {len(missing)} samples (first step {missing[0]}): raise qos_depth')
        pos = np.array([self._states[k].position for k in range(n + 1)])
        u = np.array([self._cmds[k].current for k in range(n + 1)])
        t = steps * dt
        ref = evaluate(ref_spec, t)
        m = metrics(t, pos - ref[0], u, r=ref[0], current_limit=laws.DEFAULT_CURRENT_LIMIT,
                    gamma1=self.spec.gamma1, gamma2=self.spec.gamma2)
        out = {k: float(v) for k, v in m.items()}
        out['steps'] = n
        out['wall_time'] = time.perf_counter() - t_wall
        out['record_path'] = record_path
        self.evaluations += 1
        return out

    def _reset_both(self, seed: int) -> None:
        res = self._call(self.cli_ctrl_reset, self._Trigger.Request(), 'reset controller')
        if not res.success:
            raise EpisodeError(f'reset controller: {res.message}')
        req = self._ResetPlant.Request(scope=0, seed_offset=int(seed))
        res = self._call(self.cli_plant_reset, req, 'reset plant')
        if res.result.result != 1:
            raise EpisodeError(f'reset plant: {res.result.error_message}')
        self._states.clear()
        self._cmds.clear()

    def _open_bag(self, path: str, plant_params: dict, seed: int):
        """A bag of the episode: the four lab topics (log time = plant time) and, in custom_data, the
        plant's parameters with the episode's effective seed (so ``tools/ehss resim`` re-runs it)."""
        from ehss_record.bag import BagWriter
        from ehss_record.recorder_node import PLANT_PARAMS_KEY, plant_params_json
        types = {'plant_state': 'PlantState', 'valve_command': 'ValveCommand', 'reference': 'Reference',
                 'controller_state': 'ControllerState'}
        topics = {k: f'{self._ns}/{k}' for k in types}
        # the plant draws from seed + seed_offset
        snap = {**plant_params, 'seed': int(plant_params['seed']) + int(seed)}
        w = BagWriter(path, {topics[k]: (f'ehss_msgs/msg/{t}', None) for k, t in types.items()},
                      custom_data={PLANT_PARAMS_KEY: plant_params_json(snap)})
        self.recorder = (w, topics)
        return w

    def evaluate(self, X: np.ndarray) -> dict[str, np.ndarray]:
        """Sequential episodes for every row of X; a failed episode scores +inf (its error is kept)."""
        X = np.atleast_2d(np.asarray(X, dtype=float))
        rows = []
        self.errors: list[str] = []
        for x in X:
            try:
                rows.append(self.run_episode(x))
            except EpisodeError as exc:
                self.errors.append(str(exc))
                rows.append({'objective': math.inf})
        keys = ['objective', *METRIC_NAMES]
        out = {k: np.array([r.get(k, math.nan) for r in rows], dtype=float) for k in keys}
        self.last = out
        return out

    def __call__(self, X: np.ndarray) -> np.ndarray:
        return self.evaluate(X)['objective']

    def close(self) -> None:
        """Destroy the private node."""
        self.executor.remove_node(self.node)
        self.node.destroy_node()
        self.executor.shutdown()

"""HIL evaluator: every candidate is a lockstep episode over ROS on one of N rigs (plant + controller).

A *rig* is a plant node in ``mode: lockstep`` and a controller node in one namespace (``/ehss``,
``/rig1``, ...).  :class:`Rig` is the client of one rig: a private node + executor that the calling thread
spins itself, so it works from any thread (an action's execute callback, a worker thread).
:class:`HilEvaluator` spreads a batch of candidates over its rigs (one thread per rig, each takes the next
candidate when it is free); lockstep episodes are deterministic, so the result does not depend on which
rig ran which candidate.  A rig that fails (service gone, no progress, lost samples) is marked dead, its
episode goes back to the queue for another rig, and the loss is reported; a dead rig that answers again
re-joins at the next batch.

Every run leaves each rig as it found it: :meth:`HilEvaluator.open` takes a snapshot of the plant's
``paused`` / ``max_steps`` and the controller's ``controller`` / ``reference`` / gains, and
:meth:`HilEvaluator.close` restores them (also after errors and cancels).

This module imports rclpy; ``ehss_tuner.abc`` and ``ehss_tuner.evaluators`` stay pure.
"""

from __future__ import annotations

import math
import threading
import time
from collections import deque
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

import numpy as np
from diagnostic_msgs.msg import DiagnosticStatus
from rcl_interfaces.srv import GetParameters, SetParameters
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from rclpy.parameter import Parameter, parameter_value_to_python
from std_srvs.srv import Trigger

from ehss_common import services, wire
from ehss_common.qos import LATCHED_READER_DEPTH, lab_qos, latched_qos
from ehss_common.rcl import WaitSet, take_all
from ehss_controller.objective import METRIC_NAMES
from ehss_msgs.msg import ControllerState, PlantState, Reference, Result, ValveCommand
from ehss_msgs.srv import ResetPlant

from .episodes import Cancelled, EpisodeError, EpisodeSpec
from .rigs import EpisodePlan, RigError, RigProgress, RigUnusable, normalise_namespace, open_episode_bag

__all__ = ['Rig', 'HilEvaluator', 'MAX_ATTEMPTS']

#: an episode is tried on at most this many rigs (or times) before it scores +inf
MAX_ATTEMPTS = 3
#: the plant-side lab parameters a run changes and restores
PLANT_LAB_PARAMS = ('paused', 'max_steps')
#: the episode collector's sleep between takes [s] (see ``Rig._collect``)
COLLECT_POLL_S = 0.002
#: the nodes of a rig that must have said ``ready`` (their latched report on ``<ns>/ready``)
READY_NODES = ('ehss_plant', 'ehss_controller')
#: how long a rig whose services exist may take to say ready [s] (loading its kernels on a loaded machine)
STARTUP_S = 60.0
#: the bound of every call while the tuner is stopping (SIGINT/SIGTERM/SIGHUP, its parent died) [s]: the
#: rig may be going down with it, and the process must be gone within about 2 s
HURRY_S = 0.3


def param_msg(name: str, value):
    """rcl_interfaces/Parameter message of a Python value (type from the value)."""
    if isinstance(value, bool):
        return Parameter(name, Parameter.Type.BOOL, value).to_parameter_msg()
    if isinstance(value, int):
        return Parameter(name, Parameter.Type.INTEGER, int(value)).to_parameter_msg()
    if isinstance(value, str):
        return Parameter(name, Parameter.Type.STRING, value).to_parameter_msg()
    return Parameter(name, Parameter.Type.DOUBLE, float(value)).to_parameter_msg()


_PS_STEP, _PS_POSITION = wire.PLANT_STATE.fields.index('step'), wire.PLANT_STATE.fields.index('position')
_VC_STEP, _VC_CURRENT = wire.VALVE_COMMAND.fields.index('step'), wire.VALVE_COMMAND.fields.index('current')


def header_step(data: bytes) -> int:
    """``step`` of a serialised lab message (``std_msgs/Header header`` then ``uint64 step``, little-endian
    CDR): after the stamp (8 bytes) and the frame_id string, aligned to 8."""
    n = int.from_bytes(data[12:16], 'little')  # frame_id length with its NUL
    off = 4 + ((12 + n + 7) & ~7)
    return int.from_bytes(data[off:off + 8], 'little')


class _Collector:
    """Preallocated per-step buffers of one episode (16 bytes a step, no message objects kept)."""

    def __init__(self, n: int) -> None:
        self.n = n
        self.pos = np.full(n + 1, math.nan)
        self.u = np.full(n + 1, math.nan)
        self.have_s = np.zeros(n + 1, dtype=bool)
        self.have_c = np.zeros(n + 1, dtype=bool)
        self.top = -1               # highest plant step seen (progress)
        self.last_progress = self.t_start = self.t_end = time.monotonic()
        self.cpu = 0.0              # CPU time of this thread while it collected the episode [s]

    def state(self, k: int, position: float) -> bool:
        if 0 <= k <= self.n:
            self.pos[k] = position
            self.have_s[k] = True
            if k > self.top:
                self.top = k
                self.last_progress = time.monotonic()
            return True
        return False

    def command(self, k: int, current: float) -> bool:
        if 0 <= k <= self.n:
            self.u[k] = current
            self.have_c[k] = True
            return True
        return False

    def complete(self) -> bool:
        return bool(self.have_s[self.n] and self.have_c[self.n])


class Rig:
    """Client of one rig (plant + controller in ``namespace``): lockstep episodes over ROS.

    Per episode: read the plant's parameters (``mode: lockstep`` required), open the bag if asked (before
    anything on the rig changes), pause the plant, set the controller's ``controller``, ``reference`` and
    ``<law>.<gain>`` (one all-or-nothing ``set_parameters`` call), reset controller and plant (seed offset
    = episode seed; the controller's reset applies the swap and gains without offset), set
    ``max_steps = n`` and unpause; collect ``plant_state`` and ``valve_command`` for steps 0..n; score
    with ``metrics``.
    """

    def __init__(self, namespace: str, *, context=None, timeout: float = 10.0, step_timeout: float = 0.02,
                 cancel: Callable[[], bool] | None = None, hurry: Callable[[], bool] | None = None) -> None:
        self.ns = normalise_namespace(namespace)
        self.hurry = hurry or (lambda: False)   # true: every call bounded by HURRY_S (the tuner stops)
        self.name = self.ns or '/'
        self.timeout = float(timeout)
        self.step_timeout = float(step_timeout)
        self.cancel = cancel or (lambda: False)
        self.collect_poll = COLLECT_POLL_S
        self.node = Node('ehss_tuner_hil', namespace=self.ns or '/', context=context)
        self.executor = SingleThreadedExecutor(context=context)
        self.executor.add_node(self.node)
        n, ns = self.node, self.ns
        self.cli_ctrl_set = n.create_client(SetParameters, f'{ns}/ehss_controller/set_parameters')
        self.cli_ctrl_get = n.create_client(GetParameters, f'{ns}/ehss_controller/get_parameters')
        self.cli_plant_set = n.create_client(SetParameters, f'{ns}/ehss_plant/set_parameters')
        self.cli_plant_get = n.create_client(GetParameters, f'{ns}/ehss_plant/get_parameters')
        self.cli_ctrl_reset = n.create_client(Trigger, f'{ns}/ehss_controller/reset')
        self.cli_plant_reset = n.create_client(ResetPlant, f'{ns}/ehss_plant/reset')
        self._qos = lab_qos('reliable', 5000)  # deep: a starved collector must not lose lockstep samples
        self._col: _Collector | None = None
        # raw CDR: decoding two fields with a fixed layout is far cheaper than rclpy's deserialiser
        self.sub_state = n.create_subscription(PlantState, f'{ns}/plant_state', self._on_state, self._qos,
                                               raw=True)
        self.sub_cmd = n.create_subscription(ValveCommand, f'{ns}/valve_command', self._on_cmd, self._qos,
                                             raw=True)
        # each node's latched 'ready' report: its services exist from construction, but it answers them
        # only once its kernels are loaded and its loop runs (seconds on a loaded machine).  Created last:
        # a report received proves the rig matched this reader, so (endpoints are announced in order) also
        # the service clients' response readers -- before that, Fast DDS drops a service's response
        self.said_ready: set[str] = set()
        self.sub_ready = n.create_subscription(DiagnosticStatus, f'{ns}/ready', self._on_ready,
                                               latched_qos(LATCHED_READER_DEPTH))
        self._rec_subs: list = []      # reference / controller_state: created on the first recording
        self._bag = None               # (writer, topic names, dt) while recording the episode
        self._bag_ready = None         # the same, opened before the rig is touched, not yet recording
        self._bag_error = ''
        self._recorded_last: dict[str, int] = {}
        self._recorded_stride: dict[str, int] = {}
        self.progress = RigProgress(self.name)
        self.snapshot: dict | None = None
        self.evaluations = 0

    # ----------------------------------------------------------------- plumbing
    def _on_ready(self, msg: DiagnosticStatus) -> None:
        if msg.message == 'ready':
            self.said_ready.add(msg.name.rsplit('/', 1)[-1])

    def _log_ns(self, k: int) -> int:
        return int(round(k * self._bag[2] * 1e9))

    def _write(self, name: str, data: bytes, k: int) -> None:
        try:
            self._bag[0].write(self._bag[1][name], data, self._log_ns(k))
        except Exception as exc:  # noqa: BLE001 - a full disk must not kill the callback; reported after
            self._bag_error = self._bag_error or f'{type(exc).__name__}: {exc}'

    def _on_state(self, data: bytes) -> None:
        col = self._col
        if col is None:
            return
        v = wire.PLANT_STATE.unpack_any(data)
        k = int(v[_PS_STEP])
        if col.state(k, v[_PS_POSITION]):
            self.progress.step = col.top
            if self._bag is not None:
                self._write('plant_state', data, k)

    def _on_cmd(self, data: bytes) -> None:
        col = self._col
        if col is None:
            return
        v = wire.VALVE_COMMAND.unpack_any(data)
        k = int(v[_VC_STEP])
        if col.command(k, v[_VC_CURRENT]) and self._bag is not None:
            self._write('valve_command', data, k)

    def _recorded(self, name: str):
        def cb(data: bytes) -> None:
            if self._col is not None:
                k = header_step(data)
                if 0 <= k <= self._col.n:
                    last = self._recorded_last.get(name, -1)
                    if k > last >= 0:   # the topic's stride (the controller's publish_divider)
                        self._recorded_stride[name] = math.gcd(self._recorded_stride.get(name, 0), k - last)
                    self._recorded_last[name] = max(last, k)
                    if self._bag is not None:
                        self._write(name, data, k)
        return cb

    def _recorded_up_to(self, k: int) -> bool:
        """Every recorded topic has its last sample at or before step ``k`` (on its stride)."""
        if len(self._recorded_last) != len(self._rec_subs):
            return False
        strides = self._recorded_stride
        return all(last >= k - k % max(strides.get(n, 1), 1) for n, last in self._recorded_last.items())

    def _collect(self, pred: Callable[[], bool], timeout: float, stall: float | None = None,
                 poll: float = 0.0) -> bool:
        """Take the episode's messages straight from their subscriptions (no executor round per message)
        until ``pred()``; False after ``timeout`` s, RigError after ``stall`` s without a new step.

        ``poll`` > 0: after each take, sleep that long before waiting again, so that this thread wakes a
        few hundred times a second instead of once per message (the rig's loop keeps the CPU; the
        subscriptions' depth holds what arrives meanwhile)."""
        subs = [(self.sub_state, self._on_state), (self.sub_cmd, self._on_cmd)]
        subs += [(s, s.callback) for s in self._rec_subs]
        end = time.monotonic() + timeout
        with WaitSet(self.node.context, subscriptions=[s for s, _ in subs]) as ws:
            while not pred():
                now = time.monotonic()
                if now >= end:
                    return bool(pred())
                self._check(stall)
                ws.wait(5_000_000)
                for sub, handle in subs:
                    for data in take_all(sub):
                        handle(data)
                if poll > 0.0 and not pred():
                    time.sleep(poll)
        return True

    def _check(self, stall: float | None) -> None:
        if self.cancel():
            raise Cancelled('cancelled')
        if not self.node.context.ok():
            raise RigError('ROS context shut down')
        if stall is not None and time.monotonic() - self._col.last_progress > stall:
            raise RigError(f'rig {self.name} stalled: no new lockstep step for {stall:g} s (at step '
                           f'{self._col.top} of {self._col.n}; is the plant or controller gone?)')

    def _spin_until(self, pred: Callable[[], bool], timeout: float, stall: float | None = None) -> bool:
        """Spin until ``pred()``; False after ``timeout`` s, RigError after ``stall`` s without progress."""
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            if pred():
                return True
            self._check(stall)
            self.executor.spin_once(timeout_sec=0.005)
        return bool(pred())

    def _call(self, client, request, what: str):
        """The answer to ``request`` within ``self.timeout`` s (RigError otherwise; a read-only request is
        sent again: ``ehss_common.services.call``)."""
        timeout = min(self.timeout, HURRY_S) if self.hurry() else self.timeout
        if not client.wait_for_service(timeout_sec=min(timeout, 5.0)):
            raise RigError(f'{what}: service {client.srv_name} not available')
        res = services.call(client, request, lambda fut, t: self._spin_until(fut.done, t), timeout)
        if res is None:
            raise RigError(f'{what}: no answer from {client.srv_name} within {timeout} s')
        return res

    def _set(self, client, params: dict, what: str) -> None:
        req = SetParameters.Request(parameters=[param_msg(k, v) for k, v in params.items()])
        res = self._call(client, req, what)
        bad = [(k, r.reason) for k, r in zip(params, res.results, strict=False) if not r.successful]
        if bad:
            raise EpisodeError(f'{what} on {self.name}: refused '
                               + '; '.join(f'{k}: {why}' for k, why in bad))

    def _get(self, client, names: list[str], what: str) -> dict:
        res = self._call(client, GetParameters.Request(names=names), what)
        if len(res.values) != len(names):
            raise RigError(f'{what}: {client.srv_name} answered {len(res.values)} of {len(names)} values')
        return {k: parameter_value_to_python(v) for k, v in zip(names, res.values, strict=True)}

    # ----------------------------------------------------------------- queries
    def not_ready(self, timeout: float = 2.0, startup: float = STARTUP_S) -> str:
        """Why the rig cannot take an episode yet ('' when it can): the plant's and controller's services
        must appear within ``timeout`` s, then both nodes must have said ``ready`` (kernels loaded, loop
        running); a rig whose services are there gets up to ``startup`` s for that."""
        clients = (self.cli_ctrl_set, self.cli_plant_set, self.cli_ctrl_reset, self.cli_plant_reset)
        end = time.monotonic() + timeout
        missing = [c.srv_name for c in clients
                   if not c.wait_for_service(timeout_sec=max(0.05, end - time.monotonic()))]
        if missing:
            return 'plant/controller services not available: ' + ', '.join(missing)
        if not self._spin_until(lambda: self.said_ready >= set(READY_NODES), max(timeout, startup)):
            silent = sorted(set(READY_NODES) - self.said_ready)
            return (f'{", ".join(silent)} said no "ready" within {max(timeout, startup):g} s of its services '
                    f'appearing (still loading its kernels, or its loop is stuck)')
        return ''

    def available(self, timeout: float = 2.0, startup: float = STARTUP_S) -> bool:
        """True when the rig can take an episode (see :meth:`not_ready`)."""
        return not self.not_ready(timeout, startup)

    def alive(self, timeout: float = 1.0) -> bool:
        """True when the rig answers a parameter read within ``timeout`` (a quick liveness probe)."""
        saved, self.timeout = self.timeout, min(self.timeout, timeout)
        try:
            self._get(self.cli_plant_get, ['mode'], 'probe')
            self._get(self.cli_ctrl_get, ['controller'], 'probe')
            return True
        except EpisodeError:
            return False
        finally:
            self.timeout = saved

    def plant_parameters(self) -> dict:
        """Parameter values of the plant node (name -> value)."""
        from ehss_plant.param_specs import ALL_SPECS
        return self._get(self.cli_plant_get, list(ALL_SPECS), 'read plant parameters')

    def controller_law(self) -> str:
        """The controller node's present law (its ``controller`` parameter)."""
        return str(self._get(self.cli_ctrl_get, ['controller'], 'read controller')['controller'])

    def set_plant(self, values: dict) -> None:
        """Set plant parameters (one all-or-nothing call); EpisodeError with the plant's reason if refused."""
        self._set(self.cli_plant_set, values, 'set plant parameters')

    def step_rate(self, n: int, timeout: float = 120.0) -> float:
        """Lockstep steps/s of the rig running ``n`` steps on its own (this client collects nothing: the
        plant pauses itself at ``max_steps``, polled every 20 ms) -- the rig's speed without a listener."""
        self._set(self.cli_plant_set, {'paused': True}, 'pause plant')
        self._reset_both(0)
        self._set(self.cli_plant_set, {'max_steps': n, 'paused': False}, 'start plant')
        t0 = time.monotonic()
        while time.monotonic() - t0 < timeout:
            if self._get(self.cli_plant_get, ['paused'], 'poll plant')['paused']:
                return n / (time.monotonic() - t0)
            self._spin_until(lambda: False, 0.02)
        self._pause_quietly()
        raise RigError(f'rig {self.name} did not run {n} steps within {timeout:g} s')

    # ----------------------------------------------------------------- snapshot / restore
    def take_snapshot(self, laws_used: Sequence[str]) -> None:
        """Remember the plant's paused/max_steps and the controller's law, reference and the gains of
        ``laws_used`` (what an episode changes), to be put back by :meth:`restore`."""
        from ehss_controller import laws
        names = ['controller', 'reference'] + [f'{law}.{g}' for law in laws_used
                                                for g in laws.gain_names(law)]
        ctrl = self._get(self.cli_ctrl_get, names, 'snapshot controller')
        plant = self._get(self.cli_plant_get, list(PLANT_LAB_PARAMS), 'snapshot plant')
        self.snapshot = {'controller': {k: v for k, v in ctrl.items() if v is not None},
                         'plant': {k: v for k, v in plant.items() if v is not None}}

    def restore(self) -> str:
        """Put the snapshot back (controller first, then the plant's max_steps and paused); '' or a reason."""
        if self.snapshot is None:
            return ''
        snap, self.snapshot = self.snapshot, None
        saved, self.timeout = self.timeout, min(self.timeout, 5.0)
        cancel, self.cancel = self.cancel, (lambda: False)  # restoring is never cancelled
        try:
            self._set(self.cli_plant_set, {'paused': True}, 'restore: pause plant')
            self._set(self.cli_ctrl_set, snap['controller'], 'restore controller')
            plant = dict(snap['plant'])
            paused = plant.pop('paused', True)
            self._set(self.cli_plant_set, plant, 'restore plant')
            self._set(self.cli_plant_set, {'paused': paused}, 'restore plant')
            return ''
        except EpisodeError as exc:
            return str(exc)
        finally:
            self.timeout, self.cancel = saved, cancel

    # ----------------------------------------------------------------- episodes
    def run_episode(self, spec: EpisodeSpec, names: Sequence[str], gains: Sequence[float], *,
                    seed: int | None = None, record_path: str = '', max_steps: int | None = None) -> dict:
        """One episode of ``gains`` (values of ``names``): metrics (floats) + ``steps``, ``wall_time``."""
        t_wall = time.perf_counter()
        pp = self.plant_parameters()
        if pp.get('mode') != 'lockstep':
            raise RigError(f"plant mode on {self.name} is {pp.get('mode')!r}; "
                           'HIL episodes need mode:=lockstep')
        dt = float(pp['dt'])
        ep = EpisodePlan.of(spec, names, gains, dt, seed, max_steps)
        try:
            if record_path:  # before the rig is touched: a bad path changes nothing
                self._open_bag(record_path, pp, ep.seed, dt)
            self.progress.state, self.progress.step, self.progress.steps = 'running', 0, ep.n
            self._set(self.cli_plant_set, {'paused': True}, 'pause plant')
            self._set(self.cli_ctrl_set, ep.controller_params, 'set controller parameters')
            col = self._episode(ep.n, ep.seed)   # its reset applies the swap and gains without offset
        finally:
            self._close_bag()
            self.progress.state = 'idle'
        out = ep.score(col.pos, col.u)
        out.update(steps=ep.n, wall_time=time.perf_counter() - t_wall, record_path=record_path, rig=self.name,
                   lockstep_s=col.t_end - col.t_start,  # from the unpause to the last answer
                   collect_cpu_s=col.cpu)
        self.evaluations += 1
        self.progress.episodes += 1
        return out

    def _episode(self, n: int, seed: int) -> _Collector:
        self._reset_both(seed)
        col = self._col = _Collector(n)
        self._bag, self._bag_ready = self._bag_ready, None  # record from the episode's step 0 on
        self._recorded_last, self._recorded_stride = {}, {}
        budget = self.timeout + n * self.step_timeout
        try:
            self._set(self.cli_plant_set, {'max_steps': n, 'paused': False}, 'start plant')
            col.last_progress = col.t_start = time.monotonic()
            cpu0 = time.thread_time()
            ok = self._collect(col.complete, budget, stall=self.timeout, poll=self.collect_poll)
            col.t_end, col.cpu = time.monotonic(), time.thread_time() - cpu0
            if ok and self._bag is not None:  # the controller publishes reference/controller_state after
                self._collect(lambda: self._recorded_up_to(n), 1.0)  # its answer
        except BaseException:
            self._pause_quietly()  # a failed or cancelled episode must not go on stepping
            raise
        finally:
            self._col = None
        if not ok:
            self._pause_quietly()
            raise RigError(f'episode on {self.name} timed out after {budget:.1f} s: {int(col.have_s.sum())} '
                           f'of {n + 1} states, {int(col.have_c.sum())} commands')
        missing = np.flatnonzero(~(col.have_s & col.have_c))
        if missing.size:
            raise RigError(f'lost {missing.size} samples on {self.name} (first step {int(missing[0])}): '
                           'raise qos_depth')
        if self._bag_error:
            raise EpisodeError(f'writing the bag failed: {self._bag_error}')
        return col

    def _pause_quietly(self) -> None:
        saved, self.cancel = self.cancel, (lambda: False)
        try:
            self._set(self.cli_plant_set, {'paused': True}, 'pause plant')
        except EpisodeError:
            pass
        finally:
            self.cancel = saved

    def _reset_both(self, seed: int) -> None:
        res = self._call(self.cli_ctrl_reset, Trigger.Request(), 'reset controller')
        if not res.success:
            raise RigError(f'reset controller on {self.name}: {res.message}')
        req = ResetPlant.Request(scope=0, seed_offset=int(seed))
        res = self._call(self.cli_plant_reset, req, 'reset plant')
        if res.result.result != Result.RESULT_OK:
            raise RigError(f'reset plant on {self.name}: {res.result.error_message}')

    # ----------------------------------------------------------------- recording
    def _open_bag(self, path: str, plant_params: dict, seed: int, dt: float) -> None:
        """A bag of the episode (``open_episode_bag``), written from the collected messages."""
        w, topics = open_episode_bag(path, self.ns, plant_params, seed)
        self._bag_ready, self._bag_error, self._recorded_last = (w, topics, dt), '', {}
        self._recorded_stride = {}
        self._ensure_record_subscriptions()

    def _ensure_record_subscriptions(self) -> None:
        if self._rec_subs:
            return
        n, ns = self.node, self.ns
        self._rec_subs = [
            n.create_subscription(Reference, f'{ns}/reference', self._recorded('reference'), self._qos,
                                  raw=True),
            n.create_subscription(ControllerState, f'{ns}/controller_state',
                                  self._recorded('controller_state'), self._qos, raw=True)]
        # wait for the match, or the first messages of the episode would be lost (DDS discovery)
        self._spin_until(lambda: all(s.get_publisher_count() > 0 for s in self._rec_subs),
                         min(self.timeout, 5.0))

    def _close_bag(self) -> None:
        bag = self._bag or self._bag_ready
        self._bag = self._bag_ready = None
        if bag is None:
            return
        w = bag[0]
        try:
            w.close()
        except Exception as exc:  # noqa: BLE001 - reported, never raised from a finally
            self._bag_error = self._bag_error or f'{type(exc).__name__}: {exc}'

    def close(self) -> None:
        """Destroy the private node (call :meth:`restore` first)."""
        self._close_bag()
        self.executor.remove_node(self.node)
        self.node.destroy_node()
        self.executor.shutdown()


@dataclass
class _Batch:
    """Shared state of one :meth:`HilEvaluator.evaluate` call."""

    X: np.ndarray
    queue: deque = field(default_factory=deque)      # (row, attempts)
    rows: dict = field(default_factory=dict)          # row -> metrics dict
    lock: threading.Lock = field(default_factory=threading.Lock)
    cancelled: bool = False
    finished: int = 0


class HilEvaluator:
    """Candidates as lockstep episodes on N rigs.  Call with X (m, D) -> objectives (m,).

    ``rigs``: namespaces of the rigs (plant + controller each); ``in_process``: instead of clients of
    running rigs, a plant and a controller node composed in this process per namespace
    (:class:`ehss_tuner.inprocess.InProcessRig`: the spec's plant, no DDS in the loop).
    :meth:`open` checks that they answer, that their plant parameters agree (so the result does not
    depend on the rig) and takes each rig's snapshot; :meth:`close` restores and destroys.  ``errors``
    lists the failed episodes of the last batch (each scored +inf), ``lost`` the rig failures of the
    whole run (namespace, reason).
    """

    def __init__(self, names: Sequence[str], spec: EpisodeSpec, *, rigs: Sequence[str] = ('/ehss',),
                 context=None, timeout: float = 10.0, step_timeout: float = 0.02,
                 cancel: Callable[[], bool] | None = None, max_steps: int | None = None,
                 in_process: bool = False, holder: str = 'ehss_tuner',
                 hurry: Callable[[], bool] | None = None) -> None:
        if not rigs:
            raise ValueError('no rigs given')
        spaces = [normalise_namespace(r) for r in rigs]
        if len(set(spaces)) != len(spaces):
            raise ValueError(f'a rig is listed twice: {list(rigs)}')
        self.names = list(names)
        self.spec = spec
        self.max_steps = max_steps
        self.cancel = cancel or (lambda: False)
        if in_process:  # plant + controller nodes composed in this process, one per namespace given
            from .inprocess import InProcessRig
            self.rigs = [InProcessRig(spec, ns, context=context, cancel=self.cancel) for ns in spaces]
        else:
            self.rigs = [Rig(ns, context=context, timeout=timeout, step_timeout=step_timeout,
                             cancel=self.cancel, hurry=hurry) for ns in spaces]
        self.errors: list[str] = []
        self.lost: list[tuple[str, str]] = []
        self.notes: list[str] = []
        self.evaluations = 0
        self.last: dict[str, np.ndarray] = {}
        self.on_progress: Callable[[], None] | None = None  # called by __call__ batches (feedback)
        self.rows: list[dict] = []  # the last batch's episodes (metrics, rig, steps, wall_time, lockstep_s)
        self.batch_done = 0      # candidates of the running batch finished
        self.batch_size = 0
        self._claims: dict = {}  # rig name -> ehss_common.locks.Claim while open
        self.holder = holder     # who claims the rigs (said to a second client)

    # ----------------------------------------------------------------- run set-up / tear-down
    def open(self, laws_used: Sequence[str] | None = None, wait: float = 5.0) -> None:
        """Claim the rigs, check them, compare their plant parameters and snapshot them; RigUnusable if
        none can run an episode (claimed by another HIL client, not answering, plant not in lockstep)."""
        laws_used = list(laws_used or [self.spec.law])
        ready, params = [], {}
        for rig in self.rigs:
            why = self._claim(rig) or rig.not_ready(timeout=wait)
            if why:
                self._mark_dead(rig, why)
                continue
            try:
                pp = rig.plant_parameters()
                if pp.get('mode') != 'lockstep':
                    self._mark_dead(rig, f"plant mode on {rig.name} is {pp.get('mode')!r}; HIL episodes need "
                                         'mode:=lockstep (restart the plant with -p mode:=lockstep)')
                    continue
                params[rig.name] = pp
                rig.take_snapshot(laws_used)
                ready.append(rig)
            except EpisodeError as exc:
                self._mark_dead(rig, str(exc))
        if not ready:
            self._release_claims()
            raise RigUnusable('no rig can run an episode: '
                              + '; '.join(f'{ns}: {why}' for ns, why in self.lost))
        why = _plant_mismatch(params)
        if why:
            self.close()
            raise EpisodeError(why)

    def _claim(self, rig) -> str:
        """Claim ``rig`` for this run ('' when done, else who holds it): one HIL client per rig at a time
        (``ehss_common.locks``: released when this process ends, however it ends)."""
        from ehss_common.locks import Claim, ClaimError, domain_key
        try:
            self._claims[rig.name] = Claim.take('rig', domain_key(rig.name),
                                                f'a HIL run of {self.holder}')
        except ClaimError as exc:
            return f'{exc}: another tuner (or HIL client) is driving this rig'
        except OSError as exc:
            return f'cannot claim rig {rig.name}: {exc}'
        return ''

    def _release_claims(self) -> None:
        for claim in self._claims.values():
            claim.release()
        self._claims = {}

    def close(self) -> str:
        """Restore every rig's snapshot and destroy the clients; returns the restore problems ('' if none)."""
        problems = []
        for rig in self.rigs:
            why = rig.restore()
            if why:
                problems.append(f'{rig.name}: {why}')
            rig.close()
        self.rigs = []
        self._release_claims()
        return ('could not restore ' + '; '.join(problems)) if problems else ''

    def __enter__(self) -> HilEvaluator:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    # ----------------------------------------------------------------- single episodes
    @property
    def live(self) -> list[Rig]:
        return [r for r in self.rigs if r.progress.state != 'dead']

    def run_episode(self, gains: Sequence[float], *, seed: int | None = None, record_path: str = '') -> dict:
        """One episode on the first live rig (raises EpisodeError / RigError / Cancelled)."""
        if not self.live:
            raise RigError('no live rig: ' + '; '.join(f'{ns}: {why}' for ns, why in self.lost))
        return self.live[0].run_episode(self.spec, self.names, gains, seed=seed, record_path=record_path,
                                        max_steps=self.max_steps)

    def progress(self) -> list[RigProgress]:
        """Per-rig progress (copies)."""
        return [RigProgress(**vars(r.progress)) for r in self.rigs]

    # ----------------------------------------------------------------- batches
    def evaluate(self, X: np.ndarray, on_progress: Callable[[], None] | None = None) -> dict[str, np.ndarray]:
        """Episodes for every row of X spread over the live rigs; a failed episode scores +inf (``errors``).

        Raises Cancelled when ``cancel()`` became true (the episodes running then are stopped, not counted).
        ``on_progress()`` is called from this thread whenever an episode ends and every 0.25 s."""
        X = np.atleast_2d(np.asarray(X, dtype=float))
        self.errors = []
        self._revive()
        b = _Batch(X, deque((i, 0) for i in range(X.shape[0])))
        self.batch_done, self.batch_size = 0, X.shape[0]
        live = self.live
        if live:  # one thread per rig (also for one: this thread reports progress while it runs)
            threads = [threading.Thread(target=self._work, args=(r, b), daemon=True, name=f'rig{r.name}')
                       for r in live]
            for t in threads:
                t.start()
            last = time.monotonic()
            while any(t.is_alive() for t in threads):
                time.sleep(0.02)
                due = b.finished != self.batch_done or time.monotonic() - last > 0.25
                if on_progress is not None and due:
                    self.batch_done, last = b.finished, time.monotonic()
                    on_progress()
        self.batch_done = b.finished
        if b.cancelled:
            raise Cancelled('cancelled')
        for i, _ in b.queue:  # every rig is dead: what is left cannot run
            self.errors.append(f'candidate {i}: no live rig left ('
                               + '; '.join(f'{ns}: {why}' for ns, why in self.lost) + ')')
            b.rows[i] = {'objective': math.inf}
        rows = self.rows = [b.rows[i] for i in range(X.shape[0])]  # per episode: metrics, rig, timing
        keys = ['objective', *METRIC_NAMES]
        out = {k: np.array([r.get(k, math.nan) for r in rows], dtype=float) for k in keys}
        self.evaluations += X.shape[0]
        self.last = out
        return out

    def __call__(self, X: np.ndarray) -> np.ndarray:
        return self.evaluate(X, self.on_progress)['objective']

    def _work(self, rig: Rig, b: _Batch) -> None:
        """Take candidates from the queue until it is empty, the run is cancelled or the rig dies."""
        while True:
            with b.lock:
                if b.cancelled or not b.queue:
                    return
                i, attempts = b.queue.popleft()
            try:
                row = rig.run_episode(self.spec, self.names, b.X[i], max_steps=self.max_steps)
            except Cancelled:
                with b.lock:
                    b.cancelled = True
                return
            except RigError as exc:
                if not self._rig_failed(rig, b, i, attempts, str(exc)):
                    return
                continue
            except EpisodeError as exc:
                row = {'objective': math.inf}
                with b.lock:
                    self.errors.append(f'candidate {i}: {exc}')
            with b.lock:
                b.rows[i] = row
                b.finished += 1

    def _rig_failed(self, rig: Rig, b: _Batch, i: int, attempts: int, why: str) -> bool:
        """Hand candidate i back (or score it +inf after MAX_ATTEMPTS); True if ``rig`` may go on."""
        rig.progress.failures += 1
        alive = rig.alive(timeout=1.0)
        with b.lock:
            if attempts + 1 < MAX_ATTEMPTS:
                b.queue.appendleft((i, attempts + 1))
                what = f'candidate {i} handed back (attempt {attempts + 1} of {MAX_ATTEMPTS})'
            else:
                b.rows[i] = {'objective': math.inf}
                b.finished += 1
                self.errors.append(f'candidate {i}: failed on {MAX_ATTEMPTS} attempts, last: {why}')
                what = f'candidate {i} scored +inf after {MAX_ATTEMPTS} attempts'
        if alive:
            self.lost.append((rig.name, f'{why}; the rig answers again, {what}'))
        else:
            self._mark_dead(rig, f'{why}; {what}')
        return alive

    def _mark_dead(self, rig: Rig, why: str) -> None:
        rig.progress.state, rig.progress.reason = 'dead', why
        self.lost.append((rig.name, why))

    def _revive(self) -> None:
        for rig in self.rigs:
            if rig.progress.state == 'dead' and rig.alive(timeout=0.2):
                rig.progress.state, rig.progress.reason = 'idle', ''
                self.notes.append(f'rig {rig.name} answers again and re-joined')
                if rig.snapshot is None:
                    try:
                        rig.take_snapshot([self.spec.law])
                    except EpisodeError:
                        pass


def _plant_mismatch(params: dict[str, dict]) -> str:
    """Reason why the rigs' plant parameters differ ('' when they agree): a result must not depend on
    the rig."""
    if len(params) < 2:
        return ''
    from ehss_plant.param_specs import PLANT_NAMES
    (first, ref), *others = params.items()
    for ns, p in others:
        diff = [k for k in (*PLANT_NAMES, 'mode') if p.get(k) != ref.get(k)]
        if diff:
            k = diff[0]
            return (f'rigs {first} and {ns} differ in {len(diff)} plant parameter(s), e.g. {k} = '
                    f'{ref.get(k)!r} vs {p.get(k)!r}: lockstep results would depend on the rig')
    return ''

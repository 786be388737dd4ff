"""One HIL run of the lab's processes: recorder, plant and controller started from their installed
executables, matched, reset and driven to the end of an episode by an own rclpy node (the
``Orchestrator``), then stopped in data-flow order; plus the demo's one-screen summary.

Used by ``tools/ehss demo`` (and its ``--compare`` runs), the soak (``benchmarks/soak.py``) and tests.
"""

from __future__ import annotations

import json
import math
import time
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from ehss_lab import procstat
from ehss_lab.runtime import ManagedProcess, executable, stop_together

NS = '/ehss'
#: how long a stopping run waits for the plant to pause before it stops the processes [s]
PAUSE_ON_STOP_S = 0.3


@dataclass
class EpisodeOptions:
    """What a demo episode runs (the demo's command-line options; an argparse Namespace works too)."""

    duration: float = 20.0
    controller: str = 'backstepping'
    reference: str | None = None
    disturbance: float = 0.1
    plant_param: list[str] = field(default_factory=list)
    controller_param: list[str] = field(default_factory=list)
    recorder_param: list[str] = field(default_factory=list)
    timeout: float | None = None
    rt: bool = False                 # real-time settings for plant and controller (see realtime_args)
    composed: bool = False           # plant and controller in one process (ehss_controller rig)
    command_timing: str = 'tick'     # plant command_timing: tick | arrival
    placement: str = 'none'          # CPU placement of the processes (PLACEMENTS)


#: CPU placement of (recorder, plant, controller) on the first two CPUs this process may use (a, b):
#: ``none`` lets the kernel decide; ``pair`` puts plant and controller on a and the recorder on b (the
#: exchange never has to wake a sleeping vCPU, which is slow on a VM); ``split`` puts the plant on a,
#: controller and recorder on b; ``auto`` (the demo's default) is ``pair`` on a machine with two or more
#: CPUs (quiet 2-vCPU VM, 20 s runs: 98.4 % on time against 92 % with ``none``; with ``--rt`` 100 %).
PLACEMENTS = {'none': (None, None, None), 'pair': (1, 0, 0), 'split': (1, 0, 1)}


def placement_cpus(name: str) -> tuple[str | None, str | None, str | None]:
    """``taskset -c`` CPU lists of (recorder, plant, controller) for a placement name."""
    import os
    cpus = sorted(os.sched_getaffinity(0))
    if name == 'auto':
        name = 'pair' if len(cpus) >= 2 else 'none'
    if name not in PLACEMENTS:
        raise ValueError(f'unknown placement {name!r}; expected one of {sorted(PLACEMENTS)} or auto')
    if len(cpus) < 2:
        return None, None, None
    return tuple(None if i is None else str(cpus[i]) for i in PLACEMENTS[name])
#: what ``--rt`` asks of the nodes (each says in its log and summary what was refused and why)
RT_PLANT = ['-p', 'rt_sched_fifo:=true', '-p', 'rt_priority:=60', '-p', 'rt_busy_wait_us:=100',
            '-p', 'rt_timer_slack_ns:=1']
#: the controller above the plant: sharing a CPU (placement pair), it answers as soon as a state arrives
#: instead of waiting for the plant's loop to finish its tick
RT_CONTROLLER = ['-p', 'rt_sched_fifo:=true', '-p', 'rt_priority:=65', '-p', 'rt_timer_slack_ns:=1']
#: realtime runs: the recorder's nice (process and session group, see ``lower_priority``)
RT_RECORDER_NICE = 10
#: realtime runs without --rt: the plant's nice (process and session group), so that on the CPU it shares
#: with the controller (placement pair) a state's answer is computed before the plant's loop takes the
#: CPU back.  Every lab process leads its own session, and with the kernel's autogroup (on in this VM's
#: kernel) a process nice orders only the threads of one session: the group's nice is what counts.
#: Quiet 2-vCPU VM, 2026-12-16, interleaved 20 s runs of the defaults: process nice 5 alone (the old
#: setting) 98.13-99.11 % on time (5 runs), group nice 5 98.63-99.50 % (5); group nice 5 against 10:
#: 98.80-99.46 % against 99.53-99.69 % (4 pairs); 10 against 19: no better, plant period error p99 worse
PLANT_NICE = 10
#: what every realtime run asks, privileges or not: 1 ns timer slack (prctl, unprivileged) for plant and
#: controller, so their sleeps end at the deadline instead of up to 50 us later
REALTIME_ARGS = ['-p', 'rt_timer_slack_ns:=1']


def last_json(text: str, prefix: str) -> dict | None:
    """The JSON object of the last line of ``text`` that holds ``prefix``: after it when the prefix ends
    in ': ' (e.g. ``'ehss_plant summary: '``), else starting at it (e.g. ``'{"recorder":'``)."""
    for line in reversed(text.splitlines()):
        i = line.find(prefix)
        if i >= 0:
            try:
                return json.loads(line[i + len(prefix):].strip()) if prefix.endswith(': ') else \
                    json.loads(line[i:])
            except ValueError:
                continue
    return None


class Orchestrator:
    """The run's own rclpy node (own Context and executor): follows the plant's diagnostics, waits for
    matching, calls the reset services, sets plant parameters.

    ``on_diagnostics(msg)`` is called with every DiagnosticArray received on /diagnostics (the soak
    samples them); ``diag`` / ``step`` keep the last plant status."""

    def __init__(self, node_name: str = 'ehss_demo', namespace: str = NS,
                 on_diagnostics: Callable | None = None, diagnostics_depth: int = 10) -> None:
        import rclpy
        from diagnostic_msgs.msg import DiagnosticArray
        from rclpy.executors import SingleThreadedExecutor
        from rclpy.node import Node

        self.ns = namespace
        self.context = rclpy.Context()
        from rclpy.signals import SignalHandlerOptions
        # not sys.argv (a NAME:=VALUE flag is no remap); no rclpy signal handlers: SIGINT/SIGTERM/SIGHUP
        # raise KeyboardInterrupt (tools/ehss main), so the caller's clean-up runs with ROS still up
        rclpy.init(args=[], context=self.context, signal_handler_options=SignalHandlerOptions.NO)
        self.node = Node(node_name, namespace=namespace, context=self.context)
        self.executor = SingleThreadedExecutor(context=self.context)
        self.executor.add_node(self.node)
        self.step = -1
        self.diag: dict[str, str] = {}
        self._on_diagnostics = on_diagnostics
        self.node.create_subscription(DiagnosticArray, '/diagnostics', self._on_diag, diagnostics_depth)
        # the nodes' ready reports (latched: a report sent before this node existed still arrives)
        from diagnostic_msgs.msg import DiagnosticStatus

        from ehss_common.qos import LATCHED_READER_DEPTH, latched_qos
        self.ready: dict[str, dict[str, str]] = {}
        self.node.create_subscription(DiagnosticStatus, f'{namespace}/ready', self._on_ready,
                                      latched_qos(LATCHED_READER_DEPTH))
        # the service clients of the run, created now: Fast DDS drops a response to a client whose
        # response reader the server has not matched within 100 ms, so a client made just before its
        # call can lose the answer to a request that was carried out (docs/reliability.md T4.8)
        self._clients: dict[str, Any] = {}
        from rcl_interfaces.srv import SetParameters
        from std_srvs.srv import Trigger

        from ehss_msgs.srv import ResetPlant
        for srv_type, name in ((Trigger, 'ehss_controller/reset'), (ResetPlant, 'ehss_plant/reset'),
                               (SetParameters, 'ehss_plant/set_parameters')):
            self.client(srv_type, f'{namespace}/{name}')

    def _on_ready(self, st) -> None:
        self.ready[st.name] = {kv.key: kv.value for kv in st.values}

    def all_ready(self, names: Iterable[str] = ('ehss_plant', 'ehss_controller')) -> bool:
        """Every named node (in this namespace) has reported ready (kernels compiled, loop entered)."""
        return all(f'{self.ns}/{n}' in self.ready for n in names)

    def _on_diag(self, msg) -> None:
        for st in msg.status:
            if 'plant' in st.name:
                self.diag = {kv.key: kv.value for kv in st.values}
                try:
                    self.step = int(self.diag.get('step', self.step))
                except ValueError:
                    pass
        if self._on_diagnostics is not None:
            self._on_diagnostics(msg)

    def spin_until(self, pred: Callable[[], bool], timeout: float,
                   procs: Iterable[ManagedProcess] = ()) -> bool:
        """Spin until ``pred()`` or ``timeout`` s; RuntimeError (with its last output) if one of ``procs``
        exits meanwhile."""
        procs = list(procs)
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            if pred():
                return True
            for p in procs:
                if not p.alive():
                    raise RuntimeError(f'{p.name} exited early (code {p.returncode}):\n{p.tail(15)}')
            self.executor.spin_once(timeout_sec=0.05)
        return bool(pred())

    def spin_for(self, seconds: float, until: Callable[[], bool] | None = None) -> bool:
        """Spin for ``seconds`` (or until ``until()``); True when ``until`` held (or none was given)."""
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            if until is not None and until():
                return True
            self.executor.spin_once(timeout_sec=0.05)
        return bool(until()) if until is not None else True

    def matched(self, lockstep: bool, composed: bool = False) -> bool:
        """Every lab topic has its subscribers: plant_state and valve_command two (peer + recorder; the
        recorder alone when plant and controller are composed in one process)."""
        c = self.node.count_subscribers
        ns = self.ns
        n = 1 if composed else 2
        ok = (c(f'{ns}/plant_state') >= n and c(f'{ns}/valve_command') >= n and c(f'{ns}/reference') >= 1
              and c(f'{ns}/controller_state') >= 1 and c(f'{ns}/joint_states') >= 1)
        return ok and (not lockstep or c('/clock') >= 1)

    def client(self, srv_type, name: str):
        """This node's client of service ``name`` (made on first use and kept for the node's life)."""
        if name not in self._clients:
            self._clients[name] = self.node.create_client(srv_type, name)
        return self._clients[name]

    def call(self, srv_type, name: str, request, timeout: float = 10.0):
        """Call a service and spin until it answers; RuntimeError when it is missing or silent."""
        from ehss_common import services

        client = self.client(srv_type, name)
        if not client.wait_for_service(timeout_sec=timeout):
            raise RuntimeError(f'service {name} is not available')

        def wait(fut, seconds: float) -> bool:
            end = time.monotonic() + seconds
            while not fut.done() and time.monotonic() < end:
                self.executor.spin_once(timeout_sec=0.05)
            return fut.done()
        res = services.call(client, request, wait, timeout)
        if res is None:
            raise RuntimeError(f'service {name} did not answer within {timeout} s')
        return res

    def reset(self) -> None:
        """Reset the controller, then the plant."""
        from std_srvs.srv import Trigger

        from ehss_msgs.msg import Result
        from ehss_msgs.srv import ResetPlant

        self.call(Trigger, f'{self.ns}/ehss_controller/reset', Trigger.Request())
        res = self.call(ResetPlant, f'{self.ns}/ehss_plant/reset', ResetPlant.Request())
        if res.result.result != Result.RESULT_OK:
            raise RuntimeError(f'plant reset failed: {res.result.error_message}')

    def set_plant(self, name: str, value, timeout: float = 10.0) -> None:
        """Set a boolean plant parameter; RuntimeError with the plant's reason when it refuses."""
        from rcl_interfaces.msg import Parameter, ParameterType, ParameterValue
        from rcl_interfaces.srv import SetParameters

        v = ParameterValue(type=ParameterType.PARAMETER_BOOL, bool_value=bool(value))
        res = self.call(SetParameters, f'{self.ns}/ehss_plant/set_parameters',
                        SetParameters.Request(parameters=[Parameter(name=name, value=v)]), timeout)
        if not res.results[0].successful:
            raise RuntimeError(f'plant refused {name} = {value}: {res.results[0].reason}')

    def pause_quietly(self, timeout: float = PAUSE_ON_STOP_S) -> bool:
        """Pause the plant (the first step of a stop: the valve holds, nothing moves); False when it does
        not answer within ``timeout`` s (it may be gone already). Never raises."""
        try:
            self.set_plant('paused', True, timeout)
            return True
        except Exception:  # noqa: BLE001 - best effort on the way out
            return False

    def close(self) -> None:
        import rclpy

        self.executor.shutdown()
        self.node.destroy_node()
        rclpy.try_shutdown(context=self.context)


def bag_holds_step(bag: Path, topics: Sequence[str], step: int) -> bool:
    """The (possibly unfinished) bag holds a message of ``step`` on every one of ``topics`` (names
    relative to the lab namespace). Reads the chunks written so far."""
    from ehss_record.bag import BagError, BagReader
    from ehss_record.recorder_node import step_of

    want = {f'{NS}/{t}' for t in topics}
    seen: set[str] = set()
    try:
        for m in BagReader(bag).messages(list(want)):
            if step_of(m.data) == step:
                seen.add(m.topic)
    except (BagError, OSError, ValueError):
        return False
    return seen == want


def has_plant_parameters(bag: Path) -> bool:
    """The recorder has stored the plant's parameters (needed by resim) in the bag's metadata."""
    from ehss_record.bag import BagError, read_metadata
    from ehss_record.recorder_node import PLANT_PARAMS_KEY
    try:
        return PLANT_PARAMS_KEY in (read_metadata(bag).get('custom_data') or {})
    except BagError:
        return False


def _node_args(args, controller: str, mode: str, n_steps: int) -> tuple[list[str], list[str]]:
    """ROS arguments of the plant and the controller for one episode."""
    plant_args = ['-p', f'mode:={mode}', '-p', 'disturbance:=constant',
                  '-p', f'dist_amplitude:={args.disturbance}']
    # the per-tick topics keep the nodes' qos_depth (ehss_common.qos.DEFAULT_DEPTH): a deeper writer history
    # costs the realtime loop on every send (docs/plant.md, "Writer history depth")
    if mode == 'lockstep':
        plant_args += ['-p', 'paused:=true', '-p', f'max_steps:={n_steps}']
    timing = getattr(args, 'command_timing', 'tick')
    if timing != 'tick':
        plant_args += ['-p', f'command_timing:={timing}']
    if mode == 'realtime':
        plant_args += RT_PLANT if getattr(args, 'rt', False) else REALTIME_ARGS
    for p in args.plant_param:
        plant_args += ['-p', p]
    ctrl_args = ['-p', f'controller:={controller}']
    if args.reference:
        ctrl_args += ['-p', f'reference:={args.reference}']
    if mode == 'realtime':
        ctrl_args += RT_CONTROLLER if getattr(args, 'rt', False) else REALTIME_ARGS
    for p in args.controller_param:
        ctrl_args += ['-p', p]
    return plant_args, ctrl_args


def pinned(cpus: str | None, argv: list[str]) -> list[str]:
    """``argv`` under ``taskset -c CPUS`` (every thread of the process inherits the affinity)."""
    return argv if cpus is None else ['taskset', '-c', cpus, *argv]


def scoped_params_file(path: Path, per_node: dict[str, list[str]]) -> Path:
    """A params file giving each node only its own ``-p name:=value`` arguments (the composed rig holds
    two nodes; a ``-p`` would reach both). Values are written as given: rcl reads them as YAML either way."""
    lines = []
    for node, args in per_node.items():
        lines += [f'/**/{node}:', '  ros__parameters:']
        for i, a in enumerate(args):
            if i > 0 and args[i - 1] == '-p':
                name, value = a.split(':=', 1)
                lines.append(f'    {name}: {value}')
    path.write_text('\n'.join(lines) + '\n')
    return path


def start_rig(args, controller: str, mode: str, bag: Path, logs: Path, env: dict[str, str],
              n_steps: int) -> list[ManagedProcess]:
    """Start recorder, plant and controller (in that order) as managed processes logging to ``logs``."""
    plant_args, ctrl_args = _node_args(args, controller, mode, n_steps)
    cpu_rec, cpu_plant, cpu_ctrl = placement_cpus(getattr(args, 'placement', 'none') or 'none')
    realtime = mode == 'realtime'
    rt = realtime and bool(getattr(args, 'rt', False))
    procs: list[ManagedProcess] = []
    try:
        # realtime: best-effort subscriptions (the writers keep no acknowledgement state for the recorder:
        # one wake-up per sample less in plant and controller); lockstep: the publishers' reliability
        rec_args = [a for p in getattr(args, 'recorder_param', []) for a in ('-p', p)]
        rec_args = ['-p', f'output:={bag}', '-p', 'chunk_interval:=0.5',
                    *(['-p', 'reliability:=best_effort'] if realtime else []), *rec_args]
        procs.append(ManagedProcess(pinned(cpu_rec, [executable('ehss_record', 'recorder'), '--ros-args',
                                                      *rec_args]),
                                    env, logs / 'recorder.log', name='recorder'))
        if realtime:   # the recorder yields to plant and controller (no privilege needed)
            lower_priority(procs[0])
        if getattr(args, 'composed', False):
            params = scoped_params_file(logs / 'rig_params.yaml', {'ehss_plant': plant_args,
                                                                   'ehss_controller': ctrl_args})
            argv = [executable('ehss_controller', 'rig'), '--ros-args', '--params-file', str(params)]
            procs.append(ManagedProcess(pinned(cpu_plant, argv), env, logs / 'rig.log', name='rig'))
            return procs
        procs.append(ManagedProcess(pinned(cpu_plant, [executable('ehss_plant', 'plant'), '--ros-args',
                                                        *plant_args]),
                                    env, logs / 'plant.log', name='plant'))
        # without --rt the plant yields to the controller on their shared CPU (nice, no privilege needed),
        # as SCHED_FIFO orders them with --rt; with --rt the FIFO priorities decide
        if realtime and not rt:
            lower_priority(procs[-1], PLANT_NICE)
        procs.append(ManagedProcess(pinned(cpu_ctrl, [executable('ehss_controller', 'controller'),
                                                       '--ros-args', *ctrl_args]),
                                    env, logs / 'controller.log', name='controller'))
    except BaseException:
        for p in reversed(procs):
            p.stop(10.0)
        raise
    return procs


def _drive(orch: Orchestrator, args, controller: str, mode: str, n_steps: int, timeout: float,
           procs: Sequence[ManagedProcess], logs: Path) -> float:
    """Match, reset and run one episode to its last step; returns the wall time of the run."""
    print(f'  [{controller}] waiting for plant, controller and recorder to match ...', flush=True)
    composed = bool(getattr(args, 'composed', False))
    if not orch.spin_until(lambda: orch.matched(mode == 'lockstep', composed), 60, procs):
        raise RuntimeError(f'topics did not match within 60 s (see logs in {logs})')
    # the recorder says ready once it has matched every run topic: before that the run would start
    # unrecorded (a recorder slow to start on a loaded machine)
    recorder = next((p for p in procs if p.name == 'recorder'), None)
    if recorder is not None and not orch.spin_until(lambda: '"recorder_ready"' in recorder.output(), 60,
                                                    procs):
        print('  warning: the recorder did not say ready within 60 s: the bag may miss the start',
              flush=True)
    orch.spin_until(lambda: False, 0.5, procs)  # the recorder's subscriptions and parameter snapshot
    # start the clock only once plant and controller say they are ready: every kernel compiled or loaded
    # from numba's cache (minutes on a cold cache) and the loops entered, so nothing compiles in the run
    print(f'  [{controller}] waiting for plant and controller to be ready ...', flush=True)
    if not orch.spin_until(orch.all_ready, 300, procs):
        raise RuntimeError(f'plant and controller were not ready within 300 s (ready: {sorted(orch.ready)})')
    if mode == 'realtime':
        # ... and the exchange runs (the first commands crossed)
        if not orch.spin_until(lambda: int(orch.diag.get('commands', '0') or 0) > 0, 60, procs):
            raise RuntimeError('the controller did not answer a plant state within 60 s')
    orch.reset()
    t0 = time.monotonic()
    cpu0 = cpu_times(procs)
    threads0 = procstat.snapshot_all({p.name: p.pid for p in procs})
    if mode == 'lockstep':
        orch.set_plant('paused', False)
        print(f'  [{controller}] running {n_steps} lockstep steps ...', flush=True)
        if not orch.spin_until(lambda: orch.step >= n_steps, timeout, procs):
            raise RuntimeError(f'lockstep run reached step {orch.step} of {n_steps} '
                               f'within {timeout:.0f} s')
    else:
        print(f'  [{controller}] running {args.duration:g} s in real time ...', flush=True)
        orch.step = -1
        # until the plant reports step N (a loaded machine may run slower than the wall clock)
        if not orch.spin_until(lambda: time.monotonic() - t0 >= args.duration and orch.step >= n_steps,
                               timeout, procs):
            raise RuntimeError(f'the realtime plant reached step {orch.step} of {n_steps} '
                               f'within {timeout:.0f} s')
    threads1 = procstat.snapshot_all({p.name: p.pid for p in procs})
    t_run = time.monotonic() - t0
    cpu1 = cpu_times(procs)
    orch.cpu_percent = {k: 100.0 * (cpu1[k] - cpu0[k]) / t_run for k in cpu0 if k in cpu1 and t_run > 0}
    # per thread (by name): CPU, wake-ups and preemptions per tick over the same interval
    orch.threads = procstat.breakdown_all(threads0, threads1, t_run, n_steps)
    return t_run


def cpu_times(procs: Iterable[ManagedProcess]) -> dict[str, float]:
    """CPU seconds (user + system, every thread) each live process has used so far, by name."""
    import psutil

    out = {}
    for p in procs:
        try:
            t = psutil.Process(p.pid).cpu_times()
            out[p.name] = t.user + t.system
        except (psutil.Error, OSError):
            continue
    return out


def lower_priority(proc: ManagedProcess, nice: int = RT_RECORDER_NICE) -> None:
    """Realtime runs: ``proc`` (the recorder; the plant without --rt) at ``nice``, its session group too
    (``realtime.set_niceness``; threads it starts later inherit the nice)."""
    from ehss_common.realtime import set_niceness
    _done, refused = set_niceness(nice, proc.pid)
    for why in refused:
        print(f'  warning: could not lower the priority of {proc.name}: {why}', flush=True)


def run_episode(args, controller: str, mode: str, bag: Path, logs: Path,
                env: dict[str, str]) -> tuple[dict, dict, float]:
    """``run_episode_full`` with the result as (plant summary, recorder summary, wall time)."""
    r = run_episode_full(args, controller, mode, bag, logs, env)
    return r['plant'], r['recorder'], r['wall_time']


def run_episode_full(args, controller: str, mode: str, bag: Path, logs: Path, env: dict[str, str],
                     on_stop: Callable[[], None] | None = None) -> dict:
    """One recorded episode: recorder, plant and controller processes; returns the plant's, controller's
    and recorder's summaries, the nodes' ready reports and the wall time of the run (keys ``plant``,
    ``controller``, ``recorder``, ``ready``, ``wall_time``). Raises RuntimeError with the reason.

    ``args`` carries duration, timeout, disturbance, reference, plant_param and controller_param
    (``EpisodeOptions`` or the demo's argparse Namespace); ``mode`` is 'realtime' or 'lockstep'.
    ``on_stop()`` is called when the run is stopped or fails, right after the plant is paused and as the
    processes are told to stop (the demo stops its live bridge there, so that all end together)."""
    n_steps = int(round(args.duration / 1e-3))
    timeout = args.timeout or (args.duration * 3 + 60 if mode == 'realtime' else n_steps / 200 + 60)
    logs.mkdir(parents=True, exist_ok=True)
    procs: list[ManagedProcess] = []
    orch = None
    try:
        procs = start_rig(args, controller, mode, bag, logs, env, n_steps)
        orch = Orchestrator()
        t_run = _drive(orch, args, controller, mode, n_steps, timeout, procs, logs)
        orch.spin_until(lambda: False, 0.3, procs)  # last messages reach the recorder
        if mode == 'lockstep':
            # a lockstep burst can overrun the recorder's receive buffers; a reliable writer re-sends the
            # lost samples after its next heartbeat (up to 3 s with Fast DDS's defaults): keep the plant up
            # until the bag holds the episode's last state and command
            if not orch.spin_until(lambda: bag_holds_step(bag, ('plant_state', 'valve_command'), n_steps),
                                   10, procs):
                print(f'  warning: the bag does not hold step {n_steps} of every topic after 10 s',
                      flush=True)
        # the recorder stores the plant's parameters (for resim) once the plant answers its query: a
        # short run can end before that, so keep the plant up until they are in the bag's metadata
        if not orch.spin_until(lambda: has_plant_parameters(bag), 15, procs):
            print('  warning: the recorder did not store the plant parameters (resim will use defaults)',
                  flush=True)
    except BaseException as exc:
        # a stop (SIGINT/SIGTERM/SIGHUP reach here as KeyboardInterrupt) or a failure: the plant paused
        # first where it answers, then every process at once (gone in one grace period, not three)
        if orch is not None and isinstance(exc, KeyboardInterrupt):
            orch.pause_quietly()
        if on_stop is not None:
            on_stop()
        stop_together(reversed(procs), grace=10.0)
        if orch is not None:
            orch.close()
        raise
    # stop in data-flow order: plant (prints its loop summary), controller, then the recorder
    for p in procs[1:]:
        p.stop(10.0)
    procs[0].stop(10.0)
    ready = dict(orch.ready)
    orch.close()
    plant = last_json(procs[1].output(), 'ehss_plant summary: ') or {}
    ctrl = last_json(procs[-1].output(), 'ehss_controller summary: ') or {}
    rec = (last_json(procs[0].output(), '{"recorder":') or {}).get('recorder') or {}
    return {'plant': plant, 'controller': ctrl, 'recorder': rec, 'ready': ready, 'wall_time': t_run,
            'cpu_percent': getattr(orch, 'cpu_percent', {}), 'threads': getattr(orch, 'threads', {}),
            'pids': {p.name: p.pid for p in procs}}


def resim_text(bag: Path, mode: str) -> str:
    """The summary's re-simulation line: deviation of the model fed the recorded commands (and, in
    realtime, the commands the plant held)."""
    from ehss_record.resim import resimulate

    try:
        rs = resimulate(bag)
        text = (f'max |dx3| {rs.max_abs["true_position"]:.3g} m, '
                f'|dx1| {rs.max_abs["true_load_pressure"]:.3g} Pa over {rs.steps} steps '
                f'({"exact" if rs.exact else "not exact"})')
        if rs.nonfinite_from_step is not None:
            text += f' (up to step {rs.nonfinite_from_step}, where the recorded plant diverged)'
        if mode == 'realtime':  # the plant held whatever command had arrived: feed that instead
            ra = resimulate(bag, command_source='applied')
            text += (f'; with the commands the plant held: max |dx3| {ra.max_abs["true_position"]:.3g} m'
                     f' ({"exact" if ra.exact else "not exact"})')
    except Exception as exc:  # noqa: BLE001 - the summary reports it, the run is still valid
        text = f'not possible: {exc}'
    return text


def fmt(v, spec: str = '.3g', unit: str = '') -> str:
    """A number for the summary ('n/a' when missing or not finite)."""
    if v is None or (isinstance(v, float) and not math.isfinite(v)):
        return 'n/a'
    return f'{v:{spec}}{unit}'


def _loop_lines(args, mode: str, steps: int, pl: dict, t_run: float) -> list[str]:
    f = fmt
    g = pl.get
    if mode == 'realtime':
        return [
            f"plant loop            {f(g('achieved_rate_hz'), '.1f')} Hz, period error "
            f"p50 {f(g('period_err_p50_us'), '.0f')} us, p99 {f(g('period_err_p99_us'), '.0f')} us, "
            f"max {f(g('period_err_max_us'), '.0f')} us",
            f"                      late commands {g('late_commands', 'n/a')}, missing "
            f"{g('missing_commands', 'n/a')}, refused (stale/future steps) {g('refused_commands', 'n/a')}, "
            f"watchdog trips {g('watchdog_trips', 'n/a')}, overruns "
            f"{g('overruns', 'n/a')}, plant CPU {f(g('cpu_percent'), '.0f')} %"]
    rate = steps / t_run if t_run else float('nan')
    return [
        f"lockstep loop         {rate:.0f} steps/s ({t_run:.1f} s wall for {args.duration:g} s "
        f"simulated, "
        f"x{args.duration / t_run if t_run else 0:.1f} real time)",
        f"                      timeouts {g('lockstep_timeouts', 'n/a')}, bad commands "
        f"{g('bad_commands', 'n/a')}, plant CPU {f(g('cpu_percent'), '.0f')} %"]


ON_TIME_WARN = 0.99   # the summary warns loudly below this fraction of commands on time


def timing_lines(mode: str, pl: dict, objective: float | None, lockstep: float | None) -> list[str]:
    """The summary's first lines: the on-time fraction of the commands and the realtime / lockstep
    objective ratio (realtime; in lockstep the ratio alone), with a loud warning below 99 % on time."""
    ratio = objective / lockstep if objective is not None and lockstep else None
    ref = (f"realtime / lockstep objective {fmt(ratio, '.4f')} (lockstep {fmt(lockstep, '.4g')})"
           if mode == 'realtime' else f"objective / model objective {fmt(ratio, '.6f')} "
           f"(model {fmt(lockstep, '.4g')})")
    if mode != 'realtime':
        return [f'lockstep              {ref}']
    ticks = pl.get('ticks') or 0
    on = pl.get('on_time_commands')
    frac = pl.get('on_time_fraction')
    pct = fmt(None if frac is None else 100 * frac, '.2f')
    lines = [f"on time               {pct} % of {ticks} commands "
             f"(late {pl.get('late_commands', 'n/a')}, missing {pl.get('missing_commands', 'n/a')}); {ref}"]
    if frac is None or on is None:
        lines.append('WARNING               the plant reported no on-time count: realtime figures unknown')
    elif frac < ON_TIME_WARN:
        lines += ['!' * 100,
                  f'WARNING               only {100 * frac:.2f} % of the commands were on time (< '
                  f'{100 * ON_TIME_WARN:.0f} %): this run measures the transport as much as the law; '
                  'see docs/plant.md "Real time that holds" (--rt, --composed, --placement)',
                  '!' * 100]
    return lines


def format_summary(args, mode: str, sc: dict, pl: dict, rc: dict, t_run: float,
                   rs_text: str, bag: Path, png: Path, logs: Path, n_messages: int, info: dict,
                   lockstep: float | None = None) -> list[str]:
    """The one-screen summary of a demo run (``lockstep``: the lockstep objective of the same run)."""
    f = fmt
    steps = sc['steps'] - 1
    lines = [
        '',
        f"== ehss demo: {args.controller}, 0.2 m step, d = {args.disturbance} m/s, {mode}, "
        f"{sc['duration']:.2f} s ({steps} steps) ==",
        *timing_lines(mode, pl, sc.get('objective'), lockstep),
        f"objective (eq. 5.1)   {f(sc['objective'], '.4g')}   (e1 part {f(sc['objective_error'], '.4g')}, "
        f"u part {f(sc['objective_effort'], '.3g')})",
        f"tracking error e1     rms {f(sc['rms_error'], '.3e')} m, max {f(sc['max_error'], '.3e')} m, "
        f"steady state {f(sc['steady_state_error'], '.3e')} m, "
        f"settling {f(sc['settling_time'], '.2f')} s",
        f"control u             max |u| {f(sc['max_abs_u'], '.3e')} A, saturated "
        f"{f(100 * sc['saturation_fraction'], '.1f')} % of ticks, TV(u) {f(sc['tv_u_per_s'], '.3g')} A/s",
        *_loop_lines(args, mode, steps, pl, t_run),
    ]
    lines += [
        f"recorder              {rc.get('messages', n_messages)} messages, "
        f"{rc.get('step_gaps', 'n/a')} lost (step gaps)",
        f"                      for the score: {info.get('interpolated_states', 0)} states interpolated, "
        f"{info.get('filled_references', 0)} references and {info.get('filled_commands', 0)} commands held",
        *([f"WARNING               the plant state is not finite from step {info['nonfinite_from_step']} "
           "(the plant diverged; see logs/plant.log)"] if info.get('nonfinite_from_step') is not None
          else []),
        f"re-simulation         {rs_text}",
        f"bag                   {bag}",
        f"figure                {png}",
        f"table                 {png.with_suffix('.md')} (.json beside it)",
        f"logs                  {logs}",
        'next: tools/ehss plot BAG [BAG ...] | tools/ehss replay BAG | tools/ehss resim BAG',
    ]
    return lines


def summary_record(args, mode: str, sc: dict, pl: dict, rc: dict, rs_text: str, t_run: float, bag: Path,
                   png: Path, compared: Sequence[Path]) -> dict:
    """summary.json of a demo run (non-finite scores as null)."""
    score = {k: (None if isinstance(v, float) and not math.isfinite(v) else v) for k, v in sc.items()}
    return {'mode': mode, 'controller': args.controller, 'duration': args.duration, 'score': score,
            'plant': pl, 'recorder': rc, 'resim': rs_text, 'wall_time': t_run, 'bag': str(bag),
            'png': str(png), 'compared': [str(b) for b in compared]}

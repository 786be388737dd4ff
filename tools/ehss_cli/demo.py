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
import math
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

HELP = "run the paper's 0.2 m step over ROS 2 (plant + controller processes), record, plot, summarise"
ROOT = Path(__file__).resolve().parents[2]
INSTALL = ROOT / 'ros2_ws' / 'install'
CONTAINMENT = {'ROS_AUTOMATIC_DISCOVERY_RANGE': 'LOCALHOST', 'ROS_LOCALHOST_ONLY': '1'}
NS = '/ehss'
QOS_DEPTH = 10000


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
    parser.add_argument('--out', type=Path, default=None,
                        help='output folder (default runs/demo_<mode>_<UTC time>)')
    parser.add_argument('--compare', nargs='+', default=[], metavar='LAW',
                        help='also run these controllers (e.g. smc pid) and overlay them in the plot/table')
    parser.add_argument('--timeout', type=float, default=None,
                        help='give up after this many seconds of run (default: generous, from the duration)')


def _default_sigint() -> None:
    signal.signal(signal.SIGINT, signal.SIG_DFL)


class Proc:
    """A child process with its log file; stopped with SIGINT, then SIGTERM, then SIGKILL."""

    def __init__(self, name: str, argv: list[str], env: dict[str, str], log: Path) -> None:
        self.name, self.log = name, log
        self._fh = open(log, 'wb')  # noqa: SIM115 - closed in stop()
        # SIGINT back to default in the child: a shell's background job inherits it ignored, and
        # then rclpy never sees the SIGINT that stop() sends
        self.p = subprocess.Popen(argv, env=env, stdout=self._fh, stderr=subprocess.STDOUT,
                                  stdin=subprocess.DEVNULL, start_new_session=True,
                                  preexec_fn=_default_sigint)

    def alive(self) -> bool:
        return self.p.poll() is None

    def text(self) -> str:
        if not self._fh.closed:
            self._fh.flush()
        return self.log.read_text(errors='replace')

    def stop(self, grace: float = 10.0) -> int:
        for sig in (signal.SIGINT, signal.SIGTERM, signal.SIGKILL):
            if self.p.poll() is not None:
                break
            self.p.send_signal(sig)
            try:
                self.p.wait(timeout=grace)
            except subprocess.TimeoutExpired:
                continue
        rc = self.p.wait()
        self._fh.close()
        return rc


def _exe(pkg: str, name: str) -> str:
    path = INSTALL / pkg / 'lib' / pkg / name
    if not os.access(path, os.X_OK):
        raise RuntimeError(f'{path} is missing: run tools/setup.sh (the {pkg} package provides it)')
    return str(path)


def _last_json(text: str, prefix: str) -> dict | None:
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
    """The demo's own rclpy node: waits for matching, resets, unpauses, follows progress."""

    def __init__(self) -> None:
        import rclpy
        from diagnostic_msgs.msg import DiagnosticArray
        from rclpy.node import Node

        self.context = rclpy.Context()
        rclpy.init(context=self.context)
        self.node = Node('ehss_demo', namespace=NS, context=self.context)
        from rclpy.executors import SingleThreadedExecutor

        self.executor = SingleThreadedExecutor(context=self.context)
        self.executor.add_node(self.node)
        self.step = -1
        self.diag: dict[str, str] = {}
        self.node.create_subscription(DiagnosticArray, '/diagnostics', self._on_diag, 10)

    def _on_diag(self, msg) -> None:
        for st in msg.status:
            if 'plant' in st.name:
                self.diag = {kv.key: kv.value for kv in st.values}
                try:
                    self.step = int(self.diag.get('step', self.step))
                except ValueError:
                    pass

    def spin_until(self, pred, timeout: float, procs: list[Proc]) -> bool:
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            if pred():
                return True
            for p in procs:
                if not p.alive():
                    raise RuntimeError(f'{p.name} exited early (code {p.p.returncode}):\n'
                                       + '\n'.join(p.text().splitlines()[-15:]))
            self.executor.spin_once(timeout_sec=0.05)
        return bool(pred())

    def matched(self, lockstep: bool) -> bool:
        c = self.node.count_subscribers
        ok = (c(f'{NS}/plant_state') >= 2 and c(f'{NS}/valve_command') >= 2 and c(f'{NS}/reference') >= 1
              and c(f'{NS}/controller_state') >= 1 and c(f'{NS}/joint_states') >= 1)
        return ok and (not lockstep or c('/clock') >= 1)

    def call(self, srv_type, name: str, request, timeout: float = 10.0):
        client = self.node.create_client(srv_type, name)
        try:
            if not client.wait_for_service(timeout_sec=timeout):
                raise RuntimeError(f'service {name} is not available')
            fut = client.call_async(request)
            deadline = time.monotonic() + timeout
            while not fut.done() and time.monotonic() < deadline:
                self.executor.spin_once(timeout_sec=0.05)
            if not fut.done():
                raise RuntimeError(f'service {name} did not answer within {timeout} s')
            return fut.result()
        finally:
            self.node.destroy_client(client)

    def reset(self) -> None:
        from std_srvs.srv import Trigger

        from ehss_msgs.srv import ResetPlant

        self.call(Trigger, f'{NS}/ehss_controller/reset', Trigger.Request())
        res = self.call(ResetPlant, f'{NS}/ehss_plant/reset', ResetPlant.Request())
        if res.result.result != 1:
            raise RuntimeError(f'plant reset failed: {res.result.error_message}')

    def set_plant(self, name: str, value) -> None:
        from rcl_interfaces.msg import Parameter, ParameterType, ParameterValue
        from rcl_interfaces.srv import SetParameters

        v = ParameterValue(type=ParameterType.PARAMETER_BOOL, bool_value=bool(value))
        res = self.call(SetParameters, f'{NS}/ehss_plant/set_parameters',
                        SetParameters.Request(parameters=[Parameter(name=name, value=v)]))
        if not res.results[0].successful:
            raise RuntimeError(f'plant refused {name} = {value}: {res.results[0].reason}')

    def close(self) -> None:
        import rclpy

        self.executor.shutdown()
        self.node.destroy_node()
        rclpy.try_shutdown(context=self.context)


def _fmt(v, spec: str = '.3g', unit: str = '') -> str:
    if v is None or (isinstance(v, float) and not math.isfinite(v)):
        return 'n/a'
    return f'{v:{spec}}{unit}'


def format_summary(args: argparse.Namespace, mode: str, sc: dict, pl: dict, rc: dict, t_run: float,
                   rs_text: str, bag: Path, png: Path, logs: Path, n_messages: int, info: dict) -> list[str]:
    """The one-screen summary of a demo run."""
    f = _fmt
    g = pl.get
    steps = sc['steps'] - 1
    lines = [
        '',
        f"== ehss demo: {args.controller}, 0.2 m step, d = {args.disturbance} m/s, {mode}, "
        f"{sc['duration']:.2f} s ({steps} steps) ==",
        f"objective (eq. 5.1)   {f(sc['objective'], '.4g')}   (e1 part {f(sc['objective_error'], '.4g')}, "
        f"u part {f(sc['objective_effort'], '.3g')})",
        f"tracking error e1     rms {f(sc['rms_error'], '.3e')} m, max {f(sc['max_error'], '.3e')} m, "
        f"steady state {f(sc['steady_state_error'], '.3e')} m, "
        f"settling {f(sc['settling_time'], '.2f')} s",
        f"control u             max |u| {f(sc['max_abs_u'], '.3e')} A, saturated "
        f"{f(100 * sc['saturation_fraction'], '.1f')} % of ticks, TV(u) {f(sc['tv_u_per_s'], '.3g')} A/s",
    ]
    if mode == 'realtime':
        lines.append(
            f"plant loop            {f(g('achieved_rate_hz'), '.1f')} Hz, period error "
            f"p50 {f(g('period_err_p50_us'), '.0f')} us, p99 {f(g('period_err_p99_us'), '.0f')} us, "
            f"max {f(g('period_err_max_us'), '.0f')} us")
        lines.append(
            f"                      late commands {g('late_commands', 'n/a')}, missing "
            f"{g('missing_commands', 'n/a')}, watchdog trips {g('watchdog_trips', 'n/a')}, overruns "
            f"{g('overruns', 'n/a')}, plant CPU {f(g('cpu_percent'), '.0f')} %")
    else:
        rate = steps / t_run if t_run else float('nan')
        lines.append(
            f"lockstep loop         {rate:.0f} steps/s ({t_run:.1f} s wall for {args.duration:g} s "
            f"simulated, "
            f"x{args.duration / t_run if t_run else 0:.1f} real time)")
        lines.append(
            f"                      timeouts {g('lockstep_timeouts', 'n/a')}, bad commands "
            f"{g('bad_commands', 'n/a')}, plant CPU {f(g('cpu_percent'), '.0f')} %")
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


def run_episode(args: argparse.Namespace, controller: str, mode: str, bag: Path, logs: Path,
                env: dict[str, str]) -> tuple[dict, dict, float]:
    """One recorded episode: recorder, plant and controller processes; returns the plant's and the
    recorder's summaries and the wall time of the run. Raises RuntimeError with the reason."""
    n_steps = int(round(args.duration / 1e-3))
    timeout = args.timeout or (args.duration * 3 + 60 if mode == 'realtime' else n_steps / 200 + 60)
    logs.mkdir(parents=True, exist_ok=True)
    # deep publisher queues: a reliable keep-last writer drops what the recorder has not taken yet
    # once `depth` samples are queued, so depth 10 loses data whenever the recorder stalls > 10 ms
    plant_args = ['-p', f'mode:={mode}', '-p', 'disturbance:=constant',
                  '-p', f'dist_amplitude:={args.disturbance}', '-p', f'qos_depth:={QOS_DEPTH}']
    if mode == 'lockstep':
        plant_args += ['-p', 'paused:=true', '-p', f'max_steps:={n_steps}']
    for p in args.plant_param:
        plant_args += ['-p', p]
    ctrl_args = ['-p', f'controller:={controller}', '-p', f'qos_depth:={QOS_DEPTH}']
    if args.reference:
        ctrl_args += ['-p', f'reference:={args.reference}']
    for p in args.controller_param:
        ctrl_args += ['-p', p]
    procs: list[Proc] = []
    orch = None
    try:
        procs.append(Proc('recorder', [_exe('ehss_record', 'recorder'), '--ros-args', '-p', f'output:={bag}',
                                       '-p', 'chunk_interval:=0.5'], env, logs / 'recorder.log'))
        procs.append(Proc('plant', [_exe('ehss_plant', 'plant'), '--ros-args', *plant_args], env,
                          logs / 'plant.log'))
        procs.append(Proc('controller', [_exe('ehss_controller', 'controller'), '--ros-args', *ctrl_args],
                          env, logs / 'controller.log'))
        orch = Orchestrator()
        print(f'  [{controller}] waiting for plant, controller and recorder to match ...', flush=True)
        if not orch.spin_until(lambda: orch.matched(mode == 'lockstep'), 60, procs):
            raise RuntimeError(f'topics did not match within 60 s (see logs in {logs})')
        orch.spin_until(lambda: False, 0.5, procs)  # the recorder's subscriptions and parameter snapshot
        if mode == 'realtime':
            # the controller's first answer compiles its numba kernels (seconds when the cache is cold):
            # start the episode only once it answers, or the run would be spent without control
            print(f'  [{controller}] waiting for the controller to answer ...', flush=True)
            if not orch.spin_until(lambda: int(orch.diag.get('commands', '0') or 0) > 0, 180, procs):
                raise RuntimeError('the controller did not answer a plant state within 180 s')
        orch.reset()
        t0 = time.monotonic()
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
        t_run = time.monotonic() - t0
        orch.spin_until(lambda: False, 0.3, procs)  # last messages reach the recorder
        # the recorder stores the plant's parameters (for resim) once the plant answers its query: a
        # short run can end before that, so keep the plant up until they are in the bag's metadata
        if not orch.spin_until(lambda: _has_plant_parameters(bag), 15, procs):
            print('  warning: the recorder did not store the plant parameters (resim will use defaults)',
                  flush=True)
    except BaseException:
        for p in reversed(procs):
            p.stop()
        if orch is not None:
            orch.close()
        raise
    # stop in data-flow order: plant (prints its loop summary), controller, then the recorder
    for p in procs[1:]:
        p.stop()
    procs[0].stop()
    orch.close()
    plant = _last_json(procs[1].text(), 'ehss_plant summary: ') or {}
    rec = (_last_json(procs[0].text(), '{"recorder":') or {}).get('recorder') or {}
    return plant, rec, t_run


def _has_plant_parameters(bag: Path) -> bool:
    from ehss_record.bag import BagError, read_metadata
    from ehss_record.recorder_node import PLANT_PARAMS_KEY
    try:
        return PLANT_PARAMS_KEY in (read_metadata(bag).get('custom_data') or {})
    except BagError:
        return False


def run(args: argparse.Namespace) -> int:
    sys.path.insert(0, str(Path(__file__).resolve().parent.parent))
    from ehss_cli.plot import make_report
    from ehss_record.bag import BagError, read_metadata
    from ehss_record.resim import resimulate

    if not args.duration > 0:
        print('tools/ehss demo: --duration must be > 0', file=sys.stderr)
        return 2
    mode = 'lockstep' if args.lockstep else 'realtime'
    out = args.out or ROOT / 'runs' / time.strftime(f'demo_{mode}_%Y%m%d_%H%M%S', time.gmtime())
    out = out.resolve()
    bag = out / 'bag'
    logs = out / 'logs'
    logs.mkdir(parents=True, exist_ok=True)
    env = dict(os.environ)
    env.update(CONTAINMENT)
    env.setdefault('ROS_DOMAIN_ID', '185')
    env['ROS_LOG_DIR'] = str(logs / 'ros')
    env['PYTHONUNBUFFERED'] = '1'
    os.environ.update(CONTAINMENT)
    os.environ['ROS_DOMAIN_ID'] = env['ROS_DOMAIN_ID']
    os.environ.setdefault('ROS_LOG_DIR', env['ROS_LOG_DIR'])
    print(f'ehss demo: {mode}, controller {args.controller}, d = {args.disturbance} m/s, '
          f'{args.duration:g} s at 1 kHz (ROS_DOMAIN_ID {env["ROS_DOMAIN_ID"]}); output {out}', flush=True)
    bags, labels = [bag], [args.controller]
    try:
        pl, rc, t_run = run_episode(args, args.controller, mode, bag, logs, env)
        for law in args.compare:
            run_episode(args, law, mode, out / f'bag_{law}', out / f'logs_{law}', env)
            bags.append(out / f'bag_{law}')
            labels.append(law)
    except (RuntimeError, KeyboardInterrupt) as exc:
        print(f'tools/ehss demo: {exc or "interrupted"}', file=sys.stderr)
        print(f'logs: {logs}', file=sys.stderr)
        return 1

    # figure, score, re-simulation
    ref = args.reference or 'step:0.2'
    try:
        png, rows = make_report(bags, labels, out / 'demo.png',
                                f'reference {ref}, d = {args.disturbance} m/s, {mode}', args.duration)
    except BagError as exc:
        print(f'tools/ehss demo: the run cannot be scored: {exc}\n'
              f'plant: {pl}\nrecorder: {rc}\nlogs: {logs}', file=sys.stderr)
        return 1
    sc = rows[0]['score']
    try:
        rs = resimulate(bag)
        rs_text = (f'max |dx3| {rs.max_abs["true_position"]:.3g} m, '
                   f'|dx1| {rs.max_abs["true_load_pressure"]:.3g} Pa over {rs.steps} steps '
                   f'({"exact" if rs.exact else "not exact"})')
        if rs.nonfinite_from_step is not None:
            rs_text += f' (up to step {rs.nonfinite_from_step}, where the recorded plant diverged)'
        if mode == 'realtime':  # the plant held whatever command had arrived: feed that instead
            ra = resimulate(bag, command_source='applied')
            rs_text += (f'; with the commands the plant held: max |dx3| {ra.max_abs["true_position"]:.3g} m'
                        f' ({"exact" if ra.exact else "not exact"})')
    except Exception as exc:  # noqa: BLE001 - the summary reports it, the run is still valid
        rs_text = f'not possible: {exc}'
    meta = read_metadata(bag)
    lines = format_summary(args, mode, sc, pl, rc, t_run, rs_text, bag, png, logs, meta['message_count'],
                           rows[0]['info'])
    if len(rows) > 1:
        from ehss_cli.plot import summary_table

        lines[-1:-1] = ['compared (same plot and table):', summary_table(rows)]
    text = '\n'.join(lines)
    print(text)
    (out / 'summary.txt').write_text(text.strip() + '\n')
    (out / 'summary.json').write_text(json.dumps(
        {'mode': mode, 'controller': args.controller, 'duration': args.duration,
         'score': {k: (None if isinstance(v, float) and not math.isfinite(v) else v) for k, v in sc.items()},
         'plant': pl, 'recorder': rc, 'resim': rs_text, 'wall_time': t_run, 'bag': str(bag), 'png': str(png),
         'compared': [str(b) for b in bags[1:]]},
        indent=1) + '\n')
    return 0

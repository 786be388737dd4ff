"""HIL tuning on several rigs at once (real nodes over DDS).

Two rigs, ``/rigA`` and ``/rigB`` (each a lockstep plant + a controller, started the same way), and a
tuner.  Checked: a tune spread over both rigs equals the same tune on one rig bit for bit (lockstep is
deterministic, so it does not matter which rig ran which episode), both rigs worked, the feedback shows
per-rig progress; rigs whose plants differ are refused; a rig whose plant is SIGKILLed mid-episode has
its episode handed to the other rig, the run completes with the same result, and the dead rig is
reported (result and feedback); the same tune on a composed rig (``ehss_controller rig``), alone and next to
a plant + controller rig, equals the plant + controller result bit for bit; ``tools/ehss tune --rigs 2``
starts composed rigs.
"""

from __future__ import annotations

import math
import signal
import time

import pytest

from rosutil import MODULE_LIFETIME, call_service, spin_until, start_executable

pytestmark = pytest.mark.ros

RIGS = ['/rigA', '/rigB']
#: plant states of one episode of _goal (0.5 s at 1 kHz: steps 0 .. 500)
EPISODE_STEPS = 500
PLANT = ['-p', 'mode:=lockstep', '-p', 'paused:=true', '-p', 'disturbance:=constant', '-p',
         'dist_amplitude:=0.1', '-p', 'noise_position:=1e-5', '-p', 'seed:=3']


def _plant(ns: str):
    return start_executable('ehss_plant', 'plant', ['--ros-args', '-r', f'__ns:={ns}', *PLANT],
                            lifetime=MODULE_LIFETIME)


@pytest.fixture(scope='module')
def rigs():
    procs = {}
    for ns in RIGS:
        procs[f'{ns}/plant'] = _plant(ns)
        procs[f'{ns}/controller'] = start_executable('ehss_controller', 'controller',
                                                     ['--ros-args', '-r', f'__ns:={ns}'],
                                                     lifetime=MODULE_LIFETIME)
    # episode_timeout 10 s: a controller's first answer loads its JIT cache (seconds on a loaded machine)
    args = ['--ros-args', '-r', '__ns:=/rigtuner', '-p', 'progress:=false', '-p', 'episode_timeout:=10.0']
    procs['tuner'] = start_executable('ehss_tuner', 'tuner', args, lifetime=MODULE_LIFETIME)
    yield procs
    for p in procs.values():
        p.stop()


def _goal(tmp_path, name: str, rigs: list[str], **kw):
    from ehss_msgs.action import Tune
    base = dict(controller='backstepping_paper', gain_names=['lambda', 'gamma1'], lower=[9.0, 1e-10],
                upper=[16.0, 1e-7], log_scale=[False, True], duration=0.5, colony_size=4, max_cycles=2,
                seed=7, evaluator='hil', output_dir=str(tmp_path / name), rigs=rigs)
    base.update(kw)
    return Tune.Goal(**base)


class Client:
    def __init__(self, context, executor) -> None:
        from rcl_interfaces.srv import SetParameters
        from rclpy.action import ActionClient
        from rclpy.node import Node

        from ehss_msgs.action import Tune
        from ehss_msgs.msg import PlantState
        self.executor = executor
        self.node = Node(f'test_rigs_{time.monotonic_ns()}', context=context)
        executor.add_node(self.node)
        self.action = ActionClient(self.node, Tune, '/rigtuner/ehss_tuner/tune')
        self.setp = {ns: self.node.create_client(SetParameters, f'{ns}/ehss_plant/set_parameters')
                     for ns in RIGS}
        self.setp['tuner'] = self.node.create_client(SetParameters, '/rigtuner/ehss_tuner/set_parameters')
        self.steps = {ns: [] for ns in RIGS}
        for ns in RIGS:
            self.node.create_subscription(PlantState, f'{ns}/plant_state',
                                          lambda m, ns=ns: self.steps[ns].append(int(m.step)), 1000)

    def tune(self, goal, timeout: float = 240.0, during=None):
        feedback = []
        assert self.action.wait_for_server(timeout_sec=30)
        fut = self.action.send_goal_async(goal, feedback_callback=lambda m: feedback.append(m.feedback))
        assert spin_until(self.executor, fut.done, 30) and fut.result().accepted
        if during is not None:
            during(feedback)
        rf = fut.result().get_result_async()
        assert spin_until(self.executor, rf.done, timeout)
        res = rf.result().result
        spin_until(self.executor, lambda: sum(f.cycle_end for f in feedback) >= res.cycles, 10.0)
        return rf.result().status, res, feedback

    def set_tuner(self, **values) -> None:
        self.set_plant('tuner', **values)

    def set_plant(self, ns: str, **values) -> None:
        from rcl_interfaces.srv import SetParameters
        from rclpy.parameter import Parameter
        req = SetParameters.Request(parameters=[Parameter(k, value=v).to_parameter_msg()
                                                for k, v in values.items()])
        res = call_service(self.executor, self.setp[ns], req, timeout=30)
        assert all(r.successful for r in res.results), [r.reason for r in res.results]


def _history(res) -> tuple:
    import json
    from pathlib import Path
    h = json.loads(Path(res.history_file).read_text())
    return h['f'], h['x'], [(c['best_f'], c['best_x'], c['mean_f']) for c in h['history']]


@pytest.fixture(scope='module')
def one_rig(rigs, tmp_path_factory):
    """The reference: the tune on rig A alone (computed once for the module)."""
    import rclpy
    from rclpy.executors import SingleThreadedExecutor
    context = rclpy.Context()
    rclpy.init(context=context)
    executor = SingleThreadedExecutor(context=context)
    try:
        c = Client(context, executor)
        t0 = time.monotonic()
        status, res, fb = c.tune(_goal(tmp_path_factory.mktemp('one'), 'one', ['/rigA']))
        wall = time.monotonic() - t0
        c.node.destroy_node()
    finally:
        executor.shutdown()
        rclpy.try_shutdown(context=context)
    assert status == 4 and res.result.result == 1, res.result.error_message
    print(f'\none rig: {res.evaluations} episodes in {wall:.1f} s')
    return res


def test_two_rigs_give_the_one_rig_result_and_report_per_rig_progress(rigs, one_rig, ros_context, tmp_path):
    context, executor = ros_context
    c = Client(context, executor)
    t0 = time.monotonic()
    status, res, fb = c.tune(_goal(tmp_path, 'two', RIGS))
    wall = time.monotonic() - t0
    assert status == 4 and res.result.result == 1, res.result.error_message
    assert _history(res) == _history(one_rig) and res.evaluations == one_rig.evaluations  # bit for bit
    assert list(res.best_gains) == list(one_rig.best_gains) and res.best_objective == one_rig.best_objective
    assert list(res.lost) == []
    last = fb[-1]
    assert list(last.rig_names) == RIGS and len(last.rig_states) == 2
    per_rig = list(last.rig_episodes)
    assert sum(per_rig) == res.evaluations and min(per_rig) >= 1, per_rig  # both rigs worked
    progress = [f for f in fb if not f.cycle_end]
    assert progress and all(f.phase_size >= f.phase_done for f in progress)
    assert any(s == 'running' for f in progress for s in f.rig_states)
    assert all(0 <= st <= n for f in fb for st, n in zip(f.rig_steps, f.rig_episode_steps, strict=True))
    assert [f.cycle for f in fb if f.cycle_end] == [1, 2]
    print(f'\ntwo rigs: {res.evaluations} episodes in {wall:.1f} s, per rig {per_rig}, '
          f'{len(fb)} feedback messages')


@pytest.fixture(scope='module')
def composed_rig(rigs):
    """A composed rig (``ehss_controller rig``: plant + controller in one process) in /rigC, same plant."""
    p = start_executable('ehss_controller', 'rig', ['--ros-args', '-r', '__ns:=/rigC', *PLANT],
                         lifetime=MODULE_LIFETIME)
    yield '/rigC'
    p.stop()


def test_a_composed_rig_gives_the_plant_plus_controller_result(rigs, one_rig, composed_rig, ros_context,
                                                               tmp_path):
    """The same tune on a composed rig, alone and next to a plant + controller rig, equals the
    plant + controller result bit for bit (lockstep: the transport must not change a number)."""
    context, executor = ros_context
    c = Client(context, executor)
    for name, spaces in (('composed', [composed_rig]), ('mixed', ['/rigA', composed_rig])):
        status, res, fb = c.tune(_goal(tmp_path, name, spaces))
        assert status == 4 and res.result.result == 1, res.result.error_message
        assert _history(res) == _history(one_rig) and res.evaluations == one_rig.evaluations, name
        assert list(res.best_gains) == list(one_rig.best_gains)
        assert res.best_objective == one_rig.best_objective and list(res.lost) == []
        per_rig = list(fb[-1].rig_episodes)
        assert sum(per_rig) == res.evaluations and per_rig[-1] >= 1, per_rig  # the composed rig worked
        print(f'\n{name}: {res.evaluations} episodes, per rig {per_rig}')


def test_rigs_with_different_plants_are_refused(rigs, ros_context, tmp_path):
    context, executor = ros_context
    c = Client(context, executor)
    from ehss_plant.model import PlantParams
    c.set_plant('/rigB', B=2.0e9)
    try:
        status, res, fb = c.tune(_goal(tmp_path, 'differ', RIGS))
    finally:
        c.set_plant('/rigB', B=PlantParams().B)
    assert status == 6 and 'differ' in res.result.error_message and 'B' in res.result.error_message, \
        res.result.error_message
    assert fb == [] and not (tmp_path / 'differ' / 'history.json').exists()


def test_tools_ehss_tune_attaches_to_rigs_by_namespace(rigs, one_rig, tmp_path, capsys):
    """`tools/ehss tune --evaluator hil --rigs /rigA,/rigB` (the CLI's code, in-process) through the tuner
    of this module: the result file equals the one-rig run."""
    import json
    import sys
    from pathlib import Path
    sys.path.insert(0, str(Path(__file__).resolve().parents[1] / 'tools'))
    from ehss_cli.main import main
    rc = main(['tune', '--evaluator', 'hil', '--rigs', ','.join(RIGS), '--namespace', '/rigtuner',
               '--colony', '4', '--cycles', '2', '--duration', '0.5', '--seed', '7', '--timeout', '180',
               '--out', str(tmp_path / 'cli')])
    cap = capsys.readouterr()
    out = cap.out
    assert rc == 0, out + cap.err
    assert 'best objective' in out and 'cycle 2' in out
    h = json.loads((tmp_path / 'cli' / 'history.json').read_text())
    assert (h['f'], h['x']) == _history(one_rig)[:2]


def test_a_rig_killed_mid_run_hands_its_episode_over_and_is_reported(rigs, one_rig, ros_context, tmp_path):
    context, executor = ros_context
    c = Client(context, executor)
    killed = {}

    def kill_rig_b(feedback) -> None:
        # once the first phase is done, SIGKILL rig B's plant in the middle of one of its episodes, at a
        # known step and while it is idle: rig B's controller is stopped (SIGSTOP), so the lockstep exchange
        # freezes at the step the plant waits for, and the plant itself says where it is (get_state:
        # step, waiting_for_command); it is killed when it froze inside an episode, else (between
        # episodes, or in the priming exchange) the controller goes on and the next look is taken.
        # The kill once relied on this test's own plant_state subscription to see rig B in an episode: that
        # observer lags behind a rig at ~2,000 steps/s by hundreds of steps on a loaded machine (it was
        # seen reporting step 397 of the previous episode while the plant waited at step 45 of the next),
        # so the kill could land after the episode's end, outside anything the test controls.
        from ehss_msgs.srv import GetPlantState
        ctrl, plant = rigs['/rigB/controller'], rigs['/rigB/plant']
        get_state = c.node.create_client(GetPlantState, '/rigB/ehss_plant/get_state')
        assert spin_until(executor, lambda: any(f.evaluations >= 2 for f in feedback), 120)
        for _ in range(200):
            c.steps['/rigB'].clear()
            assert spin_until(executor, lambda: bool(c.steps['/rigB']), 120, step=0.002)  # B publishes
            ctrl.send_signal(signal.SIGSTOP)
            try:
                spin_until(executor, lambda: False, 0.1)   # the command in flight, if any, lands
                st = call_service(executor, get_state, GetPlantState.Request(), timeout=30)
                if st.waiting_for_command and 20 <= st.state.step < EPISODE_STEPS:   # inside an episode
                    killed['step'] = int(st.state.step)
                    plant.kill()
                    plant.wait(10)
                    killed['at'] = time.monotonic()
                    return
            finally:
                ctrl.send_signal(signal.SIGCONT)
            spin_until(executor, lambda: False, 0.05)
        raise AssertionError('rig B was never caught inside an episode')

    c.set_tuner(episode_timeout=3.0)  # a dead rig is noticed after 3 s without a lockstep step
    try:
        status, res, fb = c.tune(_goal(tmp_path, 'kill', RIGS), during=kill_rig_b)
    finally:
        c.set_tuner(episode_timeout=10.0)
    assert killed and status == 4 and res.result.result == 1, res.result.error_message
    assert _history(res) == _history(one_rig)  # the handed-over episode ran on rig A: same result
    assert res.lost and all('/rigB' in text for text in res.lost), list(res.lost)
    assert any('handed back' in text for text in res.lost)
    # the tuner saw the episode stop exactly where the plant was killed
    assert any(f"at step {killed['step']} of {EPISODE_STEPS}" in text for text in res.lost), list(res.lost)
    assert fb[-1].rig_states[1] == 'dead' and fb[-1].rig_states[0] != 'dead'
    assert any('/rigB' in t for t in fb[-1].lost)
    assert math.isfinite(res.best_objective)
    print(f'\nrig B killed at its step {killed["step"]}: reported {list(res.lost)}; per rig '
          f'{list(fb[-1].rig_episodes)}')


def test_tools_ehss_tune_starts_rigs_and_a_tuner_and_stops_them(tmp_path, capsys):
    """`tools/ehss tune --evaluator hil --rigs 2`: two rigs and a tuner started, the tune run, all stopped."""
    import sys
    from pathlib import Path
    sys.path.insert(0, str(Path(__file__).resolve().parents[1] / 'tools'))
    from ehss_cli import tune
    from ehss_cli.main import main
    started = []
    real = tune.start_rigs

    def spy(*a, **kw):
        spaces, procs = real(*a, **kw)
        started.extend(procs)
        return spaces, procs
    tune.start_rigs = spy
    try:
        rc = main(['tune', '--evaluator', 'hil', '--rigs', '2', '--namespace', '/clituner', '--colony', '4',
                   '--cycles', '1', '--duration', '0.2', '--timeout', '180',
                   '--out', str(tmp_path / 'started')])
    finally:
        tune.start_rigs = real
    cap = capsys.readouterr()
    out = cap.out
    assert rc == 0, out + cap.err
    assert 'started 2 rig(s): /rig1, /rig2' in out and 'starting a tuner node in /clituner' in out
    assert (tmp_path / 'started' / 'params.yaml').exists()
    assert started and all(p.poll() is not None for p in started)  # every rig process is stopped
    from ehss_lab import runtime
    if runtime.executable_path('ehss_controller', 'rig').exists():  # composed rigs: one process each
        assert [p.name for p in started] == ['rig/rig1', 'rig/rig2']


def test_tools_ehss_tune_in_process_starts_a_tuner_and_equals_the_model_run(tmp_path, capsys):
    """`tools/ehss tune --evaluator hil --in-process`: a tuner started with hil_rig:=in_process runs the
    tune on nodes composed inside it (no rig processes) and gets the in-process model run's result;
    --in-process with --rigs or without hil is refused with the reason."""
    import json
    import sys
    from pathlib import Path
    sys.path.insert(0, str(Path(__file__).resolve().parents[1] / 'tools'))
    from ehss_cli.main import main
    common = ['--controller', 'smc', '--gain', 'lambda=20:80', '--colony', '4', '--cycles', '2',
              '--duration', '0.3', '--seed', '4']
    rc = main(['tune', '--evaluator', 'hil', '--in-process', '--namespace', '/inproctuner',
               '--timeout', '180', '--out', str(tmp_path / 'inproc'), *common])
    cap = capsys.readouterr()
    assert rc == 0, cap.out + cap.err
    assert 'starting a tuner node in /inproctuner' in cap.out
    assert main(['tune', '--out', str(tmp_path / 'model'), '--quiet', *common]) == 0
    capsys.readouterr()
    a, b = (json.loads((tmp_path / d / 'history.json').read_text()) for d in ('inproc', 'model'))
    assert a['f'] == b['f'] and a['x'] == b['x'] and a['evaluations'] == b['evaluations']
    for bad in (['--rigs', '2'], ['--evaluator', 'model']):
        argv = ['tune', '--in-process', *bad, '--out', str(tmp_path / 'bad')]
        if '--evaluator' not in bad:
            argv.insert(1, '--evaluator')
            argv.insert(2, 'hil')
        assert main(argv) == 2
        assert '--in-process is for --evaluator hil, without --rigs' in capsys.readouterr().err

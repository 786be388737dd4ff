"""The tuner answers every request, never dies and leaves the lab as it found it (real nodes over DDS).

A rig in its own namespace (``/rob``: lockstep plant, controller, tuner) is put into a distinctive state
(controller ``smc`` on a sine reference with an unusual gain, plant paused with ``max_steps`` 7); then:
requests the checks refuse and requests that fail while they run (a bag under ``/proc``, an episode that
times out, a run stopped by SIGINT / SIGTERM) are each answered with a reason, the next request works, and
the plant's ``paused`` / ``max_steps`` and the controller's law, reference and gains are as before.  A
SIGKILLed tuner cannot restore anything: the plant then runs the episode to its ``max_steps`` and pauses.
"""

from __future__ import annotations

import math
import signal
import time
from pathlib import Path

import pytest

from rosutil import MODULE_LIFETIME, call_service, spin_until, start_executable

pytestmark = pytest.mark.ros

NS = '/rob'
NSARGS = ['-r', f'__ns:={NS}']
CTRL_STATE = {'controller': 'smc', 'reference': 'sine:amplitude=0.05,omega=1', 'smc.lambda': 77.0,
              'backstepping.lambda': 6.5}
PLANT_STATE = {'paused': True, 'max_steps': 7}


def _tuner(*extra: str, ns: str = NS):
    args = ['--ros-args', '-r', f'__ns:={ns}', '-p', 'progress:=false', '-p', f'plant_namespace:={NS}',
            *extra]
    return start_executable('ehss_tuner', 'tuner', args, lifetime=MODULE_LIFETIME)


@pytest.fixture(scope='module')
def rig():
    procs = {'plant': start_executable('ehss_plant', 'plant', ['--ros-args', *NSARGS, '-p', 'mode:=lockstep',
                                                               '-p', 'paused:=true'],
                                       lifetime=MODULE_LIFETIME),
             'controller': start_executable('ehss_controller', 'controller', ['--ros-args', *NSARGS],
                                            lifetime=MODULE_LIFETIME),
             'tuner': _tuner('-p', 'episode_timeout:=5.0')}
    yield procs
    for p in procs.values():
        p.stop()


class Lab:
    """Clients of the rig: parameters of plant/controller/tuner, the tuner's service and action."""

    def __init__(self, context, executor, tuner_ns: str = NS) -> None:
        from rcl_interfaces.srv import GetParameters, SetParameters
        from rclpy.action import ActionClient
        from rclpy.node import Node

        from ehss_msgs.action import Tune
        from ehss_msgs.msg import PlantState
        from ehss_msgs.srv import GetPlantState, RunEpisode
        self.executor = executor
        self.node = Node(f'test_rob_{time.monotonic_ns()}', context=context)
        executor.add_node(self.node)
        n = self.node
        self.get = {k: n.create_client(GetParameters, f'{NS}/{k}/get_parameters')
                    for k in ('ehss_plant', 'ehss_controller')}
        self.set = {k: n.create_client(SetParameters, f'{NS}/{k}/set_parameters')
                    for k in ('ehss_plant', 'ehss_controller', 'ehss_tuner')}
        self.set['tuner'] = n.create_client(SetParameters, f'{tuner_ns}/ehss_tuner/set_parameters')
        self.get_state = n.create_client(GetPlantState, f'{NS}/ehss_plant/get_state')
        self.run = n.create_client(RunEpisode, f'{tuner_ns}/ehss_tuner/run_episode')
        self.tune = ActionClient(n, Tune, f'{tuner_ns}/ehss_tuner/tune')
        self.steps: list[int] = []
        n.create_subscription(PlantState, f'{NS}/plant_state', lambda m: self.steps.append(int(m.step)), 1000)

    def params(self, target: str, names) -> dict:
        from rcl_interfaces.srv import GetParameters
        from rclpy.parameter import parameter_value_to_python
        req = GetParameters.Request(names=list(names))
        res = call_service(self.executor, self.get[target], req, timeout=30)
        return {k: parameter_value_to_python(v) for k, v in zip(names, res.values, strict=True)}

    def put(self, target: str, values: dict) -> None:
        from rcl_interfaces.srv import SetParameters
        from rclpy.parameter import Parameter
        req = SetParameters.Request(parameters=[Parameter(k, value=v).to_parameter_msg()
                                                for k, v in values.items()])
        res = call_service(self.executor, self.set[target], req, timeout=30)
        assert all(r.successful for r in res.results), [r.reason for r in res.results]

    def plant_step(self) -> int:
        from ehss_msgs.srv import GetPlantState
        res = call_service(self.executor, self.get_state, GetPlantState.Request(), timeout=30)
        return int(res.state.step)

    def still(self) -> bool:
        """The plant does not step on (two reads of its step 0.5 s apart agree)."""
        k = self.plant_step()
        spin_until(self.executor, lambda: False, 0.5)
        return self.plant_step() == k

    def state(self) -> tuple[dict, dict]:
        return self.params('ehss_plant', PLANT_STATE), self.params('ehss_controller', CTRL_STATE)

    def episode(self, timeout: float = 120, **kw):
        from ehss_msgs.srv import RunEpisode
        return call_service(self.executor, self.run, RunEpisode.Request(**kw), timeout=timeout)


def _distinctive(lab: Lab) -> tuple[dict, dict]:
    lab.put('ehss_controller', CTRL_STATE)
    lab.put('ehss_plant', PLANT_STATE)
    before = lab.state()
    assert before == (PLANT_STATE, CTRL_STATE)
    return before


GOOD = dict(controller='backstepping', gain_names=['lambda'], gain_values=[12.0], duration=0.3, seed=1,
            evaluator='hil')


def test_bad_and_failing_requests_are_answered_and_change_nothing(rig, ros_context, tmp_path: Path):
    context, executor = ros_context
    lab = Lab(context, executor)
    before = _distinctive(lab)
    hostfile = tmp_path / 'hostname'
    hostfile.write_text('x')
    cases = [  # (request changes, reason text): refused by the checks, or failing once running
        (dict(record_path=str(hostfile / 'bag')), 'is not a folder'),      # the /etc/hostname/bag class
        (dict(record_path='/proc/ehss_no_such/bag'), 'cannot record'),     # passes the checks, fails to open
        (dict(evaluator='model', record_path=str(hostfile / 'bag')), 'is not a folder'),
        (dict(duration=1.0e6), 'max_episode_steps'),
        (dict(duration=-3.0), 'duration'),
        (dict(seed=2 ** 64 - 1), 'seed'),
        (dict(gain_values=[math.inf]), 'lambda'),
        (dict(reference='step:' + '0' * 10_000), 'characters'),
        (dict(reference='csv:/nonexistent.csv'), 'reference'),
        (dict(controller='', gain_names=['gamma1'], gain_values=[1e-9]), "unknown gain 'gamma1' for smc"),
    ]
    t0 = time.monotonic()
    for change, why in cases:
        r = lab.episode(**{**GOOD, **change})
        assert r.result.result != 1 and why in r.result.error_message, (change, r.result.error_message)
        assert math.isnan(r.objective)
        assert lab.state() == before, change
    print(f'\n{len(cases)} bad requests answered in {time.monotonic() - t0:.1f} s, the lab unchanged')
    assert not list(Path('/proc').glob('ehss_no_such*'))
    ok = lab.episode(**GOOD)  # the tuner is alive and serves the next request
    assert ok.result.result == 1 and ok.steps == 300 and math.isfinite(ok.objective), ok.result.error_message
    assert lab.state() == before  # a good episode also restores the lab
    assert rig['tuner'].poll() is None


def test_an_episode_that_fails_while_running_restores_the_lab(rig, ros_context):
    context, executor = ros_context
    lab = Lab(context, executor)
    before = _distinctive(lab)
    lab.put('tuner', {'episode_timeout': 1.0, 'step_timeout': 1e-5})  # budget 1 s + 1e-5 s/step
    try:
        r = lab.episode(**{**GOOD, 'duration': 100.0})
    finally:
        lab.put('tuner', {'episode_timeout': 5.0, 'step_timeout': 0.02})
    assert r.result.result == 4 and 'timed out' in r.result.error_message, r.result.error_message
    assert lab.steps and 0 < max(lab.steps) < 100_000  # it ran, then stopped
    assert lab.state() == before
    assert lab.still()  # the plant is paused again: nothing steps on


@pytest.mark.parametrize('sig', [signal.SIGINT, signal.SIGTERM])
def test_stopping_the_tuner_mid_run_restores_the_lab_and_exits_cleanly(rig, ros_context, tmp_path, sig):
    """SIGINT during a HIL episode (service) and SIGTERM during a HIL tune (action): the request is
    answered (the episode with an error, the goal ABORTED with the best so far), the rig restored, exit 0."""
    from ehss_msgs.action import Tune
    from ehss_msgs.srv import RunEpisode
    context, executor = ros_context
    tuner = _tuner(ns='/rob_stop')
    lab = Lab(context, executor, tuner_ns='/rob_stop')
    before = _distinctive(lab)
    assert lab.run.wait_for_service(timeout_sec=30) and lab.tune.wait_for_server(timeout_sec=30)
    lab.steps.clear()
    if sig == signal.SIGINT:
        fut = lab.run.call_async(RunEpisode.Request(**{**GOOD, 'duration': 60.0}))
    else:
        goal = Tune.Goal(controller='backstepping', gain_names=['lambda'], lower=[9.0], upper=[16.0],
                         duration=60.0, colony_size=4, max_cycles=5, seed=0, evaluator='hil',
                         output_dir=str(tmp_path / 'out'))
        gf = lab.tune.send_goal_async(goal)
        assert spin_until(executor, gf.done, 30) and gf.result().accepted
        fut = gf.result().get_result_async()
    assert spin_until(executor, lambda: len(lab.steps) > 200, 60), 'the episode did not start'
    t0 = time.monotonic()
    tuner.send_signal(sig)
    assert spin_until(executor, fut.done, 30), tuner.output()[-2000:]
    rc = tuner.wait(30)
    wall = time.monotonic() - t0
    print(f'\n{signal.Signals(sig).name}: answered and exited (rc {rc}) {wall:.2f} s after the signal, '
          f'{len(lab.steps)} steps run')
    assert rc == 0, tuner.output()[-2000:]
    res = fut.result()
    if sig == signal.SIGINT:
        assert res.result.result != 1 and 'cancelled' in res.result.error_message, res.result.error_message
    else:
        assert res.status == 6 and 'tuner stopped' in res.result.result.error_message  # ABORTED
        assert (tmp_path / 'out' / 'history.json').exists()  # what was done is kept
    assert max(lab.steps) < 60_000
    assert lab.state() == before
    assert lab.still()
    tuner.stop()


def test_a_sigkilled_tuner_leaves_a_plant_that_stops_at_the_episode_end(rig, ros_context):
    """Nothing can restore after SIGKILL; what bounds the damage is the plant's own max_steps."""
    from ehss_msgs.srv import RunEpisode
    context, executor = ros_context
    tuner = _tuner(ns='/rob_kill')
    lab = Lab(context, executor, tuner_ns='/rob_kill')
    _distinctive(lab)
    assert lab.run.wait_for_service(timeout_sec=30)
    lab.steps.clear()
    lab.run.call_async(RunEpisode.Request(**{**GOOD, 'duration': 2.0}))
    assert spin_until(executor, lambda: len(lab.steps) > 100, 60)
    tuner.kill()
    tuner.wait(10)
    assert spin_until(executor, lambda: max(lab.steps) >= 2000, 60)  # the episode runs to its end ...
    spin_until(executor, lambda: False, 0.5)
    plant, ctrl = lab.state()
    assert max(lab.steps) == 2000 and plant == {'paused': True, 'max_steps': 2000}  # ... and pauses there
    assert ctrl['controller'] == 'backstepping' and ctrl['backstepping.lambda'] == 12.0  # not restored
    tuner.stop()

"""Faults with real nodes over DDS: a controller killed mid-run (realtime plant watchdog), bad
commands reaching a realtime plant, a plant killed mid-episode while the tuner tunes over HIL, and a
HIL episode that times out. (Recorder SIGKILL: tests/test_recorder.py and tests/test_bag.py.)
Measured figures are printed (pytest -s) and listed in docs/reliability.md; nothing asserts timing
beyond liveness bounds."""
from __future__ import annotations

import json
import math
import time
from pathlib import Path

import pytest

from rosutil import MODULE_LIFETIME, call_service, spin_until, start_executable

pytestmark = pytest.mark.ros

NS = '/ehss'
WARN = b'\x01'  # diagnostic_msgs/DiagnosticStatus.WARN (a byte)


def _harness(context):
    from diagnostic_msgs.msg import DiagnosticArray
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.node import Node
    from rclpy.qos import QoSProfile

    from ehss_msgs.msg import PlantState, ValveCommand
    ex = SingleThreadedExecutor(context=context)
    node = Node('test_faults', namespace=NS, context=context)
    ex.add_node(node)
    h = {'states': [], 'diags': [], 'ex': ex, 'node': node}
    node.create_subscription(PlantState, 'plant_state', lambda m: h['states'].append((time.monotonic(), m)),
                             QoSProfile(depth=100))

    def on_diag(arr: DiagnosticArray) -> None:
        for st in arr.status:
            if 'plant loop' in st.name:
                h['diags'].append({kv.key: kv.value for kv in st.values} | {'_level': st.level,
                                                                             '_message': st.message})
    node.create_subscription(DiagnosticArray, '/diagnostics', on_diag, 10)
    h['pub'] = node.create_publisher(ValveCommand, 'valve_command', QoSProfile(depth=10))
    return h


def test_controller_killed_valve_closes_is_reported_and_resumes(ros_context, tmp_path: Path) -> None:
    """Realtime plant + controller executables. Also: NaN/inf/huge commands sent into the running loop
    are counted and never applied."""
    from ehss_msgs.msg import ValveCommand
    context, _ = ros_context
    summary = tmp_path / 'plant.json'
    plant = start_executable('ehss_plant', 'plant', ['--ros-args', '-p', 'mode:=realtime', '-p',
                                                     'watchdog_timeout:=0.1', '-p', 'diagnostics_period:=0.2',
                                                     '-p', f'summary_path:={summary}'], lifetime=120)
    ctl = start_executable('ehss_controller', 'controller', lifetime=120)
    ctl2 = None
    h = _harness(context)
    ex, states, diags = h['ex'], h['states'], h['diags']
    try:
        def driving() -> bool:
            m = states[-1][1] if states else None
            return m is not None and not m.valve_closed_by_watchdog and m.current != 0.0
        assert spin_until(ex, driving, 60), plant.output()
        # bad commands into the running loop: counted, not applied (the controller's last command is held)
        assert spin_until(ex, lambda: h['pub'].get_subscription_count() >= 1, 10)
        bad = [math.nan, math.inf, -math.inf, 1e300, -5.0]
        n_bad0 = int(diags[-1]['bad_commands']) if diags else 0
        for u in bad:
            h['pub'].publish(ValveCommand(step=states[-1][1].step, current=u))
            spin_until(ex, lambda: False, 0.02)
        assert spin_until(ex, lambda: bool(diags) and int(diags[-1]['bad_commands']) >= n_bad0 + len(bad), 10)
        assert any(d['_level'] == WARN and 'bad commands' in d['_message'] for d in diags)
        assert all(math.isfinite(m.current) and abs(m.current) <= 1.0 for _t, m in states)
        assert all(math.isfinite(m.true_position) and math.isfinite(m.true_load_pressure) for _t, m in states)
        assert spin_until(ex, driving, 10)  # still driven by the controller (a starved one may trip briefly)
        # controller killed: the watchdog closes the valve (u = 0) and says so
        trips0 = int(diags[-1]['watchdog_trips'])
        ctl.kill()
        t_kill = time.monotonic()
        assert ctl.wait(10) is not None
        k_kill = states[-1][1].step

        def closed() -> bool:
            return bool(states) and states[-1][1].valve_closed_by_watchdog and states[-1][1].current == 0.0
        assert spin_until(ex, closed, 10), 'valve not closed within 10 s of the controller dying'
        t_closed, first_closed = next((t, m) for t, m in states if t >= t_kill and m.valve_closed_by_watchdog)
        assert spin_until(ex, lambda: any(int(d['watchdog_trips']) > trips0 and d['_level'] == WARN
                                          and 'watchdog' in d['_message'] for d in diags), 5)
        print(f'\nwatchdog 0.1 s: valve closed {1e3 * (t_closed - t_kill):.0f} ms (wall, seen by the test) '
              f'and {first_closed.step - k_kill} plant steps after SIGKILL')
        # a controller returns: commands resume, the valve reopens
        ctl2 = start_executable('ehss_controller', 'controller', lifetime=120)
        t_start = time.monotonic()
        assert spin_until(ex, lambda: driving() and states[-1][0] > t_start, 60), plant.output()
        print(f'controller restarted: valve reopened {time.monotonic() - t_start:.1f} s after its start')
    finally:
        for p in (ctl2, ctl):
            if p is not None:
                p.stop()
        rc = plant.stop()
    assert rc == 0
    out = plant.output()
    assert 'valve closed (u = 0)' in out and 'commands resumed: valve reopened' in out
    s = json.loads(summary.read_text())
    assert s['watchdog_trips'] >= trips0 + 1 and s['bad_commands'] >= len(bad)


# ------------------------------------------------------------------------- tuner-side faults (lockstep)
PLANT_ARGS = ['--ros-args', '-p', 'mode:=lockstep', '-p', 'paused:=true']


@pytest.fixture(scope='module')
def hil_rig():
    procs = {'plant': start_executable('ehss_plant', 'plant', PLANT_ARGS, lifetime=MODULE_LIFETIME),
             'controller': start_executable('ehss_controller', 'controller', lifetime=MODULE_LIFETIME),
             'tuner': start_executable('ehss_tuner', 'tuner', ['--ros-args', '-p', 'progress:=false', '-p',
                                                               'episode_timeout:=4.0', '-p',
                                                               'step_timeout:=0.003'],
                                       lifetime=MODULE_LIFETIME)}
    yield procs
    for p in procs.values():
        p.stop()


def _clients(node):
    from rcl_interfaces.srv import SetParameters
    from rclpy.action import ActionClient

    from ehss_msgs.action import Tune
    from ehss_msgs.srv import RunEpisode
    return (node.create_client(RunEpisode, f'{NS}/ehss_tuner/run_episode'),
            ActionClient(node, Tune, f'{NS}/ehss_tuner/tune'),
            node.create_client(SetParameters, f'{NS}/ehss_tuner/set_parameters'))


def _set_tuner(executor, client, **values) -> None:
    from rcl_interfaces.srv import SetParameters
    from rclpy.parameter import Parameter
    req = SetParameters.Request(parameters=[Parameter(k, value=v).to_parameter_msg()
                                            for k, v in values.items()])
    res = call_service(executor, client, req, timeout=20)
    assert all(r.successful for r in res.results), [r.reason for r in res.results]


def test_plant_killed_mid_episode_tuner_reports_and_carries_on(hil_rig, ros_context, tmp_path: Path) -> None:
    from rclpy.node import Node

    from ehss_msgs.action import Tune
    from ehss_msgs.msg import PlantState
    context, executor = ros_context
    node = Node('test_fault_tuner', context=context)
    executor.add_node(node)
    _, action, _ = _clients(node)
    seen: list[int] = []
    node.create_subscription(PlantState, f'{NS}/plant_state', lambda m: seen.append(m.step), 100)
    goal = Tune.Goal(controller='backstepping', gain_names=['lambda'], lower=[9.0], upper=[16.0],
                     duration=0.5, colony_size=4, max_cycles=3, seed=2, evaluator='hil',
                     output_dir=str(tmp_path / 'tune'))
    assert action.wait_for_server(timeout_sec=30)
    feedback = []
    fut = action.send_goal_async(goal, feedback_callback=lambda m: feedback.append(m.feedback))
    assert spin_until(executor, fut.done, 20) and fut.result().accepted
    # kill the plant in the middle of an episode (well past its first steps)
    assert spin_until(executor, lambda: any(k > 200 for k in seen), 120)
    hil_rig['plant'].kill()
    hil_rig['plant'].wait(10)
    spin_until(executor, lambda: False, 1.0)
    hil_rig['plant'] = start_executable('ehss_plant', 'plant', PLANT_ARGS, lifetime=200)
    rf = fut.result().get_result_async()
    assert spin_until(executor, rf.done, 240), hil_rig['tuner'].output()[-3000:]
    status, res = rf.result().status, rf.result().result
    out = hil_rig['tuner'].output()
    n_failed = out.count('episode failed')
    print(f'\nplant killed mid-episode: {n_failed} episodes failed, tune ended with status {status}, '
          f'{res.evaluations} evaluations, best {res.best_objective:.6g}')
    assert status == 4 and res.result.result == 1, res.result.error_message  # SUCCEEDED: it carried on
    # the rig failure is reported; its episode was handed back (and re-run once the plant answered again)
    # or, with no rig left for it, scored +inf (then said as a failed episode)
    assert 'rig /ehss' in out and ('stalled' in out or 'not available' in out), out[-3000:]
    assert 'handed back' in out or n_failed >= 1
    assert list(res.lost) and 'rig /ehss' in res.lost[0]
    assert math.isfinite(res.best_objective) and 9.0 <= res.best_gains[0] <= 16.0
    assert [f.cycle for f in feedback if f.cycle_end] == [1, 2, 3]
    hist = json.loads(Path(res.history_file).read_text())
    assert hist['evaluations'] == res.evaluations


def test_hil_episode_timeout_is_reported_and_the_tuner_carries_on(hil_rig, ros_context) -> None:
    from rclpy.node import Node

    from ehss_msgs.srv import RunEpisode
    context, executor = ros_context
    node = Node('test_fault_timeout', context=context)
    executor.add_node(node)
    run, _, setp = _clients(node)
    # budget = episode_timeout + steps * step_timeout = 3 s + 1 s for 100,000 lockstep steps (>= 10 s here)
    _set_tuner(executor, setp, episode_timeout=3.0, step_timeout=1e-5)
    try:
        t0 = time.monotonic()
        r = call_service(executor, run, RunEpisode.Request(controller='pid', duration=100.0, evaluator='hil'),
                         timeout=120)
        wall = time.monotonic() - t0
    finally:
        _set_tuner(executor, setp, episode_timeout=4.0, step_timeout=0.003)
    print(f'\nHIL episode timeout: answered after {wall:.1f} s: {r.result.error_message}')
    assert r.result.result == 4 and 'timed out' in r.result.error_message and math.isnan(r.objective)
    # the timed-out episode left the plant paused: it does not go on stepping until the next episode
    from ehss_msgs.srv import GetPlantState
    get = node.create_client(GetPlantState, f'{NS}/ehss_plant/get_state')
    s1 = call_service(executor, get, GetPlantState.Request(), timeout=20).state.step
    spin_until(executor, lambda: False, 0.5)
    s2 = call_service(executor, get, GetPlantState.Request(), timeout=20).state.step
    assert s1 == s2 and 0 < s1 < 100_000, (s1, s2)
    # the next episode runs normally
    ok = call_service(executor, run, RunEpisode.Request(controller='pid', duration=0.2, evaluator='hil'),
                      timeout=120)
    assert ok.result.result == 1, ok.result.error_message
    assert ok.steps == 200 and math.isfinite(ok.objective)


def test_the_orchestrator_makes_its_clients_before_the_run_and_keeps_them():
    """The demo's reset / unpause calls go through clients made when the orchestrator starts, not just
    before the call (a response to a client the server has not matched within 100 ms is dropped by Fast
    DDS: docs/reliability.md T4.8); calls reuse them; a refusal comes back with the plant's reason."""
    from ehss_lab.orchestration import Orchestrator

    plant = start_executable('ehss_plant', 'plant', ['--ros-args', '-p', 'mode:=lockstep'], lifetime=120.0)
    ctrl = start_executable('ehss_controller', 'controller', ['--ros-args', '-p', 'controller:=pid'],
                            lifetime=120.0)
    orch = Orchestrator('test_orchestrator_clients')
    try:
        wanted = {f'{NS}/ehss_controller/reset', f'{NS}/ehss_plant/reset', f'{NS}/ehss_plant/set_parameters'}
        assert wanted <= {c.srv_name for c in orch.node.clients}
        assert orch.spin_until(orch.all_ready, 90.0, [plant, ctrl]), sorted(orch.ready)
        made = list(orch.node.clients)
        orch.reset()
        orch.set_plant('paused', False)
        assert orch.spin_until(lambda: orch.step >= 1, 10.0, [plant, ctrl])
        orch.set_plant('paused', True)
        orch.reset()
        with pytest.raises(RuntimeError, match='plant refused no_such_parameter = True'):
            orch.set_plant('no_such_parameter', True)
        assert list(orch.node.clients) == made, 'a call made a client of its own'
    finally:
        orch.close()
        ctrl.stop()
        plant.stop()

"""An outcome is OK only when the work was done (issue 24, class 2), and the exit and result codes are
the ones docs/reliability.md tables ("Exit and result codes").

Real nodes over DDS, real bags read back: a HIL tune on a plant that cannot run an episode (realtime
mode) is refused before the first episode; a tune whose every episode fails ends with a failure code,
the reason and the counts; a second tuner of one name does not start; a second recorder on one output
does not start, and a recorder that saw nothing says so (exit 4); a tune that found no finite objective
claims no params file; a cut bag is named as cut by ``resim`` at every place it is cut; bad references
and a watchdog shorter than the commands it still applies are refused with a reason, at start-up (exit 2)
and at run time (the node keeps running).
"""

from __future__ import annotations

import importlib
import json
import math
import re
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from rosutil import MODULE_LIFETIME, ROOT, call_service, param_msg, spin_until, start_executable

sys.path.insert(0, str(ROOT / 'tools'))

RT, LS = '/oc_rt', '/oc_ls'


# ------------------------------------------------------------------------------ the table is the code
def _exit_table() -> list[tuple[str, int, str]]:
    """(command, code, constant) rows of docs/reliability.md, "Exit and result codes"."""
    text = (ROOT / 'docs' / 'reliability.md').read_text()
    part = text.split('## Exit and result codes', 1)[1].split('\n## ', 1)[0]
    rows = []
    for line in part.splitlines():
        cells = [c.strip() for c in line.strip().strip('|').split('|')]
        if len(cells) == 4 and cells[1].lstrip('-').isdigit():
            rows.append((cells[0], int(cells[1]), cells[3].strip('`')))
    return rows


def _constant(path: str) -> int:
    """The value of ``pkg.module.NAME`` or ``pkg.module.Class.NAME``."""
    parts = path.split('.')
    for i in range(len(parts) - 1, 0, -1):
        try:
            obj = importlib.import_module('.'.join(parts[:i]))
        except ImportError:
            continue
        for name in parts[i:]:
            obj = getattr(obj, name)
        return int(obj)
    raise ImportError(path)


def test_the_exit_code_table_is_the_code() -> None:
    rows = _exit_table()
    assert len(rows) >= 25, rows
    commands = {r[0] for r in rows}
    for c in ('`tools/ehss tune`', '`tools/ehss demo`', '`tools/ehss record`', '`tools/ehss resim`',
              'every node', 'recorder node', 'Tune action (result)', 'Tune action (status)'):
        assert c in commands, (c, commands)
    for command, code, constant in rows:
        assert constant and _constant(constant) == code, (command, code, constant)


# ------------------------------------------------------------------------------ without ROS
def test_a_tune_without_a_finite_objective_claims_no_file(tmp_path: Path, capsys) -> None:
    from ehss_cli import tune
    from ehss_cli.main import main
    for ref in ('multisine:0.05,nan', 'multisine:0.05,inf', 'sine:0.05,1e300', 'step:1e300',
                'smooth_step:0.2,1e-300'):
        out = tmp_path / re.sub(r'\W', '_', ref)
        rc = main(['tune', '--reference', ref, '--colony', '4', '--cycles', '1', '--duration', '0.2',
                   '--out', str(out), '--quiet'])
        err = capsys.readouterr().err
        assert rc == tune.EXIT_BAD_INPUT and 'bad reference' in err, (ref, rc, err)
        assert not (out / 'params.yaml').exists()


def _batched_bag(path: Path, params, n: int, batch: int) -> None:
    """A lockstep bag as the recorder writes one: each topic drained in turn, so the states run up to
    ``batch`` steps ahead of the commands in the file (small chunks: a cut lands inside one)."""
    from ehss_msgs.msg import PlantState, ValveCommand
    from ehss_plant.model import run_ticks
    from ehss_plant.scenario import draw_streams
    from ehss_record.bag import BagWriter
    from ehss_record.resim import PLANT_PARAMS_KEY

    rng = np.random.default_rng(5)
    U = np.clip(np.cumsum(rng.normal(0, 2e-4, n)), -0.01, 0.01)
    X = run_ticks(params.initial_state(), U, 0.0, params.pack(), draw_streams(params, n, params.seed).d_rand)
    custom = {PLANT_PARAMS_KEY: json.dumps({k: (list(v) if isinstance(v, tuple) else v)
                                            for k, v in params.to_dict().items()})}
    ps, vc = '/ehss/plant_state', '/ehss/valve_command'
    with BagWriter(path, {ps: ('ehss_msgs/msg/PlantState', None), vc: ('ehss_msgs/msg/ValveCommand', None)},
                   custom_data=custom, compression='none', chunk_size=16384) as bag:
        for k0 in range(0, n + 1, batch):
            ks = range(k0, min(k0 + batch, n + 1))
            for k in ks:
                bag.write(ps, PlantState(step=k, time=k * params.dt, true_load_pressure=X[k, 0],
                                         true_velocity=X[k, 1], true_position=X[k, 2], current=X[k, 3],
                                         position=X[k, 2]), k * 1_000_000)
            for k in ks:
                if k < n:
                    bag.write(vc, ValveCommand(step=k, current=U[k]), k * 1_000_000 + 1)


def test_resim_names_a_cut_bag_as_cut_wherever_it_is_cut(tmp_path: Path, capsys) -> None:
    from ehss_cli.main import main
    from ehss_plant.model import PlantParams
    params = PlantParams(disturbance='constant', dist_amplitude=0.1)
    whole = tmp_path / 'whole'
    _batched_bag(whole, params, 3000, batch=9)
    assert main(['resim', str(whole), '--require-exact']) == 0
    capsys.readouterr()
    mcap = next(whole.glob('*.mcap'))
    data = mcap.read_bytes()
    for frac in (0.12, 0.2, 0.35, 0.5, 0.77, 0.93):
        cut = tmp_path / f'cut{int(frac * 100)}'
        cut.mkdir()
        (cut / mcap.name).write_bytes(data[:int(len(data) * frac)])   # a finished bag, its file cut
        (cut / 'metadata.yaml').write_bytes((whole / 'metadata.yaml').read_bytes())
        rc = main(['resim', str(cut), '--require-exact'])
        out = capsys.readouterr()
        assert rc == 3, (frac, out.out, out.err)   # finished on what could be read, not a deviation
        assert 'exact (rounding level)' in out.out and 'the bag is cut' in out.err, (frac, out)


# ------------------------------------------------------------------------------ over ROS
@pytest.fixture(scope='module')
def lab():
    procs = {
        'rt_plant': start_executable('ehss_plant', 'plant', ['--ros-args', '-r', f'__ns:={RT}', '-p',
                                                             'mode:=realtime'], lifetime=MODULE_LIFETIME),
        'rt_ctrl': start_executable('ehss_controller', 'controller', ['--ros-args', '-r', f'__ns:={RT}'],
                                    lifetime=MODULE_LIFETIME),
        'ls_plant': start_executable('ehss_plant', 'plant', ['--ros-args', '-r', f'__ns:={LS}', '-p',
                                                             'mode:=lockstep', '-p', 'paused:=true'],
                                     lifetime=MODULE_LIFETIME),
        'ls_ctrl': start_executable('ehss_controller', 'controller', ['--ros-args', '-r', f'__ns:={LS}'],
                                    lifetime=MODULE_LIFETIME),
        'tuner': start_executable('ehss_tuner', 'tuner', ['--ros-args', '-r', '__ns:=/oc', '-p',
                                                          'progress:=false'], lifetime=MODULE_LIFETIME)}
    yield procs
    for p in procs.values():
        p.stop()


def _goal(tmp_path: Path, name: str, rig: str, **kw):
    from ehss_msgs.action import Tune
    base = dict(controller='pid', gain_names=['Kp'], lower=[1.0], upper=[50.0], log_scale=[False],
                duration=0.5, colony_size=4, max_cycles=2, seed=3, evaluator='hil',
                output_dir=str(tmp_path / name), rigs=[rig])
    base.update(kw)
    return Tune.Goal(**base)


def _tune(executor, node, goal, timeout: float = 180.0):
    from rclpy.action import ActionClient

    from ehss_msgs.action import Tune
    ac = ActionClient(node, Tune, '/oc/ehss_tuner/tune')
    assert ac.wait_for_server(timeout_sec=60)
    fut = ac.send_goal_async(goal)
    assert spin_until(executor, fut.done, 30) and fut.result().accepted
    rf = fut.result().get_result_async()
    assert spin_until(executor, rf.done, timeout)
    return rf.result().status, rf.result().result


def _wait_output(proc, text: str, timeout: float) -> bool:
    end = time.monotonic() + timeout
    while time.monotonic() < end and proc.alive():
        if text in proc.output():
            return True
        time.sleep(0.1)
    return text in proc.output()


def _set(executor, node, target: str, **values):
    from rcl_interfaces.srv import SetParameters
    client = node.create_client(SetParameters, f'{target}/set_parameters')
    assert client.wait_for_service(timeout_sec=60)
    req = SetParameters.Request(parameters=[param_msg(k, v) for k, v in values.items()])
    return call_service(executor, client, req, timeout=30).results


@pytest.mark.ros
def test_hil_tune_refused_up_front_when_the_plant_cannot_run_an_episode(lab, ros_context, tmp_path) -> None:
    from action_msgs.msg import GoalStatus
    from rclpy.node import Node

    from ehss_msgs.msg import Result
    context, executor = ros_context
    node = Node('test_oc_rt', context=context)
    executor.add_node(node)
    t0 = time.monotonic()
    status, res = _tune(executor, node, _goal(tmp_path, 'rt', RT))
    print(f'\nrealtime plant: {res.result.error_message!r} after {time.monotonic() - t0:.1f} s')
    assert status == GoalStatus.STATUS_ABORTED and res.result.result == Result.RESULT_INCORRECT_STATE
    assert 'mode:=lockstep' in res.result.error_message and res.evaluations == 0
    assert res.params_file == '' and not (tmp_path / 'rt' / 'params.yaml').exists()


@pytest.mark.ros
def test_a_tune_whose_every_episode_fails_ends_failed_with_the_counts(lab, ros_context, tmp_path) -> None:
    from action_msgs.msg import GoalStatus
    from rclpy.node import Node

    from ehss_msgs.msg import Result
    context, executor = ros_context
    node = Node('test_oc_fail', context=context)
    executor.add_node(node)
    # a budget no 2 s episode fits in: every episode times out
    assert all(r.successful for r in _set(executor, node, '/oc/ehss_tuner', episode_timeout=0.1,
                                          step_timeout=1e-5))
    try:
        status, res = _tune(executor, node, _goal(tmp_path, 'fail', LS, duration=2.0))
    finally:
        assert all(r.successful for r in _set(executor, node, '/oc/ehss_tuner', episode_timeout=10.0,
                                              step_timeout=0.02))
    msg = res.result.error_message
    print(f'\nevery episode failing: status {status}, {res.failed_evaluations} failed: {msg[:300]!r}')
    assert status == GoalStatus.STATUS_ABORTED and res.result.result == Result.RESULT_OPERATION_FAILED
    assert res.failed_evaluations >= 1 and 'failed' in msg and 'timed out' in msg, msg
    assert res.params_file == '' and not (tmp_path / 'fail' / 'params.yaml').exists()
    assert not math.isfinite(res.best_objective)
    # the rig works afterwards: the same goal with a budget that fits succeeds, with no failure counted
    status, res = _tune(executor, node, _goal(tmp_path, 'ok', LS, max_cycles=1))
    assert status == GoalStatus.STATUS_SUCCEEDED and res.result.result == Result.RESULT_OK, res.result
    assert res.failed_evaluations == 0 and Path(res.params_file).exists()


@pytest.mark.ros
def test_a_second_tuner_of_one_name_does_not_start(lab) -> None:
    from ehss_common.node_main import EXIT_BAD_INPUT
    second = start_executable('ehss_tuner', 'tuner', ['--ros-args', '-r', '__ns:=/oc'], lifetime=120)
    rc = second.proc.wait(120)
    out = second.output()
    assert rc == EXIT_BAD_INPUT and 'another tuner runs as /oc/ehss_tuner' in out, out
    assert lab['tuner'].alive()
    # in another namespace it starts
    other = start_executable('ehss_tuner', 'tuner', ['--ros-args', '-r', '__ns:=/oc2'], lifetime=120)
    try:
        assert _wait_output(other, 'tuner ready', 120), other.output()
    finally:
        assert other.stop() == 0


@pytest.mark.ros
def test_recorders_claim_their_output_and_one_that_saw_nothing_says_so(tmp_path: Path) -> None:
    from ehss_common.node_main import EXIT_BAD_INPUT
    from ehss_record.recorder_node import EXIT_NOTHING_RECORDED
    out = tmp_path / 'bag'
    args = ['--ros-args', '-r', '__ns:=/oc_none', '-p', f'output:={out}', '-p', 'overwrite:=true']
    # the first records until it is stopped (a duration could end it before a slow second one starts)
    first = start_executable('ehss_record', 'recorder', args, lifetime=300)
    try:
        assert _wait_output(first, 'recorder_started', 120), first.output()
        second = start_executable('ehss_record', 'recorder', [*args, '-p', 'duration:=2.0'], lifetime=300)
        rc2 = second.proc.wait(240)
        assert rc2 == EXIT_BAD_INPUT and 'is being written' in second.output(), second.output()
        assert first.alive()
    finally:
        rc1 = first.stop()
    text = first.output()
    assert rc1 == EXIT_NOTHING_RECORDED and 'recorded no messages' in text, text
    assert json.loads(text[text.index('{"recorder":'):].splitlines()[0])['recorder']['messages'] == 0


@pytest.mark.ros
def test_bad_references_and_watchdogs_are_refused_and_the_nodes_keep_running(lab, ros_context) -> None:
    from rclpy.node import Node

    from ehss_common.node_main import EXIT_BAD_INPUT
    context, executor = ros_context
    node = Node('test_oc_refs', context=context)
    executor.add_node(node)
    bad = ['sine:0.05,1e300', 'step:1e300', 'sine:1e300,1', 'multisine:0.05,nan', 'multisine:0.05,inf',
           'smooth_step:0.2,1e-300', 'chirp:0.05,0.1,1e300,20']
    for ref in bad:
        res = _set(executor, node, f'{RT}/ehss_controller', reference=ref)
        assert not res[0].successful and res[0].reason, (ref, res[0].reason)
    assert _set(executor, node, f'{RT}/ehss_controller', reference='sine:0.05,1')[0].successful
    assert lab['rt_ctrl'].alive()
    for wd in (0.0005, 1e-300, 0.0015):
        res = _set(executor, node, f'{RT}/ehss_plant', watchdog_timeout=wd)
        assert not res[0].successful and 'watchdog_timeout' in res[0].reason, (wd, res[0].reason)
    assert _set(executor, node, f'{RT}/ehss_plant', watchdog_timeout=0.1)[0].successful
    assert lab['rt_plant'].alive()
    # at start-up: exit 2 with the reason on one line, not a silent exit 0
    ctrl = start_executable('ehss_controller', 'controller', ['--ros-args', '-r', '__ns:=/oc_bad', '-p',
                                                              'reference:=sine:0.05,1e300'], lifetime=120)
    rc = ctrl.proc.wait(120)
    assert rc == EXIT_BAD_INPUT and 'bad reference' in ctrl.output(), (rc, ctrl.output())

"""ehss_common: the parameter Spec table (pure), its descriptors and validation on a real node over DDS,
the nodes' exit code 2 with a reason for bad start-up input (a params file that does not parse: file and
line), and the rcl wait set / raw publish wrapper."""
from __future__ import annotations

import math
import time
from pathlib import Path

import pytest
import yaml

from ehss_common.node_main import params_file_problem
from ehss_common.params import ParamTable, Spec, check_value, coerce
from rosutil import INSTALL, call_service, spin_until, start_executable

SPECS = [
    Spec('rate', 10.0, 'publish rate', 'Hz', 0.1, 1000.0),
    Spec('count', 3, 'repeats', '', 1, 5),
    Spec('mode', 'fast', 'how', choices=('fast', 'slow')),
    Spec('gains', [1.0, 2.0, 3.0], 'three gains', 'A/m', 0.0, 10.0, length=3),
    Spec('enabled', True, 'switch'),
    Spec('dt', 0.001, 'tick', 's', 1e-5, 0.1, read_only=True),
    Spec('label', 'x', 'free text', check=lambda v: None if v.strip() else 'label must not be blank'),
]


def _cross(v) -> str:
    return '' if v['count'] * v['rate'] <= 3000.0 else f'count x rate = {v["count"] * v["rate"]:g} > 3000'


TABLE = ParamTable(SPECS, cross=_cross)


# ---------------------------------------------------------------- pure
def test_spec_checks_give_reasons():
    t = TABLE
    assert check_value(t['rate'], 5) == ''                     # an integer is fine for a double
    assert coerce(t['rate'], 5) == 5.0 and isinstance(coerce(t['rate'], 5), float)
    assert 'below 0.1' in check_value(t['rate'], 0.0)
    assert 'above 1000' in check_value(t['rate'], 1e4) and 'Hz' in check_value(t['rate'], 1e4)
    assert 'finite' in check_value(t['rate'], math.nan)
    assert 'number' in check_value(t['rate'], True)           # a bool is not a number
    assert 'integer' in check_value(t['count'], 2.5)
    assert check_value(t['mode'], 'medium') == "unknown mode 'medium'; expected one of: fast, slow"
    assert 'exactly 3 elements' in check_value(t['gains'], [1.0, 2.0])
    assert 'gains[1]' in check_value(t['gains'], [1.0, -2.0, 3.0])
    assert check_value(t['gains'], (1, 2, 3)) == ''             # tuples and ints are coerced
    assert 'true or false' in check_value(t['enabled'], 1)
    assert check_value(t['label'], '  ') == 'label must not be blank'
    assert t['mode'].constraints() == 'one of: fast, slow'
    assert 'exactly 3 elements' in t['gains'].constraints() and 'each element in [0, 10]' in \
        t['gains'].constraints()
    assert t['dt'].full_description() == 'tick [s] (in [1e-05, 0.1]; start-up only (read-only while running))'
    assert [s.kind for s in t] == ['double', 'integer', 'string', 'double_array', 'bool', 'double', 'string']
    with pytest.raises(TypeError):
        Spec('bad', 'c', 'default not a choice', choices=('a', 'b'))
    with pytest.raises(ValueError):
        ParamTable([Spec('a', 1, 'x'), Spec('a', 2, 'y')])


def test_table_validation_is_all_or_nothing_with_cross_field_hook():
    cur = TABLE.defaults()
    assert TABLE.validate({'rate': 20.0, 'count': 4}, cur) == ''
    # one bad value refuses the whole set, with its reason
    assert 'count' in TABLE.validate({'rate': 20.0, 'count': 9}, cur)
    # the cross-field hook sees the merged values: each change alone is fine, together they are not
    assert TABLE.validate({'rate': 900.0}, cur) == ''
    assert 'count x rate = 3600' in TABLE.validate({'rate': 900.0, 'count': 4}, cur)
    assert 'count x rate' in TABLE.validate({'count': 4}, {**cur, 'rate': 900.0})
    # read-only: only at start-up
    assert 'read-only' in TABLE.validate({'dt': 0.002}, cur)
    assert TABLE.validate({'dt': 0.002}, cur, startup=True) == ''
    # names the table does not own (use_sim_time, ...) are left to rclpy
    assert TABLE.validate({'use_sim_time': True}, cur) == ''


def test_table_yaml_round_trips_and_markdown_lists_constraints():
    text = TABLE.yaml('my_node', header='generated')
    data = yaml.safe_load(text)
    params = data['/**/my_node']['ros__parameters']
    assert params == {k: v for k, v in TABLE.defaults().items()}
    tiny = ParamTable([Spec('g', 1e-10, 'tiny gain')]).yaml('n')
    assert 'g: 1.0e-10' in tiny  # YAML 1.1 (rcl) reads 1e-10 as a string
    md = TABLE.markdown()
    assert '| `mode` | \'fast\' | one of: fast, slow |' in md and '[Hz]' in md


def test_params_file_problem_names_file_and_line(tmp_path: Path):
    bad = tmp_path / 'bad.yaml'
    bad.write_text('/**:\n  ros__parameters:\n    a: [1, 2\n    b: 3\n')
    assert params_file_problem(['x', '--ros-args', '--params-file', str(bad)]).startswith(
        f'params file {bad}:4:')
    flat = tmp_path / 'flat.yaml'
    flat.write_text('/**:\n  ros__parameters: 5\n')
    assert 'ros__parameters must be a mapping' in params_file_problem(['--params-file', str(flat)])
    assert 'does not exist' in params_file_problem(['--params-file', str(tmp_path / 'none.yaml')])
    ok = tmp_path / 'ok.yaml'
    ok.write_text('/**:\n  ros__parameters:\n    a: 1\n')
    assert params_file_problem(['--params-file', str(ok)]) == ''
    tab = tmp_path / 'tab.yaml'
    tab.write_text('/**:\n  ros__parameters:\n\tmode: lockstep\n')
    assert f'{tab}:3:1:' in params_file_problem(['--params-file', str(tab)])
    binary = tmp_path / 'binary.yaml'
    binary.write_bytes(b'\xff\xfe\x00')
    assert 'utf-8' in params_file_problem(['--params-file', str(binary)])
    listed = tmp_path / 'list.yaml'
    listed.write_text('- a\n- b\n')
    assert 'expected a mapping' in params_file_problem(['--params-file', str(listed)])
    assert 'does not exist' in params_file_problem(['--params-file', str(tmp_path)])   # a folder


# ---------------------------------------------------------------- real nodes
@pytest.mark.ros
def test_declared_node_describes_choices_and_ranges_and_refuses_sets_with_reasons(ros_context):
    from rcl_interfaces.msg import Parameter as ParamMsg
    from rcl_interfaces.msg import ParameterType, ParameterValue
    from rcl_interfaces.srv import DescribeParameters, SetParameters, SetParametersAtomically
    from rclpy.node import Node

    from ehss_common.parameters import declare, watch

    context, executor = ros_context
    seen: list[dict] = []
    node = Node('common_target', namespace='/ehss_common_test', context=context)
    cfg = declare(node, TABLE)
    watch(node, TABLE, on_change=seen.append)
    assert cfg == TABLE.defaults()
    client_node = Node('common_client', namespace='/ehss_common_test', context=context)
    executor.add_node(node)
    executor.add_node(client_node)
    desc = client_node.create_client(DescribeParameters, 'common_target/describe_parameters')
    names = ['mode', 'rate', 'count', 'dt', 'gains']
    res = call_service(executor, desc, DescribeParameters.Request(names=names))
    d = {x.name: x for x in res.descriptors}
    assert d['mode'].additional_constraints == 'one of: fast, slow'
    assert 'one of: fast, slow' in d['mode'].description
    rng = d['rate'].floating_point_range[0]
    assert (rng.from_value, rng.to_value) == (0.1, 1000.0)
    assert (d['count'].integer_range[0].from_value, d['count'].integer_range[0].to_value) == (1, 5)
    assert d['dt'].read_only and 'start-up only' in d['dt'].additional_constraints
    assert 'exactly 3 elements' in d['gains'].additional_constraints

    def pv(v):
        if isinstance(v, str):
            return ParameterValue(type=ParameterType.PARAMETER_STRING, string_value=v)
        if isinstance(v, int):
            return ParameterValue(type=ParameterType.PARAMETER_INTEGER, integer_value=v)
        if isinstance(v, list):
            return ParameterValue(type=ParameterType.PARAMETER_DOUBLE_ARRAY, double_array_value=v)
        return ParameterValue(type=ParameterType.PARAMETER_DOUBLE, double_value=v)

    atomic = client_node.create_client(SetParametersAtomically, 'common_target/set_parameters_atomically')
    one = client_node.create_client(SetParameters, 'common_target/set_parameters')

    def set_atomic(**kv):
        params = [ParamMsg(name=k, value=pv(v)) for k, v in kv.items()]
        req = SetParametersAtomically.Request(parameters=params)
        return call_service(executor, atomic, req).result

    r = set_atomic(mode='slow', count=9)              # count out of range: nothing changes
    assert not r.successful and 'count' in r.reason
    assert node.get_parameter('mode').value == 'fast' and seen == []
    r = set_atomic(mode='medium')
    assert not r.successful and "unknown mode 'medium'" in r.reason
    r = set_atomic(rate=900.0, count=4)               # the cross-field hook
    assert not r.successful and 'count x rate' in r.reason
    r = set_atomic(gains=[1.0, 2.0])
    assert not r.successful and 'exactly 3' in r.reason
    req = SetParameters.Request(parameters=[ParamMsg(name='dt', value=pv(0.002))])
    res = call_service(executor, one, req)
    assert not res.results[0].successful and 'read-only' in res.results[0].reason
    r = set_atomic(mode='slow', rate=20.0)
    assert r.successful and node.get_parameter('mode').value == 'slow'
    assert spin_until(executor, lambda: bool(seen), 2.0) and seen[-1] == {'mode': 'slow', 'rate': 20.0}


@pytest.mark.ros
@pytest.mark.parametrize('exe', [('ehss_plant', 'plant'), ('ehss_controller', 'controller')])
def test_nodes_exit_2_with_file_and_line_for_a_broken_params_file(exe, tmp_path: Path):
    bad = tmp_path / 'broken.yaml'
    bad.write_text('/**:\n  ros__parameters:\n    mode: lockstep\n    theta: [1.0, 2.0\n    seed: 3\n')
    proc = start_executable(*exe, ['--ros-args', '--params-file', str(bad)], lifetime=60.0)
    rc = proc.wait(40.0)
    proc.stop()
    out = proc.output()
    assert rc == 2, out
    assert f'{bad}:5:' in out and 'Traceback' not in out
    # a value of the wrong type names the parameter and the fix
    typed = tmp_path / 'typed.yaml'
    node = 'ehss_plant' if exe[0] == 'ehss_plant' else 'ehss_controller'
    name = 'B' if node == 'ehss_plant' else 'bumpless_tau'
    typed.write_text(f'/**/{node}:\n  ros__parameters:\n    {name}: 1\n')
    proc = start_executable(*exe, ['--ros-args', '--params-file', str(typed)], lifetime=60.0)
    rc = proc.wait(40.0)
    proc.stop()
    out = proc.output()
    assert rc == 2 and f'{name} must be of type double' in out and 'Traceback' not in out, out


@pytest.mark.ros
def test_overrides_that_do_nothing_are_warned_and_the_controller_describes_its_choices(ros_context,
                                                                                        tmp_path: Path):
    """A misspelt -p name and a params file whose section names another node (``ehss_plant:`` is
    ``/ehss_plant``, not ``/ehss/ehss_plant``) used to be ignored without a word: each node now warns
    (closest names; the section that would match) and runs. ``controller`` lists its choices in the
    descriptor that ``ros2 param describe`` shows."""
    from rcl_interfaces.srv import DescribeParameters
    from rclpy.node import Node

    from ehss_controller.param_specs import LAW_CHOICES
    context, executor = ros_context
    procs = {}
    empty = tmp_path / 'empty.yaml'
    empty.write_text('')
    cases = {'plant': ('ehss_plant', 'sed', 'seed', ['-p', 'mode:=lockstep', '--params-file', str(empty)]),
             'controller': ('ehss_controller', 'controler', 'controller', [])}
    for exe, (pkg, typo, _good, extra) in cases.items():
        wrong = tmp_path / f'{exe}_wrong_section.yaml'
        wrong.write_text(f'{pkg}:\n  ros__parameters:\n    dt: 0.002\n')
        procs[exe] = start_executable(pkg, exe, ['--ros-args', '-r', '__ns:=/warned', '--params-file',
                                                 str(wrong), '-p', f'{typo}:=3', *extra], lifetime=90)
    try:
        probe = Node('describe_probe', namespace='/warned', context=context)
        executor.add_node(probe)
        desc = probe.create_client(DescribeParameters, 'ehss_controller/describe_parameters')
        res = call_service(executor, desc, DescribeParameters.Request(names=['controller']), timeout=60)
        assert res.descriptors[0].additional_constraints == 'one of: ' + ', '.join(LAW_CHOICES)
        assert {'backstepping', 'smc', 'pid'} <= set(LAW_CHOICES)
        for p in procs.values():
            assert spin_until(executor, lambda p=p: 'none of its parameters applies' in p.output(), 30), \
                p.output()[-2000:]
    finally:
        rcs = {exe: p.stop() for exe, p in procs.items()}
    for exe, p in procs.items():
        _pkg, typo, good, _extra = cases[exe]
        out = p.output()
        assert rcs[exe] == 0, out[-2000:]
        assert f"parameter override '{typo}' is not a parameter of /warned/" in out and good in out, out
        assert '"/**/ehss_' in out and '(sections: ehss_' in out, out
    assert f'params file {empty} sets no parameters' in procs['plant'].output()


@pytest.mark.ros
def test_shipped_params_files_are_the_tables_and_scoped_to_their_node():
    from ehss_controller.param_specs import TABLE as CONTROLLER
    from ehss_plant.param_specs import TABLE as PLANT
    for pkg, node, table in (('ehss_plant', 'ehss_plant', PLANT), ('ehss_controller', 'ehss_controller',
                                                                     CONTROLLER)):
        f = INSTALL / pkg / 'share' / pkg / 'config' / f'{pkg.split("_")[1]}.yaml'
        data = yaml.safe_load(f.read_text())
        assert list(data) == [f'/**/{node}'], f
        flat: dict = {}
        for k, v in data[f'/**/{node}']['ros__parameters'].items():
            if isinstance(v, dict):
                flat.update({f'{k}.{g}': x for g, x in v.items()})
            else:
                flat[k] = v
        assert flat == table.defaults(), f'{f} is stale: regenerate it from {pkg}.param_specs.TABLE.yaml()'


@pytest.mark.ros
def test_wait_set_and_raw_publish(ros_context):
    from rclpy.node import Node
    from rclpy.serialization import deserialize_message, serialize_message

    from ehss_common.qos import lab_qos
    from ehss_common.rcl import RawPublisher, WaitSet, take, take_all
    from ehss_msgs.msg import ValveCommand

    context, executor = ros_context
    node = Node('common_ws', namespace='/ehss_common_test', context=context)
    pub = node.create_publisher(ValveCommand, 'ws_topic', lab_qos(depth=10))
    sub = node.create_subscription(ValveCommand, 'ws_topic', lambda m: None, lab_qos(depth=10), raw=True)
    executor.add_node(node)
    assert spin_until(executor, lambda: pub.get_subscription_count() > 0, 10.0)
    with WaitSet(context, subscriptions=[sub]) as ws, RawPublisher(pub) as raw:
        assert ws.wait(0) == ([], [], [])
        t0 = time.monotonic()
        assert ws.wait(50_000_000) == ([], [], []) and time.monotonic() - t0 >= 0.04  # times out
        raw.publish(serialize_message(ValveCommand(step=7, current=0.25)))
        assert ws.wait(2_000_000_000)[0] == [0]
        got = take(sub)
        assert isinstance(got, bytes) and deserialize_message(got, ValveCommand).step == 7
        for k in range(3):
            raw.publish(serialize_message(ValveCommand(step=k)))
        assert spin_until(executor, lambda: ws.wait(0)[0] == [0], 2.0)
        deadline = time.monotonic() + 2.0
        msgs: list = []
        while len(msgs) < 3 and time.monotonic() < deadline:
            msgs += take_all(sub)
        assert [deserialize_message(b, ValveCommand).step for b in msgs] == [0, 1, 2]
        assert raw.subscription_count() == 1


def test_publisher_watch_reports_a_second_publisher_once_and_when_it_is_gone(ros_context):
    """PublisherWatch (plant and controller): a second node publishing the watched topic is found, counted
    once however often it is checked, and its going away is seen."""
    from rclpy.node import Node

    from ehss_common.graph import PublisherWatch
    from ehss_msgs.msg import ValveCommand

    context, executor = ros_context
    node = Node('watch_me', namespace='/ehss_watch_test', context=context)
    other = Node('intruder', namespace='/ehss_watch_test', context=context)
    try:
        pub = node.create_publisher(ValveCommand, 'valve_command', 10)
        watch = PublisherWatch(node, [pub], 'a second controller?')
        assert watch.check() == {} and watch.conflicts == 0
        intruder = other.create_publisher(ValveCommand, 'valve_command', 10)
        assert spin_until(executor, lambda: watch.check() != {}, 10.0)
        assert watch.check() == {'/ehss_watch_test/valve_command': 1} and watch.conflicts == 1
        assert PublisherWatch.describe(watch.found) == ('1 other publisher(s) of '
                                                        '/ehss_watch_test/valve_command')
        other.destroy_publisher(intruder)
        assert spin_until(executor, lambda: watch.check() == {}, 10.0)
        assert watch.conflicts == 1 and watch.found == {}
    finally:
        other.destroy_node()
        node.destroy_node()


def test_set_niceness_reaches_the_session_group_only_of_a_session_leader():
    """realtime.set_niceness: every thread's nice, and the autogroup's nice when the process leads its own
    session (as the lab starts its processes) -- with autogroup, nice alone orders only one session's
    threads; a process in someone else's session (a terminal's) leaves that session's group alone."""
    import os
    import subprocess

    from ehss_common.realtime import autogroup_enabled, set_niceness

    def group(pid: int) -> str:
        with open(f'/proc/{pid}/autogroup') as f:
            return f.read().strip()

    leader = subprocess.Popen(['sleep', '30'], start_new_session=True)
    member = subprocess.Popen(['sleep', '30'])          # in this test's session
    ours = group(os.getpid())
    try:
        done, refused = set_niceness(7, leader.pid)
        assert refused == [] and os.getpriority(os.PRIO_PROCESS, leader.pid) == 7
        if autogroup_enabled():
            assert group(leader.pid).endswith('nice 7') and 'session group nice 7' in done
        done, refused = set_niceness(3, member.pid)
        assert refused == [] and os.getpriority(os.PRIO_PROCESS, member.pid) == 3
        assert 'session group' not in done and group(os.getpid()) == ours  # the shared group untouched
    finally:
        for p in (leader, member):
            p.kill()
            p.wait()

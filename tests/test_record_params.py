"""The recorder's and the replay node's parameters (tables in ``ehss_record.param_specs``) as ROS tools
see them: descriptors served by the running executables' parameter services, refused changes with a
reason, bad start-up values -> exit 2 with one line on stderr; the docs' tables are the code's."""

from __future__ import annotations

import signal
import subprocess
from pathlib import Path

import pytest

from ehss_lab.runtime import ros_env
from ehss_record.param_specs import RECORDER, REPLAY
from rosutil import ROOT, call_service, executable_path, param_msg, start_executable

NS = '/ehss_params_test'


def _served_descriptors(executor, node, target: str, names: list[str]) -> dict:
    from rcl_interfaces.srv import DescribeParameters, ListParameters

    listed = call_service(executor, node.create_client(ListParameters, f'{NS}/{target}/list_parameters'),
                          ListParameters.Request(), timeout=30).result.names
    rclpy_own = {'use_sim_time', 'start_type_description_service'}  # declared by rclpy itself
    assert set(names) <= set(listed) and set(listed) - set(names) <= rclpy_own, listed
    res = call_service(executor, node.create_client(DescribeParameters, f'{NS}/{target}/describe_parameters'),
                       DescribeParameters.Request(names=names), timeout=30)
    return {d.name: d for d in res.descriptors}


def _check_against_table(served: dict, table) -> None:
    """Every served descriptor carries the table's description, constraints, read-only flag and range."""
    for spec in table:
        d = served[spec.name]
        assert d.description == spec.full_description(), spec.name
        assert d.additional_constraints == spec.constraints(), spec.name
        assert d.read_only == spec.read_only, spec.name
        if spec.lo is not None and not spec.is_array:
            rng = (d.floating_point_range or d.integer_range)[0]
            assert (rng.from_value, rng.to_value) == (spec.lo, spec.hi), spec.name


def _set(executor, client, name: str, value):
    from rcl_interfaces.srv import SetParameters

    return call_service(executor, client, SetParameters.Request(parameters=[param_msg(name, value)]),
                        timeout=30).results[0]


@pytest.mark.ros
def test_running_recorder_and_replay_describe_their_parameters_and_refuse_changes_with_a_reason(
        ros_context, tmp_bag_dir: Path) -> None:
    """What `ros2 param describe` / `ros2 param set` show on the running executables: ranges, choices and
    read-only flags from the tables; a read-only, out-of-range or cross-field-refused change comes back
    with a reason and changes nothing; the one run-time parameter (drain_period) is accepted."""
    from rcl_interfaces.srv import GetParameters, SetParameters
    from rclpy.node import Node
    from rclpy.parameter import parameter_value_to_python

    from ehss_msgs.msg import ValveCommand
    from ehss_record.bag import BagWriter

    bag = tmp_bag_dir / 'one'
    with BagWriter(bag, {'/x/valve_command': ('ehss_msgs/msg/ValveCommand', None)}) as w:
        for k in range(5):
            w.write('/x/valve_command', ValveCommand(step=k), k * 1_000_000)
    rec = start_executable('ehss_record', 'recorder', [
        '--ros-args', '-r', f'__ns:={NS}', '-p', f'output:={tmp_bag_dir / "rec"}', '-p', 'queue_depth:=50'],
        lifetime=120)
    rep = start_executable('ehss_record', 'replay', [
        '--ros-args', '-r', f'__ns:={NS}', '-p', f'bag:={bag}', '-p', 'wait_for_subscribers:=5',
        '-p', 'wait_timeout:=90.0'], lifetime=120)  # waits for subscribers that never come: stays up
    context, executor = ros_context
    node = Node('params_client', namespace=NS, context=context)
    executor.add_node(node)
    try:
        served = _served_descriptors(executor, node, 'ehss_recorder', list(RECORDER.names()))
        _check_against_table(served, RECORDER)
        assert served['compression'].additional_constraints.startswith('one of: zstd, lz4, none')
        assert served['executor'].additional_constraints.startswith('one of: drain, events, single')
        q = served['queue_depth'].integer_range[0]
        assert (q.from_value, q.to_value) == (1, 1_000_000) and served['queue_depth'].read_only
        dp = served['drain_period'].floating_point_range[0]
        assert (dp.from_value, dp.to_value) == (0.001, 1.0) and not served['drain_period'].read_only
        served = _served_descriptors(executor, node, 'ehss_replay', list(REPLAY.names()))
        _check_against_table(served, REPLAY)
        assert all(d.read_only for d in served.values())
        assert served['rate'].floating_point_range[0].from_value == 0.001

        rec_set = node.create_client(SetParameters, f'{NS}/ehss_recorder/set_parameters')
        r = _set(executor, rec_set, 'chunk_size', 4096)
        assert not r.successful and 'read-only' in r.reason, r.reason
        r = _set(executor, rec_set, 'drain_period', 5.0)
        assert not r.successful and 'out of range' in r.reason, r.reason
        r = _set(executor, rec_set, 'drain_period', 0.1)  # 100 messages per period > queue_depth 50
        assert not r.successful and 'queue_depth 50 cannot hold the 100 messages' in r.reason, r.reason
        r = _set(executor, rec_set, 'drain_period', 0.04)
        assert r.successful, r.reason
        r = _set(executor, node.create_client(SetParameters, f'{NS}/ehss_replay/set_parameters'), 'rate', 2.0)
        assert not r.successful and 'read-only' in r.reason, r.reason
        got = call_service(executor, node.create_client(GetParameters, f'{NS}/ehss_recorder/get_parameters'),
                           GetParameters.Request(names=['drain_period', 'chunk_size']), timeout=30).values
        assert [parameter_value_to_python(v) for v in got] == [0.04, 1 << 20]
        for p in (rec, rep):
            assert p.poll() is None, p.output()[-2000:]
            p.send_signal(signal.SIGINT)
        # the replay never starts (it waits for 5 subscribers), so the recorder saw nothing: it says so
        # and exits EXIT_NOTHING_RECORDED (docs/reliability.md), not 0
        from ehss_record.recorder_node import EXIT_NOTHING_RECORDED
        assert rec.wait(30) == EXIT_NOTHING_RECORDED and '{"recorder":' in rec.output(), rec.output()[-2000:]
        assert 'recorded no messages' in rec.output(), rec.output()[-2000:]
        assert rep.wait(30) == 0 and '{"replay":' in rep.output(), rep.output()[-2000:]
    finally:
        rec.stop()
        rep.stop()


#: (executable, parameter, the reason on stderr): type, range, choice, cross-field, check, file system
BAD_STARTUP = [
    ('recorder', 'compression:=bogus', "unknown compression 'bogus'; expected one of: zstd, lz4, none"),
    ('recorder', 'chunk_size:=abc', 'chunk_size must be of type integer'),
    ('recorder', 'drain_period:=5.0', 'drain_period: Parameter drain_period out of range'),
    ('recorder', 'queue_depth:=10', 'queue_depth 10 cannot hold the 20 messages a 1000 Hz topic'),
    ('recorder', "topics:=['']", 'topics is empty and all_topics is false: nothing to record'),
    ('recorder', 'output:=/etc/hostname/bag', 'Not a directory'),
    ('replay', 'loop:=true', 'bag is required (-p bag:=PATH)'),
    ('replay', 'bag:=/nonexistent/bag', 'no bag at /nonexistent/bag'),
    ('replay', 'rate:=0.0', 'rate: Parameter rate out of range'),
]


@pytest.mark.ros
def test_bad_startup_values_exit_2_with_one_line_on_stderr(tmp_path: Path) -> None:
    """Every case started together; each exits 2, prints exactly one line on stderr (`<node>: <reason>`,
    no traceback, no log noise) and no summary on stdout."""
    env = ros_env(log_dir=tmp_path / 'ros')
    procs = [(exe, arg, why, subprocess.Popen(
        [str(executable_path('ehss_record', exe)), '--ros-args', '-r', f'__ns:={NS}', '-p', arg], env=env,
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)) for exe, arg, why in BAD_STARTUP]
    try:
        for exe, arg, why, p in procs:
            out, err = p.communicate(timeout=90)
            name = {'recorder': 'ehss_recorder', 'replay': 'ehss_replay'}[exe]
            lines = err.strip().splitlines()
            assert p.returncode == 2 and len(lines) == 1, (arg, p.returncode, err)
            assert lines[0].startswith(f'{name}: ') and why in lines[0], (arg, lines)
            assert '{"recorder"' not in out and '{"replay"' not in out, (arg, out)
    finally:
        for *_x, p in procs:
            if p.poll() is None:
                p.kill()
                p.communicate()


def test_docs_show_the_parameter_tables() -> None:
    """docs/recording.md holds both tables as the code prints them (regenerate with TABLE.markdown())."""
    text = (ROOT / 'docs' / 'recording.md').read_text()
    assert RECORDER.markdown() in text, 'docs/recording.md: recorder table is stale'
    assert REPLAY.markdown() in text, 'docs/recording.md: replay table is stale'

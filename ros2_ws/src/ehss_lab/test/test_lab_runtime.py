"""ehss_lab.runtime: containment environment, domain reservation (real lock files, a real second
process), managed processes (real children and signals), the env script lines, the machine."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
from pathlib import Path

import pytest

from ehss_lab import runtime

# a child that says it is up, then sleeps; with IGNORE it ignores SIGINT and SIGTERM
SLEEPER = '''
import signal, sys, time
if sys.argv[1] == 'IGNORE':
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.signal(signal.SIGTERM, signal.SIG_IGN)
print('up', flush=True)
time.sleep(float(sys.argv[2]))
print('slept', flush=True)
'''


def test_ros_env_forces_containment_over_a_hostile_parent(tmp_path: Path) -> None:
    hostile = {**dict.fromkeys(runtime.CONTAINMENT_ENV, 'hostile'), 'KEEP': 'me'}
    env = runtime.ros_env({'EXTRA': '1'}, log_dir=tmp_path / 'ros', base=hostile)
    assert env['ROS_AUTOMATIC_DISCOVERY_RANGE'] == 'LOCALHOST' and env['ROS_LOCALHOST_ONLY'] == '1'
    assert env['RMW_FASTRTPS_PUBLICATION_MODE'] == 'SYNCHRONOUS'
    assert env['RMW_IMPLEMENTATION'] == 'rmw_fastrtps_cpp'
    assert env['KEEP'] == 'me' and env['EXTRA'] == '1' and env['PYTHONUNBUFFERED'] == '1'
    assert env['ROS_LOG_DIR'] == str(tmp_path / 'ros')
    assert set(hostile.values()) == {'hostile', 'me'}  # the base is not modified
    d = dict(hostile)
    assert runtime.apply_containment(d) is d and d['ROS_AUTOMATIC_DISCOVERY_RANGE'] == 'LOCALHOST'


def test_env_script_lines_are_the_containment_list_and_a_default_domain_outside_the_reserved_range() -> None:
    lines = runtime.env_script_lines('/some/checkout')
    for k, v in runtime.CONTAINMENT_ENV.items():
        assert f'export {k}={v}' in lines
    dom = runtime.env_script_domain('/some/checkout')
    assert dom in runtime.ENV_SCRIPT_DOMAIN_RANGE and dom not in runtime.DOMAIN_RANGE
    assert f'export ROS_DOMAIN_ID="${{ROS_DOMAIN_ID:-{dom}}}"' in lines
    assert f'export {runtime.ENV_SCRIPT_DOMAIN_VAR}={dom}' in lines
    assert runtime.env_script_lines('/some/checkout') == lines  # stable
    assert not set(runtime.ENV_SCRIPT_DOMAIN_RANGE) & set(runtime.DOMAIN_RANGE)
    assert max(runtime.DOMAIN_RANGE) <= runtime.MAX_DOMAIN_ID
    # the command line the set-up runs prints exactly these lines
    src = Path(runtime.__file__).resolve().parents[1]
    cmd = [sys.executable, '-m', 'ehss_lab.runtime', '--print-env', '--root', '/some/checkout']
    out = subprocess.run(cmd, env=dict(os.environ, PYTHONPATH=str(src)), capture_output=True, text=True,
                         timeout=60, check=True)
    assert out.stdout.splitlines() == lines


def test_reserve_domain_skips_ids_held_in_this_and_another_process(tmp_path: Path) -> None:
    ids = [150, 151, 152]
    a = runtime.reserve_domain(ids, tmp_path, start=0)
    b = runtime.reserve_domain(ids, tmp_path, start=0)
    assert (a.domain_id, b.domain_id) == (150, 151) and a.held
    # another process holds 152 (the same function, for real, in a child)
    code = ('import sys, time; from ehss_lab import runtime; '
            f'l = runtime.reserve_domain([152], {str(tmp_path)!r}); print(l.domain_id, flush=True); '
            'sys.stdin.readline()')
    src = Path(runtime.__file__).resolve().parents[1]
    child = subprocess.Popen([sys.executable, '-c', code], stdin=subprocess.PIPE, stdout=subprocess.PIPE,
                             text=True, env=dict(os.environ, PYTHONPATH=str(src)))
    try:
        assert child.stdout.readline().strip() == '152'
        with pytest.raises(RuntimeError, match='no free ROS_DOMAIN_ID in 150..152'):
            runtime.reserve_domain(ids, tmp_path, start=0)
        a.release()
        assert not a.held
        with runtime.reserve_domain(ids, tmp_path, start=2) as c:  # 152 held elsewhere -> wraps to 150
            assert c.domain_id == 150
    finally:
        child.stdin.close()
        child.wait(30)
    with runtime.reserve_domain(ids, tmp_path, start=2) as d:  # the child exited: its lock is gone
        assert d.domain_id == 152
    b.release()


def test_use_run_domain_inherits_honours_an_explicit_id_and_reserves_otherwise(tmp_path: Path) -> None:
    # nothing set: reserve, and mark the lease for children
    env: dict[str, str] = {}
    ch = runtime.use_run_domain(env, lock_dir=tmp_path)
    assert ch.source == 'reserved' and ch.lease.held and ch.domain_id in runtime.DOMAIN_RANGE
    assert env['ROS_DOMAIN_ID'] == env[runtime.LEASE_VAR] == str(ch.domain_id)
    # a child of that run inherits it (no second lock)
    child_env = dict(env)
    inh = runtime.use_run_domain(child_env, lock_dir=tmp_path)
    assert (inh.source, inh.domain_id, inh.lease) == ('inherited', ch.domain_id, None)
    ch.lease.release()
    # the env script's default is not the user's choice: reserve
    env = {'ROS_DOMAIN_ID': '68', runtime.ENV_SCRIPT_DOMAIN_VAR: '68'}
    got = runtime.use_run_domain(env, lock_dir=tmp_path)
    assert got.source == 'reserved' and env['ROS_DOMAIN_ID'] == str(got.domain_id) != '68'
    got.lease.release()
    # an id the user exported is honoured by tools ...
    env = {'ROS_DOMAIN_ID': '42', runtime.ENV_SCRIPT_DOMAIN_VAR: '68'}
    assert runtime.use_run_domain(env, lock_dir=tmp_path).source == 'explicit'
    assert env['ROS_DOMAIN_ID'] == '42'
    # ... but not by a test session
    got = runtime.use_run_domain(env, honour_explicit=False, lock_dir=tmp_path)
    assert got.source == 'reserved' and env['ROS_DOMAIN_ID'] != '42'
    got.lease.release()
    for bad, why in (('abc', 'not an integer'), ('233', 'outside 0..232'), ('-1', 'outside')):
        with pytest.raises(ValueError, match=why):
            runtime.use_run_domain({'ROS_DOMAIN_ID': bad}, lock_dir=tmp_path)


def _sleeper(tmp_path: Path, mode: str, seconds: float, **kw) -> runtime.ManagedProcess:
    return runtime.ManagedProcess([sys.executable, '-c', SLEEPER, mode, str(seconds)], runtime.ros_env(),
                                  tmp_path / f'{mode}.log', name='sleeper', **kw)


def _wait_up(p: runtime.ManagedProcess) -> None:
    for _ in range(600):
        if 'up' in p.output() or not p.alive():
            return
        p.wait(0.05)


def test_managed_process_stops_with_sigint_and_escalates_to_sigkill(tmp_path: Path) -> None:
    p = _sleeper(tmp_path, 'NORMAL', 60)
    _wait_up(p)
    assert p.alive() and p.name == 'sleeper' and p.pid > 0
    assert p.stop(grace=20) == -signal.SIGINT  # KeyboardInterrupt -> dies by SIGINT
    assert 'up' in p.output() and 'slept' not in p.output() and not p.alive()
    assert p.stop() == -signal.SIGINT  # idempotent
    q = _sleeper(tmp_path, 'IGNORE', 60)
    _wait_up(q)
    assert q.stop(grace=0.5) == -signal.SIGKILL  # ignores SIGINT and SIGTERM
    # the child's environment is the contained one
    hostile = dict.fromkeys(runtime.CONTAINMENT_ENV, '0')
    r = runtime.ManagedProcess([sys.executable, '-c', 'import os; print(os.environ["ROS_LOCALHOST_ONLY"], '
                                'os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"])'],
                               runtime.ros_env(base=hostile), tmp_path / 'env.log')
    assert r.wait(60) == 0 and r.stop() == 0
    assert r.output().split() == ['1', 'LOCALHOST']


def test_managed_process_lifetime_kills_a_hung_child(tmp_path: Path) -> None:
    p = _sleeper(tmp_path, 'IGNORE', 60, lifetime=1.0)
    assert p.wait(60) == -signal.SIGKILL and p.killed_by_watchdog
    assert p.stop() == -signal.SIGKILL
    q = _sleeper(tmp_path, 'NORMAL', 0.0, lifetime=60.0)
    assert q.wait(60) == 0 and not q.killed_by_watchdog and q.stop() == 0
    assert q.output().split() == ['up', 'slept']


def test_managed_process_restores_sigint_when_the_parent_ignores_it(tmp_path: Path) -> None:
    """A shell's background job ignores SIGINT and its children inherit that: the wrapper gives the
    child SIGINT back, so stop() ends it with SIGINT, not with the SIGKILL after the grace periods."""
    old = signal.signal(signal.SIGINT, signal.SIG_IGN)
    try:
        p = _sleeper(tmp_path, 'NORMAL', 60)
    finally:
        signal.signal(signal.SIGINT, old)
    _wait_up(p)
    assert p.stop(grace=20) == -signal.SIGINT


def test_installed_executables_and_the_machine_description() -> None:
    root = runtime.repo_root()
    assert (root / 'ros2_ws' / 'src' / 'ehss_lab' / 'package.xml').is_file()
    assert runtime.executable_path('ehss_plant', 'plant') == \
        root / 'ros2_ws' / 'install' / 'ehss_plant' / 'lib' / 'ehss_plant' / 'plant'
    with pytest.raises(RuntimeError, match='run tools/setup.sh'):
        runtime.executable('ehss_plant', 'no_such_executable')
    m = runtime.machine(loadavg_at_start=(1.0, 2.0, 3.0))
    import numpy
    assert m['cpus'] == os.cpu_count() and m['numpy'] == numpy.__version__
    assert m['python'] == '.'.join(map(str, sys.version_info[:3]))
    assert m['loadavg_at_start'] == [1.0, 2.0, 3.0] and len(m['loadavg_at_end']) == 3
    assert m['cpu'] and {'node', 'platform', 'rmw', 'ros_domain_id', 'numba', 'scipy', 'rclpy'} <= set(m)


def test_fast_dds_profile_is_pinned_and_can_be_chosen(tmp_path: Path) -> None:
    shipped = runtime.default_fastdds_profile()
    assert shipped.is_file() and shipped.name == runtime.PROFILE_NAME
    env = runtime.apply_containment({runtime.FASTDDS_PROFILE_VAR: '/somewhere/else.xml'})
    assert env[runtime.FASTDDS_PROFILE_VAR] == str(shipped)          # pinned over a stray variable
    env = runtime.apply_containment({runtime.PROFILE_CHOICE_VAR: 'none', runtime.FASTDDS_PROFILE_VAR: 'x'})
    assert runtime.FASTDDS_PROFILE_VAR not in env                    # none: Fast DDS's defaults
    mine = tmp_path / 'mine.xml'
    mine.write_text('<dds/>')
    env = runtime.apply_containment({runtime.PROFILE_CHOICE_VAR: str(mine)})
    assert env[runtime.FASTDDS_PROFILE_VAR] == str(mine.resolve())
    with pytest.raises(ValueError, match='not a file'):
        runtime.apply_containment({runtime.PROFILE_CHOICE_VAR: str(tmp_path / 'missing.xml')})
    child = runtime.ros_env({runtime.PROFILE_CHOICE_VAR: 'none'}, base={})
    assert runtime.FASTDDS_PROFILE_VAR not in child                  # a per-child choice wins
    assert any(runtime.FASTDDS_PROFILE_VAR in line for line in runtime.env_script_lines(tmp_path))

"""Containment: DDS discovery never leaves this machine.

Static part (grep over tools/, tests/, the lab runtime, ehss-env.sh, .ci/run and the packages' default
configs): every file that sets a discovery variable sets it to localhost, nothing names static peers or a
DDS profile that could add remote locators, the env script holds exactly the runtime's containment lines,
every script that starts ROS processes or calls ``rclpy.init`` keeps discovery on localhost (itself,
through ``ehss_lab.runtime``, or through the env script that ``tools/ehss`` sources), and the CI entry
point reaches the suite only through ``tools/ehss``. Runtime part: the environment of a started
node (``/proc/PID/environ``), also when the parent environment asks for subnet discovery.
"""
from __future__ import annotations

import os
import re
import subprocess
import time
from pathlib import Path

import pytest

from ehss_lab import runtime
from rosutil import ROOT, ros_env, start_executable

SCAN = [ROOT / 'tools', ROOT / 'benchmarks', ROOT / 'studies', ROOT / 'tests',
        ROOT / 'ros2_ws' / 'src' / 'ehss_lab', ROOT / 'ehss-env.sh', ROOT / '.ci' / 'run']
CONFIGS = sorted((ROOT / 'ros2_ws' / 'src').glob('*/config/*'))
TEXT_SUFFIXES = {'', '.py', '.sh', '.bash', '.yaml', '.yml', '.xml', '.toml', '.cfg', '.json', '.md'}


def _files() -> list[Path]:
    out: list[Path] = []
    for p in SCAN:
        if p.is_file():
            out.append(p)
            continue
        for f in p.rglob('*'):
            if f.is_file() and f.suffix in TEXT_SUFFIXES and '__pycache__' not in f.parts:
                out.append(f)
    return out + [c for c in CONFIGS if c.is_file()]


def _read(f: Path) -> str:
    try:
        return f.read_text()
    except UnicodeDecodeError:
        return ''


#: an assignment of a discovery variable: shell VAR=v, Python VAR='v', 'VAR': 'v', env['VAR'] = 'v'
ASSIGN = re.compile(r"""(ROS_AUTOMATIC_DISCOVERY_RANGE|ROS_LOCALHOST_ONLY)['"]?\]?\s*(?:=|:)\s*"""
                    r"""['"]?([A-Za-z0-9_]+)""")
THIS = Path(__file__).resolve()


def test_every_discovery_setting_is_localhost() -> None:
    seen = 0
    for f in _files():
        if f.resolve() == THIS:
            continue
        for var, value in ASSIGN.findall(_read(f)):
            seen += 1
            ok = value == 'LOCALHOST' if var == 'ROS_AUTOMATIC_DISCOVERY_RANGE' else value == '1'
            assert ok, f'{f.relative_to(ROOT)} sets {var}={value}'
    assert seen >= 4  # the env script and the runtime's CONTAINMENT_ENV, each both variables


PROFILE = ROOT / 'ros2_ws' / 'src' / 'ehss_lab' / 'config' / 'fastdds_profile.xml'


def test_no_static_peers_and_only_the_labs_dds_profile() -> None:
    """Nothing names static peers or a discovery server; the one DDS profile is the lab's own
    (ehss_lab/config/fastdds_profile.xml), pinned in one place (ehss_lab.runtime; the launch file for a ROS
    installation), and it adds no locator, peer or interface: discovery stays where the ROS variables put
    it."""
    bad = re.compile(r'ROS_STATIC_PEERS\s*=|FASTRTPS_DEFAULT_PROFILES_FILE|CYCLONEDDS_URI|initialPeersList|'
                     r'<peer>|ROS_DISCOVERY_SERVER')
    pinned = re.compile(r"""FASTDDS_DEFAULT_PROFILES_FILE['"]?\s*[,=:)]""")
    allowed = {ROOT / 'ros2_ws' / 'src' / 'ehss_lab' / 'ehss_lab' / 'runtime.py',
               ROOT / 'ros2_ws' / 'src' / 'ehss_lab' / 'launch' / 'hil.launch.py', ROOT / 'ehss-env.sh'}
    for f in _files():
        if f.resolve() == THIS:
            continue
        text = _read(f)
        m = bad.search(text)
        assert m is None, f'{f.relative_to(ROOT)} configures DDS peers/profiles: {m.group(0)!r}'
        if f.suffix != '.md' and f.resolve() not in allowed:
            m = pinned.search(text)
            assert m is None, f'{f.relative_to(ROOT)} sets the Fast DDS profile outside ehss_lab.runtime'
    assert not list(ROOT.glob('*.xml'))
    assert sorted((ROOT / 'ros2_ws' / 'src').rglob('*profile*.xml')) == [PROFILE]
    xml = _read(PROFILE)
    for tag in ('Locator', 'locator', 'peer', 'interfaceWhiteList', 'interfaces', 'discovery_config',
                'discoveryProtocol', 'domainId', 'address'):
        assert f'<{tag}' not in xml, f'{PROFILE.name} sets <{tag}>: it may widen discovery'
    assert runtime.fastdds_profile({}) == PROFILE.resolve()


def test_env_script_and_ci_path_keep_discovery_local() -> None:
    env = _read(ROOT / 'ehss-env.sh')
    assert re.search(r'^export ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST$', env, re.M)
    assert re.search(r'^export ROS_LOCALHOST_ONLY=1$', env, re.M)
    assert re.search(r'^export RMW_FASTRTPS_PUBLICATION_MODE=SYNCHRONOUS$', env, re.M)
    # one list of variables: the env script holds the runtime's lines, in order, as one block
    lines = runtime.env_script_lines(ROOT)
    assert '\n'.join(lines) in env, 'ehss-env.sh is not generated from ehss_lab.runtime (run tools/setup.sh)'
    m = re.search(r'ROS_DOMAIN_ID="\$\{ROS_DOMAIN_ID:-(\d+)\}"', env)
    # an interactive shell's default id never collides with the ids runs reserve
    assert m and int(m.group(1)) in runtime.ENV_SCRIPT_DOMAIN_RANGE
    assert int(m.group(1)) not in runtime.DOMAIN_RANGE
    # .ci/run -> tools/ehss test -> (sources ehss-env.sh) -> main.py: no way around the env script
    ci = _read(ROOT / '.ci' / 'run')
    assert re.search(r'^exec tools/ehss test$', ci, re.M)
    ehss = _read(ROOT / 'tools' / 'ehss')
    i_src = ehss.find('. "$ROOT/ehss-env.sh"')
    i_exec = ehss.find('exec python "$ROOT/tools/ehss_cli/main.py"')
    assert 0 <= i_src < i_exec
    setup = _read(ROOT / 'tools' / 'setup.sh')  # writes the env script from the runtime
    assert '-m ehss_lab.runtime --print-env' in setup and '$CONTAINMENT_LINES' in setup


ROS_USE = re.compile(r'rclpy\.init\(|subprocess\.(Popen|run|call|check_call|check_output)\(|'
                     r"start_executable\(|'lib' / |/ 'lib' /|lib/ehss_|ManagedProcess\(|executable\(|"
                     r'run_episode\(|Orchestrator\(')
ROS_WORDS = ('rclpy', 'ros2_ws', 'INSTALL', 'ehss_lab')


def test_every_ros_script_keeps_discovery_local() -> None:
    """A script under tools/, benchmarks/ or studies/ that starts ROS (rclpy.init or a node executable) sets
    the containment variables itself or through ``ehss_lab.runtime``, or is a CLI module that runs only
    under tools/ehss (which sources ehss-env.sh)."""
    checked = []
    lab = ROOT / 'ros2_ws' / 'src' / 'ehss_lab' / 'ehss_lab'
    scripts = [f for d in ('tools', 'benchmarks', 'studies') for f in sorted((ROOT / d).rglob('*.py'))]
    for f in scripts + [lab / 'reproduce.py']:
        text = _read(f)
        if not ROS_USE.search(text) or not any(w in text for w in ROS_WORDS):
            continue
        rel = f.relative_to(ROOT)
        sets_itself = 'ROS_AUTOMATIC_DISCOVERY_RANGE' in text or 'apply_containment()' in text
        via_cli = rel.parts[:2] == ('tools', 'ehss_cli')
        assert sets_itself or via_cli, f'{rel} starts ROS without keeping discovery on localhost'
        checked.append(str(rel))
    must = {'benchmarks/soak.py', 'tools/ehss_cli/demo.py', str(lab.relative_to(ROOT) / 'reproduce.py')}
    assert must <= set(checked), must - set(checked)
    # tests: every subprocess goes through rosutil (ros_env) or inherits the os.environ conftest sets
    conftest = _read(ROOT / 'tests' / 'conftest.py')
    assert 'runtime.apply_containment()' in conftest


def test_test_run_environment_is_contained() -> None:
    assert os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] == 'LOCALHOST'
    assert os.environ['ROS_LOCALHOST_ONLY'] == '1'
    assert 120 <= int(os.environ['ROS_DOMAIN_ID']) <= 232  # reserved per run by conftest


def _environ(pid: int) -> dict[str, str]:
    raw = Path(f'/proc/{pid}/environ').read_bytes().split(b'\0')
    return dict(kv.decode(errors='replace').split('=', 1) for kv in raw if b'=' in kv)


@pytest.mark.ros
def test_started_node_environment_is_localhost_even_when_the_parent_asks_for_subnet(tmp_path: Path) -> None:
    # a node started by the test helpers
    proc = start_executable('ehss_controller', 'controller', lifetime=60)
    try:
        env = _environ(proc.pid)
    finally:
        proc.stop()
    assert env['ROS_AUTOMATIC_DISCOVERY_RANGE'] == 'LOCALHOST' and env['ROS_LOCALHOST_ONLY'] == '1'
    assert env['ROS_DOMAIN_ID'] == os.environ['ROS_DOMAIN_ID']
    assert env['FASTDDS_DEFAULT_PROFILES_FILE'] == str(PROFILE.resolve())   # the lab's Fast DDS profile
    # the env script overrides a hostile parent environment
    hostile = dict(os.environ, ROS_AUTOMATIC_DISCOVERY_RANGE='SUBNET', ROS_LOCALHOST_ONLY='0')
    out = subprocess.run(  # no ROS process in here: only the variables are read back
        ['bash', '-c', '. ./ehss-env.sh >/dev/null 2>&1; '
                          'echo "$ROS_AUTOMATIC_DISCOVERY_RANGE $ROS_LOCALHOST_ONLY"'],
                         cwd=ROOT, env=hostile, capture_output=True, text=True, timeout=60)
    assert out.stdout.split() == ['LOCALHOST', '1']
    # the CLI launcher (tools/ehss replay -> replay node) forces localhost on its child. The parent asks
    # for OFF (no discovery at all), so a regression shows as OFF here and never leaks to the subnet.
    from ehss_msgs.msg import ValveCommand
    from ehss_record.bag import BagWriter
    bag = tmp_path / 'bag'
    with BagWriter(bag, {'/ehss/valve_command': ('ehss_msgs/msg/ValveCommand', None)}) as w:
        for k in range(50):
            w.write('/ehss/valve_command', ValveCommand(step=k), k * 100_000_000)
    cli = subprocess.Popen(['python', str(ROOT / 'tools' / 'ehss_cli' / 'main.py'), 'replay', str(bag),
                            '--loop'], env=ros_env({'ROS_AUTOMATIC_DISCOVERY_RANGE': 'OFF',
                                                    'ROS_LOCALHOST_ONLY': '0'}),
                           stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True)
    try:
        import psutil
        child = None
        deadline = time.monotonic() + 30
        while child is None and time.monotonic() < deadline:
            kids = psutil.Process(cli.pid).children()
            child = next((k for k in kids if 'replay' in ' '.join(k.cmdline())), None)
            time.sleep(0.1)
        assert child is not None, 'replay node did not start'
        env = _environ(child.pid)
        assert _environ(cli.pid)['ROS_AUTOMATIC_DISCOVERY_RANGE'] == 'OFF'  # the parent really asked for OFF
        assert env['ROS_AUTOMATIC_DISCOVERY_RANGE'] == 'LOCALHOST' and env['ROS_LOCALHOST_ONLY'] == '1'
    finally:
        _end_group(cli)


def _end_group(cli: subprocess.Popen) -> None:
    """Ctrl-C to the launcher's whole process group (as a terminal sends it), then SIGKILL whatever is
    left of the group: a replay node orphaned here once kept publishing into later tests' domain."""
    import signal
    try:
        os.killpg(cli.pid, signal.SIGINT)
        cli.wait(20)
    except (subprocess.TimeoutExpired, ProcessLookupError):
        pass
    try:
        os.killpg(cli.pid, signal.SIGKILL)
    except ProcessLookupError:
        pass
    cli.wait(5)

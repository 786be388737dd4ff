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
import signal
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


# ================================================================ processes end with their parent
# Every tools/ehss subcommand that starts processes, under every stop signal a user, shell, CI job or
# supervisor sends (SIGINT, SIGTERM, SIGHUP, SIGKILL): no descendant outlives it (the CLI's clean-up stops
# them; after SIGKILL the kernel's parent-death signal does, ehss_common.containment), what was being
# written is finished (bags read back by the mcap library, an independent reader), ports are released,
# and the exit code is the documented one (docs/reliability.md, "Exit and result codes").

EHSS = ROOT / 'tools' / 'ehss'
STOP_SIGNALS = ['SIGINT', 'SIGTERM', 'SIGHUP', 'SIGKILL']
#: how long the survivors of a stop are looked for (a hang detector, not a speed bound: the time it
#: took is printed, and docs/reliability.md quotes it)
GONE_WITHIN_S = 30.0


def _stat(pid: int) -> tuple[str, int, int] | None:
    """(state, parent pid, start time in clock ticks) of a process, None if it does not exist."""
    try:
        text = Path(f'/proc/{pid}/stat').read_text()
    except OSError:
        return None
    rest = text[text.rindex(')') + 2:].split()
    return rest[0], int(rest[1]), int(rest[19])


def _cmdline(pid: int) -> str:
    try:
        return Path(f'/proc/{pid}/cmdline').read_bytes().replace(b'\0', b' ').decode(errors='replace')
    except OSError:
        return ''


def _descendants(root: int) -> dict[int, tuple[int, str]]:
    """Every live descendant of ``root``: pid -> (start time, command line)."""
    parent: dict[int, int] = {}
    for entry in os.listdir('/proc'):
        if entry.isdigit():
            st = _stat(int(entry))
            if st is not None and st[0] != 'Z':
                parent[int(entry)] = st[1]
    out, todo = {}, [root]
    while todo:
        p = todo.pop()
        for child, pp in parent.items():
            if pp == p and child not in out:
                st = _stat(child)
                if st is not None:
                    out[child] = (st[2], _cmdline(child))
                    todo.append(child)
    return out


def _alive(pid: int, start: int) -> bool:
    st = _stat(pid)
    return st is not None and st[2] == start and st[0] != 'Z'


def _role(cmd: str) -> str:
    """What a descendant is: the lab executable it runs (plant, recorder, ...), a process-pool worker,
    multiprocessing's resource tracker, or other (taskset before its exec, a shell)."""
    for token in cmd.split():
        if '/lib/ehss_' in token:
            return token.rsplit('/', 1)[-1]
    if 'spawn_main' in cmd:
        return 'worker'
    return 'tracker' if 'resource_tracker' in cmd else 'other'


def _roles(tree: dict[int, tuple[int, str]]) -> list[str]:
    return sorted(_role(cmd) for _, cmd in tree.values())


def _free_port() -> int:
    import socket
    with socket.socket() as s:
        s.bind(('127.0.0.1', 0))
        return s.getsockname()[1]


def _port_free(port: int) -> bool:
    import socket
    with socket.socket() as s:
        s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        try:
            s.bind(('127.0.0.1', port))
        except OSError:
            return False
    return True


def _stop_run(argv: list[str], sig: str, log: Path, ready, start_timeout: float = 240.0,
              settle: float = 0.0):
    """Run ``tools/ehss ARGV`` in its own session, wait until ``ready(output, roles)``, send ``sig`` to
    it alone (a supervisor's kill; a terminal's Ctrl-C reaches the CLI's group, which holds only the CLI
    and the children it did not put in sessions of their own), and return (exit code, output, the
    descendants seen before the signal, seconds until the last of them was gone, survivors)."""
    with open(log, 'wb') as fh:
        cli = subprocess.Popen([str(EHSS), *argv], cwd=ROOT, stdout=fh, stderr=subprocess.STDOUT,
                               stdin=subprocess.DEVNULL, start_new_session=True)
    tree: dict[int, tuple[int, str]] = {}
    try:
        end = time.monotonic() + start_timeout
        while True:
            tree = _descendants(cli.pid)
            out = log.read_text(errors='replace')
            if ready(out, _roles(tree)):
                break
            assert cli.poll() is None, f'tools/ehss {" ".join(argv)} ended early ({cli.returncode}):\n{out}'
            assert time.monotonic() < end, f'not ready within {start_timeout} s: {_roles(tree)}\n{out}'
            time.sleep(0.1)
        time.sleep(settle)             # e.g. a recorder that has written a chunk or two
        tree = _descendants(cli.pid)   # every process it started, grandchildren included
        t0 = time.monotonic()
        os.kill(cli.pid, getattr(signal, sig))
        rc = cli.wait(GONE_WITHIN_S + 60)
        ended: dict[int, float] = {}
        while len(ended) < len(tree) and time.monotonic() - t0 < GONE_WITHIN_S:
            for p, (s, _) in tree.items():
                if p not in ended and not _alive(p, s):
                    ended[p] = time.monotonic() - t0
            time.sleep(0.01)
        gone = max(ended.values(), default=0.0) if len(ended) == len(tree) else time.monotonic() - t0
        each = ', '.join(f'{_role(cmd)} gone {ended[p]:.2f} s' for p, (_, cmd) in tree.items() if p in ended)
        print(f'\n  after {sig}: {each} (load average {os.getloadavg()[0]:.1f})')
        survivors = [cmd for p, (s, cmd) in tree.items() if _alive(p, s)]
        return rc, log.read_text(errors='replace'), tree, gone, survivors
    finally:
        if cli.poll() is None:
            cli.kill()
            cli.wait()
        for p, (s, _) in tree.items():   # never leave one behind, whatever the test found
            if _alive(p, s):
                os.kill(p, signal.SIGKILL)


def _bag_messages(folder: Path) -> tuple[int, bool]:
    """(messages, finalised) of the bag's MCAP file as the mcap library reads it."""
    from mcap.reader import make_reader
    mcap = next(folder.glob('*.mcap'))
    with open(mcap, 'rb') as fh:
        reader = make_reader(fh)
        n = sum(1 for _ in reader.iter_messages())
    with open(mcap, 'rb') as fh:
        try:
            finalised = make_reader(fh).get_summary() is not None
        except Exception:  # noqa: BLE001 - a summary that cannot be read: not finalised
            finalised = False
    return n, finalised


def _interrupt_rc(sig: str, clean: int) -> int:
    return -signal.SIGKILL if sig == 'SIGKILL' else clean


def _check(sig: str, rc: int, out: str, tree, gone: float, survivors, clean_rc: int, roles: set[str],
           what: str) -> None:
    print(f'\n{what} {sig}: rc {rc}, {len(tree)} descendants {_roles(tree)}, gone {gone:.2f} s after it')
    assert roles <= set(_roles(tree)), (_roles(tree), out)
    assert not survivors, f'{what} {sig}: still alive {GONE_WITHIN_S} s after the signal: {survivors}'
    assert rc == _interrupt_rc(sig, clean_rc), f'{what} {sig}: rc {rc}\n{out}'
    assert 'Traceback' not in out, out


DEMO_VARIANTS = {'demo': [], 'demo --composed': ['--composed'], 'demo --live': ['--live']}


@pytest.mark.ros
@pytest.mark.parametrize('sig', STOP_SIGNALS)
@pytest.mark.parametrize('variant', sorted(DEMO_VARIANTS))
def test_demo_children_end_with_it_and_the_bag_is_finished(variant, sig, tmp_path: Path) -> None:
    out_dir = tmp_path / 'demo'
    extra = list(DEMO_VARIANTS[variant])
    port = 0
    if '--live' in extra:
        port = _free_port()
        extra += ['--live-port', str(port)]
    roles = {'recorder', 'rig'} if '--composed' in extra else {'recorder', 'plant', 'controller'}
    if '--live' in extra:
        roles.add('bridge')
    rc, out, tree, gone, survivors = _stop_run(
        ['demo', '--duration', '120', '--out', str(out_dir), '--placement', 'none', *extra], sig,
        tmp_path / 'cli.log', lambda o, r: 'running 120 s in real time' in o and roles <= set(r))
    _check(sig, rc, out, tree, gone, survivors, 130, roles, variant)
    if sig != 'SIGKILL':
        assert 'interrupted' in out and 'plant paused' in out, out
    n, finalised = _bag_messages(out_dir / 'bag')
    assert n > 0 and finalised, (n, finalised)   # the recorder finished its bag (SIGKILL: on its SIGTERM)
    if port:
        assert _port_free(port) and _port_free(port + 1)


@pytest.mark.ros
@pytest.mark.parametrize('sig', STOP_SIGNALS)
def test_live_bridge_ends_with_it_and_frees_its_ports(sig, tmp_path: Path) -> None:
    port, http = _free_port(), _free_port()
    rc, out, tree, gone, survivors = _stop_run(
        ['live', '--port', str(port), '--http-port', str(http), '--namespace', '/pclive'], sig,
        tmp_path / 'cli.log', lambda o, r: '{"live"' in o and 'bridge' in r)
    _check(sig, rc, out, tree, gone, survivors, 0, {'bridge'}, 'live')
    assert _port_free(port) and _port_free(http)
    # the next `live` on the same ports starts (it failed "Address already in use" before)
    rc2, out2, *_ = _stop_run(['live', '--port', str(port), '--http-port', str(http), '--namespace',
                               '/pclive'], 'SIGINT', tmp_path / 'cli2.log',
                              lambda o, r: '{"live"' in o and 'bridge' in r)
    assert rc2 == 0 and 'Address already in use' not in out2, out2


PC_TOPIC = '/pcrec/plant_state'


@pytest.fixture(scope='module')
def lab_bag(tmp_path_factory) -> Path:
    """A bag of 3,000 plant states on /pcrec/plant_state, 1 ms apart (3 s: long enough to be stopped)."""
    from test_bag import make_message

    from ehss_record.bag import BagWriter, QosSpec
    path = tmp_path_factory.mktemp('pc') / 'bag'
    with BagWriter(path, {PC_TOPIC: ('ehss_msgs/msg/PlantState', QosSpec(depth=1000))}) as w:
        for k in range(3000):
            w.write(PC_TOPIC, make_message('ehss_msgs/msg/PlantState', k), 1_000_000_000 + k * 1_000_000)
    return path


@pytest.mark.ros
@pytest.mark.parametrize('sig', STOP_SIGNALS)
def test_replay_loop_ends_with_it(sig, lab_bag: Path, tmp_path: Path) -> None:
    rc, out, tree, gone, survivors = _stop_run(
        ['replay', str(lab_bag), '--loop'], sig, tmp_path / 'cli.log',
        lambda o, r: '"replay_ready"' in o and 'replay' in r, settle=1.0)
    _check(sig, rc, out, tree, gone, survivors, 0, {'replay'}, 'replay --loop')


@pytest.mark.ros
@pytest.mark.parametrize('sig', STOP_SIGNALS)
def test_record_ends_with_it_and_finishes_its_bag(sig, lab_bag: Path, tmp_path: Path) -> None:
    source = start_executable('ehss_record', 'replay', ['--ros-args', '-p', f'bag:={lab_bag}', '-p',
                                                        'loop:=true'], lifetime=300)
    try:
        bag = tmp_path / 'rec'
        rc, out, tree, gone, survivors = _stop_run(
            ['record', '-o', str(bag), '--namespace', '/pcrec', '--topics', 'plant_state', '--expect',
             'plant_state'], sig, tmp_path / 'cli.log',
            lambda o, r: 'recorder_ready' in o and 'recorder' in r, settle=1.5)
    finally:
        source.stop()
    _check(sig, rc, out, tree, gone, survivors, 0, {'recorder'}, 'record')
    n, finalised = _bag_messages(bag)
    assert n > 0 and finalised, (n, finalised)
    if sig != 'SIGKILL':   # the recorder's summary reached the CLI's output
        assert '{"recorder":' in out, out


@pytest.mark.ros
@pytest.mark.parametrize('sig', STOP_SIGNALS)
def test_tune_over_hil_rigs_and_tuner_end_with_it(sig, tmp_path: Path) -> None:
    rc, out, tree, gone, survivors = _stop_run(
        ['tune', '--ros', '--evaluator', 'hil', '--rigs', '1', '--namespace', '/pctune', '--colony', '4',
         '--cycles', '50', '--duration', '0.5', '--out', str(tmp_path / 'tune')], sig, tmp_path / 'cli.log',
        lambda o, r: 'cycle 1 ' in o and 'tuner' in r)
    _check(sig, rc, out, tree, gone, survivors, 130, {'tuner'}, 'tune --ros hil')
    if sig != 'SIGKILL':   # cancelled: the best so far is reported, with the history the tuner wrote
        assert 'interrupted: cancelling' in out and 'best so far' in out, out
        assert (tmp_path / 'tune' / 'history.json').exists()


@pytest.mark.ros
@pytest.mark.parametrize('sig', STOP_SIGNALS)
def test_tune_process_pool_workers_end_with_it(sig, tmp_path: Path) -> None:
    rc, out, tree, gone, survivors = _stop_run(
        ['tune', '--parallel', 'processes', '--colony', '8', '--cycles', '10000', '--duration', '2',
         '--out', str(tmp_path / 'tune')], sig, tmp_path / 'cli.log',
        lambda o, r: 'cycle 1/' in o and 'worker' in r)
    _check(sig, rc, out, tree, gone, survivors, 130, {'worker'}, 'tune --parallel processes')


NODES_READY = {   # node -> (package, executable, extra arguments, what it says once it runs)
    'plant': ('ehss_plant', 'plant', [], 'ready'),
    'controller': ('ehss_controller', 'controller', [], 'ready'),
    'tuner': ('ehss_tuner', 'tuner', [], 'tuner ready'),
    'bridge': ('ehss_live', 'bridge', ['-p', 'port:=0', '-p', 'http_port:=0'], '{"live"'),
    'recorder': ('ehss_record', 'recorder', [], 'recorder_ready'),
}


@pytest.mark.ros
@pytest.mark.parametrize('sig', ['SIGHUP', 'SIGTERM'])
@pytest.mark.parametrize('node', sorted(NODES_READY))
def test_every_node_takes_sighup_and_sigterm_as_a_clean_stop(node, sig, lab_bag, tmp_path: Path) -> None:
    """A closed terminal (SIGHUP) or a supervisor (SIGTERM) stops a node cleanly: exit 0, its summary, and
    the recorder's bag finished (it once died on SIGHUP with "File end magic is invalid")."""
    pkg, exe, extra, ready = NODES_READY[node]
    ns = f'/pcsig_{node}'
    args = ['--ros-args', '-r', f'__ns:={ns}', *extra]
    source = None
    if node == 'recorder':
        bag = tmp_path / 'bag'
        args = ['--ros-args', '-r', '__ns:=/pcrec', '-p', f'output:={bag}', '-p', 'topics:=[plant_state]',
                '-p', 'expect:=[plant_state]']
        source = start_executable('ehss_record', 'replay', ['--ros-args', '-p', f'bag:={lab_bag}', '-p',
                                                            'loop:=true'], lifetime=120)
    proc = start_executable(pkg, exe, args, lifetime=180)
    try:
        end = time.monotonic() + 150
        while ready not in proc.output() and proc.alive() and time.monotonic() < end:
            time.sleep(0.1)
        assert ready in proc.output(), proc.output()
        time.sleep(1.0)
        proc.send_signal(getattr(signal, sig))
        rc = proc.proc.wait(60)
    finally:
        proc.stop()
        if source is not None:
            source.stop()
    out = proc.output()
    assert rc == 0 and 'Traceback' not in out, (rc, out)
    if node == 'recorder':
        n, finalised = _bag_messages(bag)
        assert n > 0 and finalised and '{"recorder":' in out, (n, finalised, out)
    elif node in ('plant', 'controller'):
        assert f'ehss_{node} summary:' in out, out

"""One runtime for the lab's tools and tests: the contained ROS environment, ROS_DOMAIN_ID reservation,
managed child processes, installed executables and the machine description.

Standard library only, so that it can be imported (and applied) before rclpy reads the environment, and
run from the source tree by the set-up script (``python -m ehss_lab.runtime --print-env``) before the
workspace is built.

Domain ids:

- a *run* (demo, soak, benchmark, reproduction, test session) reserves its own ``ROS_DOMAIN_ID`` in
  ``DOMAIN_RANGE`` by taking an exclusive lock file (``flock``) that it holds while it lives, so two runs on
  one machine never share a domain; children inherit the id and the marker ``EHSS_DOMAIN_LEASE``;
- an explicit ``ROS_DOMAIN_ID`` that the user exported is honoured by tools (not by the test session);
- the env script ``ehss-env.sh`` gives interactive shells a default id from ``ENV_SCRIPT_DOMAIN_RANGE``
  (disjoint from the reserved range; exported also as ``EHSS_ENV_DOMAIN_ID``, so that a run can tell it
  from an id the user chose).
"""

from __future__ import annotations

import argparse
import fcntl
import importlib.metadata
import os
import platform
import signal
import subprocess
import sys
import tempfile
import threading
import time
import zlib
from collections.abc import Iterable, MutableMapping, Sequence
from dataclasses import dataclass
from pathlib import Path

#: environment of every ROS process of the lab: DDS discovery stays on this machine (Kilted reads
#: ROS_AUTOMATIC_DISCOVERY_RANGE, older distributions ROS_LOCALHOST_ONLY), one RMW, and Fast DDS's
#: synchronous publication (its default, pinned: asynchronous publication loses most 1 kHz deadlines)
CONTAINMENT_ENV: dict[str, str] = {
    'ROS_AUTOMATIC_DISCOVERY_RANGE': 'LOCALHOST',
    'ROS_LOCALHOST_ONLY': '1',
    'RMW_IMPLEMENTATION': 'rmw_fastrtps_cpp',
    'RMW_FASTRTPS_PUBLICATION_MODE': 'SYNCHRONOUS',
}
#: the lab's Fast DDS profile (docs/plant.md "Fast DDS profile"): shared-memory transport for user data,
#: UDPv4 (on localhost, by the discovery range above) for discovery. apply_containment() points
#: FASTDDS_PROFILE_VAR at it in every ROS process of the lab; PROFILE_CHOICE_VAR=none runs without it (the
#: baseline of bench realtime), PROFILE_CHOICE_VAR=/path/file.xml uses another file.
FASTDDS_PROFILE_VAR = 'FASTDDS_DEFAULT_PROFILES_FILE'
PROFILE_CHOICE_VAR = 'EHSS_FASTDDS_PROFILE'
PROFILE_NAME = 'fastdds_profile.xml'
#: ids a run reserves by lock file (Fast DDS ports limit ROS_DOMAIN_ID to <= 232)
DOMAIN_RANGE = range(120, 233)
#: ids the env script gives interactive shells (a hash of the checkout path); disjoint from DOMAIN_RANGE
ENV_SCRIPT_DOMAIN_RANGE = range(1, 120)
MAX_DOMAIN_ID = 232
#: set by the run that holds the lock of ROS_DOMAIN_ID; children that see it reuse the id
LEASE_VAR = 'EHSS_DOMAIN_LEASE'
#: the env script's default id (so a run can tell it from one the user exported)
ENV_SCRIPT_DOMAIN_VAR = 'EHSS_ENV_DOMAIN_ID'
DEFAULT_LOCK_DIR = Path(tempfile.gettempdir()) / 'ehss-ros-domains'


# ------------------------------------------------------------------------------------ the environment
def apply_containment(env: MutableMapping[str, str] | None = None) -> MutableMapping[str, str]:
    """Put CONTAINMENT_ENV and the lab's Fast DDS profile (``fastdds_profile``) into ``env`` (default: this
    process's environment, before rclpy starts). A bad ``EHSS_FASTDDS_PROFILE`` raises ValueError."""
    env = os.environ if env is None else env
    env.update(CONTAINMENT_ENV)
    _set_profile(env)
    return env


def _set_profile(env: MutableMapping[str, str]) -> None:
    profile = fastdds_profile(env)
    if profile is None:
        env.pop(FASTDDS_PROFILE_VAR, None)
    else:
        env[FASTDDS_PROFILE_VAR] = str(profile)


def default_fastdds_profile() -> Path:
    """The profile the lab ships: ``ros2_ws/src/ehss_lab/config/fastdds_profile.xml`` in a checkout (or a
    symlink install), ``share/ehss_lab/config/`` of an installed ehss_lab."""
    here = Path(__file__).resolve()
    candidates = [here.parents[1] / 'config' / PROFILE_NAME]
    if len(here.parents) > 4:   # <prefix>/lib/pythonX.Y/site-packages/ehss_lab/runtime.py
        candidates.append(here.parents[4] / 'share' / 'ehss_lab' / 'config' / PROFILE_NAME)
    for c in candidates:
        if c.is_file():
            return c
    return candidates[0]


def fastdds_profile(env: MutableMapping[str, str] | None = None) -> Path | None:
    """The Fast DDS profile file of the lab's ROS processes: ``EHSS_FASTDDS_PROFILE`` from ``env`` (default
    this process's): unset or ``default`` = the shipped one, ``none`` = no profile (Fast DDS defaults), a
    path = that file (ValueError when it is not a file)."""
    env = os.environ if env is None else env
    choice = env.get(PROFILE_CHOICE_VAR, '').strip()
    if choice.lower() in ('', 'default'):
        path = default_fastdds_profile()
    elif choice.lower() == 'none':
        return None
    else:
        path = Path(choice).expanduser().resolve()
    if not path.is_file():
        raise ValueError(f'{PROFILE_CHOICE_VAR}: the Fast DDS profile {path} is not a file '
                         f'(use a path, "default" or "none")')
    return path


def ros_env(extra: dict[str, str] | None = None, *, log_dir: Path | str | None = None,
            base: dict[str, str] | None = None) -> dict[str, str]:
    """Environment for a ROS child process: ``base`` (default: this process's environment), the
    containment settings, unbuffered Python output, Python's fault handler (a crash in native code prints
    the Python stack), ``ROS_LOG_DIR = log_dir`` when given, then ``extra``."""
    env = dict(os.environ if base is None else base)
    apply_containment(env)
    env.setdefault('PYTHONUNBUFFERED', '1')
    env.setdefault('PYTHONFAULTHANDLER', '1')
    if log_dir is not None:
        env['ROS_LOG_DIR'] = str(log_dir)
    if extra:
        env.update(extra)
        if PROFILE_CHOICE_VAR in extra:   # a profile choice for this child: resolve it again
            _set_profile(env)
    return env


def env_script_domain(root: Path | str) -> int:
    """The env script's default ROS_DOMAIN_ID for a checkout: a stable hash of its path."""
    r = ENV_SCRIPT_DOMAIN_RANGE
    return r.start + zlib.crc32(str(root).encode()) % len(r)


def env_script_lines(root: Path | str) -> list[str]:
    """The containment part of ``ehss-env.sh`` (POSIX shell), generated from CONTAINMENT_ENV; tools/setup.sh
    writes exactly these lines."""
    root = Path(root)
    dom = env_script_domain(root)
    lines = [f'export {k}={v}' for k, v in CONTAINMENT_ENV.items()]
    # the shipped profile of this checkout, unless EHSS_FASTDDS_PROFILE (none / a path) says otherwise:
    # the tools re-apply the choice (apply_containment)
    profile = root / 'ros2_ws' / 'src' / 'ehss_lab' / 'config' / PROFILE_NAME
    lines += [
        f'case "${{{PROFILE_CHOICE_VAR}:-default}}" in',
        f'  default) export {FASTDDS_PROFILE_VAR}="{profile}" ;;',
        f'  none) unset {FASTDDS_PROFILE_VAR} ;;',
        f'  *) export {FASTDDS_PROFILE_VAR}="${{{PROFILE_CHOICE_VAR}}}" ;;',
        'esac',
    ]
    lines += [
        f'export {ENV_SCRIPT_DOMAIN_VAR}={dom}',
        f'export ROS_DOMAIN_ID="${{ROS_DOMAIN_ID:-{dom}}}"',
        f'export ROS_LOG_DIR="${{ROS_LOG_DIR:-{root / "log" / "ros"}}}"',
    ]
    return lines


# ------------------------------------------------------------------------------------ domain ids
class DomainLease:
    """A ROS_DOMAIN_ID held through an exclusive lock file until ``release()`` or process exit."""

    def __init__(self, domain_id: int, handle, path: Path) -> None:
        self.domain_id, self._handle, self.path = domain_id, handle, path

    @property
    def held(self) -> bool:
        return self._handle is not None

    def release(self) -> None:
        if self._handle is not None:
            self._handle.close()  # closing the file drops the flock
            self._handle = None

    def __enter__(self) -> DomainLease:
        return self

    def __exit__(self, *exc) -> None:
        self.release()

    def __repr__(self) -> str:
        return f'DomainLease({self.domain_id}, held={self.held})'


def reserve_domain(ids: Sequence[int] = DOMAIN_RANGE, lock_dir: Path | None = None,
                   start: int | None = None) -> DomainLease:
    """Take the first id of ``ids`` (rotated by ``start``, default this PID) whose lock file no other
    process holds; raise RuntimeError when every id is taken."""
    ids = list(ids)
    lock_dir = Path(lock_dir or DEFAULT_LOCK_DIR)
    lock_dir.mkdir(parents=True, exist_ok=True)
    k = (os.getpid() if start is None else start) % len(ids)
    for i in ids[k:] + ids[:k]:
        path = lock_dir / f'{i}.lock'
        fh = open(path, 'w')  # noqa: SIM115 - held by the lease
        try:
            fcntl.flock(fh, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            fh.close()
            continue
        fh.write(f'{os.getpid()}\n')
        fh.flush()
        return DomainLease(i, fh, path)
    raise RuntimeError(f'no free ROS_DOMAIN_ID in {ids[0]}..{ids[-1]}: every lock in {lock_dir} is held')


def parse_domain_id(text: str) -> int:
    """A ROS_DOMAIN_ID from text; ValueError with the reason when it is not an integer in 0..232."""
    try:
        v = int(text)
    except ValueError:
        raise ValueError(f'ROS_DOMAIN_ID={text!r} is not an integer') from None
    if not 0 <= v <= MAX_DOMAIN_ID:
        raise ValueError(f'ROS_DOMAIN_ID={v} is outside 0..{MAX_DOMAIN_ID}')
    return v


@dataclass
class DomainChoice:
    """The domain a run uses and why: 'inherited' (a parent run holds it), 'explicit' (the user exported
    it), 'reserved' (this run holds ``lease``)."""

    domain_id: int
    source: str
    lease: DomainLease | None = None


def use_run_domain(env: MutableMapping[str, str] | None = None, *, honour_explicit: bool = True,
                   lock_dir: Path | None = None) -> DomainChoice:
    """Choose the ROS_DOMAIN_ID of a self-contained run and write it into ``env`` (default os.environ).

    A parent run's reservation is reused; else, with ``honour_explicit``, an id the user exported (not the
    env script's default); else a fresh id is reserved (keep the returned lease alive while the run lasts).
    Raises ValueError for an explicit id that is not valid, RuntimeError when no id is free."""
    env = os.environ if env is None else env
    cur = env.get('ROS_DOMAIN_ID', '').strip()
    if cur and env.get(LEASE_VAR) == cur:
        return DomainChoice(parse_domain_id(cur), 'inherited')
    if honour_explicit and cur and cur != env.get(ENV_SCRIPT_DOMAIN_VAR):
        return DomainChoice(parse_domain_id(cur), 'explicit')
    lease = reserve_domain(lock_dir=lock_dir)
    env['ROS_DOMAIN_ID'] = env[LEASE_VAR] = str(lease.domain_id)
    return DomainChoice(lease.domain_id, 'reserved', lease)


# ------------------------------------------------------------------------------------ processes
class ManagedProcess:
    """A child process with its output in a log file, a bounded lifetime and an escalating stop.

    ``stop()`` sends SIGINT, then SIGTERM, then SIGKILL, waiting ``grace`` seconds after each. With a
    ``lifetime`` [s], a watchdog kills the process when it runs longer, so a hung node never outlives its
    run. The child gets its own session (a Ctrl-C at the terminal reaches only the parent, which stops the
    children in order), SIGINT back at its default when this process ignores it (a shell's background
    job does), or rclpy would never see the SIGINT that ``stop()`` sends, and the kernel's parent-death
    signal (SIGTERM when this process dies, even by SIGKILL: ``ehss_common.containment``).
    """

    def __init__(self, argv: Sequence[str], env: dict[str, str] | None, log_path: Path | str,
                 lifetime: float | None = None, cwd: Path | str | None = None, name: str | None = None):
        self.argv = [str(a) for a in argv]
        self.name = name or Path(self.argv[0]).name
        self.log_path = Path(log_path)
        self.log_path.parent.mkdir(parents=True, exist_ok=True)
        self._log = open(self.log_path, 'wb')  # noqa: SIM115 - closed in stop()
        from ehss_common import containment
        self.proc = containment.popen(self.argv, env=env, stdout=self._log, stderr=subprocess.STDOUT,
                                      stdin=subprocess.DEVNULL, cwd=cwd, start_new_session=True)
        self.pid = self.proc.pid
        self.killed_by_watchdog = False
        self._timer = None
        self._lifetime = lifetime
        if lifetime is not None:
            self._timer = threading.Timer(lifetime, self._expire)
            self._timer.daemon = True
            self._timer.start()

    def _expire(self) -> None:
        if self.proc.poll() is None:
            self.killed_by_watchdog = True
            self.proc.kill()
            note = (f'{self.name} (pid {self.pid}) killed by its lifetime watchdog after '
                    f'{self._lifetime:g} s (a run longer than its lifetime: raise the lifetime, or it hung)')
            print(f'ehss_lab.runtime: {note}', file=sys.stderr, flush=True)
            try:   # in its own log too, where a failing test looks
                with open(self.log_path, 'ab') as fh:
                    fh.write(f'\n[ehss_lab.runtime] {note}\n'.encode())
            except OSError:
                pass

    @property
    def returncode(self) -> int | None:
        return self.proc.returncode

    def poll(self) -> int | None:
        return self.proc.poll()

    def alive(self) -> bool:
        return self.proc.poll() is None

    def send_signal(self, sig: int) -> None:
        if self.proc.poll() is None:
            self.proc.send_signal(sig)

    def kill(self) -> None:
        self.send_signal(signal.SIGKILL)

    def wait(self, timeout: float) -> int | None:
        """Exit code, or None when the process still runs after ``timeout`` seconds."""
        try:
            return self.proc.wait(timeout=timeout)
        except subprocess.TimeoutExpired:
            return None

    def stop(self, grace: float = 5.0) -> int:
        """Stop the process (SIGINT -> SIGTERM -> SIGKILL, ``grace`` s each) and return its exit code."""
        for sig in (signal.SIGINT, signal.SIGTERM, signal.SIGKILL):
            if self.proc.poll() is not None:
                break
            self.proc.send_signal(sig)
            try:
                self.proc.wait(timeout=grace)
            except subprocess.TimeoutExpired:
                continue
        if self._timer is not None:
            self._timer.cancel()
        rc = self.proc.wait()
        if not self._log.closed:
            self._log.close()
        return rc

    def output(self) -> str:
        """Everything the process printed so far (stdout and stderr)."""
        if not self._log.closed:
            self._log.flush()
        return self.log_path.read_text(errors='replace')

    def tail(self, lines: int = 15) -> str:
        """The last ``lines`` lines of its output (for error messages)."""
        return '\n'.join(self.output().splitlines()[-lines:])

    def __enter__(self) -> ManagedProcess:
        return self

    def __exit__(self, *exc) -> None:
        self.stop()

    def __repr__(self) -> str:
        return f'ManagedProcess({self.name!r}, pid={self.pid}, returncode={self.proc.returncode})'


def stop_all(procs: Iterable[ManagedProcess], grace: float = 5.0) -> dict[str, int]:
    """Stop processes in the given order; their exit codes by name."""
    return {p.name: p.stop(grace) for p in procs}


def stop_together(procs: Iterable[ManagedProcess], grace: float = 5.0) -> dict[str, int]:
    """Stop processes at once (SIGINT to all, then SIGTERM, then SIGKILL to those left, ``grace`` s
    apart): what ends together is gone in one grace period, not one per process. Exit codes by name."""
    procs = list(procs)
    for sig in (signal.SIGINT, signal.SIGTERM, signal.SIGKILL):
        left = [p for p in procs if p.alive()]
        if not left:
            break
        for p in left:
            p.send_signal(sig)
        end = time.monotonic() + grace
        while any(p.alive() for p in left) and time.monotonic() < end:
            time.sleep(0.02)
    return {p.name: p.stop(grace) for p in procs}


# ------------------------------------------------------------------------------------ the workspace
def repo_root() -> Path:
    """The ehss-hil checkout this package belongs to (``EHSS_ROOT`` overrides); RuntimeError if unknown."""
    if os.environ.get('EHSS_ROOT'):
        return Path(os.environ['EHSS_ROOT']).resolve()
    here = Path(__file__).resolve()  # ros2_ws/src/ehss_lab/ehss_lab/runtime.py (symlink-installed)
    for parent in here.parents:
        if (parent / 'ros2_ws' / 'src').is_dir() and (parent / 'tools').is_dir():
            return parent
    raise RuntimeError(f'cannot find the ehss-hil checkout above {here}; set EHSS_ROOT')


def install_dir() -> Path:
    """The colcon install folder of the workspace (``ros2_ws/install``)."""
    return repo_root() / 'ros2_ws' / 'install'


def executable_path(pkg: str, exe: str) -> Path:
    """Path of an installed executable in the ament layout that ``ros2 run pkg exe`` uses."""
    return install_dir() / pkg / 'lib' / pkg / exe


def executable(pkg: str, exe: str) -> str:
    """Like executable_path, but RuntimeError with the fix when it is not installed."""
    path = executable_path(pkg, exe)
    if not os.access(path, os.X_OK):
        raise RuntimeError(f'{path} is missing: run tools/setup.sh (the {pkg} package provides it)')
    return str(path)


def _default_log_dir() -> Path:
    return Path(os.environ.get('ROS_LOG_DIR', tempfile.gettempdir())) / 'procs'


def start_executable(pkg: str, exe: str, args: Iterable[str] = (), env: dict[str, str] | None = None,
                     lifetime: float | None = 180.0, log_dir: Path | None = None,
                     name: str | None = None) -> ManagedProcess:
    """Start ``install/<pkg>/lib/<pkg>/<exe>`` (the ``ros2 run`` layout) in the contained environment
    (plus ``env``) as a managed process logging to ``log_dir``."""
    path = executable_path(pkg, exe)
    if not os.access(path, os.X_OK):
        raise FileNotFoundError(f'{path} is not an installed executable (run tools/setup.sh)')
    log_dir = log_dir or _default_log_dir()
    log_path = log_dir / (f'{name}.log' if name else f'{pkg}-{exe}-{time.monotonic_ns()}.log')
    return ManagedProcess([str(path), *args], ros_env(env), log_path, lifetime, name=name or exe)


def start_python(code_or_argv: str | list[str], env: dict[str, str] | None = None,
                 lifetime: float | None = 120.0, log_dir: Path | None = None,
                 name: str | None = None) -> ManagedProcess:
    """Start a Python child (a code string for ``-c``, or an argv after the interpreter) in the contained
    environment (plus ``env``)."""
    argv = [sys.executable, '-c', code_or_argv] if isinstance(code_or_argv, str) else [
        sys.executable, *code_or_argv]
    log_dir = log_dir or _default_log_dir()
    log_path = log_dir / (f'{name}.log' if name else f'python-{time.monotonic_ns()}.log')
    return ManagedProcess(argv, ros_env(env), log_path, lifetime, name=name or 'python')


# ------------------------------------------------------------------------------------ the machine
#: distributions whose versions describe a measurement
VERSIONED = {'numpy': 'numpy', 'scipy': 'scipy', 'numba': 'numba', 'rclpy': 'ros-rclpy',
             'rmw_fastrtps_cpp': 'ros-rmw-fastrtps-cpp'}


def cpu_model() -> str:
    """The CPU model name (``/proc/cpuinfo``), or the platform's processor string."""
    try:
        for line in Path('/proc/cpuinfo').read_text().splitlines():
            if line.startswith('model name'):
                return line.split(':', 1)[1].strip()
    except OSError:
        pass
    return platform.processor()


def _version(dist: str) -> str | None:
    try:
        return importlib.metadata.version(dist)
    except importlib.metadata.PackageNotFoundError:
        return None


def git_commit(root: Path | None = None,
               paths: Sequence[str] = ('ros2_ws', 'tools', 'benchmarks', 'studies')) -> str:
    """Short commit of the checkout, with ' + uncommitted changes' when ``paths`` differ from it."""
    root = root or repo_root()
    try:
        commit = subprocess.run(['git', 'rev-parse', '--short', 'HEAD'], cwd=root, capture_output=True,
                                text=True, timeout=10).stdout.strip()
        dirty = subprocess.run(['git', 'status', '--porcelain', '--', *paths], cwd=root,
                               capture_output=True, text=True, timeout=10).stdout.strip()
    except (OSError, subprocess.SubprocessError):
        return ''
    return commit + (' + uncommitted changes' if dirty else '')


def machine(loadavg_at_start: Sequence[float] | None = None) -> dict:
    """Where a measurement ran: host, CPU model and count, Python, platform, RMW and domain, versions of
    the numeric and ROS libraries, and the load average now (``loadavg_at_end``) and, when given, at the
    start of the measurement."""
    out = {'node': platform.node(), 'cpu': cpu_model(), 'cpus': os.cpu_count(),
           'python': platform.python_version(), 'platform': platform.platform(),
           'rmw': os.environ.get('RMW_IMPLEMENTATION', ''),
           'ros_domain_id': os.environ.get('ROS_DOMAIN_ID', ''),
           'fastdds_profile': os.environ.get(FASTDDS_PROFILE_VAR, '')}
    for key, dist in VERSIONED.items():
        out[key] = _version(dist)
    if loadavg_at_start is not None:
        out['loadavg_at_start'] = list(loadavg_at_start)
    out['loadavg_at_end'] = list(os.getloadavg())
    return out


# ------------------------------------------------------------------------------------ command line
def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog='python -m ehss_lab.runtime',
                                 description='Print what the lab runtime defines (used by tools/setup.sh).')
    ap.add_argument('--print-env', action='store_true',
                    help="print the containment lines of ehss-env.sh (from CONTAINMENT_ENV)")
    ap.add_argument('--root', type=Path, default=None,
                    help='checkout whose env script is written (default: this one)')
    ap.add_argument('--machine', action='store_true', help='print the machine description as JSON')
    args = ap.parse_args(argv)
    if args.print_env:
        print('\n'.join(env_script_lines(args.root or repo_root())))
    if args.machine:
        import json
        print(json.dumps(machine(), indent=1))
    if not (args.print_env or args.machine):
        ap.print_help()
    return 0


if __name__ == '__main__':
    sys.exit(main())

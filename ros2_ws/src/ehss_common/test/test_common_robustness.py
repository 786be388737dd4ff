"""The pure helpers behind issue 24, with real processes where they are about processes (plain Python
children, no ROS): the parent-death signal and the parent watch of ``ehss_common.containment``, stop
signals turned into ``KeyboardInterrupt``, the exclusive claims of ``ehss_common.locks`` (held across
processes, released by the kernel when the holder is SIGKILLed) and the log ``Throttle``."""
from __future__ import annotations

import os
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import pytest

from ehss_common import containment
from ehss_common.locks import Claim, ClaimError
from ehss_common.throttle import Throttle

HERE = Path(__file__).resolve().parent
PKG = str(HERE.parent)


def _python(code: str, **kw) -> subprocess.Popen:
    env = dict(os.environ, PYTHONPATH=os.pathsep.join([PKG, os.environ.get('PYTHONPATH', '')]))
    return subprocess.Popen([sys.executable, '-c', textwrap.dedent(code)], env=env, stdout=subprocess.PIPE,
                            text=True, start_new_session=True, **kw)


def _gone(pid: int, timeout: float = 20.0) -> bool:
    """True once ``pid`` no longer runs (a zombie counts as gone: its parent is dead)."""
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        try:
            state = Path(f'/proc/{pid}/stat').read_text().rsplit(')', 1)[1].split()[0]
        except OSError:
            return True
        if state == 'Z':
            return True
        time.sleep(0.02)
    return False


@pytest.mark.parametrize('how', ['popen', 'watch_parent'])
@pytest.mark.parametrize('sig', [signal.SIGKILL, signal.SIGTERM])
def test_a_child_ends_when_its_parent_dies_however_it_dies(how, sig) -> None:
    # the parent starts a child that would sleep for a minute, prints its pid, and waits
    start = ("containment.popen([sys.executable, '-c', 'import time; time.sleep(60)'])" if how == 'popen' else
             "subprocess.Popen([sys.executable, '-c', 'from ehss_common.containment import watch_parent; "
             "import time; watch_parent(); time.sleep(60)'])")
    parent = _python(f'''
        import subprocess, sys, time
        from ehss_common import containment
        child = {start}
        print(child.pid, flush=True)
        time.sleep(60)
    ''')
    try:
        child = int(parent.stdout.readline())
        time.sleep(0.5)   # the child runs (watch_parent: its thread started)
        assert not _gone(child, 0.1)
        os.kill(parent.pid, sig)
        parent.wait(10)
        assert _gone(child), f'{how}: child {child} outlived its parent ({sig.name})'
    finally:
        parent.kill()
        parent.wait()


def test_sigint_is_back_at_its_default_in_a_child_of_a_process_that_ignores_it() -> None:
    parent = _python('''
        import signal, sys
        from ehss_common import containment
        signal.signal(signal.SIGINT, signal.SIG_IGN)   # a shell's background job
        code = 'import signal; print(signal.getsignal(signal.SIGINT))'
        child = containment.popen([sys.executable, '-c', code], stdout=sys.stdout)
        child.wait()
    ''')
    out, _ = parent.communicate(timeout=30)
    assert 'default_int_handler' in out, out


@pytest.mark.parametrize('sig', [signal.SIGTERM, signal.SIGHUP])
def test_stop_signals_run_the_same_clean_up_as_ctrl_c(sig) -> None:
    proc = _python('''
        import time
        from ehss_common import containment
        containment.forward_stop_signals()
        try:
            print('ready', flush=True)
            time.sleep(60)
        except KeyboardInterrupt:
            print('clean-up ran', flush=True)
    ''')
    assert proc.stdout.readline().strip() == 'ready'
    proc.send_signal(sig)
    out, _ = proc.communicate(timeout=30)
    assert 'clean-up ran' in out and proc.returncode == 0


def test_exit_code_of_a_child_killed_by_a_signal() -> None:
    assert containment.exit_code(0) == 0 and containment.exit_code(4) == 4
    assert containment.exit_code(-signal.SIGSEGV) == 139 and containment.exit_code(-signal.SIGKILL) == 137
    with pytest.raises(ValueError):
        containment.popen(['true'], preexec_fn=lambda: None)


def test_a_claim_is_exclusive_across_processes_and_released_when_its_holder_dies(tmp_path, monkeypatch):
    monkeypatch.setattr('ehss_common.locks.LOCK_DIR', tmp_path)
    with Claim.take('rig', 'domain7:/rigA', 'tuner /a') as claim:
        with pytest.raises(ClaimError, match=r'claimed by tuner /a \(pid \d+\)'):
            Claim.take('rig', 'domain7:/rigA', 'tuner /b')
        Claim.take('rig', 'domain8:/rigA', 'tuner /b').release()   # another domain: another rig
        claim.release()
        claim.release()                                            # idempotent
    Claim.take('rig', 'domain7:/rigA', 'tuner /b').release()       # free again
    holder = _python(f'''
        from ehss_common import locks
        locks.LOCK_DIR = locks.Path({str(tmp_path)!r})
        c = locks.Claim.take('bag', '/data/run1', 'recorder /x')
        print('held', flush=True)
        import time; time.sleep(60)
    ''')
    try:
        assert holder.stdout.readline().strip() == 'held'
        with pytest.raises(ClaimError, match='recorder /x'):
            Claim.take('bag', '/data/run1', 'recorder /y')
        holder.kill()
        holder.wait(10)
        Claim.take('bag', '/data/run1', 'recorder /y').release()   # the kernel released it: no stale claim
    finally:
        holder.kill()
        holder.wait()


def test_throttle_lets_the_first_through_then_one_a_period_with_the_count() -> None:
    now = [0.0]
    t = Throttle(first=5, period=1.0, clock=lambda: now[0])
    notes = []
    for k in range(2000):          # 2000 events in 2 s
        now[0] = k * 0.001
        notes.append(t())
    logged = [n for n in notes if n is not None]
    assert notes[:5] == [''] * 5 and len(logged) == 6          # 5 free, then one a period after the 5th
    assert logged[-1].startswith(' (+99') and 'more in the last 1 s' in logged[-1], logged[-1]
    assert t.count == 2000
    now[0] += 5.0                                             # quiet for a period: the next passes,
    assert t().startswith(' (+995 more in the last 6 s')      # saying what was not logged

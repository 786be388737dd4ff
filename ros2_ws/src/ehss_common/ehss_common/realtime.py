"""Real-time helpers for the lab's hand-written loops (pure Python, no rclpy).

- ``apply_settings(cpus, fifo, priority, timer_slack_ns)``: CPU affinity (every thread of the process),
  SCHED_FIFO (the calling loop thread at ``priority``, Fast DDS's receive threads one above, so they
  preempt the loop's busy-wait; no other thread is raised) and timer slack, each *where
  permitted*: returns what was applied and, for each refusal,
  the reason (``EPERM``: no CAP_SYS_NICE / RLIMIT_RTPRIO; a CPU not in the allowed set ...) so the node
  can say it clearly instead of failing.
- ``sleep_until(deadline_ns, busy_ns)``: absolute-deadline wait on CLOCK_MONOTONIC: sleep to
  ``deadline - busy``, then spin (the busy-wait slack trades CPU for wake-up precision).
- ``JitLedger(modules)``: numba dispatchers' compiled-signature counts, to show that nothing compiles
  after a node said it was ready (``compiled_since()``).
- ``freeze_heap()``: move every object alive now out of the cyclic garbage collector's reach.
- ``set_niceness(nice, pid)``: a process's nice for every thread and, where the kernel groups the
  scheduler by session (autogroup) and the process leads its own session, for its session group too.
"""
from __future__ import annotations

import ctypes
import gc
import os
import re
import threading
import time
from collections.abc import Iterable

_PR_SET_TIMERSLACK = 29


def apply_settings(cpus: Iterable[int] | None = None, fifo: bool = False, priority: int = 50,
                   timer_slack_ns: int = 0, nice: int | None = None) -> tuple[dict, list[str]]:
    """Apply the real-time settings that are asked for; returns (applied, refusals)."""
    applied: dict = {'sched': 'SCHED_OTHER'}
    refused: list[str] = []
    if cpus:
        _affinity(sorted(set(int(c) for c in cpus)), applied, refused)
    if timer_slack_ns > 0:
        libc = ctypes.CDLL(None, use_errno=True)
        if libc.prctl(_PR_SET_TIMERSLACK, ctypes.c_ulong(int(timer_slack_ns)), 0, 0, 0) == 0:
            applied['timer_slack_ns'] = int(timer_slack_ns)
        else:
            refused.append(f'timer slack {timer_slack_ns} ns refused: {os.strerror(ctypes.get_errno())}')
    if nice is not None:
        try:
            os.setpriority(os.PRIO_PROCESS, 0, int(nice))
            applied['nice'] = int(nice)
        except OSError as e:
            refused.append(f'nice {nice} refused: {e.strerror}')
    if fifo:
        _fifo(int(priority), applied, refused)
    return applied, refused


def _affinity(cpus: list[int], applied: dict, refused: list[str]) -> None:
    try:
        for tid in _threads():   # every thread: DDS's receive threads exist already
            os.sched_setaffinity(tid, cpus)
        applied['cpus'] = cpus
    except OSError as e:
        refused.append(f'CPU affinity {cpus} refused: {e.strerror} (allowed CPUs: '
                       f'{sorted(os.sched_getaffinity(0))})')


def _fifo(priority: int, applied: dict, refused: list[str]) -> None:
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))
    except OSError as e:
        why = e.strerror
        if e.errno in (1, 13):
            why += ' (needs CAP_SYS_NICE or an RLIMIT_RTPRIO >= the priority: `ulimit -r`)'
        refused.append(f'SCHED_FIFO priority {priority} refused: {why}; running SCHED_OTHER')
        return
    applied['sched'] = f'SCHED_FIFO:{priority}'
    # the process's other threads (DDS receive/event threads) one priority above the loop: a command that
    # arrives while the loop busy-waits is received at once, not after the tick
    helper = min(priority + 1, 99)
    n = _raise_helpers(helper)
    if n:
        applied['helper_threads'] = f'{n} at SCHED_FIFO:{helper}'


def receive_threads() -> list[int]:
    """Thread ids of this process's Fast DDS receive threads (``_RECEIVE_THREAD``), never the caller."""
    me = threading.get_native_id()
    return [tid for tid in _threads() if tid != me and _RECEIVE_THREAD.fullmatch(_thread_name(tid))]


def _thread_name(tid: int) -> str:
    try:
        with open(f'/proc/self/task/{tid}/comm') as f:
            return f.read().strip()
    except OSError:
        return ''


def _threads() -> list[int]:
    try:
        return [int(t) for t in os.listdir('/proc/self/task')]
    except OSError:
        return [0]


#: Fast DDS's receive threads (``dds.shm.<port>``, ``dds.udp.<port>``): they block on their socket or
#: shared-memory port, so above the loop they take a message at once and cannot starve it. Every other
#: thread (event and discovery threads, Python and numba threads) stays as it was: one of those at a
#: FIFO priority above a loop pinned to the same CPU could keep the loop from ever running.
_RECEIVE_THREAD = re.compile(r'dds\.(shm|udp)\.\d+')


def _raise_helpers(priority: int) -> int:
    """Fast DDS's receive threads (``_RECEIVE_THREAD``) to SCHED_FIFO ``priority``; returns how many."""
    n = 0
    for tid in receive_threads():
        try:
            os.sched_setscheduler(tid, os.SCHED_FIFO, os.sched_param(priority))
            n += 1
        except OSError:
            continue
    return n


def sleep_until(deadline_ns: int, busy_ns: int = 0) -> int:
    """Wait until CLOCK_MONOTONIC reaches ``deadline_ns``; returns the wake time [ns]."""
    mono = time.monotonic_ns
    wait = deadline_ns - mono()
    if wait > busy_ns:
        time.sleep((wait - busy_ns) * 1e-9)
    now = mono()
    while now < deadline_ns:
        now = mono()
    return now


def freeze_heap() -> None:
    """``gc.collect(); gc.freeze()``: the ~10^5 objects of numba/numpy/rclpy alive after start-up are
    never scanned again, so a full collection during the loop costs microseconds, not tens of ms."""
    gc.collect()
    gc.freeze()


class JitLedger:
    """Compiled-signature counts of every numba dispatcher defined in ``modules``."""

    def __init__(self, modules: Iterable) -> None:
        self.modules = list(modules)
        self.baseline: dict[str, int] = {}

    def dispatchers(self) -> dict:
        from numba.core.registry import CPUDispatcher

        out = {}
        for mod in self.modules:
            for name, obj in vars(mod).items():
                if isinstance(obj, CPUDispatcher) and getattr(obj, '__module__', None) == mod.__name__:
                    out[f'{mod.__name__}.{name}'] = obj
        return out

    def counts(self) -> dict[str, int]:
        return {name: len(d.signatures) for name, d in self.dispatchers().items()}

    def mark(self) -> dict[str, int]:
        """Remember the present counts (call when the node says it is ready); returns them."""
        self.baseline = self.counts()
        return self.baseline

    def compiled_since(self) -> dict[str, int]:
        """Signatures compiled since ``mark()``, per dispatcher (empty when none)."""
        now = self.counts()
        return {k: v - self.baseline.get(k, 0) for k, v in now.items() if v != self.baseline.get(k, 0)}


_AUTOGROUP_SWITCH = '/proc/sys/kernel/sched_autogroup_enabled'


def autogroup_enabled() -> bool:
    """True when the kernel schedules sessions as groups (``kernel.sched_autogroup_enabled = 1``)."""
    try:
        with open(_AUTOGROUP_SWITCH) as f:
            return f.read().strip() == '1'
    except OSError:
        return False


def set_niceness(nice: int, pid: int = 0) -> tuple[str, list[str]]:
    """Nice ``nice`` (>= 0: no privilege needed) for every thread of process ``pid`` (0: this one) and,
    when the kernel groups by session (autogroup) and the process leads its own session (the lab starts
    each process with setsid), for its session's group: with autogroup, nice orders only the threads of
    one session, so a niced process alone in its session still competed at full weight with the other
    sessions' processes.  Returns (what was done, refusals with their reasons)."""
    pid = pid or os.getpid()
    done, refused = [], []
    try:
        tids = [int(t) for t in os.listdir(f'/proc/{pid}/task')]
    except OSError:
        tids = [pid]
    try:
        for tid in tids:
            os.setpriority(os.PRIO_PROCESS, tid, nice)
        done.append(f'nice {nice}')
    except OSError as exc:
        refused.append(f'nice {nice}: {exc}')
    try:
        own_session = os.getsid(pid) == pid
    except OSError:
        own_session = False
    if own_session and autogroup_enabled():
        try:
            with open(f'/proc/{pid}/autogroup', 'w') as f:
                f.write(str(nice))
            done.append(f'session group nice {nice}')
        except OSError as exc:
            refused.append(f'session group nice {nice}: {exc}')
    return ', '.join(done), refused

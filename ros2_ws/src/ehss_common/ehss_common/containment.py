"""Children end with the process that started them (pure; Linux).

Every process the lab starts (``ehss_lab.runtime.ManagedProcess``, the CLI's recorder / replay / bridge,
``ehss_live.launch``) is started through :func:`popen` (or with :func:`preexec` as its ``preexec_fn``):

- the kernel's parent-death signal (``prctl(PR_SET_PDEATHSIG, SIGTERM)``): when the parent dies, even
  by SIGKILL, the child gets SIGTERM, which every node handles as a clean stop (the recorder finishes
  its bag and writes its summary, the plant stops its loop, the tuner restores its rigs). A parent that
  died between the fork and the ``prctl`` is caught by comparing the parent pid.
- SIGINT back at its default when the parent ignores it (a shell's background job does), or rclpy
  would never see the SIGINT a stop sends.

The parent-death signal fires when the *thread* that started the child ends, not only the process:
so it is set only for children started from the main thread (every CLI and test start); a child
started from another thread gets only the SIGINT reset and must be stopped by its starter.

Workers that Python starts itself (the tuner's spawn process pool) call :func:`watch_parent` in their
initializer: a daemon thread that ends the worker once its parent process is gone (reparented), which
does not depend on which thread started it.
"""
from __future__ import annotations

import ctypes
import os
import signal
import subprocess
import threading

PR_SET_PDEATHSIG = 1
#: what a child gets when its parent dies
DEATH_SIGNAL = signal.SIGTERM

try:   # resolved before any fork: the child only calls it
    _prctl = ctypes.CDLL(None, use_errno=True).prctl
    _prctl.argtypes = [ctypes.c_int, ctypes.c_ulong, ctypes.c_ulong, ctypes.c_ulong, ctypes.c_ulong]
except (OSError, AttributeError):  # not Linux
    _prctl = None


def preexec(death_signal: int | None = DEATH_SIGNAL):
    """A ``preexec_fn`` for ``subprocess.Popen``: the parent-death signal (main thread only, see the
    module docstring) and SIGINT at its default if ignored here."""
    parent = os.getpid()
    sigint_ignored = signal.getsignal(signal.SIGINT) == signal.SIG_IGN
    pdeath = death_signal if (_prctl is not None and death_signal
                              and threading.current_thread() is threading.main_thread()) else None

    def setup() -> None:   # in the child, between fork and exec: no allocation-heavy work
        if sigint_ignored:
            signal.signal(signal.SIGINT, signal.SIG_DFL)
        if pdeath is not None:
            _prctl(PR_SET_PDEATHSIG, int(pdeath), 0, 0, 0)
            if os.getppid() != parent:   # the parent died before the prctl: nobody would tell us
                os.kill(os.getpid(), int(pdeath))
    return setup


#: how often a :func:`watch_parent` worker looks at its parent [s]
WATCH_PERIOD_S = 0.2


def watch_parent(period: float = WATCH_PERIOD_S, exit_code: int = 143) -> threading.Thread | None:
    """End this process (``os._exit(exit_code)``) once the process that started it is gone (even
    SIGKILLed): a daemon thread compares ``os.getppid()`` every ``period`` s. For workers whose start
    this code does not control (a ``multiprocessing`` pool's initializer). Idempotent per process."""
    global _watcher
    if _watcher is not None and _watcher[0] == os.getpid():
        return _watcher[1]
    parent = os.getppid()
    if parent == 1:   # already orphaned
        os._exit(exit_code)

    def loop() -> None:
        import time
        while True:
            time.sleep(period)
            if os.getppid() != parent:
                os._exit(exit_code)
    t = threading.Thread(target=loop, name='ehss-watch-parent', daemon=True)
    t.start()
    _watcher = (os.getpid(), t)
    return t


_watcher: tuple[int, threading.Thread] | None = None


def popen(argv, **kwargs) -> subprocess.Popen:
    """``subprocess.Popen(argv, **kwargs)`` with :func:`preexec` (``death_signal=`` to change it)."""
    death = kwargs.pop('death_signal', DEATH_SIGNAL)
    if kwargs.get('preexec_fn') is not None:
        raise ValueError('containment.popen sets preexec_fn itself')
    kwargs['preexec_fn'] = preexec(death)
    return subprocess.Popen(argv, **kwargs)


def exit_code(returncode: int) -> int:
    """A child's ``Popen.returncode`` as this process's exit code: a child killed by signal N (a negative
    returncode) gives 128 + N, as a shell reports it (``sys.exit(-11)`` would exit 245)."""
    return 128 - returncode if returncode < 0 else returncode


def forward_stop_signals() -> dict:
    """SIGTERM and SIGHUP raise ``KeyboardInterrupt`` in the main thread, like SIGINT: a command
    stopped by a supervisor (SIGTERM) or a closed terminal (SIGHUP) runs the same clean-up as Ctrl-C
    (its ``finally`` blocks stop the children it started). Returns the previous handlers (for
    :func:`restore_signals`)."""
    old = {}
    for sig in (signal.SIGTERM, signal.SIGHUP):
        old[sig] = signal.signal(sig, signal.default_int_handler)
    return old


def restore_signals(old: dict) -> None:
    """Put back the handlers :func:`forward_stop_signals` replaced."""
    for sig, handler in old.items():
        signal.signal(sig, handler if handler is not None else signal.SIG_DFL)

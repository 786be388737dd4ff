"""Throttled logging of repeated events (pure): the first few pass, then at most one line per period.

::

    self._wd_log = Throttle()                          # 5 free, then at most 1 line a second
    ...
    note = self._wd_log()
    if note is not None:
        logger.warning('valve closed' + note)          # note: '' or ' (+N more in the last 1.2 s)'

Every node uses it for events that can repeat at loop rate (a line per tick would flood the log and
cost the loop its deadline): plant watchdog trips and reopenings, bad and refused commands, lockstep
timeouts; controller holds and time jumps; failed tuner episodes.
"""
from __future__ import annotations

import time
from collections.abc import Callable


class Throttle:
    """Let the first ``first`` events through, then one per ``period`` seconds (``clock``: monotonic s)."""

    def __init__(self, first: int = 5, period: float = 1.0,
                 clock: Callable[[], float] = time.monotonic) -> None:
        self.first, self.period, self.clock = int(first), float(period), clock
        self.count = 0            # events seen
        self._suppressed = 0      # since the last line
        self._last = -float('inf')

    def __call__(self) -> str | None:
        """Count one event; '' or a note on what was suppressed when it should be logged, None if not."""
        self.count += 1
        now = self.clock()
        if self.count <= self.first or now - self._last >= self.period:
            n, since = self._suppressed, now - self._last
            self._suppressed, self._last = 0, now
            return f' (+{n} more in the last {since:.3g} s)' if n else ''
        self._suppressed += 1
        return None

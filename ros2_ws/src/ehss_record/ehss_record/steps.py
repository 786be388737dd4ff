"""Step bookkeeping of recorded runs (pure numpy): where the last episode starts and which message
stands for each plant step. One copy, used by :mod:`ehss_record.traces` and :mod:`ehss_record.resim`."""

from __future__ import annotations

import numpy as np


def last_episode(steps: np.ndarray) -> int:
    """Index where the last run of increasing steps starts (after the last reset)."""
    drops = np.nonzero(np.diff(np.asarray(steps).astype(np.int64)) < 0)[0]
    return int(drops[-1] + 1) if drops.size else 0


def last_per_step(steps: np.ndarray) -> np.ndarray:
    """Indices of the last message of each distinct step, in increasing step order (a lockstep plant
    republishes a state after a timeout: the later message is the one the controller answered)."""
    steps = np.asarray(steps)
    if steps.size == 0:
        return np.zeros(0, dtype=np.int64)
    order = np.argsort(steps, kind='stable')
    s = steps[order]
    last = np.r_[s[1:] != s[:-1], True]
    return order[last]

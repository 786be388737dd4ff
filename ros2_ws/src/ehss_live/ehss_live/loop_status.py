"""The derived ``live/loop`` channel: the plant loop's counters as numbers (pure: no rclpy).

The plant reports its loop on ``/diagnostics`` as key/value strings (``late_commands``,
``missing_commands``, ...), which plots cannot use. The bridge turns the plant's status into one
JSON message per report, with the counters as numbers, the on-time count and fraction, and the
controller's active law and current limit (read from its parameters), so Foxglove plots and the
dashboard show them directly.
"""

from __future__ import annotations

import math
from typing import Any

#: numeric counters copied from the plant's diagnostics (missing keys are left out of a message)
COUNTERS = ['step', 'ticks', 'commands', 'late_commands', 'missing_commands', 'bad_commands',
            'stale_commands', 'watchdog_trips', 'lockstep_timeouts', 'overruns', 'skipped_ticks',
            'on_time_commands', 'achieved_rate_hz', 'period_err_p50_us', 'period_err_p99_us',
            'period_err_max_us', 'cpu_percent']

LOOP_SCHEMA: dict[str, Any] = {
    'title': 'ehss_live/LoopStatus',
    'description': "The plant loop's counters (cumulative since the plant's start or last reset), "
                   'from its /diagnostics report, plus the controller law and current limit.',
    'type': 'object',
    'properties': {
        **{k: {'type': 'number'} for k in COUNTERS},
        'on_time_fraction': {'type': 'number', 'description': 'on_time_commands / ticks answered'},
        'mode': {'type': 'string', 'description': 'realtime | lockstep'},
        'level': {'type': 'integer', 'description': 'diagnostic level 0 OK, 1 WARN, 2 ERROR'},
        'message': {'type': 'string'},
        'controller': {'type': 'string', 'description': "the controller node's active law"},
        'current_limit': {'type': 'number', 'description': "controller current limit [A] (absent when off)"},
        'current_limit_low': {'type': 'number', 'description': '-current_limit [A], for plots'},
        'report_time': {'type': 'number', 'description': 'receive time of the report [s since epoch]'},
    },
}


def _number(text: str) -> float | None:
    try:
        v = float(text)
    except (TypeError, ValueError):
        return None
    return v if math.isfinite(v) else None


def loop_message(values: dict[str, str], *, level: int = 0, message: str = '',
                 controller: dict[str, Any] | None = None, received_s: float = 0.0) -> dict[str, Any]:
    """One ``live/loop`` message from the plant status's key/value strings.

    On-time commands are taken from ``on_time_commands`` when the plant reports it, else counted as
    ``ticks - missing_commands`` (every tick that found the answer to the state it published).
    """
    out: dict[str, Any] = {}
    for k in COUNTERS:
        v = _number(values.get(k, ''))
        if v is not None:
            out[k] = v
    if 'mode' in values:
        out['mode'] = values['mode']
    ticks = out.get('ticks')
    if 'on_time_commands' not in out and ticks is not None and 'missing_commands' in out:
        out['on_time_commands'] = max(0.0, ticks - out['missing_commands'])
    if ticks and 'on_time_commands' in out:
        out['on_time_fraction'] = min(1.0, out['on_time_commands'] / ticks)
    out['level'] = int(level)
    out['message'] = message
    out['report_time'] = received_s
    out.update(controller_fields(controller or {}))
    return out


def controller_fields(params: dict[str, Any]) -> dict[str, Any]:
    """``controller`` and the current-limit fields from the controller's parameter values."""
    out: dict[str, Any] = {}
    if isinstance(params.get('controller'), str):
        out['controller'] = params['controller']
    lim = params.get('current_limit')
    if isinstance(lim, int | float) and not isinstance(lim, bool) and lim > 0 and math.isfinite(lim):
        out['current_limit'] = float(lim)
        out['current_limit_low'] = -float(lim)
    return out


def pick_plant_status(statuses: list[tuple[str, str, int, str, dict[str, str]]],
                      plant_fqn: str) -> tuple[int, str, dict[str, str]] | None:
    """The plant's loop status among ``(name, hardware_id, level, message, values)`` entries:
    the one whose hardware id is the plant node's full name, else one named ``...plant loop``."""
    fallback = None
    for name, hw, level, message, values in statuses:
        if hw == plant_fqn:
            return level, message, values
        if fallback is None and name.endswith('plant loop'):
            fallback = (level, message, values)
    return fallback

"""The shipped Foxglove layout (docs/foxglove/ehss-lab.json), built here so that it names only
channels and fields the bridge serves (pure: no rclpy).

The file is in the layout format Foxglove and Lichtblick import ("Import layout from file":
``configById`` per panel, a ``layout`` split tree). Regenerate it with
``python -m ehss_live.layout > docs/foxglove/ehss-lab.json`` (``--namespace`` for another rig).
"""

from __future__ import annotations

import argparse
import json
from typing import Any

from .channels import LOOP_CHANNEL, resolve


def _series(path: str, label: str, color: str | None = None) -> dict[str, Any]:
    s = {'value': path, 'enabled': True, 'timestampMethod': 'receiveTime', 'label': label}
    if color:
        s['color'] = color
    return s


def _plot(title: str, series: list[dict[str, Any]], min_y: float | None = None,
          max_y: float | None = None) -> dict[str, Any]:
    cfg: dict[str, Any] = {
        'foxglovePanelTitle': title, 'paths': series, 'showXAxisLabels': True, 'showYAxisLabels': True,
        'showLegend': True, 'legendDisplay': 'floating', 'showPlotValuesInLegend': True, 'isSynced': True,
        'xAxisVal': 'timestamp', 'followingViewWidth': 20, 'sidebarDimension': 240,
    }
    if min_y is not None:
        cfg['minYValue'] = min_y
    if max_y is not None:
        cfg['maxYValue'] = max_y
    return cfg


def build(namespace: str = '/ehss') -> dict[str, Any]:
    """The layout for a rig in ``namespace``."""
    t = {n: resolve(n, namespace) for n in ('plant_state', 'reference', 'controller_state', LOOP_CHANNEL)}
    ps, ref, cs, loop = t['plant_state'], t['reference'], t['controller_state'], t[LOOP_CHANNEL]
    panels = {
        'Plot!position': _plot('Position vs reference [m]', [
            _series(f'{ps}.position', 'position x3', '#1565c0'),
            _series(f'{ref}.r', 'reference r', '#ef6c00')]),
        'Plot!current': _plot('Valve current and the current limit [A]', [
            _series(f'{ps}.current', 'applied current', '#1565c0'),
            _series(f'{cs}.output', 'command u', '#ef6c00'),
            _series(f'{loop}.current_limit', '+limit', '#c62828'),
            _series(f'{loop}.current_limit_low', '-limit', '#c62828')]),
        'Plot!error': _plot('Tracking error e1 = x3 - r [m]', [_series(f'{cs}.e1', 'e1', '#2e7d32')]),
        'Plot!pressure': _plot('Load pressure x1 [Pa]', [
            _series(f'{ps}.load_pressure', 'measured', '#6a1b9a'),
            _series(f'{ps}.true_load_pressure', 'true', '#8d6e63')]),
        'Plot!counters': _plot('Loop: commands on time / late / missing (cumulative)', [
            _series(f'{loop}.on_time_commands', 'on time', '#2e7d32'),
            _series(f'{loop}.late_commands', 'late', '#ef6c00'),
            _series(f'{loop}.missing_commands', 'missing', '#c62828')]),
        'Plot!on_time': _plot('Loop: on-time fraction', [
            _series(f'{loop}.on_time_fraction', 'on time / ticks', '#2e7d32')], 0.0, 1.0),
        'RawMessages!loop': {'topicPath': loop, 'diffEnabled': False, 'diffMethod': 'custom',
                             'diffTopicPath': '', 'showFullMessageForDiff': False, 'expansion': 'all'},
    }
    tree = {
        'direction': 'row', 'splitPercentage': 62,
        'first': {'direction': 'column', 'splitPercentage': 34, 'first': 'Plot!position',
                  'second': {'direction': 'column', 'splitPercentage': 50, 'first': 'Plot!current',
                             'second': 'Plot!error'}},
        'second': {'direction': 'column', 'splitPercentage': 25, 'first': 'Plot!pressure',
                   'second': {'direction': 'column', 'splitPercentage': 33, 'first': 'Plot!counters',
                              'second': {'direction': 'column', 'splitPercentage': 40,
                                         'first': 'Plot!on_time', 'second': 'RawMessages!loop'}}},
    }
    return {'configById': panels, 'globalVariables': {}, 'userNodes': {}, 'playbackConfig': {'speed': 1},
            'layout': tree}


def text(namespace: str = '/ehss') -> str:
    """The layout file's text (indented JSON, newline at the end)."""
    return json.dumps(build(namespace), indent=2) + '\n'


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog='python -m ehss_live.layout', description=__doc__.split('\n\n')[0])
    p.add_argument('--namespace', default='/ehss', help='rig namespace (default /ehss)')
    print(text(p.parse_args(argv).namespace), end='')
    return 0


if __name__ == '__main__':
    raise SystemExit(main())

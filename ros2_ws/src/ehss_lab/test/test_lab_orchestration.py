"""ehss_lab.orchestration, pure parts: the JSON lines the nodes print, node arguments, the demo's
summary. (The Orchestrator itself drives real nodes in tests/test_replay.py's demo runs.)"""

from __future__ import annotations

import math
from pathlib import Path

from ehss_lab import orchestration as orc


def test_last_json_takes_the_last_parsable_line_with_the_prefix() -> None:
    text = ('[INFO] ehss_plant summary: {"ticks": 1}\nnoise\n'
            '[INFO] [123] ehss_plant summary: {"ticks": 2, "late_commands": 3}\n'
            'ehss_plant summary: {broken\n{"recorder": {"messages": 7}}\n')
    assert orc.last_json(text, 'ehss_plant summary: ') == {'ticks': 2, 'late_commands': 3}
    assert orc.last_json(text, '{"recorder":') == {'recorder': {'messages': 7}}
    assert orc.last_json('nothing', '{"recorder":') is None


def test_node_arguments_of_an_episode() -> None:
    opts = orc.EpisodeOptions(duration=2.0, controller='smc', reference='sine:0.05,1', disturbance=0.0,
                              plant_param=['seed:=3'], controller_param=['x:=1'])
    plant, ctrl = orc._node_args(opts, 'pid', 'lockstep', 2000)
    assert plant == ['-p', 'mode:=lockstep', '-p', 'disturbance:=constant', '-p', 'dist_amplitude:=0.0',
                     '-p', 'paused:=true', '-p', 'max_steps:=2000',
                     '-p', 'seed:=3']
    assert ctrl == ['-p', 'controller:=pid', '-p', 'reference:=sine:0.05,1', '-p', 'x:=1']
    plant_rt, _ = orc._node_args(orc.EpisodeOptions(), 'backstepping', 'realtime', 20000)
    assert 'paused:=true' not in plant_rt and 'dist_amplitude:=0.1' in plant_rt
    assert not any(a.startswith('qos_depth') for a in plant_rt + plant + ctrl)  # the nodes' default depth


SCORE = {'steps': 2001, 'duration': 2.0, 'objective': 0.8904, 'objective_error': 0.8,
         'objective_effort': 0.09, 'rms_error': 1e-3, 'max_error': 0.2, 'steady_state_error': 1e-5,
         'settling_time': float('nan'),
         'max_abs_u': 0.01, 'saturation_fraction': 0.25, 'tv_u_per_s': 3.0}


def test_summary_lines_for_both_modes_and_the_json_record() -> None:
    opts = orc.EpisodeOptions(duration=2.0)
    bag, png, logs = Path('/r/bag'), Path('/r/demo.png'), Path('/r/logs')
    plant = {'achieved_rate_hz': 999.9, 'period_err_p50_us': 40.0, 'period_err_p99_us': 300.0,
             'period_err_max_us': 900.0, 'late_commands': 5, 'missing_commands': 4, 'watchdog_trips': 0,
             'overruns': 1, 'cpu_percent': 30.0}
    rt = orc.format_summary(opts, 'realtime', SCORE, plant, {'messages': 12000, 'step_gaps': 0}, 2.5,
                            'max |dx3| 0 m (exact)', bag, png, logs, 11000, {'nonfinite_from_step': 7})
    text = '\n'.join(rt)
    assert '== ehss demo: backstepping, 0.2 m step, d = 0.1 m/s, realtime, 2.00 s (2000 steps) ==' in text
    assert 'objective (eq. 5.1)   0.8904' in text and 'settling n/a s' in text
    assert 'late commands 5, missing 4' in text and '999.9 Hz' in text and 'p99 300 us' in text
    assert 'WARNING' in text and 'from step 7' in text and '12000 messages, 0 lost' in text
    assert rt[-1].startswith('next: tools/ehss plot') and f'figure                {png}' in rt
    ls = '\n'.join(orc.format_summary(opts, 'lockstep', SCORE, {'lockstep_timeouts': 0}, {}, 0.5, 'x', bag,
                                      png, logs, 11000, {}))
    assert '4000 steps/s (0.5 s wall for 2 s simulated, x4.0 real time)' in ls and 'timeouts 0' in ls
    assert '11000 messages, n/a lost' in ls and 'WARNING' not in ls
    rec = orc.summary_record(opts, 'lockstep', SCORE, {}, {}, 'x', 0.5, bag, png, [Path('/r/bag_smc')])
    assert rec['score']['settling_time'] is None and rec['compared'] == ['/r/bag_smc']
    assert rec['score']['objective'] == 0.8904 and not math.isnan(rec['wall_time'])
    assert orc.fmt(None) == 'n/a' and orc.fmt(float('inf')) == 'n/a' and orc.fmt(0.12345, '.2f') == '0.12'


def test_realtime_summary_leads_with_on_time_and_warns_below_99_percent() -> None:
    opts = orc.EpisodeOptions(duration=2.0)
    bag, png, logs = Path('/r/bag'), Path('/r/demo.png'), Path('/r/logs')
    good = {'ticks': 2000, 'on_time_commands': 1999, 'late_commands': 1, 'missing_commands': 0,
            'on_time_fraction': 0.9995}
    lines = orc.format_summary(opts, 'realtime', SCORE, good, {}, 2.0, 'x', bag, png, logs, 1, {},
                               lockstep=0.8904)
    assert lines[2].startswith('on time               99.95 % of 2000 commands (late 1, missing 0)')
    assert 'realtime / lockstep objective 1.0000 (lockstep 0.8904)' in lines[2]
    assert not any('WARNING' in ln for ln in lines)
    bad = {**good, 'on_time_commands': 1500, 'late_commands': 400, 'missing_commands': 100,
           'on_time_fraction': 0.75}
    text = '\n'.join(orc.format_summary(opts, 'realtime', SCORE, bad, {}, 2.0, 'x', bag, png, logs, 1, {},
                                        lockstep=0.5))
    assert 'WARNING               only 75.00 % of the commands were on time (< 99 %)' in text
    assert 'realtime / lockstep objective 1.7808' in text
    ls = orc.format_summary(opts, 'lockstep', SCORE, {}, {}, 0.5, 'x', bag, png, logs, 1, {}, lockstep=0.8904)
    assert ls[2] == 'lockstep              objective / model objective 1.000000 (model 0.8904)'


def test_realtime_options_reach_the_nodes_and_the_composed_rig_gets_a_scoped_params_file(tmp_path) -> None:
    opts = orc.EpisodeOptions(rt=True, command_timing='arrival')
    plant, ctrl = orc._node_args(opts, 'smc', 'realtime', 20000)
    assert 'rt_sched_fifo:=true' in plant and 'command_timing:=arrival' in plant
    assert 'rt_sched_fifo:=true' in ctrl and 'rt_priority:=65' in ctrl
    lockstep_plant, _ = orc._node_args(opts, 'smc', 'lockstep', 20000)
    assert 'rt_sched_fifo:=true' not in lockstep_plant   # real-time settings are for realtime runs
    f = orc.scoped_params_file(tmp_path / 'p.yaml', {'ehss_plant': ['-p', 'mode:=lockstep', '-p', 'seed:=3'],
                                                      'ehss_controller': ['-p', 'controller:=pid']})
    import yaml
    data = yaml.safe_load(f.read_text())
    assert data == {'/**/ehss_plant': {'ros__parameters': {'mode': 'lockstep', 'seed': 3}},
                    '/**/ehss_controller': {'ros__parameters': {'controller': 'pid'}}}
    assert orc.placement_cpus('none') == (None, None, None)
    import os
    rec, pl, ct = orc.placement_cpus('auto')     # auto = pair on two or more CPUs, with or without --rt
    assert pl == ct and (rec is None or rec != pl)                      # pair: plant with controller
    assert (pl is None) == (len(os.sched_getaffinity(0)) < 2)

"""Reproduce the paper's study on the HIL lab and write a report under docs/results/.

Stages (each prints progress; every number lands in docs/results/results.json):

1. **Table 2** — eight ABC runs (seeds 1..8) of the adaptive backstepping gains (lambda, gamma1) on the
   paper's settings (colony 50, 100 cycles, 9 <= lambda <= 16, 1e-10 <= gamma1 <= 1e-7, G1 = G2 = 1,
   F_max = 10, step 0.2 m with d = 0.1 m/s, 20 s at 1 kHz), with canonical ABC (phi in [-1, 1]) and with
   the paper's phi in [0, 1]; model evaluator (the plant and control-law kernels the nodes run).
2. **Tuning per reference** — one canonical ABC run (seed 1) per reference for the backstepping law
   (the step 0.2 m reuses the best Table 2 run) and for the 1 kHz variant ``backstepping_dt``.
3. **HIL episodes** — for every reference x {BSC untuned, BSC + ABC, SMC, PID, BSC-1kHz + ABC}: one
   lockstep episode over ROS (plant and controller nodes as separate processes), recorded to a
   rosbag2/MCAP bag, plotted in the style of the paper's figures 5-10.
4. **Report** — docs/results/README.md: Table 2 next to the paper's values, the per-reference table,
   the figures, and what the lab measures for each claim of the paper's section 5.

Usage: tools/ehss reproduce [--quick] [--out DIR] (see --help).
"""

from __future__ import annotations

import argparse
import json
import math
import os
import platform
import subprocess
import sys
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
INSTALL = ROOT / 'ros2_ws' / 'install'

#: the paper's four experiments: reference spec and the constant velocity disturbance d [m/s]
REFERENCES: dict[str, tuple[str, float]] = {
    'step_0.2': ('step:amplitude=0.2,t0=0', 0.1),
    'step_0.3': ('step:amplitude=0.3,t0=0', 0.0),
    'sine': ('sine:amplitude=0.05,omega=1,phase=0', 0.0),
    'multisine': ('multisine:amplitude=0.05,omegas=1;2;3', 0.0),
}
REFERENCE_TITLES = {
    'step_0.2': 'r = 0.2 m step, d = 0.1 m/s (paper figs. 5-6)',
    'step_0.3': 'r = 0.3 m step (paper figs. 7-8)',
    'sine': 'r = 0.05 sin t (paper fig. 10)',
    'multisine': 'r = 0.05 (sin t + sin 2t + sin 3t) (paper fig. 9)',
}
#: Table 2 of the paper
PAPER_TABLE2 = {
    'objective': [2.1368, 2.1368, 2.1368, 2.1368, 2.1369, 2.1368, 2.1368, 2.1369],
    'gamma1': [1e-10] * 8,
    'lambda': [13.5585, 13.5580, 13.5583, 13.5585, 13.5580, 13.5585, 13.5581, 13.5589],
}
BSC_NAMES = ['lambda', 'gamma1']
BSC_LOWER, BSC_UPPER, BSC_LOG = [9.0, 1e-10], [16.0, 1e-7], [False, True]


@dataclass
class Settings:
    """Budget of a reproduction run."""

    colony: int = 50
    cycles: int = 100
    seeds: tuple[int, ...] = (1, 2, 3, 4, 5, 6, 7, 8)
    duration: float = 20.0
    tune_cycles: int = 100       # per-reference tuning runs
    dt_cycles: int = 40          # backstepping_dt tuning (more gains; each cycle is a bigger batch)


QUICK = Settings(colony=10, cycles=3, seeds=(1, 2), duration=4.0, tune_cycles=3, dt_cycles=2)


def log(msg: str) -> None:
    print(f'[reproduce {time.strftime("%H:%M:%S")}] {msg}', flush=True)


def plant_for(ref_key: str, duration: float):
    """PlantParams of an experiment: Table 1 + contact load, d as in REFERENCES."""
    from ehss_plant.model import PlantParams

    d = REFERENCES[ref_key][1]
    if d:
        return PlantParams(disturbance='constant', dist_amplitude=d)
    return PlantParams()


def spec_for(law: str, ref_key: str, duration: float, base: dict | None = None, seed: int = 0):
    from ehss_tuner.evaluators import EpisodeSpec

    return EpisodeSpec(law=law, base_gains=dict(base or {}), plant=plant_for(ref_key, duration),
                       reference=REFERENCES[ref_key][0], duration=duration, seed=seed)


def tunable(law: str) -> tuple[list[str], list[float], list[float], list[bool]]:
    """Names and search box of a law's tuned gains (from laws.GAIN_TABLE tune ranges)."""
    from ehss_controller import laws

    names, lo, hi, logs = [], [], [], []
    for g in laws.GAIN_TABLE[law]:
        if g.tune is None:
            continue
        names.append(g.name)
        lo.append(g.tune[0])
        hi.append(g.tune[1])
        logs.append(g.tune[0] > 0 and g.tune[1] / g.tune[0] >= 100)
    return names, lo, hi, logs


def run_abc(names, lower, upper, log_scale, spec, *, seed: int, colony: int, cycles: int,
            phi_paper: bool = False, label: str = '') -> dict:
    """One ABC run on the model evaluator; returns best gains, objective, evaluations, wall time."""
    from ehss_tuner.abc import ABC
    from ehss_tuner.evaluators import ModelEvaluator

    t0 = time.perf_counter()
    opt = ABC(lower, upper, seed=seed, colony_size=colony, max_cycles=cycles, log_scale=log_scale,
              phi_paper=phi_paper)

    def progress(rec) -> None:
        if rec.cycle % max(1, cycles // 5) == 0 or rec.cycle == cycles:
            log(f'  {label} cycle {rec.cycle}/{cycles}: best {rec.best_f:.6g} ({rec.evaluations} evals)')

    with ModelEvaluator(names, spec) as ev:
        res = opt.run(ev, callback=progress)
    return {'seed': seed, 'phi_paper': phi_paper, 'objective': float(res.f),
            'gains': dict(zip(names, [float(v) for v in res.x], strict=True)),
            'evaluations': int(res.evaluations), 'cycles': int(res.cycles),
            'wall_s': time.perf_counter() - t0, 'stop_reason': res.stop_reason}


def table2(st: Settings) -> dict:
    """Stage 1: eight seeds x {canonical, paper phi} on the paper's step experiment."""
    from ehss_controller import laws

    base = {k: v for k, v in zip(laws.gain_names('backstepping'),
                                 laws.gain_vector('backstepping').tolist(), strict=True)}
    spec = spec_for('backstepping', 'step_0.2', st.duration, base)
    out = {}
    for variant, phi_paper in (('canonical', False), ('paper_phi', True)):
        runs = []
        for s in st.seeds:
            log(f'Table 2 [{variant}] seed {s}')
            runs.append(run_abc(BSC_NAMES, BSC_LOWER, BSC_UPPER, BSC_LOG, spec, seed=s, colony=st.colony,
                                cycles=st.cycles, phi_paper=phi_paper, label=f'{variant} s{s}'))
        out[variant] = runs
    return out


def tune_references(st: Settings, t2: dict) -> dict:
    """Stage 2: tuned gains per reference for backstepping (ABC, canonical, seed 1) and backstepping_dt."""
    from ehss_controller import laws

    tuned: dict[str, dict] = {}
    best_step = min(t2['canonical'], key=lambda r: r['objective'])
    for key in REFERENCES:
        tuned[key] = {}
        if key == 'step_0.2':
            tuned[key]['backstepping'] = {**best_step, 'source': 'best Table 2 run (canonical ABC)'}
        else:
            log(f'tuning backstepping on {key}')
            spec = spec_for('backstepping', key, st.duration)
            tuned[key]['backstepping'] = run_abc(BSC_NAMES, BSC_LOWER, BSC_UPPER, BSC_LOG, spec, seed=1,
                                                 colony=st.colony, cycles=st.tune_cycles, label=key)
        if 'backstepping_dt' in laws.GAIN_TABLE:
            names, lo, hi, logs = tunable('backstepping_dt')
            log(f'tuning backstepping_dt on {key} ({len(names)} gains)')
            spec = spec_for('backstepping_dt', key, st.duration)
            tuned[key]['backstepping_dt'] = run_abc(names, lo, hi, logs, spec, seed=1, colony=st.colony,
                                                    cycles=st.dt_cycles, label=f'bsc-dt {key}')
    return tuned


def controllers_for(key: str, tuned: dict) -> list[tuple[str, str, dict]]:
    """(label, law, gains) of the final runs on one reference."""
    from ehss_controller import laws

    rows = [('BSC', 'backstepping', {}),
            ('BSC+ABC', 'backstepping', tuned[key]['backstepping']['gains']),
            ('SMC', 'smc', {}),
            ('PID', 'pid', {})]
    if 'backstepping_dt' in laws.GAIN_TABLE:
        rows.append(('BSC-1kHz+ABC', 'backstepping_dt', tuned[key]['backstepping_dt']['gains']))
    return rows


class Rig:
    """Plant (lockstep) and controller nodes as separate processes, plus a HIL evaluator client."""

    def __init__(self, out: Path) -> None:
        self.out = out
        self.procs: list[subprocess.Popen] = []
        self.logs = []
        env = dict(os.environ, ROS_AUTOMATIC_DISCOVERY_RANGE='LOCALHOST', ROS_LOCALHOST_ONLY='1',
                   PYTHONUNBUFFERED='1')
        (out / 'logs').mkdir(parents=True, exist_ok=True)
        for pkg, exe, args in (
                ('ehss_plant', 'plant', ['--ros-args', '-p', 'mode:=lockstep', '-p', 'autostart:=false']),
                ('ehss_controller', 'controller', ['--ros-args', '-p', 'use_sim_time:=true'])):
            fh = open(out / 'logs' / f'{exe}.log', 'wb')  # noqa: SIM115 - closed in close()
            self.logs.append(fh)
            self.procs.append(subprocess.Popen([str(INSTALL / pkg / 'lib' / pkg / exe), *args], env=env,
                                               stdout=fh, stderr=subprocess.STDOUT, start_new_session=True))
        import rclpy

        self.context = rclpy.Context()
        rclpy.init(context=self.context)
        self.evaluators: dict[tuple, object] = {}

    def episode(self, key: str, law: str, gains: dict, duration: float, bag: Path) -> dict:
        from ehss_tuner.evaluators import EpisodeSpec, HilEvaluator

        if 'hil' not in self.evaluators:
            self.evaluators['hil'] = HilEvaluator([], EpisodeSpec(), context=self.context, timeout=20.0)
            if not self.evaluators['hil'].available(timeout=30.0):
                raise RuntimeError('plant/controller services did not come up (see logs/)')
        ev = self.evaluators['hil']
        ev.spec = EpisodeSpec(law=law, base_gains=dict(gains), reference=REFERENCES[key][0],
                              duration=duration, seed=1)
        d = REFERENCES[key][1]
        ev._set(ev.cli_plant_set, {'disturbance': 'constant' if d else 'none', 'dist_amplitude': float(d)},
                'set plant disturbance')
        return ev.run_episode([], record_path=str(bag), controller=law)

    def close(self) -> None:
        import signal

        import rclpy

        for ev in self.evaluators.values():
            ev.close()
        rclpy.try_shutdown(context=self.context)
        for p in self.procs:
            if p.poll() is None:
                p.send_signal(signal.SIGINT)
        for p in self.procs:
            try:
                p.wait(timeout=10)
            except subprocess.TimeoutExpired:
                p.kill()
                p.wait()
        for fh in self.logs:
            fh.close()


def plot_reference(out: Path, key: str, runs: dict) -> None:
    """The figure of one reference from its runs' bags; each run gets the bag's score (``bag_score``)."""
    sys.path.insert(0, str(ROOT / 'tools'))
    from ehss_cli.plot import make_report

    labels = [label for label in runs if label != 'figure']
    bags = [Path(runs[label]['bag']) for label in labels]
    bags = [b if b.is_absolute() else ROOT / b for b in bags]
    png, rows = make_report(bags, labels, out / f'fig_{key}.png', REFERENCE_TITLES[key])
    for row, label in zip(rows, labels, strict=True):
        runs[label]['bag_score'] = row['score']
    runs['figure'] = png.name


def hil_runs(st: Settings, tuned: dict, out: Path) -> dict:
    """Stage 3: every final run as a lockstep HIL episode, recorded and plotted per reference."""
    results: dict[str, dict] = {}
    rig = Rig(out)
    try:
        for key in REFERENCES:
            results[key] = {}
            for label, law, gains in controllers_for(key, tuned):
                bag = out / 'bags' / f'{key}_{label.replace("+", "_")}'
                if bag.exists():
                    import shutil
                    shutil.rmtree(bag)
                log(f'HIL episode {key} / {label} ({law})')
                m = rig.episode(key, law, gains, st.duration, bag)
                results[key][label] = {'law': law, 'gains': gains, 'hil': m, 'bag': str(bag.relative_to(ROOT))
                                       if bag.is_relative_to(ROOT) else str(bag)}
            plot_reference(out, key, results[key])
    finally:
        rig.close()
    return results


def model_runs(st: Settings, tuned: dict) -> dict:
    """The same final runs on the in-process model (to compare with HIL: they must agree)."""
    from ehss_tuner.evaluators import ModelEvaluator

    out: dict[str, dict] = {}
    for key in REFERENCES:
        out[key] = {}
        for label, law, gains in controllers_for(key, tuned):
            with ModelEvaluator([], spec_for(law, key, st.duration, gains, seed=1)) as ev:
                _, m = ev.episode([])
            out[key][label] = m
    return out


def machine() -> dict:
    import numba
    import scipy

    try:
        cpu = next(line.split(':', 1)[1].strip() for line in open('/proc/cpuinfo') if 'model name' in line)
    except (OSError, StopIteration):
        cpu = platform.processor()
    try:
        commit = subprocess.run(['git', 'rev-parse', '--short', 'HEAD'], cwd=ROOT, capture_output=True,
                                text=True, timeout=10).stdout.strip()
        dirty = subprocess.run(['git', 'status', '--porcelain', '--', 'ros2_ws', 'tools'], cwd=ROOT,
                               capture_output=True, text=True, timeout=10).stdout.strip()
        commit += ' + uncommitted changes' if dirty else ''
    except (OSError, subprocess.SubprocessError):
        commit = ''
    return {'cpu': cpu, 'cpus': os.cpu_count(), 'python': platform.python_version(),
            'numpy': np.__version__, 'scipy': scipy.__version__, 'numba': numba.__version__,
            'platform': platform.platform(), 'commit': commit}


def fmt(v: float, spec: str = '.4g') -> str:
    return 'n/a' if v is None or (isinstance(v, float) and not math.isfinite(v)) else format(v, spec)


#: TV of u in steady state counts as "no higher than" another's within this margin (round-off level)
TV_REL, TV_ABS = 1.05, 1e-6  # [-], [A/s]


def _metric(hil: dict, key: str, label: str, name: str) -> float | None:
    r = hil.get(key, {}).get(label)
    if r is None:
        return None
    v = r.get('bag_score', r['hil']).get(name, r['hil'].get(name))
    return None if v is None else float(v)


def _known(*vals) -> bool:
    return all(v is not None and math.isfinite(v) for v in vals)


def _tv_within(a: float, b: float) -> bool:
    """Steady-state TV(u) ``a`` no higher than ``b`` within the round-off margin TV_REL, TV_ABS."""
    return a <= TV_REL * b + TV_ABS


def _verdict(rows: list[dict]) -> str:
    decided = [r['holds'] for r in rows if r['holds'] is not None]
    if not decided:
        return 'cannot decide (not measurable in these runs)'
    n, m = sum(decided), len(decided)
    return 'agrees' if n == m else 'does NOT agree' if n == 0 else f'agrees on {n} of {m} references only'


def _slower(a: float | None, b: float | None) -> bool | None:
    """Settling time a later than b; a run that never settles (None/NaN) is slower than one that does."""
    if _known(a, b):
        return a >= b
    if not _known(a) and not _known(b):
        return None
    return not _known(a)


def claims(hil: dict) -> list[dict]:
    """What the lab measures for each claim of the paper's section 5: per reference the measured values
    (``cols``), whether the claim holds there (None = not measurable), a verdict and a data-driven note."""
    keys = [k for k in REFERENCES if k in hil]
    out = []

    def claim(text, measure, cols, rows, note):
        out.append({'claim': text, 'measure': measure, 'cols': cols, 'rows': rows, 'verdict': _verdict(rows),
                    'note': note})

    labels = ('BSC', 'BSC+ABC', 'SMC', 'BSC-1kHz+ABC')
    rows = []
    for k in keys:
        tv = {lab: _metric(hil, k, lab, 'tv_u_per_s_ss') for lab in labels}
        a, b = tv['BSC+ABC'], tv['SMC']
        rows.append({'ref': k, 'values': [tv[lab] for lab in labels],
                     'holds': (_tv_within(a, b) and b > TV_ABS) if _known(a, b) else None})
    sat = {k: _metric(hil, k, 'BSC+ABC', 'steady_state_saturation_fraction') for k in keys}
    bang = [k for k, v in sat.items() if v is not None and v > 0.5]
    calm = [r['ref'] for r in rows if _known(r['values'][2], r['values'][3])
            and _tv_within(r['values'][2], r['values'][3])]
    note = (f"SMC (with its boundary layer) does not chatter on {', '.join(calm)}: its steady-state TV(u) is "
            'no higher than that of the smooth 1 kHz backstepping variant. ' if calm else '')
    if bang:
        note += (f'BSC+ABC sits at the current limit for most of the steady state on {", ".join(bang)} '
                 '(ABC picks lambda in the paper\'s box 9..16, where the sampled law is bang-bang at 1 kHz: '
                 'docs/backstepping-1khz.md); that is the opposite of a smooth signal.')
    claim('BSC gives a smooth control signal, SMC chatters (figs. 6, 8)',
          'total variation of u per second in the steady-state window (last 25 %) [A/s]; holds where '
          f'TV(BSC+ABC) <= {TV_REL} TV(SMC) + {TV_ABS:g} and SMC chatters (TV(SMC) > {TV_ABS:g})',
          [f'TV {lab}' for lab in labels], rows, note)

    rows = []
    for k in keys:
        v = [_metric(hil, k, lab, 'steady_state_saturation_fraction')
             for lab in ('BSC', 'BSC+ABC', 'BSC-1kHz+ABC')]
        rows.append({'ref': k, 'values': v, 'holds': max(v[:2]) < 0.05 if _known(*v[:2]) else None})

    def at_limit(col: int) -> str:
        refs = [r['ref'] for r in rows if _known(r['values'][col]) and r['values'][col] > 0.05]
        return ', '.join(refs) or 'no reference'
    note = (f'At the limit in steady state: BSC on {at_limit(0)}, BSC+ABC on {at_limit(1)}, BSC-1kHz+ABC on '
            f'{at_limit(2)}. The discrete-time study (docs/paper-notes.md) shows why: with lambda in the '
            "paper's ABC box the error dynamics are too fast for a 1 kHz zero-order hold.")
    claim('the paper\'s backstepping law keeps u bounded and smooth at the 1 kHz card rate (implied by '
          'its HIL setting)', 'share of steady-state ticks at the 10 mA current limit; holds below 5 % for '
          'BSC and BSC+ABC (BSC-1kHz+ABC shown for comparison)',
          ['BSC', 'BSC+ABC', 'BSC-1kHz+ABC'], rows, note)

    rows = []
    for k in ('sine', 'multisine'):
        if k not in hil:
            continue
        e, amp = _metric(hil, k, 'SMC', 'max_error'), 0.05
        rows.append({'ref': k, 'values': [e, e / amp if _known(e) else None],
                     'holds': (not _known(e)) or e > amp})
    stable = [r['ref'] for r in rows if r['holds'] is False]
    note = (f"The lab's SMC (a standard design for the third-order system, docs/controllers.md) stays within "
            f"the amplitude on {', '.join(stable) or 'neither sinusoid'}. " if stable else '')
    claim('SMC is unstable on sinusoidal references (figs. 9, 10 omit it)',
          'max |e1| of SMC [m] and as a share of the 0.05 m amplitude; holds if unbounded or above it',
          ['max |e1| SMC [m]', 'share of amplitude'], rows,
          note + 'The paper gives no SMC design or gains, so its instability can be neither reproduced nor '
          'excluded for its own SMC.')

    rows = []
    for k in keys:
        a, b = _metric(hil, k, 'BSC', 'objective'), _metric(hil, k, 'BSC+ABC', 'objective')
        rows.append({'ref': k, 'values': [a, b, b / a if _known(a, b) and a > 0 else None],
                     'holds': b <= a if _known(a, b) else None})
    worse = [r['ref'] for r in rows if r['holds'] is False]
    note = ('BSC untuned runs the law defaults (lambda = 5, gamma1 = 1e-10); BSC+ABC the best ABC point in '
            'the paper\'s box 9 <= lambda <= 16. ')
    if worse:
        note += (f'On {", ".join(worse)} the best point of that box is worse than lambda = 5: every lambda '
                 'in the box drives the sampled law onto the current limit, and the u^2 term of (5.1) then '
                 'dominates. ')
    claim('ABC tuning improves the backstepping controller', 'objective (5.1): BSC untuned vs BSC+ABC',
          ['BSC', 'BSC+ABC', 'ratio'], rows, note)

    rows = []
    never = []
    for k in ('step_0.2', 'step_0.3'):
        if k not in hil:
            continue
        a, b = _metric(hil, k, 'BSC+ABC', 'settling_time'), _metric(hil, k, 'SMC', 'settling_time')
        rows.append({'ref': k, 'values': [a, b, _metric(hil, k, 'BSC-1kHz+ABC', 'settling_time')],
                     'holds': _slower(a, b)})
        for lab, v in (('BSC+ABC', a), ('SMC', b)):
            if not _known(v):
                e = _metric(hil, k, lab, 'steady_state_max_error')
                never.append(f'{lab} on {k} (steady-state error up to {fmt(1e3 * e, ".3g")} mm)'
                             if _known(e) else f'{lab} on {k}')
    claim('BSC converges more slowly than SMC', 'settling time into max(2 % of the step, 1 mm) [s] '
          '(n/a: still outside the band at the end of the run; holds if BSC settles later, or never while '
          'SMC does)', ['BSC+ABC', 'SMC', 'BSC-1kHz+ABC'], rows,
          ('Never settled: ' + '; '.join(never) + '. A law without integral action or a disturbance '
           'estimate keeps a steady offset against the spring load (and the 0.1 m/s disturbance of the '
           '0.2 m step).') if never else '')
    return out


def variant_check(hil: dict) -> list[dict]:
    """Issue 8 acceptance per reference: BSC-1kHz+ABC off the limit in steady state, TV(u) no higher than
    the SMC's, objective within 2x of the best of SMC and PID."""
    rows = []
    for k in REFERENCES:
        if k not in hil or 'BSC-1kHz+ABC' not in hil[k]:
            continue
        m = {name: _metric(hil, k, 'BSC-1kHz+ABC', name) for name in
             ('objective', 'steady_state_saturation_fraction', 'steady_state_max_abs_u', 'tv_u_per_s_ss')}
        best = min(v for v in (_metric(hil, k, 'SMC', 'objective'), _metric(hil, k, 'PID', 'objective'))
                   if v is not None)
        tv_smc = _metric(hil, k, 'SMC', 'tv_u_per_s_ss')
        ratio = m['objective'] / best
        ok = {'off the limit': m['steady_state_saturation_fraction'] == 0.0,
              'TV <= SMC': _tv_within(m['tv_u_per_s_ss'], tv_smc),
              'J <= 2 best': ratio <= 2.0}
        rows.append({'ref': k, **m, 'best_smc_pid': best, 'ratio': ratio, 'tv_smc': tv_smc, 'checks': ok,
                     'pass': all(ok.values())})
    return rows


def write_report(out: Path, data: dict) -> Path:
    """docs/results/README.md from the results dictionary."""
    L: list[str] = []
    L.append('# Reproduction of Akinrinde, Ayinde & El-Ferik (2024) on the ehss-hil lab\n')
    L.append(f"Generated by `tools/ehss reproduce{' --quick' if data['quick'] else ''}` on "
             f"{data['date']} in {data['wall_s'] / 60:.1f} min. Machine: {data['machine']['cpu']}, "
             f"{data['machine']['cpus']} vCPU, Python {data['machine']['python']}, numpy "
             f"{data['machine']['numpy']}, numba {data['machine']['numba']}, commit "
             f"`{data['machine']['commit']}`. Seeds: ABC {list(data['settings']['seeds'])}, episodes seed 1. "
             'Rerunning with the same seeds gives the same numbers (all randomness flows from them). '
             'Every number below is in `results.json`; every final run is a lockstep HIL episode over ROS '
             '(plant and controller nodes as separate processes, 1 kHz), recorded to a rosbag2/MCAP bag '
             'under `bags/` (not committed: rerun to get them).\n')
    L.append('The paper\'s own figures 5-10 are not part of the shared paper text (only their captions '
             'are), so each figure here is placed next to the paper\'s caption and described claim, not its '
             'image.\n')
    st = data['settings']
    L.append('## Table 2: ABC runs on the paper\'s settings\n')
    L.append(f"Colony {st['colony']}, {st['cycles']} cycles, 9 <= lambda <= 16, 1e-10 <= gamma1 <= 1e-7 "
             f"(log scale), G1 = G2 = 1, F_max = 10; step 0.2 m, d = 0.1 m/s, {st['duration']:g} s at 1 kHz; "
             'model evaluator; backstepping with the lab\'s readings of the paper (docs/paper-notes.md).\n')
    L.append('| run | paper objective | paper lambda | paper gamma1 | canonical objective | lambda | gamma1 '
             '| paper-phi objective | lambda | gamma1 |')
    L.append('|---|---|---|---|---|---|---|---|---|---|')
    t2 = data['table2']
    for i in range(len(t2['canonical'])):
        c, p = t2['canonical'][i], t2['paper_phi'][i]
        L.append(f"| {i + 1} | {PAPER_TABLE2['objective'][i]} | {PAPER_TABLE2['lambda'][i]} | 1e-10 | "
                 f"{fmt(c['objective'], '.5f')} | {fmt(c['gains']['lambda'], '.4f')} | "
                 f"{fmt(c['gains']['gamma1'], '.3g')} | {fmt(p['objective'], '.5f')} | "
                 f"{fmt(p['gains']['lambda'], '.4f')} | {fmt(p['gains']['gamma1'], '.3g')} |")
    for variant in ('canonical', 'paper_phi'):
        objs = [r['objective'] for r in t2[variant]]
        lams = [r['gains']['lambda'] for r in t2[variant]]
        spread = max(objs) - min(objs)
        L.append(f"\n{variant}: objective median {np.median(objs):.5f} (spread {spread:.2e}, "
                 f"{spread / np.median(objs):.2%}), lambda {min(lams):.4f} .. {max(lams):.4f}, "
                 f"wall time per run median {np.median([r['wall_s'] for r in t2[variant]]):.1f} s.")
    best = min(t2['canonical'], key=lambda r: r['objective'])
    lam = best['gains']['lambda']
    L.append(f"\nReading: the lab's best point is lambda = {lam:.4f}, gamma1 = {best['gains']['gamma1']:.3g} "
             f"(objective {best['objective']:.5f}); the paper reports lambda = 13.558, gamma1 = 1e-10, "
             'objective 2.1368. The level of the objective is not comparable: the paper gives neither the '
             'units nor the current limit behind (5.1); here SI units and a 10 mA limit.'
             + (f' The optimum lies at the top of the lambda box ({lam:.2f} of 16), where the law rides '
                'the current limit (claims below; docs/paper-notes.md, "Tuner").' if lam > 15 else '') + '\n')
    L.append('## Final runs (HIL, lockstep, 1 kHz)\n')
    for key in REFERENCES:
        res = data['hil'][key]
        L.append(f"### {REFERENCE_TITLES[key]}\n")
        L.append(f"![{key}]({res['figure']})\n")
        L.append('| controller | objective (5.1) | RMS error [mm] | steady-state error [mm] | max abs u [mA] '
                 '| at current limit | TV(u) steady [A/s] | settling [s] | model objective |')
        L.append('|---|---|---|---|---|---|---|---|---|')
        for label, r in res.items():
            if label == 'figure':
                continue
            h = {**r['hil'], **r.get('bag_score', {})}  # the bag's score (present code) where the bag exists
            mo = data['model'][key][label]['objective']
            L.append(f"| {label} | {fmt(h['objective'])} | {fmt(1e3 * h['rms_error'], '.3g')} | "
                     f"{fmt(1e3 * h['steady_state_error'], '.3g')} | {fmt(1e3 * h['max_abs_u'], '.3g')} | "
                     f"{fmt(100 * h['saturation_fraction'], '.1f')} % | {fmt(h['tv_u_per_s_ss'], '.3g')} | "
                     f"{fmt(h.get('settling_time'), '.3g')} | {fmt(mo)} |")
        L.append('')
    L.append('## The paper\'s claims (section 5) against the lab\n')
    for c in data['claims']:
        L.append(f"### {c['claim']}\n")
        L.append(f"Measured: {c['measure']}.\n")
        L.append('| reference | ' + ' | '.join(c['cols']) + ' | claim holds |')
        L.append('|---|' + '---|' * (len(c['cols']) + 1))
        for r in c['rows']:
            holds = 'n/a' if r['holds'] is None else 'yes' if r['holds'] else 'no'
            L.append(f"| {r['ref']} | " + ' | '.join(fmt(v) for v in r['values']) + f' | {holds} |')
        L.append(f"\n**The lab {c['verdict']}.** {c['note']}\n")
    L.append('## The 1 kHz variant (BSC-1kHz+ABC, `backstepping_dt`): acceptance\n')
    L.append('Per reference: share of steady-state ticks at the current limit, max |u| in steady state, '
             f'TV(u) in steady state against the SMC\'s (within {TV_REL} x + {TV_ABS:g} A/s), and the '
             'objective against the best of SMC and PID (target: within 2x).\n')
    L.append('| reference | J | best of SMC, PID | ratio | at limit (ss) | max abs u ss [mA] | TV ss [A/s] '
             '| TV ss SMC [A/s] | pass |')
    L.append('|---|---|---|---|---|---|---|---|---|')
    for r in data['variant']:
        failed = ', '.join(n for n, ok in r['checks'].items() if not ok)
        L.append(f"| {r['ref']} | {fmt(r['objective'])} | {fmt(r['best_smc_pid'])} | "
                 f"{fmt(r['ratio'], '.3f')} | {fmt(100 * r['steady_state_saturation_fraction'], '.1f')} % | "
                 f"{fmt(1e3 * r['steady_state_max_abs_u'], '.3g')} | {fmt(r['tv_u_per_s_ss'], '.3g')} | "
                 f"{fmt(r['tv_smc'], '.3g')} | {'yes' if r['pass'] else 'NO: ' + failed} |")
    L.append('\nDerivation and the drift / disturbance / noise runs: `docs/backstepping-1khz.md`.\n')
    L.append('Where the lab disagrees with the paper, the reasons are worked out in `docs/paper-notes.md` '
             '(errata, the discrete-time study of the backstepping law against the control rate) and '
             '`docs/backstepping-1khz.md` (the variant that works at 1 kHz).')
    path = out / 'README.md'
    path.write_text('\n'.join(L) + '\n')
    return path


def report_only(out: Path) -> int:
    """Rewrite the report from results.json; where the bags are still on disk, figures and scores are
    made again with the present code."""
    path = out / 'results.json'
    if not path.exists():
        print(f'reproduce: {path} does not exist; run tools/ehss reproduce first', file=sys.stderr)
        return 2
    data = json.loads(path.read_text())
    for key, runs in data['hil'].items():
        bags = [Path(r['bag']) for label, r in runs.items() if label != 'figure' and r.get('bag')]
        if bags and all((b if b.is_absolute() else ROOT / b).exists() for b in bags):
            plot_reference(out, key, runs)
        else:
            log(f'{key}: bags missing, figure and scores kept as they are')
    data['claims'] = claims(data['hil'])
    data['variant'] = variant_check(data['hil'])
    path.write_text(json.dumps(data, indent=1, default=float) + '\n')
    log(f'report {write_report(out, data)} (from {path})')
    return 0


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog='tools/ehss reproduce', description=__doc__.split('\n\n')[0])
    ap.add_argument('--quick', action='store_true',
                    help='tiny budget (colony 10, 3 cycles, 2 seeds, 4 s episodes): a smoke run')
    ap.add_argument('--out', type=Path, default=ROOT / 'docs' / 'results', help='report folder')
    ap.add_argument('--skip-hil', action='store_true', help='model runs only (no ROS episodes, no bags)')
    ap.add_argument('--report-only', action='store_true',
                    help='rewrite README.md from OUT/results.json (figures and scores again from the bags '
                         'that are still there)')
    args = ap.parse_args(argv)
    if args.report_only:
        return report_only(args.out)
    st = QUICK if args.quick else Settings()
    out = args.out
    out.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    data: dict = {'quick': args.quick, 'date': time.strftime('%Y-%m-%d %H:%M UTC', time.gmtime()),
                  'machine': machine(), 'settings': {**st.__dict__, 'seeds': list(st.seeds)}}
    log(f'stage 1/4: Table 2 ({2 * len(st.seeds)} ABC runs)')
    data['table2'] = table2(st)
    log('stage 2/4: tuning per reference')
    data['tuned'] = tune_references(st, data['table2'])
    log('stage 3/4: final runs (model, then HIL)')
    data['model'] = model_runs(st, data['tuned'])
    if args.skip_hil:
        data['hil'] = {k: {lab: {'hil': m, 'law': '', 'gains': {}} for lab, m in v.items()}
                       for k, v in data['model'].items()}
        for k in data['hil']:
            data['hil'][k]['figure'] = ''
    else:
        data['hil'] = hil_runs(st, data['tuned'], out)
    data['claims'] = claims(data['hil'])
    data['variant'] = variant_check(data['hil'])
    data['wall_s'] = time.perf_counter() - t0
    (out / 'results.json').write_text(json.dumps(data, indent=1, default=float) + '\n')
    report = write_report(out, data)
    log(f'stage 4/4: report {report} ({data["wall_s"] / 60:.1f} min)')
    return 0


if __name__ == '__main__':
    sys.exit(main())

"""Reproduce the paper's study on the HIL lab and write a report under docs/results/.

Stages (each prints progress; every number lands in docs/results/results.json):

1. **Table 2** — eight ABC runs (seeds 1..8) of the gains (lambda, gamma1) of the paper's law
   (``backstepping_paper`` with the lab's re-read options) on the paper's settings
   (``ehss_controller.experiments.TABLE2``: colony 50, 100 cycles, 9 <= lambda <= 16,
   1e-10 <= gamma1 <= 1e-7, G1 = G2 = 1, F_max = 10, step 0.2 m with d = 0.1 m/s, 20 s at 1 kHz), with
   canonical ABC (phi in [-1, 1]) and with the paper's phi in [0, 1]; model evaluator (the plant and
   control-law kernels the nodes run).
2. **Tuning per reference** — one canonical ABC run (seed 1) per reference for the paper's law (the step
   0.2 m reuses the best Table 2 run) and for the 1 kHz law ``backstepping_dt``.
3. **HIL episodes** — for every reference x ``CONTROLLERS`` (the paper's law untuned and ABC-tuned, the
   lab's adaptive backstepping, SMC, PID, the 1 kHz law ABC-tuned): one lockstep episode over ROS (plant
   and controller nodes as separate processes), recorded to a rosbag2/MCAP bag, plotted in the style of
   the paper's figures 5-10.
4. **Report** — docs/results/README.md: Table 2 next to the paper's values, the per-reference table,
   the figures, and what the lab measures for each claim of the paper's section 5.

Usage: tools/ehss reproduce [--quick] [--out DIR] (see --help). The figures come from the caller's
``make_report(bags, labels, png, title)`` (the plot tool's), passed to ``main``.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

from ehss_controller import experiments
from ehss_controller.laws import DEFAULT_CURRENT_LIMIT, PAPER_REREAD
from ehss_lab import runtime

#: make_report(bags, labels, png, title) -> (png, rows with 'score'): the plot tool's report function
MakeReport = Callable[..., tuple]

#: the paper's four experiments (ehss_controller.experiments): reference spec and constant velocity d [m/s]
REFERENCES: dict[str, tuple[str, float]] = {k: (e.reference_text, e.disturbance)
                                            for k, e in experiments.EXPERIMENTS.items()}
REFERENCE_TITLES = {k: e.title for k, e in experiments.EXPERIMENTS.items()}
#: Table 2 of the paper and the ABC run behind it
PAPER_TABLE2 = experiments.PAPER_TABLE2
TABLE2 = experiments.TABLE2
BSC_LAW = TABLE2.law
BSC_NAMES = list(TABLE2.names)
BSC_LOWER, BSC_UPPER, BSC_LOG = list(TABLE2.lower), list(TABLE2.upper), list(TABLE2.log_scale)
#: label -> (law, what runs) of the final runs; every table and figure names its runs by these labels
CONTROLLERS: dict[str, tuple[str, str]] = {
    'BSC': (BSC_LAW, "the paper's law with the lab's re-read options (laws.PAPER_REREAD: lambda = 5, "
            'gamma1 = 1e-10, sat(h/0.5), k_sigma = 1000)'),
    'BSC+ABC': (BSC_LAW, "the same law, lambda and gamma1 by ABC in the paper's box per reference (Table 2's "
                'best run on the 0.2 m step)'),
    'ABSC': ('backstepping', "the lab's adaptive backstepping (the default law; d and dkl adapted), shipped "
             'gains'),
    'SMC': ('smc', 'sliding mode, shipped defaults'),
    'PID': ('pid', 'PID, shipped defaults'),
    'BSC-1kHz+ABC': ('backstepping_dt', 'the sampled-data backstepping for 1 kHz, gains by ABC per '
                     'reference'),
}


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
    """PlantParams of an experiment: Table 1 + contact load, d as in REFERENCES (experiments.plant)."""
    return experiments.plant(ref_key)


def spec_for(law: str, ref_key: str, duration: float, base: dict | None = None, seed: int = 0):
    from ehss_tuner.episodes import EpisodeSpec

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

    base = dict(zip(laws.gain_names(BSC_LAW), laws.gain_vector(BSC_LAW, TABLE2.base_gains).tolist(),
                    strict=True))
    spec = spec_for(BSC_LAW, TABLE2.experiment, st.duration, base)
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
    """Stage 2: tuned gains per reference for the paper's law (ABC, canonical, seed 1) and backstepping_dt
    (the result keeps the key 'backstepping' for the paper's law, as in earlier results.json files)."""
    from ehss_controller import laws

    tuned: dict[str, dict] = {}
    best_step = min(t2['canonical'], key=lambda r: r['objective'])
    for key in REFERENCES:
        tuned[key] = {}
        if key == 'step_0.2':
            tuned[key]['backstepping'] = {**best_step, 'source': 'best Table 2 run (canonical ABC)'}
        else:
            log(f"tuning the paper's law on {key}")
            spec = spec_for(BSC_LAW, key, st.duration, TABLE2.base_gains)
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

    rows = [('BSC', BSC_LAW, dict(PAPER_REREAD)),
            ('BSC+ABC', BSC_LAW, {**PAPER_REREAD, **tuned[key]['backstepping']['gains']}),
            ('ABSC', 'backstepping', {}),
            ('SMC', 'smc', {}),
            ('PID', 'pid', {})]
    if 'backstepping_dt' in laws.GAIN_TABLE:
        rows.append(('BSC-1kHz+ABC', 'backstepping_dt', tuned[key]['backstepping_dt']['gains']))
    return rows


class Rig:
    """Plant (lockstep) and controller nodes as separate processes, plus a HIL evaluator client."""

    def __init__(self, out: Path) -> None:
        self.out = out
        self.procs: list[runtime.ManagedProcess] = []
        env = runtime.ros_env()
        (out / 'logs').mkdir(parents=True, exist_ok=True)
        for pkg, exe, args in (
                ('ehss_plant', 'plant', ['--ros-args', '-p', 'mode:=lockstep', '-p', 'autostart:=false']),
                ('ehss_controller', 'controller', ['--ros-args', '-p', 'use_sim_time:=true'])):
            self.procs.append(runtime.ManagedProcess([runtime.executable(pkg, exe), *args], env,
                                                     out / 'logs' / f'{exe}.log', name=exe))
        import rclpy

        self.context = rclpy.Context()
        rclpy.init(context=self.context)
        self.evaluators: dict[tuple, object] = {}

    def episode(self, key: str, law: str, gains: dict, duration: float, bag: Path) -> dict:
        from ehss_tuner.episodes import EpisodeSpec
        from ehss_tuner.hil import Rig

        if 'hil' not in self.evaluators:
            self.evaluators['hil'] = Rig('/ehss', context=self.context, timeout=20.0)
            if not self.evaluators['hil'].available(timeout=30.0):
                raise RuntimeError('plant/controller services did not come up (see logs/)')
        rig = self.evaluators['hil']
        spec = EpisodeSpec(law=law, base_gains=dict(gains), reference=REFERENCES[key][0], duration=duration,
                           seed=1)
        d = REFERENCES[key][1]
        rig.set_plant({'disturbance': 'constant' if d else 'none', 'dist_amplitude': float(d)})
        return rig.run_episode(spec, [], [], record_path=str(bag))

    def close(self) -> None:
        import signal

        import rclpy

        for ev in self.evaluators.values():
            ev.close()
        rclpy.try_shutdown(context=self.context)
        for p in self.procs:  # SIGINT to both at once, then each gets 10 s before SIGTERM / SIGKILL
            p.send_signal(signal.SIGINT)
        for p in self.procs:
            p.stop(10.0)


def plot_reference(out: Path, key: str, runs: dict, make_report: MakeReport) -> None:
    """The figure of one reference from its runs' bags; each run gets the bag's score (``bag_score``)."""
    root = runtime.repo_root()
    labels = [label for label in runs if label != 'figure']
    bags = [Path(runs[label]['bag']) for label in labels]
    bags = [b if b.is_absolute() else root / b for b in bags]
    png, rows = make_report(bags, labels, out / f'fig_{key}.png', REFERENCE_TITLES[key])
    for row, label in zip(rows, labels, strict=True):
        runs[label]['bag_score'] = row['score']
    runs['figure'] = png.name


def hil_runs(st: Settings, tuned: dict, out: Path, make_report: MakeReport) -> dict:
    """Stage 3: every final run as a lockstep HIL episode, recorded and plotted per reference."""
    root = runtime.repo_root()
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
                results[key][label] = {'law': law, 'gains': gains, 'hil': m, 'bag': str(bag.relative_to(root))
                                       if bag.is_relative_to(root) else str(bag)}
            plot_reference(out, key, results[key], make_report)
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
    """The machine description of the report, with the commit the run used."""
    return {**runtime.machine(), 'commit': runtime.git_commit()}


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


def _claim(text: str, measure: str, cols: list[str], rows: list[dict], note: str) -> dict:
    return {'claim': text, 'measure': measure, 'cols': cols, 'rows': rows, 'verdict': _verdict(rows),
            'note': note}


def _claim_smooth(hil: dict, keys: list[str]) -> dict:
    """BSC gives a smooth control signal, SMC chatters."""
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
    return _claim(
        'BSC gives a smooth control signal, SMC chatters (figs. 6, 8)',
        'total variation of u per second in the steady-state window (last 25 %) [A/s]; holds where '
        f'TV(BSC+ABC) <= {TV_REL} TV(SMC) + {TV_ABS:g} and SMC chatters (TV(SMC) > {TV_ABS:g})',
        [f'TV {lab}' for lab in labels], rows, note)


def _claim_bounded(hil: dict, keys: list[str]) -> dict:
    """The paper's law keeps u off the current limit at 1 kHz."""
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
    return _claim(
        'the paper\'s backstepping law keeps u bounded and smooth at the 1 kHz card rate (implied by '
        'its HIL setting)', 'share of steady-state ticks at the 10 mA current limit; holds below 5 % for '
        'BSC and BSC+ABC (BSC-1kHz+ABC shown for comparison)',
        ['BSC', 'BSC+ABC', 'BSC-1kHz+ABC'], rows, note)


def _claim_smc_unstable(hil: dict, keys: list[str]) -> dict:
    """SMC is unstable on sinusoidal references."""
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
    return _claim(
        'SMC is unstable on sinusoidal references (figs. 9, 10 omit it)',
        'max |e1| of SMC [m] and as a share of the 0.05 m amplitude; holds if unbounded or above it',
        ['max |e1| SMC [m]', 'share of amplitude'], rows,
        note + 'The paper gives no SMC design or gains, so its instability can be neither reproduced nor '
        'excluded for its own SMC.')


def _claim_abc_improves(hil: dict, keys: list[str]) -> dict:
    """ABC tuning improves the backstepping controller."""
    rows = []
    for k in keys:
        a, b = _metric(hil, k, 'BSC', 'objective'), _metric(hil, k, 'BSC+ABC', 'objective')
        rows.append({'ref': k, 'values': [a, b, b / a if _known(a, b) and a > 0 else None],
                     'holds': b <= a if _known(a, b) else None})
    worse = [r['ref'] for r in rows if r['holds'] is False]
    note = ("BSC untuned runs the paper's law with the lab's re-read options (lambda = 5, gamma1 = 1e-10); "
            'BSC+ABC the best ABC point in the paper\'s box 9 <= lambda <= 16. ')
    if worse:
        note += (f'On {", ".join(worse)} the best point of that box is worse than lambda = 5: every lambda '
                 'in the box drives the sampled law onto the current limit, and the u^2 term of (5.1) then '
                 'dominates. ')
    return _claim(
        'ABC tuning improves the backstepping controller', 'objective (5.1): BSC untuned vs BSC+ABC',
        ['BSC', 'BSC+ABC', 'ratio'], rows, note)


def _claim_slower(hil: dict, keys: list[str]) -> dict:
    """BSC converges more slowly than SMC."""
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
    return _claim(
        'BSC converges more slowly than SMC', 'settling time into max(2 % of the step, 1 mm) [s] '
        '(n/a: still outside the band at the end of the run; holds if BSC settles later, or never while '
        'SMC does)', ['BSC+ABC', 'SMC', 'BSC-1kHz+ABC'], rows,
        ('Never settled: ' + '; '.join(never) + '. A law without integral action or a disturbance '
         'estimate keeps a steady offset against the spring load (and the 0.1 m/s disturbance of the '
         '0.2 m step).') if never else '')


def claims(hil: dict) -> list[dict]:
    """What the lab measures for each claim of the paper's section 5: per reference the measured values
    (``cols``), whether the claim holds there (None = not measurable), a verdict and a data-driven note."""
    keys = [k for k in REFERENCES if k in hil]
    return [f(hil, keys) for f in (_claim_smooth, _claim_bounded, _claim_smc_unstable, _claim_abc_improves,
                                   _claim_slower)]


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
    import numpy as np

    L: list[str] = []
    L.append('# Reproduction of Akinrinde, Ayinde & El-Ferik (2024) on the ehss-hil lab\n')
    lim = data['settings'].get('current_limit', DEFAULT_CURRENT_LIMIT)
    L.append(f'**Controller current limit {1e3 * lim:g} mA** (the paper states none; docs/paper-notes.md, '
             '"The current limit", repeats the comparison at 10, 20, 30 and 50 mA: the headline results '
             f"depend on it). Generated by `tools/ehss reproduce{' --quick' if data['quick'] else ''}` on "
             f"{data['date']} in {data['wall_s'] / 60:.1f} min. Machine: {data['machine']['cpu']}, "
             f"{data['machine']['cpus']} vCPU, Python {data['machine']['python']}, numpy "
             f"{data['machine']['numpy']}, numba {data['machine']['numba']}, commit "
             f"`{data['machine']['commit']}`. Seeds: ABC {list(data['settings']['seeds'])}, episodes seed 1. "
             'Rerunning with the same seeds gives the same numbers (all randomness flows from them). '
             'Every number below is in `results.json`; every final run is a lockstep HIL episode over ROS '
             '(plant and controller nodes as separate processes, 1 kHz), recorded to a rosbag2/MCAP bag '
             'under `bags/` (not committed: rerun to get them).\n')
    L.append('Runs (every table below names its rows by these labels):\n')
    L.append('| label | law | gains |')
    L.append('|---|---|---|')
    for label, (law, what) in CONTROLLERS.items():
        L.append(f'| {label} | `{law}` | {what} |')
    L.append('')
    L.append('The paper\'s own figures 5-10 are not part of the shared paper text (only their captions '
             'are), so each figure here is placed next to the paper\'s caption and described claim, not its '
             'image.\n')
    st = data['settings']
    L.append('## Table 2: ABC runs on the paper\'s settings\n')
    L.append(f"Colony {st['colony']}, {st['cycles']} cycles, 9 <= lambda <= 16, 1e-10 <= gamma1 <= 1e-7 "
             f"(log scale), G1 = G2 = 1, F_max = 10; step 0.2 m, d = 0.1 m/s, {st['duration']:g} s at 1 kHz; "
             f"model evaluator; `{BSC_LAW}` with the lab's re-read options (docs/paper-notes.md).\n")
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
             f'units nor the current limit behind (5.1); here SI units and a {1e3 * lim:g} mA limit.'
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


def report_only(out: Path, make_report: MakeReport) -> int:
    """Rewrite the report from results.json; where the bags are still on disk, figures and scores are
    made again with the present code."""
    root = runtime.repo_root()
    path = out / 'results.json'
    if not path.exists():
        print(f'reproduce: {path} does not exist; run tools/ehss reproduce first', file=sys.stderr)
        return 2
    data = json.loads(path.read_text())
    for key, runs in data['hil'].items():
        bags = [Path(r['bag']) for label, r in runs.items() if label != 'figure' and r.get('bag')]
        if bags and all((b if b.is_absolute() else root / b).exists() for b in bags):
            plot_reference(out, key, runs, make_report)
        else:
            log(f'{key}: bags missing, figure and scores kept as they are')
    data['claims'] = claims(data['hil'])
    data['variant'] = variant_check(data['hil'])
    path.write_text(json.dumps(data, indent=1, default=float) + '\n')
    log(f'report {write_report(out, data)} (from {path})')
    return 0


def add_arguments(ap: argparse.ArgumentParser) -> None:
    """The options of ``tools/ehss reproduce``."""
    ap.add_argument('--quick', action='store_true',
                    help='tiny budget (colony 10, 3 cycles, 2 seeds, 4 s episodes): a smoke run')
    ap.add_argument('--out', type=Path, default=None, help='report folder (default docs/results)')
    ap.add_argument('--skip-hil', action='store_true', help='model runs only (no ROS episodes, no bags)')
    ap.add_argument('--report-only', action='store_true',
                    help='rewrite README.md from OUT/results.json (figures and scores again from the bags '
                         'that are still there)')


def _hil_stage(st: Settings, data: dict, out: Path, make_report: MakeReport) -> dict:
    """Stage 3's HIL part on a ROS_DOMAIN_ID of the run's own (reserved unless the user exported one)."""
    runtime.apply_containment()
    domain = runtime.use_run_domain()
    log(f'HIL episodes on ROS_DOMAIN_ID {domain.domain_id} ({domain.source})')
    try:
        return hil_runs(st, data['tuned'], out, make_report)
    finally:
        if domain.lease is not None:
            domain.lease.release()


def run(args: argparse.Namespace, make_report: MakeReport) -> int:
    """Run the reproduction (or, with ``--report-only``, rewrite its report) into ``args.out``."""
    out = args.out or runtime.repo_root() / 'docs' / 'results'
    if args.report_only:
        return report_only(out, make_report)
    st = QUICK if args.quick else Settings()
    out.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    data: dict = {'quick': args.quick, 'date': time.strftime('%Y-%m-%d %H:%M UTC', time.gmtime()),
                  'machine': machine(), 'settings': {**st.__dict__, 'seeds': list(st.seeds),
                                                     'current_limit': DEFAULT_CURRENT_LIMIT}}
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
        data['hil'] = _hil_stage(st, data, out, make_report)
    data['claims'] = claims(data['hil'])
    data['variant'] = variant_check(data['hil'])
    data['wall_s'] = time.perf_counter() - t0
    (out / 'results.json').write_text(json.dumps(data, indent=1, default=float) + '\n')
    report = write_report(out, data)
    log(f'stage 4/4: report {report} ({data["wall_s"] / 60:.1f} min)')
    return 0

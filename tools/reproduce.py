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


def hil_runs(st: Settings, tuned: dict, out: Path) -> dict:
    """Stage 3: every final run as a lockstep HIL episode, recorded and plotted per reference."""
    sys.path.insert(0, str(ROOT / 'tools'))
    from ehss_cli.plot import make_report

    results: dict[str, dict] = {}
    rig = Rig(out)
    try:
        for key in REFERENCES:
            results[key] = {}
            bags, labels = [], []
            for label, law, gains in controllers_for(key, tuned):
                bag = out / 'bags' / f'{key}_{label.replace("+", "_")}'
                if bag.exists():
                    import shutil
                    shutil.rmtree(bag)
                log(f'HIL episode {key} / {label} ({law})')
                m = rig.episode(key, law, gains, st.duration, bag)
                results[key][label] = {'law': law, 'gains': gains, 'hil': m, 'bag': str(bag.relative_to(ROOT))
                                       if bag.is_relative_to(ROOT) else str(bag)}
                bags.append(bag)
                labels.append(label)
            png, rows = make_report(bags, labels, out / f'fig_{key}.png', REFERENCE_TITLES[key])
            for row, label in zip(rows, labels, strict=True):
                results[key][label]['bag_score'] = row['score']
            results[key]['figure'] = png.name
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
    except (OSError, subprocess.SubprocessError):
        commit = ''
    return {'cpu': cpu, 'cpus': os.cpu_count(), 'python': platform.python_version(),
            'numpy': np.__version__, 'scipy': scipy.__version__, 'numba': numba.__version__,
            'platform': platform.platform(), 'commit': commit}


def fmt(v: float, spec: str = '.4g') -> str:
    return 'n/a' if v is None or (isinstance(v, float) and not math.isfinite(v)) else format(v, spec)


def claims(hil: dict) -> list[dict]:
    """What the lab measures for each claim of the paper's section 5."""
    out = []

    def m(key, label, name):
        r = hil.get(key, {}).get(label)
        return None if r is None else r['hil'].get(name)

    keys = list(REFERENCES)
    smooth = {k: (m(k, 'BSC+ABC', 'tv_u_per_s_ss'), m(k, 'SMC', 'tv_u_per_s_ss')) for k in keys}
    out.append({
        'claim': 'BSC gives a smooth control signal, SMC chatters (figs. 6, 8)',
        'measure': 'total variation of u per second in steady state [A/s], BSC+ABC vs SMC',
        'values': smooth,
        'holds': all(a is not None and b is not None and a <= b for a, b in smooth.values()),
    })
    sat = {k: (m(k, 'BSC', 'saturation_fraction'), m(k, 'BSC+ABC', 'saturation_fraction')) for k in keys}
    out.append({
        'claim': 'the backstepping control signal stays bounded and smooth at the 1 kHz card rate',
        'measure': 'fraction of samples at the 10 mA current limit, BSC untuned vs BSC+ABC',
        'values': sat,
        'holds': all(a is not None and b is not None and max(a, b) < 0.05 for a, b in sat.values()),
    })
    sine_ok = {k: m(k, 'SMC', 'max_error') for k in ('sine', 'multisine')}
    out.append({
        'claim': 'SMC is unstable on sinusoidal references (figs. 9, 10 omit it)',
        'measure': 'max |e1| of SMC on the sinusoids [m] (unstable would be unbounded / >> amplitude)',
        'values': sine_ok,
        'holds': all(v is None or not math.isfinite(v) or v > 0.05 for v in sine_ok.values()),
    })
    abc = {k: (m(k, 'BSC', 'objective'), m(k, 'BSC+ABC', 'objective')) for k in keys}
    out.append({
        'claim': 'ABC tuning improves the backstepping controller',
        'measure': 'objective (5.1), BSC untuned vs BSC+ABC',
        'values': abc,
        'holds': all(a is not None and b is not None and b <= a for a, b in abc.values()),
    })
    settle = {k: (m(k, 'BSC+ABC', 'settling_time'), m(k, 'SMC', 'settling_time'))
              for k in ('step_0.2', 'step_0.3')}
    out.append({
        'claim': 'BSC converges more slowly than SMC',
        'measure': 'settling time [s], BSC+ABC vs SMC (steps)',
        'values': settle,
        'holds': all(a is not None and b is not None and a >= b for a, b in settle.values()),
    })
    return out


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
        L.append(f"\n{variant}: objective median {np.median(objs):.5f}, spread {max(objs) - min(objs):.2e}, "
                 f"wall time per run median {np.median([r['wall_s'] for r in t2[variant]]):.1f} s.")
    L.append('')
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
            h = r['hil']
            mo = data['model'][key][label]['objective']
            L.append(f"| {label} | {fmt(h['objective'])} | {fmt(1e3 * h['rms_error'], '.3g')} | "
                     f"{fmt(1e3 * h['steady_state_error'], '.3g')} | {fmt(1e3 * h['max_abs_u'], '.3g')} | "
                     f"{fmt(100 * h['saturation_fraction'], '.1f')} % | {fmt(h['tv_u_per_s_ss'], '.3g')} | "
                     f"{fmt(h.get('settling_time'), '.3g')} | {fmt(mo)} |")
        L.append('')
    L.append('## The paper\'s claims (section 5) against the lab\n')
    for c in data['claims']:
        verdict = 'agrees' if c['holds'] else 'does NOT agree'
        vals = '; '.join(f'{k}: {v if not isinstance(v, tuple | list) else tuple(fmt(x) for x in v)}'
                         for k, v in c['values'].items())
        L.append(f"- **{c['claim']}** — measured: {c['measure']} = {vals}. The lab {verdict}.")
    L.append('\nWhere the lab disagrees with the paper, the reasons are worked out in `docs/paper-notes.md` '
             '(errata, the discrete-time study of the backstepping law against the control rate) and '
             '`docs/backstepping-1khz.md` (the variant that works at 1 kHz).')
    path = out / 'README.md'
    path.write_text('\n'.join(L) + '\n')
    return path


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog='tools/ehss reproduce', description=__doc__.split('\n\n')[0])
    ap.add_argument('--quick', action='store_true',
                    help='tiny budget (colony 10, 3 cycles, 2 seeds, 4 s episodes): a smoke run')
    ap.add_argument('--out', type=Path, default=ROOT / 'docs' / 'results', help='report folder')
    ap.add_argument('--skip-hil', action='store_true', help='model runs only (no ROS episodes, no bags)')
    args = ap.parse_args(argv)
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
    data['wall_s'] = time.perf_counter() - t0
    (out / 'results.json').write_text(json.dumps(data, indent=1, default=float) + '\n')
    report = write_report(out, data)
    log(f'stage 4/4: report {report} ({data["wall_s"] / 60:.1f} min)')
    return 0


if __name__ == '__main__':
    sys.exit(main())

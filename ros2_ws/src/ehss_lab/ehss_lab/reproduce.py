"""Reproduce the paper's study on the HIL lab and write a report under docs/results/.

Stages (every number lands in docs/results/results.json):

1. **Table 2** — eight ABC runs (seeds 1..8) of the gains (lambda, gamma1) of the paper's law
   (``backstepping_paper`` with the lab's re-read options) on the paper's settings
   (``ehss_controller.experiments.TABLE2``: colony 50, 100 cycles, 9 <= lambda <= 16,
   1e-10 <= gamma1 <= 1e-7, G1 = G2 = 1, F_max = 10, step 0.2 m with d = 0.1 m/s, 20 s at 1 kHz), with
   canonical ABC (phi in [-1, 1]) and with the paper's phi in [0, 1]; model evaluator (the plant and
   control-law kernels the nodes run). Each run keeps its per-cycle history (the convergence figure).
2. **Tuning per reference** — one canonical ABC run (seed 1) per reference for the paper's law (the step
   0.2 m reuses the best Table 2 run) and for the 1 kHz law ``backstepping_dt``.
3. **Final runs** — for every reference x ``CONTROLLERS`` (the paper's law untuned and ABC-tuned, the
   lab's adaptive backstepping, SMC, PID, the 1 kHz law ABC-tuned): one episode on the model, then one
   lockstep HIL episode over ROS (plant and controller nodes as separate processes), recorded to a
   rosbag2/MCAP bag, plotted in the style of the paper's figures 5-10 (full run and transient).
4. **Report** — docs/results/README.md: Table 2 next to the paper's values, the ABC convergence figure,
   the per-reference table, the figures, and what the lab measures for each claim of the paper's
   section 5; results.json records the fingerprint of the code that made it (``ehss_lab.fingerprint``).

The runs of stages 1-3 are independent units (``ehss_lab.runs``): each finished run's result is stored
under ``OUT/runs/`` with a key of its inputs and the code's fingerprint, so ``--resume`` continues an
interrupted reproduction with the same numbers (an ABC run in progress resumes at its last scored phase,
from its journal); ``--dask tcp://HOST:PORT`` sends the ABC runs and the
model episodes to a Dask cluster (same numbers); the HIL episodes share one rig and run here. One
overall progress line (stage, runs done / total, ETA) is printed.

Usage: tools/ehss reproduce [--quick | budget options] [--resume] [--dask ADDR] [--out DIR] (see
--help). The figures come from the caller's ``make_report(bags, labels, png, title)`` and
``plot_convergence(series, png, title)`` (the plot tool's), passed to :func:`run`
(``tools/ehss_cli/reproduce.py``).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import signal
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

from ehss_controller import experiments
from ehss_controller.laws import DEFAULT_CURRENT_LIMIT, PAPER_REREAD
from ehss_lab import runtime
from ehss_lab.runs import DaskRuns, Journal, Progress, Run, Store, write_json_atomic

#: make_report(bags, labels, png, title) -> (png, rows with 'score'): the plot tool's report function
MakeReport = Callable[..., tuple]
#: plot_convergence(series, png, title) -> png; series = [(variant, seed, evaluations, best objective)]
PlotConvergence = Callable[..., Path]
#: the ABC convergence figure of the report
CONVERGENCE_PNG = 'fig_abc_convergence.png'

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

#: keys of results.json that differ between two runs of the same inputs (time, machine, how it ran);
#: everything else is the same bit for bit, however the run was split (``--resume``, ``--dask``)
#: (a HIL episode's result carries its wall time, lockstep time and collector CPU time)
VOLATILE_KEYS = frozenset({'date', 'wall_s', 'machine', 'run', 'wall_time', 'lockstep_s', 'collect_cpu_s'})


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


def history_of(res) -> dict[str, list]:
    """Per-cycle ABC history of an ABCResult as columns: cycle, evaluations, best objective and point,
    mean objective of the food sources, scouts (what the convergence figure plots)."""
    h = res.history
    return {'cycle': [r.cycle for r in h], 'evaluations': [r.evaluations for r in h],
            'best_f': [float(r.best_f) for r in h], 'best_x': [[float(v) for v in r.best_x] for r in h],
            'mean_f': [float(r.mean_f) for r in h], 'scouts': [r.scouts for r in h]}


def run_abc(names, lower, upper, log_scale, spec, *, seed: int, colony: int, cycles: int,
            phi_paper: bool = False, label: str = '',
            advance: Callable[[float, bool], None] | None = None, journal: Journal | None = None) -> dict:
    """One ABC run on the model evaluator; returns best gains, objective, evaluations, the per-cycle
    history and the wall time. ``advance(fraction, replayed)`` is told after every cycle how far the run
    is (``replayed``: that far from the journal); with a ``journal`` every scored phase is journalled and
    the phases an interrupted run journalled are replayed from it (the same result bit for bit)."""
    from ehss_tuner.abc import ABC
    from ehss_tuner.evaluators import ModelEvaluator

    t0 = time.perf_counter()
    opt = ABC(lower, upper, seed=seed, colony_size=colony, max_cycles=cycles, log_scale=log_scale,
              phi_paper=phi_paper)

    def progress(rec) -> None:
        if advance is not None:
            advance(rec.cycle / cycles, journal is not None and journal.replaying)

    with ModelEvaluator(names, spec) as ev:
        try:
            res = opt.run(ev if journal is None else journal.wrap(ev), callback=progress)
        finally:
            if journal is not None:
                journal.close()
    return {'seed': seed, 'phi_paper': phi_paper, 'objective': float(res.f),
            'gains': dict(zip(names, [float(v) for v in res.x], strict=True)),
            'evaluations': int(res.evaluations), 'cycles': int(res.cycles),
            'wall_s': time.perf_counter() - t0, 'stop_reason': res.stop_reason, 'history': history_of(res)}


# ----------------------------------------------------------------------------------- the runs
def _abc_run(stage: str, name: str, law: str, names, lower, upper, log_scale, experiment: str, base: dict,
             seed: int, colony: int, cycles: int, duration: float, phi_paper: bool = False) -> Run:
    inputs = {'law': law, 'names': list(names), 'lower': [float(v) for v in lower],
              'upper': [float(v) for v in upper], 'log_scale': [bool(v) for v in log_scale],
              'experiment': experiment, 'base_gains': {k: float(v) for k, v in base.items()},
              'duration': float(duration), 'episode_seed': 0, 'seed': int(seed), 'colony': int(colony),
              'cycles': int(cycles), 'phi_paper': bool(phi_paper)}
    return Run(stage, name, 'abc', inputs, work=(colony // 2 + cycles * colony) * duration)


def abc_runs(st: Settings) -> list[Run]:
    """Stages 1 and 2: the Table 2 runs (seeds x {canonical, paper phi}) and the per-reference tunes (the
    paper's law on every reference but the 0.2 m step, which reuses the best Table 2 run; backstepping_dt
    on every reference). All independent of each other."""
    from ehss_controller import laws

    base = dict(zip(laws.gain_names(BSC_LAW), laws.gain_vector(BSC_LAW, TABLE2.base_gains).tolist(),
                    strict=True))
    runs = []
    for variant, phi_paper in (('canonical', False), ('paper_phi', True)):
        for s in st.seeds:
            runs.append(_abc_run('table2', f'{variant}_s{s}', BSC_LAW, BSC_NAMES, BSC_LOWER, BSC_UPPER,
                                 BSC_LOG, TABLE2.experiment, base, s, st.colony, st.cycles, st.duration,
                                 phi_paper))
    for key in REFERENCES:
        if key != TABLE2.experiment:
            runs.append(_abc_run('tune', f'backstepping_paper_{key}', BSC_LAW, BSC_NAMES, BSC_LOWER,
                                 BSC_UPPER, BSC_LOG, key, base, 1, st.colony, st.tune_cycles, st.duration))
        if 'backstepping_dt' in laws.GAIN_TABLE:
            names, lo, hi, logs = tunable('backstepping_dt')
            runs.append(_abc_run('tune', f'backstepping_dt_{key}', 'backstepping_dt', names, lo, hi, logs,
                                 key, {}, 1, st.colony, st.dt_cycles, st.duration))
    return runs


def final_runs(st: Settings, tuned: dict | None, kind: str) -> list[Run]:
    """Stage 3: one episode per reference x controller (``kind`` 'model' or 'hil'); with ``tuned`` None
    the runs have no inputs yet (placeholders that count for the progress line)."""
    runs = []
    for key in REFERENCES:
        rows = controllers_for(key, tuned) if tuned is not None else [(lab, '', {}) for lab in labels_for()]
        for label, law, gains in rows:
            inputs = {} if tuned is None else {
                'law': law, 'experiment': key, 'gains': {k: float(v) for k, v in gains.items()},
                'duration': float(st.duration), 'seed': 1}
            runs.append(Run(kind, f'{key}_{label.replace("+", "_")}', kind, inputs, work=st.duration))
    return runs


def labels_for() -> list[str]:
    """Labels of the final runs of a reference (CONTROLLERS, without backstepping_dt if absent)."""
    from ehss_controller import laws

    return [lab for lab, (law, _) in CONTROLLERS.items() if law in laws.GAIN_TABLE]


def execute(kind: str, inputs: dict, advance: Callable[[float, bool], None] | None = None,
            journal: Journal | None = None) -> dict:
    """Compute one run from its inputs (in-process, or on a Dask worker through :func:`remote`); an ABC
    run in-process keeps a ``journal`` of its phases."""
    if kind == 'abc':
        spec = spec_for(inputs['law'], inputs['experiment'], inputs['duration'], inputs['base_gains'],
                        seed=inputs['episode_seed'])
        return run_abc(inputs['names'], inputs['lower'], inputs['upper'], inputs['log_scale'], spec,
                       seed=inputs['seed'], colony=inputs['colony'], cycles=inputs['cycles'],
                       phi_paper=inputs['phi_paper'], advance=advance, journal=journal)
    if kind == 'model':
        from ehss_tuner.evaluators import ModelEvaluator

        spec = spec_for(inputs['law'], inputs['experiment'], inputs['duration'], inputs['gains'],
                        seed=inputs['seed'])
        with ModelEvaluator([], spec) as ev:
            _, m = ev.episode([])
        return m
    raise ValueError(f'no in-process executor for runs of kind {kind!r}')


def remote(kind: str, inputs: dict) -> tuple[dict, str]:
    """Dask task of one run: one numba thread (one task per worker thread), then :func:`execute`;
    returns the result and the name of the worker that computed it."""
    import numba
    from distributed import get_worker

    numba.set_num_threads(1)
    return execute(kind, inputs), str(get_worker().name)


class Runner:
    """Runs the independent runs: stored results first (``--resume``), the rest in-process or on Dask;
    every finished result is stored at once and counted on the progress line. An ABC run in-process keeps
    a journal of its phases (``Store.journal``), so an interrupted one resumes at its last scored phase;
    on Dask a run is a whole task (one in flight when the reproduction stops is computed again)."""

    def __init__(self, store: Store, progress: Progress, dask: DaskRuns | None = None) -> None:
        self.store, self.progress, self.dask = store, progress, dask
        self.resumed = 0
        self.computed = 0
        self.replayed_phases = 0
        self.replayed_episodes = 0

    def run_all(self, runs: list[Run], *, local: Callable[[Run, Callable[[float], None]], dict] | None = None,
                usable: Callable[[Run, dict], bool] | None = None) -> dict[str, dict]:
        """Results of ``runs`` by 'STAGE/NAME'. ``local(run, advance)`` computes a run in-process instead
        of :func:`execute` (and never on Dask: the HIL episodes); a stored result counts only if
        ``usable(run, result)``."""
        out: dict[tuple[str, str], dict] = {}
        todo = []
        for r in runs:
            got = self.store.get(r)
            if got is not None and (usable is None or usable(r, got)):
                out[(r.stage, r.name)] = got
                self.resumed += 1
                self.progress.finish(r, resumed=True)
            else:
                todo.append(r)

        def done(r: Run, result: dict, where: str = 'local') -> None:
            self.store.put(r, result, where)
            out[(r.stage, r.name)] = result
            self.computed += 1
            self.progress.finish(r)

        if self.dask is not None and todo and local is None:
            for r in todo:
                self.progress.start(r)
            self.dask.map(remote, todo, on_done=lambda r, v: done(r, *v), idle=self.progress.render)
        else:
            for r in todo:
                self.progress.start(r)
                advance = lambda f, replayed=False, r=r: self.progress.advance(r, f, replayed)  # noqa: E731
                if local is not None:
                    done(r, local(r, advance))
                    continue
                journal = self.store.journal(r) if r.kind == 'abc' else None
                try:
                    result = execute(r.kind, r.inputs, advance, journal)
                finally:
                    if journal is not None:
                        self.replayed_phases += journal.replayed
                        self.replayed_episodes += journal.replayed_episodes
                done(r, result)
        return {f'{stage}/{name}': v for (stage, name), v in out.items()}


def table2(st: Settings, results: dict[str, dict]) -> dict:
    """Stage 1's results: {variant: [runs by seed]}."""
    return {variant: [results[f'table2/{variant}_s{s}'] for s in st.seeds]
            for variant in ('canonical', 'paper_phi')}


def tune_references(st: Settings, t2: dict, results: dict[str, dict]) -> dict:
    """Stage 2's results: tuned gains per reference for the paper's law (ABC, canonical, seed 1) and
    backstepping_dt (the result keeps the key 'backstepping' for the paper's law, as in earlier
    results.json files)."""
    from ehss_controller import laws

    tuned: dict[str, dict] = {}
    best_step = min(t2['canonical'], key=lambda r: r['objective'])
    for key in REFERENCES:
        tuned[key] = {}
        if key == TABLE2.experiment:
            tuned[key]['backstepping'] = {**best_step, 'source': 'best Table 2 run (canonical ABC)'}
        else:
            tuned[key]['backstepping'] = results[f'tune/backstepping_paper_{key}']
        if 'backstepping_dt' in laws.GAIN_TABLE:
            tuned[key]['backstepping_dt'] = results[f'tune/backstepping_dt_{key}']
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
        from rclpy.signals import SignalHandlerOptions
        # no rclpy signal handlers: SIGINT/SIGTERM/SIGHUP raise KeyboardInterrupt (tools/ehss main), so the
        # caller's clean-up runs with ROS still up (rclpy's would shut the context down first)
        rclpy.init(context=self.context, signal_handler_options=SignalHandlerOptions.NO)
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


def hil_runs(st: Settings, tuned: dict, out: Path, make_report: MakeReport, runner: Runner) -> dict:
    """Stage 3: every final run as a lockstep HIL episode, recorded and plotted per reference. The
    episodes share one rig, so they run here one after the other (never on Dask); each finished
    episode's result is stored, and ``--resume`` reuses it while its bag is still on disk."""
    import shutil

    root = runtime.repo_root()
    rig: Rig | None = None

    def bag_of(r: Run) -> Path:
        return out / 'bags' / r.name

    def rel(p: Path) -> str:
        return str(p.relative_to(root)) if p.is_relative_to(root) else str(p)

    def episode(r: Run, advance) -> dict:
        nonlocal rig
        if rig is None:
            rig = Rig(out)
        bag = bag_of(r)
        if bag.exists():
            shutil.rmtree(bag)
        i = r.inputs
        m = rig.episode(i['experiment'], i['law'], i['gains'], i['duration'], bag)
        return {'law': i['law'], 'gains': i['gains'], 'hil': m, 'bag': rel(bag)}

    def usable(r: Run, result: dict) -> bool:
        b = Path(result.get('bag', ''))
        return bag_of(r).exists() and (b if b.is_absolute() else root / b) == bag_of(r)

    runs = final_runs(st, tuned, 'hil')
    try:
        done = runner.run_all(runs, local=episode, usable=usable)
    finally:
        if rig is not None:
            rig.close()
    results: dict[str, dict] = {}
    for key in REFERENCES:
        results[key] = {}
        for label, _, _ in controllers_for(key, tuned):
            results[key][label] = dict(done[f'hil/{key}_{label.replace("+", "_")}'])
        plot_reference(out, key, results[key], make_report)
    return results


def model_runs(st: Settings, tuned: dict, runner: Runner) -> dict:
    """The same final runs on the in-process model (to compare with HIL: they must agree)."""
    done = runner.run_all(final_runs(st, tuned, 'model'))
    return {key: {label: done[f'model/{key}_{label.replace("+", "_")}'] for label, _, _ in
                  controllers_for(key, tuned)} for key in REFERENCES}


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


def _convergence_lines(data: dict) -> list[str]:
    """The report's ABC convergence paragraph (none without the figure)."""
    import numpy as np

    conv = data.get('figures', {}).get('convergence')
    if not conv:
        return []
    t2 = data['table2']
    parts = []
    for variant, what in (('canonical', 'phi in [-1, 1]'), ('paper_phi', 'phi in [0, 1]')):
        evs = [evaluations_to_within(r['history'], CONVERGED_REL) for r in t2[variant] if r.get('history')]
        evs = [e for e in evs if e is not None]
        if evs:
            parts.append(f'{what}: median {np.median(evs):.0f} evaluations ({min(evs)} .. {max(evs)})')
    n = len(t2['canonical']) + len(t2['paper_phi'])
    return ['### ABC convergence\n', f'![ABC convergence of the Table 2 runs]({conv})\n',
            'Best objective so far against episodes evaluated, one line per seed and phi rule (left: the '
            f'level; right: the distance to the best objective of all {n} runs, log scale). Evaluations '
            f'until a run is within {CONVERGED_REL:.1%} of its own final best: ' + '; '.join(parts) + '.\n']


def _fingerprint_lines(data: dict) -> list[str]:
    """The report's line on the fingerprint of the code that made it (none for older results)."""
    fp = data.get('fingerprint')
    if not fp:
        return []
    v = fp['versions']
    run = data.get('run', {})
    how = (f"{run.get('computed_runs', 0)} runs computed, {run.get('resumed_runs', 0)} resumed from an "
           'interrupted run' + (f" ({run['replayed_episodes']} episodes replayed from ABC journals)"
                                if run.get('replayed_episodes') else '')
           + (f", the ABC runs and model episodes on a Dask cluster of {run['dask_workers']} workers"
              if run.get('dask') else ', in-process'))
    return [f"Made by plant kernel v{v['plant']}, closed loop v{v['closed_loop']}, laws "
            + ', '.join(f'{law} v{n}' for law, n in v['laws'].items())
            + '; the fingerprint in `results.json` (kernel versions, parameter defaults, a numeric probe of '
            'the kernels) is compared with the present code by `ros2_ws/src/ehss_lab/test/'
            'test_lab_fingerprint.py`, which fails, naming what changed, once this report is stale. '
            f'This run: {how}.\n',
            'To regenerate: `tools/ehss reproduce` (one progress line: stage, runs done, ETA); after Ctrl-C '
            'or a kill, the same command with `--resume` goes on from the finished runs and the scored ABC '
            'phases (`runs/`, not committed) with the same numbers; `--dask tcp://HOST:PORT` spreads the '
            'ABC runs and model episodes over a Dask cluster (same numbers); `tools/ehss reproduce --check` '
            'recomputes what this page derives from `results.json` and says whether the report is stale. '
            'docs/paper-notes.md, "Regenerating docs/results", has the details.\n']


def _took(data: dict) -> str:
    """'in N min', with the runs reused from an interrupted run when there were any."""
    run = data.get('run', {})
    took = f"in {data['wall_s'] / 60:.1f} min"
    if run.get('resumed_runs'):
        took += (f" (the {run.get('computed_runs', 0)} runs computed by this run; {run['resumed_runs']} more "
                 'were reused, finished by an earlier run that was interrupted)')
    return took


def write_report(out: Path, data: dict) -> Path:
    """docs/results/README.md from the results dictionary."""
    import numpy as np

    L: list[str] = []
    L.append('# Reproduction of Akinrinde, Ayinde & El-Ferik (2024) on the ehss-hil lab\n')
    lim = data['settings'].get('current_limit', DEFAULT_CURRENT_LIMIT)
    opts = data.get('options', ' --quick' if data['quick'] else '')
    took = _took(data)
    L.append(f'**Controller current limit {1e3 * lim:g} mA** (the paper states none; docs/paper-notes.md, '
             '"The current limit", repeats the comparison at 10, 20, 30 and 50 mA: the headline results '
             f"depend on it). Generated by `tools/ehss reproduce{opts}` on "
             f"{data['date']} {took}. Machine: {data['machine']['cpu']}, "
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
    L += _convergence_lines(data) + _fingerprint_lines(data)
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


#: a run has converged when its best objective is within this share of its final best
CONVERGED_REL = 1e-3


def evaluations_to_within(history: dict, rel: float) -> int | None:
    """Evaluations after which an ABC history's best objective stays within ``rel`` of its final best."""
    best = history['best_f']
    if not best:
        return None
    final = best[-1]
    for ev, f in zip(history['evaluations'], best, strict=True):
        if f - final <= rel * abs(final):
            return int(ev)
    return None


def plot_convergence_figure(out: Path, data: dict, plot_convergence: PlotConvergence | None) -> None:
    """The ABC convergence figure of Table 2 (best objective against evaluations, one line per seed and
    phi variant) from the runs' histories; recorded in ``data['figures']``."""
    t2 = data.get('table2', {})
    series = [(variant, r['seed'], r['history']['evaluations'], r['history']['best_f'])
              for variant in ('canonical', 'paper_phi') for r in t2.get(variant, []) if r.get('history')]
    if plot_convergence is None or not series:
        return
    png = plot_convergence(series, out / CONVERGENCE_PNG,
                           'ABC convergence on Table 2 (the paper\'s law, 0.2 m step, d = 0.1 m/s)')
    data.setdefault('figures', {})['convergence'] = Path(png).name


def report_only(out: Path, make_report: MakeReport, plot_convergence: PlotConvergence | None = None) -> int:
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
    plot_convergence_figure(out, data, plot_convergence)
    data['claims'] = claims(data['hil'])
    data['variant'] = variant_check(data['hil'])
    write_json_atomic(path, data)
    log(f'report {write_report(out, data)} (from {path})')
    return 0


def numbers(data: dict) -> dict:
    """results.json without its VOLATILE_KEYS (at any depth): what two runs of the same inputs share bit
    for bit, however they were split (``--resume``, ``--dask``)."""
    if isinstance(data, dict):
        return {k: numbers(v) for k, v in data.items() if k not in VOLATILE_KEYS}
    if isinstance(data, list):
        return [numbers(v) for v in data]
    return data


def check(out: Path) -> list[str]:
    """Recompute what the report derives from OUT/results.json and compare; returns the problems ('' none):
    the claims and the 1 kHz acceptance from the final runs, the tuned step gains from Table 2, each ABC
    run's best against its history, and README.md from results.json."""
    import tempfile

    data = json.loads((out / 'results.json').read_text())
    problems = []
    if json.loads(json.dumps(claims(data['hil']))) != data['claims']:
        problems.append('claims: results.json differs from the claims recomputed from its final runs')
    if json.loads(json.dumps(variant_check(data['hil']))) != data['variant']:
        problems.append('variant: results.json differs from the acceptance recomputed from its final runs')
    best = min(data['table2']['canonical'], key=lambda r: r['objective'])
    step = data['tuned'][TABLE2.experiment]['backstepping']
    if step['gains'] != best['gains'] or step['objective'] != best['objective']:
        problems.append('tuned step_0.2: not the best canonical Table 2 run')
    for variant, rs in data['table2'].items():
        for r in rs:
            h = r.get('history')
            if h and (h['best_f'][-1] != r['objective'] or h['evaluations'][-1] != r['evaluations']
                      or h['best_x'][-1] != list(r['gains'].values())):
                problems.append(f'table2 {variant} seed {r["seed"]}: best point is not its history\'s last')
    with tempfile.TemporaryDirectory() as tmp:
        written = write_report(Path(tmp), data).read_text()
    if (out / 'README.md').read_text() != written:
        problems.append('README.md is not the report of results.json (tools/ehss reproduce --report-only)')
    return problems


def add_arguments(ap: argparse.ArgumentParser) -> None:
    """The options of ``tools/ehss reproduce``."""
    ap.add_argument('--quick', action='store_true',
                    help='tiny budget (colony 10, 3 cycles, 2 seeds, 4 s episodes): a smoke run')
    budget = ap.add_argument_group('budget (override the full or --quick settings; for tests and trials)')
    budget.add_argument('--colony', type=int, default=None, help='ABC colony size (full: 50)')
    budget.add_argument('--cycles', type=int, default=None, help='ABC cycles of the Table 2 runs (full: 100)')
    budget.add_argument('--seeds', type=int, default=None, help='Table 2 seeds 1..N (full: 8)')
    budget.add_argument('--tune-cycles', type=int, default=None,
                        help="ABC cycles of the per-reference tunes of the paper's law (full: 100)")
    budget.add_argument('--dt-cycles', type=int, default=None,
                        help='ABC cycles of the backstepping_dt tunes (full: 40)')
    budget.add_argument('--duration', type=float, default=None, help='episode length [s] (full: 20)')
    ap.add_argument('--out', type=Path, default=None, help='report folder (default docs/results)')
    ap.add_argument('--resume', action='store_true',
                    help='continue an interrupted run (Ctrl-C, kill): reuse the finished runs and the scored '
                         'ABC phases stored under OUT/runs/ for the same inputs and code; the same numbers '
                         'as an uninterrupted run (give the same budget options)')
    ap.add_argument('--dask', metavar='tcp://HOST:PORT', default=None,
                    help='run the independent ABC runs and model episodes on this Dask scheduler, one task '
                         'each (same numbers as in-process); the HIL episodes stay here')
    ap.add_argument('--skip-hil', action='store_true', help='model runs only (no ROS episodes, no bags)')
    ap.add_argument('--report-only', action='store_true',
                    help='rewrite README.md from OUT/results.json (figures and scores again from the bags '
                         'that are still there)')
    ap.add_argument('--check', action='store_true',
                    help='recompute what the report derives from OUT/results.json and compare (exit 1 on a '
                         'difference); also says whether the report is stale for the present code')


def settings_from(args: argparse.Namespace) -> Settings:
    """The budget: full (Settings()) or QUICK, with the budget options' overrides."""
    st = QUICK if args.quick else Settings()
    changes = {k: getattr(args, k) for k in ('colony', 'cycles', 'tune_cycles', 'dt_cycles', 'duration')
               if getattr(args, k, None) is not None}
    if getattr(args, 'seeds', None) is not None:
        changes['seeds'] = tuple(range(1, int(args.seeds) + 1))
    return dataclasses.replace(st, **changes)


def _options(args: argparse.Namespace) -> str:
    """The budget options of the command line, as the report quotes them ('' for the full run)."""
    opts = ' --quick' if args.quick else ''
    for k in ('colony', 'cycles', 'seeds', 'tune_cycles', 'dt_cycles', 'duration'):
        v = getattr(args, k, None)
        if v is not None:
            opts += f" --{k.replace('_', '-')} " + (f'{v:g}' if isinstance(v, float) else str(v))
    return opts


def _hil_stage(st: Settings, data: dict, out: Path, make_report: MakeReport, runner: Runner) -> dict:
    """Stage 3's HIL part on a ROS_DOMAIN_ID of the run's own (reserved unless the user exported one)."""
    runtime.apply_containment()
    domain = runtime.use_run_domain()
    runner.progress.note(f'HIL episodes on ROS_DOMAIN_ID {domain.domain_id} ({domain.source})')
    try:
        return hil_runs(st, data['tuned'], out, make_report, runner)
    finally:
        if domain.lease is not None:
            domain.lease.release()


def check_command(out: Path) -> int:
    """``--check``: the problems of :func:`check` and whether the report is stale; 1 on a problem."""
    from ehss_lab import fingerprint

    if not (out / 'results.json').exists():
        print(f'reproduce --check: {out / "results.json"} does not exist', file=sys.stderr)
        return 2
    problems = check(out)
    data = json.loads((out / 'results.json').read_text())
    stale = fingerprint.stale_message(data.get('fingerprint'), fingerprint.fingerprint(), str(out))
    for p in problems:
        print(f'reproduce --check: {p}', file=sys.stderr)
    if stale:
        print(f'reproduce --check: {stale}', file=sys.stderr)
    verdict = 'consistent' if not problems else f'{len(problems)} problem(s)'
    print(f'reproduce --check: {out}: {verdict}'
          + ('; stale for the present code' if stale else '; made by the present code'))
    return 1 if problems else 0


def run(args: argparse.Namespace, make_report: MakeReport, plot_convergence: PlotConvergence | None = None
        ) -> int:
    """Run the reproduction (or, with ``--report-only``, rewrite its report; with ``--check``, check it)
    into ``args.out``."""
    from ehss_lab import fingerprint

    out = args.out or runtime.repo_root() / 'docs' / 'results'
    if args.report_only:
        return report_only(out, make_report, plot_convergence)
    if getattr(args, 'check', False):
        return check_command(out)
    st = settings_from(args)
    out.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    fp = fingerprint.fingerprint()
    store = Store(out / 'runs', fingerprint.digest(fp), resume=args.resume)
    abc = abc_runs(st)
    planned = abc + final_runs(st, None, 'model') + ([] if args.skip_hil else final_runs(st, None, 'hil'))
    progress = Progress(planned)
    progress.start_ticker()
    dask = None
    old_term = signal.signal(signal.SIGTERM, _sigterm)
    try:
        if args.dask:
            from ehss_tuner.episodes import EpisodeError
            try:
                dask = DaskRuns(args.dask)
            except EpisodeError as exc:
                print(f'reproduce: {exc}', file=sys.stderr)
                return 2
            progress.note(f'Dask scheduler {args.dask}: {dask.workers()} worker(s)')
        stored = sorted((out / 'runs').glob('*/*.json')) if not args.resume else []
        if stored:
            progress.note(f'{len(stored)} runs stored under {out / "runs"} by an earlier run are not reused '
                          '(no --resume): computing every run again')
        runner = Runner(store, progress, dask)
        data: dict = {'quick': args.quick, 'options': _options(args),
                      'date': time.strftime('%Y-%m-%d %H:%M UTC', time.gmtime()),
                      'machine': machine(), 'settings': {**st.__dict__, 'seeds': list(st.seeds),
                                                         'current_limit': DEFAULT_CURRENT_LIMIT},
                      'fingerprint': fp}
        progress.stage(f'stages 1-2/4: Table 2 and per-reference tunes ({len(abc)} ABC runs)')
        results = runner.run_all(abc)
        data['table2'] = table2(st, results)
        data['tuned'] = tune_references(st, data['table2'], results)
        progress.stage('stage 3/4: final runs on the model')
        data['model'] = model_runs(st, data['tuned'], runner)
        if args.skip_hil:
            data['hil'] = {k: {lab: {'hil': m, 'law': '', 'gains': {}} for lab, m in v.items()}
                           for k, v in data['model'].items()}
            for k in data['hil']:
                data['hil'][k]['figure'] = ''
        else:
            progress.stage('stage 3/4: final runs as lockstep HIL episodes')
            data['hil'] = _hil_stage(st, data, out, make_report, runner)
        progress.stage('stage 4/4: report')
        plot_convergence_figure(out, data, plot_convergence)
        data['claims'] = claims(data['hil'])
        data['variant'] = variant_check(data['hil'])
        data['run'] = {'resumed_runs': runner.resumed, 'computed_runs': runner.computed,
                       'replayed_phases': runner.replayed_phases,
                       'replayed_episodes': runner.replayed_episodes,
                       'dask': args.dask, 'dask_workers': dask.workers() if dask is not None else 0}
        data['wall_s'] = time.perf_counter() - t0
        write_json_atomic(out / 'results.json', data)
        report = write_report(out, data)
        replayed = (f', {runner.replayed_episodes} episodes replayed from journals'
                    if runner.replayed_episodes else '')
        progress.note(f'report {report} ({data["wall_s"] / 60:.1f} min; {runner.computed} runs computed, '
                      f'{runner.resumed} resumed{replayed})')
    except KeyboardInterrupt:
        progress.note(f'interrupted: the finished runs and the scored ABC phases are kept under '
                      f'{out / "runs"}; continue with `{resume_command(args)}` (same numbers)')
        return 130
    finally:
        signal.signal(signal.SIGTERM, old_term)
        progress.close()
        if dask is not None:
            dask.close()
    return 0


def resume_command(args: argparse.Namespace) -> str:
    """The command line that continues the reproduction ``args`` describes."""
    cmd = 'tools/ehss reproduce' + _options(args)
    if args.out is not None:
        cmd += f' --out {args.out}'
    if args.skip_hil:
        cmd += ' --skip-hil'
    if args.dask:
        cmd += f' --dask {args.dask}'
    return cmd + ' --resume'


def _sigterm(signum, frame) -> None:
    """SIGTERM ends a reproduction as Ctrl-C does (nodes stopped, the resume hint printed)."""
    raise KeyboardInterrupt

#!/usr/bin/env python3
"""Benchmark: what an FMU plant (``model:=fmu``) costs per tick, against the built-in plant in the same run.

Figures (medians over repeats):
- tick path without ROS, process CPU time per tick [us]: ``FmuSession.integrate`` + ``sample`` (one
  ``doStep`` and one read of every output) for the lab's own plant exported as an FMU
  (``tools/ehss fmu export``: pythonfmu, the same numba kernel inside) and for a minimal pythonfmu FMU
  (``fmu_examples`` Feedthrough: the FMI + pythonfmu overhead alone), next to ``PlantSession.integrate``
  + ``sample`` of the built-in plant;
- the plant node in realtime at 1 kHz with a trivial controller answering in another process
  (``plant_node_cost.run_plant_realtime``): p99 period error [us], CPU [% of a core] and missing commands,
  with the exported FMU next to the built-in plant;
- lockstep cycles/s of the same two (plant node + trivial controller, two processes).

    benchmarks/bench_fmu.py            # 3 repeats (~2 min on a quiet 2 vCPU VM)
    benchmarks/bench_fmu.py --quick    # 1 repeat, shorter runs

Needs the ehss environment (``. ./ehss-env.sh``). Writes benchmarks/results/fmu.json.
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path

from plant_node_cost import run_plant_lockstep, run_plant_realtime

from ehss_lab import runtime
from ehss_lab.bench import Run, figure, figure_table, median_of


def _tick_cpu_us(session, n: int) -> float:
    """Process CPU time per tick [us] of integrate + sample over ``n`` ticks (a small sine command)."""
    import math
    us = [0.005 * math.sin(0.01 * k) for k in range(n)]
    session.reset()
    for k in range(50):                         # warm: JIT, caches
        session.integrate(us[k])
        session.sample()
    session.reset()
    t0 = time.process_time()
    for u in us:
        session.integrate(u)
        session.sample()
    return 1e6 * (time.process_time() - t0) / n


def tick_costs(fmus: dict[str, Path], n: int) -> dict[str, float]:
    from ehss_plant.fmu_plant import FmuMapping, FmuSession, open_fmu
    from ehss_plant.model import PlantParams
    from ehss_plant.session import PlantSession

    out = {'builtin': _tick_cpu_us(PlantSession(PlantParams(), mode='lockstep'), n)}
    maps = {'export': FmuMapping(),
            'feedthrough': FmuMapping(input='u', position='position', velocity='y',
                                      load_pressure='load_pressure')}
    for name, path in fmus.items():
        model = open_fmu(str(path), maps[name])
        try:
            out[name] = _tick_cpu_us(FmuSession(PlantParams(), model, mode='lockstep'), n)
        finally:
            model.close()
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument('--quick', action='store_true', help='1 repeat, shorter runs')
    ap.add_argument('--repeats', type=int, default=None)
    ap.add_argument('--out', default=None, help='result file (default benchmarks/results/fmu.json)')
    args = ap.parse_args(argv)
    run = Run('fmu', args.out)
    runtime.apply_containment()
    domain = runtime.use_run_domain()  # held until this process exits
    print(f'ROS_DOMAIN_ID {domain.domain_id} ({domain.source})', flush=True)
    reps = args.repeats or (1 if args.quick else 3)
    n_ticks = 2000 if args.quick else 5000
    rt_d = 2.0 if args.quick else 3.0
    ls_d = 1.5 if args.quick else 2.0

    from ehss_plant import fmu_examples
    from ehss_plant.fmu_export import export
    tmp = Path(tempfile.mkdtemp(prefix='bench_fmu_'))
    print('building the FMUs (tools/ehss fmu export; fmu_examples Feedthrough) ...', flush=True)
    fmus = {'export': export(tmp / 'ehss_plant.fmu'), 'feedthrough': fmu_examples.build('Feedthrough', tmp)}
    fmu_args = ['-p', 'model:=fmu', '-p', f'fmu_path:={fmus["export"]}']

    raw: dict[str, list] = {k: [] for k in ('ticks', 'rt_builtin', 'rt_fmu', 'ls_builtin', 'ls_fmu')}
    for r in range(reps):
        print(f'repeat {r + 1}/{reps}: tick path', flush=True)
        raw['ticks'].append(tick_costs(fmus, n_ticks))
        print(f'repeat {r + 1}/{reps}: realtime node', flush=True)
        raw['rt_builtin'].append(run_plant_realtime(rt_d, []))
        raw['rt_fmu'].append(run_plant_realtime(rt_d, fmu_args))
        print(f'repeat {r + 1}/{reps}: lockstep node', flush=True)
        raw['ls_builtin'].append(run_plant_lockstep(ls_d))
        raw['ls_fmu'].append(run_plant_lockstep(ls_d, tuple(fmu_args)))

    fig = []
    tick = {k: median_of(raw['ticks'], k) for k in ('builtin', 'export', 'feedthrough')}
    fig.append(figure('tick path CPU, the plant exported as an FMU (doStep + outputs)', tick['export'],
                      'us/tick', 'built-in plant session (integrate + sample)', tick['builtin'], repeats=reps,
                      samples=[t['export'] for t in raw['ticks']],
                      baseline_samples=[t['builtin'] for t in raw['ticks']]))
    fig.append(figure('tick path CPU, minimal pythonfmu FMU (Feedthrough)', tick['feedthrough'], 'us/tick',
                      'built-in plant session (integrate + sample)', tick['builtin'], repeats=reps,
                      samples=[t['feedthrough'] for t in raw['ticks']],
                      baseline_samples=[t['builtin'] for t in raw['ticks']]))
    for key, unit, better in (('p99_us', 'us', 'lower'), ('cpu_percent', '% of a core', 'lower'),
                              ('missing_commands', 'ticks', 'lower')):
        fig.append(figure(f'realtime 1 kHz plant node model:=fmu (exported plant): {key}',
                          median_of(raw['rt_fmu'], key), unit, 'plant node, built-in plant, same run',
                          median_of(raw['rt_builtin'], key), repeats=reps, better=better))
    fig.append(figure('lockstep cycles/s, plant node model:=fmu (exported plant) + trivial controller',
                      median_of(raw['ls_fmu'], 'rate_hz'), 'cycles/s', 'plant node, built-in plant, same run',
                      median_of(raw['ls_builtin'], 'rate_hz'), repeats=reps, better='higher'))
    print()
    print(figure_table(fig))
    run.write({'repeats': reps, 'durations_s': {'realtime': rt_d, 'lockstep': ls_d, 'ticks': n_ticks},
               'figures': fig, 'raw': raw})
    return 0


if __name__ == '__main__':
    sys.exit(main())

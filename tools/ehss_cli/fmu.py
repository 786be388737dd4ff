"""`tools/ehss fmu export -o ehss_plant.fmu`: the built-in plant as an FMI 2.0 co-simulation FMU
(pythonfmu; docs/fmu.md); `tools/ehss fmu check X.fmu`: can the plant node run this FMU (and why not)."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from ehss_cli.resim import parse_value  # NAME=VALUE text -> int, float, bool or str

HELP = 'FMU plants: export the built-in plant as an FMU, or check an FMU for the plant node'


def add_arguments(parser: argparse.ArgumentParser) -> None:
    sub = parser.add_subparsers(dest='fmu_command', metavar='ACTION', required=True)
    ex = sub.add_parser('export', help='write the built-in plant as an FMI 2.0 co-simulation FMU')
    ex.add_argument('-o', '--output', type=Path, default=Path('ehss_plant.fmu'), help='FMU file to write')
    ex.add_argument('--param', action='append', default=[], metavar='NAME=VALUE',
                    help='start value of a plant parameter (PlantParams field; repeatable)')
    ch = sub.add_parser('check', help='check an FMU and a mapping as the plant node would (exit 2: refused)')
    ch.add_argument('fmu', help='FMU file')
    ch.add_argument('--dt', type=float, default=0.001, help='the plant tick of the probe doStep [s]')
    for name, default in (('input', 'valve_current'), ('position', 'position'), ('velocity', 'velocity'),
                          ('load_pressure', 'load_pressure'), ('acceleration', '')):
        ch.add_argument(f'--{name.replace("_", "-")}', dest=name, default=default,
                        help=f'the fmu_{name} mapping (default {default!r})')


def run(args: argparse.Namespace) -> int:
    if args.fmu_command == 'export':
        return _export(args)
    return _check(args)


def _export(args: argparse.Namespace) -> int:
    from ehss_plant.fmu_export import export
    from ehss_plant.model import PlantParams

    changes = {}
    for item in args.param:
        name, _, val = item.partition('=')
        if name not in PlantParams.field_names():
            print(f'tools/ehss fmu export: unknown plant parameter {name!r}', file=sys.stderr)
            return 2
        v = parse_value(val)
        changes[name] = tuple(float(x) for x in val.split(',')) if name == 'theta' else v
    try:
        params = PlantParams().replace(**changes)
        path = export(args.output, params)
    except (ValueError, TypeError) as exc:
        print(f'tools/ehss fmu export: {exc}', file=sys.stderr)
        return 2
    print(f'wrote {path} (FMI 2.0 co-simulation, pythonfmu; needs CPython 3.11 with numpy and numba where '
          'it is loaded: docs/fmu.md)')
    return 0


def _check(args: argparse.Namespace) -> int:
    from ehss_plant.fmu_plant import FmuMapping, FmuRefused, open_fmu, read_variables, tunable_parameters

    mapping = FmuMapping(args.input, args.position, args.velocity, args.load_pressure, args.acceleration)
    try:
        model = open_fmu(args.fmu, mapping)   # read, checked, instantiated and initialised
        try:
            model.probe(args.dt)              # one doStep of a tick, as the node does at start-up
        finally:
            model.close()
    except FmuRefused as exc:
        print(f'refused: {exc}', file=sys.stderr)
        return 2
    md = model.md
    variables = read_variables(md)
    outs = [v.name for v in variables if v.causality == 'output']
    params = tunable_parameters(variables)
    print(f'{args.fmu}: FMI {md.fmiVersion} co-simulation {md.modelName!r}: runs as a plant with {mapping} '
          f'(first doStep of {args.dt:g} s passed)')
    print(f'  outputs ({len(outs)}): {", ".join(outs)}')
    print(f'  parameters ({len(params)}): {", ".join(p.name for p in params)}')
    return 0

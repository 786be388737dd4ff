"""`tools/ehss resim BAG`: re-simulate a bag's valve commands with the plant model and report the
largest deviation from its recorded plant states (a lockstep bag that begins at a reset must match
exactly; one that begins mid-run does not: the integrator step the plant carried into its first recorded
tick is not in the bag, docs/recording.md)."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

#: exit codes (docs/reliability.md, "Exit and result codes")
EXIT_OK = 0           # re-simulated the whole bag
EXIT_UNREADABLE = 1   # nothing usable in the bag (the reason is said)
EXIT_NOT_EXACT = 1    # --require-exact and the model deviates from the recorded states
EXIT_BAD_INPUT = 2    # bad options (an unknown --param)
EXIT_CUT = 3          # finished on what could be read of a cut or damaged bag (WARNING names the cut)
HELP = 're-simulate a bag: its recorded valve commands through the plant model, deviation from plant_state'


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument('bag', type=Path, help='rosbag2 folder or .mcap file')
    parser.add_argument('--applied', action='store_true',
                        help='feed the current the plant applied (its next plant_state.current) instead '
                        'of valve_command: separates command timing from the model')
    parser.add_argument('--param', action='append', default=[], metavar='NAME=VALUE',
                        help='override a plant parameter of the bag (repeatable)')
    parser.add_argument('--namespace', default=None, help='rig namespace (default: the bag has one)')
    parser.add_argument('--json', type=Path, default=None, help='also write the result as JSON here')
    parser.add_argument('--require-exact', action='store_true',
                        help='exit 1 unless the deviation is at rounding level (exit 3: the bag was '
                        'damaged or cut, the result covers what could be read)')


def parse_value(text: str):
    """A ``NAME=VALUE`` option's VALUE as int, float, bool (true/false) or the text itself."""
    for conv in (int, float):
        try:
            return conv(text)
        except ValueError:
            pass
    if text.lower() in ('true', 'false'):
        return text.lower() == 'true'
    return text


def run(args: argparse.Namespace) -> int:
    from ehss_plant.model import PlantParams
    from ehss_record.bag import BagError
    from ehss_record.resim import plant_params_from_bag, resimulate

    params = None
    if args.param:
        params = plant_params_from_bag(args.bag) or PlantParams()
        changes = {}
        for item in args.param:
            name, _, val = item.partition('=')
            if name not in PlantParams.field_names():
                print(f'tools/ehss resim: unknown plant parameter {name!r}', file=sys.stderr)
                return EXIT_BAD_INPUT
            changes[name] = parse_value(val)
        params = params.replace(**changes)
    try:
        res = resimulate(args.bag, params, namespace=args.namespace,
                         command_source='applied' if args.applied else 'valve_command')
    except (BagError, ValueError, OSError) as exc:
        print(f'tools/ehss resim: {exc}', file=sys.stderr)
        return EXIT_UNREADABLE
    print(f'{args.bag}: {res.steps} steps from step {res.first_step}, commands from {res.command_source}, '
          f'parameters from {res.params_source}, {res.missing_commands} missing commands')
    print(res.table())
    print('exact (rounding level)' if res.exact else 'NOT exact')
    if args.json:
        args.json.write_text(json.dumps(res.to_dict(), indent=1) + '\n')
    if res.bag_warning:
        cut = (f' ({res.cut_states} states past the last readable command left out: the bag is cut '
               'there, not a model deviation)' if res.cut_states else '')
        print(f'WARNING: the bag is cut or damaged; re-simulated only what could be read{cut}: '
              f'{res.bag_warning}', file=sys.stderr)
    if args.require_exact and not res.exact:
        return EXIT_NOT_EXACT
    return EXIT_CUT if res.bag_warning else EXIT_OK

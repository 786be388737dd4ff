"""`tools/ehss reproduce`: rerun the paper's study on the HIL lab; report under docs/results/."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

HELP = "rerun the paper's study (Table 2, four references x controllers as HIL episodes) and write the report"
TOOLS = Path(__file__).resolve().parents[1]


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument('--quick', action='store_true',
                        help='tiny budget (colony 10, 3 cycles, 2 seeds, 4 s episodes): a smoke run')
    parser.add_argument('--out', type=Path, default=None, help='report folder (default docs/results)')
    parser.add_argument('--skip-hil', action='store_true', help='model runs only (no ROS episodes, no bags)')


def run(args: argparse.Namespace) -> int:
    sys.path.insert(0, str(TOOLS))
    import reproduce

    argv = (['--quick'] if args.quick else []) + (['--skip-hil'] if args.skip_hil else [])
    if args.out is not None:
        argv += ['--out', str(args.out)]
    return reproduce.main(argv)

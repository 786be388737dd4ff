"""Shared runner for script families under tools/ (bench_NAME.py, study_NAME.py)."""

from __future__ import annotations

import argparse
import subprocess
import sys
from pathlib import Path

TOOLS = Path(__file__).resolve().parents[1]


def available(prefix: str) -> list[str]:
    """Names of the scripts present under tools/ as ``{prefix}_NAME.py``."""
    return sorted(p.stem[len(prefix) + 1:] for p in TOOLS.glob(f'{prefix}_*.py'))


def add_arguments(parser: argparse.ArgumentParser, prefix: str) -> None:
    """Arguments shared by the script families: names to run and --quick."""
    names = ', '.join(available(prefix)) or 'none yet'
    parser.add_argument('names', nargs='*', metavar='NAME', help=f'which to run (default: all of {names})')
    parser.add_argument('--quick', action='store_true', help='fewer repeats, for a smoke run')


def run(args: argparse.Namespace, prefix: str) -> int:
    """Run the named scripts (all when none is named) one after another; nonzero if any failed."""
    have = available(prefix)
    names = args.names or have
    unknown = [n for n in names if n not in have]
    if unknown:
        print(f'unknown {prefix}(es): {", ".join(unknown)}; available: {", ".join(have)}', file=sys.stderr)
        return 2
    rc = 0
    for name in names:
        print(f'== {prefix} {name} ==', flush=True)
        cmd = [sys.executable, str(TOOLS / f'{prefix}_{name}.py')] + (['--quick'] if args.quick else [])
        rc |= subprocess.call(cmd)
    return rc

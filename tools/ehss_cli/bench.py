"""`tools/ehss bench [NAME ...]`: run the benchmarks (tools/bench_NAME.py).

Each benchmark prints a table and writes bench/results/NAME.json with, for every figure, the
project's value, the baseline measured in the same run, their ratio, the repeats and the machine.
"""

from __future__ import annotations

import argparse
import subprocess
import sys
from pathlib import Path

HELP = 'run benchmarks (all, or the named ones); each prints a table and writes bench/results/NAME.json'
TOOLS = Path(__file__).resolve().parents[1]


def available() -> list[str]:
    """Names of the benchmarks present under tools/ (bench_NAME.py)."""
    return sorted(p.stem[len('bench_'):] for p in TOOLS.glob('bench_*.py'))


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument('names', nargs='*', metavar='NAME',
                        help=f'benchmarks to run (default: all of {", ".join(available()) or "none yet"})')
    parser.add_argument('--quick', action='store_true', help='fewer repeats, for a smoke run')


def run(args: argparse.Namespace) -> int:
    names = args.names or available()
    unknown = [n for n in names if n not in available()]
    if unknown:
        print(f'unknown benchmark(s): {", ".join(unknown)}; available: {", ".join(available())}',
              file=sys.stderr)
        return 2
    rc = 0
    for name in names:
        print(f'== bench {name} ==', flush=True)
        cmd = [sys.executable, str(TOOLS / f'bench_{name}.py')] + (['--quick'] if args.quick else [])
        rc |= subprocess.call(cmd)
    return rc

"""`tools/ehss test`: run the whole test suite (sets up first if needed)."""

from __future__ import annotations

import argparse
import subprocess
import sys
from pathlib import Path

HELP = 'run the whole test suite with pytest (extra arguments go to pytest)'
ROOT = Path(__file__).resolve().parents[2]


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument('pytest_args', nargs=argparse.REMAINDER, help='arguments passed to pytest')


def run(args: argparse.Namespace) -> int:
    cmd = [sys.executable, '-m', 'pytest', *args.pytest_args]
    rc = subprocess.call(cmd, cwd=ROOT)
    if rc == 5:
        print('tools/ehss test: no tests ran', file=sys.stderr)
        return 1
    return rc

"""`tools/ehss setup`: create or refresh the venv and the ROS 2 workspace build."""

from __future__ import annotations

import argparse
import subprocess
from pathlib import Path

HELP = 'set up the venv (pinned ROS 2 Kilted wheels) and build ros2_ws (idempotent)'
ROOT = Path(__file__).resolve().parents[2]


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument('--force', action='store_true', help='redo every step even if nothing changed')
    parser.add_argument('--extras', choices=('bench',), default=None,
                        help='also install the pinned peers of `tools/ehss bench abc` (~200 MB); that '
                             'benchmark does it itself when they are missing')


def run(args: argparse.Namespace) -> int:
    cmd = [str(ROOT / 'tools' / 'setup.sh')] + (['--force'] if args.force else [])
    cmd += ['--extras', args.extras] if args.extras else []
    return subprocess.call(cmd)

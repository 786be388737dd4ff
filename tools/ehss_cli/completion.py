"""`tools/ehss completion SHELL`: print the shell code that completes tools/ehss subcommands and options.

Uses argcomplete (pinned in requirements.txt): the printed code calls tools/ehss with the line typed so
far, and tools/ehss answers from its own argument parser (no set-up run, no ROS). Enable it with::

    source <(tools/ehss completion bash)        # this shell; add the line to ~/.bashrc to keep it
"""

from __future__ import annotations

import argparse
from pathlib import Path

HELP = ('print the shell completion code for tools/ehss (bash, zsh or fish): '
        'source <(tools/ehss completion bash)')
ROOT = Path(__file__).resolve().parents[2]


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument('shell', nargs='?', default='bash', choices=('bash', 'zsh', 'fish'),
                        help='shell to print the completion code for (default bash)')


def names() -> list[str]:
    """How tools/ehss is typed: from the checkout root, from it with ./, and by absolute path."""
    return ['tools/ehss', './tools/ehss', str(ROOT / 'tools' / 'ehss')]


def run(args: argparse.Namespace) -> int:
    import argcomplete

    print(argcomplete.shellcode(names(), shell=args.shell))
    return 0

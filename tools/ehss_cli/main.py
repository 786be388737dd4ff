"""ehss-hil command-line entry point: `tools/ehss SUBCOMMAND [options]`.

Each subcommand lives in its own module of this folder and exposes ``HELP`` (one line),
``add_arguments(parser)`` and ``run(args) -> int``.
"""

from __future__ import annotations

import argparse
import importlib
import os
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))
try:  # the lab runtime, from the overlay; before the first build, from its source folder
    import ehss_lab  # noqa: F401
except ModuleNotFoundError:
    sys.path.append(str(Path(__file__).resolve().parents[2] / 'ros2_ws' / 'src' / 'ehss_lab'))

#: subcommand name -> module in ehss_cli (order = order in --help)
SUBCOMMANDS = {
    'setup': 'setup',
    'test': 'test',
    'demo': 'demo',
    'tune': 'tune',
    'record': 'record',
    'replay': 'replay',
    'live': 'live',
    'resim': 'resim',
    'fmu': 'fmu',
    'plot': 'plot',
    'study': 'study',
    'reproduce': 'reproduce',
    'bench': 'bench',
    'completion': 'completion',
}

#: exit codes of tools/ehss itself (docs/reliability.md, "Exit and result codes"); a subcommand has its own
EXIT_USAGE = 2          # unknown subcommand or options (argparse also exits 2)
EXIT_INTERRUPTED = 130  # SIGINT/SIGTERM/SIGHUP reached a subcommand that has no stop of its own


def _load(name: str):
    try:
        return importlib.import_module(f'ehss_cli.{SUBCOMMANDS[name]}')
    except ModuleNotFoundError as exc:
        if exc.name == f'ehss_cli.{SUBCOMMANDS[name]}':
            return None
        raise


def build_parser() -> argparse.ArgumentParser:
    """Build the argument parser with every available subcommand."""
    parser = argparse.ArgumentParser(
        prog='tools/ehss',
        description='ehss-hil: ROS 2 hardware-in-the-loop lab for electro-hydraulic servo systems.',
    )
    sub = parser.add_subparsers(dest='command', metavar='SUBCOMMAND')
    for name in SUBCOMMANDS:
        mod = _load(name)
        if mod is None:
            continue
        p = sub.add_parser(name, help=mod.HELP, description=mod.HELP)
        mod.add_arguments(p)
        p.set_defaults(_run=mod.run)
    return parser


def main(argv: list[str] | None = None) -> int:
    """Parse arguments and run the chosen subcommand."""
    parser = build_parser()
    if '_ARGCOMPLETE' in os.environ:  # called by the shell completion code (tools/ehss completion)
        import argcomplete

        argcomplete.autocomplete(parser)  # prints the completions and exits
    argv = sys.argv[1:] if argv is None else list(argv)
    if argv[:1] == ['test'] and not {'-h', '--help'} & set(argv[1:2]):
        # everything after `test` goes to pytest as is (argparse would take `-q`, `-k` for its own)
        args = parser.parse_args(['test'])
        args.pytest_args = argv[1:]
    else:
        args = parser.parse_args(argv)
    if not getattr(args, '_run', None):
        parser.print_help()
        return 0 if not argv else EXIT_USAGE
    old = None
    try:  # SIGTERM and SIGHUP end a subcommand like Ctrl-C: its clean-up stops what it started
        from ehss_common import containment
        old = containment.forward_stop_signals()
    except ModuleNotFoundError:  # before the first build (setup, help)
        pass
    try:
        return int(args._run(args) or 0)
    except KeyboardInterrupt:
        print('tools/ehss: interrupted', file=sys.stderr)
        return EXIT_INTERRUPTED
    finally:
        if old is not None:
            containment.restore_signals(old)


if __name__ == '__main__':
    sys.exit(main())

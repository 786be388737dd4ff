"""`tools/ehss study [NAME ...]`: run the numerical studies (studies/study_NAME.py).

Each study prints a table and writes studies/results/NAME.json (e.g. the discrete-time study of the
paper's backstepping law against the control rate).
"""

from __future__ import annotations

import argparse

from ehss_cli import scripts

HELP = 'run numerical studies (all, or the named ones); each writes studies/results/NAME.json'


def add_arguments(parser: argparse.ArgumentParser) -> None:
    scripts.add_arguments(parser, 'study')


def run(args: argparse.Namespace) -> int:
    return scripts.run(args, 'study')

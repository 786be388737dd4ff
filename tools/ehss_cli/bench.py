"""`tools/ehss bench [NAME ...]`: run the benchmarks (benchmarks/bench_NAME.py).

Each benchmark prints a table and writes benchmarks/results/NAME.json with, for every figure, the
project's value, the baseline measured in the same run, their ratio, the repeats and the machine.
"""

from __future__ import annotations

import argparse

from ehss_cli import scripts

HELP = ('run benchmarks (all, or the named ones); each prints a table and writes '
        'benchmarks/results/NAME.json')


def add_arguments(parser: argparse.ArgumentParser) -> None:
    scripts.add_arguments(parser, 'bench')


def run(args: argparse.Namespace) -> int:
    return scripts.run(args, 'bench')

"""`tools/ehss reproduce`: rerun the paper's study on the HIL lab; report under docs/results/.

The pipeline is ``ehss_lab.reproduce``; this module parses the options and hands it the plot tool's
report and convergence-figure functions.
"""

from __future__ import annotations

import argparse

HELP = "rerun the paper's study (Table 2, four references x controllers as HIL episodes) and write the report"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    from ehss_lab import reproduce

    reproduce.add_arguments(parser)


def run(args: argparse.Namespace) -> int:
    from ehss_cli.plot import make_report, plot_convergence
    from ehss_lab import reproduce

    return reproduce.run(args, make_report, plot_convergence)

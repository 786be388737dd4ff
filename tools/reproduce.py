#!/usr/bin/env python3
"""Reproduce the paper's study on the HIL lab and write a report under docs/results/.

Thin entry point: the pipeline is ``ehss_lab.reproduce`` (stages, settings, report); the figures come
from the plot tool (``tools/ehss_cli/plot.py``). Same as ``tools/ehss reproduce`` (see ``--help``).
"""

from __future__ import annotations

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

from ehss_cli.plot import make_report  # noqa: E402
from ehss_lab import reproduce  # noqa: E402

if __name__ == '__main__':
    sys.exit(reproduce.main(sys.argv[1:], make_report))

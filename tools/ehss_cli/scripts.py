"""Shared runner for the script families: benchmarks/bench_NAME.py and studies/study_NAME.py.

A script whose peers are not part of the set-up (``EXTRAS``: the optimisers `bench abc` compares with)
gets them installed on first use, pinned, by ``tools/setup.sh --extras NAME``.
"""

from __future__ import annotations

import argparse
import importlib.metadata
import subprocess
import sys
from pathlib import Path

TOOLS = Path(__file__).resolve().parents[1]
ROOT = TOOLS.parent
#: family -> the folder of its scripts (each writes its results into FOLDER/results/)
FOLDERS = {'bench': ROOT / 'benchmarks', 'study': ROOT / 'studies'}

#: (family, script) -> extras of tools/setup.sh it needs, with the files that pin them
EXTRAS = {('bench', 'abc'): 'bench'}
EXTRAS_FILES = {'bench': ('requirements-bench.lock', 'requirements-bench-nodeps.txt')}
EXTRAS_WHAT = {'bench': 'the peer optimisers mealpy, niapy and beecolpy (with pandas, opfunu, openpyxl: '
                        '~200 MB)'}


def available(prefix: str) -> list[str]:
    """Names of the scripts present in the family's folder as ``{prefix}_NAME.py``."""
    return sorted(p.stem[len(prefix) + 1:] for p in FOLDERS[prefix].glob(f'{prefix}_*.py'))


def add_arguments(parser: argparse.ArgumentParser, prefix: str) -> None:
    """Arguments shared by the script families: names to run and --quick."""
    names = ', '.join(available(prefix)) or 'none yet'
    arg = parser.add_argument('names', nargs='*', metavar='NAME',
                              help=f'which to run (default: all of {names})')
    arg.completer = lambda **_: available(prefix)  # tools/ehss completion
    parser.add_argument('--quick', action='store_true', help='fewer repeats, for a smoke run')


def missing_pins(files: tuple[str, ...], root: Path = ROOT) -> list[str]:
    """The ``name==version`` pins of ``files`` that are not installed at that version."""
    out = []
    for f in files:
        for line in (root / f).read_text().splitlines():
            line = line.split('#', 1)[0].strip()
            if '==' not in line:
                continue
            name, version = (x.strip() for x in line.split('==', 1))
            try:
                have = importlib.metadata.version(name)
            except importlib.metadata.PackageNotFoundError:
                have = None
            if have != version:
                out.append(line)
    return out


def ensure_extras(prefix: str, name: str) -> int:
    """Install the extras script ``name`` needs when they are missing; 0 when they are there."""
    extras = EXTRAS.get((prefix, name))
    if extras is None:
        return 0
    missing = missing_pins(EXTRAS_FILES[extras])
    if not missing:
        return 0
    print(f'{prefix} {name} needs {EXTRAS_WHAT[extras]}, not installed by the set-up; installing the '
          f'pinned versions ({", ".join(EXTRAS_FILES[extras])}) with tools/setup.sh --extras {extras} ...',
          flush=True)
    rc = subprocess.call([str(TOOLS / 'setup.sh'), '--extras', extras])
    if rc != 0:
        print(f'tools/ehss {prefix}: could not install the {extras} extras (see above); '
              f'{prefix} {name} is not run', file=sys.stderr)
    return rc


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
        if ensure_extras(prefix, name) != 0:
            rc |= 1
            continue
        script = FOLDERS[prefix] / f'{prefix}_{name}.py'
        cmd = [sys.executable, str(script)] + (['--quick'] if args.quick else [])
        rc |= subprocess.call(cmd)
    return rc

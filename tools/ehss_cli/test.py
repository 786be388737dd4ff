"""`tools/ehss test`: run the whole test suite (sets up first if needed).

With no test paths and no selection, the suite runs as two pytest processes side by side: the
integration tests (``tests/``: nodes over DDS, the CLI) in the foreground, and the package tests
(``ros2_ws/src/*/test``: pure, no ROS graph, CPU-bound numerics) at lower priority (nice 10), their
output in ``log/package-tests.log`` and their summary printed at the end. The integration tests wait on
their processes more than they compute (about one core of two on average), so the package tests fill the
other. ``--one-process`` (or any test path or selection) runs one pytest over what it is given.
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
from pathlib import Path

HELP = ('run the whole test suite with pytest (extra arguments go to pytest; with no test path or selection '
        'the integration and package tests run side by side, --one-process for one pytest)')
ROOT = Path(__file__).resolve().parents[2]
INTEGRATION = ['tests']
PACKAGES = sorted(str(p.relative_to(ROOT)) for p in (ROOT / 'ros2_ws' / 'src').glob('*/test'))
PACKAGE_LOG = ROOT / 'log' / 'package-tests.log'
#: pytest options that choose tests (the suite is then run as one process over the choice)
SELECTING = ('-k', '-m', '--deselect', '--lf', '--last-failed', '--ff', '--failed-first', '--sw',
             '--stepwise', '--pyargs')


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument('pytest_args', nargs=argparse.REMAINDER,
                        help='arguments passed to pytest (--one-process first: one pytest for everything)')


def side_by_side(pytest_args: list[str]) -> bool:
    """True when the arguments choose no tests: no test path or node id, no selecting option (only options
    such as -x, -q, --durations=N, -p no:cacheprovider)."""
    def chooses(a: str) -> bool:
        if a.startswith('-'):
            return a.split('=', 1)[0] in SELECTING
        return '::' in a or (ROOT / a).exists() or Path(a).exists()
    return not any(chooses(a) for a in pytest_args)


def run(args: argparse.Namespace) -> int:
    extra = list(args.pytest_args)
    one = bool(extra) and extra[0] == '--one-process'
    if one:
        extra = extra[1:]
    if one or not side_by_side(extra):
        return _rc(subprocess.call([sys.executable, '-m', 'pytest', *extra], cwd=ROOT))
    return _two_streams(extra)


def _rc(rc: int, what: str = '') -> int:
    if rc == 5:
        print(f'tools/ehss test: no tests ran{what}', file=sys.stderr)
        return 1
    return rc


def _two_streams(extra: list[str]) -> int:
    PACKAGE_LOG.parent.mkdir(parents=True, exist_ok=True)
    print(f'tools/ehss test: package tests ({", ".join(PACKAGES)}) side by side at nice 10, output in '
          f'{PACKAGE_LOG.relative_to(ROOT)}', flush=True)
    with open(PACKAGE_LOG, 'wb') as log:
        pkg = subprocess.Popen([sys.executable, '-m', 'pytest', '-p', 'no:cacheprovider', *extra, *PACKAGES],
                               cwd=ROOT, stdout=log, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL,
                               preexec_fn=lambda: os.nice(10))
    try:
        rc_int = subprocess.call([sys.executable, '-m', 'pytest', *extra, *INTEGRATION], cwd=ROOT)
        rc_pkg = pkg.wait()
    finally:
        if pkg.poll() is None:   # interrupted: the package tests end with the suite
            pkg.terminate()
            try:
                pkg.wait(30)
            except subprocess.TimeoutExpired:
                pkg.kill()
                pkg.wait()
    text = PACKAGE_LOG.read_text(errors='replace')
    lines = text.splitlines()
    if rc_pkg in (0, 5):
        tail = [ln for ln in lines if ln.startswith(('SKIPPED', 'XFAIL', 'XPASS'))]
        tail += [ln for ln in lines if ln.strip()][-1:]   # pytest's closing line: counts and time
    else:   # the failures as pytest reported them
        heads = [i for i, ln in enumerate(lines)
                 if ln.startswith('=') and ('FAILURES' in ln or 'ERRORS' in ln)]
        start = heads[0] if heads else max(0, len(lines) - 200)
        tail = lines[start:]
    print(f'\ntools/ehss test: package tests ({PACKAGE_LOG.relative_to(ROOT)}):', flush=True)
    print('\n'.join(tail), flush=True)
    rc_int, rc_pkg = _rc(rc_int, ' in tests/'), _rc(rc_pkg, ' in the package tests')
    if rc_int == 0 and rc_pkg == 0:
        return 0
    print(f'tools/ehss test: FAILED (integration tests exit {rc_int}, package tests exit {rc_pkg})',
          file=sys.stderr)
    return rc_int or rc_pkg

"""Package boundaries that ROS tools can trust: every import of a package is declared in its package.xml
(rosdep keys), no dependency cycle between the lab's packages, and `colcon test` runs each package's
own tests (test/, pytest) -- the same files `tools/ehss test` collects."""

from __future__ import annotations

import ast
import re
import subprocess
import sys
import xml.etree.ElementTree as ET
from pathlib import Path

import pytest

from rosutil import ROOT

SRC = ROOT / 'ros2_ws' / 'src'
PACKAGES = sorted(p.name for p in SRC.iterdir() if (p / 'package.xml').is_file())
PYTHON_PACKAGES = [p for p in PACKAGES if (SRC / p / 'setup.py').is_file()]

#: import name -> rosdep key, for modules that are not ROS packages themselves
MODULE_KEYS = {
    'numpy': 'python3-numpy', 'scipy': 'python3-scipy', 'numba': 'python3-numba', 'yaml': 'python3-yaml',
    'mcap': 'python3-mcap', 'mcap_ros2': 'python3-mcap-ros2-support', 'rosbags': 'python3-rosbags',
    'matplotlib': 'python3-matplotlib', 'dask': 'python3-dask', 'distributed': 'python3-distributed',
    'psutil': 'python3-psutil', 'pytest': 'python3-pytest', 'argcomplete': 'python3-argcomplete',
    'websockets': 'python3-websockets', 'foxglove': 'python3-foxglove-sdk-pip',
    'playwright': 'python3-playwright', 'hypothesis': 'python3-hypothesis', 'zstandard': 'python3-zstandard',
    'lz4': 'python3-lz4', 'fmpy': 'python3-fmpy-pip', 'pythonfmu': 'python3-pythonfmu-pip',
    'pythonfmu3': 'python3-pythonfmu3-pip',
    # ROS packages that are not on PyPI (so not installed here); their rosdep key is their name
    'launch': 'launch', 'launch_ros': 'launch_ros',
}
#: declarations still missing in packages whose owners fix them; must equal what the scan finds, so a
#: fix (or a new gap) shows up here instead of passing silently. Empty when every package is clean.
PENDING: dict[str, set[str]] = {}


def _is_ros_package(name: str) -> bool:
    """An ament package (its own rosdep key): one of ours or one installed in the venv/overlay."""
    import os
    if (SRC / name / 'package.xml').is_file():
        return True
    return any((Path(p) / 'share' / name / 'package.xml').is_file()
               for p in os.environ.get('AMENT_PREFIX_PATH', '').split(':') if p)


def _imports(folder: Path) -> set[str]:
    """Top-level names of the absolute imports in the Python files under ``folder`` (function-local too)."""
    out: set[str] = set()
    for f in folder.rglob('*.py') if folder.is_dir() else []:
        for n in ast.walk(ast.parse(f.read_text(), str(f))):
            if isinstance(n, ast.Import):
                out |= {a.name.split('.')[0] for a in n.names}
            elif isinstance(n, ast.ImportFrom) and n.level == 0 and n.module:
                out.add(n.module.split('.')[0])
    return out


def _key(module: str) -> str:
    if _is_ros_package(module):
        return module
    assert module in MODULE_KEYS, f'import {module!r}: add its rosdep key to MODULE_KEYS'
    return MODULE_KEYS[module]


def declared(pkg: str) -> dict[str, set[str]]:
    root = ET.parse(SRC / pkg / 'package.xml').getroot()
    tags = {t: {e.text.strip() for e in root.iter(t)} for t in ('depend', 'exec_depend', 'test_depend',
                                                              'build_depend')}
    run = tags['depend'] | tags['exec_depend']
    return {'exec': run, 'test': run | tags['test_depend']}


def missing_declarations(pkg: str) -> set[str]:
    """'exec: KEY' / 'test: KEY' for each imported module whose rosdep key package.xml lacks."""
    skip = set(sys.stdlib_module_names) | {pkg}
    have = declared(pkg)
    out = set()
    for kind, folders in (('exec', [SRC / pkg / pkg, SRC / pkg / 'launch']), ('test', [SRC / pkg / 'test'])):
        mods = set().union(*(_imports(f) for f in folders)) - skip
        out |= {f'{kind}: {_key(m)}' for m in mods if _key(m) not in have[kind]}
    return out


@pytest.mark.parametrize('pkg', PYTHON_PACKAGES)
def test_every_import_is_declared_in_package_xml(pkg: str) -> None:
    """Clean packages declare every import; a package in PENDING misses exactly the listed keys (its
    owner's fix turns this red until PENDING is updated: nothing passes or fails silently)."""
    assert missing_declarations(pkg) == PENDING.get(pkg, set()), (
        f'{pkg}/package.xml: missing {sorted(missing_declarations(pkg))}; PENDING lists '
        f'{sorted(PENDING.get(pkg, set()))}')


def test_pending_list_names_only_real_packages() -> None:
    assert set(PENDING) <= set(PYTHON_PACKAGES)
    assert 'ehss_lab' not in PENDING  # the runtime package is clean


def test_the_lab_packages_form_no_dependency_cycle() -> None:
    # declared and imported dependencies (an undeclared import still makes a cycle)
    deps = {p: {d for d in declared(p)['exec'] | _imports(SRC / p / p) if d in PACKAGES and d != p}
            for p in PACKAGES}
    state: dict[str, str] = {}

    def visit(p: str, path: list[str]) -> None:
        if state.get(p) == 'done':
            return
        assert state.get(p) != 'open', 'dependency cycle: ' + ' -> '.join([*path, p])
        state[p] = 'open'
        for d in sorted(deps[p]):
            visit(d, [*path, p])
        state[p] = 'done'

    for p in PACKAGES:
        visit(p, [])


def _module_name(f: Path) -> str:
    """Dotted name of a package source file (``ros2_ws/src/<pkg>/<pkg>/a/b.py`` -> ``<pkg>.a.b``)."""
    parts = list(f.relative_to(SRC).parts[1:])
    parts[-1] = parts[-1][:-3]
    return '.'.join(parts[:-1] if parts[-1] == '__init__' else parts)


def _module_files() -> dict[str, Path]:
    return {_module_name(f): f for p in PYTHON_PACKAGES for f in sorted((SRC / p / p).rglob('*.py'))}


def import_graph(files: dict[str, Path] | None = None,
                 read=lambda f: f.read_text()) -> dict[str, set[str]]:
    """Module -> the lab modules it imports, over every ``ehss_*`` module of the packages: every import
    statement counts, at module level or inside a function (a lazy import defers a circle, it does not
    remove it); ``from a import b`` is an edge to ``a.b`` when that is a module, else to ``a``."""
    files = _module_files() if files is None else files
    mods = set(files)
    graph: dict[str, set[str]] = {}
    for name, f in files.items():
        is_pkg = f.name == '__init__.py'
        here = name.split('.') if is_pkg else name.split('.')[:-1]
        out: set[str] = set()
        for n in ast.walk(ast.parse(read(f), str(f))):
            if isinstance(n, ast.Import):
                targets = [a.name for a in n.names]
            elif isinstance(n, ast.ImportFrom):
                base = '.'.join(here[:len(here) - n.level + 1] + ([n.module] if n.module else [])) \
                    if n.level else (n.module or '')
                targets = [f'{base}.{a.name}' if f'{base}.{a.name}' in mods else base for a in n.names]
            else:
                continue
            for t in targets:
                while t and t not in mods:  # import a.b.c of a non-module attribute -> a.b
                    t = t.rpartition('.')[0]
                if t and t != name:
                    out.add(t)
        graph[name] = out
    return graph


def _way_round(graph: dict[str, set[str]], start: str) -> list[str] | None:
    """A shortest import path ``start -> ... -> start`` (breadth first), or None."""
    prev: dict[str, str] = {}
    frontier = [start]
    while frontier:
        nxt = []
        for v in frontier:
            for w in sorted(graph.get(v, ())):
                if w == start:
                    path = [v]
                    while path[-1] != start:
                        path.append(prev[path[-1]])
                    return [*reversed(path), start]
                if w not in prev:
                    prev[w] = v
                    nxt.append(w)
        frontier = nxt
    return None


def import_circles(graph: dict[str, set[str]]) -> list[list[str]]:
    """The import circles of ``graph``, each once: a shortest path ``a -> b -> ... -> a``."""
    circles, seen = [], set()
    for v in sorted(graph):
        path = _way_round(graph, v)
        if path and frozenset(path) not in seen:
            seen.add(frozenset(path))
            circles.append(path)
    return circles


def test_no_import_circle_between_or_inside_the_packages() -> None:
    """The module import graph of every lab package (imports inside functions included) has no circle,
    within a package or across packages: each pair of modules imports one way."""
    circles = import_circles(import_graph())
    assert circles == [], 'import circles: ' + '; '.join(' -> '.join(c) for c in circles)


def test_the_import_graph_sees_lazy_imports_and_finds_circles(tmp_path: Path) -> None:
    """The graph holds the function-level imports (``ModelEvaluator`` opens its Dask pool lazily), and a
    circle through a lazy import, relative or absolute, is found."""
    graph = import_graph()
    assert 'ehss_tuner.dask_pool' in graph['ehss_tuner.evaluators']
    assert 'ehss_tuner.inprocess' in graph['ehss_tuner.hil']
    assert 'ehss_plant.model' in graph['ehss_plant.scenario']
    pkg = tmp_path / 'ehss_x' / 'ehss_x'
    pkg.mkdir(parents=True)
    (pkg / '__init__.py').write_text('')
    (pkg / 'a.py').write_text('from .b import f\n')
    (pkg / 'b.py').write_text('def f():\n    from ehss_x import a\n    return a\n')
    (pkg / 'c.py').write_text('import ehss_x.a\n')
    files = {'ehss_x': pkg / '__init__.py', **{f'ehss_x.{m}': pkg / f'{m}.py' for m in 'abc'}}
    graph = import_graph(files)
    assert graph == {'ehss_x': set(), 'ehss_x.a': {'ehss_x.b'}, 'ehss_x.b': {'ehss_x.a'},
                     'ehss_x.c': {'ehss_x.a'}}
    assert import_circles(graph) == [['ehss_x.a', 'ehss_x.b', 'ehss_x.a']]


@pytest.mark.parametrize('pkg', PYTHON_PACKAGES)
def test_each_python_package_has_tests_that_colcon_runs_with_pytest(pkg: str) -> None:
    tests = sorted((SRC / pkg / 'test').glob('test_*.py'))
    assert tests, f'{pkg} has no test/test_*.py (package tests go there: pure, fast, no ROS graph)'
    assert re.search(r"extras_require=\{'test': \['pytest'\]\}", (SRC / pkg / 'setup.py').read_text()), \
        f"{pkg}/setup.py: extras_require={{'test': ['pytest']}} makes colcon test use pytest"
    assert 'python3-pytest' in declared(pkg)['test']
    pyproject = (ROOT / 'pyproject.toml').read_text()
    assert '"ros2_ws/src/*/test"' in pyproject  # and tools/ehss test collects the same files


def test_colcon_test_runs_the_package_tests(tmp_path: Path) -> None:
    """`colcon test` on the lab runtime package, for real: pytest runs its test/ folder and colcon's
    results count every test of it, none failed."""
    pkg = 'ehss_lab'
    expected = subprocess.run([sys.executable, '-m', 'pytest', '--collect-only', '-q',
                               f'ros2_ws/src/{pkg}/test'], cwd=ROOT, capture_output=True, text=True,
                              timeout=120)
    n = sum('::' in ln for ln in expected.stdout.splitlines())
    assert n >= 10, expected.stdout
    base = ['colcon', '--log-base', str(tmp_path / 'log')]
    out = subprocess.run([*base, 'test', '--packages-select', pkg, '--test-result-base',
                          str(tmp_path / 'res'), '--build-base', str(ROOT / 'ros2_ws' / 'build'),
                          '--install-base', str(ROOT / 'ros2_ws' / 'install')],
                         cwd=ROOT / 'ros2_ws', capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, out.stdout[-3000:] + out.stderr[-3000:]
    res = subprocess.run([*base, 'test-result', '--test-result-base', str(tmp_path / 'res'), '--all'],
                         cwd=ROOT / 'ros2_ws', capture_output=True, text=True, timeout=60)
    assert f'Summary: {n} tests, 0 errors, 0 failures, 0 skipped' in res.stdout, res.stdout


def test_ruff_is_clean() -> None:
    """`ruff check .` (pyproject.toml: pycodestyle, pyflakes, isort, bugbear, pyupgrade and C901 at the
    default complexity 10) passes: the suite, and so CI, holds the lint as well."""
    out = subprocess.run([sys.executable, '-m', 'ruff', 'check', '--no-cache', '.'], cwd=ROOT,
                         capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stdout[-4000:] + out.stderr[-2000:]


def test_c901_ignores_name_exactly_the_files_still_over_the_limit() -> None:
    """The per-file C901 ignores of pyproject.toml list the files (of other streams) that still hold a
    function above complexity 10, and no file without one: a split function leaves the list."""
    import tomllib

    ignores = tomllib.loads((ROOT / 'pyproject.toml').read_text())['tool']['ruff']['lint']['per-file-ignores']
    listed = {f for f, codes in ignores.items() if 'C901' in codes}
    out = subprocess.run([sys.executable, '-m', 'ruff', 'check', '--no-cache', '--select', 'C901',
                          '--output-format', 'concise', '--config', 'lint.per-file-ignores = {}', '.'],
                         cwd=ROOT, capture_output=True, text=True, timeout=120)
    over = {ln.split(':')[0] for ln in out.stdout.splitlines() if ' C901 ' in ln}
    assert listed == over, f'remove {sorted(listed - over)}; over the limit: {sorted(over - listed)}'
    assert not [f for f in listed if f.startswith('ros2_ws/src/ehss_lab/') or f in (
        'benchmarks/soak.py',) or f.startswith('tools/ehss_cli/')]


def _pins(*files: str) -> dict[str, str]:
    from packaging.utils import canonicalize_name

    out = {}
    for f in files:
        for line in (ROOT / f).read_text().splitlines():
            line = line.split('#', 1)[0].strip()
            if '==' in line:
                name, version = line.split('==', 1)
                out[canonicalize_name(name)] = version.strip()
    return out


def _unmet(pins: dict[str, str], allowed: dict[str, str]) -> list[str]:
    """Requirements of the pinned distributions (as installed) that ``allowed`` does not satisfy."""
    import importlib.metadata as md

    from packaging.requirements import Requirement
    from packaging.utils import canonicalize_name

    bad = []
    for name in pins:
        for text in md.requires(name) or []:
            req = Requirement(text)
            if req.marker is not None and not req.marker.evaluate({'extra': ''}):
                continue
            dep = canonicalize_name(req.name)
            if dep not in allowed or not req.specifier.contains(allowed[dep], prereleases=True):
                bad.append(f'{name} needs {text}')
    return bad


def test_the_locks_are_installed_and_closed() -> None:
    """requirements.lock + requirements-dev.lock (what the set-up installs) are installed at their pins
    and hold every dependency of what they pin, so the runtime never needs the bench extras; the bench
    lock adds what its peers need (mealpy, installed with --no-deps, is the known exception)."""
    import importlib.metadata as md

    base = _pins('requirements.lock', 'requirements-dev.lock')
    assert {n: md.version(n) for n in base} == base
    venv = {n: md.version(n) for n in ('pip', 'setuptools')}  # what `python -m venv` puts in
    assert _unmet(base, {**venv, **base}) == []
    direct = _pins('requirements.txt', 'requirements-dev.txt')
    assert {n: base.get(n) for n in direct} == direct  # the direct pins are the locked versions
    bench = _pins('requirements-bench.lock')
    assert not set(bench) & set(base)
    if all(_installed(n, v) for n, v in bench.items()):  # installed on demand (tools/ehss bench abc)
        assert _unmet(bench, {**venv, **base, **bench}) == []


def _installed(name: str, version: str) -> bool:
    import importlib.metadata as md
    try:
        return md.version(name) == version
    except md.PackageNotFoundError:
        return False

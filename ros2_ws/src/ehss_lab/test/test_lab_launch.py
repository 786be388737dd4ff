"""launch/hil.launch.py, checked without ``launch`` (not on PyPI, so the file is never run here): it
parses, imports only what package.xml declares, is installed the ament way, every node names an
executable its package installs (``lib/<pkg>/<exe>``, a console script of its setup.py), every params
file it loads is installed, and every parameter it sets is one the node has."""

from __future__ import annotations

import ast
import re
from pathlib import Path

import yaml

from ehss_lab import runtime

ROOT = runtime.repo_root()
SRC = ROOT / 'ros2_ws' / 'src'
LAUNCH = SRC / 'ehss_lab' / 'launch' / 'hil.launch.py'
BUILTIN_PARAMS = {'use_sim_time'}


def _kw(call: ast.Call) -> dict[str, ast.AST]:
    return {k.arg: k.value for k in call.keywords}


def _calls(tree: ast.AST, name: str) -> list[ast.Call]:
    return [n for n in ast.walk(tree) if isinstance(n, ast.Call) and getattr(n.func, 'id', None) == name]


def _declared_params(pkg: str, node: str, params_file: Path | None) -> set[str]:
    """Parameters a node declares: the keys of its installed params file, or (when it ships none) the
    string literals of its package's sources, which hold its parameter table."""
    if params_file is not None:
        data = yaml.safe_load(params_file.read_text())
        (scope,) = data
        assert scope.split('/')[-1] in ('**', node), f'{params_file} is scoped to {scope}, not {node}'
        return set(data[scope]['ros__parameters'])
    text = '\n'.join(p.read_text() for p in (SRC / pkg / pkg).glob('*.py'))
    return set(re.findall(r"""['"]([a-z_0-9]+)['"]""", text))


def test_launch_file_matches_what_the_workspace_installs() -> None:
    tree = ast.parse(LAUNCH.read_text(), str(LAUNCH))
    assert any(isinstance(n, ast.FunctionDef) and n.name == 'generate_launch_description' for n in tree.body)
    # imports: the launch packages package.xml declares (rosdep installs them with a ROS distribution)
    mods = {(n.module or '').split('.')[0] for n in ast.walk(tree) if isinstance(n, ast.ImportFrom)}
    mods |= {a.name.split('.')[0] for n in ast.walk(tree) if isinstance(n, ast.Import) for a in n.names}
    xml = (SRC / 'ehss_lab' / 'package.xml').read_text()
    deps = set(re.findall(r'<exec_depend>([^<]+)</exec_depend>', xml))
    assert mods - {'os'} == {'launch', 'launch_ros', 'ament_index_python'} and mods - {'os'} <= deps
    assert (runtime.install_dir() / 'ehss_lab' / 'share' / 'ehss_lab' / 'launch' / LAUNCH.name).is_file()

    # params files: _config('pkg', 'file.yaml') -> install/pkg/share/pkg/config/file.yaml (and the profile)
    params_files = {}
    for c in _calls(tree, '_config'):
        pkg, name = (a.value for a in c.args)
        path = runtime.install_dir() / pkg / 'share' / pkg / 'config' / name
        assert path.is_file(), f'{LAUNCH.name} loads {path}, which is not installed'
        params_files[pkg] = path
    assert set(params_files) == {'ehss_plant', 'ehss_controller', 'ehss_lab'}   # ehss_lab: the DDS profile

    nodes = _calls(tree, 'Node')
    assert len(nodes) == 3
    for call in nodes:
        kw = _kw(call)
        pkg, exe, name = (kw[k].value for k in ('package', 'executable', 'name'))
        assert runtime.executable_path(pkg, exe).is_file(), f'{pkg} does not install lib/{pkg}/{exe}'
        assert re.search(rf"'{exe} = {pkg}\.", (SRC / pkg / 'setup.py').read_text()), (pkg, exe)
        assert name.startswith('ehss_')
        have = _declared_params(pkg, name, params_files.get(pkg)) | BUILTIN_PARAMS
        for d in (p for p in kw['parameters'].elts if isinstance(p, ast.Dict)):
            keys = {k.value for k in d.keys}
            assert keys <= have, f'{name}: {keys - have} are not parameters of the node'
    # every argument the nodes use is declared (a typo would be a launch-time error on the user's machine)
    declared = {c.args[0].value for c in _calls(tree, 'DeclareLaunchArgument')}
    used = {c.args[0].value for c in _calls(tree, 'LaunchConfiguration')}
    assert used == declared, (used ^ declared)

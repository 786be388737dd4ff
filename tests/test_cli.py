"""The command line itself: help text on every option, shell completion through the real tools/ehss,
pytest options passed through `tools/ehss test`, and the on-demand bench extras check."""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
from pathlib import Path

from rosutil import ROOT

sys.path.insert(0, str(ROOT / 'tools'))

from ehss_cli import scripts  # noqa: E402
from ehss_cli.main import SUBCOMMANDS, build_parser  # noqa: E402

EHSS = ROOT / 'tools' / 'ehss'


def _walk(parser: argparse.ArgumentParser, path: tuple[str, ...]):
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            for name, sub in action.choices.items():
                yield from _walk(sub, (*path, name))
        elif not isinstance(action, argparse._HelpAction):
            yield path, action


def test_every_option_of_every_subcommand_has_help() -> None:
    parser = build_parser()
    seen, missing = set(), []
    for path, action in _walk(parser, ('tools/ehss',)):
        seen.add(path[1] if len(path) > 1 else '')
        if not action.help or action.help == argparse.SUPPRESS or not action.help.strip():
            missing.append(f"{' '.join(path)} {'/'.join(action.option_strings) or action.dest}")
    assert not missing, 'options without help text: ' + ', '.join(missing)
    assert set(SUBCOMMANDS) <= seen  # every subcommand was walked (each has at least one option)


def _complete(line: str, tmp_path: Path) -> list[str]:
    """What the shell completion code gets from tools/ehss for ``line`` (cursor at its end)."""
    out = tmp_path / 'completions.txt'
    env = dict(os.environ, _ARGCOMPLETE='1', COMP_LINE=line, COMP_POINT=str(len(line)),
               _ARGCOMPLETE_STDOUT_FILENAME=str(out), _ARGCOMPLETE_IFS='\n')
    subprocess.run([str(EHSS)], env=env, cwd=ROOT, timeout=120, check=True, stdin=subprocess.DEVNULL,
                   capture_output=True)
    return [w.strip() for w in out.read_text().split('\n') if w.strip()]


def test_shell_completion_through_tools_ehss(tmp_path: Path) -> None:
    assert _complete('tools/ehss de', tmp_path) == ['demo']
    assert set(_complete('tools/ehss ', tmp_path)) >= set(SUBCOMMANDS)
    assert _complete('tools/ehss demo --lock', tmp_path) == ['--lockstep']
    assert set(_complete('tools/ehss demo --con', tmp_path)) == {'--controller', '--controller-param'}
    assert set(_complete('tools/ehss bench ', tmp_path)) >= set(scripts.available('bench'))
    assert _complete('tools/ehss completion z', tmp_path) == ['zsh']


def test_completion_code_registers_tools_ehss_in_bash() -> None:
    code = subprocess.run([str(EHSS), 'completion', 'bash'], cwd=ROOT, capture_output=True, text=True,
                          timeout=300, check=True).stdout
    out = subprocess.run(['bash', '-c', 'source /dev/stdin; complete -p tools/ehss ./tools/ehss'], input=code,
                         capture_output=True, text=True, timeout=60, check=True).stdout
    assert out.count('-F _python_argcomplete') == 2, out


def test_test_subcommand_passes_pytest_options_through() -> None:
    target = 'ros2_ws/src/ehss_lab/test/test_lab_bench.py'
    out = subprocess.run([sys.executable, str(ROOT / 'tools' / 'ehss_cli' / 'main.py'), 'test', '-q',
                          '--collect-only', '-k', 'median or table', target], cwd=ROOT, capture_output=True,
                         text=True, timeout=120)
    assert out.returncode == 0, out.stdout + out.stderr
    got = [ln for ln in out.stdout.splitlines() if '::' in ln]
    assert got == [f'{target}::test_median_ratio_and_targets',
                   f'{target}::test_figure_row_from_samples_and_the_table'], out.stdout


def test_the_whole_suite_runs_as_two_streams_and_a_package_failure_fails_it(tmp_path: Path) -> None:
    """With no selection, `tools/ehss test` runs tests/ and the package tests side by side (two real
    pytest processes, here over a small tree of one passing integration test and one failing package
    test); the package tests' failure is printed and fails the run; a selection runs one pytest."""
    from ehss_cli import test as cli_test

    assert cli_test.side_by_side([]) and cli_test.side_by_side(['-x', '--durations=20', '-q'])
    assert not cli_test.side_by_side(['-k', 'x']) and not cli_test.side_by_side(['tests/test_cli.py'])
    assert not cli_test.side_by_side(['--lf']) and not cli_test.side_by_side(['-m=ros'])
    assert cli_test.PACKAGES and all(p.startswith('ros2_ws/src/') for p in cli_test.PACKAGES)
    (tmp_path / 'tests').mkdir()
    (tmp_path / 'tests' / 'test_a.py').write_text('def test_ok():\n    assert 1 + 1 == 2\n')
    (tmp_path / 'pkg' / 'test').mkdir(parents=True)
    (tmp_path / 'pkg' / 'test' / 'test_b.py').write_text(
        'def test_fails():\n    assert [1, 2] == [1, 3], "the package test failed"\n')
    code = (f'import sys; sys.path.insert(0, {str(ROOT / "tools")!r}); from pathlib import Path\n'
            'from ehss_cli import test as t\n'
            f't.ROOT = Path({str(tmp_path)!r}); t.PACKAGES = ["pkg/test"]\n'
            f't.PACKAGE_LOG = t.ROOT / "log" / "package-tests.log"\n'
            'sys.exit(t.run(type("A", (), {"pytest_args": sys.argv[1:]})()))\n')
    out = subprocess.run([sys.executable, '-c', code, '-q', '-p', 'no:cacheprovider'], cwd=tmp_path,
                         capture_output=True, text=True, timeout=120)
    assert out.returncode == 1, out.stdout + out.stderr
    assert '1 passed' in out.stdout and 'the package test failed' in out.stdout, out.stdout
    assert 'package tests exit 1' in out.stderr, out.stderr
    assert (tmp_path / 'log' / 'package-tests.log').read_text().count('test_fails') >= 1
    # only the passing side: exit 0
    (tmp_path / 'pkg' / 'test' / 'test_b.py').write_text('def test_fine():\n    pass\n')
    out = subprocess.run([sys.executable, '-c', code, '-q', '-p', 'no:cacheprovider'], cwd=tmp_path,
                         capture_output=True, text=True, timeout=120)
    assert out.returncode == 0 and out.stdout.count('1 passed') == 2, out.stdout + out.stderr


def test_bench_extras_are_checked_against_their_pins(tmp_path: Path) -> None:
    import numpy

    (tmp_path / 'a.lock').write_text(f'# pins\nnumpy=={numpy.__version__}\nnumpy==0.0.1  # wrong\n')
    (tmp_path / 'b.txt').write_text('surely-not-installed-package==1.0\n\n')
    assert scripts.missing_pins(('a.lock', 'b.txt'), tmp_path) == ['numpy==0.0.1',
                                                                    'surely-not-installed-package==1.0']
    # the shipped extras files pin exactly the bench peers, and nothing the runtime needs
    lines = [ln for f in scripts.EXTRAS_FILES['bench'] for ln in (ROOT / f).read_text().splitlines()]
    pins = [ln.split('==')[0] for ln in lines if '==' in ln and not ln.startswith('#')]
    assert {'mealpy', 'niapy', 'beecolpy', 'pandas', 'opfunu'} <= set(pins)
    runtime_lock = (ROOT / 'requirements.lock').read_text().lower()
    assert not [p for p in pins if f'\n{p.lower()}==' in runtime_lock]
    assert scripts.ensure_extras('bench', 'plant') == 0  # a benchmark without extras needs nothing


def test_plot_writes_bag_paths_relative_to_its_folder_when_inside(tmp_path: Path) -> None:
    """fig_*.json of a results folder name their bags relative to it (the folder moves with its bags);
    a bag elsewhere keeps the path it was given."""
    from ehss_cli import plot

    (tmp_path / 'res' / 'bags' / 'a').mkdir(parents=True)
    assert plot._beside(tmp_path / 'res' / 'bags' / 'a', tmp_path / 'res') == 'bags/a'
    assert plot._beside(tmp_path / 'other', tmp_path / 'res') == str(tmp_path / 'other')

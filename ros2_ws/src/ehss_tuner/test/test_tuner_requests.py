"""Checks of RunEpisode / Tune requests (pure, no ROS): every field probed with several bad values.

Each bad value is refused with a reason naming the field (the node answers it as an error Result and
touches nothing); each good value passes.  The same checks run inside the tuner node
(tests/test_tuner_robustness.py sends a selection of them over ROS).
"""

from __future__ import annotations

import math
from pathlib import Path
from types import SimpleNamespace

import pytest

from ehss_tuner.requests import (
    MAX_COLONY,
    MAX_CYCLES,
    MAX_RIGS,
    BadValue,
    Limits,
    NotFound,
    Refused,
    Unsupported,
    episode_plan,
    parse_rigs,
    tune_plan,
)

LIMITS = Limits(max_episode_steps=600_000, dt=0.001)


def _req(**kw) -> SimpleNamespace:
    base = dict(controller='backstepping', gain_names=['lambda'], gain_values=[12.0], reference='',
                reference_args=[], duration=1.0, seed=0, evaluator='hil', record_path='')
    base.update(kw)
    return SimpleNamespace(**base)


def _goal(**kw) -> SimpleNamespace:
    base = dict(controller='backstepping', gain_names=['lambda'], lower=[9.0], upper=[16.0], log_scale=[],
                reference='', reference_args=[], duration=1.0, colony_size=10, max_cycles=3, limit=0,
                max_evaluations=0, variant='', phi_paper=False, seed=0, evaluator='', output_dir='', rigs=[])
    base.update(kw)
    return SimpleNamespace(**base)


def _tmp_file(tmp_path):
    f = tmp_path / 'a_file'
    f.write_text('x')
    return f


BAD_EPISODES = [
    # (field changes, exception class, text in the reason)
    (dict(evaluator='magic'), Unsupported, 'evaluator'),
    (dict(evaluator='HIL'), Unsupported, 'evaluator'),
    (dict(controller='lqr'), NotFound, 'unknown controller'),
    (dict(gain_names=['kp']), NotFound, 'unknown gain'),
    (dict(gain_names=['lambda', 'lambda'], gain_values=[1.0, 1.0]), NotFound, 'duplicate'),
    (dict(gain_values=[]), BadValue, '1 gain names but 0 values'),
    (dict(gain_values=[math.nan]), BadValue, 'lambda'),
    (dict(gain_values=[math.inf]), BadValue, 'lambda'),
    (dict(gain_values=[-1.0]), BadValue, 'lambda'),
    (dict(gain_values=[1e300]), BadValue, 'lambda'),
    (dict(duration=0.0), BadValue, 'duration'),
    (dict(duration=-1.0), BadValue, 'duration'),
    (dict(duration=math.nan), BadValue, 'duration'),
    (dict(duration=math.inf), BadValue, 'duration'),
    (dict(duration=1.0e6), BadValue, 'max_episode_steps'),
    (dict(duration=600.001), BadValue, 'max_episode_steps'),
    (dict(duration=1e300), BadValue, 'max_episode_steps'),
    (dict(seed=2 ** 62), BadValue, 'seed'),
    (dict(seed=2 ** 64 - 1), BadValue, 'seed'),
    (dict(reference='zigzag'), BadValue, 'bad reference'),
    (dict(reference='step', reference_args=[math.nan]), BadValue, 'reference'),
    (dict(reference='', reference_args=[1.0]), BadValue, 'reference_args given without'),
    (dict(reference='step:' + '1' * 5000), BadValue, 'characters'),
    (dict(reference='multisine', reference_args=[0.05] + [1.0] * 100), BadValue, 'reference_args'),
    (dict(reference='multisine:0.05,' + ';'.join(['1'] * 100)), BadValue, 'frequencies'),
    (dict(reference='csv:/nonexistent/r.csv'), BadValue, 'reference'),
    (dict(reference='smooth_step:0.2,-1'), BadValue, 'reference'),
]


@pytest.mark.parametrize('change,cls,text', BAD_EPISODES)
def test_bad_run_episode_fields_are_refused_with_a_reason(change, cls, text):
    with pytest.raises(cls) as info:
        episode_plan(_req(**change), LIMITS)
    assert text in str(info.value), str(info.value)


def test_bad_record_paths_are_refused_before_anything_runs(tmp_path):
    f = _tmp_file(tmp_path)
    (tmp_path / 'exists').mkdir()
    cases = [(str(f / 'bag'), 'is not a folder'),              # a path under a file (/etc/hostname/bag)
             (str(f / 'deeper' / 'bag'), 'is not a folder'),
             (str(tmp_path / 'exists'), 'exists'),
             (str(f), 'exists'),
             ('/etc/hostname/bag', 'is not a folder'),
             ('bag\x00name', 'not a usable path'),
             ('/' + 'x' * 5000, 'not a usable path')]
    for path, text in cases:
        with pytest.raises(BadValue) as info:
            episode_plan(_req(record_path=path), LIMITS)
        assert text in str(info.value), (path, str(info.value))
    ok = episode_plan(_req(record_path=str(tmp_path / 'new' / 'deeper' / 'bag')), LIMITS)
    assert ok.record_path.endswith('bag') and not (tmp_path / 'new').exists()  # checked, nothing created


def test_good_run_episode_requests_pass():
    p = episode_plan(_req(duration=600.0, seed=2 ** 62 - 1, reference='sine', reference_args=[0.05, 1.0]),
                     LIMITS)
    assert p.duration == 600.0 and p.seed == 2 ** 62 - 1 and p.reference.startswith('sine:')
    assert episode_plan(_req(evaluator='', controller=''), LIMITS).controller == ''  # hil: node's law
    assert episode_plan(_req(evaluator='model', controller=''), LIMITS).controller == 'backstepping'
    assert episode_plan(_req(gain_names=[], gain_values=[]), LIMITS).names == []
    # the limit follows the node parameter
    with pytest.raises(BadValue, match='max_episode_steps = 1000'):
        episode_plan(_req(duration=1.5), Limits(max_episode_steps=1000))


BAD_GOALS = [
    (dict(evaluator='gpu'), Unsupported, 'evaluator'),
    (dict(controller='lqr'), NotFound, 'unknown controller'),
    (dict(gain_names=[], lower=[], upper=[]), BadValue, 'no gains'),
    (dict(gain_names=['nope']), NotFound, 'unknown gain'),
    (dict(lower=[9.0, 1.0]), BadValue, '1 gains but 2 lower'),
    (dict(upper=[]), BadValue, '1 gains but 1 lower and 0 upper'),
    (dict(lower=[16.0], upper=[9.0]), BadValue, 'empty or inverted'),
    (dict(lower=[9.0], upper=[9.0]), BadValue, 'empty or inverted'),
    (dict(lower=[math.nan]), BadValue, 'finite'),
    (dict(upper=[math.inf]), BadValue, 'finite'),
    (dict(upper=[1e12]), BadValue, 'bounds of lambda'),
    (dict(lower=[-5.0]), BadValue, 'bounds of lambda'),
    (dict(log_scale=[True, False]), BadValue, 'log_scale'),
    (dict(gain_names=['gamma1'], lower=[0.0], upper=[1e-7], log_scale=[True]), BadValue, 'lower > 0'),
    (dict(colony_size=0), BadValue, 'colony_size'),
    (dict(colony_size=3), BadValue, 'colony_size'),
    (dict(colony_size=MAX_COLONY + 1), BadValue, 'colony_size'),
    (dict(colony_size=2 ** 32 - 1), BadValue, 'colony_size'),
    (dict(max_cycles=0), BadValue, 'max_cycles'),
    (dict(max_cycles=MAX_CYCLES + 1), BadValue, 'max_cycles'),
    (dict(max_cycles=2 ** 32 - 1), BadValue, 'max_cycles'),
    (dict(variant='pso'), BadValue, 'variant'),
    (dict(duration=0.0), BadValue, 'duration'),
    (dict(duration=1.0e6), BadValue, 'max_episode_steps'),
    (dict(seed=2 ** 63), BadValue, 'seed'),
    (dict(reference='zigzag'), BadValue, 'reference'),
    (dict(output_dir='out\x00dir'), BadValue, 'output_dir'),
    (dict(output_dir='   '), BadValue, 'output_dir'),
    (dict(rigs=['/rig1', 'rig1']), BadValue, 'twice'),
    (dict(rigs=['/1rig']), BadValue, 'namespace'),
    (dict(rigs=['/rig 2']), BadValue, 'namespace'),
    (dict(rigs=['/rig-2']), BadValue, 'namespace'),
    (dict(rigs=[f'/r{i}' for i in range(MAX_RIGS + 1)]), BadValue, 'rigs'),
]


@pytest.mark.parametrize('change,cls,text', BAD_GOALS)
def test_bad_tune_fields_are_refused_with_a_reason(change, cls, text):
    with pytest.raises(cls) as info:
        tune_plan(_goal(**change), LIMITS, 'tuner_runs')
    assert text in str(info.value), str(info.value)


def test_good_tune_goals_pass_and_build_the_optimiser():
    p = tune_plan(_goal(max_evaluations=2 ** 32 - 1, limit=2 ** 32 - 1, rigs=['rig1', '/a/b', '']), LIMITS,
                  'runs')
    assert p.rigs == ['/rig1', '/a/b', ''] and p.output_dir == 'runs' and p.evaluator == 'model'
    assert p.optimiser.max_cycles == 3 and p.optimiser.max_evaluations == 2 ** 32 - 1
    g = tune_plan(_goal(gain_names=['lambda', 'gamma1'], lower=[9.0, 1e-10], upper=[16.0, 1e-7],
                        log_scale=[False, True], colony_size=MAX_COLONY, max_cycles=MAX_CYCLES,
                        variant='gabc', evaluator='hil'), LIMITS, 'runs')
    assert g.optimiser.sn == MAX_COLONY // 2 and g.optimiser.variant == 'gabc'


def test_refusals_are_value_errors_with_classes_for_result_codes():
    assert issubclass(Refused, ValueError)
    assert parse_rigs([' /ehss/ ', 'x/y']) == ['/ehss', '/x/y']


# ------------------------------------------------------------------ the package: parameters, imports
PKG = Path(__file__).resolve().parents[1]
#: import name -> package.xml key (rosdep / Debian name); the standard library needs none
KEYS = {'numpy': 'python3-numpy', 'numba': 'python3-numba', 'distributed': 'python3-distributed'}


def test_shipped_params_file_is_the_table():
    import yaml

    from ehss_tuner.param_specs import TABLE
    data = yaml.safe_load((PKG / 'config' / 'tuner.yaml').read_text())
    assert list(data) == ['/**/ehss_tuner']
    assert data['/**/ehss_tuner']['ros__parameters'] == TABLE.defaults(), \
        'config/tuner.yaml is stale: regenerate it from ehss_tuner.param_specs.TABLE.yaml()'


def test_package_xml_lists_every_import():
    import ast
    import sys
    import xml.etree.ElementTree as ET
    deps = {e.text for e in ET.parse(PKG / 'package.xml').getroot() if e.tag.endswith('depend')}
    imported = set()
    for f in (PKG / 'ehss_tuner').glob('*.py'):
        for node in ast.walk(ast.parse(f.read_text())):
            if isinstance(node, ast.Import):
                imported |= {a.name.split('.')[0] for a in node.names}
            elif isinstance(node, ast.ImportFrom) and node.level == 0:
                imported.add(node.module.split('.')[0])
    third = {m for m in imported if m not in sys.stdlib_module_names} - {'ehss_tuner', '__future__'}
    missing = sorted(m for m in third if KEYS.get(m, m) not in deps)
    assert not missing, f'package.xml lacks {missing}'
    assert {'std_srvs', 'python3-numba', 'ehss_common'} <= deps


def test_docs_list_the_parameter_table():
    from ehss_tuner.param_specs import TABLE
    doc = (PKG.parents[2] / 'docs' / 'tuner.md').read_text()
    assert TABLE.markdown() in doc, 'docs/tuner.md: paste ehss_tuner.param_specs.TABLE.markdown() again'

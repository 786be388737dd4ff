"""The lab's plant as an FMU (``tools/ehss fmu export``): fmpy's validation passes, ``fmpy.simulate_fmu``
of it is the built-in kernel's trajectory bit for bit (with random disturbance and sensor noise too), the
plant node running it (``model:=fmu``) gives the built-in plant's lockstep episode and objective for the
default law, and the tuner's HIL evaluator on such a rig gives the model evaluator's objectives;
``tools/ehss fmu check`` runs or refuses an FMU as the node would."""
from __future__ import annotations

import subprocess
import sys

import fmpy
import numpy as np
import pytest
from fmpy.validation import validate_fmu
from rclpy.parameter import Parameter

from ehss_plant.fmu_export import OUTPUTS
from ehss_plant.model import PlantParams
from ehss_plant.session import PlantSession
from rosutil import ROOT, start_executable

DT = 1e-3
SCENARIO = dict(disturbance='random', dist_amplitude=0.01, dist_freq=100.0, noise_position=1e-4,
                noise_velocity=1e-3, noise_pressure=1e4, seed=7, spool_tau=0.002)


@pytest.fixture(scope='module')
def plant_fmu(tmp_path_factory):
    out = tmp_path_factory.mktemp('export') / 'ehss_plant.fmu'
    r = subprocess.run([str(ROOT / 'tools' / 'ehss'), 'fmu', 'export', '-o', str(out)], capture_output=True,
                       text=True, timeout=600)
    assert r.returncode == 0, r.stderr
    assert out.is_file() and 'wrote' in r.stdout
    return out


@pytest.fixture(scope='module')
def scenario_fmu(tmp_path_factory):
    from ehss_plant.fmu_export import export
    return export(tmp_path_factory.mktemp('export_sc') / 'scenario.fmu', PlantParams(**SCENARIO))


def test_fmpy_validation_and_dump_pass(plant_fmu, capsys):
    assert validate_fmu(str(plant_fmu)) == []
    md = fmpy.read_model_description(str(plant_fmu), validate=True)
    assert md.fmiVersion == '2.0' and md.coSimulation is not None and md.modelExchange is None
    names = {v.name: v for v in md.modelVariables}
    assert names['valve_current'].causality == 'input' and names['kl'].variability == 'tunable'
    assert names['kl'].unit == 'N/m' and float(names['kl'].start) == PlantParams().kl
    assert names['dt'].variability == 'fixed'
    fmpy.dump(str(plant_fmu))
    assert 'valve_current' in capsys.readouterr().out


def _session_trajectory(params: PlantParams, us: np.ndarray) -> np.ndarray:
    """The built-in plant's published fields (plant_state order after time) for commands ``us``."""
    s = PlantSession(params, mode='lockstep')
    rows = []
    for k in range(len(us) + 1):
        smp = s.sample()
        rows.append([smp[2], smp[3], smp[4], smp[5], smp[6], smp[8], smp[9], smp[10], smp[11], smp[12],
                     smp[13], smp[14]])
        if k < len(us):
            s.integrate(float(us[k]))
    return np.array(rows)


@pytest.mark.parametrize('which', ['default', 'scenario'])
def test_simulate_fmu_is_the_kernel_bit_for_bit(plant_fmu, scenario_fmu, which):
    path, params = ((plant_fmu, PlantParams()) if which == 'default' else
                    (scenario_fmu, PlantParams(**SCENARIO)))
    n = 1500
    us = np.where(np.arange(n + 1) % 400 < 200, 0.01, -0.008) * (1 + 0.1 * np.sin(np.arange(n + 1)))
    sig = np.array([(k * DT, us[k]) for k in range(n + 1)], dtype=[('time', np.float64),
                                                                   ('valve_current', np.float64)])
    r = fmpy.simulate_fmu(str(path), fmi_type='CoSimulation', output_interval=DT, stop_time=n * DT,
                          input=sig)
    names = [o[0] for o in OUTPUTS]
    got = np.column_stack([r[c] for c in names])
    want = _session_trajectory(params, us[:n])
    assert np.array_equal(got, want)
    assert np.max(np.abs(got[:, names.index('true_position')])) > 1e-3   # it moved


def _episode(context, n: int, fmu=None) -> dict:
    from ehss_controller.rig import ComposedRig
    over = [Parameter('mode', value='lockstep')]
    if fmu is not None:
        over += [Parameter('model', value='fmu'), Parameter('fmu_path', value=str(fmu))]
    rig = ComposedRig(context, namespace='/fmu_export_test', plant_overrides=over)
    try:
        first = rig.run_episode(n)
        again = rig.run_episode(n)      # reset -> the same episode
        for k in first:
            assert np.array_equal(first[k], again[k]), k
        return first
    finally:
        rig.destroy_node()


def test_plant_node_running_the_fmu_gives_the_built_in_objective(ros_context, plant_fmu):
    from ehss_controller.objective import objective
    context, _executor = ros_context
    n = 2000
    builtin = _episode(context, n)
    fmu = _episode(context, n, plant_fmu)
    for k in ('position', 'velocity', 'load_pressure', 'true_position', 'u', 'r'):
        assert np.array_equal(builtin[k], fmu[k]), k
    t = builtin['time']
    j_builtin = objective(t, builtin['position'] - builtin['r'], builtin['u'])
    j_fmu = objective(t, fmu['position'] - fmu['r'], fmu['u'])
    assert j_fmu == j_builtin and np.isfinite(j_builtin)
    assert abs(builtin['position'][-1] - builtin['r'][-1]) < 0.01   # the default law tracks


def test_export_takes_plant_parameters_as_start_values(tmp_path):
    out = tmp_path / 'stiff.fmu'
    r = subprocess.run([str(ROOT / 'tools' / 'ehss'), 'fmu', 'export', '-o', str(out), '--param',
                        'kl=20000', '--param', 'disturbance=sine', '--param', 'theta=1,2,3'],
                       capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stderr
    names = {v.name: v for v in fmpy.read_model_description(str(out)).modelVariables}
    assert float(names['kl'].start) == 20000.0 and names['disturbance'].start == 'sine'
    assert [float(names[f'theta{i}'].start) for i in (1, 2, 3)] == [1.0, 2.0, 3.0]


def test_export_refuses_bad_parameters(tmp_path):
    r = subprocess.run([sys.executable, str(ROOT / 'tools' / 'ehss_cli' / 'main.py'), 'fmu', 'export', '-o',
                        str(tmp_path / 'x.fmu'), '--param', 'nonsense=1'], capture_output=True, text=True,
                       timeout=120)
    assert r.returncode == 2 and "unknown plant parameter 'nonsense'" in r.stderr


def test_fmu_check_reports_what_the_node_would_run_or_refuse(plant_fmu, tmp_path):
    from ehss_plant import fmu_examples
    ehss = [str(ROOT / 'tools' / 'ehss'), 'fmu', 'check']
    r = subprocess.run([*ehss, str(plant_fmu)], capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr
    assert "FMI 2.0 co-simulation 'EhssPlant'" in r.stdout and 'first doStep of 0.001 s passed' in r.stdout
    assert 'true_position' in r.stdout and 'kl' in r.stdout
    stubborn = fmu_examples.build('Stubborn', tmp_path)
    r = subprocess.run([*ehss, str(stubborn), '--velocity', 'position', '--load-pressure', 'position'],
                       capture_output=True, text=True, timeout=300)
    assert r.returncode == 2 and 'refused:' in r.stderr and 'the first doStep of 0.001 s fails' in r.stderr
    r = subprocess.run([*ehss, str(plant_fmu), '--position', 'x3'], capture_output=True, text=True,
                       timeout=300)
    assert r.returncode == 2 and "fmu_position = 'x3': the FMU has no variable of that name" in r.stderr


def _wait_ready(context, executor, ns: str, procs) -> None:
    """Both nodes say ready (latched) before the evaluator looks for them: on a loaded machine the FMU
    plant's start (the FMU's kernels) and the controller's JIT cache take a while."""
    from diagnostic_msgs.msg import DiagnosticStatus
    from rclpy.node import Node

    from ehss_common.qos import LATCHED_READER_DEPTH, latched_qos
    from rosutil import spin_until
    watcher = Node('fmuhil_watch', namespace=ns, context=context)
    executor.add_node(watcher)
    ready: set[str] = set()
    watcher.create_subscription(DiagnosticStatus, 'ready', lambda st: ready.add(st.name),
                                latched_qos(LATCHED_READER_DEPTH))
    assert spin_until(executor, lambda: {f'{ns}/ehss_plant', f'{ns}/ehss_controller'} <= ready, 240), \
        '\n'.join(p.output()[-2000:] for p in procs)


def test_the_hil_evaluator_tunes_against_an_fmu_plant_unchanged(ros_context, tmp_path):
    """A rig whose plant node runs the exported plant (model:=fmu), driven by the tuner's HIL evaluator as
    any rig: its objectives equal the model evaluator's for the same candidates (lockstep, bit for bit)."""
    from ehss_controller.closed_loop import paper_step_plant
    from ehss_plant.fmu_export import export
    from ehss_tuner.episodes import EpisodeSpec
    from ehss_tuner.evaluators import ModelEvaluator
    from ehss_tuner.hil import HilEvaluator
    context, executor = ros_context
    fmu = export(tmp_path / 'paper_step.fmu', paper_step_plant())
    ns = '/fmuhil'
    plant = start_executable('ehss_plant', 'plant', [
        '--ros-args', '-r', f'__ns:={ns}', '-p', 'mode:=lockstep', '-p', 'paused:=true', '-p', 'model:=fmu',
        '-p', f'fmu_path:={fmu}'], lifetime=300)
    ctrl = start_executable('ehss_controller', 'controller', ['--ros-args', '-r', f'__ns:={ns}'],
                            lifetime=300)
    names, spec = ['lambda', 'gamma1'], EpisodeSpec(duration=0.3)
    x = np.array([[3.5, 3.0], [6.0, 1.0]])
    ev = None
    try:
        _wait_ready(context, executor, ns, (plant, ctrl))
        ev = HilEvaluator(names, spec, rigs=[ns], context=context, timeout=30.0)
        ev.open()
        hil = ev(x)
        errors = list(ev.errors)
    finally:
        if ev is not None:
            ev.close()
        plant.stop()
        ctrl.stop()
    model = ModelEvaluator(names, spec)(x)
    assert errors == [] and np.all(np.isfinite(hil))
    assert np.array_equal(hil, model), (hil, model)

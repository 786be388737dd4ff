"""The ros2_control example (launch/ros2_control.launch.py, config/ros2_control/), checked for consistency
without ros2_control (not on PyPI, so the example is never run here): the URDF's ``<ros2_control>`` block
names JointStateTopicSystem with the topics and joint the launch file gives the plant node, which are the
plant's own defaults; the joint commands effort only (the valve current, limited to the rated current)
and reads position, velocity and effort; the controller manager runs at the plant's 1 kHz; pid_controller
drives that joint's effort from its position and velocity with the lab's PID defaults; the launch file
imports only what package.xml declares, loads only installed files and sets only plant parameters."""

from __future__ import annotations

import ast
import re
import xml.etree.ElementTree as ET

import yaml

from ehss_controller.laws.common import GAIN_TABLE
from ehss_lab import runtime
from ehss_plant.model import PlantParams
from ehss_plant.param_specs import ALL_SPECS

SRC = runtime.repo_root() / 'ros2_ws' / 'src' / 'ehss_lab'
EXAMPLE = SRC / 'config' / 'ros2_control'
LAUNCH = SRC / 'launch' / 'ros2_control.launch.py'
PLUGIN = 'joint_state_topic_hardware_interface/JointStateTopicSystem'


def _urdf():
    root = ET.parse(EXAMPLE / 'ehss_piston.urdf').getroot()
    (block,) = root.findall('ros2_control')
    return root, block


def _launch_constants() -> dict[str, str]:
    tree = ast.parse(LAUNCH.read_text(), str(LAUNCH))
    return {t.id: n.value.value for n in tree.body if isinstance(n, ast.Assign) for t in n.targets
            if isinstance(t, ast.Name) and isinstance(n.value, ast.Constant)}


def test_urdf_block_speaks_the_plants_protocol() -> None:
    root, block = _urdf()
    hw = block.find('hardware')
    assert hw.findtext('plugin') == PLUGIN and block.get('type') == 'system'
    params = {p.get('name'): p.text for p in hw.findall('param')}
    c = _launch_constants()
    assert params['joint_states_topic'] == c['STATES_TOPIC'] == ALL_SPECS['joint_states_topic'].default
    assert params['joint_commands_topic'] == c['COMMANDS_TOPIC'] == ALL_SPECS['joint_commands_topic'].default
    # effort-only: the position command stays 0, so a threshold >= 0 would never send one at x = 0
    assert float(params['trigger_joint_command_threshold']) < 0
    (joint,) = block.findall('joint')
    assert joint.get('name') == c['JOINT'] == ALL_SPECS['joint_name'].default
    assert [ci.get('name') for ci in joint.findall('command_interface')] == ['effort']
    assert [si.get('name') for si in joint.findall('state_interface')] == ['position', 'velocity', 'effort']
    lim = {p.get('name'): float(p.text) for p in joint.find('command_interface').findall('param')}
    assert lim == {'min': -PlantParams().rated_current, 'max': PlantParams().rated_current}
    # the joint exists in the robot as a prismatic joint
    assert {j.get('name'): j.get('type') for j in root.findall('joint')}[c['JOINT']] == 'prismatic'


def test_controllers_yaml_runs_pid_controller_on_the_effort_at_1khz() -> None:
    cfg = yaml.safe_load((EXAMPLE / 'ehss_piston_controllers.yaml').read_text())
    assert cfg['controller_manager']['ros__parameters']['update_rate'] == round(1 / PlantParams().dt)
    assert cfg['joint_state_broadcaster']['ros__parameters']['type'] == \
        'joint_state_broadcaster/JointStateBroadcaster'
    pid = cfg['piston_pid']['ros__parameters']
    joint = _launch_constants()['JOINT']
    assert pid['type'] == 'pid_controller/PidController' and pid['dof_names'] == [joint]
    assert pid['command_interface'] == 'effort'
    assert pid['reference_and_state_interfaces'] == ['position', 'velocity']
    g = pid['gains'][joint]
    lab = {s.name: s.default for s in GAIN_TABLE['pid']}
    # pid_controller: u = p e + i int e + d de, e = r - x;
    # the lab's law: u = -(Kp e1 + Ki I + Kd e2), e1 = x - r: the same gains
    assert (g['p'], g['i'], g['d']) == (lab['Kp'], lab['Ki'], lab['Kd'])
    assert (g['u_clamp_min'], g['u_clamp_max']) == (-PlantParams().rated_current, PlantParams().rated_current)


def test_launch_file_loads_installed_files_and_sets_plant_parameters() -> None:
    tree = ast.parse(LAUNCH.read_text(), str(LAUNCH))
    mods = {(n.module or '').split('.')[0] for n in ast.walk(tree) if isinstance(n, ast.ImportFrom)}
    mods |= {a.name.split('.')[0] for n in ast.walk(tree) if isinstance(n, ast.Import) for a in n.names}
    deps = set(re.findall(r'<exec_depend>([^<]+)</exec_depend>', (SRC / 'package.xml').read_text()))
    assert mods - {'os'} <= deps
    share = runtime.install_dir() / 'ehss_lab' / 'share' / 'ehss_lab'
    assert (share / 'launch' / LAUNCH.name).is_file()
    calls = [n for n in ast.walk(tree) if isinstance(n, ast.Call)]
    for call in (n for n in calls if getattr(n.func, 'id', '') == '_example'):
        (arg,) = call.args
        assert (share / 'config' / 'ros2_control' / arg.value).is_file(), arg.value
    # every Node(package=..., executable=...) of the plant sets only plant parameters
    nodes = [n for n in ast.walk(tree) if isinstance(n, ast.Call) and getattr(n.func, 'id', '') == 'Node']
    packages = {k.arg: k.value for n in nodes for k in n.keywords if k.arg == 'package'}
    assert packages
    plant_nodes = [n for n in nodes
                   if any(k.arg == 'package' and k.value.value == 'ehss_plant' for k in n.keywords)]
    assert len(plant_nodes) == 2
    for n in plant_nodes:
        (params,) = [k.value for k in n.keywords if k.arg == 'parameters']
        (d,) = params.elts
        keys = {k.value for k in d.keys}
        assert keys <= set(ALL_SPECS), keys - set(ALL_SPECS)
        assert {'joint_state_topic', 'joint_states_topic', 'joint_commands_topic', 'joint_name'} <= keys
    # the controllers the spawners start are the ones the YAML defines
    cfg = yaml.safe_load((EXAMPLE / 'ehss_piston_controllers.yaml').read_text())
    spawned = [k.value.elts[0].value for n in nodes for k in n.keywords if k.arg == 'arguments']
    assert set(spawned) == set(cfg) - {'controller_manager'}

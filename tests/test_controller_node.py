"""Controller node over real DDS: lockstep against an in-test plant loop that integrates ``plant_tick``.

The controller runs as its own process (installed ``lib/ehss_controller/controller``, as ``ros2 run``
starts it); this test plays the lockstep plant: publish PlantState k, wait for the ValveCommand that
answers k, integrate one tick with ``ehss_plant.model.plant_tick``.
"""
from __future__ import annotations

import numpy as np
import pytest

from rosutil import INSTALL, call_service, spin_until, start_executable, wait_for_match

pytestmark = pytest.mark.ros

N_BS = 1500      # steps under backstepping (1.5 s plant time)
N_SMC = 700      # steps under SMC after the swap


def _param_value(v):
    from rcl_interfaces.msg import ParameterType

    return {ParameterType.PARAMETER_DOUBLE: v.double_value, ParameterType.PARAMETER_INTEGER: v.integer_value,
            ParameterType.PARAMETER_STRING: v.string_value}.get(v.type)


def _set_params(executor, client, values: dict) -> list:
    """SetParameters with string / double values (``a__b`` names ``a.b``); returns the results."""
    from rcl_interfaces.msg import Parameter as ParamMsg
    from rcl_interfaces.msg import ParameterType, ParameterValue
    from rcl_interfaces.srv import SetParameters

    req = SetParameters.Request()
    for name, v in values.items():
        pv = ParameterValue()
        if isinstance(v, str):
            pv.type, pv.string_value = ParameterType.PARAMETER_STRING, v
        else:
            pv.type, pv.double_value = ParameterType.PARAMETER_DOUBLE, float(v)
        req.parameters.append(ParamMsg(name=name.replace('__', '.'), value=pv))
    return call_service(executor, client, req).results


def test_controller_node_lockstep_tracks_swaps_bumplessly_and_refuses_bad_gains(ros_context, tmp_path):
    import rclpy
    from rcl_interfaces.srv import GetParameters, SetParameters
    from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy
    from std_srvs.srv import Trigger

    from ehss_controller import laws
    from ehss_controller.closed_loop import paper_step_plant, simulate
    from ehss_msgs.msg import ControllerState, PlantState, ValveCommand
    from ehss_plant.model import measure, plant_tick_carry

    context, executor = ros_context

    # shipped params file + a user file on top (a gain set from YAML), sim time on (msg.time drives the law)
    user_yaml = tmp_path / 'gains.yaml'
    user_yaml.write_text('/**:\n  ros__parameters:\n    pid:\n      Kp: 0.031\n')
    shipped = INSTALL / 'ehss_controller' / 'share' / 'ehss_controller' / 'config' / 'controller.yaml'
    proc = start_executable('ehss_controller', 'controller',
                            ['--ros-args', '--params-file', str(shipped), '--params-file', str(user_yaml),
                             '-p', 'use_sim_time:=true', '-p', 'publish_divider:=1'],   # every step's state
                            lifetime=150.0)
    try:
        node = rclpy.create_node('test_lockstep_plant', namespace='/ehss', context=context)
        executor.add_node(node)
        qos = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=10, reliability=ReliabilityPolicy.RELIABLE)
        pub = node.create_publisher(PlantState, 'plant_state', qos)
        cmds: dict[int, float] = {}
        cstates: dict[int, ControllerState] = {}
        sub = node.create_subscription(ValveCommand, 'valve_command',
                                       lambda m: cmds.__setitem__(int(m.step), float(m.current)), qos)
        csub = node.create_subscription(ControllerState, 'controller_state',
                                        lambda m: cstates.__setitem__(int(m.step), m), 100)
        set_cli = node.create_client(SetParameters, 'ehss_controller/set_parameters')
        get_cli = node.create_client(GetParameters, 'ehss_controller/get_parameters')
        reset_cli = node.create_client(Trigger, 'ehss_controller/reset')
        assert wait_for_match(executor, pub, 30.0), proc.output()
        assert wait_for_match(executor, sub, 30.0), proc.output()
        assert wait_for_match(executor, csub, 30.0), proc.output()

        plant = paper_step_plant()
        p = plant.pack()
        dt = plant.dt
        x = plant.initial_state()
        h = 0.0   # the integrator step carried from tick to tick (as in the plant node)
        xs, us = [], []
        noise = np.zeros(3)

        def lockstep(k: int) -> float:
            nonlocal x, h
            pos, vel, prs = measure(x, noise, p)
            msg = PlantState()
            msg.step = k
            msg.time = k * dt
            msg.header.stamp.sec, msg.header.stamp.nanosec = divmod(k * 1_000_000, 1_000_000_000)
            msg.position, msg.velocity, msg.load_pressure = pos, vel, prs
            msg.true_position, msg.true_velocity, msg.true_load_pressure = x[2], x[1], x[0]
            # republish on a timeout like the plant's lockstep mode (the first exchange may wait for the
            # controller's JIT cache load); the node answers a repeated step without advancing its law
            if k == 100:
                pub.publish(msg)   # a deliberate duplicate: must not advance the law (checked below)
            for _ in range(30):
                pub.publish(msg)
                if spin_until(executor, lambda: k in cmds, 2.0):
                    break
            assert k in cmds, f'no command for step {k}\n{proc.output()}'
            u = cmds[k]
            xs.append(x.copy())
            us.append(u)
            x, h = plant_tick_carry(x, u, k * dt, p, 0.0, h)
            return u

        def set_params(**values) -> list:
            return _set_params(executor, set_cli, values)

        # 1) default controller (backstepping, paper step 0.2 m, d = 0.1 m/s in this plant)
        for k in range(N_BS):
            lockstep(k)
        # the node runs the same kernel as the batch simulator: same trajectory (also proves that the
        # duplicated state 100 was answered without advancing the law twice)
        ref_run = simulate('backstepping', None, plant=plant, duration=(N_BS - 1) * dt)
        pos = np.array([s[2] for s in xs])
        assert np.max(np.abs(pos - ref_run.position[0])) < 1e-6
        e1_end = pos[-1] - 0.2
        assert abs(e1_end) < 0.03, e1_end          # docs/controllers.md: |e1| < 2 cm after 1.5 s
        assert cstates, 'no controller_state received'
        assert spin_until(executor, lambda: N_BS - 1 in cstates, 5.0)
        assert cstates[N_BS - 1].controller == 'backstepping'

        # 2) invalid values are refused with a reason, the old value kept
        res = set_params(backstepping__lambda=-1.0)
        assert not res[0].successful and 'lambda' in res[0].reason
        res = set_params(controller='fuzzy')
        assert not res[0].successful and 'fuzzy' in res[0].reason
        res = set_params(smc__phi=float('nan'))
        assert not res[0].successful and res[0].reason
        res = set_params(reference='csv:/nonexistent/ref.csv')
        assert not res[0].successful and 'ref.csv' in res[0].reason
        got = call_service(executor, get_cli,
                           GetParameters.Request(names=['backstepping.lambda', 'controller', 'pid.Kp']))
        assert _param_value(got.values[0]) == pytest.approx(laws.gain_vector('backstepping')[0])  # lambda
        assert _param_value(got.values[1]) == 'backstepping'
        assert _param_value(got.values[2]) == pytest.approx(0.031)   # from the user YAML
        # a valid change is accepted (and set back)
        assert set_params(smc__K=25.0)[0].successful
        assert set_params(smc__K=20.0)[0].successful

        # 3) bumpless swap to SMC mid-run
        assert set_params(controller='smc')[0].successful
        k_sw = N_BS
        u_before = us[-1]
        meas = np.array(measure(x, noise, p))
        ref = np.array([0.2, 0.0, 0.0, 0.0])
        cs = laws.init_cstate()
        cs[0] = u_before
        u_naive, _ = laws.control_step(laws.SMC, meas, ref, laws.gain_vector('smc'), cs,
                                       laws.nominal_vector(), dt)
        k_gain = k_sw + N_SMC // 2
        for k in range(k_sw, k_sw + N_SMC):
            if k == k_gain:   # a gain change of the active law is bumpless too
                assert set_params(smc__lambda=40.0)[0].successful
            lockstep(k)
        assert spin_until(executor, lambda: k_sw in cstates, 5.0)
        assert cstates[k_sw].controller == 'smc' and cstates[k_sw - 1].controller == 'backstepping'
        jump = abs(us[k_sw] - u_before)
        naive_jump = abs(u_naive - u_before)
        typical = np.median(np.abs(np.diff(us[k_sw - 200:k_sw]))) + 1e-9
        assert naive_jump > 2e-5, naive_jump          # a cold switch would jump (> 4 % of u here)
        assert jump < 1e-3 * naive_jump + typical, (jump, naive_jump, typical)
        assert abs(us[k_gain] - us[k_gain - 1]) < 1e-3 * naive_jump + typical
        # after the swap the loop stays bounded and near the reference
        pos = np.array([s[2] for s in xs])
        assert np.all(np.abs(pos[k_sw:] - 0.2) < 0.05)
        assert max(abs(u) for u in us) <= laws.DEFAULT_CURRENT_LIMIT + 1e-15

        # 4) reset service
        resp = call_service(executor, reset_cli, Trigger.Request())
        assert resp.success
        lockstep(k_sw + N_SMC)
        assert proc.poll() is None, proc.output()
    finally:
        rc = proc.stop()
    assert rc in (0, -2, 130), proc.output()


def test_real_plant_and_controller_nodes_in_lockstep(ros_context):
    """Both installed executables over DDS: the paper's step experiment reproduces the batch simulator,
    and a run-time swap to PID is bumpless."""
    import rclpy
    from rcl_interfaces.msg import Parameter as ParamMsg
    from rcl_interfaces.msg import ParameterType, ParameterValue
    from rcl_interfaces.srv import SetParameters
    from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy

    from ehss_controller.closed_loop import paper_step_plant, simulate
    from ehss_msgs.msg import ControllerState, PlantState

    context, executor = ros_context
    n1, n2 = 1000, 2000
    plant_proc = start_executable('ehss_plant', 'plant', [
        '--ros-args', '-p', 'mode:=lockstep', '-p', 'disturbance:=constant', '-p', 'dist_amplitude:=0.1',
        '-p', f'max_steps:={n1}', '-p', 'publish_joint_states:=false', '-p', 'paused:=true',
        '-p', 'qos_depth:=5000'], lifetime=150.0)
    # deep writer queues: the observer (an executor in this test process) is slower than the exchange
    ctrl_proc = start_executable('ehss_controller', 'controller', [
        '--ros-args', '-p', 'use_sim_time:=true', '-p', 'qos_depth:=5000', '-p', 'publish_divider:=1'],
        lifetime=150.0)
    try:
        node = rclpy.create_node('test_observer', namespace='/ehss', context=context)
        executor.add_node(node)
        states: dict[int, PlantState] = {}
        cstates: list[ControllerState] = []
        deep = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=5000,
                          reliability=ReliabilityPolicy.RELIABLE)
        sub_p = node.create_subscription(PlantState, 'plant_state',
                                         lambda m: states.__setitem__(int(m.step), m), deep)
        sub_c = node.create_subscription(ControllerState, 'controller_state', cstates.append, deep)
        ctrl_set = node.create_client(SetParameters, 'ehss_controller/set_parameters')
        plant_set = node.create_client(SetParameters, 'ehss_plant/set_parameters')

        def setp(client, name, value):
            pv = ParameterValue()
            if isinstance(value, str):
                pv.type, pv.string_value = ParameterType.PARAMETER_STRING, value
            elif isinstance(value, bool):
                pv.type, pv.bool_value = ParameterType.PARAMETER_BOOL, value
            else:
                pv.type, pv.integer_value = ParameterType.PARAMETER_INTEGER, int(value)
            req = SetParameters.Request(parameters=[ParamMsg(name=name, value=pv)])
            res = call_service(executor, client, req)
            assert res.results[0].successful, res.results[0].reason

        assert wait_for_match(executor, sub_p, 30.0) and wait_for_match(executor, sub_c, 30.0)
        setp(plant_set, 'paused', False)   # start the exchange only once this observer is matched
        ok = spin_until(executor, lambda: n1 in states, 60.0)
        assert ok, f'plant reached {max(states, default=None)}\n{plant_proc.output()}\n{ctrl_proc.output()}'
        ref = simulate('backstepping', None, plant=paper_step_plant(), duration=n1 * 1e-3)
        steps = sorted(k for k in states if k <= n1)
        assert steps[0] == 0 and len(steps) > 0.9 * n1
        pos = np.array([states[k].position for k in steps])
        assert np.max(np.abs(pos - ref.position[0, steps])) < 1e-6
        assert abs(states[n1].position - 0.2) < 0.03

        setp(ctrl_set, 'controller', 'pid')
        setp(plant_set, 'max_steps', n2)
        setp(plant_set, 'paused', False)
        ok = spin_until(executor, lambda: n2 in states, 60.0)
        assert ok, f'plant reached {max(states)}\n{plant_proc.output()}'
        spin_until(executor, lambda: any(c.controller == 'pid' for c in cstates), 5.0)
        first = next(i for i, c in enumerate(cstates) if c.controller == 'pid')
        assert first > 0 and cstates[first - 1].controller == 'backstepping'
        assert abs(cstates[first].output - cstates[first - 1].output) < 1e-9
        # PID's integral action removes the disturbance's steady error
        assert abs(states[n2].position - 0.2) < abs(states[n1].position - 0.2)
        assert plant_proc.poll() is None and ctrl_proc.poll() is None
    finally:
        ctrl_proc.stop()
        plant_proc.stop()


def test_controller_node_with_realtime_plant(ros_context):
    """Realtime plant (1 kHz wall clock, latest command held) + controller node: the loop closes over DDS.

    PID is used because the paper's backstepping is not robust to the transport delay a realtime loop
    adds (docs/controllers.md, "Transport delay"). No timing assertions: only that it tracks."""
    import rclpy
    from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy

    from ehss_msgs.msg import ControllerState, PlantState

    context, executor = ros_context
    node = rclpy.create_node('test_rt_observer', namespace='/ehss', context=context)
    executor.add_node(node)
    last: dict[str, object] = {}
    applied: list[float] = []

    errors: list[float] = []

    def on_state(m: PlantState) -> None:
        last['p'] = m
        applied.append(abs(m.current))
        if 'c' in last:
            errors.append(abs(m.position - 0.2))

    qos = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=50, reliability=ReliabilityPolicy.RELIABLE)
    sub_p = node.create_subscription(PlantState, 'plant_state', on_state, qos)
    node.create_subscription(ControllerState, 'controller_state', lambda m: last.__setitem__('c', m), qos)
    ctrl = start_executable('ehss_controller', 'controller', ['--ros-args', '-p', 'controller:=pid'],
                            lifetime=150.0)
    plant = start_executable('ehss_plant', 'plant', [
        '--ros-args', '-p', 'mode:=realtime', '-p', 'disturbance:=constant', '-p', 'dist_amplitude:=0.1',
        '-p', 'publish_joint_states:=false', '-p', 'watchdog_timeout:=0.2'], lifetime=150.0)
    try:
        assert wait_for_match(executor, sub_p, 30.0), plant.output()
        # the realtime plant runs (valve closed by its watchdog) until the controller has started
        started = spin_until(executor, lambda: 'c' in last and 'p' in last, 90.0)
        assert started, f'{plant.output()}\n{ctrl.output()}'
        t_on = last['p'].time
        ok = spin_until(executor, lambda: last['p'].time >= t_on + 6.0, 60.0)
        assert ok, f'{plant.output()}\n{ctrl.output()}'
        assert last['c'].controller == 'pid'
        # tracking, robust to VM stalls (the watchdog closes the valve and d pushes the piston away
        # meanwhile): the loop pulls the piston to within 2 cm of r, and it stays bounded
        assert min(errors) < 0.02, (min(errors), last['p'].position)
        assert abs(last['p'].position - 0.2) < 0.5
        # the plant applied the controller's commands (its watchdog may close the valve during a VM stall)
        assert max(applied) > 0.0
    finally:
        plant.stop()
        ctrl.stop()

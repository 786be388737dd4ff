"""Declared parameters of the plant node: one ``Spec`` table (pure, no rclpy; ``ehss_common.params``).

``PLANT_SPECS`` map one-to-one onto ``model.PlantParams`` fields (``theta`` is a 3-element double array);
``NODE_SPECS`` configure the node itself. ``TABLE`` is the node's whole table (with the cross-field rules
of ``validate_plant``); ``params_from_values(values)`` builds a ``PlantParams``,
``values_from_params(plant)`` gives its values back.
"""
from __future__ import annotations

from ehss_common.params import ParamTable, Spec
from ehss_common.params import check_value as _check_value
from ehss_common.qos import QOS_SPECS

from .fmu_plant import DEFAULT_INPUT, DEFAULT_LOAD_PRESSURE, DEFAULT_POSITION, DEFAULT_VELOCITY
from .model import DISTURBANCE_KINDS, TEMPERATURE_KINDS, PlantParams
from .session import MAX_COMMAND_AGE

_D = PlantParams()

#: how a command is applied inside the tick it arrives in (realtime; see docs/plant.md)
COMMAND_TIMING = ('tick', 'arrival')

PLANT_SPECS: tuple[Spec, ...] = (
    Spec('B', _D.B, 'bulk modulus B (Table 1)', 'Pa', 1e6, 1e11),
    Spec('Vt', _D.Vt, 'total chamber volume Vt (Table 1)', 'm^3', 1e-6, 1.0),
    Spec('S', _D.S, 'piston area S (Table 1)', 'm^2', 1e-6, 1.0),
    Spec('mt', _D.mt, 'moving mass mt (Table 1)', 'kg', 1e-3, 1e5),
    Spec('k', _D.k, 'valve flow gain k (Table 1)', 'm^3 s^-1 A^-1 Pa^-1/2', 0.0, 1.0),
    Spec('alpha', _D.alpha, 'valve leakage alpha (Table 1)', 'm^3 s^-1 Pa^-1', 0.0, 1e-6),
    Spec('gamma', _D.gamma, 'leakage current factor gamma (Table 1)', '1/A', 0.0, 1e7),
    Spec('b0', _D.b0, 'nominal viscous damping b0 (Table 1)', 'N s/m', 0.0, 1e7),
    Spec('kl', _D.kl, 'load spring stiffness kl (Table 1)', 'N/m', 0.0, 1e9),
    Spec('dkl', _D.dkl, 'stiffness uncertainty dkl (Table 1)', 'N/m', -1e9, 1e9),
    Spec('Ps', _D.Ps, 'supply pressure Ps (Table 1); Pd = Ps - Pr', 'Pa', 1e5, 1e9),
    Spec('Pr', _D.Pr, 'return pressure Pr (Table 1)', 'Pa', 0.0, 1e8),
    Spec('contact', _D.contact, 'include the vibrator-ground term theta . phi(xi) in beta (eq. 3.1)'),
    Spec('theta', list(_D.theta),
         'theta of eq. (3.1) for (xi1^2, xi2^2, xi3^2): [N/m^3, N s^2/m^3, N/(m Pa^2)]', length=3),
    Spec('F_max', _D.F_max, 'bound of delta_f in b = b0 + delta_f (eq. 3.2)', 'N s/m', 0.0, 1e5),
    Spec('v_ref', _D.v_ref, 'velocity scale of delta_f = F_max tanh((xi2/v_ref)^2)', 'm/s', 1e-6, 100.0),
    Spec('contact_vsat', _D.contact_vsat, 'velocity scale vc of the contact velocity term theta2 vc^2 '
         'tanh(xi2^2/vc^2) (0 = theta2 xi2^2 unbounded)', 'm/s', 0.0, 100.0),
    Spec('rated_current', _D.rated_current, 'servo-valve rated current: the valve current saturates at '
         '+-rated_current (0 = no saturation)', 'A', 0.0, 100.0),
    Spec('relief_crack', _D.relief_crack, 'cross-port relief valves crack at this fraction of Pd', '',
         0.0, 0.99),
    Spec('relief_flow', _D.relief_flow, 'cross-port relief flow at |load pressure| = Pd '
         '(0 = no relief valves)', 'm^3/s', 0.0, 10.0),
    Spec('dt', _D.dt, 'control tick', 's', 1e-5, 0.1, read_only=True),
    Spec('tolerance', _D.tolerance, 'integrator local-error tolerance on the velocity per sub-step (pressure '
         'x 1e9 Pa s/m, position x 0.01 s)', 'm/s', 1e-14, 1.0),
    Spec('max_substeps', _D.max_substeps, 'integrator step attempts per control tick, at most', '', 1, 10000),
    Spec('disturbance', _D.disturbance, 'velocity-level disturbance d(t) profile',
         choices=tuple(DISTURBANCE_KINDS)),
    Spec('dist_amplitude', _D.dist_amplitude, 'disturbance amplitude (random: bound)', 'm/s', -10.0, 10.0),
    Spec('dist_t0', _D.dist_t0, 'disturbance onset (step time; sine/random start)', 's', 0.0, 1e6),
    Spec('dist_freq', _D.dist_freq, 'sine frequency; random: sample rate, 0 = every tick', 'Hz', 0.0, 1e4),
    Spec('dist_phase', _D.dist_phase, 'sine phase', 'rad', -10.0, 10.0),
    Spec('temperature', _D.temperature, 'temperature profile driving B and b0 drift',
         choices=tuple(TEMPERATURE_KINDS)),
    Spec('temp_delta', _D.temp_delta, 'temperature change amplitude', 'K', -200.0, 200.0),
    Spec('temp_t0', _D.temp_t0, 'temperature profile start', 's', 0.0, 1e6),
    Spec('temp_tau', _D.temp_tau, 'ramp duration / sine period of the temperature profile', 's', 0.0, 1e6),
    Spec('bulk_tempco', _D.bulk_tempco, 'relative bulk-modulus change per kelvin', '1/K', -1.0, 1.0),
    Spec('damping_tempco', _D.damping_tempco, 'relative damping (b0) change per kelvin', '1/K', -1.0, 1.0),
    Spec('dkl_step', _D.dkl_step, 'stiffness added at dkl_step_time (0 = off)', 'N/m', -1e9, 1e9),
    Spec('dkl_step_time', _D.dkl_step_time, 'time of the stiffness change', 's', 0.0, 1e6),
    Spec('spool_tau', _D.spool_tau, 'first-order spool/current time constant (0 = off)', 's', 0.0, 1.0),
    Spec('noise_position', _D.noise_position, 'position sensor noise std', 'm', 0.0, 1.0),
    Spec('noise_velocity', _D.noise_velocity, 'velocity sensor noise std', 'm/s', 0.0, 10.0),
    Spec('noise_pressure', _D.noise_pressure, 'pressure sensor noise std', 'Pa', 0.0, 1e8),
    Spec('init_position', _D.init_position, 'initial position x3 (reset)', 'm', -10.0, 10.0),
    Spec('init_velocity', _D.init_velocity, 'initial velocity x2 (reset)', 'm/s', -100.0, 100.0),
    Spec('init_pressure', _D.init_pressure, 'initial load pressure x1 (reset), |x1| < Pd', 'Pa', -1e9, 1e9),
    Spec('init_current', _D.init_current, 'initial valve current x4 (reset)', 'A', -100.0, 100.0),
    Spec('seed', _D.seed, 'seed of the random disturbance and sensor-noise streams', '', 0, 2**31 - 1),
)

NODE_SPECS: tuple[Spec, ...] = (
    Spec('mode', 'realtime', 'realtime (1/dt wall-clock loop) | lockstep (step k after command k)',
         choices=('realtime', 'lockstep'), read_only=True),
    Spec('command_limit', 1.0, 'commands with |u| above this are rejected (counted, not applied)', 'A',
         0.0, 1e3),
    Spec('command_delay_ticks', 0, 'lockstep: the command answering state k is applied over tick k + delay '
         '(ticks before the first answer hold 0 A); realtime: not used', '', 0, 1000),
    Spec('command_timing', 'tick', 'realtime: tick = an answer that arrives within the tick is applied over '
         'the whole tick (the sampled-data model); arrival = it is applied from its arrival instant on '
         '(the tick is integrated in two parts)', choices=COMMAND_TIMING),
    Spec('max_command_age', 1, 'realtime: apply an answer to an earlier state only if it is at most this '
         'many ticks late (k - step; 0 = on-time answers only); older and future steps are refused: counted '
         '(stale_commands, future_commands, refused_commands), not applied, no watchdog feed', 'ticks', 0,
         MAX_COMMAND_AGE),
    Spec('watchdog_timeout', 0.05, 'realtime: close the valve (u = 0) after this long without a good '
         'command (0 = off)', 's', 0.0, 60.0),
    Spec('lockstep_timeout', 1.0, 'lockstep: report a timeout after waiting this long for command k', 's',
         1e-3, 3600.0),
    Spec('lockstep_on_timeout', 'republish', 'lockstep timeout action: republish state k and keep '
         'waiting | hold (integrate step k with the held command)', choices=('republish', 'hold')),
    Spec('autostart', True, 'lockstep: start the exchange as soon as a controller is matched '
         '(false: only when paused is set false)'),
    Spec('paused', False, 'lockstep: stop publishing new steps (services still work)'),
    Spec('max_steps', 0, 'lockstep: pause after reaching this step (0 = never)', '', 0, 2**62),
    Spec('max_step_request', 600_000, 'largest steps of one ehss_plant/step call (600 s of plant time at '
         'dt = 1 ms); a larger request is refused with this limit in its reason (a call blocks the '
         "plant's services while it runs: ~50 us a step here, so up to ~30 s at the default)", 'steps', 1,
         10**8),
    Spec('publish_joint_states', True, 'also publish sensor_msgs/JointState (every joint_states_divider-th '
         'step)'),
    Spec('joint_states_divider', 10, 'publish joint_states for the steps k with k % joint_states_divider '
         '== 0 (1 = every step; 10 = 100 Hz at dt = 1 ms); plant_state goes out every step', '', 1, 100000),
    Spec('publish_clock', True, 'lockstep: publish /clock (rosgraph_msgs/Clock) every step'),
    Spec('diagnostics_period', 1.0, 'period of /diagnostics reports', 's', 0.05, 60.0),
    Spec('rt_sched_fifo', False, 'realtime: run the loop thread with SCHED_FIFO (needs privileges)',
         read_only=True),
    Spec('rt_priority', 50, 'SCHED_FIFO priority', '', 1, 99, read_only=True),
    Spec('rt_busy_wait_us', 0, 'realtime: busy-wait this long before each deadline', 'us', 0, 1000),
    Spec('rt_timer_slack_ns', 0, 'realtime: thread timer slack (0 = leave the default)', 'ns', 0, 10**7,
         read_only=True),
    Spec('rt_cpu', -1, 'pin the process to this CPU (-1 = no pinning)', '', -1, 1023, read_only=True),
    Spec('max_catch_up', 100, 'realtime: ticks run back-to-back after a stall before the grid is resynced',
         '', 0, 100000),
    *QOS_SPECS,
    Spec('stats_warmup', 0.0, 'realtime: leave the first seconds of the loop out of the period-error '
         'percentiles (overruns are still counted)', 's', 0.0, 3600.0),
    Spec('summary_path', '', 'write the shutdown summary as JSON to this file (empty = do not)'),
)

#: the plant model (docs/fmu.md): the built-in kernel or an FMU, and the FMU's mapping onto the plant
MODEL_SPECS: tuple[Spec, ...] = (
    Spec('model', 'ehss', 'plant model: ehss = the built-in kernel | fmu = the co-simulation FMU of fmu_path '
         '(one doStep a tick)', choices=('ehss', 'fmu'), read_only=True),
    Spec('fmu_path', '', 'model fmu: the FMI 2.0 / 3.0 co-simulation FMU file', read_only=True),
    Spec('fmu_input', DEFAULT_INPUT, 'model fmu: the real input the valve current [A] drives ("" = none)',
         read_only=True),
    Spec('fmu_position', DEFAULT_POSITION, 'model fmu: the output published as position [m] ("" = NaN)',
         read_only=True),
    Spec('fmu_velocity', DEFAULT_VELOCITY, 'model fmu: the output published as velocity [m/s] ("" = NaN)',
         read_only=True),
    Spec('fmu_load_pressure', DEFAULT_LOAD_PRESSURE, 'model fmu: the output published as load pressure [Pa] '
         '("" = NaN)', read_only=True),
    Spec('fmu_acceleration', '', 'model fmu: the output published as acceleration [m/s^2] ("" = NaN)',
         read_only=True),
    Spec('fmu_stop_time', 0.0, 'model fmu: stop time told to the FMU at initialisation (0 = none)', 's', 0.0,
         1e9, read_only=True),
    Spec('publish_fmu_outputs', True, 'model fmu: publish every FMU output each tick on fmu_outputs '
         '(ehss_msgs/FmuOutputs)'),
)

#: the ros2_control path: topic_based_ros2_control's JointStateTopicSystem protocol (docs/fmu.md)
JOINT_TOPIC_SPECS: tuple[Spec, ...] = (
    Spec('joint_state_topic', False, "also speak topic_based_ros2_control's protocol: joint states on "
         'joint_states_topic, the valve current from the effort of JointState commands on '
         'joint_commands_topic', read_only=True),
    Spec('joint_states_topic', '/robot_joint_states', 'joint_state_topic: states topic '
         '(sensor_msgs/JointState)', read_only=True),
    Spec('joint_commands_topic', '/robot_joint_commands', 'joint_state_topic: commands topic '
         '(sensor_msgs/JointState, effort = valve current [A]; QoS depth 1)', read_only=True),
    Spec('joint_name', 'piston', 'joint_state_topic: the joint name in states and commands', read_only=True),
)

ALL_SPECS: dict[str, Spec] = {s.name: s for s in PLANT_SPECS + NODE_SPECS + MODEL_SPECS + JOINT_TOPIC_SPECS}
PLANT_NAMES: tuple[str, ...] = tuple(s.name for s in PLANT_SPECS)


def check_value(spec: Spec, value: object) -> str:
    """Reason why ``value`` is not acceptable for ``spec`` ('' when it is)."""
    return _check_value(spec, value)


def params_from_values(values: dict) -> PlantParams:
    """``PlantParams`` from a name -> value mapping of the plant parameters."""
    kw = {}
    for name in PLANT_NAMES:
        v = values[name]
        if name == 'theta':
            v = tuple(float(a) for a in v)
        elif name in ('max_substeps', 'seed'):
            v = int(v)
        elif isinstance(ALL_SPECS[name].default, float):
            v = float(v)
        kw[name] = v
    return PlantParams(**kw)


def values_from_params(plant: PlantParams) -> dict:
    """The plant parameters' values of a ``PlantParams`` (the inverse of ``params_from_values``), typed as
    the node declares them (``theta`` a list of floats, integers for integer parameters)."""
    d = plant.to_dict()
    out = {}
    for name in PLANT_NAMES:
        v, default = d[name], ALL_SPECS[name].default
        if name == 'theta':
            v = [float(a) for a in v]
        elif isinstance(default, bool) or isinstance(default, str):
            v = type(default)(v)
        elif isinstance(default, int):
            v = int(v)
        elif isinstance(default, float):
            v = float(v)
        out[name] = v
    return out


def _cross(values) -> str:
    """Cross-field rules of the plant parameters."""
    if values['Ps'] <= values['Pr']:
        return f'Ps ({values["Ps"]}) must exceed Pr ({values["Pr"]}) so that Pd = Ps - Pr > 0'
    pd = values['Ps'] - values['Pr']
    if abs(values['init_pressure']) >= pd:
        return f'|init_pressure| must be below Pd = {pd} Pa'
    wd, age, dt = values.get('watchdog_timeout'), values.get('max_command_age'), values['dt']
    if wd is not None and age is not None and 0.0 < wd < (age + 1) * dt:
        return (f'watchdog_timeout {wd:g} s is shorter than (max_command_age + 1) ticks = {age + 1} x '
                f'{dt:g} s = {(age + 1) * dt:g} s: an answer the plant still applies could arrive after the '
                'valve closed, so the valve would close on every late tick (0 = off)')
    return ''


def validate_plant(values: dict) -> str:
    """Every check of the plant parameters (per value, then cross-field); a reason, '' when consistent."""
    for name in PLANT_NAMES:
        reason = check_value(ALL_SPECS[name], values[name])
        if reason:
            return reason
    return _cross(values)


TABLE = ParamTable(PLANT_SPECS + NODE_SPECS + MODEL_SPECS + JOINT_TOPIC_SPECS, cross=_cross)

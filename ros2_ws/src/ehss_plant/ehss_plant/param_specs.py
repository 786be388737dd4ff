"""Declared parameters of the plant node: name, default, range, description (pure, no rclpy).

``PLANT_SPECS`` map one-to-one onto ``model.PlantParams`` fields (``theta`` is a 3-element double array);
``NODE_SPECS`` configure the node itself. ``params_from_values(values)`` builds a ``PlantParams`` and
``validate_plant(values)`` returns a reason string for the first cross-field problem (or '').
"""
from __future__ import annotations

import math
from dataclasses import dataclass

from .model import DISTURBANCE_KINDS, TEMPERATURE_KINDS, PlantParams


@dataclass(frozen=True)
class Spec:
    """One declared parameter. ``lo``/``hi`` bound numbers; ``choices`` bound strings."""

    name: str
    default: object
    description: str
    lo: float | None = None
    hi: float | None = None
    choices: tuple[str, ...] = ()
    read_only: bool = False   # may only be set at start-up (parameter overrides / params file)


_D = PlantParams()

PLANT_SPECS: tuple[Spec, ...] = (
    Spec('B', _D.B, 'bulk modulus B [Pa] (Table 1)', 1e6, 1e11),
    Spec('Vt', _D.Vt, 'total chamber volume Vt [m^3] (Table 1)', 1e-6, 1.0),
    Spec('S', _D.S, 'piston area S [m^2] (Table 1)', 1e-6, 1.0),
    Spec('mt', _D.mt, 'moving mass mt [kg] (Table 1)', 1e-3, 1e5),
    Spec('k', _D.k, 'valve flow gain k [m^3 s^-1 A^-1 Pa^-1/2] (Table 1)', 0.0, 1.0),
    Spec('alpha', _D.alpha, 'valve leakage alpha [m^3 s^-1 Pa^-1] (Table 1)', 0.0, 1e-6),
    Spec('gamma', _D.gamma, 'leakage current factor gamma [1/A] (Table 1)', 0.0, 1e7),
    Spec('b0', _D.b0, 'nominal viscous damping b0 [N s/m] (Table 1)', 0.0, 1e7),
    Spec('kl', _D.kl, 'load spring stiffness kl [N/m] (Table 1)', 0.0, 1e9),
    Spec('dkl', _D.dkl, 'stiffness uncertainty dkl [N/m] (Table 1)', -1e9, 1e9),
    Spec('Ps', _D.Ps, 'supply pressure Ps [Pa] (Table 1); Pd = Ps - Pr', 1e5, 1e9),
    Spec('Pr', _D.Pr, 'return pressure Pr [Pa] (Table 1)', 0.0, 1e8),
    Spec('contact', _D.contact, 'include the vibrator-ground term theta . phi(xi) in beta (eq. 3.1)'),
    Spec('theta', list(_D.theta),
         'theta of eq. (3.1) for (xi1^2, xi2^2, xi3^2): [N/m^3, N s^2/m^3, N/(m Pa^2)]'),
    Spec('F_max', _D.F_max, 'bound of delta_f in b = b0 + delta_f [N s/m] (eq. 3.2)', 0.0, 1e5),
    Spec('v_ref', _D.v_ref, 'velocity scale of delta_f = F_max tanh((xi2/v_ref)^2) [m/s]', 1e-6, 100.0),
    Spec('dt', _D.dt, 'control tick [s] (start-up only)', 1e-5, 0.1, read_only=True),
    Spec('n_sub', _D.n_sub, 'RK4 sub-steps per control tick', 1, 1000),
    Spec('disturbance', _D.disturbance, 'velocity-level disturbance d(t) profile',
         choices=tuple(DISTURBANCE_KINDS)),
    Spec('dist_amplitude', _D.dist_amplitude, 'disturbance amplitude [m/s] (random: bound)', -10.0, 10.0),
    Spec('dist_t0', _D.dist_t0, 'disturbance onset [s] (step time; sine/random start)', 0.0, 1e6),
    Spec('dist_freq', _D.dist_freq, 'sine frequency [Hz]; random: sample rate [Hz], 0 = every tick',
         0.0, 1e4),
    Spec('dist_phase', _D.dist_phase, 'sine phase [rad]', -10.0, 10.0),
    Spec('temperature', _D.temperature, 'temperature profile driving B and b0 drift',
         choices=tuple(TEMPERATURE_KINDS)),
    Spec('temp_delta', _D.temp_delta, 'temperature change amplitude [K]', -200.0, 200.0),
    Spec('temp_t0', _D.temp_t0, 'temperature profile start [s]', 0.0, 1e6),
    Spec('temp_tau', _D.temp_tau, 'ramp duration / sine period of the temperature profile [s]', 0.0, 1e6),
    Spec('bulk_tempco', _D.bulk_tempco, 'relative bulk-modulus change per kelvin [1/K]', -1.0, 1.0),
    Spec('damping_tempco', _D.damping_tempco, 'relative damping (b0) change per kelvin [1/K]', -1.0, 1.0),
    Spec('dkl_step', _D.dkl_step, 'stiffness added at dkl_step_time [N/m] (0 = off)', -1e9, 1e9),
    Spec('dkl_step_time', _D.dkl_step_time, 'time of the stiffness change [s]', 0.0, 1e6),
    Spec('current_limit', _D.current_limit, 'valve current limit |u| [A] (0 = off)', 0.0, 100.0),
    Spec('spool_tau', _D.spool_tau, 'first-order spool/current time constant [s] (0 = off)', 0.0, 1.0),
    Spec('noise_position', _D.noise_position, 'position sensor noise std [m]', 0.0, 1.0),
    Spec('noise_velocity', _D.noise_velocity, 'velocity sensor noise std [m/s]', 0.0, 10.0),
    Spec('noise_pressure', _D.noise_pressure, 'pressure sensor noise std [Pa]', 0.0, 1e8),
    Spec('init_position', _D.init_position, 'initial position x3 [m] (reset)', -10.0, 10.0),
    Spec('init_velocity', _D.init_velocity, 'initial velocity x2 [m/s] (reset)', -100.0, 100.0),
    Spec('init_pressure', _D.init_pressure, 'initial load pressure x1 [Pa] (reset), |x1| < Pd', -1e9, 1e9),
    Spec('init_current', _D.init_current, 'initial valve current x4 [A] (reset)', -100.0, 100.0),
    Spec('seed', _D.seed, 'seed of the random disturbance and sensor-noise streams', 0, 2**31 - 1),
)

NODE_SPECS: tuple[Spec, ...] = (
    Spec('mode', 'realtime', 'realtime (1/dt wall-clock loop) | lockstep (step k after command k)',
         choices=('realtime', 'lockstep'), read_only=True),
    Spec('command_limit', 1.0, 'commands with |u| above this [A] are rejected (counted, not applied)',
         0.0, 1e3),
    Spec('watchdog_timeout', 0.05, 'realtime: close the valve (u = 0) after this long without a good '
         'command [s] (0 = off)', 0.0, 60.0),
    Spec('lockstep_timeout', 1.0, 'lockstep: report a timeout after waiting this long for command k [s]',
         1e-3, 3600.0),
    Spec('lockstep_on_timeout', 'republish', 'lockstep timeout action: republish state k and keep '
         'waiting | hold (integrate step k with the held command)', choices=('republish', 'hold')),
    Spec('autostart', True, 'lockstep: start the exchange as soon as a controller is matched '
         '(false: only when paused is set false)'),
    Spec('paused', False, 'lockstep: stop publishing new steps (services still work)'),
    Spec('max_steps', 0, 'lockstep: pause after reaching this step (0 = never)', 0, 2**62),
    Spec('publish_joint_states', True, 'also publish sensor_msgs/JointState every tick'),
    Spec('publish_clock', True, 'lockstep: publish /clock (rosgraph_msgs/Clock) every step'),
    Spec('diagnostics_period', 1.0, 'period of /diagnostics reports [s]', 0.05, 60.0),
    Spec('rt_sched_fifo', False, 'realtime: run the loop thread with SCHED_FIFO (needs privileges)',
         read_only=True),
    Spec('rt_priority', 50, 'SCHED_FIFO priority', 1, 99, read_only=True),
    Spec('rt_busy_wait_us', 0, 'realtime: busy-wait this long before each deadline [us]', 0, 1000),
    Spec('rt_timer_slack_ns', 0, 'realtime: thread timer slack [ns] (0 = leave the default)', 0, 10**7,
         read_only=True),
    Spec('rt_cpu', -1, 'pin the process to this CPU (-1 = no pinning)', -1, 1023, read_only=True),
    Spec('max_catch_up', 100, 'realtime: ticks run back-to-back after a stall before the grid is resynced',
         0, 100000),
    Spec('qos_reliability', 'reliable', 'QoS of plant_state/valve_command/joint_states',
         choices=('reliable', 'best_effort'), read_only=True),
    Spec('qos_depth', 1000, 'QoS history depth of the lab topics (1000 = 1 s at 1 kHz: a reliable writer '
         'keeps every sample a starved subscriber has not acknowledged yet)', 1, 10000, read_only=True),
    Spec('stats_warmup', 0.0, 'realtime: leave the first seconds of the loop out of the period-error '
         'percentiles (overruns are still counted)', 0.0, 3600.0),
    Spec('summary_path', '', 'write the shutdown summary as JSON to this file (empty = do not)'),
)

ALL_SPECS: dict[str, Spec] = {s.name: s for s in PLANT_SPECS + NODE_SPECS}
PLANT_NAMES: tuple[str, ...] = tuple(s.name for s in PLANT_SPECS)


def check_value(spec: Spec, value: object) -> str:
    """Reason why ``value`` is not acceptable for ``spec`` ('' when it is)."""
    if spec.choices:
        if value not in spec.choices:
            return f'{spec.name} must be one of {list(spec.choices)}, got {value!r}'
        return ''
    if spec.name == 'theta':
        vals = list(value) if value is not None else []
        if len(vals) != 3 or not all(isinstance(v, float | int) and math.isfinite(v) for v in vals):
            return f'theta must be 3 finite numbers, got {vals!r}'
        return ''
    if isinstance(spec.default, bool):
        return '' if isinstance(value, bool) else f'{spec.name} must be a bool'
    if isinstance(spec.default, int | float):
        if isinstance(value, bool) or not isinstance(value, int | float):
            return f'{spec.name} must be a number'
        if not math.isfinite(float(value)):
            return f'{spec.name} must be finite, got {value}'
        if spec.lo is not None and value < spec.lo:
            return f'{spec.name} = {value} is below {spec.lo}'
        if spec.hi is not None and value > spec.hi:
            return f'{spec.name} = {value} is above {spec.hi}'
    return ''


def params_from_values(values: dict) -> PlantParams:
    """``PlantParams`` from a name -> value mapping of the plant parameters."""
    kw = {}
    for name in PLANT_NAMES:
        v = values[name]
        if name == 'theta':
            v = tuple(float(a) for a in v)
        elif name in ('n_sub', 'seed'):
            v = int(v)
        elif isinstance(ALL_SPECS[name].default, float):
            v = float(v)
        kw[name] = v
    return PlantParams(**kw)


def validate_plant(values: dict) -> str:
    """Cross-field checks of the plant parameters; a reason string, '' when consistent."""
    for name in PLANT_NAMES:
        reason = check_value(ALL_SPECS[name], values[name])
        if reason:
            return reason
    if values['Ps'] <= values['Pr']:
        return f'Ps ({values["Ps"]}) must exceed Pr ({values["Pr"]}) so that Pd = Ps - Pr > 0'
    pd = values['Ps'] - values['Pr']
    if abs(values['init_pressure']) >= pd:
        return f'|init_pressure| must be below Pd = {pd} Pa'
    return ''

# ehss_plant parameters with their defaults (docs/plant.md). Use:
#   ros2 run ehss_plant plant --ros-args --params-file config/plant.yaml
# Names are relative to the node; the wildcard matches any namespace (/ehss, /rig2, ...).
/**/ehss_plant:
  ros__parameters:
    # --- plant model (Table 1, eq. 3.1) and scenario (all scenario options off)
    B: 2200000000.0  # bulk modulus B [Pa] (Table 1)
    Vt: 0.001  # total chamber volume Vt [m^3] (Table 1)
    S: 0.0015  # piston area S [m^2] (Table 1)
    mt: 70.0  # moving mass mt [kg] (Table 1)
    k: 5.12e-05  # valve flow gain k [m^3 s^-1 A^-1 Pa^-1/2] (Table 1)
    alpha: 4.1816e-12  # valve leakage alpha [m^3 s^-1 Pa^-1] (Table 1)
    gamma: 8571.0  # leakage current factor gamma [1/A] (Table 1)
    b0: 590.0  # nominal viscous damping b0 [N s/m] (Table 1)
    kl: 12500.0  # load spring stiffness kl [N/m] (Table 1)
    dkl: 2500.0  # stiffness uncertainty dkl [N/m] (Table 1)
    Ps: 30000000.0  # supply pressure Ps [Pa] (Table 1); Pd = Ps - Pr
    Pr: 100000.0  # return pressure Pr [Pa] (Table 1)
    contact: true  # include the vibrator-ground term theta . phi(xi) in beta (eq. 3.1)
    theta: [100000.0, 1000.0, 1.0e-11]  # theta of eq. (3.1) for (xi1^2, xi2^2, xi3^2): [N/m^3, N s^2/m^3, N/(m Pa^2)]
    F_max: 10.0  # bound of delta_f in b = b0 + delta_f [N s/m] (eq. 3.2)
    v_ref: 0.01  # velocity scale of delta_f = F_max tanh((xi2/v_ref)^2) [m/s]
    dt: 0.001  # control tick [s] (start-up only)
    n_sub: 3  # RK4 sub-steps per control tick
    disturbance: 'none'  # velocity-level disturbance d(t) profile
    dist_amplitude: 0.0  # disturbance amplitude [m/s] (random: bound)
    dist_t0: 0.0  # disturbance onset [s] (step time; sine/random start)
    dist_freq: 1.0  # sine frequency [Hz]; random: sample rate [Hz], 0 = every tick
    dist_phase: 0.0  # sine phase [rad]
    temperature: 'none'  # temperature profile driving B and b0 drift
    temp_delta: 0.0  # temperature change amplitude [K]
    temp_t0: 0.0  # temperature profile start [s]
    temp_tau: 10.0  # ramp duration / sine period of the temperature profile [s]
    bulk_tempco: -0.005  # relative bulk-modulus change per kelvin [1/K]
    damping_tempco: -0.01  # relative damping (b0) change per kelvin [1/K]
    dkl_step: 0.0  # stiffness added at dkl_step_time [N/m] (0 = off)
    dkl_step_time: 0.0  # time of the stiffness change [s]
    current_limit: 0.0  # valve current limit |u| [A] (0 = off)
    spool_tau: 0.0  # first-order spool/current time constant [s] (0 = off)
    noise_position: 0.0  # position sensor noise std [m]
    noise_velocity: 0.0  # velocity sensor noise std [m/s]
    noise_pressure: 0.0  # pressure sensor noise std [Pa]
    init_position: 0.0  # initial position x3 [m] (reset)
    init_velocity: 0.0  # initial velocity x2 [m/s] (reset)
    init_pressure: 0.0  # initial load pressure x1 [Pa] (reset), |x1| < Pd
    init_current: 0.0  # initial valve current x4 [A] (reset)
    seed: 0  # seed of the random disturbance and sensor-noise streams
    # --- node
    mode: 'realtime'  # realtime (1/dt wall-clock loop) | lockstep (step k after command k)
    command_limit: 1.0  # commands with |u| above this [A] are rejected (counted, not applied)
    watchdog_timeout: 0.05  # realtime: close the valve (u = 0) after this long without a good command [s] (0 = off)
    lockstep_timeout: 1.0  # lockstep: report a timeout after waiting this long for command k [s]
    lockstep_on_timeout: 'republish'  # lockstep timeout action: republish state k and keep waiting | hold (integrate step k with the held command)
    autostart: true  # lockstep: start the exchange as soon as a controller is matched
    paused: false  # lockstep: stop publishing new steps (services still work)
    max_steps: 0  # lockstep: pause after reaching this step (0 = never)
    publish_joint_states: true  # also publish sensor_msgs/JointState every tick
    publish_clock: true  # lockstep: publish /clock (rosgraph_msgs/Clock) every step
    diagnostics_period: 1.0  # period of /diagnostics reports [s]
    rt_sched_fifo: false  # realtime: run the loop thread with SCHED_FIFO (needs privileges)
    rt_priority: 50  # SCHED_FIFO priority
    rt_busy_wait_us: 0  # realtime: busy-wait this long before each deadline [us]
    rt_timer_slack_ns: 0  # realtime: thread timer slack [ns] (0 = leave the default)
    rt_cpu: -1  # pin the process to this CPU (-1 = no pinning)
    max_catch_up: 100  # realtime: ticks run back-to-back after a stall before the grid is resynced
    qos_reliability: 'reliable'  # QoS of plant_state/valve_command/joint_states
    qos_depth: 1000  # QoS history depth (1 s at 1 kHz)
    stats_warmup: 0.0  # realtime: leave the first seconds of the loop out of the period-error percentiles (overruns are still counted)
    summary_path: ''  # write the shutdown summary as JSON to this file (empty = do not)

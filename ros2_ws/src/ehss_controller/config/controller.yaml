# ehss_controller parameters with their defaults (generated from
# ehss_controller.param_specs.TABLE; gains from laws.GAIN_TABLE; docs/controllers.md). Use:
#   ros2 run ehss_controller controller --ros-args --params-file config/controller.yaml
# /**/ehss_controller matches the controller node in any namespace (/ehss, /rig2, ...).
/**/ehss_controller:
  ros__parameters:
    controller: 'backstepping'  # active control law (bumpless swap at run time) (one of: backstepping, smc, pid, backstepping_dt, backstepping_paper)
    reference: 'step:amplitude=0.2,t0=0'  # reference profile spec, e.g. step:0.2, step:0.3, sine:0.05,1, multisine:0.05, chirp:0.05,0.1,2,20, smooth_step:0.2,0.5, csv:/path.csv
    current_limit: 0.01  # controller current limit |u| <= current_limit (0 = off) [A] (in [0, 10])
    bumpless_tau: 0.05  # decay time constant of the bumpless-transfer offset after a law swap [s] (in [0, 100])
    dt: 0.001  # control period used when plant time does not advance between states [s] (in [1e-06, 1])
    publish_divider: 10  # publish reference and controller_state for the plant steps k with k % publish_divider == 0 (1 = every step; 10 = 100 Hz at dt = 1 ms); valve_command answers every step and carries the reference r and the saturated flag the score needs (in [1, 100000])
    rt_sched_fifo: false  # run the loop with SCHED_FIFO (needs privileges; refused -> warning) (start-up only (read-only while running))
    rt_priority: 50  # SCHED_FIFO priority (in [1, 99]; start-up only (read-only while running))
    rt_timer_slack_ns: 0  # thread timer slack (0 = leave the default) [ns] (in [0, 10000000]; start-up only (read-only while running))
    rt_cpu: -1  # pin the process to this CPU (-1 = no pinning) (in [-1, 1023]; start-up only (read-only while running))
    qos_reliability: 'reliable'  # QoS reliability of the per-tick lab topics (one of: reliable, best_effort; start-up only (read-only while running))
    qos_subscription_reliability: 'reliable'  # QoS reliability of this node's subscription to the per-tick lab topic it answers (reliable: a sample that does not arrive is sent again; best_effort spares the publisher per-sample acknowledgements and timer wake-ups, but lost 2-5x more answers in the realtime bench; a loss is counted: missing answers, lockstep republish) (one of: reliable, best_effort; start-up only (read-only while running))
    qos_depth: 256  # QoS history depth of the per-tick lab topics (256 = 0.26 s at 1 kHz: a reliable writer keeps that many samples a subscriber has not acknowledged; deeper costs the realtime loop time on every send) (in [1, 10000]; start-up only (read-only while running))
    backstepping:
      lambda: 3.5  # design parameter lambda of the paper's surface h = alpha4 e1 + alpha5 e2 + alpha6 e3, alpha4..6 = 3/2+lambda, 1+1/lambda^3+1/(2 lambda), 1/lambda^4 (eq. 3.6); the fast pole ~ -lambda^4 must stay well inside the control rate (lambda <= ~4.5 at 1 kHz with delay) (in [0.5, 200])
      gamma1: 3.0  # adaptation gain gamma1 (gamma6 = gamma7 of eq. 3.8): d_hat_dot = gamma1 Y_d, dkl_hat_dot = gamma1 gamma_k Y_k (B7); 0 = adaptation off [1/s^2] (in [0, 1e+06])
      gamma_k: 10000000.0  # ratio of the stiffness to the disturbance adaptation gain (B7) [kg^2/(m^2 s)] (in [0, 1e+12])
      k_sigma: 100.0  # linear damping gain k_sigma (k_o in eq. 3.10) on h [1/s] (in [0, 1e+06])
      omega_d: 20.0  # bandwidth of the prediction-error part of the d_hat law (B7: position-channel observer, l1 = 2 omega_d, l2 = omega_d^2); 0 = Lyapunov gradient alone [rad/s] (in [0, 1000])
      d_max: 0.5  # projection bound |d_hat| <= d_max (B7) [m/s] (in [0, 10])
      dkl_max: 50000.0  # projection bound |dkl_hat| <= dkl_max (B7) [N/m] (in [0, 1e+07])
    smc:
      lambda: 60.0  # sliding surface s = e3 + 2 lambda e2 + lambda^2 e1 (double pole at -lambda) [rad/s] (in [0.1, 1000])
      K: 20.0  # switching gain K of -K sw(s/phi) [m/s^3] (in [0, 1e+07])
      phi: 5.0  # boundary-layer width: sw = sat(s/phi); 0 = pure sign (classic, chatters) [m/s^2] (in [0, 1e+06])
      k_s: 300.0  # linear reaching gain k_s on s [1/s] (in [0, 1e+06])
    pid:
      Kp: 0.03  # proportional gain on the position error [A/m] (in [0, 100])
      Ki: 0.03  # integral gain [A/(m s)] (in [0, 1000])
      Kd: 0.0  # derivative gain on the velocity error [A s/m] (in [0, 10])
      Tt: 0.05  # anti-windup back-calculation time constant (0 = no anti-windup) [s] (in [0, 100])
    backstepping_dt:
      c1: 100.0  # position-error pole c1 (D3); keep c1 dt << 1 [1/s] (in [0.1, 2000])
      c2: 128.0  # velocity-error pole c2 (D5); keep c2 dt << 1 [1/s] (in [0.1, 2000])
      c3: 228.7  # acceleration-error pole c3 (D7); keep c3 dt <= 0.5 [1/s] (in [0.1, 2000])
      v_max: 0.0  # bound of the virtual velocity alpha1 (D3: v_max tanh(c1 z1/v_max)); 0 = linear -c1 z1 [m/s] (in [0, 10])
      omega_d: 20.0  # bandwidth of the disturbance observer for d (D4: l1 = 2 omega_d, l2 = omega_d^2) [rad/s] (in [0, 1000])
      gamma_theta: 214.6  # adaptation gain of theta_hat (normalised regressor and normalised gradient, D2/D8) [1/s^2] (in [0, 1e+06])
      sigma: 0.0  # sigma-modification leakage of theta_hat toward 0 (D8) [1/s] (in [0, 100])
      theta_max: 50.0  # projection bound |theta_hat_i| <= theta_max (D8) [m/s^2] (in [0, 10000])
      d_max: 0.5  # projection bound |d_hat| <= d_max (D8) [m/s] (in [0, 10])
      k_r: 96.16  # robust gain k_r of -k_r sat(z3/epsilon) (D7) [m/s^3] (in [0, 1e+06])
      epsilon: 10.0  # boundary layer of the robust term; its gain k_r/epsilon adds to c3 (keep (c3 + k_r/eps) dt <= 0.5) [m/s^2] (in [0, 1e+06])
      anti_windup: 1  # 1: freeze adaptation while the command is clipped by the current limit (in [0, 1])
    backstepping_paper:
      lambda: 5.0  # Young's-inequality design parameter lambda; alpha4..6 = 3/2+lambda, 1+1/lambda^3+1/(2 lambda), 1/lambda^4 (eq. 3.6). The paper ABC optimum 13.5585 (Table 2) needs >= 17 kHz control; the re-read options are smooth at 1 kHz for lambda <= 6.5 (in [0.5, 200])
      gamma1: 1.0e-10  # adaptation gain gamma1 used as gamma6 = gamma7 in eq. (3.8) (paper: 1e-10 <= gamma1 <= 1e-7, bound printed reversed) [SI] (in [0, 1e+12])
      k_sigma: 1000.0  # linear damping gain k_sigma (k_o in eq. 3.10) on h(e) [1/s] (in [0, 1e+06])
      d_max: 0.1  # bound d_max of the velocity-level disturbance |d(t)| [m/s] (in [0, 10])
      F_max: 10.0  # bound F_max of the damping uncertainty |delta_f| (eq. 3.2; paper: 10) [N s/m] (in [0, 1e+06])
      epsilon: 0.5  # boundary-layer width of the switching function of h (sign_mode 2/3); the paper asks for "epsilon sufficiently small" without a value [m] (in [0, 1e+06])
      sign_mode: 2  # switching factor of the robust term in v: 0 as printed (none: always pushes one way), 1 sign(h), 2 sat(h/epsilon), 3 tanh(h/epsilon) (in [0, 3])
      fmax_mode: 1  # bounds of Delta F1..3: 0 as printed in (3.5) (F_max, F_max^3, F_max), 1 derived from |delta_f| <= F_max (F/mt^2, (2 b0 F + F^2)/mt^2, S F/mt^2) (in [0, 1])
      adapt_mode: 1  # adaptation: 0 eq. (3.8) as printed (with its drift terms), 1 gradient terms only (theta_d frozen), 2 off (in [0, 2])
      phi_scale: 1  # regressor phi = (xi1^2, xi2^2, xi3^2): 0 SI units as in the paper (xi3^2 ~ 1e13 Pa^2), 1 normalised by (0.1 m, 0.1 m/s, Pd) (in [0, 1])
      bracket: 0  # robust bracket of v: 0 eq. (3.16) (F_max terms inside, dominated), 1 eq. (3.10) (F_max terms outside with + sign) (in [0, 1])

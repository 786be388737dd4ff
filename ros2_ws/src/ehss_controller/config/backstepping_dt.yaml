# backstepping_dt: sampled-data adaptive backstepping for the 1 kHz loop
# (docs/backstepping-1khz.md).
# Gains: robust ABC over command delays 0/2 ticks, current limits 10/50 mA, d = 0/0.1 m/s and the
# paper's four references (studies/study_delay.py --tune).
# Use: ros2 run ehss_controller controller --ros-args --params-file config/backstepping_dt.yaml
/**/ehss_controller:
  ros__parameters:
    controller: 'backstepping_dt'  # active control law (bumpless swap at run time) (one of: backstepping, smc, pid, backstepping_dt, backstepping_paper)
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

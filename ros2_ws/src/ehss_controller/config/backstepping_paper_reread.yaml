# backstepping_paper with the lab's re-read options (laws.PAPER_REREAD = the law's defaults):
# lambda = 5, sat(h/0.5), k_sigma = 1000, Delta F bounds derived from |delta_f| <= F_max, normalised
# gradient adaptation. Smooth at 1 kHz; objective (5.1) 0.8904 and a 17 mm steady error on the 0.2 m
# step with d = 0.1 m/s (docs/paper-notes.md). The law of the Table 2 reproduction
# (experiments.TABLE2).
# Use: ros2 run ehss_controller controller --ros-args --params-file config/backstepping_paper_reread.yaml
/**/ehss_controller:
  ros__parameters:
    controller: 'backstepping_paper'  # active control law (bumpless swap at run time) (one of: backstepping, smc, pid, backstepping_dt, backstepping_paper)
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

# backstepping: the paper's adaptive backstepping re-derived so that it adapts (the default law):
# d_hat and dkl_hat from their coefficients in V_dot, the known terms cancelled
# (docs/controllers.md, "Adaptive backstepping", B1-B9). Settles to < 1 mm on the 0.2 m step with
# d = 0.1 m/s and stays off the current limit with 0-2 ticks of command delay
# (studies/study_delay.py).
# Use: ros2 run ehss_controller controller --ros-args --params-file config/backstepping.yaml
/**/ehss_controller:
  ros__parameters:
    controller: 'backstepping'  # active control law (bumpless swap at run time) (one of: backstepping, smc, pid, backstepping_dt, backstepping_paper)
    backstepping:
      lambda: 3.5  # design parameter lambda of the paper's surface h = alpha4 e1 + alpha5 e2 + alpha6 e3, alpha4..6 = 3/2+lambda, 1+1/lambda^3+1/(2 lambda), 1/lambda^4 (eq. 3.6); the fast pole ~ -lambda^4 must stay well inside the control rate (lambda <= ~4.5 at 1 kHz with delay) (in [0.5, 200])
      gamma1: 3.0  # adaptation gain gamma1 (gamma6 = gamma7 of eq. 3.8): d_hat_dot = gamma1 Y_d, dkl_hat_dot = gamma1 gamma_k Y_k (B7); 0 = adaptation off [1/s^2] (in [0, 1e+06])
      gamma_k: 10000000.0  # ratio of the stiffness to the disturbance adaptation gain (B7) [kg^2/(m^2 s)] (in [0, 1e+12])
      k_sigma: 100.0  # linear damping gain k_sigma (k_o in eq. 3.10) on h [1/s] (in [0, 1e+06])
      omega_d: 20.0  # bandwidth of the prediction-error part of the d_hat law (B7: position-channel observer, l1 = 2 omega_d, l2 = omega_d^2); 0 = Lyapunov gradient alone [rad/s] (in [0, 1000])
      d_max: 0.5  # projection bound |d_hat| <= d_max (B7) [m/s] (in [0, 10])
      dkl_max: 50000.0  # projection bound |dkl_hat| <= dkl_max (B7) [N/m] (in [0, 1e+07])

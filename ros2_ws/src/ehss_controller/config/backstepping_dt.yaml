# backstepping_dt: adaptive backstepping for the 1 kHz ZOH loop (docs/backstepping-1khz.md).
# Tuned gains: joint ABC (colony 30, 30 cycles, seed 1) over the four paper references at 1 kHz, minimising max J/J_best(SMC, PID); tools/study_backstepping_dt.py
# Use: ros2 run ehss_controller controller --ros-args --params-file config/backstepping_dt.yaml
/**:
  ros__parameters:
    controller: backstepping_dt
    backstepping_dt:
      c1: 78.19  # [1/s] range [0.1, 2000]
      c2: 400.0  # [1/s] range [0.1, 2000]
      c3: 400.0  # [1/s] range [0.1, 2000]
      v_max: 1.8  # [m/s] range [0, 10]
      omega_d: 20.0  # [rad/s] range [0, 1000]
      gamma_theta: 15.43  # [1/s^2] range [0, 1e+06]
      sigma: 0.0  # [1/s] range [0, 100]
      theta_max: 50.0  # [m/s^2] range [0, 10000]
      d_max: 0.5  # [m/s] range [0, 10]
      k_r: 1000.0  # [m/s^3] range [0, 1e+06]
      epsilon: 10.0  # [m/s^2] range [0, 1e+06]
      anti_windup: 1  # [-] range [0, 1]

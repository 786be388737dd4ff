# ehss_controller parameters (all gains; defaults = laws.GAIN_TABLE). Use:
#   ros2 run ehss_controller controller --ros-args --params-file config/controller.yaml
/**:
  ros__parameters:
    controller: 'backstepping'  # active control law: backstepping | smc | pid | backstepping_dt (bumpless swap at run time)
    reference: 'step:amplitude=0.2,t0=0'  # reference profile spec, e.g. step:0.2, step:0.3, sine:0.05,1, multisine:0.05, chirp:0.05,0.1,2,20, smooth_
    current_limit: 0.01  # controller current limit |u| <= current_limit [A] (0 = off)
    bumpless_tau: 0.05  # decay time constant of the bumpless-transfer offset after a law swap [s]
    dt: 0.001  # control period used when plant time does not advance between states [s]
    backstepping:
      lambda: 5.0  # [1] range [0.5, 200]
      gamma1: 1.0e-10  # [SI] range [0, 1e+12]
      k_sigma: 1000.0  # [1/s] range [0, 1e+06]
      d_max: 0.1  # [m/s] range [0, 10]
      F_max: 10.0  # [N s/m] range [0, 1e+06]
      epsilon: 0.5  # [m] range [0, 1e+06]
      sign_mode: 2  # [-] range [0, 3]
      fmax_mode: 1  # [-] range [0, 1]
      adapt_mode: 1  # [-] range [0, 2]
      phi_scale: 1  # [-] range [0, 1]
      bracket: 0  # [-] range [0, 1]
    smc:
      lambda: 60.0  # [rad/s] range [0.1, 1000]
      K: 20.0  # [m/s^3] range [0, 1e+07]
      phi: 5.0  # [m/s^2] range [0, 1e+06]
      k_s: 300.0  # [1/s] range [0, 1e+06]
    pid:
      Kp: 0.03  # [A/m] range [0, 100]
      Ki: 0.03  # [A/(m s)] range [0, 1000]
      Kd: 0.0  # [A s/m] range [0, 10]
      Tt: 0.05  # [s] range [0, 100]

# Default parameters of the tuner node (ros2 run ehss_tuner tuner --ros-args --params-file this-file).
# Every parameter is described in docs/tuner.md and by `ros2 param describe /ehss/ehss_tuner NAME`.
/**/ehss_tuner:
  ros__parameters:
    gamma1: 1.0              # weight of e1^2 in eq. (5.1)
    gamma2: 1.0              # weight of u^2 in eq. (5.1)
    control_rate_hz: 1000.0  # model evaluator control rate [Hz]
    model_parallel: threads  # threads (numba prange over a phase) | processes
    model_workers: 0         # processes for model_parallel=processes (0: CPU count)
    dask_address: ""         # Dask scheduler, e.g. tcp://10.0.0.5:8786 (empty: in-process)
    model_plant: auto        # auto | paper | node: where the model evaluator's plant parameters come from
    confirm: true            # confirm the best candidate of a model run with a recorded HIL episode
    output_dir: tuner_runs   # results folder when a goal gives none
    plant_namespace: ""      # namespace of plant + controller (empty: the tuner's own)
    episode_timeout: 10.0    # HIL: service / start-up timeout per episode [s]
    step_timeout: 0.02       # HIL: extra time allowed per lockstep step [s]
    progress: true           # print one progress line per ABC cycle

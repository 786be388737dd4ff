# ehss_tuner parameters with their defaults (generated from ehss_tuner.param_specs.TABLE; docs/tuner.md).
# Use:  ros2 run ehss_tuner tuner --ros-args --params-file config/tuner.yaml
# Names are relative to the node; /**/ehss_tuner matches the node in any namespace.
/**/ehss_tuner:
  ros__parameters:
    gamma1: 1.0  # weight G1 of e1^2 in the objective (eq. 5.1) (in [0, 1e+12])
    gamma2: 1.0  # weight G2 of u^2 in the objective (eq. 5.1) (in [0, 1e+12])
    control_rate_hz: 1000.0  # model evaluator: control rate [Hz] (in [1, 1e+06])
    model_parallel: 'threads'  # model evaluator parallelism: threads (numba prange over a phase) or processes (a spawn process pool) (one of: threads, processes)
    model_workers: 0  # model evaluator processes for model_parallel = processes (0: CPU count) (in [0, 256])
    dask_address: ''  # Dask scheduler of the model evaluator, e.g. tcp://10.0.0.5:8786 (empty: in-process); the job goes to the workers once, chunks are recomputed when a worker is lost
    model_plant: 'auto'  # where the model evaluator's plant parameters come from: auto (the plant node's when it answers, else the paper's), paper (Table 1, d = 0.1 m/s), node (the plant node's, required) (one of: auto, paper, node)
    confirm: true  # confirm the best candidate of a model run with a recorded HIL episode
    output_dir: 'tuner_runs'  # results folder when a goal gives none
    plant_namespace: ''  # namespace of the plant and controller nodes (empty: the tuner's own)
    rigs: ''  # HIL rigs, namespaces separated by commas or spaces, e.g. /rig1,/rig2 (empty: one rig in plant_namespace); a Tune goal may list its own
    hil_rig: 'dds'  # HIL rigs: dds (clients of running rigs, plant and controller nodes over DDS; see rigs) or in_process (a plant and a controller node composed inside the tuner's process on the model plant of model_plant, no DDS in the loop: the same episode, several times faster) (one of: dds, in_process)
    episode_timeout: 10.0  # HIL: service and start-up timeout per episode, and the longest wait for the next lockstep step [s] (in [0.1, 3600])
    step_timeout: 0.02  # HIL: extra time allowed per lockstep step [s] (in [1e-05, 10])
    max_episode_steps: 600000  # longest episode a request may ask for, in plant ticks (600000 = 600 s at 1 kHz; work and memory grow with it) (in [1, 100000000])
    progress: true  # print one progress line per ABC cycle on the terminal

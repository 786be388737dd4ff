"""Versions of the control-law kernels and of the closed-loop simulator (zero-order hold, scoring).

Bump a law's entry of ``LAW_KERNEL_VERSIONS`` with every change that can move a bit of its output, and
``CLOSED_LOOP_KERNEL_VERSION`` with every change of ``closed_loop`` / ``ehss_tuner.evaluators`` that can
move a bit of an episode or its score.  The reproduction report records them in its fingerprint
(``ehss_lab.fingerprint``); a test fails when the committed report was made with other versions.
"""

#: law name -> kernel version (the names of ``laws.LAW_IDS``)
LAW_KERNEL_VERSIONS: dict[str, int] = {
    'backstepping': 1,
    'smc': 1,
    'pid': 1,
    'backstepping_dt': 1,
    'backstepping_paper': 1,
}

#: the closed-loop simulator and the model evaluator (tick loop, hold, objective and metrics); 2: the plant's
#: integrator step carried from tick to tick, the lane-parallel objective-only evaluator (same bits)
CLOSED_LOOP_KERNEL_VERSION: int = 2

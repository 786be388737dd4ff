"""Version of the plant kernel (``ehss_plant.model``: right-hand side, integrator, valve, scenario).

Bump ``PLANT_KERNEL_VERSION`` with every change that can move a bit of a trajectory (the model and the
plant node run this one kernel).  The reproduction report records it in its fingerprint
(``ehss_lab.fingerprint``); a test fails when the committed report was made with another version.  The
fingerprint's numeric probe catches a bit change even when nobody bumps the number, but the version says
*what* changed.

History: 1 = RK4 with 3 sub-steps (the reports of 2026-12-14); 2 = Dormand-Prince 5(4) under local
error control, the rated-current valve and the cross-port relief valves; 3 = the step-size carry-over
(a tick's first attempt uses the step the previous tick ended with), the call-free ``ktanh`` and the
hoisted reciprocals (1/mt, 1/vc^2, 1/(Pd - Pc)) of the right-hand side.
"""

PLANT_KERNEL_VERSION: int = 3

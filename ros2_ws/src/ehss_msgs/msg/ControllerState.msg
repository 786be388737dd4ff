# Internal state of the controller after answering plant step `step`.
std_msgs/Header header
uint64 step             # plant step answered
string controller       # active law: backstepping | smc | pid | ...
float64 e1              # position error xi1 - r [m]
float64 e2              # velocity error xi2 - r_dot [m/s]
float64 e3              # acceleration error f(xi) - r_ddot [m/s^2]
float64 output          # valve current sent, after the current limit [A]
float64 output_unlimited  # law output before the current limit [A]
bool saturated          # output was clipped by the current limit
string[] estimate_names # names of the adaptive estimates / internal states below
float64[] estimates     # adaptive estimates (theta_hat, theta_d_hat) or integrator states

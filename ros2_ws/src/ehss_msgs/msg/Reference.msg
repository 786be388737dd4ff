# Reference trajectory sample at plant step `step`.
std_msgs/Header header
uint64 step     # plant step this sample belongs to
float64 r       # reference position [m]
float64 r_dot   # first derivative [m/s]
float64 r_ddot  # second derivative [m/s^2]
float64 r_dddot # third derivative [m/s^3]
string profile  # reference profile name (step, sine, multisine, chirp, smooth_step, csv)

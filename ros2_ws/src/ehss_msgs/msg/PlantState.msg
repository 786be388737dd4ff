# Full state of the emulated EHSS at plant step `step` (paper eq. 2.1, x1..x3).
std_msgs/Header header  # stamp = plant time t = step * dt
uint64 step             # plant step counter k (0 after reset)
float64 time            # plant time t [s]
float64 position        # piston position x3 [m] (as measured: includes sensor noise if enabled)
float64 velocity        # piston velocity x2 [m/s] (as measured)
float64 load_pressure   # differential load pressure x1 [Pa] (as measured)
float64 acceleration    # piston acceleration dx2/dt [m/s^2] from the model at this state
float64 current         # valve current as applied over the previous tick [A] (after limit, spool lag, watchdog)
float64 current_commanded  # last accepted command [A]
float64 true_position   # noise-free x3 [m]
float64 true_velocity   # noise-free x2 [m/s]
float64 true_load_pressure  # noise-free x1 [Pa]
float64 disturbance     # true velocity-level disturbance d(t) [m/s]
float64 load_stiffness  # true beta = kl + dkl + theta^T phi(xi) [N/m] (eq. 3.1)
float64 damping         # true b = b0 + delta_f(xi) [N s/m] (eq. 3.1)
float64 bulk_modulus    # true B(t) [Pa] (parameter drift)
bool valve_closed_by_watchdog  # true while the command watchdog holds u = 0

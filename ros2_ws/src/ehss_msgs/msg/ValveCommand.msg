# Servo-valve current command, one per plant step (answers plant_state.step).
std_msgs/Header header
uint64 step      # plant step k this command answers
float64 current  # commanded valve current u [A]
float64 reference  # reference position r the command tracks at step k [m] (what the score needs at
                   # every step: reference and controller_state may be published at a decimated rate)
bool saturated   # u was clipped by the controller's current limit (controller_state.saturated)

# Servo-valve current command, one per plant step (answers plant_state.step).
std_msgs/Header header
uint64 step      # plant step k this command answers
float64 current  # commanded valve current u [A]

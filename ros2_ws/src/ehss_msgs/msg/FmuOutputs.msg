# Every output variable of an FMU plant at plant step `step` (ehss_plant, model:=fmu), one message a tick.
std_msgs/Header header  # stamp as plant_state's (lockstep: plant time; realtime: the deadline's ROS time)
uint64 step             # plant step counter k (0 after reset)
float64 time            # plant time t = k * dt [s] (the FMU's communication point)
string[] names          # the FMU's output variable names, in modelDescription order (same every tick)
float64[] values        # their values at t (integers and booleans as float64)
uint32 failed_steps     # doStep calls that failed or were discarded since the last reset

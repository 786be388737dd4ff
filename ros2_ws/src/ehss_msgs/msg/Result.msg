# Outcome of a plant/tuner service call, modelled on simulation_interfaces/msg/Result.
uint8 RESULT_FEATURE_UNSUPPORTED = 0  # the request asks for something this node does not do
uint8 RESULT_OK = 1                   # done
uint8 RESULT_NOT_FOUND = 2            # a named thing (controller, gain, file) does not exist
uint8 RESULT_INCORRECT_STATE = 3      # not possible in the node's present state (e.g. step while realtime)
uint8 RESULT_OPERATION_FAILED = 4     # tried and failed (timeout, bad value, I/O error)

uint8 result         # one of RESULT_*
string error_message # human-readable reason when result != RESULT_OK

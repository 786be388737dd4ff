"""Recording of ehss-hil runs to rosbag2/MCAP, timed replay and re-simulation of bags."""

# ros2_control controllers for the EHSS piston (ehss_piston.urdf; a full ROS 2 installation, NOT RUN in
# this repository: docs/fmu.md, "ros2_control on the loop").
# pid_controller (ros2_controllers) on the piston's effort command = the valve current [A]:
#   u = p e + i int(e) + d de/dt,  e = reference - position,  de/dt from the velocity state
#   (reference_and_state_interfaces: position, velocity), clamped to the valve's rated current.
# p, i, d are the lab's own PID defaults (ehss_controller GAIN_TABLE['pid']: Kp, Ki, Kd); the reference
# arrives on /piston_pid/reference (control_msgs/MultiDOFCommand; launch/ros2_control.launch.py sends 0.2 m).
# tests/test_ros2_control_protocol.py runs this PID (these gains, these topics) against the plant node
# at 1 kHz with a client that behaves as JointStateTopicSystem does.
controller_manager:
  ros__parameters:
    update_rate: 1000  # Hz: the plant's 1 kHz tick (dt = 0.001 s)

joint_state_broadcaster:
  ros__parameters:
    type: joint_state_broadcaster/JointStateBroadcaster

piston_pid:
  ros__parameters:
    type: pid_controller/PidController
    dof_names: [piston]
    command_interface: effort
    reference_and_state_interfaces: [position, velocity]
    gains:
      piston: {p: 0.03, i: 0.03, d: 0.0, u_clamp_max: 0.05, u_clamp_min: -0.05}

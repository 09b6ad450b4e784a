description: >
  Seed 2 on the Panda, variant ns_qp (nullspace: scbf). Events (a documented
  simplification of the seed's assembly): t = 0-4.5 s the tool holds pose A while
  the null space reconfigures and the operator's head is beside the elbow
  (config/heads/seed2_elbow.yaml, leaving at t = 3-4 s); t = 4.5-6 s the tool moves
  to B (0.1 m forward, 0.1 m down); t = 7-8.5 s back to A. The supervisor runs in
  every variant (it reports h_min); only in ns_qp are its gains applied.
  Control rate: 1000 Hz, the Panda at seed 2's 1 kHz (Franka's FCI; the scene's control_period).
mode: lockstep
nodes:
  sim_bridge: {scene: panda_seed2, duration: 9.0, publish_clock: true, clock_period: 0.005}
  head_pose_publisher: {source: trajectory, trajectory: seed2_elbow, rate: 200.0, t0: 0.0, use_sim_time: true}
  scbf_supervisor:
    robot: panda
    head_source: trajectory    # sampled at each state's stamp: no gaps under load (the publisher draws the sphere)
    head_trajectory: seed2_elbow
    gamma: 1.0    # this static-head case needs the earlier activation of γ = 1 (default 5: h_min -0.016; docs/SEED2.md)
    control_period: 0.001
    head_max_age: 0.2
    pose_waypoints: [0.0, 0.30704, -0.00012, 0.48687, 1.0, -0.000211, 0.000144, -0.000042, 4.5, 0.30704, -0.00012, 0.48687, 1.0, -0.000211, 0.000144, -0.000042, 6.0, 0.40704, -0.00012, 0.38687, 1.0, -0.000211, 0.000144, -0.000042, 7.0, 0.40704, -0.00012, 0.38687, 1.0, -0.000211, 0.000144, -0.000042, 8.5, 0.30704, -0.00012, 0.48687, 1.0, -0.000211, 0.000144, -0.000042]
  impedance_controller:
    robot: panda
    law: cartesian_nullspace_compliance
    nullspace: scbf
    pose_waypoints: [0.0, 0.30704, -0.00012, 0.48687, 1.0, -0.000211, 0.000144, -0.000042, 4.5, 0.30704, -0.00012, 0.48687, 1.0, -0.000211, 0.000144, -0.000042, 6.0, 0.40704, -0.00012, 0.38687, 1.0, -0.000211, 0.000144, -0.000042, 7.0, 0.40704, -0.00012, 0.38687, 1.0, -0.000211, 0.000144, -0.000042, 8.5, 0.30704, -0.00012, 0.48687, 1.0, -0.000211, 0.000144, -0.000042]
    observer_timeout: 10.0
    ramp_time: 0.0    # the seed-2 experiment starts at rest with the tracking task: no start-up ramp
record:
  joint_states: sensor_msgs/msg/JointState
  joint_torque_command: sensor_msgs/msg/JointState
  ee_pose: geometry_msgs/msg/PoseStamped
  head_pose: geometry_msgs/msg/PoseStamped
  scbf/state: sensor_msgs/msg/JointState
  scbf/nullspace_delta: geometry_msgs/msg/Vector3Stamped
report: seed2

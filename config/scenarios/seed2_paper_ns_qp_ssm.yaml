description: >
  Seed 2's experiment with layer 3 (beyond the paper: ISO/TS 15066 speed and separation
  monitoring, robot_impedance.safety.ssm; the controller follows scbf/speed_scale). Otherwise
  seed2_paper_ns_qp: variant ns_qp, the tool moves A -> B
  (0.1 m forward, 0.1 m down) at t = 1-3.5 s and back at 5-7.5 s while the null space
  optimises toward q_mid; the operator's head walks toward the elbow at 0.5 m/s
  during the first motion (config/heads/seed2_paper.yaml), stays, and leaves.
  Control rate: 1000 Hz, the Panda at seed 2's 1 kHz (Franka's FCI; the scene's control_period).
mode: lockstep
nodes:
  sim_bridge: {scene: panda_seed2, duration: 9.0, publish_clock: true, clock_period: 0.005}
  head_pose_publisher: {source: trajectory, trajectory: seed2_paper, rate: 200.0, t0: 0.0, use_sim_time: true}
  scbf_supervisor:
    robot: panda
    head_source: trajectory    # sampled at each state's stamp: no gaps under load (the publisher draws the sphere)
    head_trajectory: seed2_paper
    control_period: 0.001
    head_max_age: 0.2
    ssm: true                  # layer 3 (robot_impedance.safety.ssm): scbf/speed_scale, the controller follows it
    pose_waypoints: [0.0, 0.30704, -0.00012, 0.48687, 1.0, -0.000211, 0.000144, -0.000042, 1.0, 0.30704, -0.00012, 0.48687, 1.0, -0.000211, 0.000144, -0.000042, 3.5, 0.40704, -0.00012, 0.38687, 1.0, -0.000211, 0.000144, -0.000042, 5.0, 0.40704, -0.00012, 0.38687, 1.0, -0.000211, 0.000144, -0.000042, 7.5, 0.30704, -0.00012, 0.48687, 1.0, -0.000211, 0.000144, -0.000042]
  impedance_controller:
    robot: panda
    law: cartesian_nullspace_compliance
    nullspace: scbf
    pose_waypoints: [0.0, 0.30704, -0.00012, 0.48687, 1.0, -0.000211, 0.000144, -0.000042, 1.0, 0.30704, -0.00012, 0.48687, 1.0, -0.000211, 0.000144, -0.000042, 3.5, 0.40704, -0.00012, 0.38687, 1.0, -0.000211, 0.000144, -0.000042, 5.0, 0.40704, -0.00012, 0.38687, 1.0, -0.000211, 0.000144, -0.000042, 7.5, 0.30704, -0.00012, 0.48687, 1.0, -0.000211, 0.000144, -0.000042]
    observer_timeout: 10.0
    speed_scaling: true
    ramp_time: 0.0    # the seed-2 experiment starts at rest with the tracking task: no start-up ramp
record:
  joint_states: sensor_msgs/msg/JointState
  joint_torque_command: sensor_msgs/msg/JointState
  ee_pose: geometry_msgs/msg/PoseStamped
  head_pose: geometry_msgs/msg/PoseStamped
  scbf/state: sensor_msgs/msg/JointState
  scbf/nullspace_delta: geometry_msgs/msg/Vector3Stamped
  scbf/speed_scale: geometry_msgs/msg/Vector3Stamped
report: seed2

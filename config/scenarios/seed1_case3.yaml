description: >
  Seed 1, section 2.4, Case III, momentum-based observer (eqs. 8, 10): the LWR4 holds its tool at x_d
  while an elastic ball pushes the arm near the fourth joint (scene lwr4_ball).
  x_d is the tool position at q_d (the seed's x_d to 0.4 mm). The torque observer
  runs in every case (its residual drives the law only in Case III).
  Control rate: 500 Hz, the LWR4 at seed 1's 2 ms loop (the scene's control_period).
mode: lockstep
nodes:
  sim_bridge: {scene: lwr4_ball}
  torque_observer: {robot: lwr4, K_I: [8.0, 8.0, 8.0, 8.0, 8.0, 8.0, 8.0]}
  impedance_controller:
    robot: lwr4
    law: momentum_observer
    x_d: [-0.2419599, -0.1333099, 0.9678944]
    observer_timeout: 10.0
record:
  joint_states: sensor_msgs/msg/JointState
  joint_torque_command: sensor_msgs/msg/JointState
  sim/external_torque: sensor_msgs/msg/JointState
  external_torque: sensor_msgs/msg/JointState
  task_observer/external_torque: sensor_msgs/msg/JointState
  ee_pose: geometry_msgs/msg/PoseStamped
report: seed1

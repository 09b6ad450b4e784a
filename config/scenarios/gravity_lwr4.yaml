description: >
  The simulated lwr4 under gravity compensation through ROS (every node a process,
  lockstep), recorded to a bag; the report shows how still the arm stays.
  Control rate: 500 Hz, the LWR4 at seed 1's 2 ms loop (the scene's control_period).
mode: lockstep
nodes:
  sim_bridge: {scene: lwr4_gravity}
  impedance_controller: {robot: lwr4, law: gravity_compensation}
record:
  joint_states: sensor_msgs/msg/JointState
  joint_torque_command: sensor_msgs/msg/JointState
  sim/external_torque: sensor_msgs/msg/JointState
  ee_pose: geometry_msgs/msg/PoseStamped
  ee_wrench: geometry_msgs/msg/WrenchStamped
report: joint_hold

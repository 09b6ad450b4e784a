description: >
  The simulated panda under gravity compensation through ROS (every node a process,
  lockstep), recorded to a bag; the report shows how still the arm stays.
  Control rate: 1000 Hz, the Panda at seed 2's 1 kHz (Franka's FCI; the scene's control_period).
mode: lockstep
nodes:
  sim_bridge: {scene: panda_gravity}
  impedance_controller: {robot: panda, law: gravity_compensation}
record:
  joint_states: sensor_msgs/msg/JointState
  joint_torque_command: sensor_msgs/msg/JointState
  sim/external_torque: sensor_msgs/msg/JointState
  ee_pose: geometry_msgs/msg/PoseStamped
  ee_wrench: geometry_msgs/msg/WrenchStamped
report: joint_hold

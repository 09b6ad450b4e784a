description: >
  Seed 1, section 3: co-manipulation on the LWR4. The simulated operator s1 guides the
  tool along the lemniscate on a horizontal sheet (scene lwr4_comanip); the
  controller's law admittance makes the tool a mass-damper (eq. 12) with the
  variable damping of eq. (14) and minimises the DCI of the tool's inertia in the
  null space. `python -m robot_impedance.experiments.comanip writing` runs every combination.
  Control rate: 500 Hz, the LWR4 at seed 1's 2 ms loop (the scene's control_period).
mode: lockstep
nodes:
  sim_bridge: {scene: lwr4_comanip}
  impedance_controller:
    robot: lwr4
    law: admittance
    virtual_mass: 1.1
    damping_mode: variable
    redundancy: dci
    observer_timeout: 10.0
record:
  joint_states: sensor_msgs/msg/JointState
  joint_torque_command: sensor_msgs/msg/JointState
  ee_wrench: geometry_msgs/msg/WrenchStamped
  ee_pose: geometry_msgs/msg/PoseStamped
report: comanip

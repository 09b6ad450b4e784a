# Defaults of the sim_bridge node; load with
#   ros2 run robot_impedance sim_bridge --ros-args --params-file config/nodes/sim_bridge.yaml
sim_bridge:
  ros__parameters:
    scene: panda_gravity          # config/scenes/<name>.yaml or a path
    robot: ''                     # '' keeps the scene's robot
    mode: lockstep                # lockstep | realtime
    physics_dt: 0.0               # s; 0 keeps the scene's
    control_period: 0.0           # s; 0 keeps the scene's
    duration: -1.0                # s; -1 keeps the scene's, 0 runs until stopped
    lockstep_timeout: 5.0         # s
    resend_period: 0.25           # s
    on_timeout: hold              # hold | exit
    max_late_periods: 20
    safe_damping: 20.0            # 1/s, braking rate of the safe torque
    publish_clock: false
    require_subscribers: ['joint_states:1']
    require_publishers: ['joint_torque_command:1']
    start_timeout: 60.0           # s
    command_plausibility: 2.0
    max_tool_force: 200.0         # N
    max_tool_torque: 20.0         # Nm
    tool_wrench_lifetime: 0.0     # s, 0 = until the next message
    max_stamp_lead: 0.5           # s
    status_period: 0.5            # s

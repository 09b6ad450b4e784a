# Defaults of the sim_bridge node for a session by hand; load with
#   ros2 run robot_impedance sim_bridge --ros-args --params-file config/nodes/sim_bridge.yaml
# It runs until stopped (duration 0), waits for a controller as long as it takes
# (start_timeout 0, logging what it waits for every 5 s) and holds the arm with its
# safe torque when commands stop (on_timeout hold). The scenario runner passes its own
# file (the scene's duration, on_timeout exit).
sim_bridge:
  ros__parameters:
    scene: panda_gravity          # config/scenes/<name>.yaml or a path
    robot: ''                     # '' keeps the scene's robot
    mode: lockstep                # lockstep | realtime
    physics_dt: 0.0               # s; 0 keeps the scene's
    control_period: 0.0           # s; 0 keeps the scene's
    duration: 0.0                 # s; 0 runs until stopped, -1 keeps the scene's
    lockstep_timeout: 5.0         # s
    resend_period: 0.25           # s
    on_timeout: hold              # hold | exit
    max_late_periods: 20
    safe_damping: 20.0            # 1/s, braking rate of the safe torque
    publish_clock: true           # /clock, the simulated time (for nodes with use_sim_time)
    clock_period: 0.01            # s of simulated time between /clock messages
    require_subscribers: ['joint_states:1']
    require_publishers: ['joint_torque_command:1']
    start_timeout: 0.0            # s; 0 waits until stopped
    command_plausibility: 2.0
    max_tool_force: 200.0         # N
    max_tool_torque: 20.0         # Nm
    tool_wrench_lifetime: 0.0     # s, 0 = until the next message
    max_stamp_lead: 0.5           # s
    status_period: 0.5            # s

# Defaults of the impedance_controller node; load with
#   ros2 run robot_impedance impedance_controller --ros-args --params-file config/nodes/impedance_controller.yaml
# The per-robot values (x_d, q_d, the gains of Cases I-III, the workspace, max_power) are
# not here: the node takes them from config/robots/<robot>.yaml for the robot it runs
# (robot:=panda gets the Panda's), so a launch with another robot never inherits this
# file's robot. test/unit/test_launch.py checks that no file here sets a per-robot value.
impedance_controller:
  ros__parameters:
    robot: lwr4                   # panda | lwr4 (read-only)
    law: gravity_compensation     # gravity_compensation | zero | nullspace_impedance | task_observer | momentum_observer
    tool_frame: tool
    joint_damping: 0.0            # Nm s/rad (gravity_compensation)
    observer_timeout: 0.1         # s
    # Command limits (robot_impedance/control/command_limits.py)
    torque_limits: [0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0]   # Nm; 0 = the robot description's effort limit
    torque_rate_limit: 1000.0     # Nm/s (libfranka's)
    ramp_time: 0.5                # s: start-up blend from g(q) - hold_damping M(q) dq to the law
    hold_damping: 20.0            # 1/s
    nominal_period: 0.001         # s: used by the rate limit when a stamp step is <= 0 or > max_stamp_gap
    max_stamp_gap: 0.1            # s: a longer stamp step restarts the ramp
    state_timeout: 0.5            # s: joint_states watchdog (fault latched, ~/clear_faults)
    max_stamp_lead: 0.5           # s
    resync_after: 10
    status_period: 0.5            # s
    # The laws' bounds (Cases I-III, docs/SEED1.md) and the watchdog
    law_bounds: true
    max_tool_speed: 0.25          # m/s: the reference's speed toward a new target
    max_tool_accel: 1.0           # m/s^2
    max_task_error: 0.05          # m: the task error the law acts on is saturated at this norm
    law_blend_time: 0.5           # s: a law switch blends the command from the old law to the new
    allow_zero_law: false         # law zero (the arm falls) only when true
    max_joint_speed_factor: 1.0   # watchdog: x the robot's joint velocity limits

# Defaults of the torque_observer node; load with
#   ros2 run robot_impedance torque_observer --ros-args --params-file config/nodes/torque_observer.yaml
torque_observer:
  ros__parameters:
    robot: panda                  # panda | lwr4 (read-only)
    tool_frame: ''                # '' = the robot's tool frame (read-only)
    K_I: [8.0, 8.0, 8.0, 8.0, 8.0, 8.0, 8.0]   # 1/s, per joint, each in [0.01, 100]; seed 1 Case III: 8
    contact_threshold: 2.0        # Nm, on the residual norm
    max_dt: 0.05                  # s, longer gaps restart the integrator
    max_residual: 1000.0          # Nm, above it: fault latched, contact, restart
    max_stamp_lead: 0.5           # s
    resync_after: 10
    status_period: 0.5            # s

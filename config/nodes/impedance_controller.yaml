# Defaults of the impedance_controller node; load with
#   ros2 run robot_impedance impedance_controller --ros-args --params-file config/nodes/impedance_controller.yaml
impedance_controller:
  ros__parameters:
    robot: panda                  # panda | lwr4
    law: gravity_compensation     # gravity_compensation | zero
    joint_damping: 0.0            # Nm s/rad
    status_period: 0.5            # s

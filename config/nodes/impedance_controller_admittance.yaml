# impedance_controller for seed 1 §3 (co-manipulation): the law admittance with the
# variable damping of eq. (14) and the DCI minimised in the null space; load with
#   ros2 run robot_impedance impedance_controller --ros-args --params-file config/nodes/impedance_controller_admittance.yaml
# The F/T sensor comes on ee_wrench (stamped like the joint states it belongs to).
impedance_controller:
  ros__parameters:
    robot: lwr4
    law: admittance
    virtual_mass: 1.1             # kg, Λ of eq. (12)
    damping_mode: variable        # constant | variable (eq. 14)
    damping: 60.0                 # N s/m (constant mode)
    damping_a: 60.0               # N s/m, eq. (14)
    damping_b: 4.0                # s/m, eq. (14)
    damping_min: 5.0              # N s/m, lower saturation of eq. (14)
    redundancy: dci               # none | manipulability | dci
    k_manipulability: 50.0
    k_dci: 0.5
    null_damping: 1.0             # Nm s/rad
    force_limit: 100.0            # N: above it the force is not integrated and the tool is held
    wrench_hold_stiffness: 3000.0        # N/m
    wrench_hold_damping: 100.0           # N s/m
    fault_hold_time: 0.5          # s
    observer_timeout: 0.1         # s: longest wait for the ee_wrench of a state

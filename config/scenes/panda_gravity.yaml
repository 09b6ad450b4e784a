# The Panda, fingers fixed, at its home configuration with no friction: the main
# job holds it still under gravity compensation.
robot: panda
physics_dt: 0.001
control_period: 0.001
friction: {viscous: 0.0, coulomb: 0.0}
duration: 10.0

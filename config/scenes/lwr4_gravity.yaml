# The LWR4 at the seed's q_d with no friction, under gravity compensation.
robot: lwr4
physics_dt: 0.001
control_period: 0.002
friction: {viscous: 0.0, coulomb: 0.0}
initial_q: [0.7853981633974483, -0.5235987755982988, 0.0, -1.7453292519943295, 0.5235987755982988, -0.7853981633974483, 0.0]
duration: 10.0

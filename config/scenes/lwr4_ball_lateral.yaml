# Seed 1, §2.4, variant: the ball of lwr4_ball.yaml pushing link 3 just below A4
# horizontally, perpendicular to the arm's plane. It loads essentially joint 1 (the
# arm yields by its elbow swivel, the null space): ~1.4 Nm in the hold, task errors
# below 1 mm. lwr4_ball.yaml is the scene of the experiment; this one stays as a
# variant (seed1 runs it in process).
#
# Geometry (computed from the model at q_d): joint A4 is at (0.141, 0.141, 0.657) m
# and the arm lies in the vertical plane along (1, 1, 0)/√2. The ball pushes
# horizontally, perpendicular to that plane, on link 3 0.04 m below A4:
# point p = (0.131, 0.131, 0.631), push direction −n with n = (1, −1, 0)/√2. It starts
# 0.16 m from p (capsule radius 0.07 + ball radius 0.06 + 0.03 m gap) and travels
# 0.07 m: contact after 0.03 m, then up to 0.04 m of compression if the arm did
# not yield.
robot: lwr4
physics_dt: 0.001
control_period: 0.002
initial_q: [0.7853981633974483, -0.5235987755982988, 0.0, -1.7453292519943295, 0.5235987755982988, -0.7853981633974483, 0.0]
# Joint friction of the simulated arm only (the controller's model has none): the
# seed attributes Case I's residual task error after contact to it. The LWR4 is
# torque controlled at each joint, so the friction left at the link side is small;
# with the seed's null-space stiffness K_d = 8 Nm/rad, Coulomb friction c leaves the
# elbow a dead band of c / K_d (0.3 Nm: about 2 degrees).
friction:
  viscous: [0.2, 0.2, 0.1, 0.1, 0.05, 0.02, 0.02]
  coulomb: [0.3, 0.3, 0.2, 0.2, 0.1, 0.05, 0.05]
ball:
  radius: 0.06
  stiffness: 1200.0
  damping: 5.0
  start: [0.2441, 0.0179, 0.631]
  direction: [-0.7071067811865476, 0.7071067811865476, 0.0]
  speed: 0.045
  t_start: 1.0
  travel: 0.07
  hold: 10.0
duration: 18.0

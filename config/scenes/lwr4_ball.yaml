# Seed 1, §2.4: the LWR4 holds x_d at q_d while an elastic ball (1200 N/m) on a
# position-controlled mover pushes the arm close to the fourth joint at 4.5 cm/s,
# stays 10 s, and retreats. Control period 2 ms (FRI) on a 1 ms physics step.
#
# Geometry (computed from the model at q_d): joint A4 is at (0.1414, 0.1414, 0.6569) m,
# link 4 (the forearm) leaves it along u = (−0.6645, −0.6645, 0.342), and the arm
# lies in the vertical plane along (1, 1, 0)/√2. The ball pushes on link 4, 0.15 m
# past A4 (point p = (0.0418, 0.0418, 0.7082) on the link's axis), perpendicular to
# the link, along d = (e1 + e2)/√2 = (−0.671, 0.329, −0.6645): half across the arm's
# plane (e1 = (−1, 1, 0)/√2, the push of lwr4_ball_lateral.yaml) and half in it,
# downward onto the forearm (e2 = u × e1 = (−0.2418, −0.2418, −0.9397)). Per newton
# at q_d this gives joint torques (0.03, 0.07, −0.07, −0.13) Nm on joints 1–4 (none
# on 5–7, distal to the contact): the push loads all four proximal joints, and its
# task-space part J#ᵀ τ_ext lies along the directions the Case II observer adapts
# fastest in (docs/SEED1.md). The ball starts 0.16 m from p (capsule radius 0.07 +
# ball radius 0.06 + 0.03 m gap) and travels 0.07 m: contact after 0.03 m, then up
# to 0.04 m of compression if the arm did not yield.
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
  start: [0.1491, -0.0109, 0.8145]
  direction: [-0.671, 0.329, -0.6645]
  speed: 0.045
  t_start: 1.0
  travel: 0.07
  hold: 10.0
duration: 18.0

# Seed 1, §3: an operator guides the LWR4's tool (a marker) along a path on a
# horizontal sheet (the sheet's height is the tool's at initial_q; the operator
# keeps the marker on it). The simulated operator (robot_impedance/sim/operator.py) holds
# the tool through its hand and is measured by the F/T sensor (ee_wrench).
# Control period 2 ms (FRI) on a 1 ms physics step; the arm's joint friction as in
# the ball scene (unknown to the controller).
robot: lwr4
physics_dt: 0.001
control_period: 0.002
initial_q: [0.0, 0.6, 0.0, -1.6, 0.0, 1.0, 0.0]
friction:
  viscous: [0.2, 0.2, 0.1, 0.1, 0.05, 0.02, 0.02]
  coulomb: [0.3, 0.3, 0.2, 0.2, 0.1, 0.05, 0.05]
# One control period between a command and its application (FRI communication),
# an ideal F/T sensor (no filter): the simulation's only departures from an ideal
# torque-controlled arm besides the friction (docs/SEED1.md, §3).
actuation_delay: 1
ft_filter_hz: 0.0
operator:
  task: path
  path: lemniscate
  subject: s1
  t_start: 0.5
duration: 16.0

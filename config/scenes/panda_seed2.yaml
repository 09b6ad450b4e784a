# Seed 2 (collaborative assembly, simplified): the Panda holds its tool while its
# null-space controller moves the arm from a configuration far from mid-range
# (elbow rotated about the shoulder-wrist axis; the tool pose is that of the home
# configuration) toward q_D of eq. (16); the operator's head is beside the elbow.
# The head sphere is drawn but does not collide, so that the three variants can be
# compared tick by tick (a collision would perturb the run without the supervisor).
robot: panda
physics_dt: 0.001
control_period: 0.001
initial_q: [0.877, -0.969, -0.511, -2.328, -0.419, 1.437, 1.296]
head: {radius: 0.1, position: [-0.16, 0.19, 0.62], contact: false}
duration: 8.0

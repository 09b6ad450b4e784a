description: >
  Seed 2 experiment (scene panda_seed2): the operator's head is beside the Panda's
  elbow while the null-space controller reconfigures the arm, then leaves. At the
  start configuration the nearest link surface is 0.27 m from the head centre; at
  the null-space target q_D it would be 0.04 m (inside the safety distance
  r_o + link_margin = 0.14 m): without the supervisor the elbow swings into the head.
frame: world
interpolation: smooth
loop: false
waypoints:
  - {t: 0.0, position: [-0.16, 0.19, 0.62]}
  - {t: 3.0, position: [-0.16, 0.19, 0.62]}
  - {t: 4.0, position: [-0.16, 0.90, 0.62]}

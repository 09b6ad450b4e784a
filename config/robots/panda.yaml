# Per-robot defaults of the Franka Panda (robot:=panda): each node that declares the
# `robot` parameter takes its defaults from its section here, under its own declared
# defaults (robot_impedance.model.resources.robot_defaults); a value given on the command
# line, in a params file or a scenario still wins. No LWR4 value reaches the Panda.
impedance_controller:
  # The Panda's home configuration (robots.py q_home) and its tool position there.
  q_d: [0.0, -0.7853981633974483, 0.0, -2.356194490192345, 0.0, 1.5707963267948966, 0.7853981633974483]
  x_d: [0.306891, 0.0, 0.486882]
  # Cases I and III (eqs. 2-3, 10): critically damped task, K_v = 2 sqrt(K_p).
  K_p: 1000.0
  K_v: 63.0
  B_d: 1.0
  K_d: 10.0
  # Case II (eqs. 5-6).
  P: 20.0
  K: 60.0
  Gamma_f: 0.125
  # Workspace of the tool targets: a ball around the shoulder (joint 2, z = 0.333 m),
  # inside the Panda's 0.855 m reach with joint 4's limit kept, above the table.
  workspace_center: [0.0, 0.0, 0.333]
  workspace_radius: 0.7
  workspace_z_min: 0.05
  max_power: 600.0
scbf_supervisor:
  # Layer 3 (robot_impedance.safety.ssm, ISO/TS 15066 S_p): the Panda's stopping time T_s and
  # distance S_s under the protective stop (Category 2, the pose held), measured in
  # simulation on the seed-2 task at six stop instants (the worst; the points of the
  # monitored links' capsules, until slower than 0.01 m/s):
  #   python -m robot_impedance.experiments.stopping --robot panda     (2026-12-18: 0.980 s, 0.0220 m)
  ssm_T_s: 0.98
  ssm_S_s: 0.023

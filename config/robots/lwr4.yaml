# Per-robot defaults of the KUKA LWR4 (robot:=lwr4): seed 1's values (its §2.4); see
# panda.yaml for how they are applied.
impedance_controller:
  q_d: [0.7853981633974483, -0.5235987755982988, 0.0, -1.7453292519943295, 0.5235987755982988, -0.7853981633974483, 0.0]
  x_d: [-0.242, -0.133, 0.968]
  K_p: 2000.0
  K_v: 90.0
  B_d: 0.4
  K_d: 8.0
  P: 25.0
  K: 80.0
  Gamma_f: 0.125
  # A ball around the shoulder (joint 2, z = 0.31 m) of 85 % of the stretched arm's
  # 1.008 m to the tool, above the table.
  workspace_center: [0.0, 0.0, 0.31]
  workspace_radius: 0.85
  workspace_z_min: 0.05
  max_power: 1500.0

description: >
  Seed 2, the paper's experiment (config/scenarios/seed2_paper_*.yaml): while the tool
  moves from A to B (t = 1-3.5 s) the operator's head walks toward the Panda's elbow
  from its side at 0.5 m/s (t = 0.8-2.063 s, 0.63 m), stays about 0.25 m from the
  nearest link until t = 4.5 s, and walks back at 0.5 m/s.
frame: world
interpolation: linear
loop: false
waypoints:
  - {t: 0.0, position: [-0.30, 1.00, 0.62]}
  - {t: 0.8, position: [-0.30, 1.00, 0.62]}
  - {t: 2.063, position: [-0.18, 0.38, 0.62]}
  - {t: 4.5, position: [-0.18, 0.38, 0.62]}
  - {t: 5.763, position: [-0.30, 1.00, 0.62]}
  - {t: 10.0, position: [-0.30, 1.00, 0.62]}

description: >
  Seed 2: the operator's head comes from the Panda's side toward its elbow
  (joint 4 is at (-0.165, 0, 0.615) m at the home configuration), stays 3 s
  about 0.36 m from it, and goes back. Minimum-jerk segments: the head stops at
  every waypoint; peak speed 15/8 * 0.559 m / 3 s = 0.35 m/s (well under the
  supervisor's 2 m/s plausibility limit).
frame: world
interpolation: smooth
loop: false
waypoints:
  - {t: 0.0, position: [-0.30, 0.90, 0.65]}
  - {t: 1.0, position: [-0.30, 0.90, 0.65]}
  - {t: 4.0, position: [-0.20, 0.35, 0.65]}
  - {t: 7.0, position: [-0.20, 0.35, 0.65]}
  - {t: 10.0, position: [-0.30, 0.90, 0.65]}

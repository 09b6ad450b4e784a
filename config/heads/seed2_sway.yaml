description: >
  A head swaying sideways in front of the Panda at 0.1 m/s, looking at the
  robot (facing -x, a yaw of +-10 degrees about the vertical), repeated every
  8 s. Piecewise linear: constant speed, a velocity step at each waypoint. The
  loop is closed (the last waypoint is the first).
frame: world
interpolation: linear
loop: true
waypoints:
  - {t: 0.0, position: [0.80, 0.0, 0.70], orientation: [0.0, 0.0, 1.0, 0.0]}
  - {t: 2.0, position: [0.80, 0.2, 0.70], orientation: [0.0, 0.0, 0.9961946980917455, -0.08715574274765817]}
  - {t: 6.0, position: [0.80, -0.2, 0.70], orientation: [0.0, 0.0, 0.9961946980917455, 0.08715574274765817]}
  - {t: 8.0, position: [0.80, 0.0, 0.70], orientation: [0.0, 0.0, 1.0, 0.0]}

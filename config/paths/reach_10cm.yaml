# A straight 10 cm reach along the sheet's u axis: the aimed movement of the
# operator-alone Fitts test (robot_impedance/sim/operator.py, fitts_study).
points:
  - [0.00, 0.00]
  - [0.10, 0.00]

# A figure-eight (Bernoulli's lemniscate) 0.30 m wide on the sheet, started and
# ended at its centre crossing: curvature changes sign twice and the operator
# slows at the tight lobes, like handwriting. Sheet coordinates (u, v) [m], world
# x and y; the first point is placed at the tool (robot_impedance/sim/operator.py).
curve: lemniscate
size: 0.30
samples: 400

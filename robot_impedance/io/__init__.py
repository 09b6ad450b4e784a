"""robot_impedance.io."""

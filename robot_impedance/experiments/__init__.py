"""robot_impedance.experiments."""

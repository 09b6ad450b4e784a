"""robot_impedance.sim."""

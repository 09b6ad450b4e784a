"""robot_impedance.safety."""

"""robot_impedance.model."""

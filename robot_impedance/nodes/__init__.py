"""robot_impedance.nodes."""

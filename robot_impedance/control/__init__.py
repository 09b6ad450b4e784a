"""robot_impedance.control."""

from robot_impedance.nodes import quiet_start  # noqa: F401 - a signal while a node executable imports ends it quietly

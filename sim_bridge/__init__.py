from robot_impedance import quiet_start  # noqa: F401 - a signal while sim_bridge imports ends it quietly

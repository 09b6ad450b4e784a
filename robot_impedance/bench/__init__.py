"""The benchmark's parts (robot_impedance.benchmark is the command and re-exports them)."""

"""``python -m robot_impedance.kernels [-q] [--help]``: compile or load every kernel (warms the cache)."""
from robot_impedance.kernels import main

if __name__ == '__main__':
    raise SystemExit(main())

"""``python -m robot_impedance.kernels [-q]``: compile or load every kernel (warms the cache)."""
import sys

from robot_impedance.kernels import warm

if __name__ == '__main__':
    warm(verbose='-q' not in sys.argv[1:])

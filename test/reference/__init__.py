"""Numpy and Python references the tests compare production's compiled kernels with."""

"""Floating-point comparisons for tests that check our code against a numpy reference.

The reference's sums run in the order of numpy's SIMD loops and the BLAS kernel the
machine picked (OpenBLAS chooses per CPU: with and without AVX-512 a 3- or 4-term dot
product is summed differently), so equality is asserted within a few units in the
last place, never bitwise. Bitwise equality stays for two sides that run the same
code (a ROS lockstep run against the in-process loop, a kernel against itself)."""
from __future__ import annotations

import numpy as np

MAXULP = 8          # a handful of roundings apart


def assert_ulp(actual, desired, maxulp: int = MAXULP, err_msg='') -> None:
    """|actual - desired| within `maxulp` ULP elementwise (both NaN at the same places)."""
    a = np.asarray(actual, dtype=float)
    d = np.asarray(desired, dtype=float)
    assert a.shape == d.shape, (a.shape, d.shape, err_msg)
    nan = np.isnan(d)
    assert np.array_equal(np.isnan(a), nan), (a, d, err_msg)
    np.testing.assert_array_max_ulp(np.where(nan, 0.0, a), np.where(nan, 0.0, d), maxulp=maxulp)


def assert_close(actual, desired, rtol: float = 1e-12, err_msg='') -> None:
    """|actual - desired| ≤ rtol · max|desired| elementwise (for quantities that went
    through many roundings, e.g. a state integrated over a trajectory)."""
    a = np.asarray(actual, dtype=float)
    d = np.asarray(desired, dtype=float)
    assert a.shape == d.shape, (a.shape, d.shape, err_msg)
    scale = max(float(np.max(np.abs(d))) if d.size else 0.0, 1e-300)
    assert float(np.max(np.abs(a - d))) <= rtol * scale if d.size else True, (a, d, err_msg)

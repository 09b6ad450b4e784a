"""Small dense linear algebra shared by the kernels (compiled into each caller).

Not kernels themselves: no signature, so numba compiles them with the caller's
argument types as part of the caller's own (eager, cached) compilation; they are
never called from Python on a control tick.
"""
from __future__ import annotations

import math

import numba
import numpy as np

__all__ = ['axis_rotation', 'cholesky_lower', 'fro2', 'matmul', 'solve_rows']

_helper = numba.njit(cache=True, nogil=True, fastmath=False, error_model='numpy', boundscheck=False)


@_helper
def cholesky_lower(M, L):
    """M = L Lᵀ for a symmetric positive definite M (n, n): writes the lower triangle
    of L (its upper triangle is left as it was). False when a pivot is not > 0 (not
    positive definite, or NaN); L is then partly written."""
    n = M.shape[0]
    for j in range(n):
        d = M[j, j]
        for k in range(j):
            d -= L[j, k] * L[j, k]
        if not d > 0.0:                     # NaN fails too
            return False
        d = math.sqrt(d)
        L[j, j] = d
        for i in range(j + 1, n):
            acc = M[i, j]
            for k in range(j):
                acc -= L[i, k] * L[j, k]
            L[i, j] = acc / d
    return True


@_helper
def solve_rows(L, J, Y):
    """Y = J M⁻¹ (m, n) from the Cholesky factor L of M: for each row r, L z = J_rᵀ
    then Lᵀ Y_rᵀ = z (M Y_rᵀ = J_rᵀ, M symmetric)."""
    m, n = J.shape
    z = np.empty(n)
    for r in range(m):
        for i in range(n):                  # L z = J_rᵀ
            acc = J[r, i]
            for k in range(i):
                acc -= L[i, k] * z[k]
            z[i] = acc / L[i, i]
        for i in range(n - 1, -1, -1):      # Lᵀ Y_rᵀ = z
            acc = z[i]
            for k in range(i + 1, n):
                acc -= L[k, i] * Y[r, k]
            Y[r, i] = acc / L[i, i]


@_helper
def axis_rotation(x, y, z, angle, R):
    """R = Rot(a, angle) for the unit axis a = (x, y, z), by Rodrigues:
    I + sin θ K + (1 − cos θ) K² with K = [a]×, written into R (3, 3)."""
    sn, cs = math.sin(angle), math.cos(angle)
    c1 = 1.0 - cs
    R[0, 0], R[0, 1], R[0, 2] = cs + c1 * x * x, c1 * x * y - sn * z, c1 * x * z + sn * y
    R[1, 0], R[1, 1], R[1, 2] = c1 * x * y + sn * z, cs + c1 * y * y, c1 * y * z - sn * x
    R[2, 0], R[2, 1], R[2, 2] = c1 * x * z - sn * y, c1 * y * z + sn * x, cs + c1 * z * z


@_helper
def matmul(A, B, C, transpose_a=False, transpose_b=False):
    """C = op(A) op(B) by plain loops (op: transposed when asked), for the small
    matrices of a tick, where a BLAS call costs more than the flops; accumulates in
    index order, so the result does not depend on the arrays' layout."""
    m, p = C.shape
    k_n = A.shape[0] if transpose_a else A.shape[1]
    for i in range(m):
        for j in range(p):
            acc = 0.0
            for k in range(k_n):
                a = A[k, i] if transpose_a else A[i, k]
                b = B[j, k] if transpose_b else B[k, j]
                acc += a * b
            C[i, j] = acc


@_helper
def fro2(A):
    """‖A‖²_F of a 2-D array."""
    acc = 0.0
    for i in range(A.shape[0]):
        for j in range(A.shape[1]):
            acc += A[i, j] * A[i, j]
    return acc

"""Kernel of the predictive supervisor's margin (seed 2, robot_impedance.control.prediction,
docs/SEED2.md §prediction): the gain G and the velocity term Q of P4 at the predicted
state, in one compiled call instead of a dozen numpy calls.

The numpy form it replaced stays, as the reference, in test/integration/test_prediction.py; the
results agree to round-off (the 6×6 inverse is by Cholesky here, by LU in numpy).
"""
from __future__ import annotations

import math

import numpy as np
from numba import types as nt

from robot_impedance.kernels import kernel
from robot_impedance.kernels._linalg import fro2, matmul
from robot_impedance.kernels.scbf import spd_inverse

R1, R2 = (nt.Array(nt.float64, d, 'A', readonly=True) for d in (1, 2))
W1 = nt.float64[:]
f8, b1 = nt.float64, nt.boolean

__all__ = ['margin_gains']


@kernel(b1(R2, R2, R2, R2, R1, f8, f8, f8, W1))
def margin_gains(Minv, C, J, N, dq, D_task, d_max, R, out):
    """P4 at the predicted state: out = (G, Q, ‖q̇‖₁) with
    K_u = ‖J‖² D + d_max ‖N‖² + 2 ‖C‖ ‖Jᵀ Λ J M⁻¹‖ + 2 R √n ‖q̇‖₁ ‖Jᵀ Λ‖,
    G = ‖M⁻¹‖ (K_u + 2 ‖C‖), Q = R √n ‖q̇‖₁, Λ = (J M⁻¹ Jᵀ)⁻¹ (Frobenius norms, upper
    bounds of the spectral ones). ``Minv`` (n, n), ``C`` (n, n) the Coriolis matrix,
    ``J`` (m, n) the tool Jacobian, ``N`` (n, n) the null-space projector, ``dq`` (n,).
    False (out untouched) when J M⁻¹ Jᵀ is not positive definite or so ill-conditioned
    that its inverse misses Λ A = I by more than 1e-6 (a singular J)."""
    m, n = J.shape[0], J.shape[1]
    JM = np.empty((m, n))
    matmul(J, Minv, JM)                        # J M⁻¹
    A = np.empty((m, m))
    matmul(JM, J, A, False, True)              # J M⁻¹ Jᵀ
    Lam = np.empty((m, m))
    if not spd_inverse(A, Lam):
        return False
    for i in range(m):         # Λ A = I to 1e-6: else A is too ill-conditioned for a bound
        for j in range(m):
            acc = 0.0
            for k in range(m):
                acc += Lam[i, k] * A[k, j]
            if not abs(acc - (1.0 if i == j else 0.0)) <= 1e-6:
                return False
    JtL = np.empty((n, m))
    matmul(J, Lam, JtL, True, False)           # Jᵀ Λ
    P = np.empty((n, n))
    matmul(JtL, JM, P)                         # Jᵀ Λ J M⁻¹
    w = 0.0
    for i in range(n):
        w += abs(dq[i])
    nC = math.sqrt(fro2(C))
    sn = math.sqrt(n)
    K_u = fro2(J) * D_task + d_max * fro2(N) + 2.0 * nC * math.sqrt(fro2(P)) + 2.0 * R * sn * w * math.sqrt(fro2(JtL))
    out[0] = math.sqrt(fro2(Minv)) * (K_u + 2.0 * nC)
    out[1] = R * sn * w
    out[2] = w
    return True

"""Kernel of the predictive supervisor's margin (seed 2, robot_impedance.control.prediction,
docs/SEED2.md §prediction): the gain G and the velocity term Q of P4 at the predicted
state, in one compiled call instead of a dozen numpy calls.

The numpy form it replaced stays, as the reference, in test/test_prediction.py; the
results agree to round-off (the 6×6 inverse is by Cholesky here, by LU in numpy).
"""
from __future__ import annotations

import math

import numpy as np
from numba import types as nt

from robot_impedance.kernels import kernel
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
    False (out untouched) when J M⁻¹ Jᵀ is not positive definite (a singular J)."""
    m, n = J.shape[0], J.shape[1]
    JM = np.zeros((m, n))                      # J M⁻¹
    for i in range(m):
        for j in range(n):
            acc = 0.0
            for k in range(n):
                acc += J[i, k] * Minv[k, j]
            JM[i, j] = acc
    A = np.zeros((m, m))                       # J M⁻¹ Jᵀ
    for i in range(m):
        for j in range(m):
            acc = 0.0
            for k in range(n):
                acc += JM[i, k] * J[j, k]
            A[i, j] = acc
    Lam = np.empty((m, m))
    if not spd_inverse(A, Lam):
        return False
    JtL = np.zeros((n, m))                     # Jᵀ Λ
    for i in range(n):
        for j in range(m):
            acc = 0.0
            for k in range(m):
                acc += J[k, i] * Lam[k, j]
            JtL[i, j] = acc
    P = np.zeros((n, n))                       # Jᵀ Λ J M⁻¹
    for i in range(n):
        for j in range(n):
            acc = 0.0
            for k in range(m):
                acc += JtL[i, k] * JM[k, j]
            P[i, j] = acc
    w = 0.0
    for i in range(n):
        w += abs(dq[i])
    fJ = 0.0
    for i in range(m):
        for j in range(n):
            fJ += J[i, j] * J[i, j]
    fN = 0.0
    fC = 0.0
    fMi = 0.0
    fP = 0.0
    for i in range(n):
        for j in range(n):
            fN += N[i, j] * N[i, j]
            fC += C[i, j] * C[i, j]
            fMi += Minv[i, j] * Minv[i, j]
            fP += P[i, j] * P[i, j]
    fL = 0.0
    for i in range(n):
        for j in range(m):
            fL += JtL[i, j] * JtL[i, j]
    nC = math.sqrt(fC)
    sn = math.sqrt(n)
    K_u = fJ * D_task + d_max * fN + 2.0 * nC * math.sqrt(fP) + 2.0 * R * sn * w * math.sqrt(fL)
    out[0] = math.sqrt(fMi) * (K_u + 2.0 * nC)
    out[1] = R * sn * w
    out[2] = w
    return True

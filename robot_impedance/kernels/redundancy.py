"""Per-tick kernels of the redundancy indices' gradients (robot_impedance.redundancy):
the contraction of the Jacobian derivative ∂J/∂q with a 3×n matrix, without forming
∂J, and the algebra of the manipulability and DCI gradients around it. Equations and
their derivation: robot_impedance.redundancy. The numpy references these are
compared with live in test/test_kernels_laws.py."""
from __future__ import annotations

import math

import numpy as np

from . import kernel
from .laws import _M, inv3_into

__all__ = ['contract_jacobian_derivatives', 'manipulability_gradient', 'dci_gradient']


@kernel(f'float64[::1]({_M}, {_M})')
def contract_jacobian_derivatives(J6, H):
    """g_k = ⟨∂J/∂q_k, H⟩ = z_k · Σ_{i ≥ k} (J_i × H_i) + J_k · Σ_{i < k} (H_i × z_i),
    J_i the position rows (0:3) and z_i the axis rows (3:6) of column i of J6."""
    n = J6.shape[1]
    g = np.empty(n)
    sx = sy = sz = 0.0                      # suffix sum Σ_{i ≥ k} J_i × H_i
    S = np.empty((3, n))
    for i in range(n - 1, -1, -1):
        jx, jy, jz = J6[0, i], J6[1, i], J6[2, i]
        hx, hy, hz = H[0, i], H[1, i], H[2, i]
        sx += jy * hz - jz * hy
        sy += jz * hx - jx * hz
        sz += jx * hy - jy * hx
        S[0, i], S[1, i], S[2, i] = sx, sy, sz
    tx = ty = tz = 0.0                      # prefix sum Σ_{i < k} H_i × z_i
    for k in range(n):
        g[k] = ((J6[3, k] * S[0, k] + J6[0, k] * tx) + (J6[4, k] * S[1, k] + J6[1, k] * ty)
                + (J6[5, k] * S[2, k] + J6[2, k] * tz))
        hx, hy, hz = H[0, k], H[1, k], H[2, k]
        zx, zy, zz = J6[3, k], J6[4, k], J6[5, k]
        tx += hy * zz - hz * zy
        ty += hz * zx - hx * zz
        tz += hx * zy - hy * zx
    return g


@kernel(f'Tuple((float64, float64[::1], float64))({_M})')
def manipulability_gradient(J6):
    """(w, ∂w/∂q, det(J Jᵀ)): w = √max(det(J Jᵀ), 0), ∂w/∂q_k = w ⟨∂J_k, (J Jᵀ)⁻¹ J⟩,
    J = J6[:3]. The gradient is meaningless when the det is 0 or not finite."""
    n = J6.shape[1]
    A, Ainv = np.empty((3, 3)), np.empty((3, 3))
    for r in range(3):
        for c in range(3):
            acc = 0.0
            for k in range(n):
                acc += J6[r, k] * J6[c, k]
            A[r, c] = acc
    det = inv3_into(A, Ainv)
    w = math.sqrt(max(det, 0.0))
    H = np.empty((3, n))
    for r in range(3):
        for k in range(n):
            H[r, k] = Ainv[r, 0] * J6[0, k] + Ainv[r, 1] * J6[1, k] + Ainv[r, 2] * J6[2, k]
    g = contract_jacobian_derivatives(J6, H)
    for k in range(n):
        g[k] *= w
    return w, g, det


@kernel(f'Tuple((float64, float64[::1]))({_M}, {_M}, {_M}, {_M}, {_M}, {_M})')
def dci_gradient(J6, Y, Lam, D0, D1, D2):
    """(ψ, ∂ψ/∂q) of the DCI, given J6, Y = J M⁻¹, Λ and D_s = ∂(M a_s)/∂q (n×n) for
    a_s = Y_s (s = 0, 1, 2):  E = Λ − tr(Λ)/3 I, Eu = triu(E), ψ = ½ ‖Eu‖², G = Λ Eu Λ,
        ∂ψ/∂q = −⟨∂J, (G + Gᵀ) Y⟩ + Σ_s (Yᵀ G)_{:,s}ᵀ D_s."""
    n = J6.shape[1]
    sigma = (Lam[0, 0] + Lam[1, 1] + Lam[2, 2]) / 3.0
    Eu = np.zeros((3, 3))
    psi2 = 0.0
    for i in range(3):
        for j in range(i, 3):
            Eu[i, j] = Lam[i, j] - sigma if i == j else Lam[i, j]
            psi2 += Eu[i, j] * Eu[i, j]
    LE = np.zeros((3, 3))
    for i in range(3):
        for j in range(3):
            for k in range(3):
                LE[i, j] += Lam[i, k] * Eu[k, j]
    G = np.zeros((3, 3))
    for i in range(3):
        for j in range(3):
            for k in range(3):
                G[i, j] += LE[i, k] * Lam[k, j]
    H = np.empty((3, n))
    for r in range(3):
        for k in range(n):
            H[r, k] = ((G[r, 0] + G[0, r]) * Y[0, k] + (G[r, 1] + G[1, r]) * Y[1, k]
                       + (G[r, 2] + G[2, r]) * Y[2, k])
    grad = contract_jacobian_derivatives(J6, H)
    for k in range(n):
        grad[k] = -grad[k]
    C = np.empty((n, 3))                    # columns c_s = Yᵀ G_{:,s}
    for j in range(n):
        for s in range(3):
            C[j, s] = Y[0, j] * G[0, s] + Y[1, j] * G[1, s] + Y[2, j] * G[2, s]
    for k in range(n):
        acc = 0.0
        for j in range(n):
            acc += C[j, 0] * D0[j, k]
        acc2 = 0.0
        for j in range(n):
            acc2 += C[j, 1] * D1[j, k]
        acc3 = 0.0
        for j in range(n):
            acc3 += C[j, 2] * D2[j, k]
        grad[k] = ((grad[k] + acc) + acc2) + acc3
    return 0.5 * psi2, grad

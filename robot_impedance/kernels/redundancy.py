"""Per-tick kernels of the redundancy indices' gradients (robot_impedance.control.redundancy):
the contractions of the Jacobian derivative ∂J/∂q with a 3×n matrix and of the
inertia derivative ∂M/∂q with a rank-3 n×n matrix, neither derivative formed, and
the algebra of the manipulability and DCI gradients around them. Equations:
robot_impedance.control.redundancy (the ∂M contraction's derivation: its kernel below). The
numpy references these are compared with live in test/unit/test_kernels_laws.py and
test/unit/test_kernels_redundancy.py."""
from __future__ import annotations

import math

import numpy as np

from robot_impedance.kernels import kernel
from robot_impedance.kernels._linalg import axis_rotation
from robot_impedance.kernels.laws import _M, _V, admittance_terms, admittance_torque, inv3_into

__all__ = ['contract_jacobian_derivatives', 'inertia_derivative_contraction', 'manipulability_gradient',
           'dci_gradient', 'dci_gradient_into', 'admittance_dci_step']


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


# Columns of the `chain` array of `inertia_derivative_contraction`: one row per joint
# (revolute, chain order, parents first), the joint's constants from the Pinocchio model
# (robot_impedance.control.redundancy.chain_constants).
CHAIN_R0 = 0       # 9: rotation of the joint placement in the parent joint's frame, row-major
CHAIN_P0 = 9       # 3: translation of the joint placement in the parent joint's frame
CHAIN_AXIS = 12    # 3: unit rotation axis in the joint's frame
CHAIN_MASS = 15    # 1: mass of the body the joint carries
CHAIN_COM = 16     # 3: its centre of mass in the joint's frame
CHAIN_IC = 19      # 9: its rotational inertia about the centre of mass, joint axes, row-major
CHAIN_WIDTH = 28


@kernel(f'float64[::1](float64[:], int64[:], {_M}, {_M}, {_M})')
def inertia_derivative_contraction(q, parent, chain, Y, G):
    """g_k = ⟨G, Y (∂M/∂q_k) Yᵀ⟩ = Σ_{s,t} G_st a_sᵀ (∂M/∂q_k) a_t (a_s = Y_s, the rows of
    the 3×n Y), without forming ∂M, for the revolute chain ``parent``/``chain`` at q.

    World frame, spatial vectors [linear; angular] about the world origin. From the
    joint placements the kinematics gives each joint's pose (R_i, p_i), its twist
    S_i = (p_i × z_i, z_i) (z_i = R_i × axis) and body i's spatial inertia I_i. With
    M = Σ_b J_bᵀ I_b J_b (J_b: columns S_i for the joints i ≤ b that carry body b):
        ∂S_i/∂q_k = S_k × S_i,   ∂I_b/∂q_k = S_k ×* I_b − I_b S_k×     (k ≤ i, k ≤ b)
    (motion cross product ×, its dual ×* = −×ᵀ). For the velocity fields of body b,
    V_b = J_b Yᵀ (6×3, column s the twist of b at q̇ = a_s), ∂V_b/∂q_k = S_k × (V_b − V_k),
    and with Gs = (G + Gᵀ)/2 (∂M is symmetric) the two terms of ∂I_b cancel the
    V_b part of ∂V_b's, leaving
        g_k = −2 Σ_{s,t} Gs_st (S_k × V_k e_s) · P_k e_t,   P_k = Σ_{b ≥ k} I_b V_b,
    P_k the momenta (linear; angular about the origin) of the bodies k carries, one per
    field. Body b at twist (v, ω) (v: velocity of the point at the origin) has
    h = m (v + ω × c) and L = c × h + I_c ω (c, I_c: its centre of mass and rotational
    inertia in world axes)."""
    n = q.shape[0]
    Gs = np.empty((3, 3))
    for s in range(3):
        for t in range(3):
            Gs[s, t] = 0.5 * (G[s, t] + G[t, s])
    R = np.empty((n, 3, 3))                  # joint frames in world: rotation, origin
    o = np.empty((n, 3))
    S = np.empty((n, 6))                     # joint twists S_i
    V = np.empty((n, 6, 3))                  # body velocity fields V_b
    P = np.empty((n, 6, 3))                  # momenta I_b V_b, then summed over the subtree
    Rj, Rl = np.empty((3, 3)), np.empty((3, 3))
    cw, RI, Icw = np.empty(3), np.empty((3, 3)), np.empty((3, 3))
    for i in range(n):
        # local rotation R0 · Rot(axis, q_i) (Rodrigues), then composed with the parent's
        ax, ay, az = chain[i, CHAIN_AXIS], chain[i, CHAIN_AXIS + 1], chain[i, CHAIN_AXIS + 2]
        axis_rotation(ax, ay, az, q[i], Rj)
        for r in range(3):
            for col in range(3):
                Rl[r, col] = (chain[i, CHAIN_R0 + 3 * r] * Rj[0, col] + chain[i, CHAIN_R0 + 3 * r + 1] * Rj[1, col]
                              + chain[i, CHAIN_R0 + 3 * r + 2] * Rj[2, col])
        pa = parent[i]
        for r in range(3):
            p0 = chain[i, CHAIN_P0 + r]
            if pa < 0:
                o[i, r] = p0
                for col in range(3):
                    R[i, r, col] = Rl[r, col]
            else:
                o[i, r] = o[pa, r] + (R[pa, r, 0] * chain[i, CHAIN_P0] + R[pa, r, 1] * chain[i, CHAIN_P0 + 1]
                                      + R[pa, r, 2] * chain[i, CHAIN_P0 + 2])
                for col in range(3):
                    R[i, r, col] = R[pa, r, 0] * Rl[0, col] + R[pa, r, 1] * Rl[1, col] + R[pa, r, 2] * Rl[2, col]
        zx = R[i, 0, 0] * ax + R[i, 0, 1] * ay + R[i, 0, 2] * az
        zy = R[i, 1, 0] * ax + R[i, 1, 1] * ay + R[i, 1, 2] * az
        zz = R[i, 2, 0] * ax + R[i, 2, 1] * ay + R[i, 2, 2] * az
        px, py, pz = o[i, 0], o[i, 1], o[i, 2]
        S[i, 0], S[i, 1], S[i, 2] = py * zz - pz * zy, pz * zx - px * zz, px * zy - py * zx
        S[i, 3], S[i, 4], S[i, 5] = zx, zy, zz
        for r in range(6):
            for s in range(3):
                V[i, r, s] = (V[pa, r, s] if pa >= 0 else 0.0) + S[i, r] * Y[s, i]
        # body i in world axes: centre of mass cw, rotational inertia Icw = R I_c Rᵀ
        m = chain[i, CHAIN_MASS]
        for r in range(3):
            cw[r] = o[i, r] + (R[i, r, 0] * chain[i, CHAIN_COM] + R[i, r, 1] * chain[i, CHAIN_COM + 1]
                               + R[i, r, 2] * chain[i, CHAIN_COM + 2])
        for r in range(3):
            for col in range(3):
                RI[r, col] = (R[i, r, 0] * chain[i, CHAIN_IC + col] + R[i, r, 1] * chain[i, CHAIN_IC + 3 + col]
                              + R[i, r, 2] * chain[i, CHAIN_IC + 6 + col])
        for r in range(3):
            for col in range(3):
                Icw[r, col] = RI[r, 0] * R[i, col, 0] + RI[r, 1] * R[i, col, 1] + RI[r, 2] * R[i, col, 2]
        for s in range(3):
            vx, vy, vz = V[i, 0, s], V[i, 1, s], V[i, 2, s]
            wx, wy, wz = V[i, 3, s], V[i, 4, s], V[i, 5, s]
            hx = m * (vx + (wy * cw[2] - wz * cw[1]))
            hy = m * (vy + (wz * cw[0] - wx * cw[2]))
            hz = m * (vz + (wx * cw[1] - wy * cw[0]))
            P[i, 0, s], P[i, 1, s], P[i, 2, s] = hx, hy, hz
            P[i, 3, s] = (cw[1] * hz - cw[2] * hy) + (Icw[0, 0] * wx + Icw[0, 1] * wy + Icw[0, 2] * wz)
            P[i, 4, s] = (cw[2] * hx - cw[0] * hz) + (Icw[1, 0] * wx + Icw[1, 1] * wy + Icw[1, 2] * wz)
            P[i, 5, s] = (cw[0] * hy - cw[1] * hx) + (Icw[2, 0] * wx + Icw[2, 1] * wy + Icw[2, 2] * wz)
    for i in range(n - 1, -1, -1):          # P_k = Σ over the subtree (children come after parents)
        pa = parent[i]
        if pa >= 0:
            for r in range(6):
                for s in range(3):
                    P[pa, r, s] += P[i, r, s]
    g = np.empty(n)
    for k in range(n):
        svx, svy, svz, swx, swy, swz = S[k, 0], S[k, 1], S[k, 2], S[k, 3], S[k, 4], S[k, 5]
        acc = 0.0
        for s in range(3):
            vx, vy, vz = V[k, 0, s], V[k, 1, s], V[k, 2, s]
            wx, wy, wz = V[k, 3, s], V[k, 4, s], V[k, 5, s]
            # X = S_k × V_k e_s = (ω_S × v + v_S × ω, ω_S × ω)
            xvx = (swy * vz - swz * vy) + (svy * wz - svz * wy)
            xvy = (swz * vx - swx * vz) + (svz * wx - svx * wz)
            xvz = (swx * vy - swy * vx) + (svx * wy - svy * wx)
            xwx = swy * wz - swz * wy
            xwy = swz * wx - swx * wz
            xwz = swx * wy - swy * wx
            for t in range(3):
                acc += Gs[s, t] * ((xvx * P[k, 0, t] + xvy * P[k, 1, t] + xvz * P[k, 2, t])
                                   + (xwx * P[k, 3, t] + xwy * P[k, 4, t] + xwz * P[k, 5, t]))
        g[k] = -2.0 * acc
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


@kernel(f'float64({_M}, {_M}, {_M}, float64[:], int64[:], {_M}, float64[:], boolean)')
def dci_gradient_into(J6, Y, Lam, q, parent, chain, grad, offdiag):
    """ψ of the DCI, and ∂ψ/∂q into the caller's ``grad`` (n), given J6, Y = J M⁻¹ and
    Λ at q, and the chain's constants (``inertia_derivative_contraction``):
    E = Λ − tr(Λ)/3 I, Eu = triu(E) (isotropy) or Eu = triu(Λ, 1) (``offdiag``:
    decoupling), ψ = ½ ‖Eu‖², G = Λ Eu Λ,
        ∂ψ/∂q_k = −⟨∂J_k, (G + Gᵀ) Y⟩ + ⟨G, Y ∂M_k Yᵀ⟩
    (both: ∂ψ = ⟨Eu, ∂Λ⟩, as tr Eu = 0 for the isotropy and diag Eu = 0 for the
    decoupling, and ∂Λ = −Λ ∂(J M⁻¹ Jᵀ) Λ)."""
    n = J6.shape[1]
    sigma = (Lam[0, 0] + Lam[1, 1] + Lam[2, 2]) / 3.0
    Eu = np.zeros((3, 3))
    psi2 = 0.0
    for i in range(3):
        for j in range(i, 3):
            if i == j:
                Eu[i, j] = 0.0 if offdiag else Lam[i, j] - sigma
            else:
                Eu[i, j] = Lam[i, j]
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
    gJ = contract_jacobian_derivatives(J6, H)
    gM = inertia_derivative_contraction(q, parent, chain, Y, G)
    for k in range(n):
        grad[k] = gM[k] - gJ[k]
    return 0.5 * psi2


@kernel(f'Tuple((float64, float64[::1]))({_M}, {_M}, {_M}, float64[:], int64[:], {_M}, boolean)')
def dci_gradient(J6, Y, Lam, q, parent, chain, offdiag):
    """(ψ, ∂ψ/∂q) of ``dci_gradient_into``, the gradient in a fresh array."""
    grad = np.empty(J6.shape[1])
    psi = dci_gradient_into(J6, Y, Lam, q, parent, chain, grad, offdiag)
    return psi, grad


# Entries of the `gains` array of `admittance_dci_step` (robot_impedance.control.admittance PARAMS).
# GAIN_DCI_OFFDIAG ≠ 0: the DCI of the off-diagonal terms (decoupling); GAIN_SPEED ≠ 0:
# eq. (14) on the tool speed ‖v‖ (one damping for every axis) instead of per axis.
GAIN_MASS, GAIN_BN, GAIN_K_DCI, GAIN_VARIABLE, GAIN_D, GAIN_A, GAIN_B, GAIN_D_MIN, GAIN_DCI_OFFDIAG, GAIN_SPEED = \
    range(10)
N_GAINS = 10


@kernel(f'float64[::1]({_M}, {_V}, {_M}, {_V}, {_V}, {_V}, {_V}, float64[:], int64[:], {_M})')
def admittance_dci_step(J6, a6, M, nle, dq, F, gains, q, parent, chain):
    """[τ | ψ | det | D_d] (n + 5) of an admittance tick that admits F with the DCI in
    the null space (robot_impedance.control.admittance, A1–A2), in one call: v = J q̇, Y = J M⁻¹,
    Λ and det(Y Jᵀ) of kernels.laws.admittance_terms (J = J6[:3]); the damping D_d,
    constant (D I) or eq. (14) per direction, max{a e^{−b|v_i|}, D_min} (or on the
    speed, max{a e^{−b‖v‖}, D_min} on every axis: GAIN_SPEED); ψ and ∇ψ of
    ``dci_gradient_into``; τ of kernels.laws.admittance_torque with
    τ_0 = −B_n q̇ − k_dci ∇ψ. a6 is the tool's classical acceleration at q̈ = 0
    (rows 0:3: J̇ q̇), ``gains`` the GAIN_* entries. When det is 0 or not finite
    (or a size does not fit: NaN) only det is written, the rest is not meaningful."""
    n = J6.shape[1]
    out = np.full(n + 5, np.nan)
    J = J6[:3]
    v, Y, Lam = np.empty(3), np.empty((3, n)), np.empty((3, 3))
    det = admittance_terms(J, M, dq, v, Y, Lam)
    out[n + 1] = det
    if not (det != 0.0 and math.isfinite(det)):
        return out
    damping = np.empty(3)
    speed = math.sqrt(v[0] * v[0] + v[1] * v[1] + v[2] * v[2])
    for i in range(3):
        if gains[GAIN_VARIABLE] != 0.0:
            d = gains[GAIN_A] * math.exp(-gains[GAIN_B] * (speed if gains[GAIN_SPEED] != 0.0 else abs(v[i])))
            damping[i] = d if (d >= gains[GAIN_D_MIN] or d != d) else gains[GAIN_D_MIN]   # np.maximum
        else:
            damping[i] = gains[GAIN_D]
        out[n + 2 + i] = damping[i]
    grad = np.empty(n)
    out[n] = dci_gradient_into(J6, Y, Lam, q, parent, chain, grad, gains[GAIN_DCI_OFFDIAG] != 0.0)
    tau = admittance_torque(J, Y, Lam, a6[:3], nle, dq, v, F, damping, gains[GAIN_MASS], False, F, F, 0.0, 0.0,
                            gains[GAIN_BN], grad, -gains[GAIN_K_DCI])
    out[:n] = tau
    return out

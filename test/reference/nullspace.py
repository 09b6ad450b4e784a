"""Numpy references of the seed-2 law's null space and Cartesian compliance (seed 2,
eqs. 3-6, 14-16), which production computes in the compiled kernels.nullspace only:
the rotation logarithm and the law's torque with its null-space terms (the cofactor
null basis Z of the pose Jacobian, N = Z M / (Z M Zᵀ), v_N = N q̇). The tests compare
the kernels and the law with these, to round-off.
"""
from __future__ import annotations

import math

import numpy as np

__all__ = ['log3', 'cofactor_null', 'cartesian_compliance', 'pose_reference']


def cofactor_null(J):
    """The null vector of a 6 × 7 Jacobian by cofactors, z_j = (-1)^j det J without column j (not normalised)."""
    idx = [[k for k in range(7) if k != j] for j in range(7)]
    return np.array([(-1) ** j * np.linalg.det(J[:, idx[j]]) for j in range(7)])


def log3(R):
    """The rotation vector of R (the logarithm of SO(3)), with its branches near 0 and near π."""
    c = 0.5 * (np.trace(R) - 1.0)
    th = math.acos(min(1.0, max(-1.0, c)))
    v = 0.5 * np.array((R[2, 1] - R[1, 2], R[0, 2] - R[2, 0], R[1, 0] - R[0, 1]))
    if th < 1e-6:
        return v
    if math.pi - th > 1e-4:
        return th / math.sin(th) * v
    Bs = 0.5 * (R + np.eye(3))
    k = int(np.argmax(np.diag(Bs)))
    axis = Bs[:, k] / math.sqrt(max(Bs[k, k], 1e-300))
    axis /= np.linalg.norm(axis)
    return th * (axis if axis @ v >= 0 else -axis)


def cartesian_compliance(dyn, frame, p_D, R_D, v_D, w_D, q, dq, q_D, K6, D6, decouple, k_n, d_n, delta):
    """CartesianNullspaceCompliance.nominal / compute in numpy, at the sampled reference
    (p_D, R_D, v_D, w_D, q_D). Returns (τ, pose error e, Z, N, m_N, v_N, Δq)."""
    J = dyn.frame_jacobian(frame, 'pose')
    p, R = dyn.frame_pose(frame)
    e = np.concatenate((p_D - p, log3(R_D @ R.T)))
    F = K6 * e + D6 * (np.concatenate((v_D, w_D)) - J @ dq)
    if decouple:
        JMinv = J @ dyn.mass_inverse()
        F += np.linalg.inv(JMinv @ J.T) @ (JMinv @ dyn.coriolis() - dyn.frame_jdot_qdot(frame, 'pose'))
    tau = J.T @ F + dyn.gravity()
    z = cofactor_null(J)
    Z = (z / np.linalg.norm(z))[None, :]
    ZM = Z @ dyn.mass()
    m_n = float(ZM[0] @ Z[0])
    N = ZM / m_n
    v_N = float(N[0] @ dq)
    dq_err = q_D - q
    zdq = float(Z[0] @ dq_err)
    tau = tau + (k_n * zdq - d_n * v_N) * N[0]
    if delta is not None:
        tau = tau + (delta[0] * zdq - delta[1] * v_N) * N[0]
    return tau, e, Z, N, m_n, v_N, dq_err


def pose_reference(tr, t, Q):
    """PoseTrajectory's reference at t in numpy: (p_D, R_D, v_D, w_D) by the quintic
    blend s(τ) = τ³ (10 - 15 τ + 6 τ²) of each segment (held at the ends), and q_D
    interpolated between the rows of Q with the same s. ``tr`` gives the waypoints
    and its per-segment increments (_dp, _w, _Rw)."""
    from robot_impedance.control.laws import _exp3

    n_wp = len(tr.t)
    if t <= tr.t[0] or n_wp == 1:
        return (tr.p[0], tr.R[0], np.zeros(3), np.zeros(3)), Q[0]
    if t >= tr.t[-1]:
        return (tr.p[-1], tr.R[-1], np.zeros(3), np.zeros(3)), Q[-1]
    i = int(np.searchsorted(tr.t, t, side='right') - 1)
    T = float(tr.t[i + 1] - tr.t[i])
    tau = (t - float(tr.t[i])) / T
    s = tau ** 3 * (10 - 15 * tau + 6 * tau ** 2)
    ds = 30 * tau ** 2 * (1 - tau) ** 2 / T
    ref = (tr.p[i] + s * tr._dp[i], tr.R[i] @ _exp3(s * tr._w[i]), ds * tr._dp[i], ds * tr._Rw[i])
    return ref, Q[i] + s * (Q[i + 1] - Q[i])

"""Kernels of Park's null-space decomposition (seed 2, eqs. 3-6, 15, 25) and of the
seed-2 law's tick (eq. 14 with the null-space compliance, robot_impedance.control.laws).

Compiled forms of numpy code in robot_impedance.control.nullspace and laws (references in
test/reference/nullspace.py, compared in test/unit/test_kernels_scbf.py): the cofactor
basis of N(J) for r = 1 (nullspace.null_basis), the projector terms N, v_N, M_N for r = 1
(nullspace._projector_terms), the rotation log (nullspace._log3) and the whole torque of CartesianNullspaceCompliance.
Conventions as there: world axes, [m, rad, s, Nm].
"""
from __future__ import annotations

import math

import numpy as np
from numba import types as nt

from robot_impedance.kernels import kernel
from robot_impedance.kernels._linalg import cholesky_lower, solve_rows

__all__ = ['cofactor_null', 'projector_r1', 'checked_projector_r1', 'log3', 'exp3', 'pose_reference', 'cartesian_tick',
           'cartesian_law_tick',
           'LAW_OK', 'LAW_BAD_TIME', 'LAW_SINGULAR', 'LAW_NOT_PD', 'LAW_RANK_CHECK',
           'LAW_BAD_INPUT']

# Inputs read-only (accepts Dynamics' frozen arrays), outputs writable; layout 'A'.
R1, R2, R3 = (nt.Array(nt.float64, d, 'A', readonly=True) for d in (1, 2, 3))
W1, W2 = nt.float64[:], nt.float64[:, :]
C1 = nt.float64[::1]  # a contiguous output (sliced into reshaped rows)
f8, b1 = nt.float64, nt.boolean


@kernel(f8(W2))
def _det_inplace(A):
    """det(A) by LU with partial pivoting (as LAPACK getrf), destroying A."""
    k = A.shape[0]
    det = 1.0
    for c in range(k):
        p = c
        big = abs(A[c, c])
        for i in range(c + 1, k):
            if abs(A[i, c]) > big:
                big = abs(A[i, c])
                p = i
        if big == 0.0:
            return 0.0
        if p != c:
            for j in range(k):
                A[c, j], A[p, j] = A[p, j], A[c, j]
            det = -det
        piv = A[c, c]
        det *= piv
        for i in range(c + 1, k):
            f = A[i, c] / piv
            if f != 0.0:
                for j in range(c + 1, k):
                    A[i, j] -= f * A[c, j]
    return det


@kernel(nt.Tuple((f8, f8))(R2, W1))
def cofactor_null(J, z):
    """Unit null vector of J (m, n), m = n - 1 (nullspace.null_basis, r = 1).

    z_j = (-1)^j det(J without column j) (the generalised cross product of the rows of
    J: J z = 0, ‖z‖ = sqrt(det(J Jᵀ)), sign such that det([zᵀ; J]) > 0), written
    normalised into z (n,). Returns (‖z‖ before normalising, ‖J‖_F²) for the caller's
    rank test (‖z‖ = Π σ_i).
    """
    m, n = J.shape
    fro2 = 0.0
    for i in range(m):
        for j in range(n):
            fro2 += J[i, j] * J[i, j]
    A = np.empty((m, m))
    zz = 0.0
    for j in range(n):
        for i in range(m):
            c = 0
            for k in range(n):
                if k != j:
                    A[i, c] = J[i, k]
                    c += 1
        d = _det_inplace(A)
        zj = d if j % 2 == 0 else -d
        z[j] = zj
        zz += zj * zj
    zn = math.sqrt(zz)
    for j in range(n):
        z[j] = z[j] / zn
    return zn, fro2


@kernel(nt.Tuple((f8, f8))(R2, R2, R1, W2))
def projector_r1(Z, M, dq, N):
    """Park's terms for r = 1 (eq. 6 with W = M; nullspace._projector_terms):
    N = Z M / (Z M Zᵀ) (1, n) written into N; returns (M_N = Z M Zᵀ [kg m²], v_N = N q̇)."""
    n = M.shape[0]
    m_n = 0.0
    for k in range(n):
        acc = 0.0
        for j in range(n):
            acc += Z[0, j] * M[j, k]
        N[0, k] = acc
        m_n += acc * Z[0, k]
    v = 0.0
    for k in range(n):
        N[0, k] = N[0, k] / m_n
        v += N[0, k] * dq[k]
    return m_n, v


@kernel(nt.void(R2, W1))
def log3(R, w):
    """Rotation vector w (‖w‖ = angle ∈ [0, π]) with exp([w]x) = R (nullspace._log3)."""
    c = 0.5 * ((R[0, 0] + R[1, 1] + R[2, 2]) - 1.0)
    theta = math.acos(min(1.0, max(-1.0, c)))
    v0 = 0.5 * (R[2, 1] - R[1, 2])  # sin θ · axis
    v1 = 0.5 * (R[0, 2] - R[2, 0])
    v2 = 0.5 * (R[1, 0] - R[0, 1])
    if theta < 1e-6:
        w[0], w[1], w[2] = v0, v1, v2  # sin θ ≈ θ
        return
    if math.pi - theta > 1e-4:
        f = theta / math.sin(theta)
        w[0], w[1], w[2] = f * v0, f * v1, f * v2
        return
    # Near π: axis from the symmetric part B = (R + I)/2, sign from v.
    k = 0
    bk = 0.5 * (R[0, 0] + 1.0)
    for i in range(1, 3):
        bi = 0.5 * (R[i, i] + 1.0)
        if bi > bk:
            k, bk = i, bi
    s = math.sqrt(max(bk, 1e-300))
    a = np.empty(3)
    for i in range(3):
        a[i] = 0.5 * (R[i, k] + (1.0 if i == k else 0.0)) / s
    an = math.sqrt(a[0] * a[0] + a[1] * a[1] + a[2] * a[2])
    a0, a1, a2 = a[0] / an, a[1] / an, a[2] / an
    if a0 * v0 + a1 * v1 + a2 * v2 < 0:
        a0, a1, a2 = -a0, -a1, -a2
    w[0], w[1], w[2] = theta * a0, theta * a1, theta * a2


@kernel(nt.void(f8, f8, f8, W2))
def exp3(x, y, z, R):
    """Rodrigues (laws._exp3): R = exp([w]x) = I + sin θ/θ K + (1 − cos θ)/θ² K², K = [w]x,
    w = (x, y, z); K² = w wᵀ − θ² I."""
    th = math.sqrt(x * x + y * y + z * z)
    if th < 1e-12:
        a, b = 1.0, 0.0
    else:
        a, b = math.sin(th) / th, (1.0 - math.cos(th)) / (th * th)
    xx, yy, zz, xy, xz, yz = x * x, y * y, z * z, x * y, x * z, y * z
    R[0, 0], R[0, 1], R[0, 2] = 1.0 - b * (yy + zz), b * xy - a * z, b * xz + a * y
    R[1, 0], R[1, 1], R[1, 2] = b * xy + a * z, 1.0 - b * (xx + zz), b * yz - a * x
    R[2, 0], R[2, 1], R[2, 2] = b * xz - a * y, b * yz + a * x, 1.0 - b * (xx + yy)


@kernel(b1(f8, R1, R2, R3, R2, R2, R2, R2, W1, W2, W1, W1, W1))
def pose_reference(t, T, P, Rs, DP, Wb, RW, Q, p, R, v, w, qD):
    """The reference of laws_seed2.PoseTrajectory.sample and CartesianNullspaceCompliance.q_D
    at time t: minimum-jerk s(τ) = 10τ³ − 15τ⁴ + 6τ⁵ on the segment [T_i, T_i+1) holding t,
    p = P_i + s ΔP_i, R = R_i exp(s w_i) (w_i = log(R_iᵀ R_i+1), body axes), v = ṡ ΔP_i,
    ω = ṡ R_i w_i, q_D = Q_i + s (Q_i+1 − Q_i); the first waypoint before T_0 (or with
    one waypoint), the last after the end, at rest. Q may have no rows (no q_D).
    Writes p, R, v, w (3,), (3, 3), (3,), (3,) and qD (n,). False for a NaN t (nothing
    written)."""
    k = T.shape[0]
    has_q = Q.shape[0] == k
    if t <= T[0] or k == 1 or t >= T[k - 1]:
        i = 0 if (t <= T[0] or k == 1) else k - 1
        for a in range(3):
            p[a] = P[i, a]
            v[a] = 0.0
            w[a] = 0.0
            for b in range(3):
                R[a, b] = Rs[i, a, b]
        if has_q:
            for j in range(qD.shape[0]):
                qD[j] = Q[i, j]
        return True
    i = -1
    for c in range(k - 1):
        if T[c] <= t < T[c + 1]:
            i = c
            break
    if i < 0:
        return False  # t is NaN
    Ti = T[i + 1] - T[i]
    tau = (t - T[i]) / Ti
    s = tau ** 3 * (10 - 15 * tau + 6 * tau ** 2)
    ds = 30 * tau ** 2 * (1 - tau) ** 2 / Ti
    E = np.empty((3, 3))
    exp3(s * Wb[i, 0], s * Wb[i, 1], s * Wb[i, 2], E)
    for a in range(3):
        p[a] = P[i, a] + s * DP[i, a]
        v[a] = ds * DP[i, a]
        w[a] = ds * RW[i, a]
        for b in range(3):
            R[a, b] = Rs[i, a, 0] * E[0, b] + Rs[i, a, 1] * E[1, b] + Rs[i, a, 2] * E[2, b]
    if has_q:
        for j in range(qD.shape[0]):
            qD[j] = Q[i, j] + s * (Q[i + 1, j] - Q[i, j])
    return True


@kernel(b1(R2, R2, R1, R1, R1, R1, R2, R1, R2, R1, R1, R1, R1, R1, b1, W1, W1))
def _task_torque(J, JMinv, cor, jdq, g, p, R, p_D, R_D, v_D, w_D, dq, K6, D6, decouple, tau, e):
    """The task part of the seed-2 tick (eq. 14 with the decoupling): writes
    e = [p_D − p; log(R_D Rᵀ)] and tau = Jᵀ F + g with F = K e + D (ξ̇_D − J q̇)
    [+ Λ (J M⁻¹ C q̇ − J̇ q̇), Λ = (J M⁻¹ Jᵀ)⁻¹, if decouple; JMinv = J M⁻¹ (6, n)].
    False when J M⁻¹ Jᵀ is exactly singular (LU pivot 0; tau then without Λ (...))."""
    n = J.shape[1]
    # Pose error: e = [p_D − p; log3(R_D Rᵀ)].
    RDRt = np.empty((3, 3))
    for i in range(3):
        for j in range(3):
            RDRt[i, j] = R_D[i, 0] * R[j, 0] + R_D[i, 1] * R[j, 1] + R_D[i, 2] * R[j, 2]
    w = np.empty(3)
    log3(RDRt, w)
    for i in range(3):
        e[i] = p_D[i] - p[i]
        e[3 + i] = w[i]
    # F = K e + D (ξ̇_D − J q̇)
    F = np.empty(6)
    for i in range(6):
        Jdq = 0.0
        for j in range(n):
            Jdq += J[i, j] * dq[j]
        xd = v_D[i] if i < 3 else w_D[i - 3]
        F[i] = K6[i] * e[i] + D6[i] * (xd - Jdq)
    ok = True
    if decouple:
        # F += Λ (J M⁻¹ C q̇ − J̇ q̇): solve (J M⁻¹ Jᵀ) x = J M⁻¹ C q̇ − J̇ q̇ (LU, partial pivoting).
        A = np.empty((6, 6))
        b = np.empty(6)
        for i in range(6):
            for k in range(6):
                acc = 0.0
                for j in range(n):
                    acc += JMinv[i, j] * J[k, j]
                A[i, k] = acc
            acc = 0.0
            for j in range(n):
                acc += JMinv[i, j] * cor[j]
            b[i] = acc - jdq[i]
        for c in range(6):
            pr = c
            big = abs(A[c, c])
            for i in range(c + 1, 6):
                if abs(A[i, c]) > big:
                    big = abs(A[i, c])
                    pr = i
            if big == 0.0:
                ok = False
                break
            if pr != c:
                for j in range(6):
                    A[c, j], A[pr, j] = A[pr, j], A[c, j]
                b[c], b[pr] = b[pr], b[c]
            for i in range(c + 1, 6):
                f = A[i, c] / A[c, c]
                for j in range(c + 1, 6):
                    A[i, j] -= f * A[c, j]
                b[i] -= f * b[c]
        if ok:
            for i in range(5, -1, -1):
                acc = b[i]
                for j in range(i + 1, 6):
                    acc -= A[i, j] * b[j]
                b[i] = acc / A[i, i]
            for i in range(6):
                F[i] += b[i]
    # τ = Jᵀ F + g
    for j in range(n):
        acc = 0.0
        for i in range(6):
            acc += J[i, j] * F[i]
        tau[j] = acc + g[j]
    return ok


@kernel(nt.Tuple((f8, f8, f8, f8))(R2, R2, R1, R1, R1, f8, f8, f8, f8, W1, W2, W2, W1))
def _nullspace_part(J, M, dq, q, q_D, k_n, d_n, dk, dd, tau, Z, N, dq_err):
    """The null-space part (eqs. 5, 6, 15, 25), r = 1: Z the unit cofactor null vector
    of J, N = Z M / (Z M Zᵀ), v_N = N q̇, Δq = q_D − q (written into Z, N (1, n),
    dq_err); tau += Nᵀ (k_n Z Δq − d_n v_N) + Nᵀ (Δk_n Z Δq − Δd_n v_N).
    Returns (‖z‖, ‖J‖_F², M_N, v_N)."""
    n = J.shape[1]
    z = Z[0]
    zn, fro2 = cofactor_null(J, z)
    m_n, v = projector_r1(Z, M, dq, N)
    zdq = 0.0
    for j in range(n):
        dq_err[j] = q_D[j] - q[j]
        zdq += Z[0, j] * dq_err[j]
    s1 = k_n * zdq - d_n * v
    s2 = dk * zdq - dd * v
    for j in range(n):
        tau[j] += s1 * N[0, j]
    if dk != 0.0 or dd != 0.0:
        for j in range(n):
            tau[j] += s2 * N[0, j]
    return zn, fro2, m_n, v


@kernel(nt.Tuple((f8, f8, f8, f8, b1))(
    R2, R2, R1, R1, R2, R1, R1, R2, R1, R2, R1, R1, R1, R1, R1, R1, R1, b1, f8, f8, f8, f8,
    W1, W1, W2, W2, W1))
def cartesian_tick(J, Minv, cor, jdq, M, g, p, R, p_D, R_D, v_D, w_D, dq, q, q_D, K6, D6, decouple,
                   k_n, d_n, dk, dd, tau, e, Z, N, dq_err):
    """One tick of CartesianNullspaceCompliance (seed 2, eqs. 14, 8, 15, 25), r = 1:

        e   = [p_D − p; log(R_D Rᵀ)]                            (pose error, world axes)
        F   = K e + D (ξ̇_D − J q̇)  [+ Λ (J M⁻¹ C q̇ − J̇ q̇), Λ = (J M⁻¹ Jᵀ)⁻¹, if decouple]
        τ   = Jᵀ F + g + Nᵀ (k_n Z Δq − d_n v_N) + Nᵀ (Δk_n Z Δq − Δd_n v_N)
    with Z the unit cofactor null vector of J (eq. 5), N = Z M / (Z M Zᵀ), v_N = N q̇
    (eq. 6, W = M), Δq = q_D − q; dk = dd = 0 for no delta.

    J (6, n) pose Jacobian, M⁻¹, C q̇, J̇ q̇ (6,), M, g(q); p, R the tool pose; p_D, R_D,
    v_D, w_D the reference; K6, D6 the diagonals of K, D. Writes tau (n,), e (6,),
    Z (1, n), N (1, n), dq_err (n,). Returns (‖z‖, ‖J‖_F², M_N, v_N, Λ⁻¹ non-singular);
    the caller applies null_basis' rank test with the first two.
    (`cartesian_law_tick` is the law's per-tick form: reference, M⁻¹ and C q̇ inside.)
    """
    n = J.shape[1]
    JMinv = np.empty((6, n))
    if decouple:
        for i in range(6):
            for k in range(n):
                acc = 0.0
                for j in range(n):
                    acc += J[i, j] * Minv[j, k]
                JMinv[i, k] = acc
    ok = _task_torque(J, JMinv, cor, jdq, g, p, R, p_D, R_D, v_D, w_D, dq, K6, D6, decouple, tau, e)
    zn, fro2, m_n, v = _nullspace_part(J, M, dq, q, q_D, k_n, d_n, dk, dd, tau, Z, N, dq_err)
    return zn, fro2, m_n, v, ok


# Return codes of cartesian_law_tick.
LAW_OK = 0
LAW_BAD_TIME = 1       # the reference time is NaN (pose_reference wrote nothing)
LAW_SINGULAR = 2       # J M⁻¹ Jᵀ exactly singular (LU pivot 0)
LAW_NOT_PD = 3         # M not numerically positive definite (Cholesky pivot ≤ 0 or NaN)
LAW_RANK_CHECK = 4     # out written, but ‖z‖ / ‖J‖_F^m is below cond_tol (or J is not finite): the
# caller's exact tests (nullspace._check_r1) decide
LAW_BAD_INPUT = 5      # inconsistent sizes (nothing read past them, nothing written)


@kernel(nt.Tuple((f8, f8, f8, f8, nt.int64))(
    f8, R1, R2, R3, R2, R2, R2, R2, R2, R1, R1, R2, R2, R1, R1, R1, R1, R1, b1, f8, f8, f8, f8, f8, C1))
def cartesian_law_tick(t, T, P, Rs, DP, Wb, RW, Q, J, jdq, p, R, M, nle, g, q, dq, KD, decouple, k_n, d_n, dk, dd,
                       cond_tol, out):
    """CartesianNullspaceCompliance's whole tick (seed 2, eqs. 14, 8, 15, 16, 25), r = 1,
    from the model's raw terms: the reference at t (`pose_reference` of the trajectory
    arrays T, P, Rs, DP, Wb, RW and the waypoints' q_D rows Q), then `cartesian_tick`'s
    torque with J M⁻¹ = (M⁻¹ Jᵀ)ᵀ from a Cholesky solve with M (M = L Lᵀ; no M⁻¹ formed)
    and C q̇ = h − g.

    J (6, n), J̇ q̇ (6,), p, R the tool pose; M, h = nle, g, q, q̇ of the state; KD = [K6 | D6]
    (12,). Writes out = [τ (n) | e (6) | Z (n) | N (n) | Δq (n)] (4n + 6, contiguous).
    Returns (‖z‖, ‖J‖_F², M_N, v_N, code): LAW_OK, or LAW_BAD_TIME / LAW_SINGULAR /
    LAW_NOT_PD / LAW_BAD_INPUT, for which the caller's numpy-side path decides (raises as before), or
    LAW_RANK_CHECK when null_basis' quick rank test (‖J‖_F > 0 and ‖z‖ ≥ cond_tol ‖J‖_F^m,
    ‖z‖ = Π σ_i, nullspace._check_r1) does not pass: the caller's exact tests decide.
    """
    n = J.shape[1]
    if not (J.shape[0] == 6 and jdq.shape[0] == 6 and p.shape[0] == 3 and R.shape[0] == 3 and R.shape[1] == 3
            and M.shape[0] == n and M.shape[1] == n and nle.shape[0] == n and g.shape[0] == n and q.shape[0] == n
            and dq.shape[0] == n and KD.shape[0] == 12 and out.shape[0] == 4 * n + 6 and Q.shape[1] == n
            and Q.shape[0] == T.shape[0] and T.shape[0] >= 1):
        return 0.0, 0.0, 0.0, 0.0, LAW_BAD_INPUT
    p_D = np.empty(3)
    R_D = np.empty((3, 3))
    v_D = np.empty(3)
    w_D = np.empty(3)
    q_D = np.empty(n)
    if not pose_reference(t, T, P, Rs, DP, Wb, RW, Q, p_D, R_D, v_D, w_D, q_D):
        return 0.0, 0.0, 0.0, 0.0, LAW_BAD_TIME
    cor = np.empty(n)
    for j in range(n):
        cor[j] = nle[j] - g[j]
    JMinv = np.empty((6, n))
    if decouple:
        # M = L Lᵀ (Cholesky), then each row of J M⁻¹ by two triangular solves.
        Lc = np.zeros((n, n))
        if not cholesky_lower(M, Lc):
            return 0.0, 0.0, 0.0, 0.0, LAW_NOT_PD
        solve_rows(Lc, J[:6], JMinv)
    tau = out[:n]
    ok = _task_torque(J, JMinv, cor, jdq, g, p, R, p_D, R_D, v_D, w_D, dq, KD[:6], KD[6:], decouple, tau,
                      out[n:n + 6])
    Z = out[n + 6:2 * n + 6].reshape((1, n))
    N = out[2 * n + 6:3 * n + 6].reshape((1, n))
    zn, fro2, m_n, v = _nullspace_part(J, M, dq, q, q_D, k_n, d_n, dk, dd, tau, Z, N, out[3 * n + 6:])
    if not ok:
        return zn, fro2, m_n, v, LAW_SINGULAR
    fro = math.sqrt(fro2)
    if not (math.isfinite(fro2) and fro > 0.0 and zn >= cond_tol * fro ** J.shape[0]):
        return zn, fro2, m_n, v, LAW_RANK_CHECK
    return zn, fro2, m_n, v, LAW_OK


@kernel(nt.Tuple((f8, f8, f8, f8, f8))(R2, R2, R2, R1, W2))
def checked_projector_r1(M, J, Z, dq, N):
    """nullspace.null_projector_terms for r = 1 in one call: its argument checks'
    quantities max |J Zᵀ|, max |J| and z·z (Z = [z], (1, n)), and `projector_r1`'s
    N = Z M / (Z M Zᵀ) (into N) and M_N, v_N. Returns (max|J Zᵀ|, max|J|, z·z, M_N, v_N);
    NaN entries make the maxima NaN (the caller's tests then fail, as numpy's)."""
    m, n = J.shape
    jz = 0.0
    jmax = 0.0
    for i in range(m):
        acc = 0.0
        for j in range(n):
            a = J[i, j]
            acc += a * Z[0, j]
            aa = abs(a)
            if aa > jmax or aa != aa:  # a NaN sticks (later comparisons with it are false)
                jmax = aa
        a = abs(acc)
        if a > jz or a != a:
            jz = a
    zz = 0.0
    for j in range(n):
        zz += Z[0, j] * Z[0, j]
    m_n, v = projector_r1(Z, M, dq, N)
    return jz, jmax, zz, m_n, v

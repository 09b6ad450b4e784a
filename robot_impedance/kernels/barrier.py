"""Kernels of the SCBF supervisor's barrier rows (seed 2, eqs. 31-34): the link frames'
kinematics of a revolute chain, capsule distances, h_i and the rows in z of every link,
and the predictive mode's row margins (P3)-(P5).

Compiled forms of robot_impedance.safety.barrier's numpy code (the numpy form of the
rows (32)-(34) is the tests' reference, test/reference/scbf.py); same formulas, same
order of the floating-point operations where it matters (sums of 2 or 3 terms), so the
results agree to round-off (~1e-15 relative). World frame = robot base, [m, s, rad, Nm].
"""
from __future__ import annotations

import math

import numpy as np
from numba import types as nt

from robot_impedance.kernels import kernel
from robot_impedance.kernels._linalg import axis_rotation

# Input arrays are typed read-only (so that Dynamics' and NullSpaceTerms' frozen arrays
# are accepted without a copy; writable arrays convert to them), outputs writable;
# layout 'A' throughout (see robot_impedance.kernels).
R1, R2, R3 = (nt.Array(nt.float64, d, 'A', readonly=True) for d in (1, 2, 3))
B1 = nt.Array(nt.boolean, 1, 'A', readonly=True)
W1, W2 = nt.float64[:], nt.float64[:, :]
I1 = nt.Array(nt.int64, 1, 'A', readonly=True)
I64W = nt.int64[:]
f8, b1 = nt.float64, nt.boolean

__all__ = ['chain_frames', 'closest_point', 'barrier_rows', 'chain_barrier_rows', 'row_margins', 'ROW_ACTIVE',
           'ROW_MONITOR', 'ROW_FAR', 'ROW_NO_AUTHORITY']

_TINY_DIST = 1e-9  # [m] as safety.barrier._TINY_DIST: below it the head centre is on the segment

# barrier_rows' rowstate per link: why its row is (not) in the QP.
ROW_ACTIVE = 0        # in the QP
ROW_MONITOR = 1       # monitored only (parameter): 0 ≤ 1
ROW_FAR = 2           # beyond the activation distance: 0 ≤ 1 (cannot make the QP infeasible)
ROW_NO_AUTHORITY = 3  # Δk_n, Δd_n cannot move it (‖A'_BF‖ ≤ auth_min ‖A_BF‖ ‖B‖): 0 ≤ 1, reported


@kernel(nt.void(R1, R1, I1, R3, R2, I1, I1, R3, nt.float64[:, :, :], nt.float64[:, :, :], W2))
def chain_frames(q, dq, parents, jplace, axes, qidx, fjoint, fplace, Hf, J6, a6):
    """Poses, pose Jacobians and accelerations at q̈ = 0 of L frames of a chain of
    revolute joints: the values of `Dynamics.frames_kinematics` (Pinocchio's oMf,
    getFrameJacobian and getFrameClassicalAcceleration, LOCAL_WORLD_ALIGNED), from
    the model's constants, without its ~24 Python-level Pinocchio calls.

    Joint i ≥ 1 (0 is the universe): parent parents[i], placement jplace[i] (4, 4) in
    its parent's frame, unit axis axes[i] (its own frame), coordinate q[qidx[i]]
    (nq = nv = 1). Frame l: on joint fjoint[l] with placement fplace[l] (4, 4).
    World quantities per joint, recursively from the base at rest:
        R_i = R_p P_i Rot(a_i, q_i), o_i = o_p + R_p t_i, â_i = R_i a_i (world axis)
        ω_i = ω_p + â_i q̇_i,   α_i = α_p + ω_p × â_i q̇_i
        ä_i = ä_p + α_p × (o_i − o_p) + ω_p × (ω_p × (o_i − o_p))   (o_i is fixed on the parent)
    Frame l on joint i at o = o_i + R_i t_l, r = o − o_i: Hf = [R_i R_l, o], J6 columns
    [â_j × (o − o_j); â_j] for the joints j supporting i (others 0), a6 = [ä_i + α_i × r
    + ω_i × (ω_i × r); α_i] (classical: the point's acceleration at q̈ = 0).
    Writes Hf (L, 4, 4), J6 (L, 6, n), a6 (L, 6).
    """
    nj = parents.shape[0]
    n = q.shape[0]
    oR = np.zeros((nj, 3, 3))
    op = np.zeros((nj, 3))
    aw = np.zeros((nj, 3))
    w = np.zeros((nj, 3))
    al = np.zeros((nj, 3))
    ac = np.zeros((nj, 3))
    for k in range(3):
        oR[0, k, k] = 1.0
    Rp = np.empty((3, 3))
    Rj = np.empty((3, 3))
    for i in range(1, nj):
        p = parents[i]
        # R_p P_i and o_i
        for a in range(3):
            for b in range(3):
                Rp[a, b] = oR[p, a, 0] * jplace[i, 0, b] + oR[p, a, 1] * jplace[i, 1, b] + oR[p, a, 2] * jplace[i, 2, b]
            op[i, a] = op[p, a] + (oR[p, a, 0] * jplace[i, 0, 3] + oR[p, a, 1] * jplace[i, 1, 3]
                                   + oR[p, a, 2] * jplace[i, 2, 3])
        # Rot(a, q) by Rodrigues: I + sin q K + (1 − cos q) K²
        x, y, z = axes[i, 0], axes[i, 1], axes[i, 2]
        axis_rotation(x, y, z, q[qidx[i]], Rj)
        for a in range(3):
            for b in range(3):
                oR[i, a, b] = Rp[a, 0] * Rj[0, b] + Rp[a, 1] * Rj[1, b] + Rp[a, 2] * Rj[2, b]
            aw[i, a] = Rp[a, 0] * x + Rp[a, 1] * y + Rp[a, 2] * z  # Rot(a, q) a = a
        qd = dq[qidx[i]]
        r0, r1, r2 = op[i, 0] - op[p, 0], op[i, 1] - op[p, 1], op[i, 2] - op[p, 2]
        w0, w1, w2 = w[p, 0], w[p, 1], w[p, 2]
        g0, g1, g2 = aw[i, 0] * qd, aw[i, 1] * qd, aw[i, 2] * qd
        w[i, 0], w[i, 1], w[i, 2] = w0 + g0, w1 + g1, w2 + g2
        al[i, 0] = al[p, 0] + (w1 * g2 - w2 * g1)
        al[i, 1] = al[p, 1] + (w2 * g0 - w0 * g2)
        al[i, 2] = al[p, 2] + (w0 * g1 - w1 * g0)
        x0, x1, x2 = w1 * r2 - w2 * r1, w2 * r0 - w0 * r2, w0 * r1 - w1 * r0  # ω_p × r
        b0, b1_, b2 = al[p, 0], al[p, 1], al[p, 2]
        ac[i, 0] = ac[p, 0] + (b1_ * r2 - b2 * r1) + (w1 * x2 - w2 * x1)
        ac[i, 1] = ac[p, 1] + (b2 * r0 - b0 * r2) + (w2 * x0 - w0 * x2)
        ac[i, 2] = ac[p, 2] + (b0 * r1 - b1_ * r0) + (w0 * x1 - w1 * x0)
    L = fjoint.shape[0]
    for l in range(L):
        i = fjoint[l]
        for a in range(3):
            for b in range(3):
                Hf[l, a, b] = (oR[i, a, 0] * fplace[l, 0, b] + oR[i, a, 1] * fplace[l, 1, b]
                               + oR[i, a, 2] * fplace[l, 2, b])
            Hf[l, a, 3] = op[i, a] + (oR[i, a, 0] * fplace[l, 0, 3] + oR[i, a, 1] * fplace[l, 1, 3]
                                      + oR[i, a, 2] * fplace[l, 2, 3])
            Hf[l, 3, a] = 0.0
        Hf[l, 3, 3] = 1.0
        o0, o1, o2 = Hf[l, 0, 3], Hf[l, 1, 3], Hf[l, 2, 3]
        r0, r1, r2 = o0 - op[i, 0], o1 - op[i, 1], o2 - op[i, 2]
        w0, w1, w2 = w[i, 0], w[i, 1], w[i, 2]
        b0, b1_, b2 = al[i, 0], al[i, 1], al[i, 2]
        x0, x1, x2 = w1 * r2 - w2 * r1, w2 * r0 - w0 * r2, w0 * r1 - w1 * r0
        a6[l, 0] = ac[i, 0] + (b1_ * r2 - b2 * r1) + (w1 * x2 - w2 * x1)
        a6[l, 1] = ac[i, 1] + (b2 * r0 - b0 * r2) + (w2 * x0 - w0 * x2)
        a6[l, 2] = ac[i, 2] + (b0 * r1 - b1_ * r0) + (w0 * x1 - w1 * x0)
        a6[l, 3], a6[l, 4], a6[l, 5] = b0, b1_, b2
        for k in range(6):
            for c in range(n):
                J6[l, k, c] = 0.0
        j = i
        while j > 0:
            c = qidx[j]
            e0, e1, e2 = aw[j, 0], aw[j, 1], aw[j, 2]
            d0, d1, d2 = o0 - op[j, 0], o1 - op[j, 1], o2 - op[j, 2]
            J6[l, 0, c] = e1 * d2 - e2 * d1
            J6[l, 1, c] = e2 * d0 - e0 * d2
            J6[l, 2, c] = e0 * d1 - e1 * d0
            J6[l, 3, c], J6[l, 4, c], J6[l, 5, c] = e0, e1, e2
            j = parents[j]


@kernel(nt.UniTuple(f8, 12)(R3, R3, nt.int64, R1))
def closest_point(Hf, P, l, p_o):
    """The closest point ρ of link l's segment to the head centre p_o (capsules.closest_points),
    from the link frame's pose Hf[l] and the segment's end points P[l] (homogeneous columns,
    link frame): (U (3), U·U, s, Δρ = ρ − p_o (3), ‖Δρ‖, r = ρ − o (3)), U = B − A the
    world segment vector, s = clip((p_o − A)·U / U·U, 0, 1) its parameter, o the frame's
    origin. (barrier_rows and row_margins, one formula.)"""
    H = Hf[l]
    # World end points A, B of the segment (H @ P).
    A0 = H[0, 0] * P[l, 0, 0] + H[0, 1] * P[l, 1, 0] + H[0, 2] * P[l, 2, 0] + H[0, 3] * P[l, 3, 0]
    A1 = H[1, 0] * P[l, 0, 0] + H[1, 1] * P[l, 1, 0] + H[1, 2] * P[l, 2, 0] + H[1, 3] * P[l, 3, 0]
    A2 = H[2, 0] * P[l, 0, 0] + H[2, 1] * P[l, 1, 0] + H[2, 2] * P[l, 2, 0] + H[2, 3] * P[l, 3, 0]
    B0 = H[0, 0] * P[l, 0, 1] + H[0, 1] * P[l, 1, 1] + H[0, 2] * P[l, 2, 1] + H[0, 3] * P[l, 3, 1]
    B1 = H[1, 0] * P[l, 0, 1] + H[1, 1] * P[l, 1, 1] + H[1, 2] * P[l, 2, 1] + H[1, 3] * P[l, 3, 1]
    B2 = H[2, 0] * P[l, 0, 1] + H[2, 1] * P[l, 1, 1] + H[2, 2] * P[l, 2, 1] + H[2, 3] * P[l, 3, 1]
    U0, U1, U2 = B0 - A0, B1 - A1, B2 - A2
    uu = U0 * U0 + U1 * U1 + U2 * U2
    num = (p_o[0] - A0) * U0 + (p_o[1] - A1) * U1 + (p_o[2] - A2) * U2
    s = min(max(num, 0.0) / max(uu, 1e-300), 1.0)
    r0, r1, r2 = A0 + s * U0, A1 + s * U1, A2 + s * U2  # ρ
    e0, e1, e2 = r0 - p_o[0], r1 - p_o[1], r2 - p_o[2]  # Δρ
    dst = math.sqrt(e0 * e0 + e1 * e1 + e2 * e2)
    return U0, U1, U2, uu, s, e0, e1, e2, dst, r0 - H[0, 3], r1 - H[1, 3], r2 - H[2, 3]


@kernel(nt.Tuple((nt.int64, f8))(R3, R3, R2, R3, R1, R1, R1, R1, f8, f8, f8, f8, f8, b1, R2, R1, R2, R1, B1,
                                 W2, W1, W1, W1, W1, W1, f8, f8, I64W))
def barrier_rows(Hf, J6, a6, P, radius, dq, p_o, v_o, a_br, d_extra, h_eps, gamma, omega, sliding,
                 Minv, cor, B, u_nom, constrained, C, u, scale, h, dist, clearance, d_act, auth_min, rowstate):
    """Barrier rows in z of every capsule (seed 2, eqs. 31-34), one pass per link.

    Inputs per link l (L links, n joints): the link frame's pose Hf[l] (4, 4), pose
    Jacobian J6[l] (6, n) and acceleration a6[l] (6,) [linear; angular]
    (`Dynamics.frames_kinematics`), the segment end points as homogeneous columns
    P[l] (4, 2) and radius[l]; the joint velocity dq, head position p_o and velocity
    v_o (zeros for a static head); BarrierParams a_br, d_extra = link_margin + r_o,
    h_eps, gamma, omega, sliding; M⁻¹, C q̇ (n,), B = Nᵀ [Z Δq, -v_N] (n, 2), the
    nominal input k^d (n,), and which links are constrained; the activation distance
    d_act [m] and the authority threshold auth_min (docs/SEED2.md §rows).

    Writes, for l < L: C[l] = A'_BF,l = A_BF,l B and u[l] = b'_BF,l = b_BF,l - A_BF,l k^d
    (eq. 34), or the always-satisfied row 0 ≤ 1 when the link is monitored only
    (rowstate ROW_MONITOR), farther than d_act beyond its safety distance
    (‖Δρ‖ − D_s > d_act: ROW_FAR) or without null-space authority
    (‖A'_BF,l‖ ≤ auth_min ‖A_BF,l‖ ‖B‖: ROW_NO_AUTHORITY); else rowstate ROW_ACTIVE.
    scale[l] = ‖A_BF,l‖ ‖B‖ (the QP's
    zero-row test), h[l] (eq. 31), dist[l] = ‖Δρ_l‖ and clearance[l] = ‖Δρ_l‖ - radius_l.
    Returns (index of the smallest h (the first on ties, as np.argmin), smallest clearance).

    Per link, exactly as safety.barrier.barrier and the reference (test/reference/scbf.py)
    barrier_lie_derivatives / barrier_constraint / nullspace_barrier_rows (see their
    docstrings for the derivation):
        ρ = A + s U (closest segment point), Δρ = ρ - ρ_o, d = max(‖Δρ‖, 1e-9), n̂ = Δρ/d
        J = J_v - [r]x J_ω (Jacobian of the material point at ρ), r = ρ - o
        v = J q̇ - v_o, J̇ q̇ = a_o + α × r + ω × (ω × r), U̇ = ω × U
        h = φ(‖Δρ‖ - D_s) + n̂ᵀ v                                              (31)
        Lg = n̂ᵀ J M⁻¹, Lf = φ' n̂ᵀv + (‖v‖² - (n̂ᵀv)² - S)/d + n̂ᵀ J̇ q̇ - Lg C q̇    (32, 33)
        A_BF = -d Lg, b_BF = d (Lf + κ(h))                                      (32, 33)
    """
    L = Hf.shape[0]
    n = dq.shape[0]
    nB = 0.0
    for j in range(n):
        nB += B[j, 0] * B[j, 0] + B[j, 1] * B[j, 1]
    norm_B = math.sqrt(nB)
    Jp = np.empty((3, n))
    nJ = np.empty(n)
    i_min = 0
    c_min = math.inf
    for l in range(L):
        U0, U1, U2, uu, s, e0, e1, e2, dst, r0, r1, r2 = closest_point(Hf, P, l, p_o)
        interior = s > 0.0 and s < 1.0 and uu > 0.0
        d = max(dst, _TINY_DIST)
        n0, n1, n2 = e0 / d, e1 / d, e2 / d  # n̂
        # J = J_v - r × J_ω (column-wise) and V6 = J6 q̇ = [v_o; ω].
        vo0 = vo1 = vo2 = w0 = w1 = w2 = 0.0
        for j in range(n):
            ja0, ja1, ja2 = J6[l, 3, j], J6[l, 4, j], J6[l, 5, j]
            Jp[0, j] = J6[l, 0, j] - (r1 * ja2 - r2 * ja1)
            Jp[1, j] = J6[l, 1, j] - (r2 * ja0 - r0 * ja2)
            Jp[2, j] = J6[l, 2, j] - (r0 * ja1 - r1 * ja0)
            vo0 += J6[l, 0, j] * dq[j]
            vo1 += J6[l, 1, j] * dq[j]
            vo2 += J6[l, 2, j] * dq[j]
            w0 += ja0 * dq[j]
            w1 += ja1 * dq[j]
            w2 += ja2 * dq[j]
        # ω × r, α × r, ω × U.
        wr0, wr1, wr2 = w1 * r2 - w2 * r1, w2 * r0 - w0 * r2, w0 * r1 - w1 * r0
        al0, al1, al2 = a6[l, 3], a6[l, 4], a6[l, 5]
        ar0, ar1, ar2 = al1 * r2 - al2 * r1, al2 * r0 - al0 * r2, al0 * r1 - al1 * r0
        ud0, ud1, ud2 = w1 * U2 - w2 * U1, w2 * U0 - w0 * U2, w0 * U1 - w1 * U0
        v0, v1, v2 = vo0 + wr0 - v_o[0], vo1 + wr1 - v_o[1], vo2 + wr2 - v_o[2]  # v_rel
        # J̇ q̇ = a_o + α × r + ω × (ω × r)
        jd0 = a6[l, 0] + ar0 + (w1 * wr2 - w2 * wr1)
        jd1 = a6[l, 1] + ar1 + (w2 * wr0 - w0 * wr2)
        jd2 = a6[l, 2] + ar2 + (w0 * wr1 - w1 * wr0)
        # h (eq. 31) with the regularised φ (docs/SEED2.md §h).
        D_s = radius[l] + d_extra
        x = dst - D_s
        root = math.sqrt(max(2.0 * a_br * abs(x) + h_eps * h_eps, 1e-24))
        sg = 1.0 if x > 0.0 else (-1.0 if x < 0.0 else 0.0)
        phi = sg * (root - h_eps)
        dphi = a_br / root
        ddot = n0 * v0 + n1 * v1 + n2 * v2
        hl = phi + ddot
        h[l] = hl
        dist[l] = dst
        clearance[l] = dst - radius[l]
        if hl < h[i_min] or (hl != hl and h[i_min] == h[i_min]):
            i_min = l  # np.argmin: the first minimum; a NaN wins (it cannot occur: dist, v finite)
        c_min = min(c_min, clearance[l])
        # Lie derivatives (eqs. 32, 33): Lg = (n̂ᵀ J) M⁻¹, Lf.
        for j in range(n):
            nJ[j] = n0 * Jp[0, j] + n1 * Jp[1, j] + n2 * Jp[2, j]
        curv = (v0 * v0 + v1 * v1 + v2 * v2) - ddot * ddot
        if sliding:
            t = (U0 * v0 + U1 * v1 + U2 * v2) + d * (n0 * ud0 + n1 * ud1 + n2 * ud2)
            S = t * t / (uu if uu > 0.0 else 1.0) if interior else 0.0
            curv = curv - S
        Lgc = 0.0
        if omega == 1.0:
            kap = gamma * hl
        else:
            sh = 1.0 if hl > 0.0 else (-1.0 if hl < 0.0 else (hl if hl != hl else 0.0))
            kap = gamma * sh * abs(hl) ** omega
        # A_BF = -d Lg; rows in z: A_BF B, b_BF - A_BF k^d; ‖A_BF‖.
        c0 = 0.0
        c1 = 0.0
        ak = 0.0
        aa = 0.0
        for k in range(n):
            lg = 0.0
            for j in range(n):
                lg += nJ[j] * Minv[j, k]
            Lgc += lg * cor[k]
            a = -d * lg
            c0 += a * B[k, 0]
            c1 += a * B[k, 1]
            ak += a * u_nom[k]
            aa += a * a
        Lf = dphi * ddot + curv / d + (n0 * jd0 + n1 * jd1 + n2 * jd2) - Lgc
        b = d * (Lf + kap)
        scale[l] = math.sqrt(aa) * norm_B
        if not constrained[l]:
            rowstate[l] = ROW_MONITOR
        elif x > d_act:
            rowstate[l] = ROW_FAR
        elif auth_min >= 0.0 and math.sqrt(c0 * c0 + c1 * c1) <= auth_min * scale[l]:
            rowstate[l] = ROW_NO_AUTHORITY
        else:
            rowstate[l] = ROW_ACTIVE
        if rowstate[l] == ROW_ACTIVE:
            C[l, 0] = c0
            C[l, 1] = c1
            u[l] = b - ak
        else:
            C[l, 0] = 0.0
            C[l, 1] = 0.0
            u[l] = 1.0
    return i_min, c_min


@kernel(nt.Tuple((nt.int64, f8))(R1, R1, I1, R3, R2, I1, I1, R3, nt.float64[:, :, :], nt.float64[:, :, :], W2,
                                 R3, R1, R1, R1, f8, f8, f8, f8, f8, b1, R2, R1, R2, R1, B1,
                                 W2, W1, W1, W1, W1, W1, f8, f8, I64W))
def chain_barrier_rows(q, dq, parents, jplace, axes, qidx, fjoint, fplace, Hf, J6, a6, P, radius, p_o, v_o, a_br,
                       d_extra, h_eps, gamma, omega, sliding, Minv, cor, B, u_nom, constrained, C, u, scale, h, dist,
                       clearance, d_act, auth_min, rowstate):
    """`chain_frames` then `barrier_rows` in one call (the supervisor's per-tick path):
    the link frames' kinematics into the scratch arrays Hf, J6, a6, then the barrier
    rows from them. Returns barrier_rows' (index of the smallest h, smallest clearance)."""
    chain_frames(q, dq, parents, jplace, axes, qidx, fjoint, fplace, Hf, J6, a6)
    return barrier_rows(Hf, J6, a6, P, radius, dq, p_o, v_o, a_br, d_extra, h_eps, gamma, omega, sliding, Minv, cor,
                        B, u_nom, constrained, C, u, scale, h, dist, clearance, d_act, auth_min, rowstate)


@kernel(nt.void(R3, R3, R3, R1, R1, R1, R1, f8, f8, f8, f8, f8, R1, I1, R1, W1))
def row_margins(Hf, J6, P, radius, dq, p_o, v_o, a_br, d_extra, h_eps, gamma, omega, mpar, rowstate, h, u):
    """The predictive supervisor's margin on each active barrier row (docs/SEED2.md
    §prediction, eqs. P3-P5): u[l] -= m_l with

        ε_h,l = ‖J_l‖ ε_v + (‖J_l‖ (φ'_l + ‖v_l‖/d_l) + 2 Q) dt ε_v                 (P3)
        ε_ḣ,l = ε_v (‖J_l‖ (G + φ'_l + |φ''_l| |ḋ_l| dt) + 2 Q
                     + (4 ‖v_l‖ ‖J_l‖ + 2 (‖v_l‖ + d_l w) (‖J_l‖ + d_l √n)) / d_l)     (P4)
        m_l = c d_l (ε_ḣ,l + κ(h_l) − κ(h_l − ε_h,l))                              (P5)

    at the predicted state (the link kinematics Hf, J6 and h of barrier_rows there),
    ‖J_l‖ the Frobenius norm of the closest point's Jacobian, v_l its velocity
    relative to the head, d_l = ‖Δρ_l‖, φ' = a_br / root, φ'' = −a_br² / root³;
    mpar = (ε_v [rad/s], dt [s], G [1/s], Q [1/s], w = ‖q̇‖₁ [rad/s], c [1]). Rows not
    ROW_ACTIVE are left as they are (always satisfied)."""
    L = Hf.shape[0]
    n = dq.shape[0]
    eps_v, dt, G, Q, w, c = mpar[0], mpar[1], mpar[2], mpar[3], mpar[4], mpar[5]
    sqn = math.sqrt(n)
    for l in range(L):
        if rowstate[l] != ROW_ACTIVE:
            continue
        _, _, _, _, _, e0, e1, e2, dst, r0, r1, r2 = closest_point(Hf, P, l, p_o)
        d = max(dst, _TINY_DIST)
        jj = 0.0
        v0 = -v_o[0]
        v1 = -v_o[1]
        v2 = -v_o[2]
        for j in range(n):
            ja0, ja1, ja2 = J6[l, 3, j], J6[l, 4, j], J6[l, 5, j]
            p0 = J6[l, 0, j] - (r1 * ja2 - r2 * ja1)
            p1 = J6[l, 1, j] - (r2 * ja0 - r0 * ja2)
            p2 = J6[l, 2, j] - (r0 * ja1 - r1 * ja0)
            jj += p0 * p0 + p1 * p1 + p2 * p2
            v0 += p0 * dq[j]
            v1 += p1 * dq[j]
            v2 += p2 * dq[j]
        Jn = math.sqrt(jj)
        vn = math.sqrt(v0 * v0 + v1 * v1 + v2 * v2)
        ddot = (e0 * v0 + e1 * v1 + e2 * v2) / d
        x = dst - (radius[l] + d_extra)
        root = math.sqrt(max(2.0 * a_br * abs(x) + h_eps * h_eps, 1e-24))
        dphi = a_br / root
        ddphi = a_br * a_br / (root * root * root)
        eh = Jn * eps_v + (Jn * (dphi + vn / d) + 2.0 * Q) * dt * eps_v
        ehd = eps_v * (Jn * (G + dphi + ddphi * abs(ddot) * dt) + 2.0 * Q
                       + (4.0 * vn * Jn + 2.0 * (vn + d * w) * (Jn + d * sqn)) / d)
        hl = h[l]
        if omega == 1.0:
            dk = gamma * eh
        else:
            h2 = hl - eh
            k1 = gamma * (1.0 if hl > 0.0 else (-1.0 if hl < 0.0 else 0.0)) * abs(hl) ** omega
            k2 = gamma * (1.0 if h2 > 0.0 else (-1.0 if h2 < 0.0 else 0.0)) * abs(h2) ** omega
            dk = k1 - k2
        u[l] -= c * d * (ehd + dk)

"""Kernels of the SCBF supervisor's QP (seed 2, eq. 45) in R²: the exact solve
(active set / vertex enumeration) and the least-violating solve of the slack-relaxed QP.

qp2_solve is the compiled form of robot_impedance.safety.qp.solve_qp2_exact's method with
SCBFQP's preparation and acceptance; test/unit/test_kernels_scbf.py checks both kernels against
ProxSuite and a numpy enumeration.
"""
from __future__ import annotations

import math

import numpy as np
from numba import types as nt

from robot_impedance.kernels import kernel

# Input arrays are typed read-only (so that Dynamics' and NullSpaceTerms' frozen arrays
# are accepted without a copy; writable arrays convert to them), outputs writable;
# layout 'A' throughout (see robot_impedance.kernels).
R1, R2 = (nt.Array(nt.float64, d, 'A', readonly=True) for d in (1, 2))
W1, W2 = nt.float64[:], nt.float64[:, :]
WB1 = nt.boolean[:]
I1 = nt.Array(nt.int64, 1, 'A', readonly=True)
f8, b1 = nt.float64, nt.boolean

__all__ = ['qp2_solve', 'qp2_relaxed', 'QP_SOLVED', 'QP_INFEASIBLE', 'QP_ZERO_ROW_INFEASIBLE', 'QP_NONFINITE',
           'QP_RESIDUAL']

# Return codes of qp2_solve.
QP_SOLVED = 0
QP_INFEASIBLE = 1            # no candidate satisfies every row: infeasible (exact certificate)
QP_ZERO_ROW_INFEASIBLE = 2   # a row z cannot influence (C_i = 0) has u_i < 0
QP_NONFINITE = 3             # a non-finite entry in C, u or the row scales (or their sum overflows)
QP_RESIDUAL = 4              # the solution violates an original row (cannot happen barring round-off)


@kernel(b1(R2, R1, I1, nt.int64, f8, f8, f8))
def _feasible(Cn, ut, idx, k, x0, x1, tol):
    """Every used row idx[:k] of Cn x ≤ ut holds within tol · (1 + |ut_i| + ‖x‖∞)."""
    zmag = max(abs(x0), abs(x1))
    for t in range(k):
        i = idx[t]
        if Cn[i, 0] * x0 + Cn[i, 1] * x1 > ut[i] + tol * (1.0 + abs(ut[i]) + zmag):
            return False
    return True


@kernel(nt.int64(R2, R1, R1, R1, R1, f8, f8, f8, f8, W1, WB1, W1))
def qp2_solve(C, u, row_scale, Hd, z_upper, feas_margin, zero_row_tol, active_tol, tol, z, active, info):
    """The QP (45), min ½ zᵀ H z s.t. C z ≤ u, z ≤ z_upper, z ∈ R², solved exactly.

    H = diag(Hd) > 0 (Hd = (1, β²), eq. 28), C (m, 2), u (m,); z_upper entries may be
    inf (no bound). Same preparation and acceptance as SCBFQP (robot_impedance.safety.qp):
      * a non-finite entry of C, u or row_scale (or an overflowing sum): QP_NONFINITE;
      * a row with ‖C_i‖ ≤ zero_row_tol · row_scale_i cannot be influenced by z: it is
        dropped if u_i ≥ 0, else QP_ZERO_ROW_INFEASIBLE (info[1] = its index);
      * every other row is divided by its norm and tightened by feas_margin, as are
        the finite upper bounds (z_j ≤ z_upper_j - feas_margin).
    Exact solve (as safety.qp.solve_qp2_exact): the optimum of a strictly convex QP in R² is
    the minimiser of the objective on the affine set of at most two linearly
    independent active rows, so it is one of: z = 0, the H-projection of 0 on one
    row's line (z = H⁻¹ c u / cᵀ H⁻¹ c), or the intersection of two non-parallel lines
    (Cramer, |det| > 1e-12 for unit rows). Candidates in that order, rows in order,
    pairs (i < k) in row-major order; the feasible candidate (`_feasible`: the
    tolerance covers the candidate's own round-off) of least objective wins, the first
    on ties. None feasible: QP_INFEASIBLE, an exact certificate (up to tol).
    Then the residual check against the ORIGINAL normalised rows and bounds (max
    violation > 0: QP_RESIDUAL, info[1] = the row, m + j for bound j) and the active
    set (slack ≤ active_tol + feas_margin) in `active` (m + 2,).

    Writes z (2,) (valid for QP_SOLVED), active, info = (max violation, row index).
    """
    m = C.shape[0]
    info[0] = math.nan
    info[1] = -1.0
    total = 0.0
    for i in range(m):
        c0, c1, ui, si = C[i, 0], C[i, 1], u[i], row_scale[i]
        if not (math.isfinite(c0) and math.isfinite(c1) and math.isfinite(ui) and math.isfinite(si)):
            return QP_NONFINITE
        total += c0 + c1 + ui + si
    if not math.isfinite(total):
        return QP_NONFINITE
    # Normalised rows Cn z ≤ un (dropped zero rows: 0 ≤ 1), then the finite bounds.
    mb = m + 2
    Cn = np.zeros((mb, 2))
    un = np.ones(mb)
    idx = np.empty(mb, dtype=np.int64)  # the rows in use
    k = 0
    for i in range(m):
        nrm = math.sqrt(C[i, 0] * C[i, 0] + C[i, 1] * C[i, 1])
        if nrm <= zero_row_tol * row_scale[i]:
            if u[i] < 0.0:
                info[1] = i
                return QP_ZERO_ROW_INFEASIBLE
            continue
        Cn[i, 0] = C[i, 0] / nrm
        Cn[i, 1] = C[i, 1] / nrm
        un[i] = u[i] / nrm
        idx[k] = i
        k += 1
    for j in range(2):
        if math.isfinite(z_upper[j]):
            Cn[m + j, j] = 1.0
            un[m + j] = z_upper[j]
            idx[k] = m + j
            k += 1
        else:
            un[m + j] = z_upper[j]  # +inf: never active
    ut = un - feas_margin  # the tightened rows the solve works on
    h0, h1 = Hd[0], Hd[1]
    hi0, hi1 = 1.0 / h0, 1.0 / h1
    # z = 0 first: it is the optimum whenever feasible (f = 0).
    if _feasible(Cn, ut, idx, k, 0.0, 0.0, tol):
        best_f, b0, b1, found = 0.0, 0.0, 0.0, True
    else:
        best_f, b0, b1, found = math.inf, 0.0, 0.0, False
    # Projections of 0 on each row's line.
    for t in range(k):
        i = idx[t]
        a0, a1 = Cn[i, 0], Cn[i, 1]
        den = a0 * a0 * hi0 + a1 * a1 * hi1
        if not den > 1e-300:
            continue
        f = ut[i] / den
        x0, x1 = a0 * hi0 * f, a1 * hi1 * f
        fx = 0.5 * (x0 * x0 * h0 + x1 * x1 * h1)
        if fx < best_f and _feasible(Cn, ut, idx, k, x0, x1, tol):
            best_f, b0, b1, found = fx, x0, x1, True
    # Intersections of two non-parallel lines.
    for t in range(k):
        i = idx[t]
        a0, a1 = Cn[i, 0], Cn[i, 1]
        for t2 in range(t + 1, k):
            i2 = idx[t2]
            q0, q1 = Cn[i2, 0], Cn[i2, 1]
            det = a0 * q1 - a1 * q0
            if not abs(det) > 1e-12:
                continue
            x0 = (ut[i] * q1 - ut[i2] * a1) / det
            x1 = (a0 * ut[i2] - q0 * ut[i]) / det
            fx = 0.5 * (x0 * x0 * h0 + x1 * x1 * h1)
            if fx < best_f and _feasible(Cn, ut, idx, k, x0, x1, tol):
                best_f, b0, b1, found = fx, x0, x1, True
    if not found:
        return QP_INFEASIBLE
    z[0] = b0
    z[1] = b1
    # Residual check on the original (normalised, untightened) rows and bounds; the
    # active set.
    viol = -math.inf
    arg = 0
    for i in range(m):
        sl = un[i] - (Cn[i, 0] * b0 + Cn[i, 1] * b1)
        if -sl > viol:
            viol = -sl
            arg = i
        active[i] = sl <= active_tol + feas_margin
    for j in range(2):
        sl = z_upper[j] - z[j]
        if -sl > viol:
            viol = -sl
            arg = m + j
        active[m + j] = sl <= active_tol + feas_margin
    info[0] = viol
    info[1] = arg
    if viol > 0.0:
        return QP_RESIDUAL
    return QP_SOLVED


@kernel(f8(R2, R1, f8, f8, f8, f8))
def _quad(Q, c, x0, x1, r0, r1):
    """½ xᵀ Q x + cᵀ x, plus ½ (r0 x0² + r1 x1²) (unused: 0)."""
    return (0.5 * (Q[0, 0] * x0 * x0 + 2.0 * Q[0, 1] * x0 * x1 + Q[1, 1] * x1 * x1) + c[0] * x0 + c[1] * x1
            + 0.5 * (r0 * x0 * x0 + r1 * x1 * x1))


@kernel(b1(R2, R1, R2, R1, nt.int64, f8, W1))
def _qp2_general(Q, c, A, b, k, tol, x):
    """min ½ xᵀ Q x + cᵀ x s.t. A[:k] x ≤ b[:k] (unit rows), Q (2, 2) symmetric positive
    definite, exactly, by the candidates of qp2_solve: the unconstrained minimiser, the
    minimiser on each row's line, the intersection of each pair of non-parallel lines;
    the feasible candidate of least objective. False: no candidate feasible."""
    best = math.inf
    found = False
    det = Q[0, 0] * Q[1, 1] - Q[0, 1] * Q[1, 0]
    cand = np.empty((1 + k + k * (k - 1) // 2, 2))
    nc = 0
    cand[nc, 0] = -(Q[1, 1] * c[0] - Q[0, 1] * c[1]) / det
    cand[nc, 1] = -(-Q[1, 0] * c[0] + Q[0, 0] * c[1]) / det
    nc += 1
    for i in range(k):
        a0, a1 = A[i, 0], A[i, 1]
        z0, z1 = a0 * b[i], a1 * b[i]
        d0, d1 = -a1, a0
        dQd = d0 * (Q[0, 0] * d0 + Q[0, 1] * d1) + d1 * (Q[1, 0] * d0 + Q[1, 1] * d1)
        g = d0 * (Q[0, 0] * z0 + Q[0, 1] * z1 + c[0]) + d1 * (Q[1, 0] * z0 + Q[1, 1] * z1 + c[1])
        t = -g / dQd
        cand[nc, 0], cand[nc, 1] = z0 + t * d0, z1 + t * d1
        nc += 1
    for i in range(k):
        for j in range(i + 1, k):
            dt = A[i, 0] * A[j, 1] - A[i, 1] * A[j, 0]
            if not abs(dt) > 1e-12:
                continue
            cand[nc, 0] = (b[i] * A[j, 1] - b[j] * A[i, 1]) / dt
            cand[nc, 1] = (A[i, 0] * b[j] - A[j, 0] * b[i]) / dt
            nc += 1
    for t in range(nc):
        x0, x1 = cand[t, 0], cand[t, 1]
        if not (math.isfinite(x0) and math.isfinite(x1)):
            continue
        zmag = max(abs(x0), abs(x1))
        ok = True
        for i in range(k):
            if A[i, 0] * x0 + A[i, 1] * x1 > b[i] + tol * (1.0 + abs(b[i]) + zmag):
                ok = False
                break
        if not ok:
            continue
        f = _quad(Q, c, x0, x1, 0.0, 0.0)
        if f < best:
            best, found = f, True
            x[0], x[1] = x0, x1
    return found


@kernel(nt.int64(R2, R1, R1, nt.int64, R1, R1, f8, f8, f8, W1, W2))
def qp2_relaxed(C, u, row_scale, n_soft, Hd, z_upper, feas_margin, zero_row_tol, rho, z, viol):
    """The least-violating z of the QP (45) when it is infeasible: the slack-relaxed QP

        min ½ zᵀ H z + ½ ρ Σ_{i < n_soft} s_i²  s.t.  Ĉ_i z ≤ û_i + s_i (i < n_soft),
                                                      Ĉ_i z ≤ û_i (i ≥ n_soft), z ≤ z_upper

    over rows normalised as in qp2_solve (Ĉ_i = C_i/‖C_i‖, zero rows ‖C_i‖ ≤ zero_row_tol ·
    row_scale_i dropped) and the hard rows tightened by feas_margin. The first n_soft
    rows (the barrier rows) are soft, the others (tank, positivity) and the bounds hard.
    Eliminating s_i = max(0, Ĉ_i z − û_i) leaves a convex piecewise-quadratic objective in
    z ∈ R²; it is minimised by active-set iteration on the set S of violated soft rows:
    with S fixed the objective is ½ zᵀ (H + ρ Σ_S Ĉ_iᵀĈ_i) z − ρ Σ_S û_i Ĉ_iᵀ z, minimised
    exactly under the hard rows (`_qp2_general`); S is then recomputed at the new z, until
    it repeats (at most 32 passes; the z of least true objective is kept).

    Writes z (2,), viol[0, i] = (Ĉ_i z − û_i)⁺ and viol[1, i] = (−û_i)⁺ (the violation at
    z = 0) for every row (0 for dropped rows). Returns 0, or 1 when the hard rows
    admit no z (then z is meaningless).
    """
    m = C.shape[0]
    Cn = np.zeros((m, 2))
    un = np.ones(m)
    use = np.zeros(m, dtype=np.bool_)
    A = np.zeros((m - n_soft + 2, 2))
    bh = np.zeros(m - n_soft + 2)
    kh = 0
    for i in range(m):
        nrm = math.sqrt(C[i, 0] * C[i, 0] + C[i, 1] * C[i, 1])
        if nrm <= zero_row_tol * row_scale[i]:
            continue
        use[i] = True
        Cn[i, 0], Cn[i, 1], un[i] = C[i, 0] / nrm, C[i, 1] / nrm, u[i] / nrm
        if i >= n_soft:
            A[kh, 0], A[kh, 1], bh[kh] = Cn[i, 0], Cn[i, 1], un[i] - feas_margin
            kh += 1
    for j in range(2):
        if math.isfinite(z_upper[j]):
            A[kh, 0] = 1.0 if j == 0 else 0.0
            A[kh, 1] = 1.0 if j == 1 else 0.0
            bh[kh] = z_upper[j] - feas_margin
            kh += 1
    S = np.zeros(m, dtype=np.bool_)
    for i in range(n_soft):
        S[i] = use[i] and un[i] < 0.0
    Q = np.empty((2, 2))
    c = np.empty(2)
    x = np.empty(2)
    best = math.inf
    found = False
    for _ in range(32):
        Q[0, 0], Q[0, 1], Q[1, 0], Q[1, 1] = Hd[0], 0.0, 0.0, Hd[1]
        c[0] = c[1] = 0.0
        for i in range(n_soft):
            if S[i]:
                a0, a1 = Cn[i, 0], Cn[i, 1]
                Q[0, 0] += rho * a0 * a0
                Q[0, 1] += rho * a0 * a1
                Q[1, 0] += rho * a0 * a1
                Q[1, 1] += rho * a1 * a1
                c[0] -= rho * un[i] * a0
                c[1] -= rho * un[i] * a1
        if not _qp2_general(Q, c, A, bh, kh, 1e-10, x):
            break
        f = 0.5 * (Hd[0] * x[0] * x[0] + Hd[1] * x[1] * x[1])
        same = True
        for i in range(n_soft):
            s = Cn[i, 0] * x[0] + Cn[i, 1] * x[1] - un[i] if use[i] else 0.0
            if s > 0.0:
                f += 0.5 * rho * s * s
            if (s > 0.0) != S[i]:
                same = False
                S[i] = s > 0.0
        if f < best:
            best, found = f, True
            z[0], z[1] = x[0], x[1]
        if same:
            break
    if not found:
        return 1
    for i in range(m):
        if use[i]:
            viol[0, i] = max(Cn[i, 0] * z[0] + Cn[i, 1] * z[1] - un[i], 0.0)
            viol[1, i] = max(-un[i], 0.0)
        else:
            viol[0, i] = viol[1, i] = 0.0
    return 0

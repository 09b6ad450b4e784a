"""The SCBF supervisor's fused per-tick kernel (seed 2, eqs. 25, 31-34, 39-45): the
null-space input matrix and tank norms (eqs. 25, 39-43), M⁻¹, and `supervisor_step`, which
runs them with the barrier rows (kernels.barrier) and the exact QP (kernels.qp2) in one call.

Compiled forms of the numpy code of robot_impedance.safety (the numpy references are in
test/reference/scbf.py, compared in test/unit/test_kernels_scbf.py); same formulas, same
order of the floating-point operations where it matters, so the results agree to round-off
(~1e-15 relative). World frame = robot base, [m, s, rad, Nm].
"""
from __future__ import annotations

import math

import numpy as np
from numba import types as nt

from robot_impedance.kernels import kernel
from robot_impedance.kernels._linalg import cholesky_lower
from robot_impedance.kernels.barrier import ROW_MONITOR, ROW_NO_AUTHORITY, barrier_rows, chain_frames, row_margins
from robot_impedance.kernels.qp2 import QP_SOLVED, qp2_solve

# Input arrays are typed read-only (so that Dynamics' and NullSpaceTerms' frozen arrays
# are accepted without a copy; writable arrays convert to them), outputs writable;
# layout 'A' throughout (see robot_impedance.kernels).
R1, R2, R3 = (nt.Array(nt.float64, d, 'A', readonly=True) for d in (1, 2, 3))
B1 = nt.Array(nt.boolean, 1, 'A', readonly=True)
W1, W2 = nt.float64[:], nt.float64[:, :]
WB1 = nt.boolean[:]
I1 = nt.Array(nt.int64, 1, 'A', readonly=True)
I64W = nt.int64[:]
f8, b1 = nt.float64, nt.boolean

__all__ = ['input_terms', 'spd_inverse', 'supervisor_step', 'ws_layout', 'alpha_bound', 'STEP_NO_QP', 'STEP_NOT_PD',
           'STEP_TANK']


@kernel(b1(R2, R2, R1, R1, R1, f8, W2, W1, W1))
def input_terms(Z, N, v_N, dq_err, u_nom, alpha, B, zdq, norms):
    """B = Nᵀ [Z Δq, -v_N] (n, 2) (eqs. 25, 34) and the tank's norms (eqs. 39, 40).

    Writes B, zdq = Z Δq (r,) and norms = (‖Δq‖², ‖w‖², ‖Z Δq‖²), w = v_N - α Z Δq.
    Returns False (outputs then meaningless) when dq_err, u_nom, N or v_N has a
    non-finite entry, or B, ‖w‖² + ‖Δq‖² is not finite (overflow): the supervisor's
    "non-finite or mis-shaped inputs" case.
    """
    r, n = N.shape
    for j in range(n):
        if not (math.isfinite(dq_err[j]) and math.isfinite(u_nom[j])):
            return False
    for i in range(r):
        if not math.isfinite(v_N[i]):
            return False
        for j in range(n):
            if not math.isfinite(N[i, j]):
                return False
    zsq = 0.0
    w_sq = 0.0
    for i in range(r):
        acc = 0.0
        for j in range(n):
            acc += Z[i, j] * dq_err[j]
        zdq[i] = acc
        zsq += acc * acc
        w = v_N[i] - alpha * acc
        w_sq += w * w
    dq_sq = 0.0
    for j in range(n):
        dq_sq += dq_err[j] * dq_err[j]
    ok = math.isfinite(w_sq + dq_sq)
    for j in range(n):
        b0 = 0.0
        b1 = 0.0
        for i in range(r):
            b0 += N[i, j] * zdq[i]
            b1 += N[i, j] * (-v_N[i])
        B[j, 0] = b0
        B[j, 1] = b1
        ok = ok and math.isfinite(b0) and math.isfinite(b1)
    norms[0] = dq_sq
    norms[1] = w_sq
    norms[2] = zsq
    return ok


@kernel(b1(R2, W2))
def spd_inverse(M, Minv):
    """M⁻¹ of a symmetric positive definite M (n, n) by Cholesky, M = L Lᵀ, and n pairs
    of triangular solves, written into Minv (exactly symmetric: the lower triangle is
    mirrored). False (Minv meaningless) when a pivot is not > 0 (not positive definite,
    or NaN)."""
    n = M.shape[0]
    Lc = np.zeros((n, n))
    if not cholesky_lower(M, Lc):
        return False
    y = np.empty(n)
    for c in range(n):
        # L y = e_c (y_j = 0 for j < c), then Lᵀ x = y; x is column c of M⁻¹ (rows ≥ c kept).
        for j in range(n):
            if j < c:
                y[j] = 0.0
                continue
            acc = 1.0 if j == c else 0.0
            for k in range(c, j):
                acc -= Lc[j, k] * y[k]
            y[j] = acc / Lc[j, j]
        for j in range(n - 1, c - 1, -1):
            acc = y[j]
            for k in range(j + 1, n):
                acc -= Lc[k, j] * Minv[k, c]
            Minv[j, c] = acc / Lc[j, j]
    for c in range(n):
        for j in range(c):
            Minv[j, c] = Minv[c, j]
    return True


# supervisor_step's codes beside qp2_solve's: the QP was not run (shutdown latched, inputs
# refused, no head); M is not positive definite (the caller's separate-kernel path
# decides); the QP solved but its z would take the tank below δ, or to a non-finite
# energy (the caller decides, as for any solution: nothing was applied).
STEP_NO_QP = -1
STEP_NOT_PD = -2
STEP_TANK = -3

# par (per parameter set, read only): the barrier's bpar (a_br, link_margin + r_o, h_eps,
# γ, ω, sliding ≠ 0, activation distance, authority threshold), qp2_solve's (feas_margin,
# zero_row_tol, active_tol, tol), Hd (2), z_upper (2), then the tank's and α's constants.
PAR_QP, PAR_HD, PAR_ZU = 8, 12, 14
(PAR_DELTA, PAR_MARGIN, PAR_DN, PAR_DT, PAR_PRICING, PAR_TMAX, PAR_KN, PAR_ALPHA, PAR_ADAPT, PAR_AMARGIN, PAR_KC,
 PAR_RECOVER, PAR_SIZE) = range(16, 29)
# st (per tick): in, the tank's T(t_s), Δk_n(t_s), the previous tick's z and ‖Z Δq‖, λ of
# eq. (19), the head known ≠ 0, solve ≠ 0, row_margins' mpar (ε_v ≤ 0: none); out, α of
# this tick, then (code QP_SOLVED only) T(t_f) (capped at T_max), eq. (19)'s bound at the
# applied gains, ‖Z Δq‖, k_n + Δk_n, d_n + Δd_n.
(ST_T, ST_DK, ST_Z0, ST_Z1, ST_ZDQ, ST_LAMBDA, ST_HEAD, ST_SOLVE) = range(8)
ST_MPAR = 8  # 6 entries
(ST_ALPHA, ST_T_NEW, ST_ALPHA_BOUND, ST_ZDQ_NEW, ST_K, ST_D, ST_SIZE) = range(14, 21)


@kernel(nt.UniTuple(nt.int64, 14)(nt.int64, nt.int64))
def ws_layout(n, L):
    """Offsets into supervisor_step's workspace ws for n joints and L links, in order:
    B (n, 2), C (L + 3, 2), u, scale (L + 3), norms (3), dist, clearance (L), Hf
    (L, 4, 4), J6 (L, 6, n), a6 (L, 6), M⁻¹ (n, n), C q̇ (n), k^d as used (n); the last
    entry is ws's size. The caller keeps views on the same offsets."""
    m = L + 3
    o1 = 2 * n
    o2 = o1 + 2 * m
    o3 = o2 + m
    o4 = o3 + m
    o5 = o4 + 3
    o6 = o5 + L
    o7 = o6 + L
    o8 = o7 + 16 * L
    o9 = o8 + 6 * n * L
    o10 = o9 + 6 * L
    o11 = o10 + n * n
    o12 = o11 + n
    return 0, o1, o2, o3, o4, o5, o6, o7, o8, o9, o10, o11, o12, o12 + n


@kernel(f8(f8, f8, f8, f8, f8))
def alpha_bound(k_n, d_n, lam, k_C, zdq_norm):
    """The right side of seed 2's eq. (19), as robot_impedance.control.nullspace's
    function of that name (the same operations and order); nan where that raises
    ValueError (an argument out of its domain)."""
    if not (math.isfinite(k_n) and math.isfinite(d_n) and math.isfinite(lam) and math.isfinite(k_C)
            and math.isfinite(zdq_norm)) or k_n <= 0 or d_n <= 0 or lam <= 0 or k_C < 0 or zdq_norm < 0:
        return math.nan
    a = math.sqrt(k_n / lam)
    b = 2.0 * k_n / d_n
    if b < a:   # Python's min: the first of equal values
        a = b
    c = d_n / (2.0 * (lam + k_C * zdq_norm))
    if c < a:
        a = c
    return a


W1C = nt.float64[::1]


@kernel(nt.Tuple((b1, nt.int64, f8, nt.int64, nt.int64))(
    R1, R1, I1, R3, R2, I1, I1, R3, R3, R1, R1, R1, R2, R1, R1, R2, R2, R1, R1, R1, B1, R1, W1C, W1C, W1, W1, W1,
    W1, WB1, W1, I64W))
def supervisor_step(q, dq, parents, jplace, axes, qidx, fjoint, fplace, P, radius, p_o, v_o, M, nle, g, Z, N, v_N,
                    dq_err, u_nom, constrained, par, st, ws, info, zdq, h, z, active, dtau, rowstate):
    """SafetySupervisor.step's algebra in one call (seed 2, eqs. 19, 25, 31-34, 38-45), for
    a chain of revolute joints and the exact QP solver: α of the tank row (the adaptation
    to eq. 19 at the previous gains, as SafetySupervisor._alpha) into st[ST_ALPHA];
    `input_terms`; with the head known, the link kinematics (`chain_frames`) and the
    barrier rows (`barrier_rows`, with `row_margins` when st's ε_v > 0) with M⁻¹
    (`spd_inverse`) and C q̇ = h − g from the model's raw M, h = nle, g; with solve (and
    the inputs accepted), the tank row (42), (43) into C[L], u[L] and `qp2_solve`; with
    its solution, the tank's check and update (EnergyTank.predict / update, the same
    operations), Δτ_ns = B z (eq. 25) into dtau and eq. (19)'s bound at the applied gains.

    par, st: the layouts PAR_* and ST_* above; ws: the workspace of `ws_layout` (B, the
    QP rows C, u (the positivity rows in C[L + 1:], u[L + 1:] on entry), scale, the
    norms, ...: what the caller reads after the call); info as qp2_solve's; zdq (r,)
    as input_terms'. Outputs h,
    z, active, dtau, rowstate as the kernels'. With inputs refused, B and norms are
    zero and the rows use k^d = 0 (as the supervisor).
    Returns (inputs accepted, index of the smallest h, smallest clearance (nan without
    head), code, links whose row is monitored only or without authority and whose
    h < recover margin). Code: QP_SOLVED (the tank check passed: st's outputs written,
    nothing else for the caller to decide), another qp2_solve code, STEP_TANK (z in z
    solved, the tank check failed), STEP_NO_QP or STEP_NOT_PD (nothing else meaningful).
    """
    n = q.shape[0]
    L = fjoint.shape[0]
    m = L + 3
    o = ws_layout(n, L)
    B = ws[o[0]:o[1]].reshape((n, 2))
    C = ws[o[1]:o[2]].reshape((m, 2))
    u = ws[o[2]:o[3]]
    scale = ws[o[3]:o[4]]
    norms = ws[o[4]:o[5]]
    ur = ws[o[12]:o[13]]
    alpha = par[PAR_ALPHA]
    if par[PAR_ADAPT] != 0.0:
        ab = alpha_bound(par[PAR_KN] + st[ST_Z0], par[PAR_DN] + st[ST_Z1], st[ST_LAMBDA], par[PAR_KC], st[ST_ZDQ])
        if ab == ab:
            x = par[PAR_AMARGIN] * ab
            if x < alpha:
                alpha = x
    st[ST_ALPHA] = alpha
    ok = input_terms(Z, N, v_N, dq_err, u_nom, alpha, B, zdq, norms)
    for j in range(n):
        ur[j] = u_nom[j] if ok else 0.0
    if not ok:
        for j in range(n):
            B[j, 0] = 0.0
            B[j, 1] = 0.0
        norms[0] = norms[1] = norms[2] = 0.0
    i_min = 0
    c_min = math.nan
    have_head = st[ST_HEAD] != 0.0
    if have_head:
        Minv = ws[o[10]:o[11]].reshape((n, n))
        if not spd_inverse(M, Minv):
            return ok, 0, math.nan, STEP_NOT_PD, 0
        cor = ws[o[11]:o[12]]
        for j in range(n):
            cor[j] = nle[j] - g[j]
        Hf = ws[o[7]:o[8]].reshape((L, 4, 4))
        J6 = ws[o[8]:o[9]].reshape((L, 6, n))
        a6 = ws[o[9]:o[10]].reshape((L, 6))
        chain_frames(q, dq, parents, jplace, axes, qidx, fjoint, fplace, Hf, J6, a6)
        i_min, c_min = barrier_rows(Hf, J6, a6, P, radius, dq, p_o, v_o, par[0], par[1], par[2], par[3], par[4],
                                    par[5] != 0.0, Minv, cor, B, ur, constrained, C, u, scale, h, ws[o[5]:o[6]],
                                    ws[o[6]:o[7]], par[6], par[7], rowstate)
        if st[ST_MPAR] > 0.0:   # predictive: the prediction error's margin (row_margins)
            row_margins(Hf, J6, P, radius, dq, p_o, v_o, par[0], par[1], par[2], par[3], par[4],
                        st[ST_MPAR:ST_MPAR + 6], rowstate, h, u)
    if not (st[ST_SOLVE] != 0.0 and ok and have_head):
        return ok, i_min, c_min, STEP_NO_QP, 0
    # Tank row (42), (43), as EnergyTank.row (same order of operations).
    pq, w_sq = (norms[2] if par[PAR_PRICING] != 0.0 else norms[0]), norms[1]
    d_n, dt = par[PAR_DN], par[PAR_DT]
    C[L, 0] = 0.5 * pq
    C[L, 1] = -0.5 * dt * w_sq
    u[L] = 0.5 * d_n * dt * w_sq + 0.5 * st[ST_DK] * pq + st[ST_T] - par[PAR_DELTA] - par[PAR_MARGIN]
    code = qp2_solve(C, u, scale, par[PAR_HD:PAR_HD + 2], par[PAR_ZU:PAR_ZU + 2], par[PAR_QP], par[PAR_QP + 1],
                     par[PAR_QP + 2], par[PAR_QP + 3], z, active, info)
    if code != QP_SOLVED:
        return ok, i_min, c_min, code, 0
    # The tank after z (EnergyTank.predict, the same operations): accepted if finite and ≥ δ.
    T = st[ST_T] + 0.5 * dt * (d_n + z[1]) * w_sq - 0.5 * (z[0] - st[ST_DK]) * pq
    if not (math.isfinite(T) and T >= par[PAR_DELTA]):
        return ok, i_min, c_min, STEP_TANK, 0
    st[ST_T_NEW] = par[PAR_TMAX] if par[PAR_TMAX] < T else T
    for j in range(n):
        dtau[j] = B[j, 0] * z[0] + B[j, 1] * z[1]
    zn = math.sqrt(norms[2])
    k_tot, d_tot = par[PAR_KN] + z[0], d_n + z[1]
    st[ST_ALPHA_BOUND] = alpha_bound(k_tot, d_tot, st[ST_LAMBDA], par[PAR_KC], zn)
    st[ST_ZDQ_NEW] = zn
    st[ST_K] = k_tot
    st[ST_D] = d_tot
    unmovable = 0
    for k in range(L):
        if (rowstate[k] == ROW_NO_AUTHORITY or rowstate[k] == ROW_MONITOR) and h[k] < par[PAR_RECOVER]:
            unmovable += 1
    return ok, i_min, c_min, QP_SOLVED, unmovable

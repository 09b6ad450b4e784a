"""The SCBF supervisor's fused per-tick kernel (seed 2, eqs. 25, 31-34, 39-45): the
null-space input matrix and tank norms (eqs. 25, 39-43), M⁻¹, and `supervisor_step`, which
runs them with the barrier rows (kernels.barrier) and the exact QP (kernels.qp2) in one call.

Compiled forms of the numpy code of robot_impedance.safety (the references stay in
test/test_kernels_scbf.py); same formulas, same order of the floating-point operations
where it matters, so the results agree to round-off (~1e-15 relative). World frame =
robot base, [m, s, rad, Nm].
"""
from __future__ import annotations

import math

import numpy as np
from numba import types as nt

from robot_impedance.kernels import kernel
from robot_impedance.kernels._linalg import cholesky_lower
from robot_impedance.kernels.barrier import barrier_rows, chain_frames, row_margins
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

__all__ = ['input_terms', 'spd_inverse', 'supervisor_step', 'STEP_NO_QP', 'STEP_NOT_PD']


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


# supervisor_step's code when the QP was not run (shutdown latched, inputs refused, no
# head) and when M is not positive definite (the caller's separate-kernel path decides).
STEP_NO_QP = -1
STEP_NOT_PD = -2


@kernel(nt.Tuple((b1, nt.int64, f8, nt.int64))(
    R1, R1, I1, R3, R2, I1, I1, R3, R3, R1, R1, R1, R1, R2, R1, R1, R2, R2, R1, R1, R1, f8, B1, R1, b1, b1,
    R1, R1, R1, W2, W1, W1, W2, W1, W1, W1, W1, W1, W1, WB1, W1, W1, I64W))
def supervisor_step(q, dq, parents, jplace, axes, qidx, fjoint, fplace, P, radius, p_o, v_o, bpar, M, nle, g, Z, N,
                    v_N, dq_err, u_nom, alpha, constrained, tank, have_head, solve, Hd, z_upper, qpar, B, zdq, norms,
                    C, u, scale, h, dist, clearance, z, active, info, dtau, rowstate):
    """SafetySupervisor.step's algebra in one call (seed 2, eqs. 25, 31-34, 39-45), for a
    chain of revolute joints and the exact QP solver: `input_terms`; with have_head,
    the link kinematics (`chain_frames`) and the barrier rows (`barrier_rows`) with
    M⁻¹ (`spd_inverse`) and C q̇ = h − g from the model's raw M, h = nle, g; with solve
    (and the inputs accepted), the tank row (42), (43) into C[L], u[L] and `qp2_solve`,
    and Δτ_ns = B z (eq. 25) of its solution into dtau.

    bpar = (a_br, link_margin + r_o, h_eps, γ, ω, sliding ≠ 0, activation distance,
    authority threshold[, row_margins' mpar: with bpar[8] = ε_v > 0 the barrier rows get
    the prediction margin]); tank = (Δk_n(t_s), T(t_s), δ, margin, d_n, dt, pricing) with
    pricing ≠ 0: the stiffness change is priced with ‖Z Δq‖² (norms[2]), else ‖Δq‖²
    (norms[0], eq. 40 literally); qpar = (feas_margin, zero_row_tol, active_tol, tol) of
    `qp2_solve`; Hd, z_upper as there. The other arguments and outputs are those of the
    three kernels (C, u hold the positivity rows in C[L + 1:], u[L + 1:] on entry). With
    inputs refused, B and norms are zero and the rows use k^d = 0 (as the supervisor).
    Returns (inputs accepted, index of the smallest h, smallest clearance (nan without
    head), qp2_solve's code, or STEP_NO_QP, or STEP_NOT_PD (nothing else meaningful)).
    """
    n = q.shape[0]
    L = fjoint.shape[0]
    ok = input_terms(Z, N, v_N, dq_err, u_nom, alpha, B, zdq, norms)
    ur = np.empty(n)
    for j in range(n):
        ur[j] = u_nom[j] if ok else 0.0
    if not ok:
        for j in range(n):
            B[j, 0] = 0.0
            B[j, 1] = 0.0
        norms[0] = norms[1] = norms[2] = 0.0
    i_min = 0
    c_min = math.nan
    if have_head:
        Minv = np.empty((n, n))
        if not spd_inverse(M, Minv):
            return ok, 0, math.nan, STEP_NOT_PD
        cor = np.empty(n)
        for j in range(n):
            cor[j] = nle[j] - g[j]
        Hf = np.empty((L, 4, 4))
        J6 = np.empty((L, 6, n))
        a6 = np.empty((L, 6))
        chain_frames(q, dq, parents, jplace, axes, qidx, fjoint, fplace, Hf, J6, a6)
        i_min, c_min = barrier_rows(Hf, J6, a6, P, radius, dq, p_o, v_o, bpar[0], bpar[1], bpar[2], bpar[3], bpar[4],
                                    bpar[5] != 0.0, Minv, cor, B, ur, constrained, C, u, scale, h, dist, clearance,
                                    bpar[6], bpar[7], rowstate)
        if bpar.shape[0] > 8 and bpar[8] > 0.0:   # predictive: the prediction error's margin (row_margins)
            row_margins(Hf, J6, P, radius, dq, p_o, v_o, bpar[0], bpar[1], bpar[2], bpar[3], bpar[4], bpar[8:],
                        rowstate, h, u)
    if not (solve and ok and have_head):
        return ok, i_min, c_min, STEP_NO_QP
    # Tank row (42), (43), as EnergyTank.row (same order of operations).
    dq_sq, w_sq = (norms[2] if tank[6] != 0.0 else norms[0]), norms[1]
    d_n, dt = tank[4], tank[5]
    C[L, 0] = 0.5 * dq_sq
    C[L, 1] = -0.5 * dt * w_sq
    u[L] = 0.5 * d_n * dt * w_sq + 0.5 * tank[0] * dq_sq + tank[1] - tank[2] - tank[3]
    code = qp2_solve(C, u, scale, Hd, z_upper, qpar[0], qpar[1], qpar[2], qpar[3], z, active, info)
    if code == QP_SOLVED:
        for j in range(n):
            dtau[j] = B[j, 0] * z[0] + B[j, 1] * z[1]
    return ok, i_min, c_min, code

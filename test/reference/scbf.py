"""Numpy references of the SCBF supervisor (seed 2, eqs. 32-34 and 45), which production
computes in the compiled kernels only (kernels.barrier, .scbf, .qp2): the Lie
derivatives of h_i along q̈ = M⁻¹ (u − C q̇), the barrier constraint A_BF u ≤ b_BF and
its rows in z; the whole row assembly of a tick (barrier_rows); the QP's input terms;
the exact two-variable QP by enumeration and SCBFQP's checks around it. The tests
compare the kernels (and the supervisor) with these, to round-off, and check these
against finite differences and the seed's equations typed in.
"""
from __future__ import annotations

import numpy as np

from robot_impedance.safety.barrier import _TINY_DIST, BarrierTerms, _rsum
from robot_impedance.safety.params import BarrierParams

__all__ = ['kappa', 'barrier_lie_derivatives', 'barrier_constraint', 'nullspace_barrier_rows', 'barrier_rows',
           'input_terms', 'qp_exact', 'scbfqp']


def kappa(h, gamma: float, omega: float):
    """Extended class-K function κ(h) = γ sign(h) |h|^ω (odd extension of γ h^ω for h < 0)."""
    h = np.asarray(h, dtype=np.float64)
    if omega == 1.0:
        return gamma * h
    return gamma * np.sign(h) * np.abs(h) ** omega


def barrier_lie_derivatives(terms: BarrierTerms, Minv, coriolis, params: BarrierParams):
    """ḣ_i = Lf_i + Lg_i u along q̈ = M⁻¹ (u - C q̇) (eqs. 22, 23), head acceleration 0.

    Args:
        terms: BarrierTerms of this state.
        Minv: M⁻¹ (n, n).
        coriolis: C(q, q̇) q̇ [Nm] (n,) (`Dynamics.coriolis`).
        params: BarrierParams (φ's a_br and ε, the sliding term).

    Returns (Lf (L,) [m/s²], Lg (L, n) [m/s² per Nm]) with, per link (n̂ = Δρ/‖Δρ‖,
    v = v_rel, d = ‖Δρ‖, U the segment vector, U̇ = ω × U):

        Lf = φ'(x) n̂ᵀv + (‖v‖² - (n̂ᵀv)² - S) / d + n̂ᵀ (J̇ q̇ - J M⁻¹ C q̇)
        Lg = n̂ᵀ J M⁻¹
        S  = (Uᵀ v + d n̂ᵀ U̇)² / ‖U‖²  if ρ is interior to the segment and
             params.sliding_term, else 0.

    S is the closest point sliding along the segment (ṡ ≠ 0); it is absent from the
    seed's eq. (33), which differentiates with the material point frozen.
    (Computed as n̂ᵀ J first, (L, n), then one product with M⁻¹; n̂ᵀ J M⁻¹ C q̇ = Lg C q̇.)
    """
    d = np.maximum(terms.dist, _TINY_DIST)
    nrm = terms.drho / d[:, None]
    Lg = _rsum(nrm[:, :, None] * terms.J, 1) @ np.asarray(Minv, dtype=np.float64)
    v = terms.v_rel
    curv = _rsum(v * v, 1) - terms.ddot**2
    if params.sliding_term:
        U = terms.axis
        uu = _rsum(U * U, 1)
        t = _rsum(U * v, 1) + d * _rsum(nrm * terms.axis_dot, 1)
        S = np.where(terms.interior, t * t / np.where(uu > 0, uu, 1.0), 0.0)
        curv = curv - S
    Lf = (terms.dphi * terms.ddot + curv / d + _rsum(nrm * terms.jdot_qdot, 1)
          - Lg @ np.asarray(coriolis, dtype=np.float64))
    return Lf, Lg


def barrier_constraint(terms: BarrierTerms, Minv, coriolis, params: BarrierParams):
    """A_BF u ≤ b_BF (eqs. 29, 32, 33): ḣ_i + γ κ(h_i) ≥ 0 multiplied by ‖Δρ_i‖ > 0.

        A_BF,i = -Δρ_iᵀ J_i M⁻¹                                   (32)
        b_BF,i = a_br Δρᵀv / sqrt(2 a_br (‖Δρ‖ - D_s)) + ‖v‖² - (Δρᵀv)²/‖Δρ‖²
                 + ‖Δρ‖ γ κ(h_i) + Δρᵀ (J̇ q̇ - J M⁻¹ C q̇)  [- ‖Δρ‖ S]   (33)

    (with the regularised φ' in place of a_br / sqrt(...)). Returns (A_BF (L, n),
    b_BF (L,)) in [m²/s² per Nm], [m²/s²].
    """
    Lf, Lg = barrier_lie_derivatives(terms, Minv, coriolis, params)
    d = np.maximum(terms.dist, _TINY_DIST)
    return -d[:, None] * Lg, d * (Lf + kappa(terms.h, params.gamma, params.omega))


def nullspace_barrier_rows(A_BF, b_BF, B, u_nominal):
    """Barrier rows in z = [Δk_n, Δd_n] (eq. 34): A'_BF z ≤ b'_BF.

    With u = k^d + B z, B = Nᵀ [Z Δq, -v_N] (eq. 25, `nullspace.nullspace_input_matrix`):
    A'_BF = A_BF B, b'_BF = b_BF - A_BF k^d. `u_nominal` = k^d is the nominal input in
    the sense of eq. (21): τ^d + τ_ext - g(q) [Nm] (τ_ext an estimate, or 0).
    """
    A_BF = np.asarray(A_BF, dtype=np.float64)
    B = np.asarray(B, dtype=np.float64)
    k_d = np.asarray(u_nominal, dtype=np.float64)
    return A_BF @ B, np.asarray(b_BF, dtype=np.float64) - A_BF @ k_d


def barrier_rows(dyn, caps, p_o, v_o, bp: BarrierParams, B, u_nom, constrained):
    """The numpy code of safety.barrier.barrier + this module's barrier_lie_derivatives,
    barrier_constraint, nullspace_barrier_rows (+ the supervisor's row assembly), inlined,
    with the distance floor 1e-9 m typed in."""
    fids = [dyn.frame_id(c.link) for c in caps]
    H, J6, a6 = dyn.frames_kinematics(fids)
    L = len(caps)
    P = np.ones((L, 4, 2))
    for i, c in enumerate(caps):
        P[i, :3, 0], P[i, :3, 1] = c.p0, c.p1
    radius = np.array([c.radius for c in caps])
    dq = dyn.dq
    AB = H @ P
    O = H[:, :3, 3]
    A, Bp = AB[:, :3, 0], AB[:, :3, 1]
    U = Bp - A
    uu = (U * U).sum(1)
    num = ((p_o - A) * U).sum(1)
    s = np.minimum(np.maximum(num, 0.0) / np.maximum(uu, 1e-300), 1.0)
    rho = A + s[:, None] * U
    drho = rho - p_o
    dist = np.sqrt((drho * drho).sum(1))
    interior = (s > 0.0) & (s < 1.0) & (uu > 0.0)
    d = np.maximum(dist, 1e-9)
    nrm = drho / d[:, None]
    r = rho - O
    Ja = J6[:, 3:]
    J = J6[:, :3] - np.cross(r[:, :, None], Ja, axisa=1, axisb=1, axisc=1)
    V6 = J6 @ dq
    omega = V6[:, 3:]
    w_r = np.cross(omega, r)
    v_rel = V6[:, :3] + w_r - v_o
    jdq = a6[:, :3] + np.cross(a6[:, 3:], r) + np.cross(omega, w_r)
    axis_dot = np.cross(omega, U)
    D_s = radius + (bp.link_margin + bp.r_o)
    x = dist - D_s
    root = np.sqrt(np.maximum(2.0 * bp.a_br * np.abs(x) + bp.h_eps**2, 1e-24))
    phi = np.sign(x) * (root - bp.h_eps)
    dphi = bp.a_br / root
    ddot = (nrm * v_rel).sum(1)
    h = phi + ddot
    # Lie derivatives (32), (33)
    Lg = np.einsum('lk,lkn->ln', nrm, J) @ dyn.mass_inverse()
    curv = (v_rel * v_rel).sum(1) - ddot**2
    if bp.sliding_term:
        t = (U * v_rel).sum(1) + d * (nrm * axis_dot).sum(1)
        curv = curv - np.where(interior, t * t / np.where(uu > 0, uu, 1.0), 0.0)
    Lf = dphi * ddot + curv / d + (nrm * jdq).sum(1) - Lg @ dyn.coriolis()
    kap = bp.gamma * h if bp.omega == 1.0 else bp.gamma * np.sign(h) * np.abs(h) ** bp.omega
    A_BF, b_BF = -d[:, None] * Lg, d * (Lf + kap)
    C = A_BF @ B
    u = b_BF - A_BF @ u_nom
    C[~constrained] = 0.0
    u[~constrained] = 1.0
    scale = np.linalg.norm(A_BF, axis=1) * np.linalg.norm(B)
    return dict(C=C, u=u, scale=scale, h=h, dist=dist, clearance=dist - radius)


def input_terms(Z, N, v_N, dq_err, alpha):
    zdq = Z @ dq_err
    B = np.column_stack((N.T @ zdq, -(N.T @ v_N)))
    w = v_N - alpha * zdq
    return B, zdq, (dq_err @ dq_err, w @ w, zdq @ zdq)


def qp_exact(H, C, u, tol=1e-12):
    """safety.qp.solve_qp2_exact's enumeration, with the kernel's candidate tolerance
    tol (1 + |u_i| + ‖z‖∞)."""
    m = C.shape[0]
    hinv = 1.0 / np.diag(H)
    cands = [np.zeros(2)]
    for i in range(m):
        den = (C[i] * C[i]) @ hinv
        if den > 1e-300:
            cands.append(C[i] * hinv * (u[i] / den))
    for i in range(m):
        for k in range(i + 1, m):
            a, b = C[i], C[k]
            det = a[0] * b[1] - a[1] * b[0]
            if abs(det) > 1e-12:
                cands.append(np.array(((u[i] * b[1] - u[k] * a[1]) / det, (a[0] * u[k] - b[0] * u[i]) / det)))
    best = None
    for z in cands:
        if np.all(C @ z <= u + tol * (1 + np.abs(u) + np.abs(z).max())):
            f = 0.5 * z @ H @ z
            if best is None or f < best[0]:
                best = (f, z)
    return None if best is None else best[1]


def scbfqp(C, u, scale, beta, z_upper, fm=1e-8, zero_tol=1e-9, active_tol=1e-6):
    """SCBFQP's preparation and checks around the exact solve: (status, z, active)."""
    if not (np.isfinite(C).all() and np.isfinite(u).all() and np.isfinite(scale).all()):
        return 'failed', None, None
    norms = np.linalg.norm(C, axis=1)
    zero = norms <= zero_tol * scale
    if (zero & (u < 0)).any():
        return 'infeasible', None, None
    sc = np.where(zero, 1.0, norms)
    Cn = np.where(zero[:, None], 0.0, C / sc[:, None])
    un = np.where(zero, 1.0, u / sc)
    fin = np.isfinite(z_upper)
    Ce = np.vstack((Cn[~zero], np.eye(2)[fin]))
    ue = np.concatenate((un[~zero], z_upper[fin])) - fm
    z = qp_exact(np.diag((1.0, beta**2)), Ce, ue)
    if z is None:
        return 'infeasible', None, None
    slack = np.concatenate((un - Cn @ z, z_upper - z))
    if slack.min() < 0:
        return 'failed', z, None
    return 'solved', z, slack <= active_tol + fm

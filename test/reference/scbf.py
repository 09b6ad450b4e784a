"""Numpy references of the SCBF supervisor's rows (seed 2, eqs. 32-34), which production
computes in the compiled kernels.barrier.barrier_rows only: the Lie derivatives of h_i
along q̈ = M⁻¹ (u − C q̇), the barrier constraint A_BF u ≤ b_BF and its rows in z. The
tests compare the kernel (and the supervisor) with these, to round-off, and check these
against finite differences and the seed's equations typed in.
"""
from __future__ import annotations

import numpy as np

from robot_impedance.safety.barrier import _TINY_DIST, BarrierTerms, _rsum
from robot_impedance.safety.params import BarrierParams

__all__ = ['kappa', 'barrier_lie_derivatives', 'barrier_constraint', 'nullspace_barrier_rows']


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

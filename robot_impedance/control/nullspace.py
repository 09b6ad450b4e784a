"""Park's null-space decomposition and the null-space compliance of seed 2.

Seed 2: J. M. Salt Ducaju et al., "Null-Space Compliance Variation for Safe
Human-Robot Collaboration in Redundant Manipulators using Safety Control Barrier
Functions", IROS 2023. Equations (3)-(6), (15), (17)-(19), (25) are implemented here, q_D
of eq. (16) in robot_impedance.control.desired_configuration; every choice is written
down in docs/SEED2.md.

Notation (all joint-space quantities in the order of `RobotDescription.joint_names`):
  n   number of joints (7), m task dimension (6 for a pose task, 3 for a position
      task), r = n - m the degree of redundancy.
  J   (m, n) task Jacobian, LOCAL_WORLD_ALIGNED (`Dynamics.frame_jacobian`).
  Z   (r, n) rows spanning N(J): J Zᵀ = 0 (eq. 5). Here always ORTHONORMAL rows
      (Z Zᵀ = I_r), so Z Δq [rad] and v_N [rad/s] keep joint-space units.
  N   (r, n) null-space Jacobian N = (Z M Zᵀ)⁻¹ Z M (eq. 6 with W = M), v_N = N q̇.
  M_N (r, r) null-space inertia M_N = Z M Zᵀ [kg m²] (eqs. 10, 17, 18; derivation in
      docs/SEED2.md: it is the inertia of the kinetic energy ½ v_Nᵀ M_N v_N of a pure
      null-space motion q̇ = Zᵀ v_N, and equals (N M⁻¹ Nᵀ)⁻¹).

Basis invariance (why the basis choice is not safety-critical, but continuity still
matters for logs and for Z-dependent gains): with orthonormal Z and SCALAR k_n, d_n,
replacing Z by R Z (R orthogonal r x r, e.g. a sign flip) maps N -> R N and v_N -> R v_N
but leaves Nᵀ k_n Z Δq, Nᵀ d_n v_N, ‖Z Δq‖, ‖v_N - α Z Δq‖ and Zᵀ M_N v_N unchanged.
So the torque (15), the QP rows (34), (42) and the Lyapunov function (18) depend on
N(J) only. `null_basis` nevertheless returns a basis that is continuous along a
trajectory, so that the logged Z Δq and v_N are continuous too.

Pure module: numpy and robot_impedance.model.dynamics only; no ROS.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from robot_impedance.model.dynamics import Dynamics
from robot_impedance.kernels import nullspace as _kn
# q_D of eq. (16): part of this module's names (__all__), the tests import them from here
from robot_impedance.control.desired_configuration import QDSolveError, pose_error, solve_qD

__all__ = [
    'SingularJacobianError',
    'QDSolveError',
    'null_basis',
    'NullBasisTracker',
    'NullSpaceTerms',
    'null_projector_terms',
    'nullspace_torque',
    'cartesian_compliance_tick',
    'nullspace_input_matrix',
    'alpha_bound',
    'nullspace_coriolis',
    'estimate_kC',
    'pose_error',
    'solve_qD',
]

# σ_min(J) / σ_max(J) below which the task Jacobian is treated as singular.
COND_TOL = 1e-6


class SingularJacobianError(ValueError):
    """The task Jacobian is (numerically) rank deficient: N(J) is not r-dimensional."""


_F64 = np.dtype(np.float64)


def _f64(a) -> np.ndarray:
    """np.asarray(a, dtype=np.float64), without the call for a float64 ndarray (per tick)."""
    return a if type(a) is np.ndarray and a.dtype is _F64 else np.asarray(a, dtype=np.float64)


# --------------------------------------------------------------------------- basis


def _check_J(J) -> np.ndarray:
    return _check_J2(J)[0]


def _check_J2(J) -> tuple[np.ndarray, float]:
    """(J as float64, ‖J‖_F²), or ValueError."""
    J = np.asarray(J, dtype=np.float64)
    if J.ndim != 2 or J.shape[0] >= J.shape[1]:
        raise ValueError(f'J must be (m, n) with m < n (a redundant task), got shape {J.shape}')
    fro2 = float((J * J).sum())
    if not math.isfinite(fro2) and not np.all(np.isfinite(J)):
        raise ValueError('J must be finite')
    return J, fro2


def _check_rank(J: np.ndarray, cond_tol: float) -> None:
    s = np.linalg.svd(J, compute_uv=False)
    if s[0] == 0.0 or s[-1] < cond_tol * s[0]:
        ratio = s[-1] / s[0] if s[0] > 0 else 0.0
        raise SingularJacobianError(
            f'task Jacobian is singular: sigma_min/sigma_max = {ratio:.3e} < {cond_tol:.1e} '
            f'(singular values {np.array2string(s, precision=3)}); N(J) is not {J.shape[1] - J.shape[0]}-dimensional'
        )


def _cofactor_null_vector(J: np.ndarray) -> np.ndarray:
    """Generalised cross product of the m = n-1 rows of J (unnormalised), shape (n,)
    (numpy form; `null_basis` uses its kernel, kernels.nullspace.cofactor_null).

    z_j = (-1)^j det(J without column j) (0-based j). Laplace expansion of the (n, n)
    matrix [aᵀ; J] along its first row gives aᵀ z = det([aᵀ; J]); with a = any row of
    J the matrix has two equal rows, so J z = 0. z is a polynomial in the entries of
    J, hence smooth in q; ‖z‖ = sqrt(det(J Jᵀ)) vanishes only where J loses rank.
    """
    idx, signs = _cofactor_tables(J.shape[1])
    return signs * np.linalg.det(J[:, idx].transpose(1, 0, 2))  # minors (n, n-1, n-1)


_COFACTOR_TABLES: dict[int, tuple[np.ndarray, np.ndarray]] = {}


def _cofactor_tables(n: int) -> tuple[np.ndarray, np.ndarray]:
    """Column indices of J without column j (n, n-1) and the signs (-1)^j, cached."""
    t = _COFACTOR_TABLES.get(n)
    if t is None:
        idx = np.array([[k for k in range(n) if k != j] for j in range(n)])
        signs = np.where(np.arange(n) % 2 == 0, 1.0, -1.0)
        t = _COFACTOR_TABLES[n] = (idx, signs)
    return t


def _null_projector(J: np.ndarray) -> np.ndarray:
    """Orthogonal projector onto N(J): I - Jᵀ (J Jᵀ)⁻¹ J, (n, n) (J full row rank)."""
    n = J.shape[1]
    return np.eye(n) - J.T @ np.linalg.solve(J @ J.T, J)


def _procrustes(Y: np.ndarray, ref_scale: float, cond_tol: float) -> np.ndarray:
    """Löwdin orthonormalisation (Y Yᵀ)^(-1/2) Y of the rows of Y (r, n).

    ref_scale: mean squared row norm of the reference before projection; Y must keep
    a fraction cond_tol of it in every direction.
    """
    w, V = np.linalg.eigh(Y @ Y.T)
    if w[0] <= cond_tol**2 * max(w[-1], ref_scale, 1e-300):
        raise SingularJacobianError(
            f'reference basis is (nearly) orthogonal to N(J): eigenvalues of Y Yᵀ {w}; '
            'the step since the reference was too large, or the reference is invalid'
        )
    return (V * (1.0 / np.sqrt(w))) @ V.T @ Y


def null_basis(J, reference=None, *, cond_tol: float = COND_TOL) -> np.ndarray:
    """Orthonormal rows Z (r, n) spanning N(J), continuous along a trajectory (eq. 5).

    Args:
        J: (m, n) task Jacobian, m < n, full row rank.
        reference: (r, n) basis of the previous tick (optional, used only for r > 1).
        cond_tol: σ_min(J)/σ_max(J) below which J counts as singular.

    Construction:
      * r = 1 (6-D pose task on 7 joints, the Panda case of seed 2): the generalised
        cross product (cofactor vector) of the rows of J, normalised to unit length.
        It is a smooth function of J alone (no state, no sign ambiguity): the sign is
        that of det([zᵀ; J]) > 0. `reference` is ignored.
      * r > 1 (e.g. a 3-D position task, r = 4, the LWR4 case of seed 1): the
        orthonormal basis of N(J) closest (Frobenius norm) to `reference`, i.e. the
        Löwdin/Procrustes orthonormalisation of the projected reference rows
        Y = reference (I - J⁺J). Passing the previous tick's Z makes the basis a
        minimal-rotation transport of the previous one, so it is continuous along
        any trajectory that keeps J full rank (use `NullBasisTracker`). Without a
        reference the rows of Vᵀ of the SVD of J are returned (valid, but their
        orientation is arbitrary: only for a first tick).

    Returns Z with J Zᵀ = 0 and Z Zᵀ = I_r (to round-off).

    Raises:
        SingularJacobianError: σ_min(J)/σ_max(J) < cond_tol (near a task singularity
            N(J) changes dimension and no continuous r-dimensional basis exists), or
            the reference is nearly orthogonal to N(J).
        ValueError: bad shapes or non-finite entries.
    """
    J = _f64(J)
    if J.ndim == 2 and J.shape[1] - J.shape[0] == 1:
        # r = 1: the cofactor vector in one kernel (kernels.nullspace.cofactor_null), then
        # the same finiteness and rank tests (_check_r1).
        Z = np.empty((1, J.shape[1]))
        zn, fro2 = _kn.cofactor_null(J, Z[0])
        _check_r1(J, zn, fro2, cond_tol)
        return Z
    J, fro2 = _check_J2(J)
    m, n = J.shape
    r = n - m
    _check_rank(J, cond_tol)
    if reference is None:
        _, _, Vt = np.linalg.svd(J)
        return Vt[m:].copy()
    ref = np.asarray(reference, dtype=np.float64)
    if ref.shape != (r, n):
        raise ValueError(f'reference must have shape ({r}, {n}), got {ref.shape}')
    return _procrustes(ref @ _null_projector(J), float(np.einsum('ij,ij->', ref, ref)) / r, cond_tol)


class NullBasisTracker:
    """Stateful wrapper of `null_basis` that feeds back the previous tick's basis.

    For r = 1 it is stateless (cofactor basis). For r > 1 the first call (or the
    first after `reset`) seeds the basis from `initial` if given, else from the SVD;
    later calls transport it (`null_basis(J, reference=previous)`).
    """

    def __init__(self, *, initial=None, cond_tol: float = COND_TOL) -> None:
        self.cond_tol = float(cond_tol)
        self._initial = None if initial is None else np.asarray(initial, dtype=np.float64).copy()
        self._Z: np.ndarray | None = None

    @property
    def basis(self) -> np.ndarray | None:
        """The last basis returned (copy), or None."""
        return None if self._Z is None else self._Z.copy()

    def reset(self) -> None:
        self._Z = None

    def update(self, J) -> np.ndarray:
        ref = self._Z if self._Z is not None else self._initial
        Z = null_basis(J, ref, cond_tol=self.cond_tol)
        self._Z = Z
        return Z.copy()


# ------------------------------------------------------------ projector terms


@dataclass(frozen=True, eq=False)
class NullSpaceTerms:
    """Park's null-space quantities at one tick (seed 2, eqs. 5, 6, 10, 19).

    Attributes:
        Z: (r, n) orthonormal basis of N(J) (eq. 5).
        N: (r, n) null-space Jacobian (Z M Zᵀ)⁻¹ Z M (eq. 6, W = M).
        v_N: (r,) null-space velocity N q̇ [rad/s] (eq. 6).
        M_N: (r, r) null-space inertia Z M Zᵀ [kg m²] (eqs. 10, 17, 18).
        lambda_max: largest eigenvalue of Zᵀ M_N Z [kg m²] (λ_{M,M_Z} of eq. 19).
    """

    Z: np.ndarray
    N: np.ndarray
    v_N: np.ndarray
    M_N: np.ndarray
    lambda_max: float


def _ro(a: np.ndarray) -> np.ndarray:
    a.setflags(write=False)
    return a


def null_projector_terms(M, J, Z, dq, *, check_tol: float = 1e-8) -> NullSpaceTerms:
    """N, v_N, M_N of Park's decomposition for W = M (seed 2, eqs. 5, 6, 10).

    Args:
        M: (n, n) joint-space inertia [kg m²] (`Dynamics.mass`).
        J: (m, n) task Jacobian of the same tick; used to check J Zᵀ ≈ 0 (a Z of
            another tick is a bug, reported as ValueError).
        Z: (r, n) basis from `null_basis`; must have orthonormal rows (checked).
        dq: (n,) joint velocity [rad/s].
        check_tol: max |J Zᵀ| / max(1, |J|) and max |Z Zᵀ - I| accepted.

    With W = M the projected torque Nᵀ F_N produces no task acceleration:
    J M⁻¹ Nᵀ = J Zᵀ (Z M Zᵀ)⁻¹ = 0 (dynamic consistency, seed 2 §II-B, [19]).
    """
    M, J, Z, dq = _f64(M), _f64(J), _f64(Z), _f64(dq)
    n = M.shape[0]
    if M.shape != (n, n) or J.ndim != 2 or J.shape[1] != n or Z.ndim != 2 or Z.shape[1] != n or dq.shape != (n,):
        raise ValueError(f'shapes: M {M.shape}, J {J.shape}, Z {Z.shape}, dq {dq.shape} are inconsistent')
    if Z.shape[0] + J.shape[0] != n:
        raise ValueError(f'Z has {Z.shape[0]} rows, expected n - m = {n - J.shape[0]}')
    r = Z.shape[0]
    if r == 1:
        # The checks' maxima and the projector terms in one kernel (kernels.nullspace.
        # checked_projector_r1); the same tests on them.
        N = np.empty((1, n))
        jz, jmax, zz, m_n, v = _kn.checked_projector_r1(M, J, Z, dq, N)
        if not (jz <= check_tol * max(1.0, jmax) and abs(zz - 1.0) <= check_tol):
            raise ValueError(f'Z must be orthonormal rows spanning N(J): max|J Zᵀ| = {jz:.3e}, '
                             f'max|Z Zᵀ - I| = {abs(zz - 1.0):.3e} (a basis of another tick?)')
        return _terms_r1(Z.copy(), N, m_n, v)
    jz = float(np.abs(J @ Z.T).max())
    oz = float(np.abs(Z @ Z.T - np.eye(r)).max())
    if not (jz <= check_tol * max(1.0, float(np.abs(J).max())) and oz <= check_tol):
        raise ValueError(f'Z must be orthonormal rows spanning N(J): max|J Zᵀ| = {jz:.3e}, '
                         f'max|Z Zᵀ - I| = {oz:.3e} (a basis of another tick?)')
    return _projector_terms(M, Z, dq)


def _projector_terms(M: np.ndarray, Z: np.ndarray, dq: np.ndarray) -> NullSpaceTerms:
    """`null_projector_terms` without its argument checks, for a caller whose Z comes
    from `null_basis` of this tick's J (float64 arrays of consistent shapes)."""
    r = Z.shape[0]
    if r == 1:  # one kernel (kernels.nullspace.projector_r1): N = Z M / (Z M Zᵀ), v_N = N q̇
        N = np.empty((1, Z.shape[1]))
        m_n, v = _kn.projector_r1(Z, M, dq, N)
        return _terms_r1(Z.copy(), N, m_n, v)
    ZM = Z @ M
    M_N = ZM @ Z.T
    M_N = 0.5 * (M_N + M_N.T)
    N = np.linalg.solve(M_N, ZM)
    # Z orthonormal: the nonzero eigenvalues of Zᵀ M_N Z are those of M_N.
    lam = float(np.linalg.eigvalsh(M_N)[-1])
    v_N = N @ dq
    return NullSpaceTerms(Z=_ro(Z.copy()), N=_ro(N), v_N=_ro(v_N), M_N=_ro(M_N), lambda_max=lam)


_ZEROS_NN = np.zeros((1, 1))
_ZEROS_N = np.zeros(1)


def _terms_r1(Z: np.ndarray, N: np.ndarray, m_n: float, v: float) -> NullSpaceTerms:
    """NullSpaceTerms (read-only arrays) of the r = 1 kernels' outputs. Built without the
    frozen dataclass' __init__ (one object.__setattr__ per field): same object."""
    t = object.__new__(NullSpaceTerms)
    t.__dict__.update(Z=_ro(Z), N=_ro(N), v_N=_ro(np.array((v,))), M_N=_ro(np.array(((m_n,),))), lambda_max=m_n)
    return t


def _check_r1(J: np.ndarray, zn: float, fro2: float, cond_tol: float) -> None:
    """null_basis' checks for r = 1 from the kernel's ‖z‖ and ‖J‖_F² (ValueError for a
    non-finite J, SingularJacobianError for a (near-)singular one)."""
    if not math.isfinite(fro2) and not np.all(np.isfinite(J)):
        raise ValueError('J must be finite')
    # ‖z‖ = Π σ_i, so σ_min/σ_max ≥ ‖z‖ / ‖J‖_F^m: only near a singularity is the
    # (costlier) exact SVD check needed.
    fro = math.sqrt(fro2)
    if not (fro > 0.0 and zn >= cond_tol * fro ** J.shape[0]):
        _check_rank(J, cond_tol)


def cartesian_compliance_tick(dyn: Dynamics, J, jdq, pose, ref, q, dq, q_D, K6, D6, decouple: bool, k_n: float,
                              d_n: float, delta=None, *, cond_tol: float = COND_TOL):
    """The torque of seed 2's Cartesian impedance with null-space compliance (laws.
    CartesianNullspaceCompliance, eqs. 14, 8, 15, 25) for r = 1, in one kernel call:

        τ = Jᵀ (K e + D (ξ̇_D − J q̇) [+ Λ (J M⁻¹ C q̇ − J̇ q̇)]) + g + Nᵀ (k_n Z Δq − d_n v_N)
            [+ Nᵀ (Δk_n Z Δq − Δd_n v_N)]

    Args: dyn updated at (q, dq); J its 6 × n pose Jacobian of the tool (m = n − 1),
    jdq its J̇ q̇ (6,) (read only with decouple); pose = (p, R) of the tool,
    ref = (p_D, R_D, v_D, ω_D); q_D (n,); K6, D6 the diagonals of K, D; decouple: the
    bracketed Coriolis compensation; delta = (Δk_n, Δd_n) or None. Returns (τ (n,),
    e = [p_D − p; log(R_D Rᵀ)] (6,), NullSpaceTerms,
    Δq = q_D − q). Z is null_basis(J) (same checks: ValueError for a non-finite J,
    SingularJacobianError near a singularity), the terms those of null_projector_terms.
    """
    n = J.shape[1]
    p, R = pose
    p_D, R_D, v_D, w_D = ref
    if decouple:
        Minv, cor = dyn.mass_inverse(), dyn.coriolis()
    else:  # not read by the kernel
        Minv, cor, jdq = _ZEROS_NN, _ZEROS_N, _ZEROS_N
    dk, dd = (0.0, 0.0) if delta is None else (float(delta[0]), float(delta[1]))
    tau = np.empty(n)
    e = np.empty(6)
    Z = np.empty((1, n))
    N = np.empty((1, n))
    dq_err = np.empty(n)
    zn, fro2, m_n, v, ok = _kn.cartesian_tick(J, Minv, cor, jdq, dyn.mass(), dyn.gravity(), p, R, p_D, R_D, v_D,
                                              w_D, dq, q, q_D, K6, D6, decouple, k_n, d_n, dk, dd, tau, e, Z, N,
                                              dq_err)
    if not ok:
        raise np.linalg.LinAlgError('Singular matrix')  # J M⁻¹ Jᵀ exactly singular, as np.linalg.inv
    _check_r1(J, zn, fro2, cond_tol)
    return tau, e, _terms_r1(Z, N, m_n, v), dq_err


def nullspace_torque(terms: NullSpaceTerms, dq_err, k_n: float, d_n: float) -> np.ndarray:
    """τ_ns = Nᵀ (k_n Z Δq - d_n v_N) [Nm], (n,) (seed 2, eq. 15).

    dq_err = Δq = q_D - q [rad]; k_n [Nm/rad], d_n [Nm s/rad] scalars.
    """
    dq_err = np.asarray(dq_err, dtype=np.float64)
    if terms.N.shape[0] == 1:  # r = 1: a scalar times the single row of N
        return (k_n * float(terms.Z[0] @ dq_err) - d_n * float(terms.v_N[0])) * terms.N[0]
    return terms.N.T @ (k_n * (terms.Z @ dq_err) - d_n * terms.v_N)


def nullspace_input_matrix(terms: NullSpaceTerms, dq_err) -> np.ndarray:
    """B = Nᵀ [Z Δq, -v_N], (n, 2): Δτ_ns = B z for z = [Δk_n, Δd_n] (seed 2, eqs. 25, 34)."""
    dq_err = np.asarray(dq_err, dtype=np.float64)
    return np.column_stack((terms.N.T @ (terms.Z @ dq_err), -(terms.N.T @ terms.v_N)))


# --------------------------------------------------------------- eq. (19)


def alpha_bound(k_n: float, d_n: float, lambda_max: float, k_C: float, zdq_norm: float) -> float:
    """Right-hand side of Lemma III.1's condition (seed 2, eq. 19) [1/s].

    min( sqrt(k_n / λ), 2 k_n / d_n, d_n / (2 (λ + k_C ‖Z Δq‖)) ) with λ = λ_{M,M_Z}
    [kg m²], k_n [Nm/rad], d_n [Nm s/rad], k_C [kg m²/rad] (eq. 20), ‖Z Δq‖ [rad].
    α must be strictly below it. To pick one constant α for a whole task, evaluate it
    with the largest λ over the workspace, the smallest stiffness and damping the QP
    may command (k_n + Δk_n ≥ ε_k, ...) and ‖Z Δq‖ ≤ ‖q_upper - q_lower‖.
    """
    isf = math.isfinite
    if not (isf(k_n) and isf(d_n) and isf(lambda_max) and isf(k_C) and isf(zdq_norm)) or k_n <= 0 or d_n <= 0 \
            or lambda_max <= 0 or k_C < 0 or zdq_norm < 0:
        vals = (k_n, d_n, lambda_max, k_C, zdq_norm)
        raise ValueError(f'alpha_bound needs k_n, d_n, lambda_max > 0 and k_C, |Z dq| >= 0, got {vals}')
    return min(math.sqrt(k_n / lambda_max), 2.0 * k_n / d_n, d_n / (2.0 * (lambda_max + k_C * zdq_norm)))


def nullspace_coriolis(M, C, Z, Zdot) -> np.ndarray:
    """Null-space Coriolis matrix C_N = Z (C Zᵀ + M Żᵀ) [kg m²/s], (r, r) (eq. 10).

    Projecting M q̈ + C q̇ + g = τ with Z (Z M J̄ = 0, Z Nᵀ = I) along a pure
    null-space motion q̇ = Zᵀ v_N gives M_N v̇_N + C_N v_N + Z g = F_N; this equals Ott's
    Λ_N (N M⁻¹ C - Ṅ) Zᵀ because Ṅ Zᵀ = -N Żᵀ. Then Ṁ_N - 2 C_N is skew-symmetric.
    """
    return Z @ (C @ Z.T + M @ Zdot.T)


def estimate_kC(desc, frame: str, kind: str = 'pose', *, n_samples: int = 200, seed: int = 0,
                fd_step: float = 1e-6) -> float:
    """Sampled estimate of k_C in eq. (20): ‖C_N(q, q̇) w‖ ≤ k_C ‖q̇‖ ‖w‖ [kg m²/rad].

    C_N(q, q̇) is linear in q̇: C_N = Σ_j q̇_j C_j with C_j = C_N(q, e_j). For each sampled
    q (uniform in the joint limits, seeded) the bound sqrt(Σ_j ‖C_j‖₂²) ≥ sup_{‖q̇‖=1}
    ‖C_N(q, q̇)‖₂ is taken (exact for r = 1), Ż along e_j by central differences of
    `null_basis` (r > 1: transported from Z(q)). The maximum over the samples is an
    estimate, not a proof: multiply it by a safety factor before using it in eq. (19).
    Uses its own Dynamics instance (the caller's is untouched); samples where the
    task is singular are skipped.
    """
    dyn = Dynamics(desc)
    rng = np.random.default_rng(seed)
    n = dyn.nq
    worst = 0.0
    E = np.eye(n)
    for _ in range(n_samples):
        q = rng.uniform(desc.q_lower, desc.q_upper)
        dyn.update(q, np.zeros(n))
        try:
            Z = null_basis(dyn.frame_jacobian(frame, kind))
        except SingularJacobianError:
            continue
        M = dyn.mass()
        total = 0.0
        for j in range(n):
            dyn.update(q + fd_step * E[j], np.zeros(n))
            Zp = null_basis(dyn.frame_jacobian(frame, kind), Z)
            dyn.update(q - fd_step * E[j], np.zeros(n))
            Zm = null_basis(dyn.frame_jacobian(frame, kind), Z)
            dyn.update(q, E[j])
            Cj = nullspace_coriolis(M, dyn.coriolis_matrix(), Z, (Zp - Zm) / (2 * fd_step))
            total += np.linalg.norm(Cj, 2) ** 2
        worst = max(worst, math.sqrt(total))
    return worst

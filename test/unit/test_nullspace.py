"""Park's null-space decomposition (seed 2, eqs. 3-6, 10, 15-19) and q_D (eq. 16).

Pure tests (no ROS), seeded. Both robots: the Panda with its 6-D tool pose task
(r = 1, seed 2) and the LWR4 with its 3-D tool position task (r = 4, seed 1).
Run: .venv/bin/python -m pytest -q test/unit/test_nullspace.py
"""
from __future__ import annotations

import math

import numpy as np
import pytest

from robot_impedance.model.dynamics import Dynamics
from robot_impedance.control.nullspace import (
    NullBasisTracker,
    QDSolveError,
    SingularJacobianError,
    alpha_bound,
    null_basis,
    null_projector_terms,
    nullspace_coriolis,
    nullspace_input_matrix,
    nullspace_torque,
    pose_error,
    solve_qD,
)
from robot_impedance.model.robots import load_robot

SEED = 20240612
CASES = {'panda': 'pose', 'lwr4': 'position'}  # robot -> task kind


class Robot:
    def __init__(self, name: str) -> None:
        self.name = name
        self.desc = load_robot(name)
        self.dyn = Dynamics(self.desc)
        self.kind = CASES[name]
        self.frame = self.desc.tool_frame
        self.lo = np.asarray(self.desc.q_lower)
        self.hi = np.asarray(self.desc.q_upper)
        self.mid = 0.5 * (self.lo + self.hi)

    def jac(self, q, dq=None):
        self.dyn.update(q, np.zeros(7) if dq is None else dq)
        return self.dyn.frame_jacobian(self.frame, self.kind)

    def target(self, q):
        self.dyn.update(q, np.zeros(7))
        p, R = self.dyn.frame_pose(self.frame)
        return (p, R) if self.kind == 'pose' else p

    def random_q(self, rng, margin=0.15):
        return rng.uniform(self.lo + margin, self.hi - margin)


@pytest.fixture(scope='module', params=list(CASES))
def robot(request) -> Robot:
    return Robot(request.param)


def trajectory(robot: Robot, rng, steps=2000, T=4.0):
    """A smooth joint trajectory q(t) = c + a sin(2π f t + φ) inside the limits."""
    c = robot.random_q(rng, margin=0.6)
    a = rng.uniform(0.2, 0.5, 7)
    f = rng.uniform(0.1, 0.4, 7)
    ph = rng.uniform(0, 2 * math.pi, 7)
    t = np.linspace(0.0, T, steps)
    return np.clip(c + a * np.sin(2 * math.pi * f * t[:, None] + ph), robot.lo, robot.hi)


# ------------------------------------------------------------------ basis


def test_null_basis_spans_null_space(robot):
    rng = np.random.default_rng(SEED)
    r = 7 - (6 if robot.kind == 'pose' else 3)
    for _ in range(50):
        J = robot.jac(robot.random_q(rng))
        Z = null_basis(J)
        assert Z.shape == (r, 7)
        assert np.abs(J @ Z.T).max() < 1e-12 * max(1.0, np.abs(J).max())
        np.testing.assert_allclose(Z @ Z.T, np.eye(r), atol=1e-12)
        # [J; Z] is square and invertible: Z completes the row space of J.
        s = np.linalg.svd(np.vstack((J, Z)), compute_uv=False)
        assert s[-1] > 1e-6


def test_null_basis_continuous_along_trajectory(robot):
    """No sign flip or rotation between ticks: ‖Z_k - Z_{k-1}‖ is O(‖q_k - q_{k-1}‖).

    r = 1: the stateless cofactor basis; r = 4: the tracker (Procrustes transport).
    The same trajectory through an SVD basis is reported for comparison.
    """
    rng = np.random.default_rng(SEED + 1)
    tracker = NullBasisTracker()
    worst_ratio = 0.0
    svd_jumps = 0
    Z_prev = svd_prev = q_prev = None
    for q in trajectory(robot, rng):
        J = robot.jac(q)
        Z = tracker.update(J)
        _, _, Vt = np.linalg.svd(J)
        svd = Vt[J.shape[0]:]
        if Z_prev is not None:
            dq = np.linalg.norm(q - q_prev)
            worst_ratio = max(worst_ratio, np.linalg.norm(Z - Z_prev) / max(dq, 1e-12))
            svd_jumps += int(np.linalg.norm(svd - svd_prev) > 0.1)
        Z_prev, svd_prev, q_prev = Z, svd, q
    print(f'\n{robot.name}: max ‖ΔZ‖/‖Δq‖ = {worst_ratio:.2f} (smooth basis); SVD basis jumps: {svd_jumps}')
    assert worst_ratio < 20.0  # a flip would give ‖ΔZ‖ ≈ 2 over ‖Δq‖ ~ 1e-3: ratio ~ 2000


def test_cofactor_basis_is_stateless_for_r1():
    r = Robot('panda')
    rng = np.random.default_rng(SEED + 2)
    q = r.random_q(rng)
    J = r.jac(q)
    Z1 = null_basis(J)
    Z2 = null_basis(J, reference=-Z1)  # the reference is ignored for r = 1
    np.testing.assert_array_equal(Z1, Z2)
    # Orientation: det([z; J]) > 0 (the cofactor convention).
    assert np.linalg.det(np.vstack((Z1, J))) > 0


def test_singular_jacobian_is_reported():
    rng = np.random.default_rng(SEED + 3)
    J = rng.normal(size=(6, 7))
    J[5] = J[4]  # rank 5
    with pytest.raises(SingularJacobianError, match='singular'):
        null_basis(J)
    J3 = rng.normal(size=(3, 7))
    J3[2] = 2.0 * J3[0]
    with pytest.raises(SingularJacobianError):
        null_basis(J3)
    with pytest.raises(ValueError):
        null_basis(np.full((6, 7), np.nan))
    with pytest.raises(ValueError):
        null_basis(rng.normal(size=(7, 7)))


def test_tracker_rejects_a_reference_orthogonal_to_the_null_space():
    rng = np.random.default_rng(SEED + 4)
    J = rng.normal(size=(3, 7))
    # Reference rows inside the row space of J: their projection on N(J) vanishes.
    ref = np.vstack((J, J[:1] + J[1:2])) / 3.0
    with pytest.raises(SingularJacobianError, match='orthogonal'):
        null_basis(J, reference=ref)


# --------------------------------------------------------- projector terms


def test_projector_terms_dynamically_consistent(robot):
    """N Zᵀ = I, J M⁻¹ Nᵀ = 0, M_N = Z M Zᵀ = (N M⁻¹ Nᵀ)⁻¹, kinetic-energy split."""
    rng = np.random.default_rng(SEED + 5)
    for _ in range(30):
        q = robot.random_q(rng)
        dq = rng.normal(size=7)
        J = robot.jac(q, dq)
        M = robot.dyn.mass()
        Minv = np.linalg.inv(M)
        Z = null_basis(J)
        t = null_projector_terms(M, J, Z, dq)
        r = Z.shape[0]
        np.testing.assert_allclose(t.N @ Z.T, np.eye(r), atol=1e-10)
        # Null-space torque Nᵀ F_N gives no task acceleration (W = M).
        assert np.abs(J @ Minv @ t.N.T).max() < 1e-10
        np.testing.assert_allclose(t.M_N, Z @ M @ Z.T, atol=1e-12)
        np.testing.assert_allclose(np.linalg.inv(t.N @ Minv @ t.N.T), t.M_N, rtol=1e-9, atol=1e-12)
        # q̇ = J̄ ξ̇ + Zᵀ v_N with J̄ = M⁻¹Jᵀ Λ, and ½q̇ᵀMq̇ = ½ξ̇ᵀΛξ̇ + ½v_Nᵀ M_N v_N.
        Lam = np.linalg.inv(J @ Minv @ J.T)
        xi_dot = J @ dq
        np.testing.assert_allclose(Minv @ J.T @ Lam @ xi_dot + Z.T @ t.v_N, dq, atol=1e-9)
        np.testing.assert_allclose(dq @ M @ dq, xi_dot @ Lam @ xi_dot + t.v_N @ t.M_N @ t.v_N, rtol=1e-9)
        np.testing.assert_allclose(t.lambda_max, np.linalg.eigvalsh(Z.T @ t.M_N @ Z).max(), rtol=1e-10)
        assert not t.N.flags.writeable


def test_projector_terms_reject_a_foreign_basis(robot):
    rng = np.random.default_rng(SEED + 6)
    J1 = robot.jac(robot.random_q(rng))
    Z1 = null_basis(J1)
    q2 = robot.random_q(rng)
    J2 = robot.jac(q2)
    with pytest.raises(ValueError, match='N\\(J\\)'):
        null_projector_terms(robot.dyn.mass(), J2, Z1, np.zeros(7))
    with pytest.raises(ValueError, match='orthonormal'):
        null_projector_terms(robot.dyn.mass(), J2, 2.0 * null_basis(J2), np.zeros(7))


def test_torque_is_basis_invariant(robot):
    """With orthonormal Z and scalar gains, Z -> R Z (R orthogonal) changes nothing."""
    rng = np.random.default_rng(SEED + 7)
    q = robot.random_q(rng)
    dq = rng.normal(size=7)
    J = robot.jac(q, dq)
    M = robot.dyn.mass()
    Z = null_basis(J)
    r = Z.shape[0]
    R, _ = np.linalg.qr(rng.normal(size=(r, r)))
    dq_err = rng.normal(scale=0.3, size=7)
    a = null_projector_terms(M, J, Z, dq)
    b = null_projector_terms(M, J, R @ Z, dq)
    np.testing.assert_allclose(nullspace_torque(a, dq_err, 12.0, 3.0),
                               nullspace_torque(b, dq_err, 12.0, 3.0), atol=1e-10)
    np.testing.assert_allclose(nullspace_input_matrix(a, dq_err), nullspace_input_matrix(b, dq_err), atol=1e-10)
    w_a = a.v_N - 0.3 * a.Z @ dq_err
    w_b = b.v_N - 0.3 * b.Z @ dq_err
    np.testing.assert_allclose(w_a @ w_a, w_b @ w_b, rtol=1e-10)


def test_torque_matches_eq15_and_eq25(robot):
    rng = np.random.default_rng(SEED + 8)
    q = robot.random_q(rng)
    dq = rng.normal(size=7)
    J = robot.jac(q, dq)
    t = null_projector_terms(robot.dyn.mass(), J, null_basis(J), dq)
    dq_err = rng.normal(scale=0.3, size=7)
    k, d, dk, dd = 10.0, 2.0, -3.0, 1.5
    B = nullspace_input_matrix(t, dq_err)
    np.testing.assert_allclose(nullspace_torque(t, dq_err, k + dk, d + dd),
                               nullspace_torque(t, dq_err, k, d) + B @ np.array((dk, dd)), atol=1e-12)
    np.testing.assert_allclose(nullspace_torque(t, dq_err, k, d),
                               t.N.T @ (k * t.Z @ dq_err) - t.N.T @ (d * t.N @ dq), atol=1e-12)


def test_nullspace_coriolis_skew_property():
    """Ṁ_N - 2 C_N is skew (r = 1: zero), with Ṁ_N and Ż by finite differences."""
    r = Robot('panda')
    rng = np.random.default_rng(SEED + 9)
    h = 1e-6
    for _ in range(10):
        q = r.random_q(rng)
        dq = rng.normal(size=7)
        Z = null_basis(r.jac(q))
        Zp, Mp = null_basis(r.jac(q + h * dq)), r.dyn.mass()
        Zm, Mm = null_basis(r.jac(q - h * dq)), r.dyn.mass()
        r.dyn.update(q, dq)
        M, C = r.dyn.mass(), r.dyn.coriolis_matrix()
        Zdot = (Zp - Zm) / (2 * h)
        CN = nullspace_coriolis(M, C, Z, Zdot)
        MN_dot = (Zp @ Mp @ Zp.T - Zm @ Mm @ Zm.T) / (2 * h)
        np.testing.assert_allclose(MN_dot, 2 * CN, rtol=1e-5, atol=1e-7)


def test_alpha_bound_eq19():
    lam, k, d, kc, z = 0.4, 10.0, 2.0, 0.5, 0.3
    expected = min(math.sqrt(k / lam), 2 * k / d, d / (2 * (lam + kc * z)))
    assert alpha_bound(k, d, lam, kc, z) == pytest.approx(expected)
    assert alpha_bound(k, d, lam, kc, z) == pytest.approx(d / (2 * (lam + kc * z)))
    for bad in ((0.0, d, lam, kc, z), (k, -1.0, lam, kc, z), (k, d, lam, math.nan, z)):
        with pytest.raises(ValueError):
            alpha_bound(*bad)


# ------------------------------------------------------------------ q_D


def trace_self_motion(robot: Robot, q0, xi, direction: float, step=2e-3, max_steps=20000):
    """Independent check of eq. (16) for r = 1: walk along the 1-D self-motion curve
    (predictor along the cofactor null vector, Gauss-Newton corrector) from q0 in
    `direction`, and return the first local minimum of ‖q - q_mid‖ met (or the last
    point before a joint limit)."""
    q = q0.copy()
    cost = np.linalg.norm(q - robot.mid)
    for _ in range(max_steps):
        z = null_basis(robot.jac(q))[0] * direction
        qn = q + step * z
        for _ in range(10):
            robot.dyn.update(qn, np.zeros(7))
            e = pose_error(robot.dyn, robot.frame, xi, robot.kind)
            J = robot.dyn.frame_jacobian(robot.frame, robot.kind)
            qn = qn + J.T @ np.linalg.solve(J @ J.T, e)
        if np.any(qn < robot.lo) or np.any(qn > robot.hi):
            return q
        cn = np.linalg.norm(qn - robot.mid)
        if cn > cost:
            return q
        q, cost = qn, cn
    return q


def test_solve_qD_reaches_target_and_improves(robot):
    rng = np.random.default_rng(SEED + 10)
    for _ in range(12):
        q0 = robot.random_q(rng, margin=0.1)
        xi = robot.target(q0)
        q_D = solve_qD(robot.dyn, robot.frame, xi, q0=q0, kind=robot.kind)
        assert np.all(q_D >= robot.lo) and np.all(q_D <= robot.hi)
        robot.dyn.update(q_D, np.zeros(7))
        e = pose_error(robot.dyn, robot.frame, xi, robot.kind)
        assert np.abs(e).max() < 1e-7
        assert np.linalg.norm(q_D - robot.mid) <= np.linalg.norm(q0 - robot.mid) + 1e-12
        # Stationary: the cost gradient q_D - q_mid has no component tangent to the
        # constraint manifold (unless a joint limit is active).
        if np.all(q_D > robot.lo + 1e-9) and np.all(q_D < robot.hi - 1e-9):
            J = robot.dyn.frame_jacobian(robot.frame, robot.kind)
            Z = null_basis(J)
            assert np.linalg.norm(Z @ (q_D - robot.mid)) < 1e-5


def test_solve_qD_matches_self_motion_trace():
    """Panda (r = 1): solve_qD's result equals the first local minimum met when walking
    the self-motion curve from q0 downhill (an independent, slow implementation)."""
    r = Robot('panda')
    rng = np.random.default_rng(SEED + 11)
    checked = 0
    for _ in range(6):
        q0 = r.random_q(rng, margin=0.3)
        xi = r.target(q0)
        q_D = solve_qD(r.dyn, r.frame, xi, q0=q0, kind='pose')
        # Downhill direction at q0.
        z = null_basis(r.jac(q0))[0]
        direction = -1.0 if z @ (q0 - r.mid) > 0 else 1.0
        q_tr = trace_self_motion(r, q0, xi, direction)
        interior = np.all(q_tr > r.lo + 1e-3) and np.all(q_tr < r.hi - 1e-3)
        if not interior or np.linalg.norm(q_tr - q0) > 2.0:
            continue  # the trace hit a limit or went far: the descent may legitimately differ
        c_D = np.linalg.norm(q_D - r.mid)
        c_tr = np.linalg.norm(q_tr - r.mid)
        assert c_D <= c_tr + 1e-6
        np.testing.assert_allclose(q_D, q_tr, atol=5e-3)
        checked += 1
    assert checked >= 3


def test_solve_qD_respects_limits_when_q_mid_is_outside():
    r = Robot('lwr4')
    rng = np.random.default_rng(SEED + 12)
    q0 = r.random_q(rng, margin=0.3)
    xi = r.target(q0)
    q_mid = r.hi + 1.0  # pull every joint beyond its upper limit
    q_D = solve_qD(r.dyn, r.frame, xi, q_mid=q_mid, q0=q0, kind='position')
    assert np.all(q_D >= r.lo) and np.all(q_D <= r.hi)
    assert np.any(q_D >= r.hi - 1e-12)  # some limit is active
    r.dyn.update(q_D, np.zeros(7))
    assert np.abs(pose_error(r.dyn, r.frame, xi, 'position')).max() < 1e-7
    assert np.linalg.norm(q_D - q_mid) <= np.linalg.norm(q0 - q_mid)


def test_solve_qD_unreachable_raises_and_restores_state(robot):
    rng = np.random.default_rng(SEED + 13)
    q = robot.random_q(rng)
    dq = rng.normal(size=7)
    robot.dyn.update(q, dq)
    far = np.array((3.0, 0.0, 0.5))
    xi = (far, np.eye(3)) if robot.kind == 'pose' else far
    with pytest.raises(QDSolveError, match='not reached'):
        solve_qD(robot.dyn, robot.frame, xi, kind=robot.kind, max_iter=60)
    np.testing.assert_array_equal(robot.dyn.q, q)
    np.testing.assert_array_equal(robot.dyn.dq, dq)
    with pytest.raises(ValueError):
        solve_qD(robot.dyn, robot.frame, (far, 2 * np.eye(3)) if robot.kind == 'pose' else far[:2], kind=robot.kind)


def test_estimate_kC_smoke():
    from robot_impedance.control.nullspace import estimate_kC

    for name, kind in CASES.items():
        kc = estimate_kC(load_robot(name), 'tool', kind, n_samples=3, seed=1)
        assert math.isfinite(kc) and kc > 0

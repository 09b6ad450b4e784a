"""Barrier functions, constraint, energy tank and QP of seed 2 (eqs. 21-45).

Pure tests (no ROS), seeded. Each piece is checked against an independent
implementation: h_i (eq. 31) against brute-force sampling of the capsule segments;
the barrier constraint (32)-(33) against finite differences of h along the
closed-loop dynamics and against the seed's formula typed in literally; the QP (45)
against a fine grid and an exact active-set enumeration; the supervisor in a
closed-loop simulation (tank ≥ δ, positivity, barrier kept, latching).
Run: .venv/bin/python -m pytest -q -s test/unit/test_scbf.py   (-s prints the timings)
"""
from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from robot_impedance.safety.capsules import default_capsules
from robot_impedance.model.dynamics import Dynamics
from robot_impedance.control.nullspace import (
    null_basis,
    null_projector_terms,
    nullspace_input_matrix,
    nullspace_torque,
    pose_error,
    solve_qD,
)
from robot_impedance.model.robots import load_robot
from robot_impedance.safety.barrier import barrier
from robot_impedance.safety.params import BarrierParams, SupervisorParams, TankParams
from robot_impedance.safety.qp import SCBFQP, QPStatus, positivity_rows
from robot_impedance.safety.supervisor import SafetySupervisor
from robot_impedance.safety.tank import EnergyTank, TankDepletedError

from reference.scbf import barrier_constraint, barrier_lie_derivatives, kappa, nullspace_barrier_rows

SEED = 20240614
CASES = {'panda': 'pose', 'lwr4': 'position'}
# Links rigidly attached to the Panda's tool frame: no null-space authority (6-D task).
PANDA_TASK_RIGID = ('panda_link7', 'panda_hand')


class Robot:
    def __init__(self, name: str) -> None:
        self.name = name
        self.desc = load_robot(name)
        self.dyn = Dynamics(self.desc)
        self.caps = default_capsules(self.desc)
        self.kind = CASES[name]
        self.frame = self.desc.tool_frame
        self.lo, self.hi = np.asarray(self.desc.q_lower), np.asarray(self.desc.q_upper)
        self.monitor_only = PANDA_TASK_RIGID if name == 'panda' else ()

    def random_state(self, rng, margin=0.2, vel=1.0):
        q = rng.uniform(self.lo + margin, self.hi - margin)
        dq = rng.normal(scale=vel, size=7)
        self.dyn.update(q, dq)
        return q, dq

    def head_near(self, rng, scale=0.25):
        link = self.caps[rng.integers(len(self.caps))].link
        p, _ = self.dyn.frame_pose(link)
        return p + rng.normal(scale=scale, size=3)

    def terms(self, q, dq):
        self.dyn.update(q, dq)
        J = self.dyn.frame_jacobian(self.frame, self.kind)
        return J, null_projector_terms(self.dyn.mass(), J, null_basis(J), dq)


@pytest.fixture(scope='module', params=list(CASES))
def robot(request) -> Robot:
    return Robot(request.param)


# ------------------------------------------------------------ barrier (31)


def test_barrier_against_brute_force(robot):
    """h_i, ρ_i, ‖Δρ_i‖, J_i, J̇_i q̇ against dense sampling of each segment."""
    rng = np.random.default_rng(SEED)
    bp = BarrierParams(h_eps=0.0)
    s = np.linspace(0.0, 1.0, 20001)
    worst = 0.0
    for _ in range(15):
        q, dq = robot.random_state(rng)
        head = robot.head_near(rng, 0.4)
        hv = rng.normal(scale=0.2, size=3)
        bt = barrier(q, dq, robot.dyn, robot.caps, head, bp, head_vel=hv)
        for i, c in enumerate(robot.caps):
            local = c.p0 + s[:, None] * (c.p1 - c.p0)
            world = robot.dyn.point_positions(c.link, local)
            d = np.linalg.norm(world - head, axis=1)
            k = int(np.argmin(d))
            seg_len = np.linalg.norm(c.p1 - c.p0)
            assert bt.dist[i] <= d[k] + 1e-12 and bt.dist[i] >= d[k] - seg_len / 2e4
            np.testing.assert_allclose(bt.rho[i], world[k], atol=seg_len / 2e4 + 1e-12)
            J_bf = robot.dyn.point_jacobian(c.link, local[k])
            np.testing.assert_allclose(bt.J[i], J_bf, atol=2 * seg_len / 2e4 + 1e-12)
            n = (world[k] - head) / d[k]
            x = d[k] - (c.radius + bp.link_margin + bp.r_o)
            phi = math.copysign(math.sqrt(2 * bp.a_br * abs(x)), x)  # the seed's root, odd-extended
            h_bf = phi + n @ (J_bf @ dq - hv)
            worst = max(worst, abs(bt.h[i] - h_bf))
            assert abs(bt.h[i] - h_bf) < 1e-3 * (1 + abs(h_bf)) + 0.02 * math.sqrt(seg_len / 2e4 * bp.a_br)
        # J̇_i q̇ of the material point at ρ_i, by central differences of J_i(q) q̇.
        eps = 1e-6
        for i, c in enumerate(robot.caps):
            p, R = robot.dyn.frame_pose(c.link)
            local = R.T @ (bt.rho[i] - p)
            robot.dyn.update(q + eps * dq, dq)
            Jp = robot.dyn.point_jacobian(c.link, local)
            robot.dyn.update(q - eps * dq, dq)
            Jm = robot.dyn.point_jacobian(c.link, local)
            robot.dyn.update(q, dq)
            np.testing.assert_allclose(bt.jdot_qdot[i], (Jp - Jm) / (2 * eps) @ dq, rtol=1e-5, atol=1e-6)
    print(f'\n{robot.name}: max |h - h_bruteforce| = {worst:.2e} m/s')


def test_barrier_sign_moving_away_increases_h(robot):
    """The velocity term is d‖Δρ‖/dt (finite differences of the distance): receding > 0."""
    rng = np.random.default_rng(SEED + 1)
    bp = BarrierParams()
    for _ in range(10):
        q, dq = robot.random_state(rng)
        head = robot.head_near(rng)
        bt = barrier(q, dq, robot.dyn, robot.caps, head, bp)
        eps = 1e-6
        dist = []
        for sgn in (1, -1):
            robot.dyn.update(q + sgn * eps * dq, dq)
            dist.append(barrier(q + sgn * eps * dq, dq, robot.dyn, robot.caps, head, bp).dist)
        robot.dyn.update(q, dq)
        np.testing.assert_allclose(bt.ddot, (dist[0] - dist[1]) / (2 * eps), rtol=1e-5, atol=1e-7)
        robot.dyn.update(q, -dq)
        back = barrier(q, -dq, robot.dyn, robot.caps, head, bp)
        robot.dyn.update(q, dq)
        np.testing.assert_allclose(bt.h - back.h, 2 * bt.ddot, atol=1e-12)
        # Head moving towards the robot lowers h by exactly its approach speed.
        n = bt.drho[0] / bt.dist[0]
        toward = barrier(q, dq, robot.dyn, robot.caps, head, bp, head_vel=0.3 * n)
        assert toward.h[0] == pytest.approx(bt.h[0] - 0.3, abs=1e-12)


def test_barrier_inside_safety_distance_is_negative_and_finite(robot):
    rng = np.random.default_rng(SEED + 2)
    bp = BarrierParams()
    q, _ = robot.random_state(rng)
    dq = np.zeros(7)
    robot.dyn.update(q, dq)
    c = robot.caps[2]
    p, R = robot.dyn.frame_pose(c.link)
    for head in (p + R @ (0.5 * (c.p0 + c.p1)),  # on the segment: ‖Δρ‖ = 0
                 p + R @ c.p0 + np.array((0.0, 0.0, c.radius))):  # on the surface
        bt = barrier(q, dq, robot.dyn, robot.caps, head, bp)
        assert bt.h[2] < 0 and np.all(np.isfinite(bt.h))
        A, b = barrier_constraint(bt, robot.dyn.mass_inverse(), robot.dyn.coriolis(), bp)
        assert np.all(np.isfinite(A)) and np.all(np.isfinite(b))
        # At rest inside: h = φ(x) = -(sqrt(2 a |x| + ε²) - ε).
        x = bt.dist[2] - bt.D_s[2]
        assert bt.h[2] == pytest.approx(-(math.sqrt(2 * bp.a_br * abs(x) + bp.h_eps**2) - bp.h_eps), rel=1e-12)


def test_kappa_is_odd_and_increasing():
    h = np.linspace(-2, 2, 401)
    for omega in (0.5, 1.0, 3.0):
        k = kappa(h, 2.0, omega)
        np.testing.assert_allclose(k, -kappa(-h, 2.0, omega), atol=1e-15)
        assert np.all(np.diff(k) > 0)
        assert kappa(0.0, 2.0, omega) == 0.0


# -------------------------------------------------- constraint (32), (33)


def closed_loop_hdot(robot, q, dq, u, head, hv, bp, eps=1e-6):
    """ḣ along q̈ = M⁻¹(u - C q̇) (eqs. 22-23), head moving at constant hv: central differences."""
    robot.dyn.update(q, dq)
    ddq = robot.dyn.mass_inverse() @ (u - robot.dyn.coriolis())
    hs = []
    for e in (eps, -eps):
        qq, dqq = q + e * dq + 0.5 * e * e * ddq, dq + e * ddq
        robot.dyn.update(qq, dqq)
        hs.append(barrier(qq, dqq, robot.dyn, robot.caps, head + e * hv, bp, head_vel=hv).h)
    robot.dyn.update(q, dq)
    return (hs[0] - hs[1]) / (2 * eps)


def test_constraint_linearisation_matches_finite_differences(robot):
    """ḣ = Lf + Lg u exactly (sliding term on); the seed's (33) misses S/‖Δρ‖ when ρ is interior."""
    rng = np.random.default_rng(SEED + 3)
    worst, seed_gap, interior_seen = 0.0, 0.0, 0
    for _ in range(25):
        q, dq = robot.random_state(rng)
        head = robot.head_near(rng, 0.3)
        hv = rng.normal(scale=0.2, size=3)
        u = rng.normal(scale=5.0, size=7)
        bp = BarrierParams(omega=0.7)
        bt = barrier(q, dq, robot.dyn, robot.caps, head, bp, head_vel=hv)
        Minv, c = robot.dyn.mass_inverse(), robot.dyn.coriolis()
        Lf, Lg = barrier_lie_derivatives(bt, Minv, c, bp)
        fd = closed_loop_hdot(robot, q, dq, u, head, hv, bp)
        # Skip links whose closest point sits within FD reach of a segment end (kink).
        ok = (np.abs(bt.s - 0.5) < 0.5 - 1e-3) | (bt.s == 0.0) | (bt.s == 1.0)
        err = np.abs(fd - (Lf + Lg @ u))[ok] / np.maximum(1.0, np.abs(fd[ok]))
        worst = max(worst, float(err.max(initial=0.0)))
        # Same rows from the (32)-(33) form: A_BF u ≤ b_BF ⇔ ḣ + γκ(h) ≥ 0, scaled by ‖Δρ‖.
        A, b = barrier_constraint(bt, Minv, c, bp)
        np.testing.assert_allclose((b - A @ u) / bt.dist, Lf + Lg @ u +
                                   kappa(bt.h, bp.gamma, bp.omega), rtol=1e-10, atol=1e-9)
        # Seed-literal derivative (material point frozen): off by the sliding term.
        bp0 = BarrierParams(omega=0.7, sliding_term=False)
        Lf0, _ = barrier_lie_derivatives(bt, Minv, c, bp0)
        if np.any(bt.interior & ok):
            interior_seen += 1
            seed_gap = max(seed_gap, float(np.max(np.abs(fd - (Lf0 + Lg @ u))[bt.interior & ok])))
        assert np.all(Lf <= Lf0 + 1e-12)  # the sliding term only tightens
    print(f'\n{robot.name}: max rel. error of ḣ = Lf + Lg u: {worst:.2e}; '
          f'seed-literal (33) max error {seed_gap:.3f} m/s²')
    assert worst < 1e-5
    assert interior_seen > 0 and seed_gap > 1e-3  # the test can tell the two apart


def test_constraint_equals_seed_eq32_33_literally(robot):
    """With ε = 0 and no sliding term, (A_BF, b_BF) is the seed's (32)-(33) typed in."""
    rng = np.random.default_rng(SEED + 4)
    a, gam, om = 1.5, 4.0, 1.3
    bp = BarrierParams(a_br=a, gamma=gam, omega=om, h_eps=0.0, sliding_term=False)
    n_checked = 0
    for _ in range(10):
        q, dq = robot.random_state(rng)
        head = robot.head_near(rng, 0.6)
        bt = barrier(q, dq, robot.dyn, robot.caps, head, bp)
        M, C = robot.dyn.mass(), robot.dyn.coriolis_matrix()
        Minv = np.linalg.inv(M)
        A, b = barrier_constraint(bt, robot.dyn.mass_inverse(), robot.dyn.coriolis(), bp)
        x = np.concatenate((q, dq))
        for i in range(len(robot.caps)):
            dr, Ji, Jd = bt.drho[i], bt.J[i], bt.jdot_qdot[i]
            nd = np.linalg.norm(dr)
            if nd <= bt.D_s[i] or bt.h[i] <= 0:  # the literal formula needs ‖Δρ‖ > D_s and h^ω real
                continue
            Jx = np.hstack((np.zeros((3, 7)), Ji)) @ x  # [0, J_i] x = J_i q̇
            A_seed = -dr @ Ji @ Minv
            b_seed = (a * dr @ Jx / math.sqrt(2 * a * (nd - bt.D_s[i])) + Jx @ Jx - (dr @ Jx) ** 2 / nd**2
                      + nd * gam * bt.h[i] ** om + dr @ (Jd - Ji @ Minv @ C @ dq))
            np.testing.assert_allclose(A[i], A_seed, rtol=1e-9, atol=1e-12)
            assert b[i] == pytest.approx(b_seed, rel=1e-9, abs=1e-9)
            n_checked += 1
    assert n_checked > 10


def test_nullspace_rows_eq34(robot):
    """A_BF (k^d + B z) ≤ b_BF ⇔ A'_BF z ≤ b'_BF, B = Nᵀ[ZΔq, -v_N]."""
    rng = np.random.default_rng(SEED + 5)
    bp = BarrierParams()
    q, dq = robot.random_state(rng)
    _, ns = robot.terms(q, dq)
    head = robot.head_near(rng)
    bt = barrier(q, dq, robot.dyn, robot.caps, head, bp)
    A, b = barrier_constraint(bt, robot.dyn.mass_inverse(), robot.dyn.coriolis(), bp)
    dq_err = rng.normal(scale=0.3, size=7)
    B = nullspace_input_matrix(ns, dq_err)
    kd = rng.normal(scale=3, size=7)
    A1, b1 = nullspace_barrier_rows(A, b, B, kd)
    for _ in range(50):
        z = rng.normal(scale=5, size=2)
        np.testing.assert_allclose(b - A @ (kd + B @ z), b1 - A1 @ z, rtol=1e-10, atol=1e-9)
        # and B z is the torque change of eq. (25)
        np.testing.assert_allclose(B @ z, nullspace_torque(ns, dq_err, 10 +
                                   z[0], 2 + z[1]) - nullspace_torque(ns, dq_err, 10, 2), atol=1e-10)


# ------------------------------------------------------------------ QP (45)


def qp_enumerate(H, C, u, tol=1e-9):
    """Exact solution of min ½zᵀHz s.t. Cz ≤ u in R² by active-set enumeration (or None)."""
    Hi = np.linalg.inv(H)
    cands = [np.zeros(2)]
    for i in range(len(C)):
        a = C[i]
        den = a @ Hi @ a
        if den > 1e-14:
            cands.append(Hi @ a * (u[i] / den))
        for j in range(i + 1, len(C)):
            K = np.array((C[i], C[j]))
            if abs(np.linalg.det(K)) > 1e-12:
                cands.append(np.linalg.solve(K, (u[i], u[j])))
    best = None
    for z in cands:
        if np.all(C @ z <= u + tol * np.maximum(1, np.abs(u))):
            f = 0.5 * z @ H @ z
            if best is None or f < best[0]:
                best = (f, z)
    return best


def random_qp(rng, n_rows, feasible=True):
    """Rows shaped like the supervisor's: barrier rows, a tank row, positivity."""
    C = rng.normal(size=(n_rows, 2)) * rng.uniform(0.1, 10, (n_rows, 1))
    u = rng.normal(scale=2.0, size=n_rows) * np.linalg.norm(C, axis=1)
    if feasible:
        z0 = rng.uniform(-2, 2, 2)  # make z0 feasible
        u = np.maximum(u, C @ z0 + 0.01)
    return C, u


def test_qp_matches_grid_and_enumeration():
    """The QP's answer against the exact active-set enumeration and against two grids:
    a coarse one over the whole box (h = 0.04: no feasible point anywhere is better,
    which would show a wrong vertex or a wrong active set) and a fine one around z*
    (h = 0.002 over ±0.1: no feasible point near z* is better, and the best of them is
    within the Taylor bound of z*)."""
    rng = np.random.default_rng(SEED + 6)
    m = 8 + 1 + 2
    grid = np.linspace(-4.0, 4.0, 201)
    G = np.stack(np.meshgrid(grid, grid, indexing='ij'), axis=-1).reshape(-1, 2)
    local = np.linspace(-0.1, 0.1, 101)
    L = np.stack(np.meshgrid(local, local, indexing='ij'), axis=-1).reshape(-1, 2)
    h = local[1] - local[0]
    n_solved = n_near = 0
    for beta in (0.5, 1.0, 3.0):
        qp = SCBFQP(m, beta)
        H = np.diag((1.0, beta**2))
        for _ in range(40):
            C, u = random_qp(rng, m - 2)
            A_kd, b_kd = positivity_rows(10.0, 2.0, 0.01, 0.01)
            C, u = np.vstack((C, A_kd)), np.concatenate((u, b_kd))
            sol = qp.solve(C, u)
            ref = qp_enumerate(H, C, u)
            assert ref is not None
            if np.max(np.abs(ref[1])) > 3.9:
                continue  # outside the grid box
            assert sol.status is QPStatus.SOLVED, sol.reason
            z = sol.z
            assert np.all(C @ z <= u + 1e-9)
            f = 0.5 * z @ H @ z
            # The solver works on rows tightened by 1e-8 (normalised): f is a hair above.
            assert ref[0] - 1e-9 <= f <= ref[0] + 1e-6 * (1 + ref[0])
            np.testing.assert_allclose(z, ref[1], atol=1e-5)
            # The QP is never worse than any feasible point of the coarse grid.
            feas = np.all(G @ C.T <= u, axis=1)
            if feas.any():
                assert f <= np.min(0.5 * np.einsum('ij,jk,ik->i', G[feas], H, G[feas])) + 1e-9
            Z = z + L
            feas = np.all(Z @ C.T <= u, axis=1)
            if not feas.any():
                continue  # a sliver thinner than the fine grid: covered by the enumeration check
            f_grid = np.min(0.5 * np.einsum('ij,jk,ik->i', Z[feas], H, Z[feas]))
            # Nor worse than a feasible point near z*; and the fine grid's best is no
            # better than the Taylor bound at the feasible grid point nearest z*, which
            # is within a few cells unless the feasible set is a thin wedge at z*.
            assert f <= f_grid + 1e-9
            d_near = np.min(np.linalg.norm(Z[feas] - z, axis=1))
            assert f_grid - f <= np.linalg.norm(H @ z) * d_near + 0.5 * max(1.0, beta**2) * d_near**2 + 1e-12
            n_near += d_near <= 3 * h
            # Active rows: exactly those with zero slack at the optimum.
            slack = (u - C @ z) / np.linalg.norm(C, axis=1)
            np.testing.assert_array_equal(sol.active[:m], slack <= 1e-6 + 1e-8)
            assert not sol.active[m:].any()  # no upper bounds set
            n_solved += 1
    assert n_solved > 80 and n_near > 0.8 * n_solved


def test_qp_detects_infeasible_and_recovers():
    rng = np.random.default_rng(SEED + 7)
    qp = SCBFQP(5, 1.0, row_names=('a', 'b', 'c', 'd', 'e'))
    # z₁ ≥ 1 and z₁ ≤ -1: infeasible.
    C = np.array([[-1.0, 0.0], [1.0, 0.0], [0.0, 1.0], [0.0, -1.0], [1.0, 1.0]])
    u = np.array([-1.0, -1.0, 5.0, 5.0, 10.0])
    sol = qp.solve(C, u)
    assert sol.status is QPStatus.INFEASIBLE and sol.z is None
    # Grid confirms: no feasible point.
    grid = np.linspace(-20, 20, 401)
    G = np.stack(np.meshgrid(grid, grid, indexing='ij'), axis=-1).reshape(-1, 2)
    assert not np.any(np.all(G @ C.T <= u, axis=1))
    # A row z cannot influence, with u < 0: infeasible by construction.
    C2 = C.copy()
    C2[0] = 0.0
    u2 = np.array([-1e-3, 1.0, 1.0, 1.0, 1.0])
    sol = qp.solve(C2, u2)
    assert sol.status is QPStatus.INFEASIBLE and "'a'" in sol.reason
    # The same with u ≥ 0 is dropped, and the solver recovers after failures.
    u2[0] = 0.0
    sol = qp.solve(C2, u2)
    assert sol.status is QPStatus.SOLVED and np.allclose(sol.z, 0.0, atol=1e-9)
    # Non-finite rows.
    C3 = C.copy()
    C3[4, 1] = np.nan
    assert qp.solve(C3, u).status is QPStatus.FAILED
    # Random mix of feasible/infeasible problems against enumeration + grid.
    qp = SCBFQP(6, 2.0)
    H = np.diag((1.0, 4.0))
    for _ in range(100):
        feasible = rng.random() < 0.5
        C, u = random_qp(rng, 6, feasible)
        sol = qp.solve(C, u)
        ref = qp_enumerate(H, C, u)
        if ref is None:
            assert sol.status is QPStatus.INFEASIBLE
        else:
            assert sol.status is QPStatus.SOLVED
            f = 0.5 * sol.z @ H @ sol.z
            assert ref[0] - 1e-9 <= f <= ref[0] + 1e-6 * (1 + ref[0])


def test_qp_solves_supervisor_sized_problems_with_proxsuite():
    """2000 solves of supervisor-sized problems (8 links + tank + 2), rows varying
    slowly: each solved by ProxSuite with a row active. (Its speed is a benchmark
    figure, `benchmark.qp_benchmark`, not asserted here.)"""
    rng = np.random.default_rng(SEED + 8)
    qp = SCBFQP(11, 1.0)
    C = rng.normal(size=(9, 2))
    u = C @ np.array((1.0, -0.5)) + rng.uniform(0.0, 0.5, 9)  # feasible, several rows active
    A_kd, b_kd = positivity_rows(10.0, 2.0, 0.01, 0.01)
    C, u = np.vstack((C, A_kd)), np.concatenate((u, b_kd))
    n_active = []
    for k in range(2000):
        Ck = C * (1 + 0.01 * math.sin(0.01 * k))
        uk = u + 0.01 * math.cos(0.013 * k)
        sol = qp.solve(Ck, uk)
        assert sol.status is QPStatus.SOLVED and sol.solver == 'proxsuite'
        assert np.all(Ck @ sol.z <= uk + 1e-6 * (1 + np.abs(uk)))
        n_active.append(int(sol.active.sum()))
    assert max(n_active) >= 1


# -------------------------------------------------------------------- tank


def test_tank_row_is_the_update():
    """A_T z ≤ b_T ⇔ T(t_f) ≥ δ + margin, with T(t_f) from the same discrete (38)-(40)."""
    rng = np.random.default_rng(SEED + 9)
    tank = EnergyTank(TankParams(T0=0.5, delta=0.1, alpha=0.4, margin=1e-6))
    for _ in range(500):
        dq2, w2, d_n, dt = rng.uniform(0, 2), rng.uniform(0, 3), rng.uniform(0.5, 5), 1e-3
        A, b = tank.row(dq2, w2, d_n, dt)
        z = rng.normal(scale=2, size=2)
        T_next = tank.predict(z, dq2, w2, d_n, dt)
        lhs = A @ z
        assert (lhs <= b) == (T_next >= 0.1 + 1e-6) or abs(lhs - b) < 1e-12
        np.testing.assert_allclose(T_next - (0.1 + 1e-6), b - lhs, atol=1e-12)
        # P_D (39) and P_K (40) by hand.
        P_D = 0.5 * (d_n + z[1]) * w2
        dP_K = 0.5 * (z[0] - tank.dk_prev) * dq2
        assert T_next == pytest.approx(tank.energy + dt * P_D - dP_K, abs=1e-12)
        if T_next >= 0.1:
            tank.update(z, dq2, w2, d_n, dt)
            assert tank.dk_prev == z[0]


def test_tank_refuses_depletion_and_caps():
    tank = EnergyTank(TankParams(T0=0.2, delta=0.1, T_max=0.3))
    with pytest.raises(TankDepletedError):
        tank.update(np.array((1.0, 0.0)), 1.0, 0.0, 1.0, 1e-3)  # needs 0.5 J
    assert tank.energy == 0.2 and tank.dk_prev == 0.0
    tank.update(np.array((-5.0, 0.0)), 1.0, 0.0, 1.0, 1e-3)  # releases 2.5 J
    assert tank.energy == 0.3  # capped
    with pytest.raises(ValueError):
        tank.update(np.array((np.nan, 0.0)), 1.0, 0.0, 1.0, 1e-3)
    with pytest.raises(ValueError):
        TankParams(T0=0.05, delta=0.1)


# -------------------------------------------------------------- supervisor


class ClosedLoop:
    """Tiny forward simulation with the controller's model: Cartesian impedance (task),
    null-space compliance (eq. 15) + the supervisor's Δτ_ns, q̈ = M⁻¹(u - C q̇)."""

    def __init__(self, robot: Robot, params: SupervisorParams, rng, *, supervised=True, qD_offset=0.6):
        self.r, self.p = robot, params
        q0 = robot.random_state(rng, margin=0.5, vel=0.0)[0]
        # q_D: eq. (16) from q0, then start displaced along the self-motion so that
        # the null-space spring has work to do.
        xi = robot.dyn.frame_pose(robot.frame)
        self.xi = xi if robot.kind == 'pose' else xi[0]
        q_mid = 0.5 * (robot.lo + robot.hi)
        self.q_D = solve_qD(robot.dyn, robot.frame, self.xi, q_mid, q0, kind=robot.kind)
        self.q = q0 + 0.0
        self.dq = np.zeros(7)
        if np.linalg.norm(self.q - self.q_D) < 0.2:  # already there: push along N(J)
            robot.dyn.update(self.q, self.dq)
            self.q = self.q + qD_offset * null_basis(robot.dyn.frame_jacobian(robot.frame, robot.kind))[0]
        self.sup = SafetySupervisor(robot.dyn, robot.caps, params,
                                    monitor_only=robot.monitor_only) if supervised else None
        # Task impedance: stiff translation, soft rotation (the wrist's rotational inertia
        # is ~0.01 kg m²; explicit integration at 1 ms needs D dt / Λ < 2).
        if robot.kind == 'pose':
            self.K = np.array((600.0, 600.0, 600.0, 20.0, 20.0, 20.0))
            self.D = np.array((40.0, 40.0, 40.0, 1.0, 1.0, 1.0))
        else:
            self.K, self.D = np.full(3, 600.0), np.full(3, 40.0)

    def nominal(self):
        r, dyn = self.r, self.r.dyn
        dyn.update(self.q, self.dq)
        J = dyn.frame_jacobian(r.frame, r.kind)
        ns = null_projector_terms(dyn.mass(), J, null_basis(J), self.dq)
        e = pose_error(dyn, r.frame, self.xi, r.kind)
        F = self.K * e - self.D * (J @ self.dq)
        dq_err = self.q_D - self.q
        u_nom = J.T @ F + nullspace_torque(ns, dq_err, self.p.k_n, self.p.d_n)  # gravity-compensated (eq. 21)
        return ns, dq_err, u_nom

    def step(self, head):
        ns, dq_err, u_nom = self.nominal()
        res = None
        u = u_nom
        if self.sup is not None:
            res = self.sup.step(ns, dq_err, u_nom, head)
            u = u_nom + res.delta_tau
        dyn = self.r.dyn
        ddq = dyn.mass_inverse() @ (u - dyn.coriolis())
        self.dq = self.dq + self.p.dt * ddq
        self.q = self.q + self.p.dt * self.dq
        return res


def link_path(robot, loop: ClosedLoop, steps):
    """World positions of the capsule mid-points along an unsupervised run."""
    pts = []
    for _ in range(steps):
        loop.step(None)
        robot.dyn.update(loop.q, loop.dq)
        pts.append([robot.dyn.point_position(c.link, 0.5 * (c.p0 + c.p1)) for c in robot.caps])
    return np.array(pts)


def test_supervisor_keeps_the_barrier_and_the_tank(robot):
    """Closed loop, head placed on the path the links would sweep: with the QP solved,
    h_min stays ≥ 0 (to discretisation), the tank ≥ δ, k_n, d_n > ε; the nominal
    (unsupervised) run would have violated the barrier."""
    # d_max keeps the explicit 1 ms integration of the null-space stable (d dt / M_N < 2).
    params = SupervisorParams.seed_literal(barrier=BarrierParams(a_br=2.0, r_o=0.1, link_margin=0.0, gamma=20.0),
                                           tank=TankParams(T0=0.5, delta=0.05, alpha=0.5), k_n=20.0, d_n=4.0, dt=1e-3,
                                           k_max=200.0, d_max=60.0)
    rng = np.random.default_rng(SEED + 10)
    runs = 0
    for trial in range(12):
        state = rng.bit_generator.state
        free = ClosedLoop(robot, params, rng, supervised=False)
        if robot.monitor_only:
            ctrl = [i for i, c in enumerate(robot.caps) if c.link not in robot.monitor_only]
        else:
            ctrl = list(range(len(robot.caps)))
        path = link_path(robot, free, 600)
        travel = np.linalg.norm(path[-1] - path[0], axis=1)
        i = ctrl[int(np.argmax(travel[ctrl]))]
        if travel[i] < 0.05:
            continue
        # Head just beside where link i will be at 60% of the run.
        target = path[int(0.6 * len(path)), i]
        cap = robot.caps[i]
        head = target + (cap.radius + params.barrier.r_o + 0.01) * np.array((0.0, 0.0, 1.0))
        # Nominal: barrier violated?
        rng.bit_generator.state = state
        free = ClosedLoop(robot, params, rng, supervised=False)
        h_free = []
        for _ in range(600):
            free.step(None)
            robot.dyn.update(free.q, free.dq)
            h_free.append(barrier(free.q, free.dq, robot.dyn, robot.caps, head, params.barrier).h[ctrl].min())
        rng.bit_generator.state = state
        loop = ClosedLoop(robot, params, rng, supervised=True)
        robot.dyn.update(loop.q, loop.dq)
        h0 = barrier(loop.q, loop.dq, robot.dyn, robot.caps, head, params.barrier).h
        if h0[ctrl].min() < 0.0 or min(h_free) >= 0.0:
            continue  # need a safe start and a nominal run that would violate
        hs, statuses, T = [], [], []
        for _ in range(600):
            res = loop.step(head)
            statuses.append(res.status)
            T.append(res.tank_energy)
            assert res.tank_energy >= params.tank.delta
            assert res.k_n >= params.eps_k - 1e-9 and res.d_n >= params.eps_d - 1e-9
            if res.status is QPStatus.SOLVED:
                hs.append(res.h[ctrl].min())
            else:
                assert res.shutdown and res.k_n == pytest.approx(params.eps_k)
        runs += 1
        n_active = sum(1 for s in statuses if s is QPStatus.SOLVED)
        print(f'\n{robot.name} trial {trial}: nominal h_min {min(h_free):+.3f}, supervised h_min '
              f'{min(hs) if hs else float("nan"):+.3f} over {n_active}/600 solved ticks, final status '
              f'{statuses[-1].value}, tank {min(T):.3f}..{max(T):.3f} J', end='')
        if hs:
            assert min(hs) > -0.02  # forward invariance up to the 1 ms Euler discretisation
        if runs >= 3:
            break
    assert runs >= 1


def test_supervisor_closed_loop_constraint_holds_at_the_solution(robot):
    """For solved ticks with an active barrier row: under u = k^d + B z the finite-difference
    ḣ_i + γ κ(h_i) ≥ 0 holds for every constrained link, and under k^d alone it fails."""
    rng = np.random.default_rng(SEED + 11)
    params = SupervisorParams.seed_literal()
    found = 0
    for _ in range(400):
        sup = SafetySupervisor(robot.dyn, robot.caps, params, monitor_only=robot.monitor_only)
        q, dq = robot.random_state(rng, vel=0.5)
        J, ns = robot.terms(q, dq)
        dq_err = rng.normal(scale=0.5, size=7)
        u_nom = nullspace_torque(ns, dq_err, params.k_n, params.d_n)
        head = robot.head_near(rng)
        res = sup.step(ns, dq_err, u_nom, head)
        n_bf = len(robot.caps)
        if res.status is not QPStatus.SOLVED or not res.active[:n_bf].any():
            continue
        bp = params.barrier
        ctrl = np.array([c.link not in robot.monitor_only for c in robot.caps])
        u = u_nom + res.delta_tau
        margin = closed_loop_hdot(robot, q, dq, u, head, np.zeros(3), bp) + kappa(res.h, bp.gamma, bp.omega)
        margin_nom = closed_loop_hdot(robot, q, dq, u_nom, head, np.zeros(3), bp) + kappa(res.h, bp.gamma, bp.omega)
        scale = 1.0 + np.abs(kappa(res.h, bp.gamma, bp.omega))
        assert np.all(margin[ctrl] >= -1e-4 * scale[ctrl])
        act = res.active[:n_bf] & ctrl
        assert np.all(np.abs(margin[act]) <= 1e-3 * scale[act])  # active: holds with equality
        assert np.any(margin_nom[act] < 0)  # the nominal would have violated it
        np.testing.assert_allclose(res.delta_tau, nullspace_input_matrix(ns, dq_err) @ res.z, atol=1e-12)
        found += 1
        if found >= 10:
            break
    assert found >= 5


def test_supervisor_latches_on_infeasible_and_unknown_head(robot):
    rng = np.random.default_rng(SEED + 12)
    params = SupervisorParams.seed_literal()
    sup = SafetySupervisor(robot.dyn, robot.caps, params)
    q, dq = robot.random_state(rng, vel=0.05)  # a calm state: the nominal is safe far from the head
    J, ns = robot.terms(q, dq)
    dq_err = rng.normal(scale=0.05, size=7)
    u_nom = nullspace_torque(ns, dq_err, params.k_n, params.d_n)
    far = np.array((5.0, 5.0, 5.0))
    res = sup.step(ns, dq_err, u_nom, far)
    assert res.status is QPStatus.SOLVED and np.allclose(res.z, 0.0, atol=1e-8) and not res.shutdown
    assert not res.active[:len(robot.caps)].any()
    # Head on a link, at rest relative: h < 0 and no null-space authority can fix it
    # at the required rate -> infeasible (or rows z cannot influence) -> latched.
    robot.dyn.update(q, np.zeros(7))
    _, ns0 = robot.terms(q, np.zeros(7))
    c = robot.caps[3]
    p, R = robot.dyn.frame_pose(c.link)
    on_link = p + R @ (0.5 * (c.p0 + c.p1))
    res = sup.step(ns0, np.zeros(7), np.zeros(7), on_link)  # Δq = 0, v_N = 0: B = 0
    assert res.status is QPStatus.INFEASIBLE and res.shutdown
    z_sd = np.array((-params.k_n + params.eps_k, 0.0))
    np.testing.assert_allclose(res.z, z_sd)
    assert res.k_n == pytest.approx(params.eps_k) and res.d_n == pytest.approx(params.d_n)
    # Latched: even with the head far away again.
    robot.dyn.update(q, dq)
    res = sup.step(ns, dq_err, u_nom, far)
    assert res.status is QPStatus.SHUTDOWN and res.shutdown and 'infeasible' in res.reason
    np.testing.assert_allclose(res.z, z_sd)
    sup.reset()
    res = sup.step(ns, dq_err, u_nom, far)
    assert res.status is QPStatus.SOLVED and not res.shutdown
    assert res.z[0] > -params.k_n  # stiffness recovers (paid by the tank)
    # Unknown head: None, NaN, wrong shape -> worst case, latched, never z = 0.
    for bad in (None, np.array((np.nan, 0.0, 0.0)), np.array((1.0, 2.0))):
        sup.reset()
        res = sup.step(ns, dq_err, u_nom, bad)
        assert res.status is QPStatus.HEAD_UNKNOWN and res.shutdown
        assert res.h is None and res.h_min == -math.inf and math.isnan(res.distance_min)
        np.testing.assert_allclose(res.z[0], -params.k_n + params.eps_k)
    # Non-finite nominal input -> FAILED, latched.
    sup.reset()
    bad_u = u_nom.copy()
    bad_u[2] = np.inf
    res = sup.step(ns, dq_err, bad_u, far)
    assert res.status is QPStatus.FAILED and res.shutdown
    assert np.all(np.isfinite(res.delta_tau))


def test_supervisor_tank_and_positivity_over_random_sequence(robot):
    """Random states, heads and nominal inputs for 2000 ticks: T ≥ δ and k, d ≥ ε always;
    every non-solved tick is latched; the tank evolves exactly by (38)-(40)."""
    rng = np.random.default_rng(SEED + 13)
    params = SupervisorParams.seed_literal(tank=TankParams(T0=0.2, delta=0.1, alpha=0.5), beta=2.0)
    sup = SafetySupervisor(robot.dyn, robot.caps, params, monitor_only=robot.monitor_only)
    counts: dict[str, int] = {}
    step_us, solved_us = [], []
    T = params.tank.T0
    dk_prev = 0.0
    for k in range(2000):
        q, dq = robot.random_state(rng, vel=0.5)
        J, ns = robot.terms(q, dq)
        dq_err = rng.normal(scale=0.4, size=7)
        u_nom = nullspace_torque(ns, dq_err, params.k_n, params.d_n) + rng.normal(scale=2.0, size=7)
        head = robot.head_near(rng, 0.4)
        res = sup.step(ns, dq_err, u_nom, head)
        step_us.append(res.step_time_us)
        if res.status is QPStatus.SOLVED:
            solved_us.append(res.step_time_us)
        counts[res.status.value] = counts.get(res.status.value, 0) + 1
        assert res.tank_energy >= params.tank.delta
        assert res.k_n >= params.eps_k - 1e-9 and res.d_n >= params.eps_d - 1e-9
        assert (res.status is QPStatus.SOLVED) == (not res.shutdown)
        w = ns.v_N - params.tank.alpha * ns.Z @ dq_err
        T_exp = T + 0.5 * params.dt * (params.d_n + res.z[1]) * (w @ w) - 0.5 * (res.z[0] - dk_prev) * (dq_err @ dq_err)
        assert res.tank_energy == pytest.approx(min(T_exp, params.tank.T_max), abs=1e-12)
        T, dk_prev = res.tank_energy, res.z[0]
        if res.shutdown and rng.random() < 0.2:
            sup.reset()
    print(f'\n{robot.name}: statuses {counts}; SafetySupervisor.step median {np.median(step_us):.0f} µs, '
          f'p99 {np.percentile(step_us, 99):.0f} µs; solved ticks only: median {np.median(solved_us):.0f} µs, '
          f'p99 {np.percentile(solved_us, 99):.0f} µs ({len(robot.caps)} capsules)')
    assert counts.get('solved', 0) > 100


def test_params_validation_and_from_dict():
    p = SupervisorParams.from_dict({'barrier': {'a_br': 2.0, 'gamma': 3.0},
                                   'tank': {'T0': 2.0}, 'k_n': 15.0, 'dt': 0.002})
    assert p.barrier.a_br == 2.0 and p.tank.T0 == 2.0 and p.k_n == 15.0 and p.dt == 0.002
    for bad in ({'k_n': -1.0}, {'dt': 0.0}, {'eps_k': 20.0}, {'nonsense': 1}, {'barrier': {'a_br': math.nan}},
                {'tank': {'delta': 0.0}}, {'qp_max_iter': 0}):
        with pytest.raises(ValueError):
            SupervisorParams.from_dict(bad)


def test_qp_rhs_only_updates_are_not_stale():
    """Only u changes between ticks (C identical): every solve must follow it.

    (ProxSuite 0.8 with WARM_START_WITH_PREVIOUS_RESULT returns the previous solution
    after 0 iterations in this case; SCBFQP does not use that mode.)"""
    qp = SCBFQP(3, 1.0)
    C = np.array([[-1.0, 0.0], [0.0, -1.0], [1.0, 1.0]])
    u = np.array([-1.0, -1.0, 5.0])
    for k in range(5):
        sol = qp.solve(C, u + 0.1 * k)  # z ≥ 1 - 0.1 k componentwise
        np.testing.assert_allclose(sol.z, np.full(2, 1.0 - 0.1 * k), atol=1e-7)
    for warm in (True,):
        qpw = SCBFQP(3, 1.0, warm_start=warm)
        for k in range(5):
            np.testing.assert_allclose(qpw.solve(C, u + 0.1 * k).z, np.full(2, 1.0 - 0.1 * k), atol=1e-7)


def test_qp_upper_bounds():
    qp = SCBFQP(2, 1.0, z_upper=(0.5, np.inf), row_names=('a', 'b'))
    # z0 ≥ 1 conflicts with z0 ≤ 0.5: infeasible (certified by the exact solver).
    sol = qp.solve(np.array([[-1.0, 0.0], [0.0, -1.0]]), np.array([-1.0, 10.0]))
    assert sol.status is QPStatus.INFEASIBLE
    sol = qp.solve(np.array([[-1.0, 0.0], [0.0, -1.0]]), np.array([-0.2, -3.0]))
    assert sol.status is QPStatus.SOLVED
    np.testing.assert_allclose(sol.z, (0.2, 3.0), atol=1e-7)
    assert sol.active.tolist() == [True, True, False, False]
    # Rows are tightened by 1e-8: z0 ≥ 0.5 with z0 ≤ 0.5 is (conservatively) infeasible,
    # z0 ≥ 0.5 - 5e-7 is feasible with the upper bound active.
    sol = qp.solve(np.array([[-1.0, 0.0], [0.0, -1.0]]), np.array([-0.5, -3.0]))
    assert sol.status is QPStatus.INFEASIBLE
    sol = qp.solve(np.array([[-1.0, 0.0], [0.0, -1.0]]), np.array([-0.5 + 5e-7, -3.0]))
    assert sol.status is QPStatus.SOLVED and sol.active.tolist() == [True, True, True, False]


def test_supervisor_answers_absurd_but_finite_inputs_and_any_real_lambda(robot):
    """Bad input gets a refusal and the safe state, never an exception: a Δq so large that
    the tank's energy terms overflow (‖Δq‖² ~ 1e306, finite inputs) gives the shutdown with
    its reason and leaves the tank's energy finite; λ_max given as None, np.float32, a 0-d
    array or an int is answered (None: no α bound, the others as the float); every result
    has all its fields (the fused path builds the tuple by position)."""
    params = SupervisorParams()
    rng = np.random.default_rng(1)
    loop = ClosedLoop(robot, params, rng)
    p, _ = robot.dyn.frame_pose(robot.caps[3].link)
    seen = set()
    for e in np.linspace(148.0, 156.0, 33):
        for dk in (0.0, -9.99, 50.0):
            sup = SafetySupervisor(robot.dyn, robot.caps, params, monitor_only=robot.monitor_only)
            sup.tank._dk_prev = dk
            ns, dq_err, u_nom = loop.nominal()
            res = sup.step(ns, dq_err * 10.0 ** e, u_nom, p + 0.5)
            assert len(res) == len(type(res)._fields)
            assert math.isfinite(sup.tank.energy)
            if res.status is not QPStatus.SOLVED:
                assert res.shutdown and res.reason
            seen.add(res.status)
    assert QPStatus.FAILED in seen or QPStatus.INFEASIBLE in seen   # the overflow was reached
    sup = SafetySupervisor(robot.dyn, robot.caps, params, monitor_only=robot.monitor_only)
    ns, dq_err, u_nom = loop.nominal()
    far = p + 1.0
    ref = sup.step(ns, dq_err, u_nom, far)
    for lam in (np.float32(ns.lambda_max), np.array(ns.lambda_max), None):
        s2 = SafetySupervisor(robot.dyn, robot.caps, params, monitor_only=robot.monitor_only)
        res = s2.step(dataclasses.replace(ns, lambda_max=lam), dq_err, u_nom, far)
        assert len(res) == len(type(res)._fields)
        if lam is None:
            assert math.isnan(res.alpha_bound)
        elif float(lam) == ns.lambda_max:
            assert np.array_equal(res.z, ref.z) and res.alpha_bound == ref.alpha_bound

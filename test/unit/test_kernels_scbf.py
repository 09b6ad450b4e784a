"""Compiled kernels of the SCBF supervisor and of the seed-2 law against their numpy
references (robot_impedance.kernels.barrier, .qp2, .scbf and .nullspace).

Each reference is a numpy implementation in test/reference/ (scbf.py: the barrier
rows, the QP's input terms, the exact QP and SCBFQP's checks; nullspace.py: the
rotation logarithm, the cofactor null basis, the Cartesian law and its reference
sampler), typed in there so that it stays fixed while production changes; every
kernel must equal it to round-off (~1e-12 relative) on random states of the Panda and the LWR4. The exact QP
solve is also checked against ProxSuite (SCBFQP(solver='proxsuite')) on random
feasible and infeasible problems, degenerate rows, and the QPs of the seed-2
experiment, and the supervisor with either solver. No timed assertions. Seeded.
Run: bash tools/run_tests.sh test/unit/test_kernels_scbf.py
"""
from __future__ import annotations

import math

import numpy as np
import pytest

from robot_impedance.safety.capsules import default_capsules
from robot_impedance.model.dynamics import Dynamics
from robot_impedance.kernels import nullspace as kn
from robot_impedance.kernels import barrier as kb
from robot_impedance.kernels import qp2 as kqp
from robot_impedance.kernels import scbf as kq
from robot_impedance.control.nullspace import (
    SingularJacobianError,
    cartesian_compliance_tick,
    null_basis,
    null_projector_terms,
)
from robot_impedance.model.robots import load_robot
from robot_impedance.safety.params import BarrierParams, SupervisorParams
from robot_impedance.safety.qp import SCBFQP, QPStatus, positivity_rows
from robot_impedance.safety.supervisor import SafetySupervisor

from reference import nullspace as rn
from reference import scbf as rs

SEED = 20261214


def close(a, b, rtol=1e-12):
    """a == b to rtol relative to the largest |b| (entries near 0 compared absolutely)."""
    a, b = np.asarray(a, dtype=float), np.asarray(b, dtype=float)
    assert a.shape == b.shape
    scale = max(1.0, float(np.max(np.abs(b)))) if b.size else 1.0
    np.testing.assert_allclose(a, b, rtol=rtol, atol=rtol * scale)


class Robot:
    def __init__(self, name):
        self.name = name
        self.desc = load_robot(name)
        self.dyn = Dynamics(self.desc)
        self.caps = default_capsules(self.desc)
        self.frame = self.desc.tool_frame
        self.lo, self.hi = np.asarray(self.desc.q_lower), np.asarray(self.desc.q_upper)

    def random_state(self, rng, vel=1.0):
        q = rng.uniform(self.lo + 0.1, self.hi - 0.1)
        dq = rng.normal(scale=vel, size=7)
        self.dyn.update(q, dq)
        return q, dq

    def head_near(self, rng, scale=0.2):
        link = self.caps[rng.integers(len(self.caps))].link
        return self.dyn.frame_pose(link)[0] + rng.normal(scale=scale, size=3)


@pytest.fixture(scope='module', params=['panda', 'lwr4'])
def robot(request):
    return Robot(request.param)


def random_rotation(rng, angle=None):
    w = rng.normal(size=3)
    w /= np.linalg.norm(w)
    th = rng.uniform(0, math.pi) if angle is None else angle
    K = np.array(((0, -w[2], w[1]), (w[2], 0, -w[0]), (-w[1], w[0], 0)))
    return np.eye(3) + math.sin(th) * K + (1 - math.cos(th)) * K @ K


# ------------------------------------------------------ barrier rows (31-34)


def test_barrier_rows_equal_numpy(robot):
    rng = np.random.default_rng(SEED)
    dyn, caps = robot.dyn, robot.caps
    L = len(caps)
    fids = [dyn.frame_id(c.link) for c in caps]
    P = np.ones((L, 4, 2))
    for i, c in enumerate(caps):
        P[i, :3, 0], P[i, :3, 1] = c.p0, c.p1
    radius = np.array([c.radius for c in caps])
    n_inside = n_interior = 0
    for k in range(60):
        q, dq = robot.random_state(rng)
        bp = BarrierParams(a_br=rng.uniform(0.5, 3), r_o=rng.uniform(0, 0.2), link_margin=rng.uniform(0, 0.05),
                           gamma=rng.uniform(0.5, 10), omega=(1.0, 0.5, 1.7)[k % 3],
                           h_eps=(1e-3, 0.0, 0.05)[k % 3], sliding_term=bool(k % 4))
        head = robot.head_near(rng, scale=(0.05, 0.2, 0.5)[k % 3])
        if k % 10 == 0:  # the head centre exactly on a capsule's segment point
            c = caps[k // 10 % L]
            head = dyn.point_positions(c.link, np.vstack((0.5 * (c.p0 + c.p1),)))[0]
        hv = rng.normal(scale=0.5, size=3) if k % 2 else np.zeros(3)
        B = rng.normal(size=(7, 2))
        u_nom = rng.normal(scale=10, size=7)
        constrained = rng.random(L) < 0.8
        ref = rs.barrier_rows(dyn, caps, head, hv, bp, B, u_nom, constrained)
        H, J6, a6 = dyn.frames_kinematics(fids)
        C, u, scale = np.full((L + 3, 2), 7.0), np.full(L + 3, 7.0), np.full(L + 3, 7.0)
        h, dist, clear = np.empty(L), np.empty(L), np.empty(L)
        rowstate = np.empty(L, dtype=np.int64)
        # activation inf, authority test off (-1): the rows of every constrained link.
        i_min, c_min = kb.barrier_rows(H, J6, a6, P, radius, dyn.dq, head, hv, bp.a_br, bp.link_margin + bp.r_o,
                                       bp.h_eps, bp.gamma, bp.omega, bp.sliding_term, dyn.mass_inverse(),
                                       dyn.coriolis(), B, u_nom, constrained, C, u, scale, h, dist, clear, np.inf,
                                       -1.0, rowstate)
        assert np.array_equal(rowstate, np.where(constrained, kb.ROW_ACTIVE, kb.ROW_MONITOR))
        # Head centre on a segment: n̂ = Δρ / 1e-9 with |Δρ| ~ 1e-17 is round-off of the
        # end points (H @ P summed in another order), amplified 1e8 in h and the rows.
        on_segment = k % 10 == 0
        for name, got in (('C', C[:L]), ('u', u[:L]), ('scale', scale[:L]), ('h', h), ('dist', dist),
                          ('clearance', clear)):
            tol = 1e-6 if on_segment and name not in ('dist', 'clearance') else (1e-11 if name in ('C', 'u') else 1e-12)
            close(got, ref[name], rtol=tol)
        assert np.all(C[L:] == 7.0) and np.all(u[L:] == 7.0)  # only the barrier rows are written
        assert i_min == int(np.argmin(ref['h'])) and c_min == pytest.approx(ref['clearance'].min(), rel=1e-13)
        n_inside += bool(np.any(ref['dist'] < radius + bp.r_o + bp.link_margin))
        n_interior += 1
    assert n_inside >= 10  # the x < 0 branch of φ was exercised


def test_chain_frames_equal_pinocchio(robot):
    """The kernel's link-frame kinematics equal Dynamics.frames_kinematics (Pinocchio)."""
    from robot_impedance.safety.barrier import _chain_constants

    rng = np.random.default_rng(SEED + 10)
    dyn = robot.dyn
    fids = [dyn.frame_id(c.link) for c in robot.caps] + [dyn.frame_id(robot.frame)]
    chain = _chain_constants(dyn.model, fids)
    assert chain is not None
    L = len(fids)
    Hf, J6, a6 = np.empty((L, 4, 4)), np.empty((L, 6, 7)), np.empty((L, 6))
    for k in range(100):
        q = rng.uniform(robot.lo - 0.5, robot.hi + 0.5)
        dq = rng.normal(scale=(0.0, 1.0, 3.0)[k % 3], size=7)
        dyn.update(q, dq)
        H, J, a = dyn.frames_kinematics(fids)
        kb.chain_frames(q, dq, *chain, Hf, J6, a6)
        close(Hf, H)
        close(J6, J)
        close(a6, a)


def test_input_terms_equal_numpy_and_flag_nonfinite():
    rng = np.random.default_rng(SEED + 1)
    for r in (1, 4):
        for _ in range(30):
            Z = np.linalg.qr(rng.normal(size=(7, r)))[0].T
            N = rng.normal(size=(r, 7))
            v_N, dq_err, u_nom = rng.normal(size=r), rng.normal(size=7), rng.normal(size=7)
            alpha = rng.uniform(0, 1)
            B, zdq, norms = np.empty((7, 2)), np.empty(r), np.empty(3)
            assert kq.input_terms(Z, N, v_N, dq_err, u_nom, alpha, B, zdq, norms)
            Br, zr, nr = rs.input_terms(Z, N, v_N, dq_err, alpha)
            close(B, Br)
            close(zdq, zr)
            close(norms, nr)
        # Each non-finite input (and an overflowing B) is refused.
        base = dict(Z=Z, N=N, v_N=v_N, dq_err=dq_err, u_nom=u_nom)
        for name in ('N', 'v_N', 'dq_err', 'u_nom', 'Z'):
            for bad in (np.nan, np.inf):
                a = dict(base)
                a[name] = base[name].copy()
                a[name].flat[0] = bad
                assert not kq.input_terms(a['Z'], a['N'], a['v_N'], a['dq_err'], a['u_nom'], 0.1, B, zdq, norms)
        big = dict(base, N=np.full((r, 7), 1e300), dq_err=np.full(7, 1e10))
        assert not kq.input_terms(big['Z'], big['N'], big['v_N'], big['dq_err'], big['u_nom'], 0.1, B, zdq, norms)


# ------------------------------------------------------------- QP (45)


def random_qp(rng, m, feasible):
    C = rng.normal(size=(m, 2)) * rng.uniform(0.1, 10, (m, 1))
    u = rng.normal(scale=2.0, size=m) * np.linalg.norm(C, axis=1)
    if feasible:
        u = np.maximum(u, C @ rng.uniform(-2, 2, 2) + rng.choice((0.0, 1e-6, 0.01)))
    return C, u


def degenerate_qp(rng, m):
    """Rows with exact duplicates, antiparallel pairs (strips), near-parallel pairs,
    zero rows (u ≥ 0 and u < 0), huge and tiny scales."""
    C, u = random_qp(rng, m, rng.random() < 0.6)
    kind = rng.integers(6)
    i, k = rng.choice(m, 2, replace=False)
    if kind == 0:
        C[k], u[k] = C[i], u[i]  # duplicate
    elif kind == 1:
        C[k], u[k] = -C[i] * rng.uniform(0.5, 2), -u[i] * rng.uniform(0.5, 2) + rng.normal(scale=0.1)  # strip
    elif kind == 2:
        C[k] = C[i] + rng.normal(scale=1e-11, size=2)  # near-parallel
        u[k] = u[i] + rng.normal(scale=1e-3)
    elif kind == 3:
        C[k] = 0.0
        u[k] = rng.choice((0.0, 1.0, -1e-3))  # zero row
    elif kind == 4:
        C[k] *= 1e8
        u[k] *= 1e8
        C[i] *= 1e-8
        u[i] *= 1e-8
    else:
        C[k] = 1e-12 * rng.normal(size=2)  # below zero_row_tol only with the row scale
    return C, u


def kernel_qp(C, u, scale, beta, z_upper):
    m = C.shape[0]
    z, active, info = np.empty(2), np.empty(m + 2, dtype=bool), np.empty(2)
    code = kqp.qp2_solve(C, u, scale, np.array((1.0, beta**2)), z_upper, 1e-8, 1e-9, 1e-6, 1e-12, z, active, info)
    return code, z, active


def test_qp_kernel_equals_numpy_exact():
    rng = np.random.default_rng(SEED + 2)
    names = {kqp.QP_SOLVED: 'solved', kqp.QP_INFEASIBLE: 'infeasible', kqp.QP_ZERO_ROW_INFEASIBLE: 'infeasible',
             kqp.QP_NONFINITE: 'failed', kqp.QP_RESIDUAL: 'failed'}
    seen = {}
    for k in range(1500):
        m = int(rng.integers(1, 14))
        beta = float(rng.choice((0.5, 1.0, 3.0)))
        z_upper = np.array([rng.choice((np.inf, rng.uniform(0.5, 5))) for _ in range(2)])
        if m >= 2 and k % 3 == 0:
            C, u = degenerate_qp(rng, m)
        else:
            C, u = random_qp(rng, m, rng.random() < 0.6)
        scale = np.ones(m) if k % 2 else rng.uniform(0.5, 1e4, m)
        if k % 97 == 0:
            (C if k % 2 else u).flat[int(rng.integers(u.size))] = np.nan
        code, z, active = kernel_qp(C, u, scale, beta, z_upper)
        st, zr, ar = rs.scbfqp(C, u, scale, beta, z_upper)
        assert names[code] == st, (k, code, st)
        seen[st] = seen.get(st, 0) + 1
        if st == 'solved':
            close(z, zr)
            np.testing.assert_array_equal(active, ar)
    assert seen.get('solved', 0) > 500 and seen.get('infeasible', 0) > 300 and seen.get('failed', 0) >= 10


def prox_vs_exact(C, u, scale, beta, z_upper, names):
    ex = SCBFQP(len(u), beta, z_upper=z_upper, solver='exact', row_names=names).solve(C, u, row_scale=scale)
    px = SCBFQP(len(u), beta, z_upper=z_upper, solver='proxsuite', row_names=names).solve(C, u, row_scale=scale)
    return ex, px


def assert_same_answer(ex, px, beta):
    assert ex.status is px.status, (ex.status, ex.reason, px.status, px.reason)
    if ex.status is QPStatus.SOLVED:
        assert ex.solver == 'exact' and ex.iterations == 0
        H = np.diag((1.0, beta**2))
        fe, fp = 0.5 * ex.z @ H @ ex.z, 0.5 * px.z @ H @ px.z
        assert fe <= fp + 1e-9 * (1 + fp)  # exact is never worse
        np.testing.assert_allclose(ex.z, px.z, atol=1e-5 * (1 + np.abs(px.z).max()))
        assert ex.z.flags.writeable is False and ex.active.flags.writeable is False
    else:
        assert ex.z is None and not ex.active.any()


def test_exact_qp_matches_proxsuite_random():
    rng = np.random.default_rng(SEED + 3)
    counts = {}
    for k in range(600):
        m = 11
        beta = float(rng.choice((0.5, 1.0, 3.0)))
        z_upper = np.array((rng.choice((np.inf, rng.uniform(1, 10))), rng.choice((np.inf, rng.uniform(1, 10)))))
        C, u = random_qp(rng, m - 2, rng.random() < 0.6)
        A_kd, b_kd = positivity_rows(10.0, 2.0, 0.01, 0.01)
        C, u = np.vstack((C, A_kd)), np.concatenate((u, b_kd))
        ex, px = prox_vs_exact(C, u, None, beta, z_upper, None)
        assert_same_answer(ex, px, beta)
        counts[ex.status] = counts.get(ex.status, 0) + 1
    assert counts.get(QPStatus.SOLVED, 0) > 200 and counts.get(QPStatus.INFEASIBLE, 0) > 100


def test_exact_qp_degenerate_rows_and_faults():
    rng = np.random.default_rng(SEED + 4)
    for _ in range(300):
        C, u = degenerate_qp(rng, 8)
        ex, px = prox_vs_exact(C, u, np.ones(8), 1.0, np.full(2, np.inf), None)
        assert_same_answer(ex, px, 1.0)
    names = tuple('abcde')
    qp = SCBFQP(5, 1.0, solver='exact', row_names=names)
    C = np.array([[-1.0, 0.0], [1.0, 0.0], [0.0, 1.0], [0.0, -1.0], [1.0, 1.0]])
    u = np.array([-1.0, -1.0, 5.0, 5.0, 10.0])
    sol = qp.solve(C, u)  # z₁ ≥ 1 and z₁ ≤ -1
    assert sol.status is QPStatus.INFEASIBLE and sol.z is None and sol.solver == 'exact'
    C2, u2 = C.copy(), np.array([-1e-3, 1.0, 1.0, 1.0, 1.0])
    C2[0] = 0.0
    sol = qp.solve(C2, u2)
    assert sol.status is QPStatus.INFEASIBLE and "'a'" in sol.reason
    u2[0] = 0.0
    sol = qp.solve(C2, u2)
    assert sol.status is QPStatus.SOLVED and np.allclose(sol.z, 0.0)
    for bad in (np.nan, np.inf, -np.inf):
        C3 = C.copy()
        C3[4, 1] = bad
        sol = qp.solve(C3, u)
        assert sol.status is QPStatus.FAILED and "'e'" in sol.reason
        sol = qp.solve(C, u, row_scale=np.array([1, 1, bad, 1, 1.0]))
        assert sol.status is QPStatus.FAILED
    # Upper bounds (the box), tightened like the rows.
    qp = SCBFQP(2, 1.0, z_upper=(0.5, np.inf), row_names=('a', 'b'), solver='exact')
    assert qp.solve(np.array([[-1.0, 0.0], [0.0, -1.0]]), np.array([-1.0, 10.0])).status is QPStatus.INFEASIBLE
    sol = qp.solve(np.array([[-1.0, 0.0], [0.0, -1.0]]), np.array([-0.2, -3.0]))
    np.testing.assert_allclose(sol.z, (0.2 + 1e-8, 3.0 + 1e-8), atol=1e-12)
    assert sol.active.tolist() == [True, True, False, False]
    assert qp.solve(np.array([[-1.0, 0.0], [0.0, -1.0]]), np.array([-0.5, -3.0])).status is QPStatus.INFEASIBLE
    sol = qp.solve(np.array([[-1.0, 0.0], [0.0, -1.0]]), np.array([-0.5 + 5e-7, -3.0]))
    assert sol.status is QPStatus.SOLVED and sol.active.tolist() == [True, True, True, False]
    with pytest.raises(ValueError):
        SCBFQP(2, 1.0, solver='osqp')
    with pytest.raises(ValueError):
        SupervisorParams(qp_solver='osqp')


def test_exact_qp_matches_proxsuite_on_the_experiment():
    """The QPs of the seed-2 experiment (seed2_ns_qp, the barrier row of panda_link3
    active for seconds), captured from the in-process loop, solved by both."""
    from robot_impedance import benchmark

    captured = []
    # The supervisor's solves (its fused kernel, kernels.scbf.supervisor_step, on the
    # Panda): the QP's rows C, u, scales (in the workspace, argument 23) as solved, H and
    # z_upper (in par, argument 21).
    orig = kq.supervisor_step

    def spy(*a):
        out = orig(*a)
        if out[3] >= 0 or out[3] == kq.STEP_TANK:  # qp2_solve ran
            ws, par, o = a[23], a[21], kq.ws_layout(len(a[0]), len(a[6]))
            C, u, scale = ws[o[1]:o[2]].reshape(-1, 2), ws[o[2]:o[3]], ws[o[3]:o[4]]
            names = tuple(f'row{i}' for i in range(len(u)))
            captured.append((C.copy(), u.copy(), scale.copy(), par[kq.PAR_HD + 1] ** 0.5,
                             par[kq.PAR_ZU:kq.PAR_ZU + 2].copy(), names))
        return out

    kq.supervisor_step = spy
    try:
        benchmark.seed2_loop('seed2_ns_qp', 1.5, timed=False)
    finally:
        kq.supervisor_step = orig
    assert len(captured) > 1000
    n_active = 0
    for C, u, scale, beta, z_upper, names in captured[::5]:
        ex, px = prox_vs_exact(C, u, scale, beta, z_upper, names)
        assert_same_answer(ex, px, beta)
        n_active += bool(ex.status is QPStatus.SOLVED and ex.active[:len(u) - 3].any())
    assert n_active > 50


@pytest.mark.parametrize('name', ['panda', 'lwr4'])
def test_supervisor_exact_equals_proxsuite(name):
    """Both solvers drive the supervisor to the same z, status and tank on random
    states near the head (ProxSuite to its tolerance)."""
    rob = Robot(name)
    rng = np.random.default_rng(SEED + 5)
    kind = 'pose' if name == 'panda' else 'position'
    sups = {s: SafetySupervisor(rob.dyn, rob.caps, SupervisorParams(qp_solver=s, d_max=30.0))
            for s in ('exact', 'proxsuite')}
    n_solved = 0
    for _ in range(150):
        q, dq = rob.random_state(rng, vel=0.5)
        J = rob.dyn.frame_jacobian(rob.frame, kind)
        ns = null_projector_terms(rob.dyn.mass(), J, null_basis(J), dq)
        head = rob.head_near(rng, 0.3)
        dq_err = rng.normal(scale=0.3, size=7)
        u_nom = rng.normal(scale=5, size=7)
        res = {s: sup.step(ns, dq_err, u_nom, head) for s, sup in sups.items()}
        e, p = res['exact'], res['proxsuite']
        assert e.status is p.status and e.shutdown == p.shutdown
        np.testing.assert_allclose(e.z, p.z, atol=1e-5 * (1 + np.abs(p.z).max()))
        np.testing.assert_allclose(e.delta_tau, p.delta_tau, rtol=1e-4, atol=1e-6)
        np.testing.assert_allclose(e.h, p.h, rtol=1e-14)
        assert e.h_min_link == p.h_min_link and e.distance_min == p.distance_min
        n_solved += e.status is QPStatus.SOLVED
        for sup in sups.values():
            sup.reset()
            sup.tank.reset(dk_prev=0.0)
    assert n_solved > 10  # the rest: infeasible (head on a hand row), unknown head, refused inputs
    # Unknown / broken head: worst case, latched, with either solver.
    for sup in sups.values():
        for hp, hv in ((None, None), (np.array((np.nan, 0, 0)), None), (head, np.array((0, np.inf, 0)))):
            sup.reset()
            r = sup.step(ns, dq_err, u_nom, hp, head_vel=hv)
            assert r.status is QPStatus.HEAD_UNKNOWN and r.shutdown
            np.testing.assert_array_equal(r.z, sup.shutdown_z())
        sup.reset()
        bad = dq_err.copy()
        bad[2] = np.nan
        r = sup.step(ns, bad, u_nom, head)
        assert r.status is QPStatus.FAILED and r.shutdown and np.isfinite(r.delta_tau).all()
        r = sup.step(ns, dq_err, u_nom, head)
        assert r.status is QPStatus.SHUTDOWN and r.shutdown  # latched until reset


# ------------------------------------------------------ null space (3-6, 14-16)


def test_cofactor_and_projector_kernels_equal_numpy(robot):
    rng = np.random.default_rng(SEED + 6)
    for _ in range(40):
        q, dq = robot.random_state(rng)
        J = robot.dyn.frame_jacobian(robot.frame, 'pose')
        z = np.empty(7)
        zn, fro2 = kn.cofactor_null(J, z)
        zr = rn.cofactor_null(J)
        assert zn == pytest.approx(np.linalg.norm(zr), rel=1e-12) and fro2 == pytest.approx((J * J).sum(), rel=1e-14)
        close(z, zr / np.linalg.norm(zr))
        close(z[None, :], null_basis(J))
        assert np.abs(J @ z).max() < 1e-12
        M = robot.dyn.mass()
        N = np.empty((1, 7))
        m_n, v = kn.projector_r1(z[None, :], M, dq, N)
        ref = null_projector_terms(M, J, z[None, :], dq)
        close(N, ref.N)
        assert m_n == pytest.approx(ref.M_N[0, 0], rel=1e-13) and v == pytest.approx(ref.v_N[0], rel=1e-11, abs=1e-13)


def test_log3_kernel_equals_numpy():
    rng = np.random.default_rng(SEED + 7)
    w = np.empty(3)
    angles = [None] * 200 + [0.0, 1e-9, 1e-7, 2e-6, math.pi - 2e-4, math.pi - 5e-5, math.pi - 1e-9, math.pi]
    for a in angles:
        R = random_rotation(rng, a)
        kn.log3(R, w)
        close(w, rn.log3(R))


def test_cartesian_tick_equals_numpy(robot):
    rng = np.random.default_rng(SEED + 8)
    K6 = np.array((800.0,) * 3 + (40.0,) * 3)
    D6 = np.array((60.0,) * 3 + (5.0,) * 3)
    for k in range(60):
        q, dq = robot.random_state(rng)
        dyn = robot.dyn
        p, R = dyn.frame_pose(robot.frame)
        p_D = p + rng.normal(scale=0.05, size=3)
        R_D = random_rotation(rng, rng.uniform(0, 0.5) if k % 5 else math.pi - 1e-6) @ R
        v_D, w_D = rng.normal(scale=0.1, size=3), rng.normal(scale=0.1, size=3)
        q_D = q + rng.normal(scale=0.2, size=7)
        decouple = bool(k % 2)
        delta = None if k % 3 == 0 else (rng.normal(scale=5), rng.normal())
        k_n, d_n = (0.0 if k % 7 == 0 else 10.0), 2.0
        near_pi = k % 5 == 0  # θ = acos(c) near π: dθ = dc / sin θ amplifies round-off ~1e6
        ref = rn.cartesian_compliance(dyn, robot.frame, p_D, R_D, v_D, w_D, q, dq, q_D, K6, D6, decouple, k_n, d_n,
                                      delta)
        J = dyn.frame_jacobian(robot.frame, 'pose')
        jdq = dyn.frame_jdot_qdot(robot.frame, 'pose')
        tau, e, terms, dq_err = cartesian_compliance_tick(dyn, J, jdq, (p, R), (p_D, R_D, v_D, w_D), q, dq, q_D, K6,
                                                          D6, decouple, k_n, d_n, delta)
        # Λ by LU solve vs np.linalg.inv: cond(J M⁻¹ Jᵀ) · 1e-16; near π the pose error's.
        close(tau, ref[0], rtol=1e-7 if near_pi else 1e-10)
        close(e, ref[1], rtol=1e-9 if near_pi else 1e-12)
        close(terms.Z, ref[2])
        close(terms.N, ref[3])
        assert terms.M_N[0, 0] == pytest.approx(ref[4], rel=1e-13) and terms.lambda_max == terms.M_N[0, 0]
        assert terms.v_N[0] == pytest.approx(ref[5], rel=1e-11, abs=1e-13)
        close(dq_err, ref[6])
        for a in (terms.Z, terms.N, terms.v_N, terms.M_N):
            assert not a.flags.writeable


def test_cartesian_tick_refuses_singular_and_nonfinite():
    rob = Robot('panda')
    dyn = rob.dyn
    q = np.zeros(7)
    q[3] = -0.5  # joints 1, 3, 5 aligned at q = 0 except the elbow: the Panda is fine here
    dyn.update(q, np.zeros(7))
    J = dyn.frame_jacobian(rob.frame, 'pose')
    args = (dyn.frame_jdot_qdot(rob.frame, 'pose'), dyn.frame_pose(rob.frame),
            (np.zeros(3), np.eye(3), np.zeros(3), np.zeros(3)), q, np.zeros(7), q, np.ones(6), np.ones(6), True,
            10.0, 2.0)
    Js = J.copy()
    Js[:, 6] = Js[:, 4]  # two equal columns: rank 5
    Js[:, 0] = Js[:, 2]
    with pytest.raises(SingularJacobianError):
        cartesian_compliance_tick(dyn, Js, *args)
    Jn = J.copy()
    Jn[2, 3] = np.nan
    with pytest.raises(ValueError):
        cartesian_compliance_tick(dyn, Jn, *args)
    tau = cartesian_compliance_tick(dyn, J, *args)[0]
    assert np.isfinite(tau).all()


@pytest.mark.parametrize('variant', ['scbf', 'compliance', 'none'])
def test_law_equals_numpy(variant):
    """CartesianNullspaceCompliance.compute / nominal (the kernel path) against the
    numpy law on a trajectory of random states (Panda, waypoints, delta)."""
    from robot_impedance.control.laws import CartesianNullspaceCompliance, LawInput

    rob = Robot('panda')
    rng = np.random.default_rng(SEED + 9)
    q0 = np.array((0.0, -0.3, 0.0, -2.0, 0.0, 1.8, 0.8))
    rob.dyn.update(q0, np.zeros(7))
    p0, _ = rob.dyn.frame_pose(rob.frame)
    wp = [0.0, *p0, 0.0, 1.0, 0.0, 0.0, 1.0, *(p0 + (0.05, 0.0, -0.05)), 0.0, 1.0, 0.0, 0.0]
    params = dict(K_t=600.0, K_r=30.0, D_t=50.0, D_r=4.0, k_n=10.0, d_n=2.0, decouple_task=True,
                  nullspace=variant, pose_waypoints=wp, tool_frame=rob.frame)
    law = CartesianNullspaceCompliance(rob.dyn, rob.frame, params)
    for k in range(30):
        t = 0.05 * k
        q = q0 + rng.normal(scale=0.05, size=7)
        dq = rng.normal(scale=0.3, size=7)
        rob.dyn.update(q, dq)
        delta = (rng.normal(scale=3), rng.normal()) if k % 2 else None
        tau = law.compute(LawInput(t, q, dq, None, delta))
        p_D, R_D, v_D, w_D = law.traj.sample(t)
        d = delta if variant == 'scbf' else None
        ref = rn.cartesian_compliance(rob.dyn, rob.frame, p_D, R_D, v_D, w_D, q, dq, law.q_D(t), law._K6, law._D6,
                                      True, 0.0 if variant == 'none' else 10.0, 2.0, d)
        close(tau, ref[0], rtol=1e-10)
        close(law.task_error, ref[1])
        tau_n, terms, dq_err = law.nominal(LawInput(t, q, dq))
        ref_n = rn.cartesian_compliance(rob.dyn, rob.frame, p_D, R_D, v_D, w_D, q, dq, law.q_D(t), law._K6, law._D6,
                                        True, 0.0 if variant == 'none' else 10.0, 2.0, None)
        close(tau_n, ref_n[0], rtol=1e-10)
        close(terms.N, ref_n[3])
        close(dq_err, ref_n[6])


def test_pose_reference_equals_numpy():
    """PoseTrajectory.sample / reference (kernel) against the numpy sampler and the
    law's q_D interpolation, at random times, the waypoint times and outside."""
    from robot_impedance.control.laws import PoseTrajectory
    from robot_impedance.io.msgconv import quat_from_matrix

    rng = np.random.default_rng(SEED + 11)
    for n_wp in (1, 2, 5):
        ts = np.cumsum(rng.uniform(0.2, 2.0, n_wp))
        wp = []
        for t in ts:
            wp += [t, *rng.normal(size=3), *quat_from_matrix(random_rotation(rng))]
        tr = PoseTrajectory(wp)
        Q = rng.normal(size=(n_wp, 7))
        for t in [*rng.uniform(ts[0] - 1, ts[-1] + 1, 200), *ts, ts[0] - 1e-12, ts[-1] + 1e-12]:
            ref, q_ref = rn.pose_reference(tr, t, Q)
            got = tr.reference(t, Q)
            for a, b in zip(got[:4], ref):
                close(a, b)
            close(got[4], q_ref)
            for a, b in zip(tr.sample(t), ref):
                close(a, b)
        with pytest.raises(ValueError):
            tr.reference(math.nan) if n_wp > 1 else (_ for _ in ()).throw(ValueError())


@pytest.mark.parametrize('name', ['panda', 'lwr4'])
def test_supervisor_chain_kernel_equals_frames_kinematics_path(name, monkeypatch):
    """The supervisor's kernel kinematics (chain_barrier_rows) and its fallback through
    Dynamics.frames_kinematics (models with other joints) give the same step."""
    import robot_impedance.safety.barrier as barrier_mod

    rob = Robot(name)
    rng = np.random.default_rng(SEED + 12)
    kind = 'pose' if name == 'panda' else 'position'
    # Two capsule tuples (the geometry is cached per tuple); the fast one's cached first,
    # in an empty cache (it clears itself at 16 sets: tests run before may have filled it).
    monkeypatch.setattr(barrier_mod, '_GEOMETRY', {})
    fast = SafetySupervisor(rob.dyn, tuple(list(rob.caps)), SupervisorParams(d_max=30.0))
    assert barrier_mod._capsule_geometry(rob.dyn, fast.capsules)[4] is not None
    monkeypatch.setattr(barrier_mod, '_chain_constants', lambda model, fids: None)
    slow = SafetySupervisor(rob.dyn, tuple(list(rob.caps)), SupervisorParams(d_max=30.0))
    assert slow.capsules is not fast.capsules
    for _ in range(60):
        q, dq = rob.random_state(rng, vel=0.5)
        J = rob.dyn.frame_jacobian(rob.frame, kind)
        ns = null_projector_terms(rob.dyn.mass(), J, null_basis(J), dq)
        head, hv = rob.head_near(rng, 0.3), rng.normal(scale=0.3, size=3)
        dq_err, u_nom = rng.normal(scale=0.3, size=7), rng.normal(scale=5, size=7)
        a = fast.step(ns, dq_err, u_nom, head, head_vel=hv)
        b = slow.step(ns, dq_err, u_nom, head, head_vel=hv)
        assert a.status is b.status and a.h_min_link == b.h_min_link
        close(a.h, b.h)
        close(a.z, b.z, rtol=1e-9)
        assert a.distance_min == pytest.approx(b.distance_min, rel=1e-13)
        fast.reset()
        slow.reset()
    assert barrier_mod._capsule_geometry(rob.dyn, slow.capsules)[4] is None  # the fallback really ran
    assert barrier_mod._capsule_geometry(rob.dyn, fast.capsules)[4] is not None


# ------------------------------------------- the fused per-tick kernels (round 2)


def test_spd_inverse_equals_numpy(robot):
    rng = np.random.default_rng(SEED + 13)
    out = np.empty((7, 7))
    for _ in range(40):
        robot.random_state(rng)
        M = robot.dyn.mass()
        assert kq.spd_inverse(M, out)
        close(out, np.linalg.inv(M), rtol=1e-11)
        np.testing.assert_array_equal(out, out.T)
        close(out, robot.dyn.mass_inverse(), rtol=1e-11)
    assert not kq.spd_inverse(-np.eye(7), out)
    bad = robot.dyn.mass().copy()
    bad[3, 3] = np.nan
    assert not kq.spd_inverse(bad, out)


def test_checked_projector_kernel_equals_numpy(robot):
    rng = np.random.default_rng(SEED + 14)
    for _ in range(40):
        q, dq = robot.random_state(rng)
        J = robot.dyn.frame_jacobian(robot.frame, 'pose')
        M = robot.dyn.mass()
        Z = null_basis(J) * rng.uniform(0.9, 1.1)
        N = np.empty((1, 7))
        jz, jmax, zz, m_n, v = kn.checked_projector_r1(M, J, Z, dq, N)
        assert jz == pytest.approx(float(np.abs(J @ Z.T).max()), rel=1e-6, abs=1e-15)
        assert jmax == float(np.abs(J).max()) and zz == pytest.approx(float(Z[0] @ Z[0]), rel=1e-15)
        ZM = Z @ M
        close(N, ZM / float(ZM[0] @ Z[0]))
        assert m_n == pytest.approx(float(ZM[0] @ Z[0]), rel=1e-13)
        assert v == pytest.approx(float(N[0] @ dq), rel=1e-12, abs=1e-14)
    Jn = J.copy()
    Jn[4, 2] = np.nan
    jz, jmax, *_ = kn.checked_projector_r1(M, Jn, Z, dq, N)
    assert math.isnan(jz) and math.isnan(jmax)
    with pytest.raises(ValueError):
        null_projector_terms(M, Jn, Z, dq)
    with pytest.raises(ValueError):
        null_projector_terms(M, J, 2.0 * null_basis(J), dq)


@pytest.mark.parametrize('decouple', [True, False])
def test_cartesian_law_tick_equals_numpy(robot, decouple):
    """The law's fused tick (reference sampling, Cholesky solve with M, raw h and g)
    against the numpy law of the sampled reference; its refusal codes."""
    from robot_impedance.control.laws import PoseTrajectory
    from robot_impedance.io.msgconv import quat_from_matrix

    rng = np.random.default_rng(SEED + 15)
    dyn = robot.dyn
    fid = dyn.frame_id(robot.frame)
    KD = np.array((800.0,) * 3 + (40.0,) * 3 + (60.0,) * 3 + (5.0,) * 3)
    for k in range(40):
        q, dq = robot.random_state(rng)
        p, R = dyn.frame_pose(robot.frame)
        wp = []
        for i in range(3):
            wp += [0.5 * i, *(p + rng.normal(scale=0.05, size=3)), *quat_from_matrix(random_rotation(rng, 0.3) @ R)]
        tr = PoseTrajectory(wp)
        Q = q + rng.normal(scale=0.2, size=(3, 7))
        t = rng.uniform(-0.2, 1.2)
        k_n, d_n = (0.0 if k % 7 == 0 else 10.0), 2.0
        delta = None if k % 3 == 0 else (rng.normal(scale=5), rng.normal())
        dk, dd = (0.0, 0.0) if delta is None else delta
        pp, J6, a6 = dyn.frame_terms(fid)
        M, nle, g = dyn.raw_terms()
        out = np.empty(34)
        zn, fro2, m_n, v, code = kn.cartesian_law_tick(t, tr.t, tr._P, tr._Rs, tr._dp, tr._W, tr._RW, Q, J6, a6, pp,
                                                       R, M, nle, g, q, dq, KD, decouple, k_n, d_n, dk, dd, 1e-6,
                                                       out)
        assert code == kn.LAW_OK
        p_D, R_D, v_D, w_D, q_D = tr.reference(t, Q)
        ref = rn.cartesian_compliance(dyn, robot.frame, p_D, R_D, v_D, w_D, q, dq, q_D, KD[:6], KD[6:], decouple,
                                      k_n, d_n, delta)
        close(out[:7], ref[0], rtol=1e-10)
        close(out[7:13], ref[1])
        close(out[13:20], ref[2][0])
        close(out[20:27], ref[3][0])
        close(out[27:], ref[6])
        assert m_n == pytest.approx(ref[4], rel=1e-13) and v == pytest.approx(ref[5], rel=1e-11, abs=1e-13)
        assert zn == pytest.approx(math.sqrt(np.linalg.det(J6 @ J6.T)), rel=1e-9)
        assert fro2 == pytest.approx(float((J6 * J6).sum()), rel=1e-14)
    args = (tr.t, tr._P, tr._Rs, tr._dp, tr._W, tr._RW, Q, J6, a6, pp, R)
    rest = (q, dq, KD, decouple, 10.0, 2.0, 0.0, 0.0, 1e-6, out)
    assert kn.cartesian_law_tick(math.nan, *args, M, nle, g, *rest)[4] == kn.LAW_BAD_TIME
    code = kn.cartesian_law_tick(0.1, *args, -np.eye(7), nle, g, *rest)[4]
    assert code == (kn.LAW_NOT_PD if decouple else kn.LAW_OK)  # M⁻¹ only read with decouple
    assert kn.cartesian_law_tick(0.1, *args, M, nle, g, q[:6], dq, *rest[2:])[4] == kn.LAW_BAD_INPUT
    assert kn.cartesian_law_tick(0.1, *args[:6], Q[:2], *args[7:], M, nle, g, *rest)[4] == kn.LAW_BAD_INPUT
    # Singular (two pairs of equal columns: rank 5): the quick rank test hands over to the exact one.
    Js = J6.copy()
    Js[:, 6] = Js[:, 4]
    Js[:, 0] = Js[:, 2]
    assert kn.cartesian_law_tick(0.1, *args[:7], Js, *args[8:], M, nle, g, *rest)[4] == kn.LAW_RANK_CHECK
    Jn = J6.copy()
    Jn[1, 1] = np.nan
    assert kn.cartesian_law_tick(0.1, *args[:7], Jn, *args[8:], M, nle, g, *rest)[4] in (kn.LAW_RANK_CHECK,
                                                                                         kn.LAW_SINGULAR)


def test_law_falls_back_and_raises_as_before():
    """CartesianNullspaceCompliance: a NaN time raises ValueError (the sampler's), as
    before the fused kernel; a list state takes the accessor path, same torque."""
    from robot_impedance.control.laws import CartesianNullspaceCompliance, LawInput

    rob = Robot('panda')
    q0 = np.array((0.0, -0.3, 0.0, -2.0, 0.0, 1.8, 0.8))
    from robot_impedance.io.msgconv import quat_from_matrix

    rob.dyn.update(q0, np.zeros(7))
    p0, R0 = rob.dyn.frame_pose(rob.frame)
    qw = quat_from_matrix(R0)
    wp = [0.0, *p0, *qw, 1.0, *(p0 + (0.03, 0.0, -0.03)), *qw]
    params = dict(K_t=600.0, K_r=30.0, D_t=50.0, D_r=4.0, k_n=10.0, d_n=2.0, decouple_task=True,
                  nullspace='scbf', pose_waypoints=wp, tool_frame=rob.frame)
    law = CartesianNullspaceCompliance(rob.dyn, rob.frame, params)
    dq = np.full(7, 0.1)
    rob.dyn.update(q0, dq)
    a = law.compute(LawInput(0.3, q0, dq, None, (1.0, -0.5)))
    ta = law.terms
    b = law.compute(LawInput(0.3, q0.tolist(), dq.tolist(), None, (1.0, -0.5)))
    close(a, b, rtol=1e-10)
    close(ta.N, law.terms.N)
    assert law.terms is law.terms and not law.terms.N.flags.writeable
    with pytest.raises(ValueError):
        law.compute(LawInput(math.nan, q0, dq))


@pytest.mark.parametrize('name', ['panda', 'lwr4'])
def test_supervisor_fused_step_equals_parts(name, monkeypatch):
    """SafetySupervisor.step through the fused kernel and kernel by kernel (_step_parts,
    the same chain kinematics): same result, latch and tank on random states, with an
    unknown head, refused inputs and the latched shutdown in between."""
    rob = Robot(name)
    rng = np.random.default_rng(SEED + 16)
    kind = 'pose' if name == 'panda' else 'position'
    fused = SafetySupervisor(rob.dyn, rob.caps, SupervisorParams(d_max=30.0))
    parts = SafetySupervisor(rob.dyn, rob.caps, SupervisorParams(d_max=30.0))
    monkeypatch.setattr(parts, '_step_fused', lambda *a: None)
    n_solved = 0
    for k in range(80):
        q, dq = rob.random_state(rng, vel=0.5)
        J = rob.dyn.frame_jacobian(rob.frame, kind)
        ns = null_projector_terms(rob.dyn.mass(), J, null_basis(J), dq)
        head, hv = rob.head_near(rng, 0.3), (None if k % 4 == 0 else rng.normal(scale=0.3, size=3))
        dq_err, u_nom = rng.normal(scale=0.3, size=7), rng.normal(scale=5, size=7)
        if k % 10 == 3:
            head = None
        if k % 10 == 6:
            dq_err[1] = np.nan
        if k % 10 != 7:  # at 7 the shutdown latched at 6 is still on
            fused.reset()
            parts.reset()
        a = fused.step(ns, dq_err, u_nom, head, head_vel=hv)
        b = parts.step(ns, dq_err, u_nom, head, head_vel=hv)
        assert a.status is b.status and a.shutdown == b.shutdown and a.reason == b.reason
        assert a.h_min_link == b.h_min_link
        if b.h is None:
            assert a.h is None
        else:
            close(a.h, b.h)
            assert a.distance_min == pytest.approx(b.distance_min, rel=1e-13)
        close(a.z, b.z, rtol=1e-9)
        close(a.delta_tau, b.delta_tau, rtol=1e-9)
        np.testing.assert_array_equal(a.active, b.active)
        assert a.tank_energy == pytest.approx(b.tank_energy, rel=1e-12)
        assert a.alpha_bound == pytest.approx(b.alpha_bound, rel=1e-12, nan_ok=True)
        assert not a.z.flags.writeable and not a.delta_tau.flags.writeable
        n_solved += a.status is QPStatus.SOLVED
        if k % 10 == 7:
            assert a.status is QPStatus.SHUTDOWN
    assert n_solved > 10  # the rest: infeasible (head on a hand row), unknown head, refused inputs

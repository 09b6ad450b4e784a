"""The closed-form contraction of the inertia derivative ∂M/∂q (the DCI gradient's
inertia term, kernels.redundancy.inertia_derivative_contraction) against numpy
references written here: the same recursion in spatial algebra on Pinocchio's own
kinematics, Pinocchio's RNEA derivatives and central finite differences of M(q) —
on both robots and on a branched chain with unaligned axes; and the DCI kernels
built on it against each other and the numpy path."""
from __future__ import annotations

import numpy as np
import pinocchio as pin
import pytest

from robot_impedance.experiments import comanip
from robot_impedance.model.dynamics import Dynamics, inv3
from robot_impedance.kernels import laws as K
from robot_impedance.kernels import redundancy as KR
from robot_impedance.control.laws import LawInput, make_law
from robot_impedance.control.redundancy import RedundancyIndices, chain_constants, dci
from robot_impedance.model.robots import load_robot

ROBOTS = ['lwr4', 'panda']


def _close(a, b, rel):
    a, b = np.asarray(a), np.asarray(b)
    assert a.shape == b.shape
    scale = max(float(np.abs(b).max()), 1e-300)
    assert float(np.abs(a - b).max()) <= rel * scale, (a, b)


def _cross_motion(s):
    """6×6 matrix of s × (motion vectors [linear; angular])."""
    v, w = s[:3], s[3:]
    X = np.zeros((6, 6))
    X[:3, :3] = X[3:, 3:] = pin.skew(w)
    X[:3, 3:] = pin.skew(v)
    return X


def _reference(model, q, Y, G):
    """g_k = −2 ⟨Gs, (S_k × V_k)ᵀ P_k⟩ in world spatial algebra from Pinocchio's
    kinematics: S = the WORLD joint Jacobian, I_b = oMi_b · inertia_b, V_b = J_b Yᵀ
    (J_b: the columns of b's supporting joints), P_k = Σ_{b in subtree(k)} I_b V_b."""
    data = model.createData()
    pin.computeJointJacobians(model, data, q)
    S = data.J.copy()
    n = model.nv
    Gs = 0.5 * (G + G.T)
    V, IV = {}, {}
    for b in range(1, model.njoints):
        Jb = np.zeros((6, n))
        for j in model.supports[b][1:]:
            Jb[:, j - 1] = S[:, j - 1]
        V[b] = Jb @ Y.T
        IV[b] = data.oMi[b].act(model.inertias[b]).matrix() @ V[b]
    g = np.zeros(n)
    for k in range(1, model.njoints):
        P = sum(IV[b] for b in model.subtrees[k])
        g[k - 1] = -2.0 * np.sum(Gs * ((_cross_motion(S[:, k - 1]) @ V[k]).T @ P))
    return g


def _by_rnea(model, q, Y, G):
    """⟨G, Y ∂M_k Yᵀ⟩ = Σ_{r,s} G_rs Y_r · ∂(M a_s)/∂q_k through computeRNEADerivatives
    (q̇ = 0, no gravity), a_s = Y_s."""
    m = pin.Model(model)
    m.gravity.linear[:] = 0.0
    data = m.createData()
    D = [pin.computeRNEADerivatives(m, data, q, np.zeros(m.nv), Y[s])[0].copy() for s in range(3)]
    return np.array([sum(G[r, s] * (Y[r] @ D[s][:, k]) for r in range(3) for s in range(3))
                     for k in range(m.nv)])


def _by_finite_differences(model, q, Y, G, h=1e-6):
    data = model.createData()
    g = np.zeros(model.nv)
    for k in range(model.nv):
        e = np.zeros(model.nv)
        e[k] = h
        dM = (pin.crba(model, data, q + e).copy() - pin.crba(model, data, q - e).copy()) / (2 * h)
        g[k] = np.sum(G * (Y @ dM @ Y.T))
    return g


def _branched_model():
    """Five revolute joints, two branches from joint 2 (3 and 4 → 5), every joint type
    the gradients take, random placements and inertias."""
    rng = np.random.default_rng(11)
    model = pin.Model()
    axis = rng.normal(size=3)
    joints = [pin.JointModelRZ(), pin.JointModelRevoluteUnaligned(axis / np.linalg.norm(axis)),
              pin.JointModelRX(), pin.JointModelRY(), pin.JointModelRevoluteUnaligned(np.array([0.0, -1.0, 0.0]))]
    for i, (parent, joint) in enumerate(zip([0, 1, 2, 2, 4], joints)):
        placement = pin.SE3(pin.exp3(rng.normal(size=3)), rng.normal(scale=0.3, size=3))
        jid = model.addJoint(parent, joint, placement, f'j{i}')
        model.appendBodyToJoint(jid, pin.Inertia.Random(), pin.SE3.Identity())
    return model


@pytest.mark.parametrize('name', ROBOTS + ['branched'])
def test_inertia_contraction_matches_the_references(name):
    model = _branched_model() if name == 'branched' else Dynamics(load_robot(name)).model
    parent, chain = chain_constants(model)
    assert list(parent) == [model.parents[j] - 1 for j in range(1, model.njoints)]
    rng = np.random.default_rng(5)
    for _ in range(6):
        q = rng.uniform(-2.5, 2.5, model.nq)
        Y, G = rng.normal(size=(3, model.nv)), rng.normal(size=(3, 3))
        g = KR.inertia_derivative_contraction(q, parent, chain, Y, G)
        _close(g, _reference(model, q, Y, G), 1e-12)
        _close(g, _by_rnea(model, q, Y, G), 1e-11)
        _close(g, _by_finite_differences(model, q, Y, G), 1e-7)


def test_inertia_contraction_reads_only_the_symmetric_part_of_g():
    model = Dynamics(load_robot('lwr4')).model
    parent, chain = chain_constants(model)
    rng = np.random.default_rng(2)
    q, Y, G = rng.uniform(-1, 1, 7), rng.normal(size=(3, 7)), rng.normal(size=(3, 3))
    A = G - G.T                                           # Y ∂M Yᵀ is symmetric: ⟨A, ·⟩ = 0
    _close(KR.inertia_derivative_contraction(q, parent, chain, Y, G + A),
           KR.inertia_derivative_contraction(q, parent, chain, Y, G), 1e-13)
    assert np.abs(KR.inertia_derivative_contraction(q, parent, chain, Y, A)).max() \
        <= 1e-13 * np.abs(KR.inertia_derivative_contraction(q, parent, chain, Y, G)).max()


@pytest.mark.parametrize('offdiag', [False, True])
@pytest.mark.parametrize('robot', ROBOTS)
def test_dci_kernels_agree_with_each_other_and_the_numpy_path(robot, offdiag):
    desc = load_robot(robot)
    dyn = Dynamics(desc)
    ind = RedundancyIndices(dyn, desc.tool_frame)
    rng = np.random.default_rng(8)
    lo, hi = np.asarray(desc.q_lower), np.asarray(desc.q_upper)
    for _ in range(5):
        q = lo + (hi - lo) * rng.uniform(0.1, 0.9, desc.nq)
        dq = rng.normal(size=desc.nq)
        dyn.update(q, dq)
        J6, Y, Lam = ind.terms()
        psi, g, L = ind.dci((J6, Y, Lam), offdiag)
        psi_np, g_np, _ = ind._dci_numpy(J6, Y, Lam, offdiag)   # the RNEA-derivative form
        assert psi == pytest.approx(psi_np, rel=1e-12) and L is Lam
        _close(g, g_np, 1e-10)
        buf = np.full(desc.nq, np.nan)
        assert KR.dci_gradient_into(J6, Y, Lam, q, ind.parent, ind.chain, buf, offdiag) == psi
        np.testing.assert_array_equal(buf, g)
        # the admittance's one call: terms, damping (constant, eq. 14), ψ, ∇ψ and τ
        p, _, a6 = dyn.frame_terms(dyn.frame_id(desc.tool_frame))
        M, nle, _ = dyn.raw_terms()
        F = rng.normal(size=3)
        for variable, speed in ((0.0, 0.0), (1.0, 0.0), (1.0, 1.0)):
            gains = np.empty(KR.N_GAINS)
            gains[[KR.GAIN_MASS, KR.GAIN_BN, KR.GAIN_K_DCI, KR.GAIN_VARIABLE, KR.GAIN_D, KR.GAIN_A, KR.GAIN_B,
                   KR.GAIN_D_MIN, KR.GAIN_DCI_OFFDIAG, KR.GAIN_SPEED]] = \
                1.1, 0.7, 0.5, variable, 60.0, 60.0, 4.0, 5.0, float(offdiag), speed
            out = KR.admittance_dci_step(J6, a6, M, nle, dq, F, gains, q, ind.parent, ind.chain)
            n = desc.nq
            v, Yk, Lk = np.empty(3), np.empty((3, n)), np.empty((3, 3))
            assert out[n + 1] == K.admittance_terms(J6[:3], M, dq, v, Yk, Lk)
            arg = np.full(3, np.linalg.norm(v)) if speed else np.abs(v)
            D = np.maximum(60.0 * np.exp(-4.0 * arg), 5.0) if variable else np.full(3, 60.0)
            _close(out[n + 2:], D, 1e-15)
            psi_k, g_k = KR.dci_gradient(J6, Yk, Lk, q, ind.parent, ind.chain, offdiag)
            assert out[n] == psi_k
            tau = K.admittance_torque(J6[:3], Yk, Lk, a6[:3], nle, dq, v, F, out[n + 2:], 1.1, False, F, F,
                                      0.0, 0.0, 0.7, g_k, -0.5)
            np.testing.assert_array_equal(out[:n], tau)


def test_admittance_dci_step_reports_a_singular_task_inertia():
    desc = load_robot('lwr4')
    dyn = Dynamics(desc)
    ind = RedundancyIndices(dyn, desc.tool_frame)
    dyn.update(np.full(7, 0.3), np.zeros(7))
    _, J6, a6 = dyn.frame_terms(dyn.frame_id(desc.tool_frame))
    M, nle, _ = dyn.raw_terms()
    J6 = J6.copy()
    J6[2] = 0.0                                               # J M⁻¹ Jᵀ singular
    out = KR.admittance_dci_step(J6, a6, M, nle, np.zeros(7), np.ones(3), np.ones(KR.N_GAINS), dyn.q,
                                 ind.parent, ind.chain)
    assert out[8] == 0.0
    out = KR.admittance_dci_step(J6[:, :6], a6, M, nle, np.zeros(7), np.ones(3), np.ones(KR.N_GAINS), dyn.q,
                                 ind.parent, ind.chain)
    assert np.isnan(out[7])                                   # sizes do not fit


@pytest.mark.parametrize('mode, objective, argument', [('constant', 'isotropy', 'axis'),
                                                       ('variable', 'isotropy', 'axis'),
                                                       ('variable', 'decoupling', 'speed')])
def test_admittance_with_the_dci_equals_its_numpy_path(mode, objective, argument):
    """Tick by tick against a twin that only takes the numpy form, through a fault:
    good samples, bad ones (held), good ones within fault_hold_time (still held), then
    admitting again."""
    desc = load_robot('lwr4')
    p = dict(comanip.controller_params(redundancy='dci', damping_mode=mode), tool_frame=desc.tool_frame,
             dci_objective=objective, damping_argument=argument)
    dk, dn = Dynamics(desc), Dynamics(desc)
    fast, slow = make_law('admittance', dk, p), make_law('admittance', dn, p)
    rng = np.random.default_rng(4)
    lo, hi = np.asarray(desc.q_lower), np.asarray(desc.q_upper)
    q0 = lo + (hi - lo) * rng.uniform(0.2, 0.8, 7)
    bad = {3: None, 4: np.array([np.nan, 0, 0, 0, 0, 0]), 5: np.array([500.0, 0, 0, 0, 0, 0])}
    for i in range(12):
        q, dq = q0 + 0.01 * i, 0.3 * rng.normal(size=7)
        w = bad.get(i, np.r_[rng.normal(size=3) * 5.0, 0.0, 0.0, 0.0])
        x = LawInput(0.15 * i, q, dq, None, None, w)      # fault_hold_time 0.5 s: held until i = 9
        dk.update(q, dq)
        dn.update(q, dq)
        tau = fast.compute(x)
        _close(tau, slow._compute_numpy(x), 1e-10)
        assert (fast.fault, fast.faults) == (slow.fault, slow.faults)
        np.testing.assert_allclose(fast.task_error, slow.task_error, rtol=0, atol=1e-15)
        _close(fast.damping_now, slow.damping_now, 1e-15)
        assert fast.index_value == pytest.approx(slow.index_value, rel=1e-12)
        assert bool(fast.fault) == (3 <= i < 9)
        if not fast.fault:
            J = dn.frame_jacobian(desc.tool_frame, 'position')
            assert fast.index_value == pytest.approx(dci(inv3(J @ dn.mass_inverse() @ J.T), objective == 'decoupling'),
                                                     rel=1e-10)

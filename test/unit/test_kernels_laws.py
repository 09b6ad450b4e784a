"""The compiled per-tick kernels of the seed-1 laws, the admittance, the redundancy
gradients and the momentum observer (robot_impedance.kernels.laws, .redundancy)
against numpy references written here from the equations, on random states of
both robots; and the fall-back to the numpy path on what the kernels do not take."""
from __future__ import annotations

import numpy as np
import pinocchio as pin
import pytest

from robot_impedance.experiments import comanip
from robot_impedance.experiments import seed1
from robot_impedance.model.dynamics import Dynamics, inv3
from robot_impedance.kernels import laws as K
from robot_impedance.kernels import redundancy as KR
from robot_impedance.control.laws import LawInput, make_law
from robot_impedance.control.observers import MomentumObserver, wrench_from_torque
from robot_impedance.control.redundancy import RedundancyIndices, jacobian_derivatives
from robot_impedance.model.robots import load_robot

ROBOTS = ['lwr4', 'panda']
REL = 1e-12     # the kernels sum in another order than BLAS: differences of a few ε


def _states(desc, n, seed):
    rng = np.random.default_rng(seed)
    lo, hi = np.asarray(desc.q_lower), np.asarray(desc.q_upper)
    for _ in range(n):
        yield lo + (hi - lo) * rng.uniform(0.1, 0.9, desc.nq), rng.normal(size=desc.nq), rng


def _close(a, b, rel=REL):
    a, b = np.asarray(a), np.asarray(b)
    assert a.shape == b.shape
    scale = max(float(np.abs(b).max()), 1e-300)
    assert float(np.abs(a - b).max()) <= rel * scale, (a, b)


def _seed1_params(desc):
    p = seed1.controller_params(seed1._scenario('seed1_case3'))
    q_mid = 0.5 * (np.asarray(desc.q_lower) + np.asarray(desc.q_upper)) + 0.1
    # law_bounds off: the equations as printed (the bounds: test_bounded_laws)
    return dict(p, tool_frame=desc.tool_frame, q_d=list(q_mid), K_d=[8.0, 7.0, 6.0, 5.0, 4.0, 3.0, 2.0],
                law_bounds=False)


def _task(dyn, frame):
    """(x, J, J̇ q̇, M⁻¹, Y = J M⁻¹, Λ, h): the previous numpy implementation's terms."""
    x, J, Jdqd = dyn.position_task_terms(frame)
    Minv = dyn.mass_inverse()
    Y = J @ Minv
    return x, J, Jdqd, Minv, Y, inv3(Y @ J.T), dyn.nonlinear()


# ------------------------------------------------------------ seed-1 laws

@pytest.mark.parametrize('robot', ROBOTS)
@pytest.mark.parametrize('use_r', [False, True])
def test_nullspace_impedance_matches_eqs_2_3_and_10(robot, use_r):
    desc = load_robot(robot)
    dyn = Dynamics(desc)
    p = _seed1_params(desc)
    law = make_law('momentum_observer' if use_r else 'nullspace_impedance', dyn, p)
    Kp, Kv, Bd, Kd = p['K_p'], p['K_v'], p['B_d'], np.asarray(p['K_d'])
    x_d, q_d = np.asarray(p['x_d']), np.asarray(p['q_d'])
    for q, dq, rng in _states(desc, 20, 1):
        r = rng.normal(size=desc.nq) * 5.0
        dyn.update(q, dq)
        tau = law.compute(LawInput(0.0, q, dq, r if use_r else None))
        x, J, Jdqd, Minv, Y, Lam, h = _task(dyn, desc.tool_frame)
        # τ = Jᵀ Λ (ẍ_c − J̇ q̇) + N#ᵀ f + h (− Jᵀ J#ᵀ r), J# = M⁻¹ Jᵀ Λ, N# = I − J# J
        Jsharp = Minv @ J.T @ Lam
        N = np.eye(desc.nq) - Jsharp @ J
        f = Kd * (q_d - q) - Bd * dq
        ref = J.T @ Lam @ (Kp * (x_d - x) - Kv * (J @ dq) - Jdqd) + N.T @ f + h
        if use_r:
            ref = ref - J.T @ Jsharp.T @ r
        _close(tau, ref, 1e-10)  # the reference forms N# explicitly: ~1e-12 of its own terms
        _close(law.task_error, x_d - x)


@pytest.mark.parametrize('robot', ROBOTS)
def test_nullspace_impedance_kernel_equals_the_numpy_path(robot):
    desc = load_robot(robot)
    dyn = Dynamics(desc)
    for name in ('nullspace_impedance', 'momentum_observer', 'task_observer'):
        a, b = make_law(name, dyn, _seed1_params(desc)), make_law(name, dyn, _seed1_params(desc))
        for k, (q, dq, rng) in enumerate(_states(desc, 30, 2)):
            dyn.update(q, dq)
            x = LawInput(0.002 * k, q, dq, rng.normal(size=desc.nq))
            _close(a.compute(x), b._compute_numpy(x))
            _close(a.task_error, b.task_error)
            if name == 'task_observer':
                _close(a.estimate, b.estimate)
                _close(a._prev_terms()[1], b._prev_terms()[1])
                _close(a._prev_terms()[2], b._prev_terms()[2])


@pytest.mark.parametrize('disc', ['per_sample', 'continuous'])
@pytest.mark.parametrize('robot', ROBOTS)
def test_task_observer_matches_eqs_5_6(robot, disc):
    desc = load_robot(robot)
    dyn = Dynamics(desc)
    p = dict(_seed1_params(desc), observer_discretization=disc)
    law = make_law('task_observer', dyn, p)
    P, Kg, Gf, Bd, Kd = p['P'], p['K'], p['Gamma_f'], p['B_d'], np.asarray(p['K_d'])
    x_d, q_d = np.asarray(p['x_d']), np.asarray(p['q_d'])
    est, prev = np.zeros(desc.nq), None
    ts = [0.0, 0.002, 0.004, 0.004, 0.007, 0.009, 0.008, 0.011, 0.013, 0.015]  # a repeated and a backward t
    for t, (q, dq, _) in zip(ts, _states(desc, len(ts), 3)):
        dyn.update(q, dq)
        tau = law.compute(LawInput(t, q, dq))
        x, J, Jdqd, Minv, Y, Lam, h = _task(dyn, desc.tool_frame)
        Jsharp = Minv @ J.T @ Lam
        Lam_dot = np.zeros((3, 3))
        if prev is not None and t - prev[0] > 0:
            dt = t - prev[0]
            Lam_dot = (Lam - prev[1]) / dt
            if disc == 'continuous':
                est = est - dt * Gf * prev[2]                # dτ̂/dt = −Γ_f J# s, explicit Euler
            else:
                est = est - Gf * prev[2]                     # τ̂ₖ₊₁ = τ̂ₖ − Γ_f J# sₖ, per sample
        e = x_d - x
        de = -(J @ dq)
        s = de + P * e
        f = Kd * (q_d - q) - Bd * dq
        ref = (J.T @ Lam @ (P * de - Jdqd) + J.T @ (0.5 * Lam_dot + Kg * np.eye(3)) @ s - J.T @ Jsharp.T @ est
               + (np.eye(desc.nq) - Jsharp @ J).T @ f + h)
        _close(tau, ref, 1e-10)
        _close(law.estimate, est) if est.any() else np.testing.assert_array_equal(law.estimate, est)
        prev = (t, Lam, Jsharp @ s)


def test_task_observer_alternates_between_kernel_and_numpy_ticks():
    """A tick the kernel does not take (here a list state) hands its τ̂, Λ and J# s on to
    the next kernel tick and back: the same torques as numpy all along."""
    desc = load_robot('panda')
    dyn = Dynamics(desc)
    a, b = make_law('task_observer', dyn, _seed1_params(desc)), make_law('task_observer', dyn, _seed1_params(desc))
    assert a.per_sample                   # the default reading of eq. (6)
    for k, (q, dq, _) in enumerate(_states(desc, 12, 9)):
        dyn.update(q, dq)
        xa = LawInput(0.002 * k, list(q) if k % 3 == 1 else q, dq)
        _close(a.compute(xa), b._compute_numpy(LawInput(0.002 * k, q, dq)))
        _close(a.estimate, b.estimate) if b.estimate.any() else None


def test_seed1_laws_refuse_what_the_numpy_path_refused():
    desc = load_robot('lwr4')
    dyn = Dynamics(desc)
    q, dq = np.full(7, 0.3), np.full(7, 0.1)
    dyn.update(q, dq)
    with pytest.raises(TypeError):        # Case III without a residual: f + None
        make_law('momentum_observer', dyn, _seed1_params(desc)).compute(LawInput(0.0, q, dq, None))
    for name in ('nullspace_impedance', 'task_observer'):
        with pytest.raises(ValueError):   # a state of the wrong size does not broadcast
            make_law(name, dyn, _seed1_params(desc)).compute(LawInput(0.0, q[:6], dq[:6]))
    # a list state (numba does not take it) gives what the arrays give
    law = make_law('nullspace_impedance', dyn, _seed1_params(desc))
    _close(law.compute(LawInput(0.0, list(q), list(dq))), law.compute(LawInput(0.0, q, dq)))
    # a non-finite residual gives a non-finite torque, as numpy did
    tau = make_law('momentum_observer', dyn, _seed1_params(desc)).compute(LawInput(0.0, q, dq, np.full(7, np.nan)))
    assert np.isnan(tau).all()


# ------------------------------------------------------------ admittance

@pytest.mark.parametrize('robot', ROBOTS)
@pytest.mark.parametrize('redundancy', ['none', 'manipulability', 'dci'])
@pytest.mark.parametrize('mode', ['constant', 'variable'])
def test_admittance_matches_a1_a2(robot, redundancy, mode):
    desc = load_robot(robot)
    dyn, ref_dyn = Dynamics(desc), Dynamics(desc)
    # the per-axis eq. (14) and the isotropy DCI, the reading written out below
    p = dict(comanip.controller_params(redundancy=redundancy, damping_mode=mode, dci_objective='isotropy',
                                       damping_argument='axis'), tool_frame=desc.tool_frame)
    law, ref_law = make_law('admittance', dyn, p), make_law('admittance', ref_dyn, p)
    ind = RedundancyIndices(ref_dyn, desc.tool_frame)
    for k, (q, dq, rng) in enumerate(_states(desc, 24, 4)):
        w = rng.normal(size=6) * 5.0
        if k in (3, 15):
            w = None if k == 3 else np.full(6, np.nan)           # two faults: the hold
        x = LawInput(0.1 * k, q, dq, None, None, w)
        dyn.update(q, dq)
        ref_dyn.update(q, dq)
        tau = law.compute(x)
        tau_np = ref_law._compute_numpy(x)
        _close(tau, tau_np)
        assert law.fault == ref_law.fault and law.faults == ref_law.faults
        _close(law.task_error, ref_law.task_error) if ref_law.task_error.any() else \
            np.testing.assert_array_equal(law.task_error, ref_law.task_error)
        # (A1)–(A2) written out: τ = Jᵀ Λ (ẍ_c − J̇ q̇) − Jᵀ F + N#ᵀ τ_0 + h, or the hold
        x_t, J, Jdqd, Minv, Y, Lam, h = _task(ref_dyn, desc.tool_frame)
        v = J @ dq
        N = np.eye(desc.nq) - Minv @ J.T @ Lam @ J
        tau0 = -p['null_damping'] * dq
        if ref_law._hold is not None or w is None:
            main = J.T @ (p['wrench_hold_stiffness'] * (ref_law._hold - x_t) - p['wrench_hold_damping'] * v)
        else:
            F = np.asarray(w[:3])
            D = (np.maximum(p['damping_a'] * np.exp(-p['damping_b'] * np.abs(v)), p['damping_min'])
                 if mode == 'variable' else p['damping'])
            main = J.T @ Lam @ ((F - D * v) / p['virtual_mass'] - Jdqd) - J.T @ F
            if redundancy == 'manipulability':
                tau0 = tau0 + p['k_manipulability'] * ind.manipulability()[1]
            elif redundancy == 'dci':
                tau0 = tau0 - p['k_dci'] * ind.dci()[1]
        _close(tau, main + N.T @ tau0 + h, 1e-10)


def test_admittance_force_check_in_scalars_keeps_its_verdicts():
    desc = load_robot('lwr4')
    dyn = Dynamics(desc)
    law = make_law('admittance', dyn, dict(comanip.controller_params(redundancy='none'), tool_frame=desc.tool_frame))
    x = np.zeros(3)
    assert law._check_force(0.0, [1.0, 2.0, 2.0, 0.0, 0.0, 0.0], x).tolist() == [1.0, 2.0, 2.0]
    assert law._check_force(0.1, np.array([np.inf, 0, 0, 0, 0, 0]), x) is None
    assert law.fault.startswith('non-finite ee_wrench')
    law = make_law('admittance', dyn, dict(comanip.controller_params(redundancy='none', force_limit=3.0),
                                           tool_frame=desc.tool_frame))
    assert law._check_force(0.0, np.array([1.0, 2.0, 2.0, 9, 9, 9]), x) is not None     # ‖f‖ = 3: not above
    assert law._check_force(0.1, np.array([1.0, 2.0, 2.1, 0, 0, 0]), x) is None
    assert 'ee_wrench force 3.1 N above force_limit 3 N' in law.fault


# ------------------------------------------------------------ redundancy gradients

@pytest.mark.parametrize('robot', ROBOTS)
def test_redundancy_kernels_match_numpy(robot):
    desc = load_robot(robot)
    dyn = Dynamics(desc)
    ind = RedundancyIndices(dyn, desc.tool_frame)
    model = pin.Model(dyn.model)
    model.gravity.linear[:] = 0.0
    data = model.createData()
    for q, dq, rng in _states(desc, 10, 5):
        dyn.update(q, dq)
        J6 = dyn.frame_jacobian(desc.tool_frame, 'pose')
        dJ = jacobian_derivatives(J6)                          # (n, 3, n), formed
        H = rng.normal(size=(3, desc.nq))
        _close(KR.contract_jacobian_derivatives(J6, H), np.einsum('kri,ri->k', dJ, H))
        # manipulability: ∂w/∂q_k = w tr((J Jᵀ)⁻¹ ∂J_k Jᵀ)
        J = J6[:3]
        A = J @ J.T
        w = np.sqrt(np.linalg.det(A))
        w_k, g_k = ind.manipulability()
        assert w_k == pytest.approx(w, rel=REL)
        _close(g_k, w * np.array([np.trace(np.linalg.inv(A) @ dJ[k] @ J.T) for k in range(desc.nq)]), 1e-10)
        # DCI: ∂ψ/∂q_k = Σ_{i≤j} E_ij (∂Λ_k)_ij, ∂Λ_k = −Λ ∂A_k Λ, ∂A_k = ∂J_k Yᵀ + Y ∂J_kᵀ − Y ∂M_k Yᵀ
        Minv = dyn.mass_inverse()
        Y = J @ Minv
        Lam = inv3(Y @ J.T)
        E = np.triu(Lam - np.trace(Lam) / 3 * np.eye(3))
        # ∂(M a_s)/∂q (copies: Pinocchio hands out views on one buffer)
        dMa = [pin.computeRNEADerivatives(model, data, q, np.zeros(desc.nq), Y[s])[0].copy() for s in range(3)]
        grad = np.empty(desc.nq)
        for k in range(desc.nq):
            YdMY = np.array([[Y[r] @ dMa[s][:, k] for s in range(3)] for r in range(3)])
            dA = dJ[k] @ Y.T + Y @ dJ[k].T - YdMY
            grad[k] = np.sum(E * (-Lam @ dA @ Lam))
        psi, g, L = ind.dci((J6, Y, Lam))
        assert psi == pytest.approx(0.5 * np.sum(E * E), rel=REL)
        _close(g, grad, 1e-10)
        assert L is Lam


# ------------------------------------------------------------ observer

@pytest.mark.parametrize('robot', ROBOTS)
def test_momentum_update_matches_the_recursion(robot):
    desc = load_robot(robot)
    dyn, ref = Dynamics(desc), Dynamics(desc)
    K_I = np.linspace(5.0, 20.0, desc.nq)
    obs = MomentumObserver(dyn, K_I, 0.002)
    r = p_prev = beta = None
    for k, (q, dq, rng) in enumerate(_states(desc, 20, 6)):
        tau = rng.normal(size=desc.nq) * 10.0
        out = obs.update(0.002 * k, q, dq, tau)
        ref.update(q, dq)
        p = ref.mass() @ dq
        if k == 0:
            r = np.zeros(desc.nq)
        else:   # r_k = r_{k−1} + K_I ⊙ (p_k − p_{k−1} − Δt (τ_k + β_{k−1} + r_{k−1}))
            r = r + K_I * (p - p_prev - 0.002 * (tau + beta + r))
        p_prev, beta = p, ref.coriolis_matrix().T @ dq - ref.gravity()
        _close(out, r) if r.any() else np.testing.assert_array_equal(out, r)
        _close(obs._beta, beta)
        _close(obs._p, p)


def _wrench_reference(dyn, r, frame, eps):
    J = dyn.frame_jacobian(frame, 'pose')
    JMinv = J @ dyn.mass_inverse()
    A = JMinv @ J.T
    s, V = np.linalg.eigh(0.5 * (A + A.T))
    s = np.maximum(s, 0.0)
    if not s[-1] > 0.0:
        return np.zeros(6), 1.0
    s_thr = eps * s[-1]
    lam2 = max(0.0, s_thr * s_thr - s[0] * s[0])
    s_inv = 1.0 / s if lam2 == 0.0 else s / (s * s + lam2)
    return V @ (s_inv * (V.T @ (JMinv @ r))), s[-1] / max(s[0], s_thr)


@pytest.mark.parametrize('robot', ROBOTS)
def test_wrench_from_torque_matches_eigh(robot):
    desc = load_robot(robot)
    dyn = Dynamics(desc)
    for k, (q, dq, rng) in enumerate(_states(desc, 40, 7)):
        if k == 0:
            q = np.zeros(desc.nq)         # stretched out: singular, the damped branch
        dyn.update(q, dq)
        r = rng.normal(size=desc.nq)
        for eps in (1e-6, 1e-3, 0.2):
            F, cond = _wrench_reference(dyn, r, desc.tool_frame, eps)
            # both are backward stable: they differ by ~ε times the (damped) condition number
            _close(wrench_from_torque(dyn, r, desc.tool_frame, eps=eps), F, max(REL, 1e-14 * cond))


def test_wrench_of_a_zero_jacobian_is_zero_and_jacobi_diagonalises():
    np.testing.assert_array_equal(K.wrench_from_torque(np.zeros((6, 7)), np.eye(7), np.ones(7), 1e-6), np.zeros(6))
    rng = np.random.default_rng(8)
    for A in (rng.normal(size=(6, 6)), np.diag([3.0, 1.0, 1.0, 2.0, 0.0, 1.0])):
        S = A + A.T if A[0, 1] else A.copy()
        V, D = np.empty((6, 6)), S.copy()
        K._sym_eig(D, V)
        np.testing.assert_allclose(np.diag(D), np.linalg.eigvalsh(S), rtol=0, atol=1e-14 * np.abs(S).max())
        assert np.all(np.diff(np.diag(D)) >= 0)
        np.testing.assert_allclose(V.T @ V, np.eye(6), atol=1e-14)
        np.testing.assert_allclose(V @ np.diag(np.diag(D)) @ V.T, S, atol=1e-13 * np.abs(S).max())


def test_all_finite_flags_any_nan_or_inf_and_not_large_values():
    a = np.ones(7)
    assert K.all_finite(a, a, a, 0.0) and K.all_finite(a * 1e300, a * 1e300, a, 1e300)   # no overflow
    for bad in (np.nan, np.inf, -np.inf):
        for i in range(3):
            arrs = [a.copy(), a.copy(), a.copy()]
            arrs[i][4] = bad
            assert not K.all_finite(*arrs, 0.0)
        assert not K.all_finite(a, a, a, bad)
    dyn = Dynamics(load_robot('lwr4'))
    with pytest.raises(ValueError, match='dq must be finite'):
        dyn.update(np.zeros(7), np.array([0, 0, 0, np.inf, 0, 0, 0.0]))
    dyn.update(np.full(7, 1e200), np.zeros(7))     # finite, squares would overflow: let through


@pytest.mark.parametrize('robot', ROBOTS)
def test_dynamics_fast_accessors_equal_the_copying_ones(robot):
    """raw_terms, coriolis_matrix_view and frame_terms (views that follow the model's
    buffers) give the values of the copying accessors at every update."""
    desc = load_robot(robot)
    dyn = Dynamics(desc)
    fid = dyn.frame_id(desc.tool_frame)
    for q, dq, _ in _states(desc, 5, 10):
        dyn.update(q, dq)
        p, J6, a6 = dyn.frame_terms(fid)
        np.testing.assert_array_equal(p, dyn.frame_pose(desc.tool_frame)[0])
        np.testing.assert_array_equal(J6, dyn.frame_jacobian(desc.tool_frame, 'pose'))
        np.testing.assert_array_equal(a6, dyn.frame_jdot_qdot(desc.tool_frame, 'pose'))
        for view, copy in zip(dyn.raw_terms(), (dyn.mass(), dyn.nonlinear(), dyn.gravity())):
            np.testing.assert_array_equal(view, copy)
            assert not view.flags.writeable
        np.testing.assert_array_equal(dyn.coriolis_matrix_view(), dyn.coriolis_matrix())
        assert not p.flags.writeable and not dyn.coriolis_matrix_view().flags.writeable

"""The redundancy indices of seed 1 §3.2 and their analytic gradients, against
central finite differences of the indices computed from scratch."""
import numpy as np
import pytest

from robot_impedance.model.dynamics import Dynamics
from robot_impedance.control.redundancy import RedundancyIndices, dci, jacobian_derivatives, manipulability
from robot_impedance.model.robots import load_robot


def _index_values(dyn, frame, q, offdiag=False):
    dyn.update(q, np.zeros(dyn.nq))
    J = dyn.frame_jacobian(frame, 'position')
    return manipulability(J), dci(np.linalg.inv(J @ dyn.mass_inverse() @ J.T), offdiag)


@pytest.mark.parametrize('offdiag', [False, True])
@pytest.mark.parametrize('robot', ['lwr4', 'panda'])
def test_gradients_match_finite_differences(robot, offdiag):
    desc = load_robot(robot)
    dyn, fd = Dynamics(desc), Dynamics(desc)
    ind = RedundancyIndices(dyn, desc.tool_frame)
    rng = np.random.default_rng(3)
    lo, hi = np.asarray(desc.q_lower), np.asarray(desc.q_upper)
    for _ in range(5):
        q = lo + (hi - lo) * rng.uniform(0.15, 0.85, desc.nq)
        dyn.update(q, rng.normal(size=desc.nq))      # velocity must not matter
        w, gw = ind.manipulability()
        psi, gp, Lam = ind.dci(offdiag=offdiag)
        w0, psi0 = _index_values(fd, desc.tool_frame, q, offdiag)
        assert w == pytest.approx(w0, rel=1e-12) and psi == pytest.approx(psi0, rel=1e-10)
        h = 1e-6
        num_w, num_p = np.zeros(desc.nq), np.zeros(desc.nq)
        for k in range(desc.nq):
            e = np.zeros(desc.nq)
            e[k] = h
            wp, pp = _index_values(fd, desc.tool_frame, q + e, offdiag)
            wm, pm = _index_values(fd, desc.tool_frame, q - e, offdiag)
            num_w[k], num_p[k] = (wp - wm) / (2 * h), (pp - pm) / (2 * h)
        assert np.abs(gw - num_w).max() <= 1e-6 * max(np.abs(num_w).max(), 1e-3)
        assert np.abs(gp - num_p).max() <= 1e-6 * max(np.abs(num_p).max(), 1e-3)


def test_jacobian_derivative_matches_finite_differences():
    desc = load_robot('lwr4')
    dyn = Dynamics(desc)
    q = np.array([0.3, 0.7, -0.4, -1.2, 0.5, 0.9, -0.2])
    dyn.update(q, np.zeros(7))
    dJ = jacobian_derivatives(dyn.frame_jacobian(desc.tool_frame, 'pose'))
    h = 1e-6
    for k in range(7):
        e = np.zeros(7)
        e[k] = h
        dyn.update(q + e, np.zeros(7))
        Jp = dyn.frame_jacobian(desc.tool_frame, 'position')
        dyn.update(q - e, np.zeros(7))
        Jm = dyn.frame_jacobian(desc.tool_frame, 'position')
        np.testing.assert_allclose(dJ[k], (Jp - Jm) / (2 * h), atol=1e-8)


def test_dci_is_zero_only_for_isotropic_inertia():
    assert dci(2.5 * np.eye(3)) == 0.0
    L = np.diag([1.0, 2.0, 3.0])
    # ½ Σ (Λ_ii − σ)² with σ = 2 → ½ (1 + 0 + 1)
    assert dci(L) == pytest.approx(1.0)
    L[0, 1] = L[1, 0] = 0.5
    assert dci(L) == pytest.approx(1.0 + 0.5 * 0.25)   # the off-diagonal counted once


def test_decoupling_dci_counts_only_the_off_diagonal_terms():
    assert dci(np.diag([1.0, 2.0, 3.0]), offdiag=True) == 0.0      # anisotropic but decoupled
    L = np.diag([1.0, 2.0, 3.0])
    L[0, 2] = L[2, 0] = 0.5
    L[1, 2] = L[2, 1] = -0.2
    assert dci(L, offdiag=True) == pytest.approx(0.5 * (0.25 + 0.04))
    assert dci(L + 4.0 * np.eye(3), offdiag=True) == dci(L, offdiag=True)

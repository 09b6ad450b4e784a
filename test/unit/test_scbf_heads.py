"""The supervisor that keeps working (issue 15, item 2): one test per cause found.

Rows only within the activation distance; rows without null-space authority reported,
not infeasible; the slack-relaxed QP when infeasible (its kernel against a brute-force
minimiser); shutdown messages naming link, row and reason; recovery by hysteresis (and
latching as an option); α adapted to eq. (19); the tank's pricing; one source of the
defaults (node = core) and d_max within the discrete damping limit.
"""
from __future__ import annotations

import math

import numpy as np
import pytest

from robot_impedance.safety.capsules import default_capsules
from robot_impedance.model.dynamics import Dynamics
from robot_impedance.kernels import qp2 as kqp
from robot_impedance.control.nullspace import alpha_bound, null_basis, null_projector_terms, nullspace_torque
from robot_impedance.model.robots import load_robot
from robot_impedance.safety.barrier import ROW_ACTIVE, ROW_FAR, ROW_NO_AUTHORITY
from robot_impedance.safety.params import BarrierParams, SupervisorParams, TankParams
from robot_impedance.safety.qp import QPStatus
from robot_impedance.safety.supervisor import SafetySupervisor

SEED = 15


@pytest.fixture(scope='module')
def panda():
    desc = load_robot('panda')
    return desc, Dynamics(desc), default_capsules(desc)


def _terms(desc, dyn, q, dq):
    dyn.update(q, dq)
    J = dyn.frame_jacobian(desc.tool_frame, 'pose')
    return null_projector_terms(dyn.mass(), J, null_basis(J), dq)


def _state(desc, dyn, rng, vel=0.3):
    lo, hi = np.asarray(desc.q_lower), np.asarray(desc.q_upper)
    q = rng.uniform(lo + 0.3, hi - 0.3)
    dq = rng.normal(scale=vel, size=7)
    return q, dq, _terms(desc, dyn, q, dq)


def test_far_links_have_no_rows(panda):
    """Rows only within activation_distance beyond D_s: every farther link is ROW_FAR
    (0 ≤ 1 in the QP, so it cannot make it infeasible), every nearer one is in the QP
    or reported for want of authority."""
    desc, dyn, caps = panda
    rng = np.random.default_rng(SEED)
    p = SupervisorParams(activation_distance=0.2)
    sup = SafetySupervisor(dyn, caps, p)
    seen = {ROW_FAR: 0, ROW_ACTIVE: 0}
    for _ in range(300):
        q, dq, ns = _state(desc, dyn, rng)
        dq_err = rng.normal(scale=0.3, size=7)
        u = nullspace_torque(ns, dq_err, p.k_n, p.d_n)
        link = caps[rng.integers(len(caps))].link
        head = dyn.frame_pose(link)[0] + rng.normal(scale=0.4, size=3)
        sup.reset()
        res = sup.step(ns, dq_err, u, head)
        D_s = np.array([c.radius for c in caps]) + p.barrier.r_o + p.barrier.link_margin
        x = sup._dist - D_s
        far = x > p.activation_distance
        assert np.all(res.row_state[far] == ROW_FAR)
        assert np.all(res.row_state[~far] != ROW_FAR)
        if far.all():  # only the tank and positivity rows: always feasible
            assert res.status is QPStatus.SOLVED
        for k in seen:
            seen[k] += int(np.sum(res.row_state == k))
    assert seen[ROW_FAR] > 100 and seen[ROW_ACTIVE] > 100


def test_rows_without_authority_do_not_shut_down(panda):
    """The hand and link 7 are rigid with the 6-D task frame: their rows have no
    null-space authority. The seed's reading makes the QP infeasible (a latched
    shutdown) when the head is at the hand; ours reports them (row_state, unmovable)
    and keeps solving."""
    desc, dyn, caps = panda
    q = np.array([0.0, -0.3, 0.0, -2.0, 0.0, 1.8, 0.8])
    ns = _terms(desc, dyn, q, np.zeros(7))
    dq_err = np.full(7, 0.1)
    u = nullspace_torque(ns, dq_err, 10.0, 2.0)
    hand = dyn.frame_pose('panda_hand')[0] + np.array((0.0, 0.0, 0.05))
    lit = SafetySupervisor(dyn, caps, SupervisorParams.seed_literal())
    r0 = lit.step(ns, dq_err, u, hand)
    assert r0.shutdown and r0.status is QPStatus.INFEASIBLE
    assert 'panda_hand' in r0.reason or 'panda_link7' in r0.reason
    sup = SafetySupervisor(dyn, caps, SupervisorParams())
    res = sup.step(ns, dq_err, u, hand)
    i = [c.link for c in caps].index('panda_hand')
    assert res.h[i] < 0 and res.row_state[i] == ROW_NO_AUTHORITY
    assert res.status in (QPStatus.SOLVED, QPStatus.RELAXED) and not res.shutdown
    assert 'panda_hand' in res.unmovable


def _relaxed_brute(C, u, n_soft, Hd, z_up, rho, box):
    """Brute force of the relaxed QP: a grid, then local refinement (scipy-free)."""
    nrm = np.linalg.norm(C, axis=1)
    Cn, un = C / nrm[:, None], u / nrm

    def f(Z):
        s = np.maximum(Z @ Cn[:n_soft].T - un[:n_soft], 0.0)
        hard = np.all(Z @ Cn[n_soft:].T <= un[n_soft:] + 1e-12, axis=1) & np.all(Z <= z_up, axis=1)
        return np.where(hard, 0.5 * (Z * Z) @ Hd + 0.5 * rho * (s * s).sum(axis=1), np.inf)

    c, w = np.zeros(2), box
    for _ in range(40):
        g = np.linspace(-1, 1, 41)
        Z = np.stack(np.meshgrid(c[0] + w * g, c[1] + w * g), -1).reshape(-1, 2)
        F = f(Z)
        c = Z[int(np.argmin(F))]
        w *= 0.5
    return c, float(f(c[None])[0])


def test_relaxed_qp_kernel_is_the_least_violating_solution():
    """qp2_relaxed against a brute-force minimiser of ½zᵀHz + ½ρ Σ s² (soft barrier rows)
    under the hard rows: the same objective (random infeasible 2-D problems)."""
    rng = np.random.default_rng(SEED + 1)
    done = 0
    for k in range(60):
        n_soft = int(rng.integers(1, 5))
        C = rng.normal(size=(n_soft + 3, 2))
        u = rng.normal(size=n_soft + 3)
        u[n_soft:] = np.abs(u[n_soft:]) + 0.1  # hard rows feasible at 0
        C[n_soft + 1:] = -np.eye(2)
        u[n_soft + 1:] = (5.0, 3.0)
        Hd, z_up, rho = np.array((1.0, rng.uniform(0.5, 2.0))), np.array((4.0, np.inf)), 50.0
        z, viol = np.empty(2), np.empty((2, n_soft + 3))
        rc = kqp.qp2_relaxed(C, u, np.ones(n_soft + 3), n_soft, Hd, z_up, 0.0, 1e-12, rho, z, viol)
        assert rc == 0
        zb, fb = _relaxed_brute(C, u, n_soft, Hd, z_up, rho, 8.0)
        nrm = np.linalg.norm(C, axis=1)
        s = np.maximum((C[:n_soft] @ z - u[:n_soft]) / nrm[:n_soft], 0.0)
        f = 0.5 * z @ (Hd * z) + 0.5 * rho * (s @ s)
        assert np.all((C[n_soft:] @ z - u[n_soft:]) / nrm[n_soft:] <= 1e-9) and np.all(z <= z_up + 1e-12)
        assert f <= fb + 1e-6 * (1 + abs(fb))
        np.testing.assert_allclose(viol[0, :n_soft], s, atol=1e-12)
        done += 1
    assert done == 60


def test_infeasible_qp_is_relaxed_and_reported(panda):
    """Random states and heads with the seed's γ: where the QP is infeasible the
    relaxed solution is applied (status RELAXED, its violated rows named, positivity and
    tank kept), and the shutdown is entered only for a row z cannot improve; every
    shutdown message names a link and a row."""
    desc, dyn, caps = panda
    rng = np.random.default_rng(SEED + 2)
    p = SupervisorParams(barrier=BarrierParams(gamma=1.0), d_max=13.0, k_max=200.0, recover_hold=0.0)
    sup = SafetySupervisor(dyn, caps, p)
    counts = {}
    for _ in range(1500):
        q, dq, ns = _state(desc, dyn, rng, vel=0.5)
        dq_err = rng.normal(scale=0.4, size=7)
        u = nullspace_torque(ns, dq_err, p.k_n, p.d_n) + rng.normal(scale=2.0, size=7)
        link = caps[rng.integers(len(caps))].link
        head = dyn.frame_pose(link)[0] + rng.normal(scale=0.2, size=3)
        sup.reset()
        res = sup.step(ns, dq_err, u, head)
        counts[res.status.value] = counts.get(res.status.value, 0) + 1
        assert res.k_n >= p.eps_k - 1e-9 and res.d_n >= p.eps_d - 1e-9 and res.tank_energy >= p.tank.delta
        if res.status is QPStatus.RELAXED:
            assert res.violated and all(k.startswith('bf:') for k in res.violated) and not res.shutdown
            assert 'relaxed' in res.reason
        if res.shutdown:
            assert 'link ' in res.reason and 'row ' in res.reason
    assert counts.get('relaxed', 0) >= 5 and counts.get('solved', 0) > 500


def test_shutdown_recovers_by_hysteresis_or_latches(panda):
    """A stale (unknown) head shuts the null-space motion down for as long as it is
    unknown; once known again with every h ≥ recover_margin the shutdown clears after
    exactly recover_hold of ticks. latch=True keeps it until reset()."""
    desc, dyn, caps = panda
    q = np.array([0.0, -0.3, 0.0, -2.0, 0.0, 1.8, 0.8])
    ns = _terms(desc, dyn, q, np.zeros(7))
    dq_err, far = np.full(7, 0.05), np.array((2.0, 2.0, 2.0))
    u = nullspace_torque(ns, dq_err, 10.0, 2.0)
    for latch in (False, True):
        p = SupervisorParams(latch=latch, recover_hold=0.05, recover_margin=0.05)
        sup = SafetySupervisor(dyn, caps, p)
        assert sup.step(ns, dq_err, u, far).status is QPStatus.SOLVED
        for _ in range(10):
            res = sup.step(ns, dq_err, u, None)
            assert res.shutdown and res.k_n == pytest.approx(p.eps_k)
        assert 'head position unknown' in res.reason and 'link (all), row (all)' in res.reason
        n_hold = int(round(p.recover_hold / p.dt))
        for k in range(n_hold - 1):
            assert sup.step(ns, dq_err, u, far).shutdown
        res = sup.step(ns, dq_err, u, far)
        assert res.shutdown == latch
        if not latch:
            assert res.status is QPStatus.SOLVED and sup.recoveries == 1
        # a bad tick in the hold restarts it
    p = SupervisorParams(recover_hold=0.01)
    sup = SafetySupervisor(dyn, caps, p)
    sup.step(ns, dq_err, u, None)
    for _ in range(5):
        sup.step(ns, dq_err, u, far)
    sup.step(ns, dq_err, u, None)
    assert all(sup.step(ns, dq_err, u, far).shutdown for _ in range(9))
    assert not sup.step(ns, dq_err, u, far).shutdown


def test_alpha_follows_eq19_and_the_tank_prices_the_nullspace_spring(panda):
    """α_t ≤ alpha_margin × the eq. (19) bound at the previous tick's gains (the QP's
    lowered stiffness lowers it), and the tank's stiffness row uses ‖ZΔq‖² by default,
    ‖Δq‖² with pricing 'joint'."""
    desc, dyn, caps = panda
    rng = np.random.default_rng(SEED + 3)
    p = SupervisorParams()
    sup = SafetySupervisor(dyn, caps, p)
    prev = None
    lowered = 0
    for _ in range(400):
        q, dq, ns = _state(desc, dyn, rng, vel=0.2)
        dq_err = rng.normal(scale=0.3, size=7)
        u = nullspace_torque(ns, dq_err, p.k_n, p.d_n)
        head = dyn.frame_pose('panda_link4')[0] + rng.normal(scale=0.25, size=3)
        sup.reset()
        res = sup.step(ns, dq_err, u, head)
        if prev is not None:
            k0, d0, zdq = prev
            bound = alpha_bound(k0, d0, ns.lambda_max, p.k_C, zdq)
            assert res.alpha <= min(p.tank.alpha, p.alpha_margin * bound) * (1 + 1e-12)
            lowered += res.alpha < p.tank.alpha
        prev = (res.k_n, res.d_n, float(np.linalg.norm(ns.Z @ dq_err)))
    assert lowered > 10
    # Pricing: the tank's update with a stiffness step.
    for pricing in ('nullspace', 'joint'):
        sp = SupervisorParams(tank=TankParams(pricing=pricing, T0=5.0), alpha_adapt=False, activation_distance=0.0)
        s2 = SafetySupervisor(dyn, caps, sp)
        q, dq, ns = _state(desc, dyn, rng, vel=0.0)
        dq_err = rng.normal(scale=0.3, size=7)
        res = s2.step(ns, dq_err, nullspace_torque(ns, dq_err, sp.k_n, sp.d_n), None)  # shutdown: Δk = -k_n + ε
        w = ns.v_N - sp.tank.alpha * ns.Z @ dq_err
        sq = float(np.sum((ns.Z @ dq_err) ** 2)) if pricing == 'nullspace' else float(dq_err @ dq_err)
        T = 5.0 + 0.5 * sp.dt * sp.d_n * (w @ w) - 0.5 * res.z[0] * sq
        assert res.tank_energy == pytest.approx(T, rel=1e-12)


def test_one_source_of_defaults_and_d_max_within_the_discrete_limit():
    """The node's γ, α, margins … are the core's dataclass defaults; its d_max is within
    the 1 kHz discrete damping limit of docs/SEED2.md (λ_min(M_N)/dt ≈ 13 Nm s/rad)."""
    from robot_impedance.nodes.supervisor_node import PARAMS
    d = {s.name: s.default for s in PARAMS}
    bp, sp = BarrierParams(), SupervisorParams()
    for name in ('a_br', 'r_o', 'link_margin', 'gamma', 'omega'):
        assert d[name] == getattr(bp, name)
    for name in ('beta', 'eps_k', 'eps_d', 'activation_distance', 'authority_min', 'relaxed', 'latch',
                 'recover_margin', 'recover_hold', 'alpha_adapt'):
        assert d[name] == getattr(sp, name)
    assert d['alpha'] == sp.tank.alpha and d['tank_pricing'] == sp.tank.pricing
    assert d['d_max'] <= 13.0 + 1e-9


def test_separation_monitor_scales_stops_and_releases():
    """Layer 3 (ISO/TS 15066 SSM): S_p = v_h (T_r + T_s) + v_r T_r + S_s + C + Z; the
    speed scale falls linearly to 0 over scale_band above S_p (monotone in the distance),
    a protective stop at S_p or an unknown head, released only after the distance stays
    above S_p + release for release_hold."""
    from robot_impedance.safety.ssm import SeparationMonitor, SSMParams
    p = SSMParams(T_r=0.01, T_s=0.1, S_s=0.02, C=0.01, Z=0.03, scale_band=0.1, release=0.05, release_hold=0.01)
    m = SeparationMonitor(p)
    S = m.separation_distance(0.5, 0.2)
    assert S == pytest.approx(0.5 * 0.11 + 0.2 * 0.01 + 0.02 + 0.01 + 0.03, rel=1e-15)
    rng = np.random.default_rng(SEED + 4)
    d = np.sort(rng.uniform(S + 1e-6, S + 0.3, size=200))
    scales = [SeparationMonitor(p).step(x, 0.5, 0.2)[0] for x in d]
    assert np.all(np.diff(scales) >= 0) and scales[-1] == 1.0 and 0 < scales[0] < 0.1
    assert m.step(S + 0.2, 0.5, 0.2) == (1.0, False, '')
    sc, stop, why = m.step(S - 1e-3, 0.5, 0.2)
    assert stop and sc == 0.0 and 'protective stop' in why and m.stops == 1
    for _ in range(20):   # retreated, but not beyond the release margin: still stopped
        assert m.step(S + 0.04, 0.5, 0.2)[1]
    for _ in range(9):
        assert m.step(S + 0.06, 0.5, 0.2)[1]
    assert not m.step(S + 0.06, 0.5, 0.2)[1]
    assert m.step(math.nan, 0.0, 0.0)[1] and m.stops == 2
    assert m.step(math.inf, 0.0, 0.0)[:2] == (0.0, True)   # still in the stop it entered

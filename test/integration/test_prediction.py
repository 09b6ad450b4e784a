"""Seed 2's predictive supervisor mode (robot_impedance.control.prediction, docs/SEED2.md
§prediction): the one-step prediction's error within its bound (P0) at every tick,
h at the true state within the bound P3 of the predicted h, the margin kernel against
its numpy reference (P3-P5), the controller's delta rules, predictive == synchronous
verdicts on the seed-2 experiments and on the random head set, and predictive through
ROS == predictive in process, bitwise."""
from __future__ import annotations

import math
import os

import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

from robot_impedance.experiments import seed2, seed2_heads, seed2_report
from robot_impedance.control.prediction import HELD, NONE, STAMPED, ZERO, select_delta

pytestmark = pytest.mark.timeout(1200)

# [m/s] |h_min predictive − h_min synchronous|. The two modes differ by the margin of P5
# (~1e-6 m/s here) and by the first state: predictive answers it with zero deltas (no
# answer can exist for it), synchronous with the QP's. Where the constraint is active
# from t = 0 (static_head: the head beside the elbow from the start, the QP lowers k_n
# from 10 to 0.47 Nm/rad at once) the runs part there and h differs by up to 0.06 m/s
# while both stay ≥ 0 with the same verdicts (docs/SEED2.md §prediction).
H_TOL = {'paper': 5e-3, 'static_head': 0.1}
SHORT = 3.0      # [s] simulated: the short runs of the normal suite (the paper's head approaches at 0.8-2.06 s)


def _verdicts(tr) -> dict:
    h = tr['h_min'][np.isfinite(tr['h_min'])]
    return {'shutdown': bool(np.any(tr['shutdown'])), 'h_nonneg': bool(h.min() >= 0.0),
            'contact': bool(np.nanmin(tr['distance']) < 0.0)}


def _compare(sync, pred, tol) -> float:
    """Same verdicts; the largest |Δh_min| over the ticks both answered."""
    assert _verdicts(sync) == _verdicts(pred), (_verdicts(sync), _verdicts(pred))
    n = min(len(sync['t']), len(pred['t']))
    assert np.array_equal(sync['t'][:n], pred['t'][:n])
    ok = np.isfinite(pred['h_min'][:n])
    assert ok[1:].all()                      # every state but the first has its predicted answer
    dh = float(np.max(np.abs(sync['h_min'][:n][ok] - pred['h_min'][:n][ok])))
    assert dh <= tol, dh
    return dh


@pytest.fixture(scope='module')
def paper_short():
    return {'sync': seed2.run_inprocess('ns_qp', 'paper', duration=SHORT),
            'pred': seed2.run_inprocess('ns_qp', 'paper', duration=SHORT, prediction='predictive',
                                        check_prediction=True)}


def test_prediction_error_within_its_bound_every_tick(paper_short):
    """P0: ‖q̇ − q̇̂‖ ≤ ε_v and ‖q − q̂‖ ≤ dt ε_v at every state with a prediction; P3:
    |h_i(true) − h_i(predicted)| ≤ ε_h,i of every link (numpy reference of the kernel's
    ε_h). The controller found the delta stamped for every state but the first."""
    tr = paper_short['pred']
    ev, bv, eq = tr['err_v'][1:], tr['bound_v'][1:], tr['err_q'][1:]
    assert np.isfinite(ev).all() and (bv > 0).all()
    assert (ev <= bv).all(), float(np.max(ev / bv))
    assert (eq <= 1e-3 * bv).all()
    assert tr['prediction_violations'] == 0
    assert tr['delta_kinds'] == {'stamped': len(tr['t']) - 1, 'held': 0, 'zero': 1, 'none': 0}
    # h: the predicted h (the answer stamped for the state) against h at the true state,
    # within P3's ε_h,i (each link's Jacobian, speed, distance and φ' at the state).
    from robot_impedance.safety.capsules import default_capsules
    from robot_impedance.model.dynamics import Dynamics
    from robot_impedance.sim.head_trajectory import load_yaml
    from robot_impedance.control.prediction import robot_reach
    from robot_impedance.model.robots import load_robot
    from robot_impedance.safety.barrier import BarrierParams, barrier
    desc = load_robot('panda')
    dyn = Dynamics(desc)
    caps = default_capsules(desc)
    bp = BarrierParams()
    R, n = robot_reach(dyn, caps), dyn.nq
    head = load_yaml('seed2_paper')
    dh = np.abs(tr['h_pred'] - tr['h_true'])
    assert np.isfinite(dh[1:]).all()
    for k in range(1, len(tr['t']), 7):
        q, dq, t = tr['q'][k], tr['dq'][k], tr['t'][k]
        dyn.update(q, dq)
        b = barrier(q, dq, dyn, caps, head.position(t), bp, head_vel=head.velocity(t))
        Jn = np.linalg.norm(b.J, axis=(1, 2))
        vn = np.linalg.norm(b.v_rel, axis=1)
        Q = R * math.sqrt(n) * np.abs(dq).sum()
        eps_h = Jn * bv[k - 1] + (Jn * (b.dphi + vn / b.dist) + 2 * Q) * 1e-3 * bv[k - 1]
        assert (dh[k] <= eps_h).all(), (k, dh[k], eps_h)


def test_predictive_same_verdicts_paper_short(paper_short):
    _compare(paper_short['sync'], paper_short['pred'], H_TOL['paper'])
    assert seed2_report.metrics(paper_short['pred'])['active_ticks'] > 50   # the constraint was at work


def test_predictive_same_verdicts_static_head_short():
    sync = seed2.run_inprocess('ns_qp', 'static_head', duration=SHORT)
    pred = seed2.run_inprocess('ns_qp', 'static_head', duration=SHORT, prediction='predictive')
    _compare(sync, pred, H_TOL['static_head'])


def test_predictive_without_margin_is_the_synchronous_run():
    """With δ_τ = 0 (no margin) the predictive run is the synchronous one to round-off:
    the prediction (P1, P2) reproduces the plant's step exactly in lockstep."""
    sync = seed2.run_inprocess('ns_qp', 'paper', duration=1.5)
    pred = seed2.run_inprocess('ns_qp', 'paper', duration=1.5, prediction='predictive',
                               supervisor={'prediction_torque_error': 0.0})
    assert np.abs(sync['q'] - pred['q']).max() < 1e-12
    ok = np.isfinite(pred['h_min'])
    assert np.abs(sync['h_min'][ok] - pred['h_min'][ok]).max() < 1e-12


@pytest.mark.parametrize('experiment', list(seed2.EXPERIMENTS))
@pytest.mark.parametrize('variant', [v for v in seed2.VARIANTS if v != 'ns_qp'])
def test_predictive_same_verdicts_every_seed2_scenario_short(experiment, variant):
    """The other seed-2 scenarios (config/scenarios/seed2_*; ns_qp is above) over their
    first SHORT seconds, where the paper's head approaches and the static head is met."""
    sync = seed2.run_inprocess(variant, experiment, duration=SHORT)
    pred = seed2.run_inprocess(variant, experiment, duration=SHORT, prediction='predictive')
    _compare(sync, pred, H_TOL[experiment])


@pytest.mark.skipif(os.environ.get('ROBOT_IMPEDANCE_SOAK') != '1',
                    reason='a soak (6 scenarios, whole durations, ~10 min): ROBOT_IMPEDANCE_SOAK=1 runs it; '
                           'the short runs run always')
@pytest.mark.parametrize('experiment', list(seed2.EXPERIMENTS))
@pytest.mark.parametrize('variant', list(seed2.VARIANTS))
def test_predictive_same_verdicts_every_seed2_scenario(experiment, variant):
    """Every seed-2 scenario (config/scenarios/seed2_*), its whole duration."""
    sync = seed2.run_inprocess(variant, experiment)
    pred = seed2.run_inprocess(variant, experiment, prediction='predictive')
    _compare(sync, pred, H_TOL[experiment])


def _heads_compare(indices, duration=None):
    for i in indices:
        a = seed2_heads.run_one({'index': i, 'duration': duration, 'ssm': False})
        b = seed2_heads.run_one({'index': i, 'duration': duration, 'prediction': 'predictive', 'ssm': False})
        va = (a['shutdowns'] > 0, a['h_nonneg'], a['contact_ticks'] > 0)
        vb = (b['shutdowns'] > 0, b['h_nonneg'], b['contact_ticks'] > 0)
        assert va == vb, (i, a, b)
        assert abs(a['h_min'] - b['h_min']) <= H_TOL['paper'], (i, a['h_min'], b['h_min'])
        assert abs(a['clearance_min_m'] - b['clearance_min_m']) <= 1e-3


def test_predictive_same_verdicts_random_heads_short():
    """Two paths of the seeded random head set (seed 0: an approach at 0.5 m/s and a
    fast stop-and-stay at 1.58 m/s, both moving before 1.6 s), 2.5 s each."""
    _heads_compare((0, 9), duration=2.5)


@pytest.mark.long
@pytest.mark.timeout(3600)   # 32 whole in-process runs (~6.5 min idle; past 20 min under load)
@pytest.mark.skipif(os.environ.get('ROBOT_IMPEDANCE_SOAK') != '1',
                    reason='a soak (16 heads, ~6.5 min): ROBOT_IMPEDANCE_SOAK=1 runs it; the 2-head subset runs always')
def test_predictive_same_verdicts_random_heads():
    """The first 16 paths of the seeded random head set (every kind), whole runs."""
    _heads_compare(range(16))


# ------------------------------------------------------------------ the pure pieces

def test_select_delta_rules():
    ms = 1_000_000
    # stamped for the state: used
    assert select_delta({5 * ms: (1.0, 2.0)}, 5 * ms, None, 0, 100 * ms) == ((1.0, 2.0), STAMPED)
    # late: the newest older one, or the last used, within max_age
    assert select_delta({3 * ms: (1.0, 0.0), 4 * ms: (2.0, 0.0)}, 5 * ms, (1 * ms, (9.0, 9.0)), 0,
                        100 * ms) == ((2.0, 0.0), HELD)
    assert select_delta({}, 50 * ms, (1 * ms, (9.0, 9.0)), 0, 100 * ms) == ((9.0, 9.0), HELD)
    assert select_delta({}, 200 * ms, (1 * ms, (9.0, 9.0)), 0, 100 * ms) == (None, NONE)
    # none ever: zero deltas at the start, then silent
    assert select_delta({}, 0, None, None, 100 * ms) == ((0.0, 0.0), ZERO)
    assert select_delta({}, 50 * ms, None, 0, 100 * ms) == ((0.0, 0.0), ZERO)
    assert select_delta({}, 150 * ms, None, 0, 100 * ms) == (None, NONE)
    # a delta for a later state is not used for this one
    assert select_delta({9 * ms: (1.0, 1.0)}, 5 * ms, None, 0, 100 * ms) == ((0.0, 0.0), ZERO)


@settings(max_examples=200, derandomize=True, deadline=None)
@given(st.lists(st.integers(0, 40), max_size=8, unique=True), st.integers(0, 40), st.integers(1, 20))
def test_select_delta_never_uses_a_future_or_stale_delta(stamps, stamp, age):
    deltas = {s: (float(s), 0.0) for s in stamps}
    d, kind = select_delta(deltas, stamp, None, 0, age)
    if kind in (STAMPED, HELD):
        assert d[0] <= stamp and stamp - d[0] <= age
        assert kind == STAMPED or stamp not in deltas
    if kind == ZERO:
        assert d == (0.0, 0.0) and not any(s < stamp for s in stamps) and stamp not in deltas


def _margin_reference(terms, mpar, bp, n):
    """row_margins' m_l (P3-P5) in numpy from scbf.barrier's terms."""
    eps_v, dt, G, Q, w, c = mpar
    out = []
    for l in range(len(terms.h)):
        Jn = np.linalg.norm(terms.J[l])
        vn = np.linalg.norm(terms.v_rel[l])
        d = max(terms.dist[l], 1e-9)
        x = terms.dist[l] - terms.D_s[l]
        root = math.sqrt(max(2 * bp.a_br * abs(x) + bp.h_eps ** 2, 1e-24))
        dphi, ddphi = bp.a_br / root, bp.a_br ** 2 / root ** 3
        eh = Jn * eps_v + (Jn * (dphi + vn / d) + 2 * Q) * dt * eps_v
        ehd = eps_v * (Jn * (G + dphi + ddphi * abs(terms.ddot[l]) * dt) + 2 * Q
                       + (4 * vn * Jn + 2 * (vn + d * w) * (Jn + d * math.sqrt(n))) / d)
        out.append(c * d * (ehd + bp.gamma * eh))
    return np.array(out)


def test_row_margins_kernel_matches_its_numpy_reference():
    from robot_impedance.safety.capsules import default_capsules
    from robot_impedance.model.dynamics import Dynamics
    from robot_impedance.kernels import barrier as kb
    from robot_impedance.model.robots import load_robot
    from robot_impedance.safety.barrier import BarrierParams, _capsule_geometry, barrier
    desc = load_robot('panda')
    dyn = Dynamics(desc)
    caps = default_capsules(desc)
    bp = BarrierParams()
    rng = np.random.default_rng(3)
    fids, P, radius, links, _ = _capsule_geometry(dyn, caps)
    n = dyn.nq
    for _ in range(20):
        q = rng.uniform(desc.q_lower, desc.q_upper)
        dq = rng.normal(0, 0.5, n)
        head = rng.normal((0.3, 0.2, 0.6), 0.2)
        hv = rng.normal(0, 0.3, 3)
        dyn.update(q, dq)
        t = barrier(q, dq, dyn, caps, head, bp, head_vel=hv)
        Hf, J6, a6 = dyn.frames_kinematics(fids)
        mpar = np.array((rng.uniform(1e-9, 1e-3), 1e-3, rng.uniform(0, 1e4), rng.uniform(0, 10), np.abs(dq).sum(),
                         rng.uniform(1, 3)))
        rowstate = np.array([kb.ROW_ACTIVE if k % 3 else kb.ROW_FAR for k in range(len(caps))], dtype=np.int64)
        u = rng.normal(size=len(caps) + 3)
        u0 = u.copy()
        kb.row_margins(Hf, J6, P, radius, dq, head, hv, bp.a_br, bp.link_margin + bp.r_o, bp.h_eps, bp.gamma,
                       bp.omega, mpar, rowstate, t.h, u)
        ref = _margin_reference(t, mpar, bp, n)
        act = rowstate == kb.ROW_ACTIVE
        np.testing.assert_allclose((u0 - u)[:len(caps)][act], ref[act], rtol=1e-12, atol=1e-300)
        assert np.array_equal(u[:len(caps)][~act], u0[:len(caps)][~act]) and np.array_equal(u[len(caps):],
                                                                                            u0[len(caps):])
        assert (ref > 0).all()


def _gains_reference(Minv, C, J, N, dq, D_task, d_max, R):
    """P4's (G, Q, ‖q̇‖₁) in numpy (the form kernels.prediction.margin_gains replaced)."""
    n = Minv.shape[0]
    JM = J @ Minv
    Lam = np.linalg.inv(JM @ J.T)
    JtL = J.T @ Lam
    nC = float(np.linalg.norm(C))
    w = float(np.abs(dq).sum())
    K_u = (float(np.linalg.norm(J)) ** 2 * D_task + d_max * float(np.linalg.norm(N)) ** 2
           + 2.0 * nC * float(np.linalg.norm(JtL @ JM)) + 2.0 * R * math.sqrt(n) * w * float(np.linalg.norm(JtL)))
    return float(np.linalg.norm(Minv)) * (K_u + 2.0 * nC), R * math.sqrt(n) * w, w


@settings(max_examples=60)
@given(seed=st.integers(0, 2 ** 31 - 1), robot=st.sampled_from(['panda', 'lwr4']))
def test_margin_gains_kernel_matches_its_numpy_reference(seed, robot):
    """P4's gains at random states of both arms: the kernel equals the numpy form to
    round-off (relative 100 cond(J M⁻¹ Jᵀ) ε: the 6×6 inverse by Cholesky vs LU)."""
    from robot_impedance.kernels.prediction import margin_gains
    from robot_impedance.model.dynamics import Dynamics
    from robot_impedance.model.robots import load_robot
    desc = load_robot(robot)
    dyn = Dynamics(desc)
    rng = np.random.default_rng(seed)
    q = rng.uniform(desc.q_lower, desc.q_upper)
    dq = rng.normal(0, 0.5, dyn.nq)
    dyn.update(q, dq)
    Minv, C, J = dyn.mass_inverse(), dyn.coriolis_matrix(), dyn.frame_jacobian(desc.tool_frame, 'pose')
    N = np.eye(dyn.nq) - np.linalg.pinv(J) @ J
    D, dmax, R = rng.uniform(0, 100), rng.uniform(0, 100), rng.uniform(0.5, 1.5)
    out = np.zeros(3)
    assert margin_gains(Minv, C, J, N, dq, D, dmax, R, out)
    # Λ = (J M⁻¹ Jᵀ)⁻¹ by Cholesky vs LU: they agree to ~cond · ε (near a singular J the
    # condition number reaches 1e7 and more at these random states)
    cond = np.linalg.cond(J @ Minv @ J.T)
    np.testing.assert_allclose(out, _gains_reference(Minv, C, J, N, dq, D, dmax, R),
                               rtol=max(1e-12, 100.0 * cond * np.finfo(float).eps))


def test_margin_gains_refuses_a_singular_jacobian():
    """A rank-deficient tool Jacobian (J M⁻¹ Jᵀ singular) gives False, not a wrong bound."""
    from robot_impedance.kernels.prediction import margin_gains
    n = 7
    J = np.zeros((6, n))
    J[0, 0] = 1.0
    out = np.full(3, -1.0)
    assert not margin_gains(np.eye(n), np.zeros((n, n)), J, np.eye(n), np.ones(n), 1.0, 1.0, 1.0, out)
    assert (out == -1.0).all()
    rng = np.random.default_rng(5)   # a repeated row: positive semi-definite, pivots of round-off size
    J = rng.normal(size=(6, n))
    J[5] = J[4]
    assert not margin_gains(np.eye(n), np.zeros((n, n)), J, np.eye(n), np.ones(n), 1.0, 1.0, 1.0, out)
    assert (out == -1.0).all()


# ------------------------------------------------------------------ through ROS

def test_predictive_through_ros_equals_in_process_bitwise(tmp_path):
    """The paper's experiment, NS + QP, predictive, through ROS (every node a process,
    lockstep; the controller never waits for the supervisor, the simulator steps once
    the command and the supervisor's delta for the next state have come): the same
    joint trajectory and supervisor record as predictive in process, bitwise."""
    from robot_impedance.model.robots import load_robot
    from robot_impedance.experiments.scenario import run
    dur = 2.0
    s = run('seed2_paper_ns_qp', out=tmp_path / 'ros', duration=dur, quiet=True, report=False,
            prediction='predictive')
    assert s['ok'], s
    ros = seed2_report.ros_trace(tmp_path / 'ros' / 'bag', load_robot('panda').joint_names)
    ip = seed2.run_inprocess('ns_qp', 'paper', duration=dur, prediction='predictive')
    assert len(ros["t"]) == len(ip["t"]) == 2001
    assert np.array_equal(np.round(ros['t'] * 1e9), np.round(ip['t'] * 1e9))
    assert np.array_equal(ros['q'], ip['q'])
    for k in ('h_min', 'k_n', 'd_n', 'tank'):
        assert np.array_equal(ros[k], ip[k], equal_nan=True), k
    assert ip['active'].any()

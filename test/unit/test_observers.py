"""The momentum observer against the simulator's true external torque (no ROS).

The acceptance run: the LWR4 at the seed's q_d under a joint PD with gravity
compensation (2 ms control on 1 ms physics), an elastic ball (1200 N/m) that comes
at 4.5 cm/s, pushes link 4 next to the fourth joint, stays, and retreats (seed 1,
§2.4, shortened). The observer sees only what joint_states carries (t, q, q̇ and the
torque applied over the period that led to the state); its residual must be the
true τ_ext through the discrete filter K_I/(s + K_I) of robot_impedance.control.observers
(★), with K_I = 8 1/s as in the seed's Case III.
"""
from __future__ import annotations

import functools
import math
from dataclasses import dataclass

import numpy as np
import pinocchio as pin
import pytest

from robot_impedance.model.dynamics import Dynamics
from robot_impedance.control.observers import MomentumObserver, Sample, contact_detected, wrench_from_torque
from robot_impedance.model.robots import build_pinocchio, collision_capsules, load_robot
from robot_impedance.sim.scene import load_scene
from robot_impedance.sim.simulator import Simulator

Q_D = np.array([np.pi / 4, -np.pi / 6, 0.0, -np.pi / 1.8, np.pi / 6, -np.pi / 4, 0.0])
K_I = 8.0
PERIOD = 0.002
# The simulated arm's joint friction for the friction-on run (not in any model).
FRICTION = {'viscous': [0.5, 0.5, 0.3, 0.3, 0.1, 0.05, 0.02], 'coulomb': [1.0, 1.0, 0.5, 0.5, 0.2, 0.1, 0.05]}


def lowpass(x: np.ndarray, dts: np.ndarray, k) -> np.ndarray:
    """(★): y_k = y_{k−1} + K Δt_k (x_k − y_{k−1}), y_0 = 0; x_k is the input over
    (t_{k−1}, t_k]. Row 0 of x is the initial sample (not filtered in)."""
    y = np.zeros_like(x)
    for i in range(1, len(x)):
        y[i] = y[i - 1] + k * dts[i] * (x[i] - y[i - 1])
    return y


def ball_scene_dict(hold: float = 3.0, t_start: float = 0.5) -> dict:
    """A ball that comes horizontally, perpendicular to link 4, at a point a quarter
    of the way along link 4's capsule from joint 4 (seed: "close to the fourth
    joint"), starting 1 cm clear of the capsule and travelling 4 cm."""
    desc = load_robot('lwr4')
    dyn = Dynamics(desc)
    dyn.update(Q_D, np.zeros(7))
    cap = next(c for c in collision_capsules(desc) if c.link == desc.link_names[3])
    a, b = dyn.point_position(cap.link, cap.p0), dyn.point_position(cap.link, cap.p1)
    axis = (b - a) / np.linalg.norm(b - a)
    n = np.cross(axis, [0.0, 0.0, 1.0])
    n /= np.linalg.norm(n)
    target = a + 0.25 * (b - a)
    radius, clearance = 0.06, 0.01
    return {'radius': radius, 'stiffness': 1200.0, 'damping': 5.0,
            'start': (target + n * (cap.radius + radius + clearance)).tolist(),
            'direction': (-n).tolist(), 'speed': 0.045, 't_start': t_start, 'travel': 0.04, 'hold': hold}


@dataclass(frozen=True)
class Run:
    t_ns: np.ndarray     # simulated time [ns], (N,), int
    t: np.ndarray        # [s], (N,)
    dts: np.ndarray      # Δt_k [s]; dts[0] = 0
    q: np.ndarray        # (N, 7)
    dq: np.ndarray
    tau: np.ndarray      # applied over (t_{k−1}, t_k]
    tau_ext: np.ndarray  # true, last physics substep of (t_{k−1}, t_k]
    tau_f: np.ndarray    # the simulated arm's friction torque (passive + friction-loss), same substep
    r: np.ndarray        # the observer's residual at each state
    phases: tuple        # (ball starts, approach ends, hold ends, retreat ends) [s]
    peak: float          # max ‖τ_ext‖ [Nm]


def pd_gains(dyn: Dynamics, q_d=Q_D):
    """A stiff-enough, well-damped joint PD: Kp = ω² M_ii(q_d), Kd = 2ω M_ii(q_d)
    (ω = 20 rad/s, critical damping per joint): stable on every joint, light
    distal ones included, at a 2 ms period."""
    dyn.update(q_d, np.zeros(7))
    m = np.diag(dyn.mass()).copy()
    w = 20.0
    return w * w * m, 2.0 * w * m


@functools.lru_cache(maxsize=None)
def ball_push(friction: bool = False, hold: float = 3.0, t_start: float = 0.5) -> Run:
    """The acceptance run: state 0 is the initial rest state at q_d, then one row per
    control period until 0.5 s after the ball is back at its start."""
    scene = load_scene('lwr4_gravity', control_period=PERIOD, friction=FRICTION if friction else {},
                       ball=ball_scene_dict(hold, t_start))
    sim = Simulator(scene)
    ctl = Dynamics(sim.desc)
    kp, kd = pd_gains(ctl)
    obs = MomentumObserver(Dynamics(sim.desc), K_I, PERIOD)
    st = sim.state()
    obs.reset(st.q, st.dq, st.t_ns * 1e-9)
    t1, t2, t3 = scene.ball.t_contact_phase
    n = int(round((t3 + 0.5) / PERIOD))
    rows = [(st.t_ns, st.q, st.dq, st.tau, st.tau_ext, np.zeros(7), np.zeros(7))]
    for _ in range(n):
        ctl.update(st.q, st.dq)
        tau = ctl.gravity() + kp * (Q_D - st.q) - kd * st.dq
        st = sim.step(tau)
        r = obs.update(st.t_ns * 1e-9, st.q, st.dq, st.tau)
        assert obs.last is Sample.INTEGRATED
        # No MuJoCo contacts in this scene (the ball is a spring): qfrc_constraint is
        # the dry friction of the joints, qfrc_passive their viscous friction.
        tau_f = sim.data.qfrc_passive[:7] + sim.data.qfrc_constraint[:7]
        rows.append((st.t_ns, st.q, st.dq, st.tau, st.tau_ext, tau_f.copy(), r))
    t_ns, q, dq, tau, tau_ext, tau_f, r = (np.array(c) for c in zip(*rows))
    t = t_ns * 1e-9
    dts = np.concatenate([[0.0], np.diff(t)])
    return Run(t_ns, t, dts, q, dq, tau, tau_ext, tau_f, r, (scene.ball.t_start, t1, t2, t3),
               float(np.linalg.norm(tau_ext, axis=1).max()))


def contact_span(run: Run):
    touching = np.linalg.norm(run.tau_ext, axis=1) > 0.0
    idx = np.flatnonzero(touching)
    return run.t[idx[0]], run.t[idx[-1]]


# ------------------------------------------------------------------ physics acceptance

def test_the_ball_pushes_link_4_next_to_the_fourth_joint():
    run = ball_push()
    t_on, t_off = contact_span(run)
    t0, t1, t2, t3 = run.phases
    assert t0 < t_on < t1 and t2 < t_off < t3, (t_on, t_off, run.phases)
    assert run.peak > 3.0, f'the push should be substantial, peak ‖τ_ext‖ {run.peak:.2f} Nm'
    # A force on link 4 loads joints 1-4 only (joints 5-7 are beyond it).
    assert np.abs(run.tau_ext[:, 4:]).max() == 0.0
    # The arm yields but stays near q_d (the PD holds it).
    assert 1e-3 < np.abs(run.q - Q_D).max() < 0.2


def test_residual_is_the_filtered_external_torque_over_the_whole_run():
    """The acceptance criterion: r equals τ_ext through K_I/(s + K_I) within 5 % of
    the peak ‖τ_ext‖, at every state of approach, hold and retreat."""
    run = ball_push()
    ref = lowpass(run.tau_ext, run.dts, K_I)
    err = np.abs(run.r - ref).max() / run.peak
    # The ZOH-exact discretisation of the same filter, for comparison.
    a = 1.0 - math.exp(-K_I * PERIOD)
    zoh = np.zeros_like(run.tau_ext)
    for i in range(1, len(zoh)):
        zoh[i] = zoh[i - 1] + a * (run.tau_ext[i] - zoh[i - 1])
    print(f'\nfriction off: peak ‖τ_ext‖ {run.peak:.3f} Nm; max |r − (★)τ_ext| / peak = {err:.2e}; '
          f'vs ZOH filter {np.abs(run.r - zoh).max() / run.peak:.2e}')
    assert err < 0.05
    # In fact it is far better: the only error is sampling β at the period's start
    # and τ_ext at its last substep.
    assert err < 5e-3


def test_residual_tracks_the_external_torque_once_settled_in_the_hold():
    run = ball_push()
    _, t1, t2, _ = run.phases
    settle = 5.0 / K_I  # e^-5 < 1 %
    hold = (run.t > t1 + settle) & (run.t < t2)
    assert hold.sum() > 500
    err = np.linalg.norm(run.r[hold] - run.tau_ext[hold], axis=1) / np.linalg.norm(run.tau_ext[hold], axis=1)
    print(f'\nhold: max ‖r − τ_ext‖ / ‖τ_ext‖ = {err.max():.2e}')
    assert err.max() < 0.02


def test_residual_is_zero_before_contact_and_contact_is_flagged():
    run = ball_push()
    t_on, t_off = contact_span(run)
    before = run.t < t_on
    assert np.abs(run.r[before]).max() < 1e-9
    threshold = 0.1 * run.peak
    flags = np.array([contact_detected(r, threshold) for r in run.r])
    assert not flags[before].any()
    _, t1, t2, _ = run.phases
    assert flags[(run.t > t1) & (run.t < t2)].all()
    # Flagged only while the (filtered) push is there: no flag after the filter has
    # forgotten the contact.
    assert not flags[run.t > t_off + 8.0 / K_I].any()


def test_with_friction_the_residual_also_contains_the_arms_friction():
    """The observer sees every torque its model lacks. With the simulated arm's
    viscous and Coulomb friction on, the residual is no longer the filtered τ_ext
    while the arm moves (the acceptance check above would fail), and what it does
    equal is the filtered τ_ext + τ_f (τ_f the arm's friction torque, ≤ 0 power)."""
    run = ball_push(friction=True)
    _, t1, t2, t3 = run.phases
    t_on, t_off = contact_span(run)
    ref = lowpass(run.tau_ext, run.dts, K_I)
    d = run.r - ref
    moving = ((run.t > t_on) & (run.t < t1)) | ((run.t > t2) & (run.t < t_off))
    hold = (run.t > t1 + 5.0 / K_I) & (run.t < t2)
    share_moving = math.sqrt((d[moving] ** 2).sum() / (run.r[moving] ** 2).sum())
    share_hold = math.sqrt((d[hold] ** 2).sum() / (run.r[hold] ** 2).sum())
    err_moving = np.abs(d[moving]).max() / run.peak
    explained = np.abs(run.r - lowpass(run.tau_ext + run.tau_f, run.dts, K_I)).max() / run.peak
    print(f'\nfriction on: peak ‖τ_ext‖ {run.peak:.3f} Nm; '
          f'max |r − (★)τ_ext| / peak while moving {err_moving:.3f}; '
          f'friction share of r (rms) moving {share_moving:.1%}, hold {share_hold:.1%}; '
          f'max |r − (★)(τ_ext + τ_f)| / peak {explained:.2e}')
    assert err_moving > 0.05, 'friction should break the frictionless acceptance check'
    assert explained < 5e-3, 'the difference should be exactly the arm friction'
    # Before contact the arm rests at q_d: no motion, no friction, r = 0.
    assert np.abs(run.r[run.t < t_on]).max() < 1e-6


# ------------------------------------------------------------------ sample handling

def _observer(**kw):
    dyn = Dynamics(load_robot('lwr4'))
    return dyn, MomentumObserver(dyn, K_I, PERIOD, **kw)


def _state(rng):
    return Q_D + 0.1 * rng.standard_normal(7), 0.3 * rng.standard_normal(7), 5.0 * rng.standard_normal(7)


def test_a_sample_not_after_the_last_is_not_integrated():
    rng = np.random.default_rng(1)
    s = [_state(rng) for _ in range(6)]
    _, obs = _observer()
    _, twin = _observer()
    for o in (obs, twin):
        o.reset(*s[0][:2], 1.0)
        o.update(1.002, *s[1])
    r1 = obs.r
    assert obs.last is Sample.INTEGRATED and np.abs(r1).max() > 0
    for t, x in zip((1.002, 1.001, 0.0), s[2:5]):
        r = obs.update(t, *x)
        assert obs.last is Sample.NOT_AFTER_LAST
        np.testing.assert_array_equal(r, r1)
    assert obs.refused == 3 and obs.t == 1.002
    # The next good sample continues from the state at 1.002, as if nothing came in between.
    np.testing.assert_array_equal(obs.update(1.004, *s[5]), twin.update(1.004, *s[5]))


@pytest.mark.parametrize('where', ['t', 'q', 'dq', 'tau'])
@pytest.mark.parametrize('bad', [math.nan, math.inf])
def test_non_finite_input_raises_and_leaves_the_state_unchanged(where, bad):
    rng = np.random.default_rng(2)
    dyn, obs = _observer()
    obs.reset(*_state(rng)[:2], 0.0)
    obs.update(0.002, *_state(rng))
    before = (obs.r, obs.t, obs._p.copy(), obs._beta.copy(), dyn.q, dyn.dq)
    t, (q, dq, tau) = 0.004, _state(rng)
    args = {'t': t, 'q': q.copy(), 'dq': dq.copy(), 'tau': tau.copy()}
    if where == 't':
        args['t'] = bad
    else:
        args[where][2] = bad
    with pytest.raises(ValueError, match='finite'):
        obs.update(args['t'], args['q'], args['dq'], args['tau'])
    after = (obs.r, obs.t, obs._p, obs._beta, dyn.q, dyn.dq)
    for x, y in zip(before, after):
        np.testing.assert_array_equal(x, y)
    with pytest.raises(ValueError, match='shape'):
        obs.update(t, q[:6], dq, tau)
    # Still usable: the same good sample gives what a fresh twin gives.
    assert obs.update(t, q, dq, tau) is not None and obs.last is Sample.INTEGRATED


def test_first_sample_initialises_and_a_gap_restarts():
    rng = np.random.default_rng(3)
    _, obs = _observer(max_dt=0.02)
    r = obs.update(5.0, *_state(rng))
    assert obs.last is Sample.INITIALISED and not r.any()
    obs.update(5.002, *_state(rng))
    assert obs.last is Sample.INTEGRATED and obs.r.any()
    r = obs.update(5.1, *_state(rng))  # 98 ms gap > max_dt
    assert obs.last is Sample.GAP_RESET and not r.any() and obs.gaps == 1 and obs.t == 5.1
    obs.update(5.102, *_state(rng))
    assert obs.last is Sample.INTEGRATED
    # K_I Δt ≥ 1 cannot be integrated stably: also a restart, whatever max_dt says.
    dyn = Dynamics(load_robot('lwr4'))
    slow = MomentumObserver(dyn, 40.0, 0.002, max_dt=1.0)
    slow.reset(*_state(rng)[:2], 0.0)
    slow.update(0.03, *_state(rng))
    assert slow.last is Sample.GAP_RESET


def test_reset_without_a_time_takes_the_nominal_period():
    rng = np.random.default_rng(4)
    q0, dq0, _ = _state(rng)
    s = _state(rng)
    _, a = _observer()
    _, b = _observer()
    a.reset(q0, dq0)
    b.reset(q0, dq0, 0.0)
    np.testing.assert_array_equal(a.update(77.0, *s), b.update(PERIOD, *s))
    assert a.t == 77.0


def test_a_diverged_residual_restarts_the_integrator():
    rng = np.random.default_rng(5)
    _, obs = _observer(max_residual=100.0)
    q, dq, tau = _state(rng)
    obs.reset(q, dq, 0.0)
    r = obs.update(0.002, q, dq, np.full(7, 1e6))  # an absurd torque
    assert obs.last is Sample.DIVERGED and obs.divergences == 1
    assert not r.any() and np.abs(obs.diverged_value).max() > 100.0
    assert obs.t == 0.002
    obs.update(0.004, q, dq, tau)
    assert obs.last is Sample.INTEGRATED  # restarted at the sample of 0.002
    r = obs.update(0.006, q, dq + 50.0, tau)  # a momentum jump: also diverged
    assert obs.last is Sample.DIVERGED and obs.divergences == 2


def test_a_gain_change_keeps_the_residual_and_changes_the_bandwidth():
    rng = np.random.default_rng(6)
    states = [_state(rng) for _ in range(20)]
    _, a = _observer()
    a.reset(*states[0][:2], 0.0)
    for k, s in enumerate(states[1:10], 1):
        a.update(k * PERIOD, *s)
    r9 = a.r
    with pytest.raises(ValueError):
        a.set_gain(np.full(7, math.nan))
    with pytest.raises(ValueError):
        a.set_gain(-1.0)
    with pytest.raises(ValueError):
        a.set_gain(1.0 / PERIOD)  # K_I dt = 1
    np.testing.assert_array_equal(a.K_I, np.full(7, K_I))
    a.set_gain(np.linspace(2.0, 20.0, 7))
    np.testing.assert_array_equal(a.r, r9)
    p_prev, beta_prev = a._p.copy(), a._beta.copy()
    q, dq, tau = states[10]
    r10 = a.update(10 * PERIOD, q, dq, tau)
    dyn = Dynamics(load_robot('lwr4'))
    dyn.update(q, dq)
    expect = r9 + np.linspace(2.0, 20.0, 7) * (dyn.mass() @ dq - p_prev - PERIOD * (tau + beta_prev + r9))
    np.testing.assert_allclose(r10, expect, rtol=1e-12, atol=1e-12)


# ------------------------------------------------------------------ against a reference

def reference_residual(desc, k_i, ts, qs, dqs, taus):
    """Seed 1 eq. (8) summed literally: r_k = K_I (p_k − p_0 − Σ_{j=1..k} Δt_j (τ_j +
    C(q_{j−1}, q̇_{j−1})ᵀ q̇_{j−1} − g(q_{j−1}) + r_{j−1})), from Pinocchio directly."""
    m = build_pinocchio(load_robot(desc))
    d = m.createData()

    def M(q):
        pin.crba(m, d, q)
        return np.triu(d.M) + np.triu(d.M, 1).T

    p0 = M(qs[0]) @ dqs[0]
    integral = np.zeros(7)
    r = [np.zeros(7)]
    for k in range(1, len(ts)):
        qj, dqj = qs[k - 1], dqs[k - 1]
        C = pin.computeCoriolisMatrix(m, d, qj, dqj).copy()
        g = pin.computeGeneralizedGravity(m, d, qj).copy()
        integral += (ts[k] - ts[k - 1]) * (taus[k] + C.T @ dqj - g + r[-1])
        r.append(k_i * (M(qs[k]) @ dqs[k] - p0 - integral))
    return np.array(r)


@pytest.mark.parametrize('seed', [10, 11, 12])
def test_update_equals_the_literal_sum_of_eq_8(seed):
    """Seeded random trajectories, random per-joint gains and uneven sample times."""
    rng = np.random.default_rng(seed)
    robot = ('lwr4', 'panda', 'lwr4')[seed % 3]
    n = 300
    k_i = rng.uniform(1.0, 50.0, 7)
    ts = np.cumsum(rng.uniform(0.0005, 0.004, n))
    qs = Q_D + np.cumsum(0.01 * rng.standard_normal((n, 7)), axis=0)
    if robot == 'panda':
        qs = load_robot('panda').q_home + (qs - Q_D)
    dqs = rng.standard_normal((n, 7))
    taus = 10.0 * rng.standard_normal((n, 7))
    dyn = Dynamics(load_robot(robot))
    obs = MomentumObserver(dyn, k_i, 0.004)
    obs.reset(qs[0], dqs[0], ts[0])
    ours = np.array([np.zeros(7)] + [obs.update(ts[k], qs[k], dqs[k], taus[k]) for k in range(1, n)])
    ref = reference_residual(robot, k_i, ts, qs, dqs, taus)
    scale = np.abs(ref).max()
    assert scale > 1.0
    np.testing.assert_allclose(ours, ref, rtol=0, atol=1e-10 * scale)


def test_coriolis_transpose_term_is_the_momentum_rate_identity():
    """The observer relies on Ṁ = C + Cᵀ (so ṗ = τ + τ_ext + Cᵀq̇ − g): check
    Cᵀ q̇ = Ṁ q̇ − C q̇ with Ṁ from central differences of M along q̇."""
    rng = np.random.default_rng(20)
    for robot in ('lwr4', 'panda'):
        dyn = Dynamics(load_robot(robot))
        for _ in range(5):
            q, dq = dyn.desc.q_home + 0.3 * rng.standard_normal(7), rng.standard_normal(7)
            dyn.update(q, dq)
            h = 1e-6
            Mdot = (dyn.mass_matrix(q + h * dq) - dyn.mass_matrix(q - h * dq)) / (2 * h)
            np.testing.assert_allclose(dyn.coriolis_matrix().T @ dq, Mdot @ dq - dyn.coriolis(), atol=1e-6)


# ------------------------------------------------------------------ wrench and contact

@pytest.mark.parametrize('robot', ['lwr4', 'panda'])
def test_wrench_of_a_known_tool_force(robot):
    """A known force at the tool (the simulator's scene wrench, world axes): the
    true τ_ext = Jᵀ F maps back to exactly F; the residual, once settled, to F
    within a fraction of a percent."""
    F = np.array([4.0, -3.0, 6.0])
    # One physics step per period: the published τ_ext is Jᵀ F at the start state.
    one = Simulator(load_scene(f'{robot}_gravity', control_period=0.001))
    one.set_tool_wrench(F, (0.0, 0.0, 0.0))
    before = one.state()
    after = one.step(one.gravity(before.q))
    probe = Dynamics(one.desc)
    probe.update(before.q, before.dq)
    np.testing.assert_allclose(wrench_from_torque(probe, after.tau_ext, one.desc.tool_frame),
                               np.concatenate([F, np.zeros(3)]), atol=1e-9)
    scene = load_scene(f'{robot}_gravity', control_period=PERIOD)
    sim = Simulator(scene)
    sim.set_tool_wrench(F, (0.0, 0.0, 0.0))
    ctl = Dynamics(sim.desc)
    q_d = sim.state().q
    kp, kd = pd_gains(ctl, q_d)
    dyn = Dynamics(sim.desc)
    obs = MomentumObserver(dyn, K_I, PERIOD)
    st = sim.state()
    obs.reset(st.q, st.dq, st.t_ns * 1e-9)
    for _ in range(int(1.5 / PERIOD)):
        ctl.update(st.q, st.dq)
        st = sim.step(ctl.gravity() + kp * (q_d - st.q) - kd * st.dq)
        r = obs.update(st.t_ns * 1e-9, st.q, st.dq, st.tau)
    # dyn holds the last state; at rest after 1.5 s (12/K_I): r ≈ τ_ext = Jᵀ F.
    w = wrench_from_torque(dyn, r, sim.desc.tool_frame)
    np.testing.assert_allclose(w[:3], F, atol=0.01 * np.linalg.norm(F))
    np.testing.assert_allclose(w[3:], 0.0, atol=0.01 * np.linalg.norm(F))


def test_wrench_inverse_is_exact_off_singularities_and_bounded_at_them():
    rng = np.random.default_rng(30)
    dyn = Dynamics(load_robot('lwr4'))
    for _ in range(10):
        q = Q_D + 0.3 * rng.standard_normal(7)
        dyn.update(q, np.zeros(7))
        W = rng.standard_normal(6)
        J = dyn.frame_jacobian('tool', 'pose')
        np.testing.assert_allclose(wrench_from_torque(dyn, J.T @ W, 'tool'), W, atol=1e-8)
        # Any torque: F = J^{#T} r gives r's task acceleration, J M⁻¹ r = Λ⁻¹ F.
        r = rng.standard_normal(7)
        A = J @ dyn.mass_inverse() @ J.T
        np.testing.assert_allclose(A @ wrench_from_torque(dyn, r, 'tool'), J @ dyn.mass_inverse() @ r, atol=1e-8)
    # The stretched arm (q2 = q4 = q6 = 0): A loses rank; the wrench stays bounded.
    q = np.zeros(7)
    dyn.update(q, np.zeros(7))
    J = dyn.frame_jacobian('tool', 'pose')
    assert np.linalg.matrix_rank(J, tol=1e-9) < 6
    for _ in range(10):
        r = rng.standard_normal(7)
        w = wrench_from_torque(dyn, r, 'tool')
        assert np.all(np.isfinite(w)) and np.abs(w).max() < 1e4


def test_contact_detector():
    assert not contact_detected(np.zeros(7), 1.0)
    assert not contact_detected(np.full(7, 0.3), 1.0)   # ‖r‖ = 0.79
    assert contact_detected(np.full(7, 0.4), 1.0)       # ‖r‖ = 1.06
    assert contact_detected(np.array([0, 0, 0, 0, 0, 0, math.nan]), 1.0)
    assert contact_detected(np.array([0, 0, 0, 0, 0, 0, math.inf]), 1.0)


def test_constructor_refuses_what_it_cannot_honour():
    dyn = Dynamics(load_robot('lwr4'))
    for kw in ({'K_I': 0.0}, {'K_I': [8.0] * 6}, {'K_I': math.nan}, {'dt': 0.0}, {'dt': math.inf},
               {'K_I': 600.0}, {'max_dt': 0.001}, {'max_residual': math.nan}):
        args = {'K_I': K_I, 'dt': PERIOD, **kw}
        with pytest.raises(ValueError):
            MomentumObserver(dyn, args.pop('K_I'), args.pop('dt'), **args)

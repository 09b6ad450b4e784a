"""The laws' bounds (issue 14): a typed target step never makes the arm run away.

In process (robot_impedance.experiments.closed_loop, the nodes' cores with the MuJoCo simulator):
Panda and LWR4, each seed-1 law with a task target, steps of 1, 5, 10 and 30 cm and
one outside the workspace from a running controller (no start-up ramp). The pure
pieces (command_limits.ReferenceFilter, Workspace, priority_saturate, Watchdog,
LawHost; kernels.bounds) against their definitions, with seeded property tests.
"""
from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

from robot_impedance.experiments.closed_loop import run_closed_loop
from robot_impedance.control.command_limits import (LawHost, ReferenceFilter, Watchdog, Workspace, priority_saturate,
                                                    torque_limits)
from robot_impedance.model.dynamics import Dynamics
from robot_impedance.kernels import bounds as kb
from robot_impedance.control.laws import LawInput, make_law
from robot_impedance.model.resources import robot_defaults
from robot_impedance.model.robots import load_robot
from robot_impedance.experiments.seed1 import controller_params
from robot_impedance.sim.scene import load_scene
from robot_impedance.sim.simulator import Simulator

LAWS = ('nullspace_impedance', 'task_observer', 'momentum_observer')
# A step direction per robot that keeps the 30 cm target in its workspace; the Panda's
# is mostly upward: the 8.3 cm step up is the one that diverged without the bounds.
DIRECTION = {'panda': np.array([0.0, 0.5, 1.0]), 'lwr4': np.array([1.0, -1.8, 0.3])}
T_STEP = 0.3        # s: the target changes on a running controller


def _start(robot):
    """(scene, params, x0, q0): the robot at rest under the law, its targets the present pose."""
    scene = load_scene(f'{robot}_gravity', duration=3.5)
    sim = Simulator(scene)
    s = sim.state()
    dyn = Dynamics(sim.desc)
    dyn.update(s.q, s.dq)
    x0 = dyn.frame_origin(dyn.frame_id(sim.desc.tool_frame)).copy()
    p = controller_params({'nodes': {'impedance_controller': {'robot': robot}}})
    p.update(ramp_time=0.0, x_d=tuple(x0), q_d=tuple(s.q))
    return scene, p, x0, s.q.copy()


def _step_run(robot, law, target, **over):
    scene, p, x0, _ = _start(robot)
    p.update(law=law, **over)
    seen = {}

    def on_tick(t, host):
        if t >= T_STEP and 'set' not in seen:
            seen['set'] = True
            host.law.set_target(target)

    def probe(state, ctl, sim):
        return {'warnings': ctl.target_warnings, 'saturations': getattr(ctl, 'saturations', 0)}

    tr = run_closed_loop(scene, law, p, observer_gain=8.0, on_tick=on_tick, probe=probe,
                         watchdog=over.get('max_power', 0) < 1e5)
    return tr, x0


@pytest.mark.parametrize('robot', ['panda', 'lwr4'])
@pytest.mark.parametrize('law', LAWS)
@pytest.mark.parametrize('step_cm', [1, 5, 10, 30])
def test_a_target_step_settles_within_1_mm_without_running_away(robot, law, step_cm):
    d = DIRECTION[robot] / np.linalg.norm(DIRECTION[robot])
    scene, p, x0, _ = _start(robot)
    target = x0 + step_cm * 0.01 * d
    tr, _ = _step_run(robot, law, target)
    desc = load_robot(robot)
    assert 'watchdog' not in (tr.extra or {}), tr.extra.get('watchdog')
    assert np.all(np.abs(tr.dq) < desc.dq_max), np.abs(tr.dq).max(axis=0)
    # The tool moves along the segment x0 -> target (no swing): within 1 cm of it.
    seg = target - x0
    s = np.clip((tr.x - x0) @ seg / (seg @ seg), 0.0, 1.0)
    off = np.linalg.norm(tr.x - (x0 + s[:, None] * seg), axis=1)
    assert off.max() < 0.01, off.max()
    err = np.linalg.norm(tr.x - target, axis=1)
    assert err[-1] < 1e-3, err[-1]
    assert tr.extra['warnings'][-1] == 0


@pytest.mark.parametrize('robot', ['panda', 'lwr4'])
@pytest.mark.parametrize('law', LAWS)
def test_a_target_outside_the_workspace_stops_at_its_boundary_with_a_warning(robot, law):
    scene, p, x0, _ = _start(robot)
    ws = Workspace.from_params(p)
    out = ws.center + (x0 - ws.center) / np.linalg.norm(x0 - ws.center) * (ws.radius + 1.0)
    boundary, why = ws.project(out)
    assert why and np.isclose(np.linalg.norm(boundary - ws.center), ws.radius)
    tr, _ = _step_run(robot, law, out)
    assert 'watchdog' not in (tr.extra or {})
    assert np.all(np.abs(tr.dq) < load_robot(robot).dq_max)
    assert np.linalg.norm(tr.x[-1] - boundary) < 1e-3, (tr.x[-1], boundary)
    assert tr.extra['warnings'][-1] == 1


@pytest.mark.parametrize('robot', ['panda', 'lwr4'])
@pytest.mark.parametrize('step_cm', [1, 5, 10, 30])
def test_seed2_law_a_target_step_settles_within_1_mm_without_running_away(robot, step_cm):
    """cartesian_nullspace_compliance (seed 2, eq. 14) from a running controller: the
    ee_target becomes a waypoint reached from the present pose within max_tool_speed /
    max_tool_accel (as printed the step is at once: 30 cm trips the Panda's speed
    watchdog)."""
    d = DIRECTION[robot] / np.linalg.norm(DIRECTION[robot])
    _, _, x0, _ = _start(robot)
    target = x0 + step_cm * 0.01 * d
    tr, _ = _step_run(robot, 'cartesian_nullspace_compliance', target)
    assert 'watchdog' not in (tr.extra or {}), tr.extra.get('watchdog')
    assert np.all(np.abs(tr.dq) < load_robot(robot).dq_max), np.abs(tr.dq).max(axis=0)
    seg = target - x0
    s = np.clip((tr.x - x0) @ seg / (seg @ seg), 0.0, 1.0)
    off = np.linalg.norm(tr.x - (x0 + s[:, None] * seg), axis=1)
    assert off.max() < 0.01, off.max()
    assert np.linalg.norm(tr.x[-1] - target) < 1e-3, np.linalg.norm(tr.x[-1] - target)
    assert tr.extra['warnings'][-1] == 0


def _seed2_outside(robot, **over):
    """The seed-2 law given a target 1 m outside the workspace ball (away from its
    centre through the start pose): (trace, the ball's boundary point, the law's last
    waypoint, σ_min of the pose Jacobian at the final state)."""
    _, p, x0, _ = _start(robot)
    ws = Workspace.from_params(p)
    out = ws.center + (x0 - ws.center) / np.linalg.norm(x0 - ws.center) * (ws.radius + 1.0)
    boundary, why = ws.project(out)
    assert why and np.isclose(np.linalg.norm(boundary - ws.center), ws.radius)
    end = {}

    def probe(state, ctl, sim):
        end['stop'] = ctl.traj.p[-1].copy()
        end['sigma'] = float(np.linalg.svd(ctl.dyn.frame_jacobian(ctl.frame, 'pose'), compute_uv=False)[-1])
        return {'warnings': ctl.target_warnings}

    scene, p, _, _ = _start(robot)
    p.update(law='cartesian_nullspace_compliance', **over)
    seen = {}

    def on_tick(t, host):
        if t >= T_STEP and 'set' not in seen:
            seen['set'] = True
            host.law.set_target(out)

    # (5 s: the Panda's stop lies near its reach, its last millimetre converges slowly)
    tr = run_closed_loop(scene, 'cartesian_nullspace_compliance', p, observer_gain=8.0, on_tick=on_tick, probe=probe,
                         watchdog=True, duration=5.0)
    return tr, x0, boundary, end['stop'], end['sigma']


@pytest.mark.parametrize('robot', ['panda', 'lwr4'])
def test_seed2_law_a_target_outside_the_workspace_stops_at_its_boundary_with_a_warning(robot):
    """The target is projected onto the workspace ball; the LWR4 reaches that point.
    The Panda's, at the orientation kept, lies at its reach (the arm stretched out,
    J losing rank): the waypoint is moved back along the segment to the farthest point
    whose q_D keeps σ_min(J) ≥ min_reach_sigma, a second warning, and the tool stops
    there with every joint within its limit."""
    tr, x0, boundary, stop, sigma = _seed2_outside(robot)
    assert 'watchdog' not in (tr.extra or {}), tr.extra.get('watchdog')
    assert np.all(np.abs(tr.dq) < load_robot(robot).dq_max), np.abs(tr.dq).max(axis=0)
    assert np.linalg.norm(tr.x[-1] - stop) < 1e-3, (tr.x[-1], stop)
    seg = boundary - x0
    s = float((stop - x0) @ seg / (seg @ seg))
    assert np.linalg.norm(stop - (x0 + s * seg)) < 1e-5 and 0.0 < s <= 1.0, (stop, s)   # (from the present pose)
    if robot == 'lwr4':
        assert np.linalg.norm(stop - boundary) < 1e-9, (stop, boundary)
        assert tr.extra['warnings'][-1] == 1
    else:
        assert s < 0.95 and sigma >= 0.08, (s, sigma)
        assert tr.extra['warnings'][-1] == 2


def test_seed2_law_without_the_reach_margin_the_panda_runs_into_its_singularity():
    """min_reach_sigma = 0 (only unsolvable poses moved back): the farthest solvable
    point is the stretched-out arm; tracking into it drives joint 4 past its speed
    limit (the speed watchdog trips)."""
    tr, *_ = _seed2_outside('panda', min_reach_sigma=0.0)
    assert 'joint 4' in tr.extra.get('watchdog', ''), tr.extra.get('watchdog')


def test_without_the_bounds_the_panda_diverges_on_an_8_3_cm_step():
    """The defect of issue 14 (Case I, Panda, no ramp, x_d up by 8.3 cm): with the
    bounds off the tool swings over a metre; with them it settles (test above)."""
    _, _, x0, _ = _start('panda')
    tr, _ = _step_run('panda', 'nullspace_impedance', x0 + np.array([0.0, 0.0, 0.083]), law_bounds=False,
                      max_joint_speed_factor=10.0, max_power=1e5)
    assert np.linalg.norm(tr.x - x0, axis=1).max() > 0.5


def test_the_seed_equations_hold_while_no_bound_binds():
    """At the goal, at rest, inside the limits: the bounded law gives the torque of the
    unbounded one (the bounds do not bind in the seeds' experiments either)."""
    desc = load_robot('lwr4')
    dyn = Dynamics(desc)
    p = controller_params({'nodes': {'impedance_controller': {'robot': 'lwr4'}}})
    q = np.array(p['q_d']) + 0.01
    dyn.update(q, np.full(7, 0.02))
    x = dyn.frame_origin(dyn.frame_id(desc.tool_frame)).copy()
    for law in LAWS:
        a = make_law(law, dyn, dict(p, x_d=tuple(x)))
        b = make_law(law, dyn, dict(p, x_d=tuple(x), law_bounds=False))
        for k in range(3):
            xin = LawInput(0.001 * k, q, np.full(7, 0.02), np.zeros(7))
            np.testing.assert_array_equal(a.compute(xin), b.compute(xin))
        assert not a.saturated


def test_case_ii_estimate_is_frozen_while_saturated():
    desc = load_robot('panda')
    dyn = Dynamics(desc)
    p = controller_params({'nodes': {'impedance_controller': {'robot': 'panda'}}})
    q, dq = np.array(p['q_d']), np.full(7, 2.0)          # fast: the damping asks for more than the limits
    dyn.update(q, dq)
    L = np.minimum(np.abs(dyn.nonlinear()) + 1.0, desc.tau_max)   # h fits, the rest of the law does not
    lim = tuple(L.tolist())
    law = make_law('task_observer', dyn, dict(p, torque_limits=lim))
    law.compute(LawInput(0.0, q, dq))
    assert law.saturated
    est = law.estimate.copy()
    tau = law.compute(LawInput(0.001, q, dq))
    np.testing.assert_array_equal(law.estimate, est)
    assert np.all(np.abs(tau) <= L * (1 + 1e-12))
    free = make_law('task_observer', dyn, dict(p, torque_limits=lim, law_bounds=False))
    free.compute(LawInput(0.0, q, dq))
    free.compute(LawInput(0.001, q, dq))
    assert np.abs(free.estimate - est).max() > 0          # without anti-windup it integrates


# ---------------------------------------------------------------- the pieces

def _priority_ref(h, tt, tn, L):
    """The definition by search: the largest β ∈ [0, 1] that fits (the β that fit form
    an interval: found by sampling, then bisection up to its end), else α by bisection."""
    def fits(v):
        return np.all(np.abs(v) <= L)
    if fits(h + tt + tn):
        return h + tt + tn
    betas = np.linspace(0.0, 1.0, 20001)
    ok = betas[np.all(np.abs(h + tt + betas[:, None] * tn) <= L, axis=1)]   # fits() of every sample at once
    if ok.size:
        lo, hi = float(ok.max()), 1.0
        for _ in range(200):
            m = 0.5 * (lo + hi)
            lo, hi = (m, hi) if fits(h + tt + m * tn) else (lo, m)
        return h + tt + lo * tn
    if not fits(h):
        return h
    lo, hi = 0.0, 1.0
    for _ in range(200):
        m = 0.5 * (lo + hi)
        lo, hi = (m, hi) if fits(h + m * tt) else (lo, m)
    return h + lo * tt


# torques [Nm]; below 1e-9 Nm a value is 0 (where a + β b rounds to a for every β, the
# exact interval and a floating-point search disagree about a torque of nothing)
vec = st.lists(st.floats(-100, 100).map(lambda v: 0.0 if abs(v) < 1e-9 else v), min_size=7, max_size=7).map(np.array)


@settings(derandomize=True, max_examples=300, deadline=None)
@given(vec, vec, vec, st.lists(st.floats(5, 90), min_size=7, max_size=7).map(np.array))
def test_priority_saturation_keeps_the_task_direction(h, tt, tn, L):
    h = h * 0.05
    out, level = priority_saturate(h, tt, tn, L)
    np.testing.assert_allclose(out, _priority_ref(h, tt, tn, L), rtol=1e-9, atol=1e-9)
    if np.all(np.abs(h) <= L):
        assert np.all(np.abs(out) <= L * (1 + 1e-12))
    if level < 1.0:                          # the task scaled as a whole: its direction kept
        np.testing.assert_allclose(out - h, level * tt, atol=1e-9)


@settings(derandomize=True, max_examples=200, deadline=None)
@given(st.lists(st.floats(-2, 2), min_size=3, max_size=3).map(np.array),
       st.lists(st.floats(-2, 2), min_size=3, max_size=3).map(np.array), st.floats(1e-3, 1.0))
def test_task_error_clip_matches_its_definition(r, x, e_max):
    G = np.zeros(5)
    n = kb.clip_task_error(G, r, x, e_max)
    e = r - x
    ref = e * min(1.0, e_max / np.linalg.norm(e)) if np.linalg.norm(e) > 0 else e
    np.testing.assert_allclose(G[:3] - x, ref, atol=1e-12)
    assert np.isclose(n, np.linalg.norm(e))


@settings(derandomize=True, max_examples=60, deadline=None)
@given(st.lists(st.floats(-0.3, 0.3), min_size=3, max_size=3).map(np.array), st.floats(0.1, 1.0),
       st.floats(0.2, 5.0))
def test_reference_filter_limits_speed_and_acceleration_and_arrives(goal, v_max, a_max):
    f = ReferenceFilter(v_max, a_max)
    f.reset(np.zeros(3))
    f.set_goal(goal)
    dt = 0.001
    rs = [f.r.copy()]
    f.step(0.0)
    for k in range(1, 12000):
        rs.append(f.step(k * dt).copy())
        if not f.active:
            break
    assert not f.active and np.array_equal(f.r, goal)
    rs = np.array(rs)
    v = np.diff(rs, axis=0) / dt
    assert np.linalg.norm(v, axis=1).max() <= v_max * (1 + 1e-9) + 1e-9
    a = np.diff(v[:-1], axis=0) / dt        # the last step snaps onto the goal
    assert len(a) == 0 or np.linalg.norm(a, axis=1).max() <= a_max * (1 + 1e-6)
    # no overshoot: the distance to the goal never grows
    dist = np.linalg.norm(rs - goal, axis=1)
    assert np.all(np.diff(dist) <= 1e-12)


def test_workspace_projection():
    ws = Workspace((0.0, 0.0, 0.3), 0.8, 0.05)
    y, why = ws.project([0.1, 0.2, 0.5])
    assert why == '' and np.array_equal(y, [0.1, 0.2, 0.5])
    y, why = ws.project([10.0, 0.0, 0.3])
    assert 'outside the workspace' in why and np.allclose(y, [0.8, 0.0, 0.3])
    y, why = ws.project([0.9, 0.0, -1.0])
    assert why and np.isclose(y[2], 0.05) and np.linalg.norm(y - ws.center) <= 0.8 + 1e-12


def test_watchdog_trips_on_speed_and_power():
    desc = load_robot('panda')
    w = Watchdog(desc.dq_max, 1.0, 100.0)
    assert w.check(np.zeros(7), np.full(7, 50.0)) == ''
    dq = np.zeros(7)
    dq[3] = desc.dq_max[3] * 1.01
    assert 'joint 4' in w.check(dq, None)
    assert 'power' in w.check(np.full(7, 0.5), np.full(7, 40.0))
    assert 'joint' in w.check(np.full(7, np.nan), None)


def test_watchdog_python_tick_gives_the_numpy_verdict():
    """`check`'s Python-float path answers exactly as its numpy form (`_check_numpy`) on
    seeded states: within and beyond the speed limits, non-finite speeds and torques, and
    powers at max_power to the last bits (where the path hands over to numpy)."""
    desc = load_robot('panda')
    w = Watchdog(desc.dq_max, 1.0, 100.0)
    lim = np.asarray(desc.dq_max, dtype=float)
    rng = np.random.default_rng(20261225)
    cases = []
    for _ in range(3000):
        dq = rng.uniform(-1.1, 1.1, 7) * lim
        tau = rng.normal(0.0, 30.0, 7)
        cases.append((dq, tau))
        cases.append((dq, None))
        p = float(np.abs(tau * dq).sum())
        if p > 0.0:   # scaled so that the power is max_power within a few ULP
            s = 100.0 / p * (1.0 + rng.integers(-4, 5) * 2.0 ** -52)
            cases.append((dq / 2.0, tau * 2.0 * s))
            cases.append((dq, tau * s))
    for bad in (np.nan, np.inf, -np.inf):
        dq = np.zeros(7)
        dq[2] = bad
        cases.append((dq, None))
        cases.append((np.full(7, 0.1), np.full(7, bad)))
    cases.append((lim.copy(), None))                     # at the limit: not beyond it
    cases.append((list(lim * 0.5), [1.0] * 7))           # not arrays: the numpy form alone
    n_power = 0
    for dq, tau in cases:
        why = w.check(dq, tau)
        assert why == w._check_numpy(dq, tau)
        n_power += 'power' in why
    assert 0 < n_power < len(cases)     # both verdicts of the power test were taken
    # max_power between a left-to-right sum of |τ_i q̇_i| and numpy's (another order from
    # 8 terms on: a 20-joint chain): the verdict is numpy's whichever side the Python sum
    # falls on.
    lim = np.linspace(1.0, 3.0, 20)
    split = 0
    for _ in range(2000):
        dq, tau = rng.uniform(-0.9, 0.9, 20) * lim, rng.normal(0.0, 30.0, 20)
        p_np = float(np.abs(tau * dq).sum())
        p_py = 0.0
        for a, b in zip(tau.tolist(), dq.tolist()):
            p_py += abs(a * b)
        if p_py != p_np:
            split += 1
            for m in (p_py, p_np, min(p_py, p_np)):
                wm = Watchdog(lim, 1.0, m)
                assert wm.check(dq, tau) == wm._check_numpy(dq, tau)
    assert split > 0


def test_law_switch_is_bumpless_and_starts_from_the_present_pose():
    """At the switch the command is the old law's; it blends into the new law's over
    law_blend_time; the new law's targets are the present pose (x_d, q_d not given)."""
    desc = load_robot('panda')
    dyn = Dynamics(desc)
    p = controller_params({'nodes': {'impedance_controller': {'robot': 'panda'}}})
    p.update(law_blend_time=0.1)
    q = np.array(p['q_d']) + 0.2
    dq = np.zeros(7)
    dyn.update(q, dq)
    host = LawHost(make_law, dyn, desc.tool_frame, 'gravity_compensation', p)
    x = LawInput(0.0, q, dq)
    g = host.blend(x, host.law.compute(x))
    host.switch('nullspace_impedance', p)
    x_now = dyn.frame_origin(dyn.frame_id(desc.tool_frame))
    np.testing.assert_array_equal(host.law.x_d, x_now)
    np.testing.assert_array_equal(host.law.q_d, q)
    taus = []
    for k in range(150):
        xin = LawInput(0.001 * (k + 1), q, dq)
        taus.append(host.blend(xin, host.law.compute(xin)))
    np.testing.assert_allclose(taus[0], g, atol=1e-12)          # the first tick: the old law's torque
    steps = np.abs(np.diff(np.array(taus), axis=0)).max()
    assert steps < 0.1 * np.abs(taus[-1] - g).max() + 1e-9 or np.abs(taus[-1] - g).max() < 1e-6
    assert not host.blending
    xin = LawInput(0.2, q, dq)
    np.testing.assert_array_equal(host.blend(xin, host.law.compute(xin)), host.law.compute(xin))


def test_robot_files_give_each_robot_its_own_targets_and_gains():
    pa, lw = robot_defaults('panda', 'impedance_controller'), robot_defaults('lwr4', 'impedance_controller')
    for k in ('x_d', 'q_d', 'K_p', 'K_v', 'K_d', 'B_d', 'P', 'K', 'workspace_center', 'workspace_radius'):
        assert k in pa and k in lw
    for k in ('x_d', 'q_d', 'K_p', 'K_v', 'K_d', 'B_d', 'P', 'K'):
        assert pa[k] != lw[k], k
    # the Panda's x_d is its tool at its q_d
    desc = load_robot('panda')
    dyn = Dynamics(desc)
    dyn.update(np.array(pa['q_d']), np.zeros(7))
    assert np.linalg.norm(dyn.frame_origin(dyn.frame_id(desc.tool_frame)) - np.array(pa['x_d'])) < 1e-4
    # torque_limits' rule is LimitParams'
    np.testing.assert_array_equal(torque_limits(desc.tau_max, {'torque_limits': [0.0, 50.0] + [100.0] * 5}),
                                  [87.0, 50.0, 87.0, 87.0, 12.0, 12.0, 12.0])

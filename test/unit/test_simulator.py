"""The simulator core against MuJoCo's own dynamics and against an independent
geometric computation (no ROS).

The key check is the external-torque sign convention: with friction off, the
velocity change over one semi-implicit Euler step must equal
dt · M(q)⁻¹ (τ + τ_ext − C q̇ − g), with M, C q̇ + g from Pinocchio (the controller's
model) and τ_ext the simulator's published ground truth. That one identity holds
only if τ_ext has the right sign, the right magnitude and the right point of
application, for every source: the ball's spring, the tool force, the head contact.
"""
from __future__ import annotations

import numpy as np
import pytest

from robot_impedance.model.dynamics import Dynamics
from robot_impedance.model.robots import collision_capsules
from robot_impedance.sim.scene import BallConfig, SceneConfig, load_scene
from robot_impedance.sim.simulator import CommandError, Simulator, sanitize_command

Q_SEED = np.array([np.pi / 4, -np.pi / 6, 0.0, -np.pi / 1.8, np.pi / 6, -np.pi / 4, 0.0])


def _one_step_scene(**kw):
    """The LWR4 scene with one physics step per control period, so a published
    state is exactly one semi-implicit Euler step after the previous one."""
    return load_scene('lwr4_gravity', control_period=0.001, **kw)


def _closest_on_segment(a, b, p):
    ab = b - a
    s = np.clip(np.dot(p - a, ab) / np.dot(ab, ab), 0.0, 1.0)
    return a + s * ab


def _link4_point(sim, dyn, q):
    """A point on link 4's capsule axis, its world position, and the capsule."""
    caps = [c for c in collision_capsules(sim.desc) if c.link == sim.desc.link_names[3]]
    assert caps, 'the LWR4 needs a capsule on link 4'
    cap = caps[0]
    dyn.update(q, np.zeros(7))
    mid_local = 0.5 * (cap.p0 + cap.p1)
    return cap, dyn.point_position(cap.link, mid_local), dyn


def _assert_dynamics_identity(sim, dyn, st_before, st_after, tau):
    dt = sim.scene.physics_dt
    dyn.update(st_before.q, st_before.dq)
    ddq_model = np.linalg.solve(dyn.mass(), tau + st_after.tau_ext - dyn.nonlinear())
    ddq_sim = (st_after.dq - st_before.dq) / dt
    scale = max(1.0, np.abs(ddq_sim).max())
    np.testing.assert_allclose(ddq_sim, ddq_model, atol=1e-6 * scale)


def test_scene_validation_refuses_what_it_cannot_honour():
    with pytest.raises(ValueError, match='unknown scene keys'):
        SceneConfig.from_dict({'robott': 'panda'})
    with pytest.raises(ValueError, match='multiple'):
        SceneConfig.from_dict({'physics_dt': 0.001, 'control_period': 0.0015})
    with pytest.raises(ValueError, match='unknown keys'):
        SceneConfig.from_dict({'ball': {'stiffnes': 3.0}})
    with pytest.raises(ValueError, match='friction'):
        SceneConfig.from_dict({'friction': {'viscose': 1.0}})
    with pytest.raises(FileNotFoundError, match='no scene'):
        load_scene('no_such_scene')


def test_ball_schedule_approach_hold_retreat():
    b = BallConfig(start=(0, 0, 0), direction=(2, 0, 0), speed=0.05, t_start=1.0, travel=0.1, hold=10.0)
    t1, t2, t3 = b.t_contact_phase
    assert (t1, t2, t3) == pytest.approx((3.0, 13.0, 15.0))
    assert b.position(0.5) == pytest.approx([0, 0, 0])
    assert b.position(2.0) == pytest.approx([0.05, 0, 0])
    assert b.position(8.0) == pytest.approx([0.1, 0, 0])
    assert b.position(14.0) == pytest.approx([0.05, 0, 0])
    assert b.position(20.0) == pytest.approx([0, 0, 0])


def test_commands_are_checked_and_clamped():
    tau_max = np.array([1.0, 2.0])
    with pytest.raises(CommandError):
        sanitize_command([np.nan, 0.0], tau_max)
    with pytest.raises(CommandError):
        sanitize_command([0.0, 0.0, 0.0], tau_max)
    tau, n = sanitize_command([5.0, -5.0], tau_max)
    assert tau.tolist() == [1.0, -2.0] and n == 2


@pytest.mark.parametrize('robot', ['panda', 'lwr4'])
def test_tool_force_is_external_torque_and_the_ft_reading(robot):
    force, torque = np.array([3.0, -2.0, 5.0]), np.array([0.1, 0.2, -0.3])
    sim = Simulator(SceneConfig.from_dict({'robot': robot, 'control_period': 0.001}))
    dyn = Dynamics(sim.desc)
    sim.set_tool_wrench(force, torque)
    before = sim.state()
    tau = sim.gravity(before.q)
    after = sim.step(tau)
    dyn.update(before.q, before.dq)
    J = dyn.frame_jacobian(sim.desc.tool_frame, 'pose')
    np.testing.assert_allclose(after.tau_ext, J.T @ np.concatenate([force, torque]), atol=1e-9)
    np.testing.assert_allclose(after.ee_force, force, atol=1e-12)
    np.testing.assert_allclose(after.ee_torque, torque, atol=1e-12)
    _assert_dynamics_identity(sim, dyn, before, after, tau)


def test_ball_is_a_1200_N_per_m_spring_on_the_link():
    """Place the ball so that it overlaps link 4's capsule by 1 cm: the force is
    k·δ along the line from the ball's centre to the capsule axis, and τ_ext is its
    Jacobian transpose at the contact point."""
    probe = Simulator(load_scene('lwr4_gravity'))
    dyn = Dynamics(probe.desc)
    cap, mid, _ = _link4_point(probe, dyn, Q_SEED)
    # Push direction: horizontal, perpendicular to the link's axis.
    a = dyn.point_position(cap.link, cap.p0)
    b = dyn.point_position(cap.link, cap.p1)
    axis = (b - a) / np.linalg.norm(b - a)
    n = np.cross(axis, [0.0, 0.0, 1.0])
    n /= np.linalg.norm(n)
    radius, depth, k = 0.06, 0.01, 1200.0
    centre = mid + n * (cap.radius + radius - depth)
    scene = _one_step_scene(ball={'radius': radius, 'stiffness': k, 'damping': 0.0,
                                  'start': centre.tolist(), 'speed': 1.0, 't_start': 100.0})
    sim = Simulator(scene)
    before = sim.state()
    tau = sim.gravity(before.q)
    after = sim.step(tau)
    # Independent geometry: closest point on the capsule's axis, surface point.
    on_axis = _closest_on_segment(a, b, centre)
    direction = (on_axis - centre) / np.linalg.norm(on_axis - centre)
    delta = cap.radius + radius - np.linalg.norm(on_axis - centre)
    assert delta == pytest.approx(depth, abs=1e-9)
    F = k * delta * direction
    contact = on_axis - cap.radius * direction
    dyn.update(before.q, before.dq)
    # The contact point lies on link 4 (or a link it carries): Jacobian of that point.
    J = dyn.point_jacobian(cap.link, _to_link(dyn, cap.link, contact))
    np.testing.assert_allclose(after.tau_ext, J.T @ F, rtol=1e-6, atol=1e-6)
    assert np.linalg.norm(after.tau_ext) > 1.0
    _assert_dynamics_identity(sim, dyn, before, after, tau)
    # The ball does not touch the tool: the F/T sensor reads nothing.
    assert np.abs(after.ee_force).max() == 0.0


def _to_link(dyn, link, p_world):
    p0 = dyn.point_position(link, np.zeros(3))
    ex = dyn.point_position(link, np.array([1.0, 0, 0])) - p0
    ey = dyn.point_position(link, np.array([0, 1.0, 0])) - p0
    ez = dyn.point_position(link, np.array([0, 0, 1.0])) - p0
    R = np.column_stack([ex, ey, ez])
    return R.T @ (p_world - p0)


def test_head_contact_is_external_torque_with_the_right_sign():
    """MuJoCo's contact with the head sphere, pressed into link 4: the published
    τ_ext satisfies the dynamics identity, and it pushes the link away from the head."""
    probe = Simulator(load_scene('lwr4_gravity'))
    dyn = Dynamics(probe.desc)
    cap, mid, _ = _link4_point(probe, dyn, Q_SEED)
    n = np.array([0.0, 0.0, 1.0])
    centre = mid + n * (cap.radius + 0.1 - 0.005)
    sim = Simulator(_one_step_scene(head={'radius': 0.1, 'position': centre.tolist()}))
    before = sim.state()
    tau = sim.gravity(before.q)
    after = sim.step(tau)
    assert np.linalg.norm(after.tau_ext) > 0.1, 'the head should touch link 4'
    _assert_dynamics_identity(sim, dyn, before, after, tau)
    # Power of the contact torque on a motion toward the head is negative (it resists).
    dyn.update(before.q, before.dq)
    J = dyn.point_jacobian(cap.link, 0.5 * (cap.p0 + cap.p1))
    toward = np.linalg.pinv(J) @ n
    assert after.tau_ext @ toward < 0


def test_set_head_moves_the_head_and_refuses_what_is_not_3_finite_values():
    sim = Simulator(load_scene('panda_seed2'))
    sim.set_head(np.array([0.4, -0.1, 0.7]))
    np.testing.assert_array_equal(sim.data.mocap_pos[sim._head_mocap], [0.4, -0.1, 0.7])
    for bad in ([np.nan, 0.0, 0.5], [0.0, np.inf, 0.5], [0.0, 0.0, -np.inf], [0.1, 0.2], [[0.1, 0.2, 0.3]]):
        with pytest.raises(ValueError, match='3 finite values'):
            sim.set_head(bad)
        np.testing.assert_array_equal(sim.data.mocap_pos[sim._head_mocap], [0.4, -0.1, 0.7])   # the last good one


def test_friction_is_in_the_simulated_arm_only():
    """Viscous friction: the dynamics identity is off by exactly −b q̇ (the arm's
    friction is not external torque); Coulomb friction holds a small imbalance."""
    b = np.full(7, 0.8)
    sim = Simulator(_one_step_scene(friction={'viscous': b.tolist()}))
    dyn = Dynamics(sim.desc)
    before = sim.state()
    tau = sim.gravity(before.q) + 2.0
    sim.step(tau)
    before = sim.state()
    after = sim.step(tau)
    assert np.abs(after.tau_ext).max() == 0.0
    dt = sim.scene.physics_dt
    dyn.update(before.q, before.dq)
    ddq_sim = (after.dq - before.dq) / dt
    # Semi-implicit Euler treats damping implicitly: M_eff = M + dt·B.
    M = dyn.mass() + dt * np.diag(b)
    ddq_model = np.linalg.solve(M, tau - dyn.nonlinear() - b * before.dq)
    np.testing.assert_allclose(ddq_sim, ddq_model, rtol=1e-6, atol=1e-6)

    coulomb = Simulator(load_scene('lwr4_gravity', friction={'coulomb': 3.0}))
    st0 = coulomb.state()
    for _ in range(200):
        st = coulomb.step(coulomb.gravity(coulomb.state().q) + 1.0)  # 1 Nm < 3 Nm of dry friction
    assert np.abs(st.q - st0.q).max() < 2e-3
    free = Simulator(load_scene('lwr4_gravity'))
    for _ in range(200):
        st = free.step(free.gravity(free.state().q) + 1.0)
    assert np.abs(st.q - st0.q).max() > 1e-3


def test_reset_keeps_time_moving_forward():
    sim = Simulator(load_scene('lwr4_gravity'))
    q0 = sim.state().q
    for _ in range(10):
        sim.step(np.zeros(7))
    t = sim.t_ns
    st = sim.reset(advance=True)
    assert st.t_ns == t + sim.control_dt_ns and np.array_equal(st.q, q0) and not st.dq.any()
    assert sim.step(np.zeros(7)).t_ns == t + 2 * sim.control_dt_ns


# ------------------------------------------------- fast paths against the formulas before

def _step_ref(sim, tau):
    """Simulator.step as it was before its short path: mj_step1, the scene forces,
    mj_step2 per physics step, on the simulator's own MjData (the same bookkeeping)."""
    import mujoco
    m, d, n = sim.model, sim.data, sim.n
    tau = np.asarray(tau, dtype=float)
    d.ctrl[:n] = tau
    for _ in range(sim.substeps):
        mujoco.mj_step1(m, d)
        ext, ee = sim._scene_forces() if sim._scene_active or sim._tool_wrench_on else (None, None)
        if ext is not None:
            sim._qfrc_applied[:] = ext
            sim._applied = True
        elif sim._applied:
            sim._qfrc_applied[:] = 0.0
            sim._applied = False
        mujoco.mj_step2(m, d)
        tau_ext = sim._zeros_n if ext is None else ext[:n]
        raw = sim._zeros_6 if ee is None else ee
        if d.ncon > 0:
            tau_ext = tau_ext + sim._contact_torque()
            raw = raw + sim._contact_wrench_on_tool(sim._p_tool)
        sim._tau_ext = tau_ext
        sim._ee = raw if sim._a_ft == 0.0 else sim._a_ft * sim._ee + (1.0 - sim._a_ft) * raw
        sim.t_ns += sim.physics_dt_ns
        if sim.scene.ball is not None:
            sim._place_ball()
    sim._tau = tau.copy()
    return sim.state()


@pytest.mark.parametrize('ft_filter_hz', [0.0, 50.0])
def test_short_step_path_is_the_two_halves(ft_filter_hz):
    """One mj_step per period when no scene force is written (head contact, a tool
    wrench set and cleared, the F/T filter on or off): the same states, bit for bit,
    as mj_step1 + mj_step2; read_state and wrench give the state's numbers."""
    probe = Simulator(load_scene('lwr4_gravity'))
    cap, mid, _ = _link4_point(probe, Dynamics(probe.desc), Q_SEED)
    centre = mid + np.array([0.0, 0.0, 1.0]) * (cap.radius + 0.1 - 0.005)
    scene = _one_step_scene(head={'radius': 0.1, 'position': centre.tolist()}, ft_filter_hz=ft_filter_hz)
    a, b = Simulator(scene), Simulator(scene)
    assert a._plain
    rng = np.random.default_rng(7)
    contacts = 0
    q, dq, tau, ext = (np.empty(7) for _ in range(4))
    for k in range(400):
        if k == 100:
            for s in (a, b):
                s.set_tool_wrench([0.0, 0.0, -4.0], [0.0, 0.2, 0.0])
        if k == 150:
            for s in (a, b):
                s.set_tool_wrench([0.0, 0.0, 0.0])
        cmd = a.gravity(a.data.qpos[:7]) + rng.normal(0, 1.0, 7)
        got, want = a.step(cmd), _step_ref(b, cmd)
        contacts += a.data.ncon > 0
        for f in ('t_ns', 'q', 'dq', 'tau', 'tau_ext', 'ee_force', 'ee_torque'):
            assert np.array_equal(getattr(got, f), getattr(want, f)), (k, f)
        assert a.read_state(q, dq, tau, ext) == got.t_ns
        assert np.array_equal(q, got.q) and np.array_equal(dq, got.dq)
        assert np.array_equal(tau, got.tau) and np.array_equal(ext, got.tau_ext)
        assert np.array_equal(a.wrench(), np.concatenate([got.ee_force, got.ee_torque]))
    assert contacts > 50


def test_ball_phase_ends_are_the_formula():
    ball = BallConfig(speed=0.03, travel=0.07, t_start=0.4, hold=2.5)
    t1 = ball.t_start + ball.travel / ball.speed
    t2 = t1 + ball.hold
    assert ball.t_contact_phase == (t1, t2, t2 + ball.travel / ball.speed)


def _closed_loop_ref(scene, law, params, observer_gain, duration):
    """robot_impedance.experiments.closed_loop.run_closed_loop as it was before its rows were
    preallocated: a SimState per tick, rows appended, the observer on a Dynamics of
    its own (as the node has it)."""
    from robot_impedance.control.command_limits import CommandLimiter
    from robot_impedance.control.laws import LawInput, make_law
    from robot_impedance.nodes.observer_node import NOMINAL_DT, PARAMS as OBS_PARAMS
    from robot_impedance.control.observers import MomentumObserver
    sim = Simulator(scene)
    dyn = Dynamics(sim.desc)
    d = {s.name: s.default for s in OBS_PARAMS}
    obs = MomentumObserver(Dynamics(sim.desc), observer_gain, NOMINAL_DT, max_dt=d['max_dt'],
                           max_residual=d['max_residual'])
    ctl = make_law(law, dyn, params)
    limiter = CommandLimiter.from_params(sim.desc.tau_max, params)
    t_end = int(round(duration * 1e9))
    rows = {k: [] for k in ('t', 'q', 'dq', 'tau_applied', 'tau_cmd', 'tau_ext', 'x', 'r')}
    st = sim.state()
    while True:
        t = st.t_ns * 1e-9
        r = obs.update(t, st.q, st.dq, st.tau)
        dyn.update(st.q, st.dq)
        tau = ctl.compute(LawInput(t, st.q, st.dq, r if ctl.needs_external_torque else None, None, None))
        tau = limiter(st.t_ns, tau, dyn)
        for k, v in (('t', t), ('q', st.q), ('dq', st.dq), ('tau_applied', st.tau), ('tau_cmd', tau),
                     ('tau_ext', st.tau_ext), ('x', dyn.frame_pose(sim.desc.tool_frame)[0]), ('r', r)):
            rows[k].append(v)
        if st.t_ns >= t_end:
            break
        st = sim.step(sanitize_command(tau, sim.tau_max)[0])
    return {k: np.array(v) for k, v in rows.items()}


@pytest.mark.parametrize('law', ['gravity_compensation', 'momentum_observer'])
def test_closed_loop_rows_are_the_loop_before(law):
    """The in-process loop (preallocated rows, the state read into them, one Dynamics
    shared with the observer) gives the loop before's trace bit for bit, with the
    ball in contact and the start-up ramp in the window."""
    from dataclasses import replace

    from robot_impedance.experiments.closed_loop import run_closed_loop
    from robot_impedance.nodes.controller_node import PARAMS
    scene = load_scene('lwr4_ball', control_period=0.001)
    scene = replace(scene, ball=replace(scene.ball, t_start=0.0, speed=0.3))   # contact within 0.6 s
    p = {s.name: s.default for s in PARAMS}
    p.update(robot='lwr4', law=law, x_d=[-0.2419599, -0.1333099, 0.9678944], observer_timeout=10.0)
    tr = run_closed_loop(scene, law, p, observer_gain=8.0, duration=0.6)
    ref = _closed_loop_ref(scene, law, p, 8.0, 0.6)
    assert len(tr.t) == 601
    for k, v in ref.items():
        assert np.array_equal(getattr(tr, k), v), k
        assert getattr(tr, k).dtype == v.dtype and getattr(tr, k).shape == v.shape, k
    assert tr.tau_hat is None
    assert np.abs(tr.tau_ext).max() > 1.0, 'the ball should push the arm'


def test_sim_state_is_the_frozen_dataclass_it_was():
    """SimState's own __init__ (the instance dict written directly) gives what the
    generated one did: the fields in order, by position or keyword, frozen, replace."""
    import dataclasses

    from robot_impedance.sim.simulator import SimState
    names = [f.name for f in dataclasses.fields(SimState)]
    assert names == ['t_ns', 'q', 'dq', 'tau', 'tau_ext', 'ee_force', 'ee_torque']
    values = [7] + [np.full(7, float(k)) for k in range(4)] + [np.ones(3), np.zeros(3)]
    for st in (SimState(*values), SimState(**dict(zip(names, values)))):
        for name, v in zip(names, values):
            assert getattr(st, name) is v
        with pytest.raises(dataclasses.FrozenInstanceError):
            st.q = None
        assert dataclasses.replace(st, t_ns=8).t_ns == 8 and dataclasses.replace(st, t_ns=8).q is values[1]
    with pytest.raises(TypeError):
        SimState(*values[:-1])


def test_a_state_mujoco_flags_as_unstable_is_refused_and_reported():
    """A tool wrench of 1e30 N (no limit given) makes MuJoCo flag the state and reset
    to q = 0; the simulator refuses that state: the last good configuration at rest,
    counted with the reason. A limited wrench of that size is refused outright."""
    sim = Simulator(load_scene('lwr4_gravity'))
    g = sim.gravity(sim.state().q)
    for _ in range(3):
        sim.step(g)
    q_good = sim.state().q
    with pytest.raises(ValueError, match='beyond the limits'):
        sim.set_tool_wrench([1e30, 0.0, 0.0], max_force=200.0)
    sim.set_tool_wrench([1e30, 0.0, 0.0])
    st = sim.step(g)
    assert sim.unstable == 1 and 'unstable' in sim.unstable_reason
    np.testing.assert_array_equal(st.q, q_good)
    assert not st.dq.any() and not np.array_equal(st.q, np.zeros(7))
    # the physics goes on from there
    st = sim.step(sim.gravity(st.q))
    assert sim.unstable == 1 and np.all(np.isfinite(st.q)) and np.abs(st.q - q_good).max() < 1e-3


# ---------------------------------------------------------------- the real loop's limits (issue 16 item 4)
def test_elastic_joints_deflect_by_tau_over_K_in_a_static_hold():
    """Two-mass joints: the arm held by τ = g(q) stays put, and the motor–link
    deflection is the joint torque over the stiffness, θ − q = g(q) / K; a torque
    step makes the link ring (the spring is really there: not the rigid answer)."""
    sc = load_scene('lwr4_gravity', joint_elasticity=True)
    sim = Simulator(sc)
    K = np.asarray(sc.joint_elasticity.stiffness)
    st = sim.state()
    g = sim.gravity(st.q)
    assert np.abs(g).max() > 5.0                       # a real load on the shoulder
    for _ in range(500):                               # 1 s
        st = sim.step(sim.gravity(st.q))
    np.testing.assert_allclose(sim.motor_position - st.q, sim.gravity(st.q) / K, rtol=1e-3, atol=1e-7)
    assert np.abs(st.q - np.asarray(sc.initial_q)).max() < 1e-4
    rigid = Simulator(load_scene('lwr4_gravity'))
    a, b = sim.state(), rigid.state()
    step = np.zeros(7)
    step[6] = 0.5
    for _ in range(10):
        a, b = sim.step(sim.gravity(a.q) + step), rigid.step(rigid.gravity(b.q) + step)
    assert abs(a.q[6] - b.q[6]) > 1e-5                 # the spring delays the link


def test_torque_loop_lag_has_its_time_constant():
    """torque_bandwidth_hz: the motor torque follows a command step as a first-order
    lag, 63 % after 1 / (2π f_c)."""
    f = 20.0
    sim = Simulator(load_scene('lwr4_gravity', control_period=0.001, torque_bandwidth_hz=f))
    st = sim.state()
    g = sim.gravity(st.q)
    sim.step(g)                                        # the first command acts at once
    step = np.zeros(7)
    step[0] = 10.0
    tc = 1.0 / (2 * np.pi * f)
    n = int(round(tc / 0.001))
    for _ in range(n):
        sim.step(g + step)
    frac = (sim.motor_torque[0] - g[0]) / 10.0
    assert frac == pytest.approx(1 - np.exp(-n * 0.001 / tc), abs=1e-9)
    assert frac == pytest.approx(0.632, abs=0.02)


def test_ft_sensor_noise_std_after_its_filter():
    """ft_noise_force σ per physics step through the first-order filter a: the reading's
    std is σ √((1 − a) / (1 + a)); seeded (two sensors, the same numbers)."""
    sig, fc = 0.5, 20.0
    sc = load_scene('lwr4_gravity', control_period=0.001, ft_filter_hz=fc, ft_noise_force=sig, ft_noise_seed=3)
    w = []
    for sim in (Simulator(sc), Simulator(sc)):
        q0 = sim.state().q
        out = []
        for _ in range(6000):
            st = sim.step(sim.gravity(q0))
            out.append(st.ee_force)
        w.append(np.array(out))
    np.testing.assert_array_equal(w[0], w[1])
    a = np.exp(-2 * np.pi * fc * 0.001)
    assert np.std(w[0][500:], axis=0) == pytest.approx(np.full(3, sig * np.sqrt((1 - a) / (1 + a))), rel=0.08)

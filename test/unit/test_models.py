"""Robot models: Pinocchio (the controller's model) against MuJoCo (the simulated arm).

Both are built from the same processed URDF (robot_impedance.model.robots), so with zero
damping, friction and armature in MuJoCo they must agree to round-off. MuJoCo is the
ground truth here: mass matrix (mj_fullM), bias forces (qfrc_bias), site pose,
Jacobians (mj_jacSite, mj_jac) and Jacobian derivatives (mj_jacDot).

Error measure (stated once, used everywhere):
    rel_err(a, b) = ||a - b|| / max(||b||, FLOOR),  FLOOR = 1e-9,
with Frobenius/2-norms over the whole vector or matrix, b the reference. Pass: ≤ 1e-6.

Seeded: 100 random states per robot, q ~ U(q_lower, q_upper), dq ~ U(-1, 1) rad/s.
Run:  PYTHONPATH=/work/main .venv/bin/python -m pytest -q test/unit/test_models.py
      PYTHONPATH=/work/main .venv/bin/python test/unit/test_models.py   (prints the figures)
"""

from __future__ import annotations

import math
import xml.etree.ElementTree as ET

import mujoco
import numpy as np
import pytest

from robot_impedance.model.dynamics import Dynamics
from robot_impedance.model.robots import (
    ROBOT_NAMES,
    build_mjspec,
    build_pinocchio,
    collision_capsules,
    load_robot,
)

TOL = 1e-6
FLOOR = 1e-9
N_STATES = 100
SEED = 20240611
FD_STEP = 1e-6  # central differences along dq: truncation ~h², round-off ~eps/h

# The seed's configuration and targets (data sheet check, /work/shared/robots/kuka_lwr4.md).
Q_D = np.array([math.pi / 4, -math.pi / 6, 0.0, -math.pi / 1.8, math.pi / 6, -math.pi / 4, 0.0])
FLANGE_AT_Q_D = np.array([-0.1623, -0.1233, 0.8540])
X_D = np.array([-0.242, -0.133, 0.968])


def rel_err(a, b) -> float:
    a = np.asarray(a, dtype=float)
    b = np.asarray(b, dtype=float)
    return float(np.linalg.norm(a - b) / max(np.linalg.norm(b), FLOOR))


# ----------------------------------------------------------------------- fixtures


class Robot:
    """One robot: description, Pinocchio dynamics, compiled MuJoCo model and data."""

    def __init__(self, name: str) -> None:
        self.desc = load_robot(name)
        self.dyn = Dynamics(self.desc)
        self.m = build_mjspec(self.desc).compile()
        self.d = mujoco.MjData(self.m)
        self.site = mujoco.mj_name2id(self.m, mujoco.mjtObj.mjOBJ_SITE, "tool")
        self.nv = self.m.nv

    def mj_forward(self, q, dq) -> None:
        self.d.qpos[:] = q
        self.d.qvel[:] = dq
        self.d.qacc[:] = 0.0
        mujoco.mj_forward(self.m, self.d)


@pytest.fixture(scope="module", params=ROBOT_NAMES)
def robot(request) -> Robot:
    return Robot(request.param)


def random_states(desc, n=N_STATES, seed=SEED):
    rng = np.random.default_rng(seed)
    for _ in range(n):
        yield rng.uniform(desc.q_lower, desc.q_upper), rng.uniform(-1.0, 1.0, desc.nq), rng


def agreement(r: Robot) -> dict[str, float]:
    """Max relative error of each quantity over the seeded states (Pinocchio vs MuJoCo)."""
    err: dict[str, float] = {}

    def record(key: str, value: float) -> None:
        err[key] = max(err.get(key, 0.0), value)

    dyn, m, d, nv = r.dyn, r.m, r.d, r.nv
    M_mj = np.zeros((nv, nv))
    jacp = np.zeros((3, nv))
    jacr = np.zeros((3, nv))
    jdp = np.zeros((3, nv))
    jdr = np.zeros((3, nv))
    links = r.desc.link_names
    for q, dq, rng in random_states(r.desc):
        # --- at rest: gravity
        r.mj_forward(q, np.zeros(nv))
        dyn.update(q, np.zeros(nv))
        record("g vs qfrc_bias(dq=0)", rel_err(dyn.gravity(), d.qfrc_bias))

        # --- moving
        r.mj_forward(q, dq)
        dyn.update(q, dq)
        mujoco.mj_fullM(m, d, M_mj)
        record("M vs mj_fullM", rel_err(dyn.mass(), M_mj))
        record("C dq + g vs qfrc_bias", rel_err(dyn.nonlinear(), d.qfrc_bias))

        p, R = dyn.frame_pose(r.desc.tool_frame)
        record("tool position vs site_xpos", rel_err(p, d.site_xpos[r.site]))
        record("tool rotation vs site_xmat", rel_err(R, d.site_xmat[r.site].reshape(3, 3)))

        mujoco.mj_jacSite(m, d, jacp, jacr, r.site)
        record("J tool position vs mj_jacSite", rel_err(dyn.frame_jacobian("tool", "position"), jacp))
        record("J tool pose vs mj_jacSite", rel_err(dyn.frame_jacobian("tool", "pose"), np.vstack((jacp, jacr))))

        body = m.site_bodyid[r.site]
        mujoco.mj_jacDot(m, d, jdp, jdr, d.site_xpos[r.site], body)
        jdq_mj = np.concatenate((jdp @ dq, jdr @ dq))
        record("Jdot dq tool pose vs mj_jacDot", rel_err(dyn.frame_jdot_qdot("tool", "pose"), jdq_mj))
        record("Jdot dq tool position vs mj_jacDot", rel_err(dyn.frame_jdot_qdot("tool", "position"), jdp @ dq))

        # A random point on a random moving link (within ±0.2 m of its frame).
        link = links[rng.integers(len(links))]
        pt = rng.uniform(-0.2, 0.2, 3)
        bid = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, link)
        p_mj = d.xpos[bid] + d.xmat[bid].reshape(3, 3) @ pt
        record("link point position vs xpos/xmat", rel_err(dyn.point_position(link, pt), p_mj))
        mujoco.mj_jac(m, d, jacp, jacr, p_mj, bid)
        record("link point J vs mj_jac", rel_err(dyn.point_jacobian(link, pt), jacp))

        # --- Pinocchio against itself: C, passivity, J̇q̇ by finite differences.
        C = dyn.coriolis_matrix()
        nle, g = dyn.nonlinear(), dyn.gravity()
        record("C(q,dq) dq vs nle - g", rel_err(C @ dq, nle - g))
        h = FD_STEP
        Mdot = (dyn.mass_matrix(q + h * dq) - dyn.mass_matrix(q - h * dq)) / (2 * h)
        N = Mdot - 2 * C
        record("Mdot - 2C skew (||N+N^T||/||N||)", rel_err(-N.T, N))  # = ||N + Nᵀ|| / ||N||
        Jt = dyn.frame_jacobian("tool", "pose")
        jdq = dyn.frame_jdot_qdot("tool", "pose")
        dyn.update(q + h * dq, dq)
        Jp = dyn.frame_jacobian("tool", "pose")
        dyn.update(q - h * dq, dq)
        Jm = dyn.frame_jacobian("tool", "pose")
        record("Jdot dq tool vs finite difference", rel_err(jdq, (Jp - Jm) / (2 * h) @ dq))
        assert Jt.shape == (6, nv)
    return err


_AGREEMENT: dict[str, dict[str, float]] = {}


@pytest.fixture(scope="module")
def errors(robot) -> dict[str, float]:
    if robot.desc.name not in _AGREEMENT:
        _AGREEMENT[robot.desc.name] = agreement(robot)
    return _AGREEMENT[robot.desc.name]


# -------------------------------------------------- Pinocchio vs MuJoCo, seeded


QUANTITIES = [
    "M vs mj_fullM",
    "g vs qfrc_bias(dq=0)",
    "C dq + g vs qfrc_bias",
    "tool position vs site_xpos",
    "tool rotation vs site_xmat",
    "J tool position vs mj_jacSite",
    "J tool pose vs mj_jacSite",
    "link point position vs xpos/xmat",
    "link point J vs mj_jac",
    "Jdot dq tool position vs mj_jacDot",
    "Jdot dq tool pose vs mj_jacDot",
    "Jdot dq tool vs finite difference",
    "C(q,dq) dq vs nle - g",
    "Mdot - 2C skew (||N+N^T||/||N||)",
]


@pytest.mark.parametrize("quantity", QUANTITIES)
def test_pinocchio_matches_mujoco(errors, quantity):
    assert errors[quantity] <= TOL, f"{quantity}: max relative error {errors[quantity]:.3e} > {TOL}"


def test_mass_matrix_symmetric_positive_definite_and_read_only(robot):
    for q, dq, _ in random_states(robot.desc, n=10):
        robot.dyn.update(q, dq)
        M = robot.dyn.mass()
        assert np.array_equal(M, M.T)
        assert np.linalg.eigvalsh(M).min() > 0
        assert not M.flags.writeable
        np.testing.assert_allclose(robot.dyn.mass_inverse() @ M, np.eye(7), atol=1e-9)
        np.testing.assert_allclose(robot.dyn.mass_matrix(q), M, rtol=0, atol=1e-12)
        np.testing.assert_allclose(robot.dyn.gravity_torque(q), robot.dyn.gravity(), rtol=0, atol=1e-12)
        np.testing.assert_allclose(robot.dyn.nonlinear_effects(q, dq), robot.dyn.nonlinear(), rtol=0, atol=1e-12)


def test_batched_points_match_single_points_and_mujoco(robot):
    rng = np.random.default_rng(SEED + 3)
    m, d = robot.m, robot.d
    jacp = np.zeros((3, m.nv))
    for q, dq, _ in random_states(robot.desc, n=10, seed=SEED + 4):
        robot.dyn.update(q, dq)
        robot.mj_forward(q, dq)
        for link in robot.desc.link_names + (robot.desc.tool_frame,):
            P = rng.uniform(-0.2, 0.2, (5, 3))
            Js = robot.dyn.point_jacobians(link, P)
            ps = robot.dyn.point_positions(link, P)
            assert Js.shape == (5, 3, 7) and ps.shape == (5, 3)
            bid = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, link)
            for k in range(5):
                assert rel_err(Js[k], robot.dyn.point_jacobian(link, P[k])) <= 1e-12
                assert rel_err(ps[k], robot.dyn.point_position(link, P[k])) <= 1e-12
                mujoco.mj_jac(m, d, jacp, None, ps[k], bid)
                assert rel_err(Js[k], jacp) <= TOL
    with pytest.raises(ValueError, match="points_in_link"):
        robot.dyn.point_jacobians(robot.desc.link_names[0], np.zeros(3))


def test_comparison_sees_simulated_arm_only_terms(robot):
    """Negative control: MuJoCo's armature shows up in M, exactly as diag(armature)."""
    armature = np.linspace(0.1, 0.7, 7)
    m = build_mjspec(robot.desc, armature=armature).compile()
    d = mujoco.MjData(m)
    q = robot.desc.q_home
    d.qpos[:] = q
    mujoco.mj_forward(m, d)
    M = np.zeros((7, 7))
    mujoco.mj_fullM(m, d, M)
    robot.dyn.update(q, np.zeros(7))
    assert rel_err(robot.dyn.mass(), M) > 1e-3
    assert rel_err(robot.dyn.mass() + np.diag(armature), M) <= TOL


def test_external_torque_sign_convention(robot):
    """M q̈ + C q̇ + g = τ + Jᵀ F: MuJoCo with a force F applied at a link point agrees."""
    rng = np.random.default_rng(SEED + 1)
    m, d = robot.m, robot.d
    link = robot.desc.link_names[3]
    bid = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, link)
    pt = np.array([0.05, 0.0, 0.1])
    for q, dq, _ in random_states(robot.desc, n=5, seed=SEED + 2):
        tau = rng.uniform(-5, 5, 7)
        F = rng.uniform(-20, 20, 3)
        robot.dyn.update(q, dq)
        p = robot.dyn.point_position(link, pt)
        tau_ext = robot.dyn.point_jacobian(link, pt).T @ F
        ddq = np.linalg.solve(robot.dyn.mass(), tau + tau_ext - robot.dyn.nonlinear())
        d.qpos[:], d.qvel[:], d.ctrl[:] = q, dq, tau
        d.xfrc_applied[:] = 0.0
        qfrc = np.zeros(m.nv)
        mujoco.mj_forward(m, d)  # kinematics for mj_applyFT
        mujoco.mj_applyFT(m, d, F, np.zeros(3), p, bid, qfrc)
        d.qfrc_applied[:] = qfrc
        mujoco.mj_forward(m, d)
        assert rel_err(qfrc, tau_ext) <= TOL
        assert rel_err(ddq, d.qacc) <= TOL
    d.qfrc_applied[:] = 0.0
    d.ctrl[:] = 0.0


# ------------------------------------------------------- names, order, limits


def test_joint_order_and_names_match(robot):
    m, desc = robot.m, robot.desc
    pin_model = build_pinocchio(desc)
    mj_joints = tuple(m.joint(i).name for i in range(m.njnt))
    assert mj_joints == desc.joint_names == tuple(pin_model.names[1:]) == robot.dyn.joint_names
    assert list(m.jnt_qposadr) == list(range(7)) and list(m.jnt_dofadr) == list(range(7))
    assert tuple(m.actuator(i).name for i in range(m.nu)) == desc.joint_names
    assert list(m.actuator_trnid[:, 0]) == list(range(7))
    assert len(desc.link_names) == 7 and robot.dyn.nq == 7
    for i, link in enumerate(desc.link_names):
        bid = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, link)
        assert m.jnt_bodyid[i] == bid, f"joint {desc.joint_names[i]} does not carry {link}"


def test_limits_round_trip_into_mujoco(robot):
    m, desc = robot.m, robot.desc
    assert np.all(m.jnt_limited == 1)
    np.testing.assert_array_equal(m.jnt_range[:, 0], desc.q_lower)
    np.testing.assert_array_equal(m.jnt_range[:, 1], desc.q_upper)
    assert np.all(m.actuator_ctrllimited == 1)
    np.testing.assert_array_equal(m.actuator_ctrlrange[:, 0], -desc.tau_max)
    np.testing.assert_array_equal(m.actuator_ctrlrange[:, 1], desc.tau_max)
    np.testing.assert_array_equal(m.actuator_gear[:, 0], np.ones(7))
    assert np.all(m.actuator_gaintype == mujoco.mjtGain.mjGAIN_FIXED)
    assert np.all(m.actuator_biastype == mujoco.mjtBias.mjBIAS_NONE)
    assert np.all(desc.q_lower < desc.q_home) and np.all(desc.q_home < desc.q_upper)
    np.testing.assert_array_equal(m.dof_damping, 0.0)
    np.testing.assert_array_equal(m.dof_frictionloss, 0.0)
    # The drive inertia is part of the shared rigid-body model: both have it.
    np.testing.assert_array_equal(m.dof_armature, desc.armature)
    np.testing.assert_allclose(m.opt.gravity, [0, 0, -9.81])
    pin_model = robot.dyn.model  # the controller's model has no friction of any kind
    for arr in (pin_model.damping, pin_model.friction):
        np.testing.assert_array_equal(arr, 0.0)
    np.testing.assert_array_equal(pin_model.armature, desc.armature)
    assert not desc.q_lower.flags.writeable


def test_published_limits():
    panda = load_robot("panda")
    np.testing.assert_array_equal(panda.tau_max, [87, 87, 87, 87, 12, 12, 12])
    lwr = load_robot("lwr4")
    np.testing.assert_array_equal(lwr.tau_max, [176, 176, 100, 100, 100, 38, 38])
    np.testing.assert_allclose(np.rad2deg(lwr.q_upper), [170, 120, 170, 120, 170, 120, 170])
    np.testing.assert_allclose(np.rad2deg(lwr.q_lower), [-170, -120, -170, -120, -170, -120, -170])
    np.testing.assert_allclose(np.rad2deg(lwr.dq_max), [110, 110, 128, 128, 204, 184, 184])
    np.testing.assert_allclose(lwr.q_home, Q_D)


def desc_armature(robot):
    return np.asarray(robot.desc.armature)


def test_lwr4_drive_inertia_comes_from_the_urdf():
    desc = load_robot("lwr4")
    assert np.all(desc.armature > 0) and desc.armature.shape == (7,)
    np.testing.assert_array_equal(load_robot("panda").armature, 0.0)


def test_simulated_arm_friction_goes_into_mujoco_only(robot):
    damping = np.linspace(0.5, 2.0, 7)
    friction = np.linspace(0.1, 0.7, 7)
    armature = np.linspace(0.01, 0.07, 7)
    m = build_mjspec(robot.desc, damping=damping, frictionloss=friction, armature=armature).compile()
    np.testing.assert_array_equal(m.dof_damping, damping)
    np.testing.assert_array_equal(m.dof_frictionloss, friction)
    np.testing.assert_array_equal(m.dof_armature, desc_armature(robot) + armature)
    with pytest.raises(ValueError, match="damping"):
        build_mjspec(robot.desc, damping=np.ones(6))
    with pytest.raises(ValueError, match="frictionloss"):
        build_mjspec(robot.desc, frictionloss=np.full(7, np.nan))


# ------------------------------------------------------------- LWR4 data sheet


def test_lwr4_seed_pose():
    desc = load_robot("lwr4")
    dyn = Dynamics(desc)
    dyn.update(Q_D, np.zeros(7))
    flange, _ = dyn.frame_pose("lwr4_link7")
    tool, R_tool = dyn.frame_pose("tool")
    assert np.linalg.norm(flange - FLANGE_AT_Q_D) < 1e-3, flange
    assert np.linalg.norm(tool - X_D) < 1e-3, tool
    # The tool point is 0.1393 m beyond the flange along the A7 axis.
    np.testing.assert_allclose(tool - flange, 0.1393 * R_tool[:, 2], atol=1e-12)
    # MuJoCo's tool site agrees at this pose as well.
    r = Robot("lwr4")
    r.mj_forward(Q_D, np.zeros(7))
    np.testing.assert_allclose(r.d.site_xpos[r.site], tool, atol=1e-12)


def test_lwr4_mass_budget():
    pin_model = build_pinocchio(load_robot("lwr4"))
    arm = sum(pin_model.inertias[i].mass for i in range(1, pin_model.njoints))
    # 12.41 kg moving links (data sheet) + 0.25 kg tool; base 1.21 kg is fixed.
    expected = 2.3034 * 4 + 1.6006 + 1.4930 + 0.1087 + 0.25
    assert arm == pytest.approx(expected, abs=1e-9)
    m = build_mjspec(load_robot("lwr4")).compile()
    assert m.body_subtreemass[m.body("lwr4_link1").id] == pytest.approx(expected, abs=1e-9)


def test_ball_near_fourth_joint_touches_arm_and_arm_does_not_self_collide():
    desc = load_robot("lwr4")
    spec = build_mjspec(desc)
    # Ball (scene convention: contype=0, conaffinity=1) just touching the arm at A4.
    r = Robot("lwr4")
    r.mj_forward(desc.q_home, np.zeros(7))
    a4 = r.d.xanchor[3]
    assert r.d.ncon == 0, "the robot must not collide with itself"
    side = np.cross(r.d.xaxis[3], [0.0, 0.0, 1.0])
    side /= np.linalg.norm(side)
    ball = spec.worldbody.add_body(name="ball", pos=a4 + side * (0.07 + 0.05 - 0.005))
    ball.add_geom(type=mujoco.mjtGeom.mjGEOM_SPHERE, size=[0.05, 0, 0], contype=0, conaffinity=1)
    m = spec.compile()
    d = mujoco.MjData(m)
    d.qpos[:] = desc.q_home
    mujoco.mj_forward(m, d)
    assert d.ncon >= 1
    touched = {m.body(m.geom_bodyid[d.contact[i].geom[k]]).name for i in range(d.ncon) for k in range(2)}
    assert touched & {"lwr4_link3", "lwr4_link4"}


def test_capsules_match_mujoco_geoms():
    desc = load_robot("lwr4")
    r = Robot("lwr4")
    caps = collision_capsules(desc)
    assert {c.link for c in caps} >= set(desc.link_names)
    for c in caps:
        gid = [g for g in range(r.m.ngeom) if r.m.geom_bodyid[g] == r.m.body(c.link).id
               and r.m.geom_type[g] == mujoco.mjtGeom.mjGEOM_CAPSULE]
        assert gid, c.link
        g = gid[0]
        assert r.m.geom_size[g][0] == pytest.approx(c.radius)
        assert r.m.geom_size[g][1] == pytest.approx(0.5 * np.linalg.norm(c.p1 - c.p0))
        np.testing.assert_allclose(r.m.geom_pos[g], 0.5 * (c.p0 + c.p1), atol=1e-12)
    for c in caps:
        if c.link in desc.link_names:
            assert 0.03 <= c.radius <= 0.07
    assert collision_capsules(load_robot("panda")) == ()


# ------------------------------------------------------------ physical inertias


def _urdf_inertias(urdf: str):
    for link in ET.fromstring(urdf).findall("link"):
        inertial = link.find("inertial")
        if inertial is None:
            continue
        a = {k: float(v) for k, v in inertial.find("inertia").attrib.items()}
        yield link.get("name"), float(inertial.find("mass").get("value")), np.array(
            [[a["ixx"], a["ixy"], a["ixz"]], [a["ixy"], a["iyy"], a["iyz"]], [a["ixz"], a["iyz"], a["izz"]]]
        )


def _assert_physical(name: str, I: np.ndarray) -> None:
    e = np.linalg.eigvalsh(I)
    assert e[0] > 0, f"{name}: inertia not positive definite, eigenvalues {e}"
    assert e[0] + e[1] >= e[2] * (1 - 1e-12), f"{name}: triangle inequality violated {e}"


@pytest.mark.parametrize("name", ROBOT_NAMES)
def test_link_inertias_are_physical(name):
    desc = load_robot(name)
    for link, mass, I in _urdf_inertias(desc.urdf):
        assert mass > 0, link
        _assert_physical(f"{name} URDF {link}", I)
        if name == "lwr4":
            # rms distance of the mass from its COM: a link of an arm this size stays
            # well below 0.15 m (the data-sheet slips gave 0.18-0.84 m).
            assert math.sqrt(np.trace(I) / (2 * mass)) < 0.15, link
    pin_model = build_pinocchio(desc)
    for i in range(1, pin_model.njoints):  # bodies after Pinocchio fuses fixed links
        _assert_physical(f"{name} pinocchio {pin_model.names[i]}", pin_model.inertias[i].inertia)
    m = build_mjspec(desc).compile()
    for b in range(1, m.nbody):
        if m.body_mass[b] > 0:
            _assert_physical(f"{name} mujoco {m.body(b).name}", np.diag(m.body_inertia[b]))


def test_panda_processing():
    desc = load_robot("panda")
    root = ET.fromstring(desc.urdf)
    assert root.find(".//visual") is None
    for mesh in root.iter("mesh"):
        assert mesh.get("filename").startswith(desc.mesh_dir) and mesh.get("filename").endswith(".stl")
    fingers = [j for j in root.findall("joint") if "finger" in j.get("name")]
    assert fingers and all(j.get("type") == "fixed" for j in fingers)
    assert "package://" not in desc.urdf
    assert root.find(".//dynamics") is None  # no friction/damping in the shared model
    m = build_mjspec(desc).compile()
    assert m.nq == 7 and m.body("tool").id > 0


# ------------------------------------------------------------------- errors


def test_unknown_robot_name():
    with pytest.raises(ValueError, match=r"'ur5'.*'panda'.*'lwr4'"):
        load_robot("ur5")


def test_unknown_frame_and_bad_inputs(robot):
    dyn = Dynamics(robot.desc)
    with pytest.raises(RuntimeError, match="update"):
        dyn.mass()
    dyn.update(robot.desc.q_home, np.zeros(7))
    with pytest.raises(KeyError, match="no_such_link"):
        dyn.frame_id("no_such_link")
    with pytest.raises(KeyError, match="no_such_link"):
        dyn.frame_jacobian("no_such_link")
    with pytest.raises(KeyError, match="no_such_link"):
        dyn.point_jacobian("no_such_link", np.zeros(3))
    with pytest.raises(ValueError, match="kind"):
        dyn.frame_jacobian("tool", "orientation")
    with pytest.raises(ValueError, match="q must have shape"):
        dyn.update(np.zeros(6), np.zeros(7))
    for bad in (np.nan, np.inf):
        q = robot.desc.q_home.copy()
        q[2] = bad
        with pytest.raises(ValueError, match="finite"):
            dyn.update(q, np.zeros(7))
        with pytest.raises(ValueError, match="dq must be finite"):
            dyn.update(robot.desc.q_home, q)
    # A refused update leaves the previous state intact.
    np.testing.assert_array_equal(dyn.q, robot.desc.q_home)


if __name__ == "__main__":
    for _name in ROBOT_NAMES:
        _errs = agreement(Robot(_name))
        print(f"\n{_name}: max relative error over {N_STATES} seeded states (seed {SEED})")
        for _k in QUANTITIES:
            print(f"  {_k:40s} {_errs[_k]:.2e}")

"""Robot descriptions: one processed URDF per robot, read by Pinocchio and MuJoCo alike.

`load_robot(name)` returns a `RobotDescription` whose `urdf` field is the one source
of truth for that robot. `build_pinocchio` (the controller's model) and
`build_mjspec` (the simulated arm) both parse exactly that string, so any mismatch
between the model the controller uses and the arm it drives is only what is added on
purpose in `build_mjspec` (joint damping, Coulomb friction, armature: the
"simulated-arm-only" effects the controller does not know about).

Robots:
  * ``'panda'``: Franka Emika Panda from the ``example-robot-data`` wheel, processed
    (finger joints fixed, visuals dropped, ``package://`` mesh URIs resolved to the
    absolute collision STL paths, a ``tool`` link at the hand TCP).
  * ``'lwr4'``: KUKA LWR 4, the project's own file ``models/lwr4.urdf`` written from
    the data sheet (see docs/MODELS.md for every number).

Frames: the base (URDF root link) is fixed at the world origin, z up, gravity
-9.81 m/s^2 along world z. Units: m, rad, kg, Nm, rad/s.

Pure module: numpy, xml, pinocchio and mujoco only; no ROS.
"""

from __future__ import annotations

import importlib.metadata
import math
import os
import sys
import xml.etree.ElementTree as ET
from dataclasses import dataclass
from pathlib import Path

import numpy as np

__all__ = [
    "ROBOT_NAMES",
    "Capsule",
    "RobotDescription",
    "build_mjspec",
    "build_pinocchio",
    "collision_capsules",
    "load_robot",
]

ROBOT_NAMES: tuple[str, ...] = ("panda", "lwr4")

_MODELS_DIR = Path(__file__).resolve().parents[1] / "models"

# MuJoCo-only compiler options, carried inside the URDF through MuJoCo's <mujoco>
# extension element (urdfdom/Pinocchio ignore it). fusestatic off keeps the fixed
# `tool` body (and its frame) alive; balanceinertia off so MuJoCo never silently
# alters an inertia (the test checks they are all physical instead);
# inertiafromgeom off so a link without <inertial> stays massless, as in Pinocchio;
# strippath off so absolute mesh paths are used as written.
_MUJOCO_COMPILER = {
    "fusestatic": "false",
    "discardvisual": "true",
    "balanceinertia": "false",
    "inertiafromgeom": "false",
    "strippath": "false",
    "angle": "radian",
}

# Suffix marking a URDF <collision> cylinder that stands for a capsule (URDF has no
# capsule primitive); build_mjspec turns it into a MuJoCo capsule.
CAPSULE_SUFFIX = "_capsule"


@dataclass(frozen=True, eq=False)
class RobotDescription:
    """Everything the project needs to know about one 7-DOF arm.

    Attributes:
        name: ``'panda'`` or ``'lwr4'``.
        urdf: processed URDF text, the one source both simulators read.
        joint_names: the 7 arm joints, in chain order (= Pinocchio's and MuJoCo's
            q order).
        tool_frame: URDF link name of the tool point (task frame), ``'tool'``.
        link_names: the 7 moving links in chain order (link i is carried by joint i).
        q_lower, q_upper: joint position limits [rad], shape (7,).
        tau_max: joint torque limits [Nm], shape (7,).
        dq_max: joint velocity limits [rad/s], shape (7,).
        q_home: a sensible default configuration [rad], shape (7,).
        mesh_dir: absolute directory of the collision meshes, or None.
        armature: reflected drive (rotor) inertia per joint [kg m^2], shape (7,),
            read from the URDF's ``<drive armature="..."/>`` element of each joint
            (ignored by other URDF readers). Part of the rigid-body model: both
            Pinocchio (model.armature) and MuJoCo (joint armature) get it.

    The arrays are read-only.
    """

    name: str
    urdf: str
    joint_names: tuple[str, ...]
    tool_frame: str
    link_names: tuple[str, ...]
    q_lower: np.ndarray
    q_upper: np.ndarray
    tau_max: np.ndarray
    dq_max: np.ndarray
    q_home: np.ndarray
    mesh_dir: str | None
    armature: np.ndarray

    @property
    def nq(self) -> int:
        """Number of arm joints (7)."""
        return len(self.joint_names)


@dataclass(frozen=True, eq=False)
class Capsule:
    """A collision capsule fixed on a link: the segment p0-p1 swept by a ball.

    Attributes:
        link: URDF link name carrying the capsule.
        p0, p1: segment end points [m], in that link's frame, shape (3,).
        radius: [m].
    """

    link: str
    p0: np.ndarray
    p1: np.ndarray
    radius: float


# --------------------------------------------------------------------------- loading


def load_robot(name: str) -> RobotDescription:
    """Load and process the description of robot `name` ('panda' or 'lwr4').

    Raises:
        ValueError: unknown name (the message lists the choices).
        FileNotFoundError: the Panda URDF of example-robot-data cannot be found.
    """
    if name == "panda":
        return _load_panda()
    if name == "lwr4":
        return _load_lwr4()
    raise ValueError(f"unknown robot {name!r}; choices: {', '.join(repr(n) for n in ROBOT_NAMES)}")


def _load_lwr4() -> RobotDescription:
    root = ET.fromstring((_MODELS_DIR / "lwr4.urdf").read_text())
    _add_mujoco_extension(root)
    joint_names = tuple(f"lwr4_a{i}" for i in range(1, 8))
    # The seed's desired configuration q_d (data sheet check pose).
    q_home = np.array([math.pi / 4, -math.pi / 6, 0.0, -math.pi / 1.8, math.pi / 6, -math.pi / 4, 0.0])
    return _describe("lwr4", root, joint_names, "tool", q_home, mesh_dir=None)


def _load_panda() -> RobotDescription:
    urdf_path = _find_panda_urdf()
    share = urdf_path.parents[3]  # .../share/example-robot-data
    root = ET.parse(urdf_path).getroot()

    # Fingers become a rigid payload of the hand: the arm has exactly 7 DOF.
    for joint in root.findall("joint"):
        if joint.get("name") in ("panda_finger_joint1", "panda_finger_joint2"):
            joint.set("type", "fixed")
            for tag in ("axis", "limit", "mimic", "dynamics", "safety_controller"):
                for child in joint.findall(tag):
                    joint.remove(child)

    # Friction and damping are not part of the shared model: the controller's model
    # has none, and the simulated arm gets them from build_mjspec's arguments only.
    for joint in root.findall("joint"):
        for dyn in joint.findall("dynamics"):
            joint.remove(dyn)

    for link in root.findall("link"):
        # MuJoCo cannot read the .dae visuals; the sim draws collision geometry.
        for visual in link.findall("visual"):
            link.remove(visual)
        # A zero-mass <inertial> means "no inertia"; drop it so both parsers agree
        # that the link (panda_link8, panda_hand_tcp) is massless.
        inertial = link.find("inertial")
        if inertial is not None and float(inertial.find("mass").get("value")) == 0.0:
            link.remove(inertial)

    # package://example-robot-data/<rel> -> absolute path of the collision STL.
    for mesh in root.iter("mesh"):
        uri = mesh.get("filename", "")
        prefix = "package://example-robot-data/"
        if uri.startswith(prefix):
            path = share / uri[len(prefix):]
        elif uri.startswith("package://"):
            raise ValueError(f"unresolvable mesh URI {uri!r} in {urdf_path}")
        else:
            path = Path(uri)
        if not path.is_file():
            raise FileNotFoundError(f"collision mesh {path} (from {uri!r}) not found")
        mesh.set("filename", str(path))

    # Task frame: a `tool` link at the hand TCP (0.1034 m beyond the hand flange).
    tool_joint = ET.SubElement(root, "joint", name="panda_tool_joint", type="fixed")
    ET.SubElement(tool_joint, "parent", link="panda_hand_tcp")
    ET.SubElement(tool_joint, "child", link="tool")
    ET.SubElement(tool_joint, "origin", xyz="0 0 0", rpy="0 0 0")
    ET.SubElement(root, "link", name="tool")

    _add_mujoco_extension(root)
    joint_names = tuple(f"panda_joint{i}" for i in range(1, 8))
    q_home = np.array([0.0, -math.pi / 4, 0.0, -3 * math.pi / 4, 0.0, math.pi / 2, math.pi / 4])
    mesh_dir = str(share / "robots" / "panda_description" / "meshes" / "collision")
    return _describe("panda", root, joint_names, "tool", q_home, mesh_dir=mesh_dir)


def _find_panda_urdf() -> Path:
    """Locate example-robot-data's panda.urdf from the installed wheel's records."""
    rel = "share/example-robot-data/robots/panda_description/urdf/panda.urdf"
    try:
        dist = importlib.metadata.distribution("example-robot-data")
        for f in dist.files or ():
            if str(f).replace(os.sep, "/").endswith(rel):
                path = Path(dist.locate_file(f))
                if path.is_file():
                    return path
    except importlib.metadata.PackageNotFoundError:
        pass
    # Fallback: any cmeel prefix on the interpreter's search path or prefix.
    roots = [Path(p) for p in sys.path if p] + [Path(sys.prefix)]
    for base in roots:
        for candidate in (base / "cmeel.prefix" / rel, base / rel):
            if candidate.is_file():
                return candidate
    raise FileNotFoundError(
        "panda.urdf of the example-robot-data wheel not found (is example-robot-data installed?)"
    )


def _add_mujoco_extension(root: ET.Element) -> None:
    for old in root.findall("mujoco"):
        root.remove(old)
    ext = ET.Element("mujoco")
    ET.SubElement(ext, "compiler", _MUJOCO_COMPILER)
    root.insert(0, ext)


def _describe(
    name: str,
    root: ET.Element,
    joint_names: tuple[str, ...],
    tool_frame: str,
    q_home: np.ndarray,
    mesh_dir: str | None,
) -> RobotDescription:
    """Build the description; limits are read from the processed URDF itself."""
    joints = {j.get("name"): j for j in root.findall("joint")}
    links = {ln.get("name") for ln in root.findall("link")}
    lower, upper, effort, velocity, children, armature = [], [], [], [], [], []
    for jn in joint_names:
        j = joints.get(jn)
        if j is None or j.get("type") != "revolute":
            raise ValueError(f"{name}: joint {jn!r} missing or not revolute in the URDF")
        drive = j.find("drive")
        armature.append(float(drive.get("armature", 0.0)) if drive is not None else 0.0)
        lim = j.find("limit")
        lower.append(float(lim.get("lower")))
        upper.append(float(lim.get("upper")))
        effort.append(float(lim.get("effort")))
        velocity.append(float(lim.get("velocity")))
        children.append(j.find("child").get("link"))
    # Chain order: each joint's parent link is the previous joint's child link.
    for prev_child, jn in zip(children[:-1], joint_names[1:]):
        if joints[jn].find("parent").get("link") != prev_child:
            raise ValueError(f"{name}: joint {jn!r} does not follow link {prev_child!r}")
    if tool_frame not in links:
        raise ValueError(f"{name}: tool frame link {tool_frame!r} not in the URDF")

    def ro(values) -> np.ndarray:
        a = np.array(values, dtype=float)
        a.setflags(write=False)
        return a

    q_home = np.clip(np.asarray(q_home, dtype=float), lower, upper)
    ET.indent(root)
    urdf = ET.tostring(root, encoding="unicode")
    return RobotDescription(
        name=name,
        urdf=urdf,
        joint_names=tuple(joint_names),
        tool_frame=tool_frame,
        link_names=tuple(children),
        q_lower=ro(lower),
        q_upper=ro(upper),
        tau_max=ro(effort),
        dq_max=ro(velocity),
        q_home=ro(q_home),
        mesh_dir=mesh_dir,
        armature=ro(armature),
    )


def collision_capsules(desc: RobotDescription) -> tuple[Capsule, ...]:
    """Collision capsules of the robot, from the URDF's ``*_capsule`` cylinders.

    Each URDF cylinder (axis = its origin's z axis, length L, radius r) stands for
    the capsule with segment = the cylinder's axis segment and the same radius.
    Points are in the link's frame [m]. The Panda uses meshes: empty tuple.
    """
    out = []
    for link in ET.fromstring(desc.urdf).findall("link"):
        for col in link.findall("collision"):
            cyl = col.find("geometry/cylinder")
            if cyl is None or not (col.get("name") or "").endswith(CAPSULE_SUFFIX):
                continue
            origin = col.find("origin")
            xyz = np.zeros(3)
            rpy = np.zeros(3)
            if origin is not None:
                xyz = np.array([float(v) for v in origin.get("xyz", "0 0 0").split()])
                rpy = np.array([float(v) for v in origin.get("rpy", "0 0 0").split()])
            axis = _rpy_matrix(rpy)[:, 2]
            half = 0.5 * float(cyl.get("length"))
            p0, p1 = xyz - half * axis, xyz + half * axis
            p0.setflags(write=False)
            p1.setflags(write=False)
            out.append(Capsule(link.get("name"), p0, p1, float(cyl.get("radius"))))
    return tuple(out)


def _rpy_matrix(rpy: np.ndarray) -> np.ndarray:
    """URDF rpy (fixed-axis roll, pitch, yaw) -> rotation matrix Rz(y) Ry(p) Rx(r)."""
    r, p, y = rpy
    cr, sr, cp, sp, cy, sy = math.cos(r), math.sin(r), math.cos(p), math.sin(p), math.cos(y), math.sin(y)
    return np.array(
        [
            [cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr],
            [sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr],
            [-sp, cp * sr, cp * cr],
        ]
    )


# --------------------------------------------------------------------------- builders


def build_pinocchio(desc: RobotDescription):
    """Pinocchio model (fixed base) of `desc.urdf`, the controller's model.

    Returns a ``pinocchio.Model`` whose 7 joints are exactly `desc.joint_names`, in
    that order (asserted). It contains no friction or damping; its armature is the
    description's (the URDF's drive inertia), as in MuJoCo.
    """
    import pinocchio as pin

    model = pin.buildModelFromXML(desc.urdf)
    names = tuple(model.names[1:])
    if names != desc.joint_names or model.nq != desc.nq or model.nv != desc.nq:
        raise AssertionError(f"{desc.name}: Pinocchio joints {names} != description {desc.joint_names}")
    model.gravity.linear = np.array([0.0, 0.0, -9.81])
    model.armature = np.array(desc.armature, dtype=float)
    return model


def build_mjspec(
    desc: RobotDescription,
    *,
    damping: np.ndarray | None = None,
    frictionloss: np.ndarray | None = None,
    armature: np.ndarray | None = None,
):
    """MuJoCo spec of `desc.urdf`, the simulated arm (no floor, default timestep).

    Adds to the parsed URDF:
      * a site ``tool`` at the origin of body `desc.tool_frame` (the task frame);
      * one ``motor`` actuator per arm joint, named like the joint, gear 1,
        ctrl = joint torque [Nm], ctrlrange = ±tau_max (ctrllimited);
      * joint viscous damping [Nms/rad], Coulomb frictionloss [Nm] and extra armature
        [kg m^2] per joint (arrays of 7; None = 0). These are the simulated-arm-only
        effects; the Pinocchio model has none of them;
      * capsules in place of the URDF's ``*_capsule`` cylinders (same segment and
        radius);
      * robot geoms ``contype=1, conaffinity=0``: no self-collision, and scene
        objects with ``contype=0, conaffinity=1`` touch the robot;
      * gravity (0, 0, -9.81) m/s^2.

    Returns an uncompiled ``mujoco.MjSpec``; its joint order equals
    `desc.joint_names` (asserted), so qpos/qvel/ctrl are in description order.
    """
    import mujoco

    spec = mujoco.MjSpec.from_string(desc.urdf)
    spec.compiler.fusestatic = False
    spec.compiler.discardvisual = True
    spec.compiler.balanceinertia = False
    spec.strippath = False
    spec.option.gravity = np.array([0.0, 0.0, -9.81])

    names = tuple(j.name for j in spec.joints)
    if names != desc.joint_names:
        raise AssertionError(f"{desc.name}: MuJoCo joints {names} != description {desc.joint_names}")

    def per_joint(values, what: str) -> np.ndarray:
        if values is None:
            return np.zeros(desc.nq)
        a = np.asarray(values, dtype=float)
        if a.shape != (desc.nq,) or not np.all(np.isfinite(a)) or np.any(a < 0):
            raise ValueError(f"{what} must be {desc.nq} finite non-negative values, got {values!r}")
        return a

    damping = per_joint(damping, "damping")
    frictionloss = per_joint(frictionloss, "frictionloss")
    armature = per_joint(armature, "armature")

    for i, joint in enumerate(spec.joints):
        joint.limited = mujoco.mjtLimited.mjLIMITED_TRUE
        joint.range = np.array([desc.q_lower[i], desc.q_upper[i]])
        # MuJoCo 4 joint damping/stiffness are (linear, polynomial terms...).
        joint.damping = np.array([damping[i], 0.0, 0.0])
        joint.stiffness = np.zeros(3)
        joint.frictionloss = float(frictionloss[i])
        joint.armature = float(desc.armature[i] + armature[i])

    for geom in spec.geoms:
        if geom.type == mujoco.mjtGeom.mjGEOM_CYLINDER and geom.name.endswith(CAPSULE_SUFFIX):
            geom.type = mujoco.mjtGeom.mjGEOM_CAPSULE  # size = (radius, half-length) for both
        geom.contype = 1
        geom.conaffinity = 0

    tool_body = spec.body(desc.tool_frame)
    if tool_body is None:
        raise AssertionError(f"{desc.name}: tool body {desc.tool_frame!r} lost in MuJoCo (fusestatic?)")
    tool_body.add_site(name="tool", pos=[0.0, 0.0, 0.0], size=[0.005, 0.005, 0.005])

    for i, jn in enumerate(desc.joint_names):
        act = spec.add_actuator()
        act.name = jn
        act.target = jn
        act.trntype = mujoco.mjtTrn.mjTRN_JOINT
        act.set_to_motor()
        act.gear[0] = 1.0
        act.ctrllimited = mujoco.mjtLimited.mjLIMITED_TRUE
        act.ctrlrange = np.array([-desc.tau_max[i], desc.tau_max[i]])
    return spec

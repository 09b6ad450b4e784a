"""Rigid-body dynamics and kinematics of the controller's model, over Pinocchio.

Sign convention for external torque (used everywhere in the project):

    M(q) q̈ + C(q, q̇) q̇ + g(q) = τ + τ_ext

with τ the commanded motor torque [Nm] and τ_ext the joint torque exerted ON the
robot BY the environment [Nm]:  τ_ext = J_c(q)ᵀ F_c, where F_c [N] is the force the
environment applies to the robot at the contact point, in world axes, and J_c the
(3, 7) position Jacobian of that point (`Dynamics.point_jacobian`). A robot pushing
against a wall feels F_c pointing out of the wall.

Frames and units: "world" is the robot base frame (fixed, z up, gravity
(0, 0, -9.81) m/s²). Positions in m, rotations as 3x3 matrices R_world_frame (columns
are the frame's axes in world coordinates), joint quantities in rad, rad/s, Nm.
Jacobians are LOCAL_WORLD_ALIGNED: they map q̇ to the velocity of the frame's origin
(or of a given point) and the frame's angular velocity, both in world axes; 6-row
Jacobians are stacked [linear; angular].

Model: `robots.build_pinocchio(desc)`, built from the same processed URDF as the
simulated arm (see docs/MODELS.md). It has no friction, damping or armature.

Pure module: numpy, pinocchio and one compiled input check (robot_impedance.kernels);
no ROS.
"""

from __future__ import annotations

import math

import numpy as np
import pinocchio as pin

from robot_impedance.kernels.dynamics import store_state as _store_state
from robot_impedance.model.robots import RobotDescription, build_pinocchio

__all__ = ["Dynamics", "inv3"]

_LWA = pin.ReferenceFrame.LOCAL_WORLD_ALIGNED
_F64 = np.dtype(np.float64)
_KINDS = ("position", "pose")


class Dynamics:
    """Dynamics of one arm at one state (q, q̇), computed once per control tick.

    Usage, each tick::

        dyn.update(q, dq)
        M, h = dyn.mass(), dyn.nonlinear()
        J = dyn.frame_jacobian("tool", "pose")

    `update` runs one Pinocchio pass (``computeAllTerms``: kinematics with velocity
    and zero acceleration, CRBA, nonlinear effects, gravity, joint Jacobians) plus
    the frame placements. The accessors then only read the results. The Coriolis
    matrix and M⁻¹ are computed on first request after an update and cached.

    Arrays returned by `mass`, `nonlinear`, `gravity`, `coriolis_matrix`,
    `mass_inverse` are fresh, read-only arrays owned by the caller: they stay valid
    after the next `update`. All other accessors return fresh writable arrays.
    Calling an accessor before the first `update` raises RuntimeError.

    One class over 200 lines, on purpose: every accessor reads the results (and the
    caches) of the one Pinocchio pass `update` ran for the present state; split, the
    accessors would reach that state through another object with no boundary gained.
    """

    def __init__(self, desc: RobotDescription) -> None:
        self.desc = desc
        self.model = build_pinocchio(desc)
        self.data = self.model.createData()
        self._scratch = self.model.createData()  # for the standalone helpers
        self._cdata = self.model.createData()  # Coriolis matrix pass: keeps `data` intact
        self.joint_names: tuple[str, ...] = desc.joint_names
        self.nq: int = self.model.nq
        self._shape = (self.nq,)
        # Name -> frame id; a link (BODY) frame wins over a joint frame of the same name.
        self._frame_ids: dict[str, int] = {}
        for fid, frame in enumerate(self.model.frames):
            if frame.name not in self._frame_ids or frame.type == pin.FrameType.BODY:
                self._frame_ids[frame.name] = fid
        # Long-lived views on Pinocchio's buffers (reading data.M etc. each tick costs ~1 µs).
        self._M_view = self.data.M
        self._nle_view = self.data.nle
        self._g_view = self.data.g
        self._C_view = self._cdata.C
        self._C_done = False
        for v in (self._M_view, self._nle_view, self._g_view, self._C_view):
            v.setflags(write=False)  # the views `raw_terms` hands out (Pinocchio writes its own memory)
        self._oMf = self.data.oMf
        self._origins = {}  # frame id -> view on data.oMf[fid].translation (see frame_terms)
        self._q = np.zeros(self.nq)
        self._dq = np.zeros(self.nq)
        self._ready = False
        self._M = self._nle = self._g = None
        self._C = self._Minv = None

    # ------------------------------------------------------------------ state

    def update(self, q: np.ndarray, dq: np.ndarray) -> None:
        """Compute everything for the state (q [rad], dq [rad/s]), each shape (7,).

        Raises ValueError if a shape is wrong or a value is not finite (the cached
        state is then left as it was).
        """
        # (a float64 ndarray, the usual input, is taken as it is: np.asarray costs ~0.4 µs)
        if type(q) is not np.ndarray or q.dtype is not _F64:
            q = np.asarray(q, dtype=np.float64)
        if type(dq) is not np.ndarray or dq.dtype is not _F64:
            dq = np.asarray(dq, dtype=np.float64)
        if q.shape != self._shape or dq.shape != self._shape:
            self._vec(q, "q")
            self._vec(dq, "dq")
        # One compiled pass (kernels.dynamics.store_state) checks both and, if finite and
        # new, copies them into this object's own state buffers (rewritten in place: the
        # `q` and `dq` properties hand out copies); the per-array check only runs to
        # name the culprit.
        stored = _store_state(q, dq, self._q, self._dq)
        if stored == 2 and self._ready:
            # The state this object holds, bit for bit (the observer's and the controller's
            # update of one shared model in a tick): every result and cache stands.
            return
        if not stored:
            for name, a in (("q", q), ("dq", dq)):
                if not np.all(np.isfinite(a)):
                    raise ValueError(f"{name} must be finite, got {a}")
        # Kinematics (pos, vel, acc at q̈ = 0), M, nle, g, joint Jacobians. Pinocchio 3+
        # fills both triangles of M (test_models checks M == Mᵀ exactly).
        model, data = self.model, self.data
        pin.computeAllTerms(model, data, q, dq)
        pin.updateFramePlacements(model, data)
        # Results are copied out of Pinocchio's buffers on first read (then cached).
        self._M = self._nle = self._g = self._C = self._Minv = None
        self._C_done = False
        self._ready = True

    @property
    def q(self) -> np.ndarray:
        """Joint positions of the last update [rad] (copy)."""
        return self._q.copy()

    @property
    def dq(self) -> np.ndarray:
        """Joint velocities of the last update [rad/s] (copy)."""
        return self._dq.copy()

    # --------------------------------------------------------------- dynamics

    def mass(self) -> np.ndarray:
        """Joint-space inertia matrix M(q) [kg m²], (7, 7), symmetric positive definite."""
        a = self._M
        if a is None:  # (also before the first update: `_check` raises then)
            self._check()
            a = self._M = self._M_view.copy()
            a.setflags(write=False)
        return a

    def nonlinear(self) -> np.ndarray:
        """Nonlinear effects h = C(q, q̇) q̇ + g(q) [Nm], (7,)."""
        a = self._nle
        if a is None:  # (also before the first update: `_check` raises then)
            self._check()
            a = self._nle = self._nle_view.copy()
            a.setflags(write=False)
        return a

    def gravity(self) -> np.ndarray:
        """Generalized gravity g(q) [Nm], (7,): the torque that holds the arm still."""
        a = self._g
        if a is None:  # (also before the first update: `_check` raises then)
            self._check()
            a = self._g = self._g_view.copy()
            a.setflags(write=False)
        return a

    def raw_terms(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(M, h, g) of the last `update` as read-only views on Pinocchio's own buffers,
        not copies: valid only until the next `update`, for a per-tick kernel that reads
        them at once (saves the copies of `mass`, `nonlinear`, `gravity`). Anything kept
        past the tick takes those accessors instead."""
        self._check()
        return self._M_view, self._nle_view, self._g_view

    def coriolis(self) -> np.ndarray:
        """Coriolis and centrifugal torque C(q, q̇) q̇ = h - g [Nm], (7,)."""
        return self.nonlinear() - self.gravity()

    def coriolis_matrix(self) -> np.ndarray:
        """Coriolis matrix C(q, q̇) [kg m²/s], (7, 7), Pinocchio's factorization.

        It satisfies C q̇ = h - g and Ṁ - 2C skew-symmetric (passivity). Computed on
        first call after `update`, then cached.
        """
        self._check()
        if self._C is None:
            self._C = _frozen(self.coriolis_matrix_view().copy())
        return self._C

    def coriolis_matrix_view(self) -> np.ndarray:
        """C(q, q̇) as `coriolis_matrix` gives it, but a read-only view on Pinocchio's
        buffer, not a copy: valid only until the next `update` (for a per-tick kernel
        that reads it at once). Computed on first call after `update` (shared with
        `coriolis_matrix`, which then only copies it)."""
        self._check()
        if not self._C_done:
            pin.computeCoriolisMatrix(self.model, self._cdata, self._q, self._dq)
            self._C_done = True
        return self._C_view

    def mass_inverse(self) -> np.ndarray:
        """M(q)⁻¹ [1/(kg m²)], (7, 7), symmetric. Computed on first call after `update`."""
        self._check()
        if self._Minv is None:
            # Pinocchio's sparse Cholesky of the M of `update` (data.U, data.D; nothing
            # else in `data` is touched) and M⁻¹ from it: ~2 µs vs ~14 µs for
            # np.linalg.inv (same to ~1e-16 relative), and exactly symmetric, which helps
            # the operational-space inertia J M⁻¹ Jᵀ downstream.
            # (computeMinv returns a fresh array of its own: no copy needed.)
            pin.cholesky.decompose(self.model, self.data)
            self._Minv = _frozen(pin.cholesky.computeMinv(self.model, self.data))
        return self._Minv

    # ------------------------------------------------------------- kinematics

    def frame_id(self, name: str) -> int:
        """Pinocchio frame id of a URDF link (or joint) `name`.

        Raises KeyError naming the unknown frame and a few known ones.
        """
        try:
            return self._frame_ids[name]
        except KeyError:
            known = ", ".join(sorted(n for n in self._frame_ids if n != "universe"))
            raise KeyError(f"unknown frame {name!r} of robot {self.desc.name!r}; known frames: {known}") from None

    def frame_pose(self, frame: str) -> tuple[np.ndarray, np.ndarray]:
        """Pose of `frame` in world: (p [m] (3,), R (3, 3)), R = R_world_frame."""
        self._check()
        H = self._oMf[self.frame_id(frame)].homogeneous  # fresh 4x4 array
        return H[:3, 3], H[:3, :3]

    def frame_jacobian(self, frame: str, kind: str = "pose") -> np.ndarray:
        """Jacobian of `frame`, LOCAL_WORLD_ALIGNED (world axes, at the frame origin).

        kind='position': (3, 7), ṗ = J q̇ [m/s].
        kind='pose': (6, 7), [ṗ; ω] = J q̇ ([m/s; rad/s], world axes).
        """
        self._check()
        rows = self._rows(kind)
        J = pin.getFrameJacobian(self.model, self.data, self.frame_id(frame), _LWA)
        return J[:3] if rows == 3 else J

    def frame_jdot_qdot(self, frame: str, kind: str = "pose") -> np.ndarray:
        """Acceleration bias J̇ q̇ of `frame` (its acceleration at q̈ = 0), world axes.

        kind='position': (3,) classical linear acceleration of the frame origin [m/s²]
        (d/dt of ṗ, not the spatial acceleration); kind='pose': (6,) [linear; angular
        [rad/s²]]. So ẍ = J q̈ + J̇ q̇ with J from `frame_jacobian(frame, kind)`.
        """
        self._check()
        rows = self._rows(kind)
        acc = pin.getFrameClassicalAcceleration(self.model, self.data, self.frame_id(frame), _LWA)
        # Motion.vector = [linear; angular]; it views `acc`'s memory, so copy it.
        v = acc.vector.copy()
        return v[:3] if rows == 3 else v

    def position_task_terms(self, frame: str) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(p [m] (3,), J (3, 7), J̇ q̇ [m/s²] (3,)) of the origin of `frame` in one call:
        the values of ``frame_pose(frame)[0]``, ``frame_jacobian(frame, 'position')`` and
        ``frame_jdot_qdot(frame, 'position')`` (fresh arrays), for a per-tick task law."""
        self._check()
        fid = self.frame_id(frame)
        acc = pin.getFrameClassicalAcceleration(self.model, self.data, fid, _LWA)
        return (self._oMf[fid].homogeneous[:3, 3], pin.getFrameJacobian(self.model, self.data, fid, _LWA)[:3],
                acc.vector[:3].copy())

    def frame_terms(self, fid: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """For the frame id `fid` (`frame_id`), in one call for a per-tick kernel: the
        origin's position p [m] (3,) (world) as a read-only view on the model's own
        buffer (valid until the next `update`: it follows the buffer; copy it to keep
        it), the pose Jacobian (6, 7) and J̇ q̇ (6,) [linear; angular] (fresh arrays): the
        values of ``frame_pose(..)[0]``, ``frame_jacobian(.., 'pose')`` and
        ``frame_jdot_qdot(.., 'pose')``."""
        self._check()
        m, d = self.model, self.data
        acc = pin.getFrameClassicalAcceleration(m, d, fid, _LWA)
        return self.frame_origin(fid), pin.getFrameJacobian(m, d, fid, _LWA), acc.vector.copy()

    def frame_origin(self, fid: int) -> np.ndarray:
        """Position [m] (3,) (world) of the origin of the frame id `fid` (`frame_id`):
        the value of ``frame_pose(..)[0]``, but a read-only view on the model's own
        buffer, not a copy: valid until the next `update` (it follows the buffer; copy
        it to keep it)."""
        self._check()
        p = self._origins.get(fid)
        if p is None:
            # data.oMf[fid].translation views the placement's memory in the model's
            # buffer, which every update rewrites in place: taken once (indexing oMf
            # and forming the 4×4 pose costs ~2 µs a tick).
            p = self._origins[fid] = self._oMf[fid].translation
            p.setflags(write=False)
        return p

    def frames_kinematics(self, frame_ids) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """For k frame ids (`frame_id`) at once: homogeneous poses (k, 4, 4) (world),
        pose Jacobians (k, 6, 7) and accelerations J̇ q̇ (k, 6) [linear; angular], the
        values of `frame_pose`, ``frame_jacobian(.., 'pose')`` and
        ``frame_jdot_qdot(.., 'pose')`` stacked (fresh arrays)."""
        self._check()
        m, d, oMf = self.model, self.data, self._oMf
        H = np.array([oMf[f].homogeneous for f in frame_ids])
        J = np.array([pin.getFrameJacobian(m, d, f, _LWA) for f in frame_ids])
        acc = [pin.getFrameClassicalAcceleration(m, d, f, _LWA) for f in frame_ids]
        return H, J, np.array([a.vector for a in acc])  # copied while `acc` holds the Motions

    def point_position(self, link: str, point_in_link: np.ndarray) -> np.ndarray:
        """World position [m] (3,) of a point fixed on `link`, given in that link's frame [m]."""
        self._check()
        return self._oMf[self.frame_id(link)].act(self._point(point_in_link))

    def point_jacobian(self, link: str, point_in_link: np.ndarray) -> np.ndarray:
        """Position Jacobian (3, 7) of a point fixed on `link` (given in the link frame [m]).

        ṗ = J q̇ [m/s], world axes. τ_ext = Jᵀ F for a force F [N] (world axes)
        applied there by the environment.
        """
        self._check()
        fid = self.frame_id(link)
        p = self._point(point_in_link)
        J = pin.getFrameJacobian(self.model, self.data, fid, _LWA)  # at the link origin
        H = self._oMf[fid].homogeneous
        x, y, z = (H[:3, :3] @ p).tolist()  # r: link origin -> point, world axes
        # v_p = v_o + ω × r = v_o - [r]x ω
        return J[:3] - np.array(((0.0, -z, y), (z, 0.0, -x), (-y, x, 0.0))) @ J[3:]

    def point_positions(self, link: str, points_in_link: np.ndarray) -> np.ndarray:
        """World positions [m] (k, 3) of k points fixed on `link` (rows, link frame [m])."""
        self._check()
        P = self._points(points_in_link)
        H = self._oMf[self.frame_id(link)].homogeneous
        return P @ H[:3, :3].T + H[:3, 3]

    def point_jacobians(self, link: str, points_in_link: np.ndarray) -> np.ndarray:
        """Position Jacobians (k, 3, 7) of k points fixed on `link` (rows (k, 3), link frame [m]).

        Batched `point_jacobian` (e.g. the sample points of a collision capsule);
        same frames and units.
        """
        self._check()
        fid = self.frame_id(link)
        P = self._points(points_in_link)
        J = pin.getFrameJacobian(self.model, self.data, fid, _LWA)
        r = P @ self._oMf[fid].homogeneous[:3, :3].T  # (k, 3) link origin -> points, world axes
        S = np.zeros((r.shape[0], 3, 3))  # [r]x for each point
        S[:, 0, 1] = -r[:, 2]
        S[:, 0, 2] = r[:, 1]
        S[:, 1, 0] = r[:, 2]
        S[:, 1, 2] = -r[:, 0]
        S[:, 2, 0] = -r[:, 1]
        S[:, 2, 1] = r[:, 0]
        return J[:3] - S @ J[3:]

    # --------------------------------------------------- standalone helpers

    def mass_matrix(self, q: np.ndarray) -> np.ndarray:
        """M(q) [kg m²] (7, 7), without touching the cached state."""
        M = pin.crba(self.model, self._scratch, self._finite(q, "q")).copy()
        return np.triu(M) + np.triu(M, 1).T

    def gravity_torque(self, q: np.ndarray) -> np.ndarray:
        """g(q) [Nm] (7,), without touching the cached state."""
        return pin.computeGeneralizedGravity(self.model, self._scratch, self._finite(q, "q")).copy()

    def nonlinear_effects(self, q: np.ndarray, dq: np.ndarray) -> np.ndarray:
        """C(q, q̇) q̇ + g(q) [Nm] (7,), without touching the cached state."""
        return pin.nonLinearEffects(self.model, self._scratch, self._finite(q, "q"), self._finite(dq, "dq")).copy()

    def inverse_dynamics(self, q: np.ndarray, dq: np.ndarray, ddq: np.ndarray) -> np.ndarray:
        """τ = M q̈ + C q̇ + g [Nm] (7,) (RNEA, no external torque), cache untouched."""
        return pin.rnea(
            self.model, self._scratch, self._finite(q, "q"), self._finite(dq, "dq"), self._finite(ddq, "ddq")
        ).copy()

    # -------------------------------------------------------------- internal

    def _vec(self, x, name: str) -> np.ndarray:
        a = np.asarray(x, dtype=np.float64)
        if a.shape != (self.nq,):
            raise ValueError(f"{name} must have shape ({self.nq},), got {a.shape}")
        return a

    def _finite(self, x, name: str) -> np.ndarray:
        a = self._vec(x, name)
        if not np.all(np.isfinite(a)):
            raise ValueError(f"{name} must be finite, got {a}")
        return a

    @staticmethod
    def _point(p) -> np.ndarray:
        a = np.asarray(p, dtype=np.float64)
        if a.shape != (3,):
            raise ValueError(f"point_in_link must have shape (3,), got {a.shape}")
        return a

    @staticmethod
    def _points(P) -> np.ndarray:
        a = np.asarray(P, dtype=np.float64)
        if a.ndim != 2 or a.shape[1] != 3:
            raise ValueError(f"points_in_link must have shape (k, 3), got {a.shape}")
        return a

    @staticmethod
    def _rows(kind: str) -> int:
        if kind == "position":
            return 3
        if kind == "pose":
            return 6
        raise ValueError(f"kind must be one of {_KINDS}, got {kind!r}")

    def _check(self) -> None:
        if not self._ready:
            raise RuntimeError("Dynamics.update(q, dq) must be called before reading results")


def _frozen(a: np.ndarray) -> np.ndarray:
    a.setflags(write=False)
    return a


def inv3(A: np.ndarray) -> np.ndarray:
    """Inverse of a 3×3 matrix by its adjugate, in Python scalars (~3 µs; np.linalg.inv
    costs ~12 µs on a 3×3 in numpy 2). Exactly singular or non-finite: np.linalg.inv
    decides (it raises LinAlgError as before)."""
    a, b, c, d, e, f, g, h, i = A.ravel().tolist()
    c00, c10, c20 = e * i - f * h, f * g - d * i, d * h - e * g
    det = a * c00 + b * c10 + c * c20
    if det == 0.0 or not math.isfinite(det):
        return np.linalg.inv(A)
    r = 1.0 / det
    return np.array(((c00 * r, (c * h - b * i) * r, (b * f - c * e) * r),
                     (c10 * r, (a * i - c * g) * r, (c * d - a * f) * r),
                     (c20 * r, (b * g - a * h) * r, (a * e - b * d) * r)))

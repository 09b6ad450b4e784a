"""Barrier functions of seed 2 (eq. 31), in numpy, and the state of each link's row.

h_i = φ(‖Δρ_i‖ - D_s,i) + Δρ_iᵀ (J_i q̇ - v_head) / ‖Δρ_i‖ per link capsule: the robot
keeps its braking distance to the operator's head (h_i ≥ 0). `barrier` computes every
link's h_i and the terms of its derivative (BarrierTerms) at one state; the
supervisor's per-tick rows (32)-(34) are the compiled kernels.barrier.barrier_rows
(the numpy form of eqs. 32-34 is the tests' reference, test/reference/scbf.py). Every
equation, sign and choice is derived or justified in docs/SEED2.md.

Sign conventions: M q̈ + C q̇ + g = τ + τ_ext (robot_impedance.model.dynamics, the seed's
eq. 7). World frame = robot base, metres, seconds, rad, Nm. Pure module: numpy only; no ROS.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from robot_impedance.kernels import barrier as _kb
from robot_impedance.safety.params import BarrierParams

__all__ = ['BarrierTerms', 'barrier', 'ROW_ACTIVE', 'ROW_MONITOR', 'ROW_FAR', 'ROW_NO_AUTHORITY', 'ROW_STATES']

_TINY_DIST = 1e-9  # [m] below this the head centre is on the segment: direction undefined
# SupervisorResult.row_state codes (kernels.barrier.ROW_*), and their names.
ROW_ACTIVE, ROW_MONITOR, ROW_FAR, ROW_NO_AUTHORITY = (_kb.ROW_ACTIVE, _kb.ROW_MONITOR, _kb.ROW_FAR,
                                                      _kb.ROW_NO_AUTHORITY)
ROW_STATES = {ROW_ACTIVE: 'active', ROW_MONITOR: 'monitor_only', ROW_FAR: 'far', ROW_NO_AUTHORITY: 'no_authority'}


@dataclass(frozen=True, eq=False)
class BarrierTerms:
    """Per-link barrier quantities at one state (seed 2, eq. 31), L links, n joints.

    Attributes:
        links: link names (L,).
        h: h_i [m/s] (L,).
        dist: ‖Δρ_i‖ [m], head centre to the closest segment point (L,).
        D_s: safety distances D_s,i = r_r,i + r_o [m] (L,).
        clearance: ‖Δρ_i‖ - capsule radius_i [m], head centre to the link surface (L,).
        rho: closest segment points ρ_i, world [m] (L, 3).
        drho: Δρ_i = ρ_i - ρ_o [m] (L, 3) (points from the head to the link).
        s: segment parameter of ρ_i in [0, 1] (L,); interior: 0 < s < 1 (L,) bool.
        J: position Jacobians of the link points at ρ_i (L, 3, n) [m/rad].
        jdot_qdot: J̇_i q̇ [m/s²] (L, 3), the acceleration of those points at q̈ = 0.
        v_rel: ρ̇_i - ρ̇_o = J_i q̇ - v_head [m/s] (L, 3).
        axis: segment vectors U_i = B_i - A_i, world [m] (L, 3); axis_dot = ω_i × U_i.
        ddot: d‖Δρ_i‖/dt = Δρ_iᵀ v_rel / ‖Δρ_i‖ [m/s] (L,).
        phi, dphi: φ(‖Δρ_i‖ - D_s,i) [m/s] and its derivative dφ/dx [1/s] (L,).
    """

    links: tuple[str, ...]
    h: np.ndarray
    dist: np.ndarray
    D_s: np.ndarray
    clearance: np.ndarray
    rho: np.ndarray
    drho: np.ndarray
    s: np.ndarray
    interior: np.ndarray
    J: np.ndarray
    jdot_qdot: np.ndarray
    v_rel: np.ndarray
    axis: np.ndarray
    axis_dot: np.ndarray
    ddot: np.ndarray
    phi: np.ndarray
    dphi: np.ndarray

    @property
    def i_min(self) -> int:
        """Index of the link with the smallest h."""
        return int(np.argmin(self.h))


def _cross(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Row-wise a × b for (L, 3) arrays (np.cross is ~50 µs per call in numpy 2;
    `take` is cheaper than fancy indexing)."""
    return a.take(_ROT1, axis=1) * b.take(_ROT2, axis=1) - a.take(_ROT2, axis=1) * b.take(_ROT1, axis=1)


_ROT1 = np.array((1, 2, 0))
_rsum = np.add.reduce  # x.sum(axis) without ndarray.sum's Python wrapper
_ROT2 = np.array((2, 0, 1))


def _cross_cols(r: np.ndarray, Ja: np.ndarray) -> np.ndarray:
    """[r_l]x Ja_l for each link: r (L, 3), Ja (L, 3, n) -> (L, 3, n)."""
    return (r.take(_ROT1, axis=1)[:, :, None] * Ja.take(_ROT2, axis=1)
            - r.take(_ROT2, axis=1)[:, :, None] * Ja.take(_ROT1, axis=1))


# Per capsule set (the supervisor passes the same tuple every tick): frame ids, the
# segment end points as homogeneous columns (L, 4, 2), radii, link names.
_GEOMETRY: dict[tuple[int, int], tuple] = {}


def _capsule_geometry(dyn, capsules):
    key = (id(capsules), id(dyn))
    hit = _GEOMETRY.get(key)
    if hit is not None and hit[0] is capsules and hit[1] is dyn:
        return hit[2]
    L = len(capsules)
    P = np.ones((L, 4, 2))
    for i, c in enumerate(capsules):
        P[i, :3, 0], P[i, :3, 1] = c.p0, c.p1
    fids = [dyn.frame_id(c.link) for c in capsules]
    geo = (fids, P, np.array([c.radius for c in capsules], dtype=np.float64), tuple(c.link for c in capsules),
           _chain_constants(dyn.model, fids))
    if isinstance(capsules, tuple):  # immutable container: safe to reuse while it lives
        if len(_GEOMETRY) >= 16:
            _GEOMETRY.clear()
        _GEOMETRY[key] = (capsules, dyn, geo)  # holds the objects: their ids stay theirs
    return geo


_AXES = {'JointModelRX': (1.0, 0.0, 0.0), 'JointModelRY': (0.0, 1.0, 0.0), 'JointModelRZ': (0.0, 0.0, 1.0)}


def _chain_constants(model, fids):
    """The Pinocchio model's constants for kernels.barrier.chain_frames (parents, joint
    placements, unit axes, coordinate indices, the frames' joints and placements), or
    None when a joint is not a 1-DoF revolute joint (then Dynamics.frames_kinematics
    is used)."""
    nj = model.njoints
    parents = np.array(list(model.parents), dtype=np.int64)
    JP = np.zeros((nj, 4, 4))
    AX = np.zeros((nj, 3))
    QI = np.zeros(nj, dtype=np.int64)
    for i in range(1, nj):
        j = model.joints[i]
        name = j.shortname()
        if j.nq != 1 or j.nv != 1 or j.idx_q != j.idx_v:
            return None
        if name in _AXES:
            AX[i] = _AXES[name]
        elif name == 'JointModelRevoluteUnaligned':
            AX[i] = np.asarray(j.extract().axis, dtype=np.float64)
            AX[i] /= np.linalg.norm(AX[i])
        else:
            return None
        JP[i] = model.jointPlacements[i].homogeneous
        QI[i] = j.idx_q
    FJ = np.array([model.frames[f].parentJoint for f in fids], dtype=np.int64)
    FP = np.array([model.frames[f].placement.homogeneous for f in fids], dtype=np.float64).reshape(len(fids), 4, 4)
    return parents, JP, AX, QI, FJ, FP


def barrier(q, dq, dyn, capsules, head_pos, params: BarrierParams, *, head_vel=None) -> BarrierTerms:
    """Barrier functions h_i of all capsules (seed 2, eq. 31).

        h_i = φ(‖Δρ_i‖ - D_s,i) + Δρ_iᵀ (J_i q̇ - v_head) / ‖Δρ_i‖,
        φ(x) = sign(x) (sqrt(2 a_br |x| + ε²) - ε)          (ε = params.h_eps).

    For x ≥ 0 and ε = 0 this is the seed's sqrt(2 a_br (‖Δρ‖ - D_s)) + relative speed;
    φ ≤ sqrt(2 a_br x) for ε > 0 (conservative). Inside the safety distance (x < 0)
    φ < 0: h is negative unless the link recedes faster than sqrt(2 a_br |x|), and it
    is never NaN. The second term is d‖Δρ_i‖/dt: moving AWAY from the head increases h.

    Args:
        q: joint positions [rad]; `dyn` must have been updated at exactly (q, dq).
        dq: joint velocities [rad/s].
        dyn: robot_impedance.model.dynamics.Dynamics.
        capsules: sequence of robots.Capsule (link frame segments, radius).
        head_pos: ρ_o, world [m] (3,), finite (unknown heads are the caller's
            `SafetySupervisor.step(head_pos=None)` case).
        params: BarrierParams.
        head_vel: ρ̇_o, world [m/s] (3,); None = 0 (the seed's static obstacle).

    J_i is the Jacobian of the material point of link i that is at ρ_i now; J̇_i q̇
    is that point's acceleration at q̈ = 0: a_o + α × r + ω × (ω × r), r = ρ_i - o_i,
    from the link frame's classical acceleration (`Dynamics.frame_jdot_qdot`).
    All capsules at once (numpy over the L links; the capsule geometry is cached
    per capsule tuple).
    """
    q = np.asarray(q, dtype=np.float64)
    dq = np.asarray(dq, dtype=np.float64)
    if q.shape != dq.shape or (q != dyn._q).any() or (dq != dyn._dq).any():
        raise ValueError('barrier: dyn must be updated at (q, dq) first (dyn.update(q, dq))')
    p_o = np.asarray(head_pos, dtype=np.float64)
    if p_o.shape != (3,) or not np.isfinite(p_o).all():
        raise ValueError(f'head_pos must be 3 finite values [m], got {head_pos!r}')
    if head_vel is None:
        v_o = None
    else:
        v_o = np.asarray(head_vel, dtype=np.float64)
        if v_o.shape != (3,) or not np.isfinite(v_o).all():
            raise ValueError(f'head_vel must be 3 finite values [m/s], got {head_vel!r}')
    fids, P, radius, links, _ = _capsule_geometry(dyn, capsules)
    H, J6, a6 = dyn.frames_kinematics(fids)
    AB = H @ P  # world end points as columns (L, 4, 2)
    O = H[:, :3, 3]
    A, B = AB[:, :3, 0], AB[:, :3, 1]
    # Closest segment points (capsules.closest_points, inlined to reuse U and the sums).
    U = B - A
    uu = _rsum(U * U, 1)
    num = _rsum((p_o - A) * U, 1)
    s = np.minimum(np.maximum(num, 0.0) / np.maximum(uu, 1e-300), 1.0)
    rho = A + s[:, None] * U
    drho = rho - p_o
    dist = np.sqrt(_rsum(drho * drho, 1))
    interior = (s > 0.0) & (s < 1.0) & (uu > 0.0)
    nrm = drho / np.maximum(dist, _TINY_DIST)[:, None]
    r = rho - O
    Ja = J6[:, 3:]
    J = J6[:, :3] - _cross_cols(r, Ja)
    V6 = J6 @ dq  # (L, 6): [v_o; ω] of each link frame
    omega = V6[:, 3:]
    # ω × r, α × r and ω × U in one call.
    X = _cross(np.concatenate((omega, a6[:, 3:], omega)), np.concatenate((r, r, U)))
    L = len(fids)
    w_r, axis_dot = X[:L], X[2 * L:]
    v_rel = V6[:, :3] + w_r  # J q̇ = v_o + ω × r
    if v_o is not None:
        v_rel = v_rel - v_o
    jdq = a6[:, :3] + X[L:2 * L] + _cross(omega, w_r)
    D_s = radius + (params.link_margin + params.r_o)
    x = dist - D_s
    root = np.sqrt(np.maximum(2.0 * params.a_br * np.abs(x) + params.h_eps**2, 1e-24))
    phi = np.sign(x) * (root - params.h_eps)
    dphi = params.a_br / root
    ddot = _rsum(nrm * v_rel, 1)
    h = phi + ddot
    return BarrierTerms(
        links=links, h=h, dist=dist, D_s=D_s, clearance=dist - radius, rho=rho,
        drho=drho, s=s, interior=interior, J=J, jdot_qdot=jdq, v_rel=v_rel, axis=U,
        axis_dot=axis_dot, ddot=ddot, phi=phi, dphi=dphi)

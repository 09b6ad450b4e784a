"""Safety control barrier functions, energy tank and QP of seed 2 (eqs. 21-45).

Seed 2: J. M. Salt Ducaju et al., IROS 2023. The QP (45) varies the null-space
stiffness and damping, z = [Δk_n, Δd_n] (eq. 26), as little as possible (eq. 27,
W_z = diag(1, β), eq. 28) subject to
  * one barrier row per link (34): the robot keeps its braking distance to the
    operator's head (h_i ≥ 0, eq. 31) with ḣ_i + γ κ(h_i) ≥ 0 (eqs. 30, 32, 33);
  * the energy tank (41)-(43): the stiffness variation is paid from a virtual
    reservoir filled by the damping, which never drops below δ (eq. 38);
  * positivity (44): k_n + Δk_n ≥ ε_k, d_n + Δd_n ≥ ε_d.
Every equation, sign and choice is derived or justified in docs/SEED2.md.

Sign conventions: M q̈ + C q̇ + g = τ + τ_ext (robot_impedance.model.dynamics, the seed's
eq. 7); the QP's plant input is u = τ + τ_ext - g (eq. 21), so q̈ = M⁻¹ (u - C q̇)
(eqs. 22, 23). World frame = robot base, metres, seconds, rad, Nm.

Building blocks (pure functions on numpy arrays and frozen dataclasses):
  barrier -> BarrierTerms (h_i, ρ_i, Δρ_i, J_i, J̇_i q̇ per link; eq. 31)
  barrier_lie_derivatives, barrier_constraint (eqs. 32, 33), nullspace_barrier_rows (34)
  EnergyTank (38)-(43), positivity_rows (44), SCBFQP (45, ProxSuite), SafetySupervisor.

Pure module: numpy and proxsuite only (plus the project's capsules/nullspace/dynamics
types); no ROS.
"""
from __future__ import annotations

import enum
import math
import time
from dataclasses import dataclass, field, fields
from typing import Mapping, Sequence

import numpy as np
import proxsuite

from robot_impedance.kernels import scbf as _kq
from robot_impedance.control.nullspace import NullSpaceTerms, alpha_bound

__all__ = [
    'BarrierParams',
    'BarrierTerms',
    'TankParams',
    'SupervisorParams',
    'QPStatus',
    'QPSolution',
    'SupervisorResult',
    'TankDepletedError',
    'kappa',
    'barrier',
    'barrier_lie_derivatives',
    'barrier_constraint',
    'nullspace_barrier_rows',
    'positivity_rows',
    'EnergyTank',
    'SCBFQP',
    'SafetySupervisor',
    'solve_qp2_exact',
    'QP_SOLVERS',
    'SSMParams',
    'SeparationMonitor',
]

_TINY_DIST = 1e-9  # [m] below this the head centre is on the segment: direction undefined

QP_SOLVERS = ('exact', 'proxsuite')  # SCBFQP(solver=...), SupervisorParams.qp_solver
TANK_PRICING = ('nullspace', 'joint')  # TankParams.pricing
# SupervisorResult.row_state codes (kernels.scbf.ROW_*), and their names.
ROW_ACTIVE, ROW_MONITOR, ROW_FAR, ROW_NO_AUTHORITY = _kq.ROW_ACTIVE, _kq.ROW_MONITOR, _kq.ROW_FAR, _kq.ROW_NO_AUTHORITY
ROW_STATES = {ROW_ACTIVE: 'active', ROW_MONITOR: 'monitor_only', ROW_FAR: 'far', ROW_NO_AUTHORITY: 'no_authority'}


def _check_positive(obj, names: Sequence[str], *, allow_zero: Sequence[str] = ()) -> None:
    for name in names:
        v = getattr(obj, name)
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
            raise ValueError(f'{type(obj).__name__}.{name} must be a finite number, got {v!r}')
        if v < 0 or (v == 0 and name not in allow_zero):
            bound = '>= 0' if name in allow_zero else '> 0'
            raise ValueError(f'{type(obj).__name__}.{name} must be {bound}, got {v!r}')


def _from_mapping(cls, d: Mapping):
    names = {f.name for f in fields(cls)}
    unknown = set(d) - names
    if unknown:
        raise ValueError(f'{cls.__name__}: unknown keys {sorted(unknown)}; known: {sorted(names)}')
    return cls(**dict(d))


# -------------------------------------------------------------------- params


@dataclass(frozen=True)
class BarrierParams:
    """Parameters of the barrier h_i (eq. 31) and of its condition ḣ + γ κ(h) ≥ 0.

    Attributes:
        a_br: robot braking acceleration a_br [m/s²] (> 0).
        r_o: protective radius of the obstacle (head) r_o [m].
        link_margin: r_r,i = capsule radius_i + link_margin [m] (≥ 0), so
            D_s,i = radius_i + link_margin + r_o.
        gamma: γ of κ(h) = γ sign(h)|h|^ω [(m/s)^(1-ω)/s] (> 0).
        omega: ω (> 0); 1 gives the linear class-K function γ h.
        h_eps: regularisation ε [m/s] of the square root (docs/SEED2.md §h):
            φ(x) = sign(x) (sqrt(2 a_br |x| + ε²) - ε), x = ‖Δρ‖ - D_s. ε = 0 is the seed's
            exact term (a floor avoids 0/0 in its derivative).
        sliding_term: include the derivative of the closest point's motion along the
            segment in ḣ (exact derivative; the seed's eq. 33 omits it). The extra
            term only tightens the constraint.
    """

    a_br: float = 1.0
    r_o: float = 0.12
    link_margin: float = 0.02
    gamma: float = 5.0
    omega: float = 1.0
    h_eps: float = 1e-3
    sliding_term: bool = True

    def __post_init__(self) -> None:
        _check_positive(self, ('a_br', 'r_o', 'link_margin', 'gamma', 'omega', 'h_eps'),
                        allow_zero=('r_o', 'link_margin', 'h_eps'))
        if not isinstance(self.sliding_term, bool):
            raise ValueError('BarrierParams.sliding_term must be a bool')

    @classmethod
    def from_dict(cls, d: Mapping) -> 'BarrierParams':
        return _from_mapping(cls, d)


@dataclass(frozen=True)
class TankParams:
    """Energy tank of eqs. (38)-(43).

    Attributes:
        T0: initial energy T(0) [J] (≥ delta).
        delta: minimum energy δ [J] (> 0).
        alpha: α of the Lyapunov cross term (eq. 18), used in P_D (eq. 39) [1/s]
            (> 0; choose it below `nullspace.alpha_bound`, eq. 19).
        T_max: optional upper bound of the tank [J] (the seed has none: inf). Bounding
            the stored energy bounds how much stiffness increase it can ever fund.
        margin: the QP keeps T ≥ delta + margin [J], so that solver tolerance can
            never let T fall below δ.
        pricing: what a stiffness change costs (eq. 40's ‖·‖², docs/SEED2.md §tank):
            'nullspace' (default) ½ k̇_n ‖Z Δq‖², the power of the null-space spring
            the QP actually varies; 'joint' ½ k̇_n ‖Δq‖², eq. (40) literally (it also
            prices the task-space part of Δq, which the null-space spring never sees).
    """

    T0: float = 1.0
    delta: float = 0.05
    alpha: float = 0.1  # below eq. (19)'s bound for the Panda at k_n = 10, d_n = 2 (docs/SEED2.md)
    T_max: float = math.inf
    margin: float = 1e-9
    pricing: str = 'nullspace'

    def __post_init__(self) -> None:
        _check_positive(self, ('T0', 'delta', 'alpha', 'margin'), allow_zero=('margin',))
        if self.pricing not in TANK_PRICING:
            raise ValueError(f'TankParams.pricing must be one of {TANK_PRICING}, got {self.pricing!r}')
        if not (isinstance(self.T_max, (int, float)) and self.T_max >= self.T0 > self.delta + self.margin):
            raise ValueError(f'TankParams needs T_max >= T0 > delta + margin, got {self.T_max}, {self.T0}, '
                             f'{self.delta}, {self.margin}')

    @classmethod
    def from_dict(cls, d: Mapping) -> 'TankParams':
        return _from_mapping(cls, d)


@dataclass(frozen=True)
class SupervisorParams:
    """Everything `SafetySupervisor` needs besides the robot model and capsules.

    Attributes:
        barrier, tank: see BarrierParams, TankParams.
        k_n: nominal null-space stiffness [Nm/rad] (eq. 15).
        d_n: nominal null-space damping [Nm s/rad] (eq. 15).
        dt: control period t_f - t_s [s] (eqs. 42, 43).
        beta: β of W_z = diag(1, β) (eq. 28): β > 1 favours varying the stiffness.
        eps_k, eps_d: positivity margins: k_n + Δk_n ≥ eps_k [Nm/rad],
            d_n + Δd_n ≥ eps_d [Nm s/rad] (the strict inequalities of eq. 44).
        k_max, d_max: upper bounds on the applied k_n + Δk_n [Nm/rad] and
            d_n + Δd_n [Nm s/rad] (not in the seed: inf = the seed's QP). Implemented
            as ProxSuite box constraints. A finite d_max keeps the discrete-time loop
            stable (d dt / M_N < 2 for an explicit 1 kHz loop) and bounds the torque.
        k_C: Coriolis bound of eq. (20) [kg m²/rad], only for the reported α bound
            (`nullspace.estimate_kC`); 0 ignores the Coriolis term.
        qp_eps_abs: ProxSuite absolute tolerance (qp_solver 'proxsuite').
        qp_max_iter: ProxSuite iteration cap (qp_solver 'proxsuite').
        qp_solver: 'exact' (default: the exact 2-D solve, `SCBFQP`) or 'proxsuite'.
        activation_distance: a link's barrier row is in the QP only while
            ‖Δρ_i‖ − D_s,i ≤ activation_distance [m] (inf: always, as the seed). A far
            link's row is always satisfiable by itself but can conflict with a near
            one's; its h is still reported. (docs/SEED2.md §rows)
        authority_min: a row with ‖A'_BF,i‖ ≤ authority_min ‖A_BF,i‖ ‖B‖ (Δk_n, Δd_n
            move its link by less than that fraction of what a torque could) is not
            put in the QP and is reported (row_state 'no_authority'); 0: only the QP's
            exact-zero test (the seed).
        relaxed: when the QP is infeasible, apply the least-violating z of the
            slack-relaxed QP (barrier rows soft with penalty relax_penalty, tank and
            positivity hard; kernels.scbf.qp2_relaxed), status RELAXED, unless a
            violated row is violated at least as much as at z = 0 (Δk_n, Δd_n cannot
            improve it): then the shutdown of §VI. False: every infeasible QP shuts
            down (the seed).
        relax_penalty: ρ of the relaxed QP [1] (rows normalised: z units).
        latch: a shutdown stays until `reset()` (the seed's reading). False: it clears
            by itself once every h_i ≥ recover_margin for recover_hold seconds of ticks
            (hysteresis) with the head known and the inputs accepted.
        recover_margin: [m/s], recover_hold: [s] of the recovery (latch False).
        alpha_adapt: use α_t = min(tank.alpha, alpha_margin · bound of eq. (19) at the
            gains applied at the previous tick) in w = v_N − α Z Δq (eq. 39), so that
            (19) holds while the QP varies k_n, d_n; False: tank.alpha always.
        alpha_margin: the fraction of eq. (19)'s bound (< 1: (19) is strict).
    """

    barrier: BarrierParams = field(default_factory=BarrierParams)
    tank: TankParams = field(default_factory=TankParams)
    k_n: float = 10.0
    d_n: float = 2.0
    dt: float = 1e-3
    beta: float = 1.0
    eps_k: float = 1e-2
    eps_d: float = 1e-2
    k_max: float = math.inf
    d_max: float = math.inf
    k_C: float = 0.0
    qp_eps_abs: float = 1e-9
    qp_max_iter: int = 100
    qp_solver: str = 'exact'
    activation_distance: float = 0.3
    authority_min: float = 1e-3
    relaxed: bool = True
    relax_penalty: float = 1e6
    latch: bool = False
    recover_margin: float = 0.05
    recover_hold: float = 0.5
    alpha_adapt: bool = True
    alpha_margin: float = 0.9

    @classmethod
    def seed_literal(cls, **kw) -> 'SupervisorParams':
        """The seed's supervisor read literally: every row always in the QP, any
        infeasibility a latched shutdown, constant α, eq. (40) priced with ‖Δq‖²."""
        tank = kw.pop('tank', TankParams())
        tank = TankParams(**{**{f.name: getattr(tank, f.name) for f in fields(tank)}, 'pricing': 'joint'})
        return cls(**{**dict(activation_distance=math.inf, authority_min=0.0, relaxed=False, latch=True,
                             alpha_adapt=False), **kw, 'tank': tank})

    def __post_init__(self) -> None:
        _check_positive(self, ('k_n', 'd_n', 'dt', 'beta', 'eps_k', 'eps_d', 'k_C', 'qp_eps_abs'), allow_zero=('k_C',))
        if self.eps_k >= self.k_n or self.eps_d >= self.d_n:
            raise ValueError('SupervisorParams needs eps_k < k_n and eps_d < d_n (the nominal must be admissible)')
        for name, lo in (('k_max', self.k_n), ('d_max', self.d_n)):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, float)) or math.isnan(v) or v <= lo:
                raise ValueError(f'SupervisorParams.{name} must exceed the nominal ({lo}), got {v!r}')
        if not isinstance(self.qp_max_iter, int) or self.qp_max_iter < 1:
            raise ValueError('SupervisorParams.qp_max_iter must be a positive int')
        if self.qp_solver not in QP_SOLVERS:
            raise ValueError(f'SupervisorParams.qp_solver must be one of {QP_SOLVERS}, got {self.qp_solver!r}')
        for name in ('relaxed', 'latch', 'alpha_adapt'):
            if not isinstance(getattr(self, name), bool):
                raise ValueError(f'SupervisorParams.{name} must be a bool')
        _check_positive(self, ('relax_penalty', 'recover_margin', 'recover_hold', 'alpha_margin'),
                        allow_zero=('recover_margin', 'recover_hold'))
        a = self.activation_distance
        if isinstance(a, bool) or not isinstance(a, (int, float)) or math.isnan(a) or a < 0:
            raise ValueError(f'SupervisorParams.activation_distance must be >= 0 (inf: always), got {a!r}')
        if not (isinstance(self.authority_min, (int, float)) and 0.0 <= self.authority_min < 1.0):
            raise ValueError(f'SupervisorParams.authority_min must be in [0, 1), got {self.authority_min!r}')
        if self.alpha_margin >= 1.0:
            raise ValueError('SupervisorParams.alpha_margin must be < 1 (eq. 19 is strict)')
        if not isinstance(self.barrier, BarrierParams) or not isinstance(self.tank, TankParams):
            raise ValueError('SupervisorParams.barrier / .tank must be BarrierParams / TankParams')

    @classmethod
    def from_dict(cls, d: Mapping) -> 'SupervisorParams':
        """From a nested mapping (e.g. YAML): {'barrier': {...}, 'tank': {...}, 'k_n': ...}."""
        d = dict(d)
        b = BarrierParams.from_dict(d.pop('barrier', {}))
        t = TankParams.from_dict(d.pop('tank', {}))
        return _from_mapping(cls, dict(d, barrier=b, tank=t))


# -------------------------------------------------------------------- barrier


def kappa(h, gamma: float, omega: float):
    """Extended class-K function κ(h) = γ sign(h) |h|^ω (odd extension of γ h^ω for h < 0)."""
    h = np.asarray(h, dtype=np.float64)
    if omega == 1.0:
        return gamma * h
    return gamma * np.sign(h) * np.abs(h) ** omega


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


_F64 = np.dtype(np.float64)


def _f64(a) -> np.ndarray:
    """np.asarray(a, dtype=np.float64), without the call for what already is a float64
    ndarray (the supervisor's inputs every tick; ~0.4 µs saved each)."""
    return a if type(a) is np.ndarray and a.dtype is _F64 else np.asarray(a, dtype=np.float64)


def _finite3(v: np.ndarray) -> bool:
    """All 3 entries of v finite (np.isfinite(v).all() costs ~4 µs here)."""
    x, y, z = v.tolist()
    return math.isfinite(x) and math.isfinite(y) and math.isfinite(z)


def _frozen_new(cls, values: dict):
    """An instance of the frozen dataclass `cls` with its fields set from `values` (every
    field), without the generated __init__'s one object.__setattr__ per field (~0.3 µs
    each, 19 fields for SupervisorResult): the same object, still frozen."""
    obj = object.__new__(cls)
    obj.__dict__.update(values)
    return obj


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
    """The Pinocchio model's constants for kernels.scbf.chain_frames (parents, joint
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


def barrier_lie_derivatives(terms: BarrierTerms, Minv, coriolis, params: BarrierParams):
    """ḣ_i = Lf_i + Lg_i u along q̈ = M⁻¹ (u - C q̇) (eqs. 22, 23), head acceleration 0.

    Args:
        terms: BarrierTerms of this state.
        Minv: M⁻¹ (n, n).
        coriolis: C(q, q̇) q̇ [Nm] (n,) (`Dynamics.coriolis`).
        params: BarrierParams (φ's a_br and ε, the sliding term).

    Returns (Lf (L,) [m/s²], Lg (L, n) [m/s² per Nm]) with, per link (n̂ = Δρ/‖Δρ‖,
    v = v_rel, d = ‖Δρ‖, U the segment vector, U̇ = ω × U):

        Lf = φ'(x) n̂ᵀv + (‖v‖² - (n̂ᵀv)² - S) / d + n̂ᵀ (J̇ q̇ - J M⁻¹ C q̇)
        Lg = n̂ᵀ J M⁻¹
        S  = (Uᵀ v + d n̂ᵀ U̇)² / ‖U‖²  if ρ is interior to the segment and
             params.sliding_term, else 0.

    S is the closest point sliding along the segment (ṡ ≠ 0); it is absent from the
    seed's eq. (33), which differentiates with the material point frozen.
    (Computed as n̂ᵀ J first, (L, n), then one product with M⁻¹; n̂ᵀ J M⁻¹ C q̇ = Lg C q̇.)
    """
    d = np.maximum(terms.dist, _TINY_DIST)
    nrm = terms.drho / d[:, None]
    Lg = _rsum(nrm[:, :, None] * terms.J, 1) @ np.asarray(Minv, dtype=np.float64)
    v = terms.v_rel
    curv = _rsum(v * v, 1) - terms.ddot**2
    if params.sliding_term:
        U = terms.axis
        uu = _rsum(U * U, 1)
        t = _rsum(U * v, 1) + d * _rsum(nrm * terms.axis_dot, 1)
        S = np.where(terms.interior, t * t / np.where(uu > 0, uu, 1.0), 0.0)
        curv = curv - S
    Lf = (terms.dphi * terms.ddot + curv / d + _rsum(nrm * terms.jdot_qdot, 1)
          - Lg @ np.asarray(coriolis, dtype=np.float64))
    return Lf, Lg


def barrier_constraint(terms: BarrierTerms, Minv, coriolis, params: BarrierParams):
    """A_BF u ≤ b_BF (eqs. 29, 32, 33): ḣ_i + γ κ(h_i) ≥ 0 multiplied by ‖Δρ_i‖ > 0.

        A_BF,i = -Δρ_iᵀ J_i M⁻¹                                   (32)
        b_BF,i = a_br Δρᵀv / sqrt(2 a_br (‖Δρ‖ - D_s)) + ‖v‖² - (Δρᵀv)²/‖Δρ‖²
                 + ‖Δρ‖ γ κ(h_i) + Δρᵀ (J̇ q̇ - J M⁻¹ C q̇)  [- ‖Δρ‖ S]   (33)

    (with the regularised φ' in place of a_br / sqrt(...)). Returns (A_BF (L, n),
    b_BF (L,)) in [m²/s² per Nm], [m²/s²].
    """
    Lf, Lg = barrier_lie_derivatives(terms, Minv, coriolis, params)
    d = np.maximum(terms.dist, _TINY_DIST)
    return -d[:, None] * Lg, d * (Lf + kappa(terms.h, params.gamma, params.omega))


def nullspace_barrier_rows(A_BF, b_BF, B, u_nominal):
    """Barrier rows in z = [Δk_n, Δd_n] (eq. 34): A'_BF z ≤ b'_BF.

    With u = k^d + B z, B = Nᵀ [Z Δq, -v_N] (eq. 25, `nullspace.nullspace_input_matrix`):
    A'_BF = A_BF B, b'_BF = b_BF - A_BF k^d. `u_nominal` = k^d is the nominal input in
    the sense of eq. (21): τ^d + τ_ext - g(q) [Nm] (τ_ext an estimate, or 0).
    """
    A_BF = np.asarray(A_BF, dtype=np.float64)
    B = np.asarray(B, dtype=np.float64)
    k_d = np.asarray(u_nominal, dtype=np.float64)
    return A_BF @ B, np.asarray(b_BF, dtype=np.float64) - A_BF @ k_d


def positivity_rows(k_n: float, d_n: float, eps_k: float, eps_d: float):
    """Eq. (44) with margins: -Δk_n ≤ k_n - ε_k, -Δd_n ≤ d_n - ε_d. Returns (A (2, 2), b (2,))."""
    return -np.eye(2), np.array((k_n - eps_k, d_n - eps_d))


# ----------------------------------------------------------------------- tank


class TankDepletedError(RuntimeError):
    """An update would take the tank below δ; the update was not applied."""


class EnergyTank:
    """Virtual energy storage of seed 2, eqs. (38)-(43), discretised per control period.

    Over one period [t_s, t_f], dt = t_f - t_s, with the state of t_s:
        ∫ P_D ≈ dt (d_n + Δd_n)/2 ‖w‖²,  w = v_N - α Z Δq            (39)
        ∫ P_K ≈ (Δk_n(t_f) - Δk_n(t_s))/2 ‖Δq‖²                       (40)
    (k̇_n ≈ (Δk_n(t_f) - Δk_n(t_s))/dt, so dt cancels: no division), and
        T(t_f) = T(t_s) + ∫ P_D - ∫ P_K ≥ δ                            (38)
    is linear in z = [Δk_n(t_f), Δd_n(t_f)]:  A_T z ≤ b_T with           (41)
        A_T = [ ½ ‖Δq‖²,  -dt/2 ‖w‖² ]                                   (42)
        b_T = d_n dt/2 ‖w‖² + Δk_n(t_s)/2 ‖Δq‖² + T(t_s) - δ            (43)
    (b_T additionally minus params.margin). `update` applies exactly the same
    discrete formula, so a z satisfying the row keeps T ≥ δ, and it refuses
    (TankDepletedError, state unchanged) any z that would not.
    """

    def __init__(self, params: TankParams) -> None:
        self.params = params
        self._T = float(params.T0)
        self._dk_prev = 0.0

    @property
    def energy(self) -> float:
        """Stored energy T [J]."""
        return self._T

    @property
    def dk_prev(self) -> float:
        """Δk_n(t_s), the stiffness variation applied in the last period [Nm/rad]."""
        return self._dk_prev

    def reset(self, energy: float | None = None, dk_prev: float | None = None) -> None:
        T = self.params.T0 if energy is None else float(energy)
        if not (math.isfinite(T) and self.params.delta <= T <= self.params.T_max):
            raise ValueError(f'tank energy must be in [delta, T_max], got {T}')
        self._T = T
        if dk_prev is not None:
            self._dk_prev = float(dk_prev)

    def row(self, dq_err_sq: float, w_sq: float, d_n: float, dt: float) -> tuple[np.ndarray, float]:
        """(A_T (2,), b_T) of eqs. (42), (43); dq_err_sq = ‖Δq‖² [rad²], w_sq = ‖w‖² [rad²/s²]."""
        A = np.array((0.5 * dq_err_sq, -0.5 * dt * w_sq))
        b = 0.5 * d_n * dt * w_sq + 0.5 * self._dk_prev * dq_err_sq + self._T - self.params.delta - self.params.margin
        return A, b

    def predict(self, z, dq_err_sq: float, w_sq: float, d_n: float, dt: float) -> float:
        """T(t_f) [J] if z = [Δk_n, Δd_n] is applied over the period (before the T_max cap)."""
        dk, dd = float(z[0]), float(z[1])
        return self._T + 0.5 * dt * (d_n + dd) * w_sq - 0.5 * (dk - self._dk_prev) * dq_err_sq

    def update(self, z, dq_err_sq: float, w_sq: float, d_n: float, dt: float) -> float:
        """Apply z over one period; returns the new energy [J] (capped at T_max).

        Raises TankDepletedError (nothing changed) if T would drop below δ, and
        ValueError for non-finite input.
        """
        T = self.predict(z, dq_err_sq, w_sq, d_n, dt)
        if not math.isfinite(T):
            raise ValueError(f'tank update with non-finite values: z={z}, |dq|²={dq_err_sq}, |w|²={w_sq}')
        if T < self.params.delta:
            raise TankDepletedError(f'tank would drop to {T:.6g} J < delta {self.params.delta:g} J')
        self._T = min(T, self.params.T_max)
        self._dk_prev = float(z[0])
        return self._T


# ------------------------------------------------------------------------- QP


class QPStatus(str, enum.Enum):
    SOLVED = 'solved'
    INFEASIBLE = 'infeasible'
    MAX_ITER = 'max_iter'
    FAILED = 'failed'
    HEAD_UNKNOWN = 'head_unknown'
    SHUTDOWN = 'shutdown'
    RELAXED = 'relaxed'


@dataclass(frozen=True, eq=False)
class QPSolution:
    """One solve of the QP (45).

    Attributes:
        z: [Δk_n, Δd_n] (2,), or None unless status is SOLVED.
        status: QPStatus (SOLVED, INFEASIBLE, MAX_ITER, FAILED).
        reason: human-readable detail ('' when solved by ProxSuite).
        active: (m + 2,) bool: the m rows, then the two upper bounds z ≤ z_upper,
            active at z (slack ≤ active_tol after row normalisation).
        max_violation: max_i (C_i z - u_i)/‖C_i‖ over the ORIGINAL rows (≤ 0 accepted).
        iterations: ProxSuite iterations (0 for the exact solver).
        solve_time_us: the solver's own solve time [µs]: ProxSuite's, or the exact
            kernel's call.
        wall_time_us: update + solve + checks, wall clock [µs].
        solver: 'proxsuite', or 'exact' when the exact 2-D solver decided (SCBFQP's
            default solver; with solver='proxsuite': ProxSuite reported infeasible /
            max-iter, or its result failed the KKT check).
    """

    z: np.ndarray | None
    status: QPStatus
    reason: str
    active: np.ndarray
    max_violation: float
    iterations: int
    solve_time_us: float
    wall_time_us: float
    solver: str = 'proxsuite'


_PROX_STATUS = {
    proxsuite.proxqp.QPSolverOutput.PROXQP_SOLVED: QPStatus.SOLVED,
    proxsuite.proxqp.QPSolverOutput.PROXQP_PRIMAL_INFEASIBLE: QPStatus.INFEASIBLE,
    proxsuite.proxqp.QPSolverOutput.PROXQP_SOLVED_CLOSEST_PRIMAL_FEASIBLE: QPStatus.INFEASIBLE,
    proxsuite.proxqp.QPSolverOutput.PROXQP_MAX_ITER_REACHED: QPStatus.MAX_ITER,
    proxsuite.proxqp.QPSolverOutput.PROXQP_DUAL_INFEASIBLE: QPStatus.FAILED,
    proxsuite.proxqp.QPSolverOutput.PROXQP_NOT_RUN: QPStatus.FAILED,
}

_PAIRS: dict[int, tuple[np.ndarray, np.ndarray]] = {}

# Feasibility tolerance of the exact kernel's candidates, relative to 1 + |u_i| + ‖z‖∞ (the
# candidate's own round-off); far below SCBFQP's feas_margin, so the residual check holds.
_EXACT_TOL = 1e-12


def solve_qp2_exact(H, C, u, *, tol: float = 1e-12):
    """Exact minimiser of ½ zᵀ H z s.t. C z ≤ u over z ∈ R² (H diagonal > 0), or None.

    The optimum of a strictly convex QP in R² is the minimiser of the objective on
    the affine set of at most two linearly independent active rows; so it is one of
    z = 0, the H-projections of 0 on each line C_i z = u_i, and the intersections of
    every pair of non-parallel lines. The feasible candidate (C z ≤ u + tol) with the
    smallest objective is the optimum; none feasible means the QP is infeasible (an
    exact certificate, up to tol). Vectorised; m rows give 1 + m + m(m-1)/2 candidates.
    """
    C = np.asarray(C, dtype=np.float64)
    u = np.asarray(u, dtype=np.float64)
    m = C.shape[0]
    hinv = 1.0 / np.diag(H)
    pairs = _PAIRS.get(m)
    if pairs is None:
        pairs = _PAIRS[m] = np.triu_indices(m, 1)
    I, K = pairs
    den = (C * C) @ hinv
    ok1 = den > 1e-300
    Z1 = (C * hinv) * np.where(ok1, u / np.where(ok1, den, 1.0), 0.0)[:, None]
    a, b = C[I], C[K]
    det = a[:, 0] * b[:, 1] - a[:, 1] * b[:, 0]
    ok2 = np.abs(det) > 1e-12
    dets = np.where(ok2, det, 1.0)
    Z2 = np.column_stack(((u[I] * b[:, 1] - u[K] * a[:, 1]) / dets, (a[:, 0] * u[K] - b[:, 0] * u[I]) / dets))
    Zc = np.vstack((np.zeros((1, 2)), Z1[ok1], Z2[ok2]))
    feas = np.all(Zc @ C.T <= u + tol, axis=1)
    if not np.any(feas):
        return None
    Zf = Zc[feas]
    f = 0.5 * (Zf * Zf) @ np.diag(H)
    return Zf[int(np.argmin(f))].copy()


class SCBFQP:
    """The QP (45): min ½ zᵀ W_zᵀ W_z z  s.t.  C z ≤ u, z ≤ z_upper, z ∈ R².

    Two solvers (``solver``), same preparation, same acceptance, same statuses:

    * ``'exact'`` (the supervisor's default, `SupervisorParams.qp_solver`): the exact
      2-D active-set/vertex solve in one compiled kernel (`robot_impedance.kernels.scbf.qp2_solve`, the method of
      `solve_qp2_exact`): the optimum of a strictly convex QP in R² is z = 0, the
      H-projection of 0 on one row's line, or the intersection of two rows' lines; the
      feasible candidate of least objective is the optimum, and no feasible candidate
      certifies infeasibility. No iterations, no tolerance-driven termination: ~1-3 µs
      for the supervisor's 13 rows (ProxSuite needs 10-15 iterations, ~130 µs, once a
      barrier row is active). test/test_kernels_scbf.py checks it against ProxSuite on
      random feasible and infeasible problems and on the seed-2 experiment's QPs.
    * ``'proxsuite'`` (this class's default, for its direct users): ProxSuite, built once (``proxqp.dense.QP(2, 0, m,
      box_constraints=True)``, H = diag(1, β²), g = 0, l = -inf, the box z ≤ z_upper)
      and then, each tick, ``update(C=..., u=...)`` (by name; H, g, l and the box never
      change) and ``solve()``; its answer is certified as below.

    Each row is divided by its norm before the solve (the barrier rows span many
    orders of magnitude), and tightened by `feas_margin` so that a solution within
    the solver's tolerance satisfies the original rows exactly. A row with
    ‖C_i‖ ≤ `zero_row_tol` · row_scale_i cannot be influenced by z: it is satisfied
    iff u_i ≥ 0, else the problem is infeasible by construction (reported without
    calling the solver); otherwise it is dropped (replaced by 0 ≤ 1). Every solution
    must satisfy every original row (residual check, else FAILED).

    ProxSuite acceptance (docs/SEED2.md §QP): a ProxSuite SOLVED result must also pass
    a KKT check with ProxSuite's multipliers (stationarity, dual feasibility,
    complementarity); ProxSuite is run with its duality-gap check on. A ProxSuite
    INFEASIBLE / MAX_ITER report, or a failed KKT check, is decided by
    `solve_qp2_exact` instead (exact for n = 2): so an infeasible status is always
    certified, and a spurious one (ProxSuite flags some feasible but narrow problems
    at its default eps_primal_inf) never latches the shutdown.

    ProxSuite initial guess: cold (NO_INITIAL_GUESS) by default. Measured with
    ProxSuite 0.8 (docs/SEED2.md): WARM_START_WITH_PREVIOUS_RESULT returns the previous,
    stale solution after 0 iterations when only u changes between updates, and an
    explicit WARM_START from the previous x, z saves no iterations on this 2-variable
    problem while failing more often; `warm_start=True` selects the explicit WARM_START.
    """

    def __init__(self, n_in: int, beta: float, *, z_upper=None, eps_abs: float = 1e-9, max_iter: int = 100,
                 feas_margin: float = 1e-8, active_tol: float = 1e-6, zero_row_tol: float = 1e-9,
                 kkt_tol: float = 1e-6, warm_start: bool = False, row_names: Sequence[str] | None = None,
                 solver: str = 'proxsuite') -> None:
        if n_in < 1:
            raise ValueError('SCBFQP needs at least one inequality row')
        if solver not in QP_SOLVERS:
            raise ValueError(f'SCBFQP solver must be one of {QP_SOLVERS}, got {solver!r}')
        self.solver = solver
        self.n_in = int(n_in)
        self.row_names = tuple(row_names) if row_names is not None else tuple(f'row{i}' for i in range(n_in))
        if len(self.row_names) != self.n_in:
            raise ValueError('row_names must have n_in entries')
        self.feas_margin = float(feas_margin)
        self.active_tol = float(active_tol)
        self.zero_row_tol = float(zero_row_tol)
        self.kkt_tol = float(kkt_tol)
        self.warm_start = bool(warm_start)
        self.H = np.diag((1.0, float(beta) ** 2))  # W_zᵀ W_z, W_z = diag(1, β) (eq. 28)
        self.z_upper = np.full(2, np.inf) if z_upper is None else np.asarray(z_upper, dtype=np.float64).copy()
        if self.z_upper.shape != (2,) or np.any(np.isnan(self.z_upper)):
            raise ValueError(f'z_upper must be 2 numbers (inf = none), got {z_upper!r}')
        self._H_diag = self.H.diagonal().copy()
        self._z_up_tight = self.z_upper - self.feas_margin
        self._ones = np.ones(self.n_in)
        self._info = np.empty(2)
        # The box as rows, for the checks and the exact solver.
        self._box_C = np.eye(2)[np.isfinite(self.z_upper)]
        self._box_u = self.z_upper[np.isfinite(self.z_upper)]
        self._x_prev = np.zeros(2)
        self._y_prev = np.zeros(self.n_in)
        self._qp = None
        if solver == 'proxsuite':
            self._init_proxsuite(eps_abs, max_iter)

    def _init_proxsuite(self, eps_abs: float, max_iter: int) -> None:
        self._qp = proxsuite.proxqp.dense.QP(2, 0, self.n_in, True)  # box constraints: z ≤ z_upper
        st = self._qp.settings
        st.eps_abs = float(eps_abs)
        st.eps_rel = 0.0
        st.check_duality_gap = True
        st.eps_duality_gap_abs = float(eps_abs)
        st.eps_duality_gap_rel = 0.0
        st.eps_primal_inf = 1e-7
        st.max_iter = int(max_iter)
        st.max_iter_in = int(max_iter)  # bounds the worst-case time; the exact solver decides then
        st.compute_timings = True
        st.verbose = False
        IG = proxsuite.proxqp.InitialGuess
        st.initial_guess = IG.WARM_START if self.warm_start else IG.NO_INITIAL_GUESS
        self._l = np.full(self.n_in, -np.inf)
        self._qp.init(H=self.H, g=np.zeros(2), A=None, b=None, C=np.zeros((self.n_in, 2)), l=self._l,
                      u=np.ones(self.n_in), l_box=np.full(2, -np.inf), u_box=self.z_upper - self.feas_margin)

    def solve(self, C, u, *, row_scale=None) -> QPSolution:
        """Solve min ½ zᵀ H z s.t. C z ≤ u (and z ≤ z_upper) for C (n_in, 2), u (n_in,).

        row_scale (n_in,): a row counts as "no influence of z" when
        ‖C_i‖ ≤ zero_row_tol · row_scale_i (default 1: an absolute test). Pass e.g.
        ‖A_BF,i‖ ‖B‖ for the barrier rows, so that round-off of a structurally zero
        product A_BF B is recognised as zero.
        """
        if self._qp is not None:
            return self._solve_proxsuite(C, u, row_scale)
        t0 = time.perf_counter_ns()
        C = np.asarray(C, dtype=np.float64)
        u = np.asarray(u, dtype=np.float64)
        m = self.n_in
        if C.shape != (m, 2) or u.shape != (m,):
            raise ValueError(f'C must be ({m}, 2) and u ({m},), got {C.shape}, {u.shape}')
        scale = self._ones if row_scale is None else np.asarray(row_scale, dtype=np.float64)
        if scale.shape != (m,):
            raise ValueError(f'row_scale must be ({m},), got {scale.shape}')
        return self._solve_exact(C, u, scale, t0)

    def _solve_exact(self, C: np.ndarray, u: np.ndarray, scale: np.ndarray, t0: int) -> QPSolution:
        """`solve` with the exact kernel, for float64 C (n_in, 2), u and scale (n_in,)
        (checked by `solve`; the supervisor passes its own buffers); t0 the start time."""
        m = self.n_in
        z = np.empty(2)
        active = np.empty(m + 2, dtype=bool)
        info = self._info
        t1 = time.perf_counter_ns()
        code = _kq.qp2_solve(C, u, scale, self._H_diag, self.z_upper, self.feas_margin, self.zero_row_tol,
                             self.active_tol, _EXACT_TOL, z, active, info)
        st = (time.perf_counter_ns() - t1) / 1e3
        return self._exact_solution(code, C, u, scale, z, active, st, t0)

    def _exact_solution(self, code: int, C, u, scale, z, active, st: float, t0: int) -> QPSolution:
        """The QPSolution of qp2_solve's `code` (its z, active, self._info written), st the
        solve time [µs], t0 the start time (also for SafetySupervisor's fused kernel)."""
        info = self._info
        out = self._out
        if code == _kq.QP_SOLVED:
            return out(t0, QPStatus.SOLVED, '', z=z, active=active, viol=float(info[0]), st=st, solver='exact')
        if code == _kq.QP_INFEASIBLE:
            return out(t0, QPStatus.INFEASIBLE, 'exact 2-D solve: infeasible', st=st, solver='exact')
        if code == _kq.QP_ZERO_ROW_INFEASIBLE:
            norms = np.sqrt(_rsum(C * C, 1))
            bad = [self.row_names[i] for i in np.flatnonzero((norms <= self.zero_row_tol * scale) & (u < 0.0))]
            return out(t0, QPStatus.INFEASIBLE, f'rows {bad} need u >= 0 but z has no influence on them (C_i = 0)',
                       solver='exact')
        if code == _kq.QP_NONFINITE:
            bad = [self.row_names[i] for i in np.flatnonzero(~(np.isfinite(C).all(axis=1) & np.isfinite(u)))]
            return out(t0, QPStatus.FAILED, f'non-finite constraint rows or scales: {bad}', solver='exact')
        names = self.row_names + ('z0<=upper', 'z1<=upper')
        viol = float(info[0])
        return out(t0, QPStatus.FAILED, f'residual check: row {names[int(info[1])]} violated by {viol:.3e} '
                   '(normalised)', viol=viol, st=st, solver='exact')

    def _solve_proxsuite(self, C, u, row_scale) -> QPSolution:
        """`solve` with ProxSuite (solver='proxsuite'), certified as the class says."""
        t0 = time.perf_counter_ns()
        C = np.asarray(C, dtype=np.float64)
        u = np.asarray(u, dtype=np.float64)
        if C.shape != (self.n_in, 2) or u.shape != (self.n_in,):
            raise ValueError(f'C must be ({self.n_in}, 2) and u ({self.n_in},), got {C.shape}, {u.shape}')
        out = self._out
        # A sum is non-finite iff an entry is (or it overflowed: also refused).
        if row_scale is None:
            scale_ref = None
            finite = math.isfinite(float(C.sum()) + float(u.sum()))
        else:
            scale_ref = np.asarray(row_scale, dtype=np.float64)
            finite = math.isfinite(float(C.sum()) + float(u.sum()) + float(scale_ref.sum()))
        if not finite:
            bad = [self.row_names[i] for i in np.flatnonzero(~(np.isfinite(C).all(axis=1) & np.isfinite(u)))]
            return out(t0, QPStatus.FAILED, f'non-finite constraint rows or scales: {bad}')
        norms = np.sqrt(_rsum(C * C, 1))
        zero = norms <= (self.zero_row_tol if scale_ref is None else self.zero_row_tol * scale_ref)
        if zero.any():
            if (zero & (u < 0.0)).any():
                bad = [self.row_names[i] for i in np.flatnonzero(zero & (u < 0.0))]
                return out(t0, QPStatus.INFEASIBLE, f'rows {bad} need u >= 0 but z has no influence on them (C_i = 0)',
                           solver='exact')
            scale = np.where(zero, 1.0, norms)
            Cn = np.where(zero[:, None], 0.0, C / scale[:, None])
            un = np.where(zero, 1.0, u / scale)
        else:
            Cn = C / norms[:, None]
            un = u / norms
        ut = un - self.feas_margin  # tightened rows handed to the solver
        self._qp.update(C=Cn, u=ut)
        if self.warm_start:
            self._qp.solve(self._x_prev, None, self._y_prev)
        else:
            self._qp.solve()
        res = self._qp.results
        info = res.info
        status = _PROX_STATUS.get(info.status, QPStatus.FAILED)
        it, st = int(info.iter), float(info.solve_time)
        z = np.array(res.x, dtype=np.float64)
        reason, solver = '', 'proxsuite'
        Cz = None
        if status is QPStatus.SOLVED and math.isfinite(float(z.sum())):
            Cz = Cn @ z
            if not self._kkt_ok(Cn, ut, z, res.z, Cz):
                status, reason = QPStatus.MAX_ITER, 'ProxSuite result failed the KKT check'
        elif status is QPStatus.SOLVED:
            status, reason = QPStatus.FAILED, 'ProxSuite returned a non-finite z'
        if status is not QPStatus.SOLVED and status is not QPStatus.FAILED:
            # Decide exactly (n = 2): certify infeasibility, or recover a solution.
            Ce = np.vstack((Cn, self._box_C))
            ue = np.concatenate((ut, self._box_u - self.feas_margin))
            ze = solve_qp2_exact(self.H, Ce, ue)
            if ze is None:
                return out(t0, QPStatus.INFEASIBLE, f'{reason}; exact 2-D check: infeasible', it=it, st=st,
                           solver='exact')
            z, reason, solver = ze, f'{reason}; solved exactly', 'exact'
            Cz = Cn @ z
        elif status is QPStatus.FAILED:
            return out(t0, status, reason, it=it, st=st)
        slack = np.concatenate((un - Cz, self.z_upper - z))
        viol = -float(slack.min())
        if viol > 0.0:
            names = self.row_names + ('z0<=upper', 'z1<=upper')
            return out(t0, QPStatus.FAILED, f'residual check: row {names[int(np.argmax(-slack))]} violated by '
                       f'{viol:.3e} (normalised)', viol=viol, it=it, st=st, solver=solver)
        active = slack <= self.active_tol + self.feas_margin
        if solver == 'proxsuite':
            self._x_prev, self._y_prev = z.copy(), np.asarray(res.z[: self.n_in], dtype=np.float64).copy()
        return out(t0, QPStatus.SOLVED, reason, z=z, active=active, viol=viol, it=it, st=st, solver=solver)

    def _out(self, t0, status, reason, z=None, active=None, viol=math.nan, it=0, st=math.nan, solver='proxsuite'):
        if active is None:
            active = np.zeros(self.n_in + 2, dtype=bool)
        if z is not None:
            z.setflags(write=False)
            active.setflags(write=False)
        return _frozen_new(QPSolution, dict(z=z, status=status, reason=reason, active=active, max_violation=viol,
                                            iterations=it, solve_time_us=st,
                                            wall_time_us=(time.perf_counter_ns() - t0) / 1e3, solver=solver))

    def _kkt_ok(self, Cn, ut, z, y, Cz=None) -> bool:
        """KKT of ½zᵀHz s.t. Cn z ≤ ut, z ≤ z_upper with ProxSuite's multipliers y (m + 2):
        stationarity H z + Cnᵀ y_in + y_box = 0, y ≥ 0, complementarity y_i · slack_i = 0.
        Cz: Cn z if the caller has it."""
        m = self.n_in
        y = np.asarray(y, dtype=np.float64)[: m + 2]
        Hz = self._H_diag * z
        tol = self.kkt_tol * (1.0 + float(np.abs(Hz).max()))
        grad = Hz + y[:m] @ Cn + y[m:]
        slack = np.empty(m + 2)
        slack[:m] = ut - (Cn @ z if Cz is None else Cz)
        slack[m:] = np.minimum(self._z_up_tight - z, 1e6)  # inf bounds: y must be 0
        return bool(np.abs(grad).max() <= tol and y.min() >= -tol and np.abs(y * np.minimum(slack, 1e6)).max() <= tol)


# ----------------------------------------------------------------- supervisor


@dataclass(frozen=True, eq=False)
class SupervisorResult:
    """Output of one `SafetySupervisor.step`.

    Attributes:
        z: applied [Δk_n, Δd_n] (2,) [Nm/rad, Nm s/rad].
        delta_tau: Δτ_ns = Nᵀ (Δk_n Z Δq - Δd_n v_N) [Nm] (n,) (eq. 25), to ADD to the
            nominal torque.
        k_n, d_n: applied null-space stiffness k_n + Δk_n and damping d_n + Δd_n.
        status: QPStatus of this tick (SHUTDOWN while latched).
        shutdown: True while the safety shutdown is latched (until `reset`).
        reason: why it is latched / failed ('' when solved).
        active: (L + 5,) bool, active rows, in row_names order (all False when not solved).
        row_names: ('bf:<link>', ..., 'tank', 'k_n>=eps', 'd_n>=eps', 'k_n<=k_max',
            'd_n<=d_max').
        h: (L,) barrier values [m/s], or None when the head is unknown.
        h_min, h_min_link: smallest h and its link (-inf, None when unknown).
        distance_min: smallest head-centre-to-link-surface distance [m] (nan when unknown).
        tank_energy: T after this tick [J].
        alpha_bound: right side of eq. (19) at the applied gains [1/s].
        solve_time_us: the QP solver's own solve time [µs] (exact kernel or ProxSuite;
            nan when the QP was not solved). With the fused step kernel (the default
            exact solver on a revolute chain) the rows and the solve are one call: its time.
        qp_time_us: QP update + solve + checks [µs]; step_time_us: the whole step [µs].
        iterations: ProxSuite iterations (0 with the exact solver).
        row_state: (L,) int, per link ROW_ACTIVE / ROW_MONITOR / ROW_FAR /
            ROW_NO_AUTHORITY (ROW_STATES names them), or None when the head is unknown.
        unmovable: links whose h_i < recover_margin and whose row is not in the QP for
            want of authority or being monitored only: what the null space cannot move
            away (for a Cartesian-level reaction).
        violated: with status RELAXED, {row name: normalised violation} of the rows the
            applied z still violates.
        alpha: the α used in the tank row this tick [1/s].
    """

    z: np.ndarray
    delta_tau: np.ndarray
    k_n: float
    d_n: float
    status: QPStatus
    shutdown: bool
    reason: str
    active: np.ndarray
    row_names: tuple[str, ...]
    h: np.ndarray | None
    h_min: float
    h_min_link: str | None
    distance_min: float
    tank_energy: float
    alpha_bound: float
    solve_time_us: float
    qp_time_us: float
    step_time_us: float
    iterations: int
    row_state: np.ndarray | None = None
    unmovable: tuple = ()
    violated: dict = field(default_factory=dict)
    alpha: float = math.nan


class SafetySupervisor:
    """Null-space compliance variation with SCBFs (seed 2, §IV), one `step` per tick.

    Each tick: barrier rows (34) for all capsules, tank row (42)-(43), positivity
    rows (44), QP (45); the solution is accepted only if the QP reports it solved,
    it satisfies every original row, and the tank stays ≥ δ. The tank is then
    updated with the applied z.

    Infeasible QP (SupervisorParams.relaxed, default): the least-violating z of the
    slack-relaxed QP is applied (status RELAXED, `violated` names the rows); rows of links
    beyond `activation_distance` and rows without null-space authority are not in the
    QP (`row_state`), so neither can make it infeasible (the latter reported in
    `unmovable` when close).

    Safety shutdown (seed 2 §VI: "a hypothetical infeasibility of the QP problem
    would indicate the conditions for which a safety shutdown of the null-space motion
    was required"): on an infeasible QP with a violated row that no z improves (or any
    infeasible QP with relaxed False), a failed / max-iter QP, a non-finite input, or
    an unknown head, the supervisor enters the shutdown action:
        Δk_n = -k_n + ε_k   (null-space stiffness ~ 0: no spring drives the null-space
                             motion any more),
        Δd_n = 0            (damping at its nominal value: the designed, discretely
                             stable value, rather than a possibly large QP value).
    It only lowers stiffness and keeps the nominal damping, so the tank only gains
    energy (P_K ≤ 0, P_D ≥ 0): the shutdown itself is passive. Its reason names the
    link, the row and why. With `latch` (the seed's reading) it stays until `reset()`;
    otherwise it clears by itself once every h_i ≥ recover_margin for recover_hold.

    Unknown head (`head_pos=None`, or non-finite / wrong shape): the worst case is
    that the head could be anywhere, including on a link: every h_i must be taken
    as -∞, no z can satisfy the barrier rows, which is exactly an infeasible QP; so
    the shutdown is entered (status HEAD_UNKNOWN) for as long as it is unknown. The
    head is never assumed far away. Staleness, frame and jump checks of the head
    measurement are the caller's.

    Links rigidly attached to the task frame (for a 6-D pose task: panda_link7 and
    panda_hand) cannot be moved by dynamically consistent null-space torques
    (J M⁻¹ Nᵀ = 0), so their rows A'_BF,i are identically zero: with authority_min > 0
    they are reported (ROW_NO_AUTHORITY, `unmovable`), with the seed's rule
    (authority_min 0) such a violated row makes the QP infeasible. `monitor_only`
    lists links whose h is reported without constraining them.

    `reset()` clears the latch; the tank keeps its energy and Δk_n(t_s), so raising
    the stiffness back from ε_k is paid from the tank (the QP may restore it
    gradually).
    """

    def __init__(self, dyn, capsules, params: SupervisorParams, *, monitor_only: Sequence[str] = ()) -> None:
        self.dyn = dyn
        self.capsules = tuple(capsules)
        if not self.capsules:
            raise ValueError('SafetySupervisor needs at least one capsule')
        for c in self.capsules:
            dyn.frame_id(c.link)  # KeyError naming an unknown link, now rather than mid-run
        links = [c.link for c in self.capsules]
        unknown = set(monitor_only) - set(links)
        if unknown:
            raise ValueError(f'monitor_only names links without a capsule: {sorted(unknown)}')
        # Rows of monitored-only links are kept (same QP size) but always satisfied.
        self._constrained = np.array([ln not in set(monitor_only) for ln in links])
        self.params = params
        rows = tuple(f'bf:{c.link}' for c in self.capsules) + ('tank', 'k_n>=eps', 'd_n>=eps')
        self.qp = SCBFQP(len(rows), params.beta, z_upper=(params.k_max - params.k_n, params.d_max - params.d_n),
                         eps_abs=params.qp_eps_abs, max_iter=params.qp_max_iter, row_names=rows,
                         solver=params.qp_solver)
        self.row_names = rows + ('k_n<=k_max', 'd_n<=d_max')
        self.tank = EnergyTank(params.tank)
        self._A_kd, self._b_kd = positivity_rows(params.k_n, params.d_n, params.eps_k, params.eps_d)
        self._buffers()
        self._geo = None  # _capsule_geometry of (dyn, capsules), at the first step
        self._shutdown = False
        self._reason = ''
        self._z_prev = np.zeros(2)
        self._hold = 0.0        # seconds of ticks with every h ≥ recover_margin while shut down
        self._holding = False   # this tick under layer 3's protective stop (step's hold)
        self._zdq_prev = 0.0    # ‖Z Δq‖ of the previous tick (α adaptation)
        self.shutdowns = 0      # shutdowns entered
        self.recoveries = 0     # shutdowns cleared by the hysteresis

    def configure(self, params: SupervisorParams) -> None:
        """New parameters, whole, between two ticks (a parameter change of the node).

        The tank keeps its energy and the latch its state. The applied stiffness is
        continuous across a change of the nominal k_n: Δk_n(t_s) is re-expressed
        against the new nominal, so the tank row (42)-(43) charges any later change
        of k_n + Δk_n from its value before the change.
        """
        old = self.params
        k_total = old.k_n + self.tank.dk_prev
        rows = self.qp.row_names
        self.qp = SCBFQP(len(rows), params.beta, z_upper=(params.k_max - params.k_n, params.d_max - params.d_n),
                         eps_abs=params.qp_eps_abs, max_iter=params.qp_max_iter, row_names=rows,
                         solver=params.qp_solver)
        self.tank.params = params.tank
        self.tank._dk_prev = k_total - params.k_n
        self._z_prev = np.array((k_total - params.k_n, old.d_n + float(self._z_prev[1]) - params.d_n))
        self._A_kd, self._b_kd = positivity_rows(params.k_n, params.d_n, params.eps_k, params.eps_d)
        self.params = params
        self._buffers()

    def _buffers(self) -> None:
        """QP rows (barrier rows, tank, positivity) assembled in place each tick; the
        positivity rows and the unit scales of the last three rows never change. (The
        QP copies them into ProxSuite at each update; they are not kept across ticks.)"""
        L = len(self.capsules)
        self._C_buf = np.empty((L + 3, 2))
        self._u_buf = np.empty(L + 3)
        self._C_buf[L + 1:] = self._A_kd
        self._u_buf[L + 1:] = self._b_kd
        self._scale_buf = np.ones(L + 3)
        self._norms = np.empty(3)
        self._B = np.empty((self.dyn.nq, 2))
        self._zdq = np.empty(1)
        self._dist = np.empty(L)
        self._clearance = np.empty(L)
        self._rowstate = np.empty(L, dtype=np.int64)
        self._viol = np.empty((2, L + 3))
        self._Hf = np.empty((L, 4, 4))  # chain_frames' outputs, read at once by barrier_rows
        self._J6 = np.empty((L, 6, self.dyn.nq))
        self._a6 = np.empty((L, 6))
        self._zeros_n = np.zeros(self.dyn.nq)
        self._zeros3 = np.zeros(3)
        self._tank_buf = np.empty(7)  # the fused kernel's tank state and constants, written per tick
        self._kpar_src = None         # (BarrierParams, SCBFQP) the kernel constants below were made for
        self._bpar = self._qpar = None

    @property
    def shutdown(self) -> bool:
        return self._shutdown

    @property
    def reason(self) -> str:
        return self._reason

    @property
    def last_z(self) -> np.ndarray:
        """The z applied at the last step (copy)."""
        return self._z_prev.copy()

    def reset(self) -> None:
        """Clear the latched shutdown (operator action). Tank state is kept."""
        self._shutdown = False
        self._reason = ''
        self._hold = 0.0

    def shutdown_z(self) -> np.ndarray:
        p = self.params
        return np.array((-p.k_n + p.eps_k, 0.0))

    def _alpha(self, ns) -> float:
        """α of this tick's tank row: tank.alpha, or with alpha_adapt the smaller of it and
        alpha_margin × eq. (19)'s bound at the previous tick's applied gains."""
        p = self.params
        a = p.tank.alpha
        if p.alpha_adapt:
            z0, z1 = self._z_prev.tolist()
            try:
                a = min(a, p.alpha_margin * alpha_bound(p.k_n + z0, p.d_n + z1, float(ns.lambda_max), p.k_C,
                                                        self._zdq_prev))
            except (ValueError, TypeError):
                pass  # no usable λ: the constant α
        return a

    def step(self, ns: NullSpaceTerms, dq_err, u_nominal, head_pos, *, head_vel=None,
             margin=None, hold: bool = False) -> SupervisorResult:
        """One tick. `self.dyn` must already be updated at the measured (q, q̇).

        Args:
            ns: NullSpaceTerms of this tick (`nullspace.null_projector_terms`).
            dq_err: Δq = q_D - q [rad] (n,).
            u_nominal: k^d = τ^d + τ_ext - g(q) [Nm] (n,), the nominal input of eq. (21)
                (τ^d the nominal command incl. gravity compensation, τ_ext an estimate
                of the external torque or 0).
            head_pos: operator head ρ_o, world [m] (3,), or None if unknown/stale.
            head_vel: head velocity, world [m/s] (3,), or None (= 0, as in the seed).
            margin: None (synchronous: the rows as the seed's), or the predictive mode's
                (ε_v, dt, G, Q, ‖q̇‖₁, c) of robot_impedance.control.prediction (this state is a
                one-step prediction): every active barrier row is tightened by the bound
                of its prediction error (kernels.scbf.row_margins, docs/SEED2.md §prediction).
            hold: layer 3's protective stop holds the configuration (control/speed_scale.py
                NullspaceHold; dq_err is then r − q): the positivity rows (44) become
                Δk_n ≥ 0, Δd_n ≥ 0 for this tick, so the QP (solved or relaxed) may stiffen
                or damp the hold but never soften it, and a violated row they cannot improve
                is left to the stop (RELAXED, no shutdown) (docs/SEED2.md, layer 3).

        For a chain of revolute joints and the exact QP solver (the supervisor's
        default) the algebra below is one kernel call (kernels.scbf.supervisor_step:
        input terms, link kinematics, barrier rows, tank row, QP, Δτ_ns); otherwise, or
        when that kernel refuses M, the same kernels one by one (`_step_parts`). Then
        (both paths, `_decide`): the relaxed QP if it was infeasible, the shutdown and
        its recovery.
        """
        t0 = time.perf_counter_ns()
        n = self.dyn.nq
        L = len(self.capsules)
        self._holding = bool(hold)
        if hold:
            self._u_buf[L + 1:] = 0.0
        elif self._u_buf[L + 1] != self._b_kd[0] or self._u_buf[L + 2] != self._b_kd[1]:
            self._u_buf[L + 1:] = self._b_kd
        dq_err = _f64(dq_err)
        u_nominal = _f64(u_nominal)
        Z = _f64(ns.Z)
        N = _f64(ns.N)
        v_N = _f64(ns.v_N)
        r = N.shape[0] if N.ndim == 2 else -1
        shapes_ok = (dq_err.shape == (n,) and u_nominal.shape == (n,) and N.shape == (r, n) and Z.shape == (r, n)
                     and v_N.shape == (r,))
        if r != self._zdq.shape[0]:
            self._zdq = np.empty(max(r, 0))
        head = None
        if head_pos is not None:
            hp = _f64(head_pos)
            if hp.shape == (3,) and _finite3(hp):
                head = hp
        hv = head_vel
        if hv is not None:
            hv = _f64(hv)
            if hv.shape != (3,) or not _finite3(hv):
                head = None  # a broken velocity makes the head estimate unusable
        geo = self._geo
        if geo is None:  # this supervisor's capsules and model never change: looked up once
            geo = self._geo = _capsule_geometry(self.dyn, self.capsules)
        alpha = self._alpha(ns)
        bpar = self._kernel_params()[0]
        if margin is None:
            bpar[8] = 0.0
        else:
            bpar[8:14] = margin
        if shapes_ok and geo[4] is not None and self.qp.solver == 'exact':
            res = self._step_fused(t0, ns, Z, N, v_N, dq_err, u_nominal, head, hv, geo, alpha)
            if res is not None:
                return res
        return self._step_parts(t0, ns, Z, N, v_N, dq_err, u_nominal, shapes_ok, head, hv, geo, alpha)

    def _kernel_params(self):
        p = self.params
        qp = self.qp
        bp = p.barrier
        src = self._kpar_src
        if src is None or src[0] is not p or src[1] is not qp:
            # Constant per parameter set / QP: BarrierParams, row selection and qp2_solve's tolerances.
            # [8:14]: the prediction margin's mpar (kernels.scbf.row_margins), written per step; ε_v = 0: none.
            self._bpar = np.array((bp.a_br, bp.link_margin + bp.r_o, bp.h_eps, bp.gamma, bp.omega,
                                   1.0 if bp.sliding_term else 0.0, p.activation_distance,
                                   p.authority_min if p.authority_min > 0.0 else -1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0))
            self._qpar = np.array((qp.feas_margin, qp.zero_row_tol, qp.active_tol, _EXACT_TOL))
            self._kpar_src = (p, qp)
        return self._bpar, self._qpar

    def _priced(self, dq_sq: float, zdq_sq: float) -> float:
        """The squared norm the tank prices a stiffness change with (TankParams.pricing)."""
        return zdq_sq if self.params.tank.pricing == 'nullspace' else dq_sq

    def _may_recover(self, have_head: bool, inputs_ok: bool, h) -> bool:
        """Hysteresis of a shutdown (latch False): True once every h_i ≥ recover_margin
        has held for recover_hold seconds of ticks (counted here, one dt per call)."""
        p = self.params
        if p.latch or not (have_head and inputs_ok) or float(h.min()) < p.recover_margin:
            self._hold = 0.0
            return False
        self._hold += p.dt
        if self._hold + 1e-12 < p.recover_hold:
            return False
        self._shutdown = False
        self._reason = ''
        self._hold = 0.0
        self.recoveries += 1
        return True

    def _step_fused(self, t0, ns, Z, N, v_N, dq_err, u_nominal, head, hv, geo, alpha):
        """`step` through kernels.scbf.supervisor_step (one call); None when it refuses M
        (not positive definite: `_step_parts` decides)."""
        p = self.params
        dyn = self.dyn
        n = dyn.nq
        fids, P, radius, links, chain = geo
        L = len(fids)
        qp = self.qp
        bpar, qpar = self._kernel_params()
        tank, tp = self.tank, p.tank
        tb = self._tank_buf
        tb[0], tb[1], tb[2], tb[3], tb[4], tb[5] = tank._dk_prev, tank._T, tp.delta, tp.margin, p.d_n, p.dt
        tb[6] = 1.0 if tp.pricing == 'nullspace' else 0.0
        have_head = head is not None
        h = np.empty(L)  # fresh: the result holds them
        z = np.empty(2)
        active = np.empty(qp.n_in + 2, dtype=bool)
        dtau = np.empty(n)
        rowstate = np.empty(L, dtype=np.int64)
        B, C, u, scale, norms = self._B, self._C_buf, self._u_buf, self._scale_buf, self._norms
        M, nle, g = dyn.raw_terms()
        t1 = time.perf_counter_ns()
        inputs_ok, i, c_min, code = _kq.supervisor_step(
            dyn.q, dyn.dq, *chain, P, radius, head if have_head else self._zeros3, self._zeros3 if hv is None else hv,
            bpar, M, nle, g, Z, N, v_N, dq_err, u_nominal, alpha, self._constrained, tb, have_head,
            not self._shutdown, qp._H_diag, qp.z_upper, qpar, B, self._zdq, norms, C, u, scale, h, self._dist,
            self._clearance, z, active, qp._info, dtau, rowstate)
        st = (time.perf_counter_ns() - t1) / 1e3
        if code == _kq.STEP_NOT_PD:
            return None
        nanres = dict(h=h, h_min=float(h[i]), h_min_link=links[i], distance_min=c_min) if have_head else None
        sol = None
        dq_sq, w_sq, zdq_sq = norms.tolist()  # all 0 for refused inputs
        pq = self._priced(dq_sq, zdq_sq)
        if self._shutdown and self._may_recover(have_head, inputs_ok, h):
            self._tank_rows(C, u, pq, w_sq)
            sol = qp._solve_exact(C, u, scale, time.perf_counter_ns())
            code = None
            dtau = None
        if self._shutdown:
            status, reason = QPStatus.SHUTDOWN, self._reason
        elif not inputs_ok:
            status, reason = QPStatus.FAILED, ('link (none), row (none): non-finite or mis-shaped dq_err / '
                                               'u_nominal / null-space terms')
        elif not have_head:
            status, reason = QPStatus.HEAD_UNKNOWN, ('link (all), row (all): head position unknown: worst case '
                                                     '(head anywhere) is infeasible')
        else:
            # The QP's time: the kernel call (rows and solve) and the QPSolution.
            if code == _kq.QP_SOLVED:  # SCBFQP._out's SOLVED solution, built here
                z.setflags(write=False)
                active.setflags(write=False)
                sol = _frozen_new(QPSolution, dict(
                    z=z, status=QPStatus.SOLVED, reason='', active=active, max_violation=float(qp._info[0]),
                    iterations=0, solve_time_us=st, wall_time_us=(time.perf_counter_ns() - t1) / 1e3, solver='exact'))
            elif code is not None:
                sol = qp._exact_solution(code, C, u, scale, z, active, st, t1)
            return self._decide(t0, sol, dq_sq, w_sq, zdq_sq, pq, ns, B, dtau, nanres, rowstate, links, C, u,
                                scale, h, alpha)
        return self._finish(t0, sol, status, reason, dq_sq, w_sq, zdq_sq, pq, ns, B, None, nanres,
                            rowstate if have_head else None, links, h, alpha)

    def _tank_rows(self, C, u, pq, w_sq) -> None:
        L = len(self.capsules)
        A_T, b_T = self.tank.row(pq, w_sq, self.params.d_n, self.params.dt)  # (42), (43)
        C[L] = A_T
        u[L] = b_T

    def _decide(self, t0, sol, dq_sq, w_sq, zdq_sq, pq, ns, B, dtau, nanres, rowstate, links, C, u, scale, h,
                alpha):
        """After the QP (head known, inputs accepted, not shut down): accept its solution,
        or, when infeasible, the relaxed QP's (status RELAXED) unless a violated row cannot
        be improved by z (then the shutdown, naming the link, the row and why)."""
        p = self.params
        status, reason = sol.status, sol.reason
        violated = {}
        L = len(links)
        if status is QPStatus.SOLVED and self.tank.predict(sol.z, pq, w_sq, p.d_n, p.dt) < p.tank.delta:
            status, reason = QPStatus.FAILED, 'link (none), row tank: solution would deplete the tank'
        elif status is QPStatus.INFEASIBLE:
            viol = self._viol
            zr = np.empty(2)
            qp = self.qp
            rc = _kq.qp2_relaxed(C, u, scale, L, qp._H_diag, qp.z_upper, qp.feas_margin, qp.zero_row_tol,
                                 p.relax_penalty, zr, viol) if p.relaxed else -1
            v_at, v_0 = viol[0], viol[1]
            if rc == 0:
                bad = [k for k in range(L) if v_at[k] > 1e-9 and v_at[k] >= v_0[k] - 1e-12 and v_0[k] > 0.0]
                if self.tank.predict(zr, pq, w_sq, p.d_n, p.dt) < p.tank.delta:
                    reason = 'link (none), row tank: the relaxed solution would deplete the tank'
                    status = QPStatus.FAILED
                elif not bad or self._holding:
                    # (While layer 3's stop holds the configuration, a row Δk_n, Δd_n ≥ 0 cannot
                    # improve is the stop's, not a shutdown: the stop is the reaction to it.)
                    violated = {f'bf:{links[k]}': float(v_at[k]) for k in range(L) if v_at[k] > 1e-9}
                    status = QPStatus.RELAXED
                    worst = max(violated, key=violated.get) if violated else 'none'
                    reason = (f'infeasible QP relaxed: {len(violated)} rows violated, worst {worst}'
                              + (' (held by the protective stop)' if bad else ''))
                    zr.setflags(write=False)
                    sol = _frozen_new(QPSolution, dict(
                        z=zr, status=QPStatus.RELAXED, reason=reason, active=np.zeros(qp.n_in + 2, bool),
                        max_violation=max(violated.values(), default=0.0), iterations=0,
                        solve_time_us=sol.solve_time_us,
                        wall_time_us=sol.wall_time_us, solver='exact-relaxed'))
                else:
                    k = max(bad, key=lambda j: v_at[j])
                    reason = (f'link {links[k]}, row bf:{links[k]}: infeasible and violated by {v_at[k]:.3g} '
                              f'(normalised) whichever Δk_n, Δd_n (h = {h[k]:.3g} m/s, '
                              f'row {ROW_STATES[int(rowstate[k])]})')
            else:
                # No relaxation (relaxed False) or the hard rows admit nothing: name the
                # row most violated at z = 0.
                act = [k for k in range(L) if rowstate[k] == ROW_ACTIVE]
                k = min(act, key=lambda j: h[j]) if act else int(np.argmin(h))
                why = 'tank and positivity rows admit no z' if rc == 1 else sol.reason
                reason = f'link {links[k]}, row bf:{links[k]}: {why} (h = {h[k]:.3g} m/s)'
        elif status is not QPStatus.SOLVED:
            reason = f'link (none), row (see reason): {reason}'
        apply_dtau = dtau if (status is QPStatus.SOLVED and sol.status is QPStatus.SOLVED) else None
        return self._finish(t0, sol, status, reason, dq_sq, w_sq, zdq_sq, pq, ns, B, apply_dtau, nanres, rowstate,
                            links, h, alpha, violated)

    def _step_parts(self, t0, ns, Z, N, v_N, dq_err, u_nominal, inputs_ok, head, hv, geo, alpha):
        """`step` kernel by kernel (any model, either QP solver)."""
        p = self.params
        dyn = self.dyn
        nanres = None
        status, reason, sol = None, '', None

        # B = Nᵀ [Z Δq, -v_N] (eq. 25, nullspace_input_matrix), Z Δq, ‖Δq‖², ‖w‖² (tank,
        # eqs. 39, 40) and ‖Z Δq‖² in one kernel, which also checks finiteness (overflow too).
        B = self._B  # buffers: Δτ_ns = B z below is a fresh array
        zdq = self._zdq
        norms = self._norms
        if inputs_ok:
            inputs_ok = _kq.input_terms(Z, N, v_N, dq_err, u_nominal, alpha, B, zdq, norms)
        if inputs_ok:
            dq_sq, w_sq, zdq_sq = float(norms[0]), float(norms[1]), float(norms[2])
            u_rows = u_nominal
        else:
            B[:] = 0.0
            zdq_sq = dq_sq = w_sq = 0.0  # shutdown z only lowers stiffness: the tank cannot lose energy
            u_rows = self._zeros_n
        pq = self._priced(dq_sq, zdq_sq)
        fids, P, radius, links, chain = geo
        L = len(self.capsules)
        C, u, scale = self._C_buf, self._u_buf, self._scale_buf
        h = None
        rowstate = None
        if head is not None:
            # Barrier h_i (31) and rows (32)-(34) of every capsule in one kernel
            # (scbf.barrier, barrier_constraint and nullspace_barrier_rows, fused).
            dq_state = dyn.dq
            h = np.empty(L)  # fresh: the result holds it
            rowstate = np.empty(L, dtype=np.int64)
            dist, clearance = self._dist, self._clearance
            bp = p.barrier
            bpar, _ = self._kernel_params()
            d_act, auth = float(bpar[6]), float(bpar[7])
            v_o = self._zeros3 if hv is None else hv
            if chain is not None:
                # The link frames' poses, Jacobians, J̇ q̇ (Dynamics.frames_kinematics' values,
                # test_kernels_scbf checks them) from the model's constants, then the rows: one call.
                i, c_min = _kq.chain_barrier_rows(
                    dyn.q, dq_state, *chain, self._Hf, self._J6, self._a6, P, radius, head, v_o, bp.a_br,
                    bp.link_margin + bp.r_o, bp.h_eps, bp.gamma, bp.omega, bp.sliding_term, dyn.mass_inverse(),
                    dyn.coriolis(), B, u_rows, self._constrained, C, u, scale, h, dist, clearance, d_act, auth,
                    rowstate)
            else:
                Hf, J6, a6 = dyn.frames_kinematics(fids)
                i, c_min = _kq.barrier_rows(Hf, J6, a6, P, radius, dq_state, head, v_o, bp.a_br,
                                            bp.link_margin + bp.r_o, bp.h_eps, bp.gamma, bp.omega, bp.sliding_term,
                                            dyn.mass_inverse(), dyn.coriolis(), B, u_rows, self._constrained, C, u,
                                            scale, h, dist, clearance, d_act, auth, rowstate)
            if bpar[8] > 0.0:   # predictive: the prediction error's margin
                _kq.row_margins(self._Hf if chain is not None else Hf, self._J6 if chain is not None else J6, P,
                                radius, dq_state, head, v_o, bp.a_br, bp.link_margin + bp.r_o, bp.h_eps, bp.gamma,
                                bp.omega, bpar[8:], rowstate, h, u)
            nanres = dict(h=h, h_min=float(h[i]), h_min_link=links[i], distance_min=c_min)

        if self._shutdown:
            self._may_recover(head is not None, inputs_ok, h if h is not None else np.full(1, -math.inf))
        if self._shutdown:
            status, reason = QPStatus.SHUTDOWN, self._reason
        elif not inputs_ok:
            status, reason = QPStatus.FAILED, ('link (none), row (none): non-finite or mis-shaped dq_err / '
                                               'u_nominal / null-space terms')
        elif head is None:
            status, reason = QPStatus.HEAD_UNKNOWN, ('link (all), row (all): head position unknown: worst case '
                                                     '(head anywhere) is infeasible')
        else:
            self._tank_rows(C, u, pq, w_sq)
            qp = self.qp
            sol = qp.solve(C, u, row_scale=scale) if qp.solver != 'exact' else qp._solve_exact(C, u, scale,
                                                                                               time.perf_counter_ns())
            return self._decide(t0, sol, dq_sq, w_sq, zdq_sq, pq, ns, B, None, nanres, rowstate, links, C, u, scale,
                                h, alpha)
        return self._finish(t0, sol, status, reason, dq_sq, w_sq, zdq_sq, pq, ns, B, None, nanres, rowstate, links, h,
                            alpha)

    def _finish(self, t0, sol, status, reason, dq_sq, w_sq, zdq_sq, pq, ns, B, delta_tau, nanres, rowstate, links, h,
                alpha, violated=None) -> SupervisorResult:
        """The tick's end, whichever path computed it: the applied z (the QP's, the relaxed
        QP's, or the shutdown's), the tank update, the result. delta_tau: B z of the QP's z
        if the caller has it."""
        p = self.params
        if status is QPStatus.SOLVED or status is QPStatus.RELAXED:
            z = sol.z
        else:
            if not self._shutdown:
                self._shutdown = True
                self._reason = f'{status.value}: {reason}'
                self._hold = 0.0
                self.shutdowns += 1
            z = self.shutdown_z()
            delta_tau = None
        self.tank.update(z, pq, w_sq, p.d_n, p.dt)  # cannot raise: see class docstring
        self._zdq_prev = math.sqrt(zdq_sq)
        z0, z1 = z.tolist()
        k_tot, d_tot = p.k_n + z0, p.d_n + z1
        try:
            a_b = alpha_bound(k_tot, d_tot, ns.lambda_max, p.k_C, math.sqrt(zdq_sq))
        except ValueError:
            a_b = math.nan
        if delta_tau is None:
            delta_tau = B @ z
        zc = z  # fresh: the QP's read-only solution or shutdown_z's new array
        zc.setflags(write=False)
        self._z_prev = zc  # read-only; last_z hands out copies
        delta_tau.setflags(write=False)
        active = sol.active if (sol is not None and status is QPStatus.SOLVED) else np.zeros(len(self.row_names), bool)
        if nanres is None:
            nanres = dict(h=None, h_min=-math.inf, h_min_link=None, distance_min=math.nan)
        unmovable = ()
        if rowstate is not None and h is not None:
            unmovable = tuple(links[k] for k in range(len(links))
                              if (rowstate[k] == ROW_NO_AUTHORITY or rowstate[k] == ROW_MONITOR)
                              and h[k] < p.recover_margin)
        return _frozen_new(SupervisorResult, dict(
            z=zc, delta_tau=delta_tau, k_n=k_tot, d_n=d_tot, status=status, shutdown=self._shutdown,
            reason=self._reason if self._shutdown else (reason if status is QPStatus.RELAXED else ''), active=active,
            row_names=self.row_names, tank_energy=self.tank.energy, alpha_bound=a_b,
            solve_time_us=sol.solve_time_us if sol is not None else math.nan,
            qp_time_us=sol.wall_time_us if sol is not None else math.nan,
            step_time_us=(time.perf_counter_ns() - t0) / 1e3,
            iterations=sol.iterations if sol is not None else 0, row_state=rowstate if h is not None else None,
            unmovable=unmovable, violated=violated or {}, alpha=alpha, **nanres))


# ------------------------------------------------ layer 3: speed and separation monitoring


@dataclass(frozen=True)
class SSMParams:
    """Speed and separation monitoring (ISO/TS 15066 §5.5.4) for what the null space
    cannot move (SupervisorResult.unmovable; beyond the seed).

    Protective separation distance (ISO/TS 15066 eq. 1, constant speeds):
        S_p = v_h (T_r + T_s) + v_r T_r + S_s + C + Z_d + Z_r
    with v_h the head's approach speed (measured toward the link, at least
    v_h_min), v_r the robot's closest point's speed toward the head, T_r the reaction
    time, T_s and S_s the robot's stopping time and distance (measured in simulation),
    C the intrusion distance, Z_d + Z_r the sensing and robot position uncertainties.

    Attributes (all ≥ 0): T_r [s], T_s [s], S_s [m], C [m], Z [m] (= Z_d + Z_r),
        v_h_min [m/s], scale_band [m]: the reference speed scales linearly from 1 at
        S_p + scale_band to 0 at S_p; below S_p (or the distance falling while scaled
        to 0) a protective stop (Category 2: hold the pose), which clears once the
        distance exceeds S_p + release for release_hold seconds of ticks.
    """

    T_r: float = 0.01
    T_s: float = 0.1
    S_s: float = 0.02
    C: float = 0.0
    Z: float = 0.03
    v_h_min: float = 0.0
    scale_band: float = 0.15
    release: float = 0.05
    release_hold: float = 0.5
    dt: float = 1e-3

    def __post_init__(self) -> None:
        _check_positive(self, ('T_r', 'T_s', 'S_s', 'C', 'Z', 'v_h_min', 'scale_band', 'release', 'release_hold',
                               'dt'), allow_zero=('T_r', 'T_s', 'S_s', 'C', 'Z', 'v_h_min', 'release',
                                                  'release_hold'))


class SeparationMonitor:
    """Layer 3: the main task's reference-speed scale and the protective stop from the
    separation of the head to the links the null space cannot move (pure; one `step`
    per tick). A pose-trajectory time scaling follows `scale` (d s/dt = scale); `stop`
    means hold the present pose (Category 2)."""

    def __init__(self, params: SSMParams) -> None:
        self.params = params
        self._stop = False
        self._hold = 0.0
        self.stops = 0

    def separation_distance(self, v_h: float, v_r: float) -> float:
        p = self.params
        v_h = max(float(v_h), p.v_h_min)
        return v_h * (p.T_r + p.T_s) + max(float(v_r), 0.0) * p.T_r + p.S_s + p.C + p.Z

    def step(self, distance: float, v_h: float, v_r: float) -> tuple[float, bool, str]:
        """(scale in [0, 1], protective stop, reason) for the smallest head-to-link
        surface distance [m] among the monitored links (nan: head unknown → stop; inf: none
        monitored → 1), v_h the head's approach speed and v_r the link's speed toward
        the head [m/s]."""
        p = self.params
        if not math.isfinite(distance) and not (distance == math.inf):
            self._hold = 0.0
            if not self._stop:
                self.stops += 1
            self._stop = True
            return 0.0, True, 'head unknown: protective stop'
        S_p = self.separation_distance(v_h, v_r)
        if distance <= S_p:
            if not self._stop:
                self.stops += 1
            self._stop, self._hold = True, 0.0
            return 0.0, True, f'separation {distance:.3f} m <= S_p {S_p:.3f} m: protective stop'
        if self._stop:
            if distance > S_p + p.release:
                self._hold += p.dt
                if self._hold + 1e-12 >= p.release_hold:
                    self._stop, self._hold = False, 0.0
            else:
                self._hold = 0.0
            if self._stop:
                return 0.0, True, f'separation {distance:.3f} m: protective stop until > {S_p + p.release:.3f} m held'
        scale = min(1.0, (distance - S_p) / p.scale_band)
        return scale, False, '' if scale >= 1.0 else f'separation {distance:.3f} m: speed scaled to {scale:.2f}'

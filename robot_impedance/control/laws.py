"""Control laws (pure: numpy and robot_impedance.model.dynamics, no rclpy).

Every law maps the measured state at one control tick to a joint torque command
τ [Nm] in the sign convention of robot_impedance.model.dynamics
(M q̈ + C q̇ + g = τ + τ_ext). A law is built from a validated parameter snapshot
(``from_params``) and rebuilt whole when the snapshot changes, so a gain change
takes effect entirely at the next tick. The caller updates the shared Dynamics
once per tick (``dyn.update(q, dq)``) before ``compute``; laws read its terms.

Laws here:
  * ``gravity_compensation``: τ = g(q) (+ optional joint damping −D q̇).
  * ``zero``: τ = 0 (the arm falls; used to show the model is not holding itself).
  * ``nullspace_impedance``: seed 1, eqs. (2)–(3), Case I.
  * ``task_observer``: seed 1, Theorem 1, eqs. (5)–(6), Case II.
  * ``momentum_observer``: seed 1, eq. (10) with the residual r of eq. (8), Case III.
  * ``admittance``: seed 1, §3, eq. (12) with (14), redundancy by manipulability
    or DCI (robot_impedance.control.admittance).
  * ``cartesian_nullspace_compliance``: seed 2, eqs. (13)–(16): Cartesian impedance
    of the tool pose without inertia shaping, plus null-space compliance with Park's
    decomposition, its stiffness and damping varied by the SCBF supervisor.

Seed 1 writes its model as M q̈ + C q̇ + g + τ_ext = τ (its τ_ext is the torque the
robot exerts on the environment); ours is M q̈ + C q̇ + g = τ + τ_ext. Derived in our
convention (docs/SEED1.md), eqs. (5), (6) and (10) hold exactly as printed, with τ̂
and r estimates of our τ_ext; eq. (9)'s "r → −τ_ext" reads r → +τ_ext in ours.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from robot_impedance.control.admittance import Admittance
from robot_impedance.control.command_limits import (
    BOUND_DEFAULTS, ReferenceFilter, Workspace, priority_saturate, torque_limits)
from robot_impedance.model.dynamics import Dynamics, inv3
from robot_impedance.kernels import laws as _k
from robot_impedance.kernels import nullspace as _kn
from robot_impedance.io.msgconv import matrix_from_quat
from robot_impedance.io.msgconv import quat_from_matrix
from robot_impedance.control.nullspace import (
    COND_TOL, NullBasisTracker, NullSpaceTerms, QDSolveError, _check_r1, _log3, _projector_terms,
    cartesian_compliance_tick, nullspace_torque, pose_error, solve_qD)

__all__ = ['LawInput', 'GravityCompensation', 'ZeroTorque', 'NullSpaceImpedance', 'TaskObserver',
           'PoseTrajectory', 'CartesianNullspaceCompliance', 'LAWS', 'make_law']


@dataclass(frozen=True, init=False)
class LawInput:
    """One tick's measurement: t [s] (sim or wall time of the state), q [rad],
    dq [rad/s], tau_ext [Nm] (an estimate of the external torque) or None,
    nullspace_delta (Δk_n [Nm/rad], Δd_n [Nm s/rad]) from the SCBF supervisor or None,
    wrench (6: force [N], torque [Nm]) the environment applies to the tool, world
    axes, at the tool point: the F/T sensor's ``ee_wrench`` stamped like the state,
    or None when it did not come; non-finite entries mean it came but was refused."""

    t: float
    q: np.ndarray
    dq: np.ndarray
    tau_ext: np.ndarray | None = None
    nullspace_delta: tuple | None = None
    wrench: np.ndarray | None = None

    def __init__(self, t: float, q: np.ndarray, dq: np.ndarray, tau_ext: np.ndarray | None = None,
                 nullspace_delta: tuple | None = None, wrench: np.ndarray | None = None):
        # The generated frozen __init__ sets each field through object.__setattr__
        # (~2.5 µs a tick); writing the instance dict directly is the same, in half.
        d = self.__dict__
        d['t'], d['q'], d['dq'], d['tau_ext'], d['nullspace_delta'], d['wrench'] = \
            t, q, dq, tau_ext, nullspace_delta, wrench


class GravityCompensation:
    """τ = g(q) − D q̇ with D = ``joint_damping`` (0 by default: pure compensation)."""

    needs_external_torque = False

    def __init__(self, dyn: Dynamics, joint_damping: float = 0.0):
        self.dyn = dyn
        self.damping = float(joint_damping)

    @classmethod
    def from_params(cls, dyn: Dynamics, p) -> 'GravityCompensation':
        return cls(dyn, p.get('joint_damping', 0.0))

    def configure(self, p) -> None:
        self.damping = float(p.get('joint_damping', 0.0))

    def compute(self, x: LawInput) -> np.ndarray:
        if self.damping == 0.0:
            # g − 0 q̇ (q̇ finite: Dynamics.update checks it): one copy of the model's g
            return self.dyn.raw_terms()[2].copy()
        return self.dyn.gravity() - self.damping * x.dq


class ZeroTorque:
    needs_external_torque = False

    def __init__(self, dyn: Dynamics):
        self.n = dyn.nq

    @classmethod
    def from_params(cls, dyn: Dynamics, p) -> 'ZeroTorque':
        return cls(dyn)

    def configure(self, p) -> None:
        pass

    def compute(self, x: LawInput) -> np.ndarray:
        return np.zeros(self.n)


def _vec(p, key, n):
    v = np.asarray(p[key], dtype=float).reshape(-1)
    return np.full(n, float(v[0])) if v.size == 1 else v


class _TaskTerms:
    """One tick's task-space terms for the tool position task (m = 3) in the
    dynamically consistent decomposition (seed 1, §2.2):
    Λ = (J M⁻¹ Jᵀ)⁻¹, J# = M⁻¹ Jᵀ Λ, N# = I − J# J.

    Per tick only J, J̇ q̇, M⁻¹, J M⁻¹ and Λ are formed (a few small products: numpy's
    per-call overhead, not the flops, is the cost here). J# and N#ᵀ are available
    as properties; the laws apply N#ᵀ to a vector as f − Jᵀ Λ (J M⁻¹ f)
    (`nullspace_torque`) instead of forming the n×n matrix."""

    __slots__ = ('x', 'J', 'Jdqd', 'Minv', 'JMinv', 'Lam', 'nle')

    def __init__(self, dyn: Dynamics, frame: str):
        self.x, self.J, self.Jdqd = dyn.position_task_terms(frame)
        self.Minv = dyn.mass_inverse()
        self.JMinv = self.J @ self.Minv   # = (M⁻¹ Jᵀ)ᵀ, M⁻¹ exactly symmetric
        self.Lam = inv3(self.JMinv @ self.J.T)
        self.nle = dyn.nonlinear()

    @property
    def Jsharp(self) -> np.ndarray:
        return self.JMinv.T @ self.Lam

    @property
    def Nsharp_T(self) -> np.ndarray:
        # M N# M⁻¹ = N#ᵀ: the null-space impedance torque of eqs. (3), (5), (10)
        # with M_d = M is N#ᵀ (B_d q̃̇ + K_d q̃) (q̈_d = 0: q_d is a rest configuration).
        return np.eye(self.J.shape[1]) - self.J.T @ (self.Lam @ self.JMinv)

    def nullspace_torque(self, f: np.ndarray) -> np.ndarray:
        """N#ᵀ f = f − Jᵀ Λ J M⁻¹ f."""
        return f - self.J.T @ (self.Lam @ (self.JMinv @ f))


class _Seed1Law:
    """What Cases I–III share: the tool-position target x_d, the rest configuration
    q_d and the null-space impedance N#ᵀ (B_d q̃̇ + K_d q̃) of eqs. (3), (5), (10).

    Bounds (``law_bounds``, on by default; off, the seed's equations hold exactly as
    printed). They modify what the equations are fed, never their form:
      * the goal x_d (parameter or ee_target) is projected into the workspace
        (command_limits.Workspace; a warning in ``warning``, counted in
        ``target_warnings``);
      * the law follows a reference r(t) that moves from the present tool position
        (at the first tick) to the goal at most ``max_tool_speed`` fast and
        ``max_tool_accel`` hard (command_limits.ReferenceFilter): x_d → r(t);
      * the task error is saturated in norm, x̃ = sat_{e_max}(r − x) along r − x
        (``max_task_error``; kernels.bounds.clip_task_error): in eq. (2) the command
        acceleration K_p x̃ stays ≤ K_p e_max, in (5)/(6) s = x̃̇ + P x̃ alike;
      * a torque beyond a joint's limit is saturated with the task's priority
        (command_limits.priority_saturate): τ = h + α (τ_task + β N#ᵀ f), the
        null-space part scaled first (β), then the task as a whole (α), never clipped
        joint by joint into another direction (``saturated``, ``saturations``);
      * the null-space rest configuration q_d of eq. (3) (parameter, or a law switch's
        explicit q_d) is followed through a rate-limited reference q_r(t)
        (``max_rest_speed``, ``max_rest_accel``; the same ReferenceFilter in joint
        space): q̃ = q_r − q, so a light joint outside the task (the Panda's wrist)
        never springs to a q_d step;
      * B_d of eq. (3) is raised per joint to 2 ζ_min √(K_d M_ii) at least
        (``min_null_damping_ratio``): B_d = 0 leaves the null space undamped;
      * the sampled loop's ceilings per joint, m_i = 1/(M⁻¹)_ii its own inertia and T
        the control period (``nominal_period``): K_d,i ≤ c_K m_i/T², B_d,i ≤ c_B m_i/T
        (``max_stiffness_period_ratio``, ``max_damping_period_ratio``): a damping torque
        −B q̇ applied one period late on a light joint is unstable once B T/m ≳ 1 (B_d
        = 1000, in its range, spun the LWR4's wrist, m_7 = 0.010 kg m², past its speed
        limit); in eq. (2) alike, K_v ≤ c_B/T and K_p ≤ c_K/T² (unit mass).
    """

    _bounded = False
    saturated = False
    saturations = 0
    target_warnings = 0
    warning = ''

    def _configure_common(self, p) -> None:
        n = self.dyn.nq
        self._fid = None  # the tool's frame id, looked up at the first tick (an unknown frame raises there)
        q_goal = np.asarray(p['q_d'], dtype=float)
        qref = getattr(self, 'qref', None)
        # A running law keeps its rest reference where it is: a new q_d is its goal (below)
        q_now = qref.r.copy() if qref is not None and qref.r is not None and q_goal.shape == (n,) else q_goal
        self._Bd_user = _vec(p, 'B_d', n)
        self._Kd_user = _vec(p, 'K_d', n)
        self._set_gains(np.asarray(p['x_d'], dtype=float), q_now, self._Bd_user, self._Kd_user.copy())
        self._configure_bounds(p)
        self._configure_rest(p, q_goal)

    def _configure_rest(self, p, q_goal) -> None:
        """The null-space bounds: the rest reference's rate limit (goal q_goal) and the
        damping-ratio floor (applied at the next tick, `_floor_damping`)."""
        get = p.get if hasattr(p, 'get') else (lambda k, d=None: p[k])
        n = self.dyn.nq
        v = float(get('max_rest_speed', BOUND_DEFAULTS['max_rest_speed']))
        a = float(get('max_rest_accel', BOUND_DEFAULTS['max_rest_accel']))
        self.zeta_min = float(get('min_null_damping_ratio', BOUND_DEFAULTS['min_null_damping_ratio']))
        self.period = float(get('nominal_period', BOUND_DEFAULTS['nominal_period']))
        self.c_damp = float(get('max_damping_period_ratio', BOUND_DEFAULTS['max_damping_period_ratio']))
        self.c_stiff = float(get('max_stiffness_period_ratio', BOUND_DEFAULTS['max_stiffness_period_ratio']))
        qref = getattr(self, 'qref', None)
        if qref is None:
            qref = self.qref = ReferenceFilter(v, a, n)
        qref.v_max, qref.a_max = v, a
        if self._gains is None:
            qref.r, qref.active = None, False     # (sizes the kernels do not take: q_d as given)
        else:
            qref.r = self.q_d                     # the kernels' q_d (a view on G)
            if not (self._bounded and v > 0.0):
                self.q_d[:] = q_goal              # at once
            qref.set_goal(q_goal)
            qref._t = None
        self._damp_dirty = True

    def set_rest(self, q_d) -> None:
        """A new null-space rest configuration q_d: the reference moves to it (bounded),
        or at once with the bounds off."""
        q_d = np.asarray(q_d, dtype=float)
        if self._gains is None or q_d.shape != self.q_d.shape:
            return
        if not (self._bounded and self.qref.v_max > 0.0):
            self.q_d[:] = q_d
        self.qref.set_goal(q_d)
        self.qref._t = None

    def _floor_damping(self) -> None:
        """B_d,i ≥ 2 ζ_min √(K_d,i M_ii(q)) (the null-space damping ratio of each joint at
        least ``min_null_damping_ratio``, M_ii at the tick after the gains changed),
        written into the kernels' B_d (G); with the bounds off B_d as given."""
        self._damp_dirty = False
        if self._gains is None:
            return
        n = self.dyn.nq
        B, K = self._gains[3 + 2 * n:], self._gains[3 + n:3 + 2 * n]
        K[:] = self._Kd_user
        B[:] = self._Bd_user
        if not self._bounded:
            return
        T = self.period
        if T > 0.0 and (self.c_damp > 0.0 or self.c_stiff > 0.0):
            # The sampled loop's ceilings: joint i's own inertia m_i = 1 / (M⁻¹)_ii (the
            # others free): K_d,i ≤ c_K m_i / T², B_d,i ≤ c_B m_i / T (see the class).
            m_eff = 1.0 / np.diag(self.dyn.mass_inverse())
            if self.c_stiff > 0.0:
                K[:] = np.minimum(K, self.c_stiff * m_eff / (T * T))
            if self.c_damp > 0.0:
                B[:] = np.minimum(B, self.c_damp * m_eff / T)
        if self.zeta_min > 0.0:
            m = np.diag(self.dyn.mass())
            B[:] = np.maximum(B, 2.0 * self.zeta_min * np.sqrt(np.maximum(K, 0.0) * m))

    def _bound_rest(self, t: float) -> None:
        """Before the tick's equations: the rest reference q_d(t) and the damping floor."""
        if self.qref.active:
            self.qref.step(t)
        if self._damp_dirty:
            self._floor_damping()

    def _configure_bounds(self, p) -> None:
        get = p.get if hasattr(p, 'get') else (lambda k, d=None: p[k])
        self._bounded = bool(get('law_bounds', True))
        self._tau_max = torque_limits(self.dyn.desc.tau_max, p)
        self.e_max = float(get('max_task_error', BOUND_DEFAULTS['max_task_error']))
        v = float(get('max_tool_speed', BOUND_DEFAULTS['max_tool_speed']))
        a = float(get('max_tool_accel', BOUND_DEFAULTS['max_tool_accel']))
        self.workspace = Workspace.from_params(p)
        ref = getattr(self, 'ref', None)
        if ref is None:
            # B = [r (3) | e_max | on | τ_max (n)]: what the kernels read of the bounds
            # (kernels.laws.seed1_impedance); r is the filter's own array (a view on B).
            self._B = np.zeros(5 + self.dyn.nq)
            ref = self.ref = ReferenceFilter(v, a)
            ref.r = self._B[:3]
            self._started = False
        ref.v_max, ref.a_max = v, a
        B = self._B
        B[3], B[4] = self.e_max, 1.0 if self._bounded else 0.0
        if self._tau_max.size == B.size - 5:
            B[5:] = self._tau_max
        x_d = tuple(np.asarray(p['x_d'], dtype=float).reshape(-1).tolist())
        goal = getattr(self, '_goal_param', None)
        self._goal_param = x_d
        if goal is None or x_d != goal:
            self.set_target(x_d)          # a new x_d: the goal (an ee_target before it is replaced)
        else:
            self.x_d = self._goal         # the gains changed: the goal is kept

    def set_target(self, x_d) -> None:
        """A new goal x_d (ee_target, parameter x_d): projected into the workspace; the
        reference moves to it (bounded), or at once with the bounds off."""
        x_d = np.asarray(x_d, dtype=float)
        if self._bounded and x_d.shape == (3,):
            x_d, self.warning = self.workspace.project(x_d)
            if self.warning:
                self.target_warnings += 1
            self.ref.set_goal(x_d)
            self.ref._t = None
        if not (self._bounded and self._started):
            self._set_gains(np.asarray(x_d, dtype=float), self.q_d, self.Bd, self.Kd)
        self._goal = self.x_d = np.array(x_d, dtype=float)

    def _bound_reference(self, t: float, p) -> None:
        """Before the tick's equations: the reference r(t) (B[:3], read by the kernels,
        which saturate the task error x̃ = sat(r − x) themselves)."""
        ref = self.ref
        if not self._started:
            self._started = True
            ref.reset(p if ref.v_max > 0.0 else self.x_d)   # the first tick: from the present tool position
        if ref.active:
            if ref.v_max <= 0.0:
                ref.reset(self.x_d)           # no rate limit: the goal at once
            else:
                ref.step(t)

    def _reference_point(self, x: np.ndarray) -> np.ndarray:
        """What the numpy path takes the task error from: x_d with the bounds off, else
        x + sat_{e_max}(r − x) (the kernels' `_bounded_reference`)."""
        if not self._bounded or not self._started:
            return self._xr
        d = self.ref.r - x
        nrm = float(np.sqrt(d @ d))
        if self.e_max > 0.0 and nrm > self.e_max:
            d = d * (self.e_max / nrm)
        return x + d

    def _bound_torque(self, x: LawInput, tau: np.ndarray, exceeded=None) -> np.ndarray:
        """τ within the joint limits with the task's priority (see the class);
        ``exceeded``: the kernel's verdict, else it is checked here."""
        if exceeded is None:
            exceeded = not np.all(np.abs(tau) <= self._tau_max)
        if not exceeded:
            self.saturated = False
            return tau
        if not np.all(np.isfinite(tau)):
            return tau                        # the command limiter refuses it (hold torque)
        T = _TaskTerms(self.dyn, self.frame)
        tau_null = T.nullspace_torque(self._joint_impedance(x))
        tau_task = tau - T.nle - tau_null
        out, self.priority_level = priority_saturate(T.nle, tau_task, tau_null, self._tau_max)
        self.saturated = True
        self.saturations += 1
        return out

    def _set_gains(self, x_d, q_d, Bd, Kd) -> None:
        """x_d, q_d, B_d, K_d become views on one new array G = [x_d | q_d | K_d | B_d],
        what the kernels read (one argument for four). Of other sizes they are kept as
        given (G = None) and the numpy path decides, as before."""
        n = self.dyn.nq
        if x_d.shape == (3,) and q_d.shape == Bd.shape == Kd.shape == (n,):
            G = np.concatenate((x_d, q_d, Kd, Bd))
            self._xr, self.q_d, self.Kd, self.Bd = G[:3], G[3:3 + n], G[3 + n:3 + 2 * n], G[3 + 2 * n:]
            self._gains = G
        else:
            self._xr, self.q_d, self.Bd, self.Kd, self._gains = x_d, q_d, Bd, Kd, None
        qref = getattr(self, 'qref', None)
        if qref is not None and self._gains is not None:
            qref.r = self.q_d      # the rest reference lives in the new G
        self._damp_dirty = True
        self.x_d = self._xr   # the goal (`set_target` makes it its own array); _xr: x_d as the kernels read it

    def _joint_impedance(self, x: LawInput) -> np.ndarray:
        """f = B_d q̃̇ + K_d q̃ (q̇_d = 0), before the projection N#ᵀ."""
        return self.Kd * (self.q_d - x.q) - self.Bd * x.dq

    def _nullspace(self, T: _TaskTerms, x: LawInput) -> np.ndarray:
        return T.nullspace_torque(self._joint_impedance(x))


class NullSpaceImpedance(_Seed1Law):
    """Resolved-acceleration task control with null-space impedance.

    Case I (seed 1, eqs. 2–3), with J† = J# (the M-weighted right inverse, so that
    N = N# and M N M_d⁻¹ = N#ᵀ for M_d = M):
        τ = Jᵀ Λ (ẍ_c − J̇ q̇) + N#ᵀ (B_d q̃̇ + K_d q̃) + C q̇ + g,
        ẍ_c = ẍ_d + K_v x̃̇ + K_p x̃,   x̃ = x_d − x,  q̃ = q_d − q  (x_d, q_d constant)
    Case III (eq. 10) adds − Jᵀ J#ᵀ r with r the momentum residual of eq. (8)
    (``use_residual``): with r → τ_ext the main task no longer sees the push.
    Gains are scalars times the identity (seed: K_p = 2000, K_v = 90, B_d = 0.4,
    K_d = 8).
    Bounds (`_Seed1Law`, docs/SEED1.md): in eq. (2) x_d → r(t) (rate-limited
    reference, goal in the workspace) and x̃ → sat_{e_max}(r − x), so
    ‖K_p x̃‖ ≤ K_p·max_task_error; τ saturated with the task's priority over N#ᵀ f;
    K_v raised to 2 ζ_min √K_p at least (``min_task_damping_ratio``).
    """

    def __init__(self, dyn: Dynamics, frame: str, p, *, use_residual: bool):
        self.dyn, self.frame = dyn, frame
        self.needs_external_torque = use_residual
        self.estimate = None
        self.configure(p)

    @classmethod
    def from_params(cls, dyn, p, *, use_residual=False):
        return cls(dyn, p['tool_frame'], p, use_residual=use_residual)

    def configure(self, p) -> None:
        self._configure_common(p)
        self.Kp, self.Kv = float(p['K_p']), float(p['K_v'])
        # The task's damping floor (bounds on): the closed loop of eq. (2) per axis is
        # x̃̈ + K_v x̃̇ + K_p x̃ = 0, damping ratio K_v / (2 √K_p); K_v is raised to
        # 2 ζ_min √K_p at least (``min_task_damping_ratio``): K_v = 0 (in its range)
        # leaves the task undamped and the tool oscillates for good.
        get = p.get if hasattr(p, 'get') else (lambda k, d=None: p[k])
        zeta = float(get('min_task_damping_ratio', BOUND_DEFAULTS['min_task_damping_ratio']))
        if self._bounded:
            T = self.period
            if T > 0.0 and self.c_stiff > 0.0:
                self.Kp = min(self.Kp, self.c_stiff / (T * T))
            if T > 0.0 and self.c_damp > 0.0:
                self.Kv = min(self.Kv, self.c_damp / T)
            if zeta > 0.0:
                self.Kv = max(self.Kv, 2.0 * zeta * math.sqrt(max(self.Kp, 0.0)))

    def compute(self, x: LawInput) -> np.ndarray:
        # The tick's algebra below in one compiled call (kernels.laws.seed1_impedance);
        # the numpy form (`_compute_numpy`) decides whatever the kernel does not take:
        # a singular or non-finite J M⁻¹ Jᵀ (inv3 raises as before), missing τ_ext, a
        # wrong size or type.
        dyn = self.dyn
        if self._fid is None:
            self._fid = dyn.frame_id(self.frame)
        p, J6, a6 = dyn.frame_terms(self._fid)
        if self._bounded and (self.ref.active or not self._started):
            self._bound_reference(x.t, p)     # (at rest on the goal: nothing to move)
        if self._damp_dirty or self.qref.active:
            self._bound_rest(x.t)
        M, nle, _ = dyn.raw_terms()
        use_r = self.needs_external_torque
        try:
            out = _k.seed1_impedance(J6, a6, p, M, nle, self._gains, x.q, x.dq, self.Kp, self.Kv,
                                     x.tau_ext if use_r else nle, use_r, self._B)
        except TypeError:
            out = None
        n = dyn.nq
        if out is None or not (out[n + 3] != 0.0 and math.isfinite(out[n + 3])):   # out = [τ | x̃ | det | exceeded]
            tau = self._compute_numpy(x)
            return self._bound_torque(x, tau) if self._bounded else tau
        self.task_error = out[n:n + 3]
        if out[n + 4] != 0.0:
            return self._bound_torque(x, out[:n], True)
        if self.saturated:
            self.saturated = False
        return out[:n]

    def _compute_numpy(self, x: LawInput) -> np.ndarray:
        T = _TaskTerms(self.dyn, self.frame)
        J = T.J
        e = self._reference_point(T.x) - T.x
        # τ = Jᵀ Λ (K_p x̃ + K_v x̃̇ − J̇ q̇) + N#ᵀ f + h  with N#ᵀ f = f − Jᵀ Λ J M⁻¹ f and,
        # for Case III, − Jᵀ J#ᵀ r = − Jᵀ Λ J M⁻¹ r: one Jᵀ Λ (...) for all task-space terms.
        f = self._joint_impedance(x)
        g = f + x.tau_ext if self.needs_external_torque else f
        w = self.Kp * e - self.Kv * (J @ x.dq) - T.Jdqd - T.JMinv @ g
        tau = J.T @ (T.Lam @ w)
        tau += f
        tau += T.nle
        self.task_error = e
        return tau


class TaskObserver(_Seed1Law):
    """Theorem 1 of seed 1 (Case II): eq. (5) with the task-error observer (6).

        τ = Jᵀ Λ (ẍ_d + P x̃̇ − J̇ q̇) + Jᵀ (½ Λ̇ + K) s − Jᵀ J#ᵀ τ̂
            + M N# (q̈_d + M⁻¹ (B_d q̃̇ + K_d q̃)) + C q̇ + g,        s = x̃̇ + P x̃,
        dτ̂/dt = − Γ_f J# s.
    The extracted eq. (5) lost the factor s of its second term; it is restored from
    the derivation: with it, Λ ṡ + (½ Λ̇ + K) s = − J#ᵀ (τ_ext − τ̂), and
    V = ½ sᵀ Λ s + ½ τ̃ᵀ Γ_f⁻¹ τ̃ gives V̇ = − sᵀ K s for constant τ_ext (docs/SEED1.md).
    Discrete time: Λ̇ is the backward difference of Λ over the sample interval
    (0 at the first tick); τ̂ is updated from the previous tick's J# s, so τ̂ used at
    tick k depends only on ticks < k. ``observer_discretization`` reads eq. (6):
    'per_sample' (default) τ̂ₖ₊₁ = τ̂ₖ − Γ_f J# sₖ once per control sample (Γ_f a
    per-sample gain, continuous equivalent Γ_f/Δt), 'continuous' explicit Euler
    τ̂ₖ₊₁ = τ̂ₖ − Δt Γ_f J# sₖ (Γ_f in 1/s). docs/SEED1.md derives both and their
    adaptation rates. Seed: P = 25, K = 80, Γ_f = 0.125 (scalars times the identity),
    B_d, K_d as in Case I.
    Bounds (`_Seed1Law`, docs/SEED1.md): in eq. (5) x_d → r(t) and
    x̃ → sat_{e_max}(r − x) (s = x̃̇ + P x̃ with it), τ saturated with the task's
    priority; anti-windup of eq. (6): τ̂ is not updated while the last command
    was saturated (τ̂ held).
    """

    needs_external_torque = False

    def __init__(self, dyn: Dynamics, frame: str, p):
        self.dyn, self.frame = dyn, frame
        self.estimate = np.zeros(dyn.nq)
        self._prev = None  # (t, Λ, J# s) of the last tick, or (t, the kernel's array holding them)
        self._no_prev = np.zeros(3 * dyn.nq + 14)  # the kernel's `prev` at the first tick (not read)
        self.configure(p)

    @classmethod
    def from_params(cls, dyn, p):
        return cls(dyn, p['tool_frame'], p)

    def configure(self, p) -> None:
        self._configure_common(p)
        self.P, self.K, self.Gf = float(p['P']), float(p['K']), float(p['Gamma_f'])
        self.per_sample = p.get('observer_discretization', 'per_sample') == 'per_sample'

    def _observer_step(self, dt: float) -> float:
        """c of τ̂ₖ₊₁ = τ̂ₖ − c J# sₖ: Γ_f per sample, or Δt Γ_f (explicit Euler)."""
        return self.Gf if self.per_sample else dt * self.Gf

    def compute(self, x: LawInput) -> np.ndarray:
        # The tick below in one compiled call (kernels.laws.seed1_task_observer), the τ̂
        # update included; the numpy form (`_compute_numpy`) decides whatever the kernel
        # does not take (a singular or non-finite J M⁻¹ Jᵀ, a wrong size or type), before
        # anything is changed.
        dyn = self.dyn
        if self._fid is None:
            self._fid = dyn.frame_id(self.frame)
        p, J6, a6 = dyn.frame_terms(self._fid)
        n = dyn.nq
        prev = self._prev
        if prev is None:
            have, prev_out, dt = False, self._no_prev, 0.0
        elif len(prev) == 2:                  # (t, the kernel's array of that tick)
            dt = x.t - prev[0]
            have, prev_out = dt > 0, prev[1]
        else:                                 # (t, Λ, J# s) of a tick the numpy path did
            dt = x.t - prev[0]
            have, prev_out = dt > 0, np.concatenate(
                (np.zeros(n + 3), prev[2], np.zeros(n), prev[1].ravel(), [0.0, 0.0]))
        if self._bounded and (self.ref.active or not self._started):
            self._bound_reference(x.t, p)     # (at rest on the goal: nothing to move)
        if self._damp_dirty or self.qref.active:
            self._bound_rest(x.t)
        # Anti-windup: while the last command was saturated (the task could not get the
        # torque it asked for), τ̂ is not integrated (c = 0: eq. (6) frozen).
        c = 0.0 if self.saturated else self._observer_step(dt)
        try:
            out = _k.seed1_task_observer(J6, a6, p, *dyn.raw_terms()[:2], self._gains, x.q, x.dq, self.P, self.K,
                                         self.estimate, prev_out, float(dt), c, have, self._B)
        except TypeError:
            out = None
        if out is None or not (out[3 * n + 12] != 0.0 and math.isfinite(out[3 * n + 12])):
            tau = self._compute_numpy(x)     # out = [τ | x̃ | J# s | τ̂ | Λ | det | exceeded]
            return self._bound_torque(x, tau) if self._bounded else tau
        if have:
            self.estimate = out[2 * n + 3:3 * n + 3]
        self._prev = (x.t, out)
        self.task_error = out[n:n + 3]
        if out[3 * n + 13] != 0.0:
            return self._bound_torque(x, out[:n], True)
        if self.saturated:
            self.saturated = False
        return out[:n]

    def _prev_terms(self):
        """(t, Λ, J# s) of the last tick, from either form of `_prev`."""
        if len(self._prev) == 3:
            return self._prev
        n, (t, out) = self.dyn.nq, self._prev
        return t, out[3 * n + 3:3 * n + 12].reshape(3, 3), out[n + 3:2 * n + 3]

    def _compute_numpy(self, x: LawInput) -> np.ndarray:
        T = _TaskTerms(self.dyn, self.frame)
        J, Lam = T.J, T.Lam
        e = self._reference_point(T.x) - T.x
        de = -(J @ x.dq)
        s = de + self.P * e
        Lam_dot = None  # 0 at the first tick
        if self._prev is not None:
            t_prev, Lam_prev, Js_prev = self._prev_terms()
            dt = x.t - t_prev
            if dt > 0:
                Lam_dot = (Lam - Lam_prev) / dt
                if not self.saturated:        # anti-windup (see compute)
                    self.estimate = self.estimate - self._observer_step(dt) * Js_prev
        # τ = Jᵀ [Λ (P x̃̇ − J̇ q̇ − J M⁻¹ (τ̂ + f)) + (½ Λ̇ + K) s] + f + h, with the
        # null-space term N#ᵀ f = f − Jᵀ Λ J M⁻¹ f and − Jᵀ J#ᵀ τ̂ = − Jᵀ Λ J M⁻¹ τ̂ merged.
        f = self._joint_impedance(x)
        inner = Lam @ (self.P * de - T.Jdqd - T.JMinv @ (self.estimate + f)) + self.K * s
        if Lam_dot is not None:
            inner += 0.5 * (Lam_dot @ s)
        tau = J.T @ inner
        tau += f
        tau += T.nle
        self._prev = (x.t, Lam, T.JMinv.T @ (Lam @ s))
        self.task_error = e
        return tau


def _exp3(w: np.ndarray) -> np.ndarray:
    """Rodrigues: exp([w]x) = I + sin θ/θ K + (1 − cos θ)/θ² K², K = [w]x, in Python
    scalars (one array built; the numpy form costs ~10 small-array calls). The sampler
    uses its kernel form (kernels.nullspace.exp3); this one is test_kernels_scbf's reference."""
    x, y, z = w.tolist()
    th = math.sqrt(x * x + y * y + z * z)
    if th < 1e-12:
        a, b = 1.0, 0.0
    else:
        a, b = math.sin(th) / th, (1.0 - math.cos(th)) / th ** 2
    xx, yy, zz, xy, xz, yz = x * x, y * y, z * z, x * y, x * z, y * z
    # K² = w wᵀ − θ² I
    return np.array(((1.0 - b * (yy + zz), b * xy - a * z, b * xz + a * y),
                     (b * xy + a * z, 1.0 - b * (xx + zz), b * yz - a * x),
                     (b * xz - a * y, b * yz + a * x, 1.0 - b * (xx + yy))))


class PoseTrajectory:
    """Timed tool poses, interpolated with a minimum-jerk profile
    s(τ) = 10τ³ − 15τ⁴ + 6τ⁵ (zero velocity and acceleration at each waypoint):
    position linearly in s, orientation along the geodesic R_i exp(s log(R_iᵀ R_{i+1})).
    Holds the first pose before the first time and the last after the end.
    ``waypoints``: flat list of (t, x, y, z, qx, qy, qz, qw) per waypoint, world."""

    def __init__(self, waypoints):
        w = np.asarray(waypoints, dtype=float).reshape(-1)
        if w.size == 0 or w.size % 8:
            raise ValueError(f'pose waypoints need 8 numbers each (t, x, y, z, qx, qy, qz, qw), got {w.size}')
        w = w.reshape(-1, 8)
        if not np.all(np.isfinite(w)) or np.any(np.diff(w[:, 0]) <= 0):
            raise ValueError('pose waypoint times must be finite and strictly increasing')
        self.t = w[:, 0]
        self.p = w[:, 1:4]
        self.R = [matrix_from_quat(x) for x in w[:, 4:8]]
        # Per segment (constant): Δp, the body-axes rotation vector w_i = log(R_iᵀ R_{i+1})
        # and R_i w_i (world axes), so a sample costs one exp.
        self._dp = np.diff(self.p, axis=0)
        self._w = [_log3(self.R[i].T @ self.R[i + 1]) for i in range(len(self.R) - 1)]
        self._Rw = [self.R[i] @ self._w[i] for i in range(len(self.R) - 1)]
        # The same as stacked float arrays for the kernel (kernels.nullspace.pose_reference).
        self._P = np.ascontiguousarray(self.p)
        self._Rs = np.array(self.R, dtype=float).reshape(-1, 3, 3)
        self._W = np.array(self._w, dtype=float).reshape(-1, 3)
        self._RW = np.array(self._Rw, dtype=float).reshape(-1, 3)
        self._noQ = np.empty((0, 0))
        self._noq = np.empty(0)

    def __len__(self):
        return len(self.t)

    def sample(self, t: float):
        """(p_D [m], R_D, v_D [m/s], ω_D [rad/s]) at time t [s], world axes.

        s = s((t − t_i)/T_i), ṡ = 30 τ² (1 − τ)² / T_i on the segment holding t:
        p_D = p_i + s Δp_i, R_D = R_i exp(s w_i), v_D = ṡ Δp_i, ω_D = ṡ R_i w_i (one kernel,
        kernels.nullspace.pose_reference)."""
        return self.reference(t)[:4]

    def reference(self, t: float, Q=None):
        """(p_D, R_D, v_D, ω_D, q_D) at time t: `sample` and, with Q (one row per
        waypoint, e.g. q_D of each waypoint), Q interpolated with the same s (else None)."""
        p, R, v, w = np.empty(3), np.empty((3, 3)), np.empty(3), np.empty(3)
        qD = np.empty(Q.shape[1]) if Q is not None else None
        if not _kn.pose_reference(float(t), self.t, self._P, self._Rs, self._dp, self._W, self._RW,
                                  self._noQ if Q is None else Q, p, R, v, w, self._noq if qD is None else qD):
            raise ValueError(f'PoseTrajectory: time must be a number, got {t!r}')
        return p, R, v, w, qD


class CartesianNullspaceCompliance:
    """Seed 2, §III: Cartesian impedance of the tool pose plus null-space compliance.

        τ = Jᵀ (K Δξ + D (ξ̇_D − ξ̇)) + g(q) + Nᵀ ((k_n + Δk_n) Z Δq − (d_n + Δd_n) v_N)

    Eqs. (14) and (8), (15), (25). J is the 6×7 pose Jacobian (world axes), Δξ the
    pose error [p_D − p; log(R_D Rᵀ)] (a proper orientation error: the rotation
    vector of R_D Rᵀ, exact for large errors, equal to the quaternion-error form to
    first order), K = diag(K_t I, K_r I), D = diag(D_t I, D_r I). The virtual
    inertia is the robot's own (no inertia shaping) and, as in eqs. (13) and (17),
    C q̇ is not compensated; G_ξ and the null-space gravity together are g(q).
    Eq. (14) is written for a fixed reference; along a moving reference the damping
    acts on the velocity error ξ̇_D − ξ̇ (documented addition, zero at rest).
    With ``decouple_task`` (default) the Coriolis/centrifugal terms that couple the
    null-space motion into the task are compensated, as §II-B says full decoupling
    needs: + Jᵀ Λ (J M⁻¹ C q̇ − J̇ q̇); the task then ignores the null-space motion.
    Z, N, v_N: Park's decomposition (robot_impedance.control.nullspace, eqs. 3–6, W = M).
    q_D: eq. (16), the configuration closest to q_mid with the tool at each waypoint
    pose, solved once per waypoint; between waypoints it is interpolated with the
    same minimum-jerk s (a documented simplification: exact at the waypoints).
    Variants (parameter ``nullspace``): 'none' — no null-space motion (k_n = 0, the
    null space only damped by d_n so it does not drift); 'compliance' — eq. (15) with
    constant k_n, d_n; 'scbf' — eq. (15) with k_n + Δk_n, d_n + Δd_n from the
    supervisor (``needs_supervisor``).
    """

    needs_external_torque = False
    target_warnings = 0
    warning = ''
    _ticked = False
    # The tool's pose Jacobian (6, n) of the last tick, at the Dynamics state it ran on
    # (None before the first): for a caller that needs it at that state too (the
    # predictive supervisor's margin), instead of a second Pinocchio query of the same
    # numbers.
    tool_jacobian = None

    def __init__(self, dyn: Dynamics, frame: str, p):
        self.dyn, self.frame = dyn, frame
        self._solver_dyn = Dynamics(dyn.desc)
        self.tracker = NullBasisTracker()
        self.traj = None
        self.q_D_waypoints = None
        self._terms = None
        self._last = None   # (kernel output, M_N, v_N) of the last kernel tick; `terms` built from it on demand
        self._fid = None    # the tool's frame id and a view on its rotation, at the first tick
        self._R = None
        self.estimate = None
        self.configure(p)

    @property
    def terms(self):
        """NullSpaceTerms of the last tick (None before the first). The kernel tick only
        keeps its output array: the terms are built from it at the first read."""
        if self._terms is None and self._last is not None:
            out, m_n, v = self._last
            n = self.dyn.nq
            # Z and N: rows of one read-only view on the kernel's output (the views of a
            # read-only view are read-only: one setflags for both); M_N and v_N views on one
            # read-only pair. The same arrays as _terms_r1 builds, ~3 µs less.
            zn = out[n + 6:3 * n + 6].reshape(2, n)
            zn.setflags(write=False)
            mv = np.array((m_n, v))
            mv.setflags(write=False)
            t = object.__new__(NullSpaceTerms)
            t.__dict__.update(Z=zn[:1], N=zn[1:], v_N=mv[1:], M_N=mv[:1].reshape(1, 1), lambda_max=m_n)
            self._terms = t
        return self._terms

    @terms.setter
    def terms(self, value):
        self._terms, self._last = value, None

    @classmethod
    def from_params(cls, dyn, p):
        return cls(dyn, p['tool_frame'], p)

    def configure(self, p) -> None:
        self.Kt, self.Kr = float(p['K_t']), float(p['K_r'])
        self.Dt, self.Dr = float(p['D_t']), float(p['D_r'])
        self._K6 = np.array((self.Kt,) * 3 + (self.Kr,) * 3)
        self._D6 = np.array((self.Dt,) * 3 + (self.Dr,) * 3)
        self._KD = np.concatenate((self._K6, self._D6))  # the kernel's gains argument
        self.k_n, self.d_n = float(p['k_n']), float(p['d_n'])
        self.decouple = bool(p.get('decouple_task', True))
        self.variant = p['nullspace']
        self.needs_supervisor = self.variant == 'scbf'
        get = p.get if hasattr(p, 'get') else (lambda k, d=None: p[k])
        self._bounded = bool(get('law_bounds', True))
        self.workspace = Workspace.from_params(p)
        self.v_max = float(get('max_tool_speed', BOUND_DEFAULTS['max_tool_speed']))
        self.a_max = float(get('max_tool_accel', BOUND_DEFAULTS['max_tool_accel']))
        self.w_max = float(get('max_tool_rotation_speed', BOUND_DEFAULTS['max_tool_rotation_speed']))
        self.sigma_min = float(get('min_reach_sigma', BOUND_DEFAULTS['min_reach_sigma']))
        wp = tuple(p['pose_waypoints'])
        if self.traj is None or wp != getattr(self, '_wp_param', None):
            self._wp_param = self._wp = wp
            self.traj = PoseTrajectory(wp) if len(wp) >= 8 else None
            self.q_D_waypoints = None  # solved again from the next state

    def set_target(self, x_d) -> None:
        """A new tool position goal (ee_target): one waypoint at the orientation the
        reference ends with, reached as `_bound_waypoints` says."""
        x_d = np.asarray(x_d, dtype=float).reshape(3)
        if self.traj is not None:
            quat = quat_from_matrix(self.traj.R[-1])
        else:
            quat = quat_from_matrix(self.dyn.frame_pose(self.frame)[1]) if self.dyn.q is not None else \
                np.array([0.0, 0.0, 0.0, 1.0])
        self._wp = (0.0, *x_d.tolist(), *np.asarray(quat, dtype=float).tolist())
        self.traj = PoseTrajectory(self._wp)
        self.q_D_waypoints = None

    def _bound_waypoints(self, t: float) -> None:
        """Bounds of the tool reference (``law_bounds``; docs/SEED2.md): each waypoint
        position is projected into the workspace (command_limits.Workspace, a warning);
        waypoints given to a running law (a new ``pose_waypoints``, an ee_target) are
        reached from the present tool pose at the present time t, each segment lasting
        at least T = max(1.875 d / v_max, √(5.77 d / a_max), 1.875 θ / ω_max) (d, θ: its
        distance and rotation angle; the minimum-jerk profile's peak speed is 1.875 d/T,
        its peak acceleration 5.77 d/T²): the reference moves no faster than
        ``max_tool_speed``, ``max_tool_accel``, ``max_tool_rotation_speed``."""
        w = np.asarray(self._wp, dtype=float).reshape(-1, 8).copy()
        why = ''
        for row in w:
            row[1:4], note = self.workspace.project(row[1:4])
            why = why or note
        if why:
            self.target_warnings += 1
            self.warning = why
        if self._ticked:
            p0, R0 = self.dyn.frame_pose(self.frame)
            rows = [np.concatenate(([t], p0, quat_from_matrix(R0)))]
            for row in w:
                prev = rows[-1]
                d = float(np.linalg.norm(row[1:4] - prev[1:4]))
                Ra, Rb = matrix_from_quat(prev[4:8]), matrix_from_quat(row[4:8])
                th = float(np.linalg.norm(_log3(Ra.T @ Rb)))
                T = 1e-3
                if self.v_max > 0.0:
                    T = max(T, 1.875 * d / self.v_max, math.sqrt(5.77 * d / self.a_max))
                if self.w_max > 0.0:
                    T = max(T, 1.875 * th / self.w_max)
                row = row.copy()
                row[0] = max(row[0], prev[0] + T)
                rows.append(row)
            w = np.array(rows)
        self.traj = PoseTrajectory(w.reshape(-1))

    def _prepare(self, q, t: float = 0.0) -> None:
        """At the first tick: the reference (the current tool pose when no waypoints
        are given) and q_D of every waypoint (eq. 16)."""
        if self.traj is None:
            p, R = self.dyn.frame_pose(self.frame)
            self.traj = PoseTrajectory(np.concatenate(([0.0], p, quat_from_matrix(R))))
        elif self._bounded:
            self._bound_waypoints(t)
        sd = self._solver_dyn
        q0 = np.asarray(q, dtype=float)
        out = []
        moved = False
        running = self._bounded and self._ticked
        for i in range(len(self.traj)):
            try:
                q0 = self._solve_waypoint(sd, self.traj.p[i], self.traj.R[i], q0, running and i > 0)
            except QDSolveError:
                if not (running and i > 0):
                    raise
                # A pose given to a running law that no configuration reaches well away
                # from a singularity (e.g. a workspace boundary point at the orientation
                # kept, where the arm would be stretched out): the waypoint is moved back
                # along the segment from the one before to the farthest point that is
                # reached with σ_min(J(q_D)) ≥ min_reach_sigma (bisection), and reported.
                a, b, p0 = 0.0, 1.0, self.traj.p[i - 1].copy()
                d = self.traj.p[i] - p0
                q_ok = q0
                for _ in range(12):
                    m = 0.5 * (a + b)
                    try:
                        q_ok = self._solve_waypoint(sd, p0 + m * d, self.traj.R[i], q0, True)
                        a = m
                    except QDSolveError:
                        b = m
                self.traj.p[i] = p0 + a * d
                moved = True
                q0 = q_ok
                self.target_warnings += 1
                self.warning = (f'tool waypoint {i} is not reachable at its orientation away from a singularity: '
                                f'stopping at {np.round(self.traj.p[i], 4).tolist()}')
            out.append(q0)
        if moved:
            w = np.column_stack((self.traj.t, self.traj.p, [quat_from_matrix(R) for R in self.traj.R]))
            self.traj = PoseTrajectory(w.reshape(-1))
        self.q_D_waypoints = np.array(out)

    def _solve_waypoint(self, sd, p, R, q0, margin: bool) -> np.ndarray:
        """q_D of one waypoint pose (eq. 16, solve_qD from q0); with ``margin`` (a waypoint
        given to a running law) a q_D whose pose Jacobian has its smallest singular value
        below ``min_reach_sigma`` is refused as unreachable too (QDSolveError): at the
        reach boundary the arm is stretched out, J loses rank and the law's joint speeds
        grow as ‖ξ̇‖ / σ_min, beyond the robot's limits (the Panda's elbow at 2.3 rad/s,
        limit 2.175)."""
        qD = solve_qD(sd, self.frame, (p, R), q0=q0)
        if margin and self.sigma_min > 0.0:
            sd.update(qD, np.zeros_like(qD))     # (the solver's own model: nothing else reads its state)
            sigma = float(np.linalg.svd(sd.frame_jacobian(self.frame, 'pose'), compute_uv=False)[-1])
            if sigma < self.sigma_min:
                raise QDSolveError(f'q_D has sigma_min(J) = {sigma:.4g} < min_reach_sigma {self.sigma_min}')
        return qD

    def q_D(self, t: float) -> np.ndarray:
        tr, Q = self.traj, self.q_D_waypoints
        if t <= tr.t[0] or len(tr.t) == 1:
            return Q[0]
        if t >= tr.t[-1]:
            return Q[-1]
        i = int(np.searchsorted(tr.t, t, side='right') - 1)
        tau = (t - tr.t[i]) / (tr.t[i + 1] - tr.t[i])
        s = tau ** 3 * (10 - 15 * tau + 6 * tau ** 2)
        return Q[i] + s * (Q[i + 1] - Q[i])

    def nominal(self, x: LawInput):
        """(τ without the null-space delta, NullSpaceTerms, Δq): what the supervisor
        needs (its k^d is τ − g)."""
        return self._tick(x, None)

    def _tick(self, x: LawInput, delta, terms: bool = True):
        """(τ, NullSpaceTerms, Δq) of this tick, τ including Nᵀ(Δk_n Z Δq − Δd_n v_N) for
        delta = (Δk_n, Δd_n) (eq. 25), none for delta None; with ``terms`` False (compute)
        the NullSpaceTerms are not built (None returned; `terms` builds them on demand).

        F = K Δξ + D (ξ̇_D − ξ̇), K = diag(K_t I, K_r I), D = diag(D_t I, D_r I), and with
        ``decouple``: seed 2 §II-B, decoupled task and null-space dynamics need a
        compensation of the Coriolis/centrifugal cross terms. τ_c = Jᵀ Λ (J M⁻¹ C q̇ − J̇ q̇)
        makes the task closed loop exactly Λ ξ̈ = K Δξ + D (ξ̇_D − ξ̇) + (external), free of
        the null-space velocity; the virtual inertia stays the robot's own Λ (no inertia
        shaping). Jᵀ F and τ_c share one product with Jᵀ. Z from this tick's J
        (null_basis), N, v_N of Park's decomposition (eqs. 5, 6, W = M).
        r = 1 (a 7-joint arm, 6-D pose task): one kernel
        (nullspace.cartesian_compliance_tick); otherwise the numpy form below.
        Per tick (r = 1) the whole of it, the reference included, is one kernel on the
        model's raw terms (kernels.nullspace.cartesian_law_tick: no M⁻¹, no copies);
        whatever it does not take (a NaN time, an exactly singular J M⁻¹ Jᵀ, a wrong
        type or size) is decided by `_tick_parts`, which raises as before.
        """
        dyn = self.dyn
        if self.q_D_waypoints is None:
            self._prepare(x.q, x.t)
        self._ticked = True
        fid = self._fid
        if fid is None:
            fid = self._fid = dyn.frame_id(self.frame)
            # data.oMf[fid].rotation views the placement in the model's buffer, which every
            # update rewrites in place (as Dynamics.frame_terms' origin): taken once.
            self._R = dyn.data.oMf[fid].rotation
            self._R.setflags(write=False)
        p, J, jdq = dyn.frame_terms(fid)
        self.tool_jacobian = J
        if J.shape[1] - J.shape[0] == 1:
            M, nle, g = dyn.raw_terms()
            k_n = 0.0 if self.variant == 'none' else self.k_n
            dk, dd = (0.0, 0.0) if delta is None else (delta[0], delta[1])
            n = J.shape[1]
            out = np.empty(4 * n + 6)
            tr = self.traj
            try:
                zn, fro2, m_n, v, code = _kn.cartesian_law_tick(
                    x.t, tr.t, tr._P, tr._Rs, tr._dp, tr._W, tr._RW, self.q_D_waypoints, J, jdq, p, self._R, M, nle,
                    g, x.q, x.dq, self._KD, self.decouple, k_n, self.d_n, dk, dd, COND_TOL, out)
            except TypeError:
                code = -1
            if code == _kn.LAW_RANK_CHECK:
                _check_r1(J, zn, fro2, COND_TOL)   # null_basis' exact tests (ValueError, SingularJacobianError)
                code = _kn.LAW_OK
            if code == _kn.LAW_OK:
                self._terms, self._last = None, (out, m_n, v)
                self.task_error = out[n:n + 6]
                return out[:n], self.terms if terms else None, out[3 * n + 6:]
        return self._tick_parts(x, delta)

    def _tick_parts(self, x: LawInput, delta):
        """`_tick` from the model's accessors: for r = 1 through
        nullspace.cartesian_compliance_tick (M⁻¹, copies), otherwise the numpy form below.
        What decides whatever kernels.nullspace.cartesian_law_tick refuses."""
        dyn = self.dyn
        p_D, R_D, v_D, w_D, q_D = self.traj.reference(x.t, self.q_D_waypoints)  # q_D(t): eq. (16), interpolated
        J = self.tool_jacobian = dyn.frame_jacobian(self.frame, 'pose')
        k_n = 0.0 if self.variant == 'none' else self.k_n
        q = np.asarray(x.q, dtype=float)
        dq = np.asarray(x.dq, dtype=float)
        if J.shape[1] - J.shape[0] == 1:
            jdq = dyn.frame_jdot_qdot(self.frame, 'pose') if self.decouple else None
            tau, e, self.terms, dq_err = cartesian_compliance_tick(
                dyn, J, jdq, dyn.frame_pose(self.frame), (p_D, R_D, v_D, w_D), q, dq, q_D, self._K6,
                self._D6, self.decouple, k_n, self.d_n, delta)
            self.task_error = e
            return tau, self.terms, dq_err
        e = pose_error(dyn, self.frame, (p_D, R_D), 'pose')
        F = self._K6 * e + self._D6 * (np.concatenate((v_D, w_D)) - J @ dq)
        if self.decouple:
            JMinv = J @ dyn.mass_inverse()
            Lam = np.linalg.inv(JMinv @ J.T)
            F += Lam @ (JMinv @ dyn.coriolis() - dyn.frame_jdot_qdot(self.frame, 'pose'))
        tau = J.T @ F
        tau += dyn.gravity()
        self.task_error = e
        self.terms = _projector_terms(dyn.mass(), self.tracker.update(J), dq)
        dq_err = q_D - q
        tau += nullspace_torque(self.terms, dq_err, k_n, self.d_n)
        if delta is not None:
            tau += nullspace_torque(self.terms, dq_err, delta[0], delta[1])   # eq. (25)
        return tau, self.terms, dq_err

    def compute(self, x: LawInput) -> np.ndarray:
        if self.variant == 'scbf' and x.nullspace_delta is not None:
            # eq. (25): + Δτ_ns = Nᵀ(Δk_n Z Δq − Δd_n v_N)
            return self._tick(x, x.nullspace_delta, False)[0]
        return self._tick(x, None, False)[0]


LAWS = {
    'gravity_compensation': GravityCompensation,
    'zero': ZeroTorque,
    'nullspace_impedance': lambda dyn, p: NullSpaceImpedance.from_params(dyn, p, use_residual=False),
    'task_observer': TaskObserver.from_params,
    'momentum_observer': lambda dyn, p: NullSpaceImpedance.from_params(dyn, p, use_residual=True),
    'cartesian_nullspace_compliance': CartesianNullspaceCompliance.from_params,
    'admittance': Admittance.from_params,
}


def make_law(name: str, dyn: Dynamics, params):
    try:
        build = LAWS[name]
    except KeyError:
        raise ValueError(f'unknown law {name!r}; one of {sorted(LAWS)}') from None
    return build(dyn, params) if not isinstance(build, type) else build.from_params(dyn, params)

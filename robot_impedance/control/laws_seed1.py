"""Seed 1's laws, Cases I–III (pure: numpy and robot_impedance.model.dynamics).

  * ``NullSpaceImpedance``: eqs. (2)–(3), Case I; with ``use_residual`` eq. (10) with the
    momentum residual r of eq. (8), Case III;
  * ``TaskObserver``: Theorem 1, eqs. (5)–(6), Case II;
  * ``_Seed1Law``: what the three share (targets, rest configuration, null-space
    impedance and the bounds), ``_TaskTerms`` the tick's task-space terms.

Built through the law table (robot_impedance.control.laws). Seed 1 writes its model as
M q̈ + C q̇ + g + τ_ext = τ; ours is M q̈ + C q̇ + g = τ + τ_ext (the laws module says
how eqs. (5), (6), (9) and (10) read in ours, docs/SEED1.md derives it).
"""
from __future__ import annotations

import math

import numpy as np

from robot_impedance.control.command_limits import (
    BOUND_DEFAULTS, ReferenceFilter, Workspace, priority_saturate, torque_limits)
from robot_impedance.control.law_input import LawInput
from robot_impedance.model.dynamics import Dynamics, inv3
from robot_impedance.kernels import laws as _k

__all__ = ['NullSpaceImpedance', 'TaskObserver']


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
    One class over 200 lines (a quarter of them this docstring): the goal, the rest
    reference and the gains are views on the two arrays the kernels read (G, B), which
    each bound below rewrites in place; apart, the pieces would share those arrays anyway.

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

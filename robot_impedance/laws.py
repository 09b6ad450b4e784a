"""Control laws (pure: numpy and robot_impedance.dynamics, no rclpy).

Every law maps the measured state at one control tick to a joint torque command
τ [Nm] in the sign convention of robot_impedance.dynamics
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

Seed 1 writes its model as M q̈ + C q̇ + g + τ_ext = τ (its τ_ext is the torque the
robot exerts on the environment); ours is M q̈ + C q̇ + g = τ + τ_ext. Derived in our
convention (docs/SEED1.md), eqs. (5), (6) and (10) hold exactly as printed, with τ̂
and r estimates of our τ_ext; eq. (9)'s "r → −τ_ext" reads r → +τ_ext in ours.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .dynamics import Dynamics

__all__ = ['LawInput', 'GravityCompensation', 'ZeroTorque', 'NullSpaceImpedance', 'TaskObserver', 'LAWS',
           'make_law']


@dataclass(frozen=True)
class LawInput:
    """One tick's measurement: t [s] (sim or wall time of the state), q [rad],
    dq [rad/s], tau_ext [Nm] (an estimate of the external torque) or None."""

    t: float
    q: np.ndarray
    dq: np.ndarray
    tau_ext: np.ndarray | None = None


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
    Λ = (J M⁻¹ Jᵀ)⁻¹, J# = M⁻¹ Jᵀ Λ, N# = I − J# J."""

    __slots__ = ('x', 'J', 'Jdqd', 'Minv', 'Lam', 'Jsharp', 'Nsharp_T', 'nle')

    def __init__(self, dyn: Dynamics, frame: str):
        self.x = dyn.frame_pose(frame)[0]
        self.J = dyn.frame_jacobian(frame, 'position')
        self.Jdqd = dyn.frame_jdot_qdot(frame, 'position')
        self.Minv = dyn.mass_inverse()
        self.Lam = np.linalg.inv(self.J @ self.Minv @ self.J.T)
        self.Jsharp = self.Minv @ self.J.T @ self.Lam
        # M N# M⁻¹ = N#ᵀ: the null-space impedance torque of eqs. (3), (5), (10)
        # with M_d = M is N#ᵀ (B_d q̃̇ + K_d q̃) (q̈_d = 0: q_d is a rest configuration).
        self.Nsharp_T = (np.eye(self.J.shape[1]) - self.Jsharp @ self.J).T
        self.nle = dyn.nonlinear()


class NullSpaceImpedance:
    """Resolved-acceleration task control with null-space impedance.

    Case I (seed 1, eqs. 2–3), with J† = J# (the M-weighted right inverse, so that
    N = N# and M N M_d⁻¹ = N#ᵀ for M_d = M):
        τ = Jᵀ Λ (ẍ_c − J̇ q̇) + N#ᵀ (B_d q̃̇ + K_d q̃) + C q̇ + g,
        ẍ_c = ẍ_d + K_v x̃̇ + K_p x̃,   x̃ = x_d − x,  q̃ = q_d − q  (x_d, q_d constant)
    Case III (eq. 10) adds − Jᵀ J#ᵀ r with r the momentum residual of eq. (8)
    (``use_residual``): with r → τ_ext the main task no longer sees the push.
    Gains are scalars times the identity (seed: K_p = 2000, K_v = 90, B_d = 0.4,
    K_d = 8).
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
        n = self.dyn.nq
        self.x_d = np.asarray(p['x_d'], dtype=float)
        self.q_d = np.asarray(p['q_d'], dtype=float)
        self.Kp, self.Kv = float(p['K_p']), float(p['K_v'])
        self.Bd, self.Kd = _vec(p, 'B_d', n), _vec(p, 'K_d', n)

    def set_target(self, x_d) -> None:
        self.x_d = np.asarray(x_d, dtype=float)

    def compute(self, x: LawInput) -> np.ndarray:
        T = _TaskTerms(self.dyn, self.frame)
        e = self.x_d - T.x
        de = -T.J @ x.dq
        tau = T.J.T @ (T.Lam @ (self.Kp * e + self.Kv * de - T.Jdqd))
        tau += T.Nsharp_T @ (self.Bd * (-x.dq) + self.Kd * (self.q_d - x.q))
        tau += T.nle
        if self.needs_external_torque:
            # − Jᵀ J#ᵀ r = − Jᵀ Λ J M⁻¹ r
            tau -= T.J.T @ (T.Lam @ (T.J @ (T.Minv @ x.tau_ext)))
        self.task_error = e
        return tau


class TaskObserver:
    """Theorem 1 of seed 1 (Case II): eq. (5) with the task-error observer (6).

        τ = Jᵀ Λ (ẍ_d + P x̃̇ − J̇ q̇) + Jᵀ (½ Λ̇ + K) s − Jᵀ J#ᵀ τ̂
            + M N# (q̈_d + M⁻¹ (B_d q̃̇ + K_d q̃)) + C q̇ + g,        s = x̃̇ + P x̃,
        dτ̂/dt = − Γ_f J# s.
    The extracted eq. (5) lost the factor s of its second term; it is restored from
    the derivation: with it, Λ ṡ + (½ Λ̇ + K) s = − J#ᵀ (τ_ext − τ̂), and
    V = ½ sᵀ Λ s + ½ τ̃ᵀ Γ_f⁻¹ τ̃ gives V̇ = − sᵀ K s for constant τ_ext (docs/SEED1.md).
    Discrete time: Λ̇ is the backward difference of Λ over the sample interval
    (0 at the first tick); τ̂ integrates by explicit Euler with the previous tick's
    J# s, so τ̂ used at tick k depends only on ticks < k. Seed: P = 25, K = 80,
    Γ_f = 0.125 (scalars times the identity), B_d, K_d as in Case I.
    """

    needs_external_torque = False

    def __init__(self, dyn: Dynamics, frame: str, p):
        self.dyn, self.frame = dyn, frame
        self.estimate = np.zeros(dyn.nq)
        self._prev = None  # (t, Λ, J# s)
        self.configure(p)

    @classmethod
    def from_params(cls, dyn, p):
        return cls(dyn, p['tool_frame'], p)

    def configure(self, p) -> None:
        n = self.dyn.nq
        self.x_d = np.asarray(p['x_d'], dtype=float)
        self.q_d = np.asarray(p['q_d'], dtype=float)
        self.P, self.K, self.Gf = float(p['P']), float(p['K']), float(p['Gamma_f'])
        self.Bd, self.Kd = _vec(p, 'B_d', n), _vec(p, 'K_d', n)

    def set_target(self, x_d) -> None:
        self.x_d = np.asarray(x_d, dtype=float)

    def compute(self, x: LawInput) -> np.ndarray:
        T = _TaskTerms(self.dyn, self.frame)
        e = self.x_d - T.x
        de = -T.J @ x.dq
        s = de + self.P * e
        Lam_dot = np.zeros_like(T.Lam)
        if self._prev is not None:
            t_prev, Lam_prev, Js_prev = self._prev
            dt = x.t - t_prev
            if dt > 0:
                Lam_dot = (T.Lam - Lam_prev) / dt
                self.estimate = self.estimate - dt * self.Gf * Js_prev
        tau = T.J.T @ (T.Lam @ (self.P * de - T.Jdqd) + (0.5 * Lam_dot + self.K * np.eye(3)) @ s)
        tau -= T.J.T @ (T.Lam @ (T.J @ (T.Minv @ self.estimate)))
        tau += T.Nsharp_T @ (self.Bd * (-x.dq) + self.Kd * (self.q_d - x.q))
        tau += T.nle
        self._prev = (x.t, T.Lam, T.Jsharp @ s)
        self.task_error = e
        return tau


LAWS = {
    'gravity_compensation': GravityCompensation,
    'zero': ZeroTorque,
    'nullspace_impedance': lambda dyn, p: NullSpaceImpedance.from_params(dyn, p, use_residual=False),
    'task_observer': TaskObserver.from_params,
    'momentum_observer': lambda dyn, p: NullSpaceImpedance.from_params(dyn, p, use_residual=True),
}


def make_law(name: str, dyn: Dynamics, params):
    try:
        build = LAWS[name]
    except KeyError:
        raise ValueError(f'unknown law {name!r}; one of {sorted(LAWS)}') from None
    return build(dyn, params) if not isinstance(build, type) else build.from_params(dyn, params)

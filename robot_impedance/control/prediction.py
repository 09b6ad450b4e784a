"""Seed 2's supervisor off the critical path: the predictive mode (docs/SEED2.md §prediction).

Synchronous mode: the supervisor answers state k with the Δk_n, Δd_n for state k, and
the controller waits for it. Predictive mode: the supervisor answers state k with the
Δk_n, Δd_n for the state k+1 it predicts, stamped t_{k+1}; the controller answers
state k+1 at once with the delta stamped for it (or, late or missing, the last valid
one, or at the start zero deltas: `select_delta`).

Supervisor side (`PredictiveSupervisor`, pure; the scbf_supervisor node and the
in-process loop of robot_impedance.experiments.seed2 drive the same object):
  1. at state k: the nominal law τ^d_k, and the command the controller applies,
     τ̂_k = lim(τ^d_k + Nᵀ(Δk Z Δq − Δd v_N)) with the delta stamped t_k (the
     supervisor's own last answer; for a controller whose ``nullspace`` is
     compliance no delta, for none k_n = 0) and the controller's command limits (a
     CommandLimiter of the same parameter specs);                            (P1)
  2. one semi-implicit Euler step with the supervisor's model (MuJoCo's integrator):
        q̇̂_{k+1} = q̇_k + dt M⁻¹(q_k) (τ̂_k − h(q_k, q̇_k)),  q̂_{k+1} = q_k + dt q̇̂_{k+1}; (P2)
  3. the SafetySupervisor's step at (q̂, q̇̂)_{k+1}, t_{k+1} (the head at t_{k+1}), its
     barrier rows tightened by the bound of the prediction error (P3-P5,
     kernels.barrier.row_margins), from
        ‖q̇_{k+1} − q̇̂_{k+1}‖ ≤ ε_v = dt ‖M⁻¹(q_k)‖_F δ_τ,   ‖q − q̂‖ ≤ dt ε_v     (P0)
     with δ_τ (``prediction_torque_error``) the bound of ‖τ_k − τ̂_k‖ the
     prediction assumes (the command it could not reproduce, and the model's
     mismatch with the plant as an equivalent torque).
"""
from __future__ import annotations

import math

import numpy as np

from robot_impedance.control.command_limits import CommandLimiter
from robot_impedance.control.law_input import LawInput
from robot_impedance.control.nullspace import nullspace_torque
from robot_impedance.kernels.prediction import margin_gains

__all__ = ['PREDICTION_MODES', 'PredictiveSupervisor', 'select_delta', 'robot_reach']

PREDICTION_MODES = ('synchronous', 'predictive')

# select_delta's kinds
STAMPED, HELD, ZERO, NONE = 'stamped', 'held', 'zero', 'none'


def select_delta(deltas: dict, stamp: int, last, first_stamp, max_age_ns: int):
    """The delta the controller applies to the state at ``stamp`` in predictive mode,
    and its kind: the one stamped for it (STAMPED); else the newest valid one stamped
    before it, if at most ``max_age_ns`` older (HELD: the supervisor is late); else,
    while no delta has come yet and the state is within ``max_age_ns`` of the first
    one (``first_stamp``), zero deltas (ZERO: the nominal gains, the start); else None
    (NONE: the supervisor is silent, the controller's safety fallback). ``deltas``:
    stamp -> (Δk_n, Δd_n) received and not yet used; ``last``: (stamp, delta) of the
    newest used or held one, or None."""
    d = deltas.get(stamp)
    if d is not None:
        return d, STAMPED
    older = [s for s in deltas if s < stamp]
    if older:
        s = max(older)
        last = (s, deltas[s]) if last is None or s > last[0] else last
    if last is not None:
        # only one stamped before this state (a later state's delta is not this one's)
        return (last[1], HELD) if 0 <= stamp - last[0] <= max_age_ns else (None, NONE)
    if first_stamp is None or stamp - first_stamp <= max_age_ns:
        return (0.0, 0.0), ZERO
    return None, NONE


def robot_reach(dyn, capsules) -> float:
    """An upper bound R [m] of the distance of any point of the arm's capsules to any
    of its joint axes, in every configuration: the sum of the joint placements'
    offsets plus the farthest capsule point from its link frame (the R of P3, P4)."""
    model = dyn.model
    r = sum(float(np.linalg.norm(model.jointPlacements[j].translation)) for j in range(1, model.njoints))
    far = max(max(float(np.linalg.norm(c.p0)), float(np.linalg.norm(c.p1))) + float(c.radius) for c in capsules)
    return r + far


class PredictiveSupervisor:
    """One predictive tick of the supervisor (pure). ``dyn``, ``law``, ``sup``: the
    supervisor's Dynamics, nominal law (CartesianNullspaceCompliance, nullspace
    compliance) and SafetySupervisor; ``limits``: the controller's command-limit
    parameters (LIMIT_KEYS); ``dt``: the control period [s]; ``torque_error``: δ_τ [Nm]
    of P0; ``factor``: c of P5 (≥ 1: the first-order bound's cover of the neglected
    O(dt ε_v) and second-order terms); ``gains``: the law's task damping (D_t, D_r)
    and the supervisor's d_max for K_u (P4)."""

    def __init__(self, dyn, law, sup, limits, *, dt: float, torque_error: float, factor: float, tool_frame: str,
                 task_damping: tuple, d_max: float, variant: str = 'scbf'):
        self.dyn, self.law, self.sup = dyn, law, sup
        self.limiter = CommandLimiter.from_params(dyn.desc.tau_max, limits)
        self.dt_ns = int(round(dt * 1e9))
        self.configure(dt=dt, torque_error=torque_error, factor=factor, task_damping=task_damping, d_max=d_max,
                       variant=variant, k_n=law.k_n)
        self.tool_frame = tool_frame
        self.R = robot_reach(dyn, sup.capsules)
        self._gains = np.zeros(3)   # margin_gains' (G, Q, ‖q̇‖₁)
        self.z = None            # the delta the controller applies at the next state (this object's last answer)
        self.predicted = None    # (stamp, q̂, q̇̂, ε_v) of the last prediction
        self.error_v = math.nan  # ‖q̇ − q̇̂‖ of the last state that had a prediction
        self.bound_v = math.nan  # its ε_v
        self.violations = 0      # states whose prediction error exceeded ε_v (the assumption δ_τ broken)
        self.max_ratio = 0.0     # the largest ‖q̇ − q̇̂‖ / ε_v seen

    def configure(self, *, dt, torque_error, factor, task_damping, d_max, limits=None, variant='scbf',
                  k_n=None) -> None:
        """``variant``: the controller's null-space variant (its ``nullspace``), which P1
        predicts: scbf (k_n + Δk_n, d_n + Δd_n), compliance (k_n, d_n: the delta unused),
        none (0, d_n)."""
        self.variant = variant
        if k_n is not None:
            self.k_n = float(k_n)
        self.dt = float(dt)
        self.dt_ns = int(round(dt * 1e9))
        self.torque_error = float(torque_error)
        self.factor = float(factor)
        self.D_task = float(max(task_damping))
        self.d_max = float(d_max)
        if limits is not None:
            from robot_impedance.control.command_limits import LimitParams
            self.limiter.configure(LimitParams.from_params(self.dyn.desc.tau_max, limits))

    def check(self, stamp: int, q, dq) -> None:
        """Compare state ``stamp`` with its prediction (counted in ``violations`` when
        the error exceeds the bound ε_v it assumed)."""
        p = self.predicted
        if p is None or p[0] != stamp:
            return
        self.error_v = float(np.linalg.norm(np.asarray(dq) - p[2]))
        self.bound_v = p[3]
        if p[3] > 0.0:
            self.max_ratio = max(self.max_ratio, self.error_v / p[3])
        if self.error_v > p[3]:
            self.violations += 1

    def predict(self, stamp: int, q, dq):
        """P1, P2 and P0 at state k (``stamp``, q, q̇): (t_{k+1} [ns], q̂, q̇̂, ε_v).
        Leaves ``dyn`` and ``law`` at state k."""
        dyn, dt = self.dyn, self.dt
        dyn.update(q, dq)
        tau_d, terms, dq_err = self.law.nominal(LawInput(stamp * 1e-9, q, dq))
        if self.variant == 'scbf':
            z = self.z if self.z is not None else (0.0, 0.0)
            tau = tau_d + nullspace_torque(terms, dq_err, float(z[0]), float(z[1]))      # eq. (25)
        elif self.variant == 'none':
            tau = tau_d + nullspace_torque(terms, dq_err, -self.k_n, 0.0)                # k_n = 0: no spring
        else:
            tau = tau_d                                                                  # compliance: no delta
        tau = self.limiter(stamp, tau, dyn)                                               # P1
        Minv = dyn.mass_inverse()
        dq1 = dq + dt * (Minv @ (tau - dyn.raw_terms()[1]))                               # P2 (h, read at once)
        q1 = q + dt * dq1
        eps_v = dt * float(np.linalg.norm(Minv)) * self.torque_error                      # P0
        nxt = stamp + self.dt_ns
        self.predicted = (nxt, q1, dq1, eps_v)
        return nxt, q1, dq1, eps_v

    def margin(self, terms, dq, eps_v: float) -> tuple:
        """row_margins' mpar (ε_v, dt, G, Q, ‖q̇‖₁, c) at the predicted state (``dyn``
        updated there, ``terms`` the NullSpaceTerms of the law's tick there; the law's
        ``tool_jacobian`` of that tick is J_t): G = ‖M⁻¹‖ (K_u + 2‖C‖), K_u =
        ‖J_t‖² D + d_max ‖N‖² + 2 ‖C‖ ‖J_tᵀ Λ J_t M⁻¹‖ + 2 R_t √n ‖q̇‖₁ ‖J_tᵀ Λ‖ (P4;
        Frobenius norms, upper bounds of the spectral ones)."""
        dyn = self.dyn
        out = self._gains
        # J_t: the nominal law's own, of its tick at this state (the same Pinocchio query,
        # not repeated); C: a view on the model's buffer, read at once by the kernel.
        J = self.law.tool_jacobian if self.law.frame == self.tool_frame else None
        if J is None:
            J = dyn.frame_jacobian(self.tool_frame, 'pose')
        ok = margin_gains(dyn.mass_inverse(), dyn.coriolis_matrix_view(), J, np.asarray(terms.N),
                          np.asarray(dq, dtype=float), self.D_task, self.d_max, self.R, out)
        if ok:
            G, Q, w = (float(v) for v in out)
        else:   # J M⁻¹ Jᵀ not positive definite (singular tool Jacobian): no finite bound, the widest margin
            w = float(np.abs(dq).sum())
            G, Q = math.inf, self.R * math.sqrt(dyn.nq) * w
        return (eps_v, self.dt, G, Q, w, self.factor)

    def step(self, stamp: int, q, dq, head_for):
        """State k in, the answer for state k+1 out: (t_{k+1}, SupervisorResult).
        ``head_for(t_ns)`` gives (head position, velocity) or (None, None). The result's
        z is what the controller applies at t_{k+1}."""
        nxt, q1, dq1, eps_v = self.predict(stamp, q, dq)
        dyn = self.dyn
        dyn.update(q1, dq1)
        tau_d, terms, dq_err = self.law.nominal(LawInput(nxt * 1e-9, q1, dq1))
        head, head_vel = head_for(nxt)
        res = self.sup.step(terms, dq_err, tau_d - dyn.gravity(), head, head_vel=head_vel,
                            margin=self.margin(terms, dq1, eps_v) if head is not None else None)
        self.z = res.z
        return nxt, res

    def answered(self, z) -> None:
        """The delta answered for the next state without a step (the node's shutdown
        action before the first head pose)."""
        self.z = z

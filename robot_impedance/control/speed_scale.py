"""The controller side of layer 3 (speed and separation monitoring, safety/ssm.py):
the main task's time scaling.

the main task's time scaling. The pose
trajectory is sampled at the task time τ instead of the stamp time t,

    τ_k = τ_{k−1} + s_{k−1} (t_k − t_{k−1})   (= t_k − λ_k, λ the accumulated lag),

(s the scale applied over the interval before t_k; a stop is s = 0: τ frozen
exactly; τ = t_k itself until the first scale below 1), and the reference velocity is
scaled: ξ̇_D ← s_k ξ̇_D(τ_k), applied as the
torque correction −Jᵀ D (1 − s_k) ξ̇_D(τ_k) on the law's (:func:`scaled_reference_torque`).
With s = 1 throughout, λ = 0 exactly and nothing is added: the law is bit for bit the
unscaled one. The supervisor runs its own ScaleFollower on the scales it publishes, so
its nominal law (k^d, q_D) is the controller's.

The protective stop holds the whole arm (Category 2 of the full configuration, not of
the tool pose alone; :class:`NullspaceHold`): while stopped the null-space spring of
eq. (15) is anchored at the present configuration, q_H = q_k, so it pulls nowhere and the
null-space damping (d_n + Δd_n ≥ d_n while stopped, scbf.SafetySupervisor.step ``hold``)
brakes the null-space motion to rest where it is (an anchor frozen at the stop's first
state would pull the arm back to it: a motion during the stop); after the release

    r_k = q_H + s_k (q_D(τ_k) − q_H)        (q_H the last stopped configuration),

s rises at the supervisor's resume rate and r slides from q_H back to q_D: bumpless; the
anchor is dropped at the first unstopped state with s = 1 (r = q_D exactly); r = q_D(τ)
when not anchored. Applied as the torque correction Nᵀ k Z (r − q_D(τ)) on the law's
(:func:`hold_reference_torque`, k the applied stiffness), i.e. Δq = r − q in eqs. (15) and
(25); the supervisor's Δq and k^d use the same r. With no stop ever, nothing is added:
bit for bit the law without it.

On the wire (scbf/speed_scale, geometry_msgs/Vector3Stamped, stamped with the state
it answers, like scbf/nullspace_delta): x = scale, y = 1 during a protective stop (else
0), z = the governing separation S [m] (NaN when unknown).
"""
from __future__ import annotations

import math

import numpy as np

from robot_impedance.control.params import P

__all__ = ['CONTROLLER_PARAMS', 'ScaleFollower', 'scaled_reference_torque', 'check_scale', 'NullspaceHold',
           'hold_reference_torque', 'law_hold_torque', 'nominal_with_hold']

# impedance_controller's input.
CONTROLLER_PARAMS = [
    P('speed_scaling', False, 'cartesian_nullspace_compliance: follow scbf/speed_scale (time scaling of the pose '
      'trajectory, protective stop); a state waits for its scale like for its delta, and none within '
      'observer_timeout is a protective stop until ~/clear_faults.'),
]


def check_scale(scale: float, stop: float) -> str | None:
    """Why a received (scale, stop) is refused, or None."""
    if not (math.isfinite(scale) and math.isfinite(stop)):
        return 'non-finite speed scale'
    if not 0.0 <= scale <= 1.0:
        return f'speed scale {scale!r} outside [0, 1]'
    if stop not in (0.0, 1.0):
        return f'protective stop flag {stop!r} is neither 0 nor 1'
    return None


class ScaleFollower:
    """Controller side of layer 3: the task time τ and the reference-speed factor of
    each answered state (module docstring). ``advance(stamp_ns, scale, stop)`` →
    (τ [s], s). A stamp step that is not positive, or longer than ``max_gap_ns``, is
    taken as ``nominal_ns`` for the lag (never a negative or huge jump of τ)."""

    def __init__(self, nominal_ns: int = 1_000_000, max_gap_ns: int = 100_000_000) -> None:
        self.nominal_ns, self.max_gap_ns = int(nominal_ns), int(max_gap_ns)
        self.reset()

    def reset(self) -> None:
        self._stamp = None
        self._s = 1.0
        self._tau = None
        self.lag = 0.0

    @property
    def last(self) -> tuple[float, float]:
        """The last ``advance``'s answer (τ [s], s)."""
        return self._tau, self._s

    def advance(self, stamp_ns: int, scale: float, stop: bool) -> tuple[float, float]:
        t = stamp_ns * 1e-9
        if self._stamp is not None and (self._s != 1.0 or self.lag != 0.0):
            step = stamp_ns - self._stamp
            if step <= 0 or step > self.max_gap_ns:
                step = self.nominal_ns
            dt = step * 1e-9
            # τ integrated (frozen exactly while stopped); λ = t − τ reported
            self._tau = self._tau + self._s * dt
            self.lag += (1.0 - self._s) * dt
        else:
            self._tau = t      # never scaled: the stamp time itself, bit for bit
        s = 0.0 if stop or not math.isfinite(scale) else min(max(float(scale), 0.0), 1.0)   # unknown: a stop
        self._stamp, self._s = stamp_ns, s
        return self._tau, s


def scaled_reference_torque(law, tau: float, s: float):
    """The torque that turns the law's damping on ξ̇_D(τ) − ξ̇ into one on s ξ̇_D(τ) − ξ̇:
    −Jᵀ D (1 − s) ξ̇_D(τ) (law: CartesianNullspaceCompliance after its tick at τ, same
    Dynamics state); None when s = 1 (nothing to add)."""
    if s == 1.0 or law.traj is None:
        return None
    _, _, v, w = law.traj.sample(tau)
    J = law.dyn.frame_jacobian(law.frame, 'pose')
    xi = np.concatenate((v, w))
    return -(J.T @ (law._D6 * ((1.0 - s) * xi)))


class NullspaceHold:
    """The null-space reference of a protective stop (module docstring): the anchor q_H,
    the present configuration at every stopped state, kept after the release until an
    unstopped state with s = 1.
    ``reference(q, q_D, s, stop)`` → r (n,) or None (not anchored: r = q_D, nothing to
    add). Both sides (controller and supervisor) run one on the same states and scales,
    so they hold the same configuration."""

    def __init__(self) -> None:
        self.reset()

    def reset(self) -> None:
        self.anchor = None
        self.holds = 0            # stops that anchored a free reference

    def reference(self, q, q_D, s: float, stop: bool):
        if stop:
            self.holds += int(self.anchor is None)
            self.anchor = np.array(q, dtype=float)
        elif self.anchor is not None and not stop and s >= 1.0:
            self.anchor = None
        if self.anchor is None:
            return None
        s = 0.0 if stop else min(max(float(s), 0.0), 1.0)
        return self.anchor + s * (np.asarray(q_D, dtype=float) - self.anchor)


def hold_reference_torque(terms, k: float, r, q_D):
    """Nᵀ k Z (r − q_D): turns eq. (15)'s Nᵀ k Z (q_D − q) into Nᵀ k Z (r − q) (terms:
    NullSpaceTerms of the tick; k the applied null-space stiffness k_n + Δk_n)."""
    return terms.N.T @ (k * (terms.Z @ (np.asarray(r, dtype=float) - np.asarray(q_D, dtype=float))))


def _stiffness(law, delta) -> float:
    """The null-space stiffness the law applies: k_n (+ Δk_n with the supervisor's delta)."""
    if law.variant == 'none':
        return 0.0
    return law.k_n + (float(delta[0]) if (law.variant == 'scbf' and delta is not None) else 0.0)


def law_hold_torque(law, hold: NullspaceHold, q, t_task: float, s: float, stop: bool, delta):
    """Controller side: the correction of :class:`NullspaceHold` for the law's tick just
    computed at t_task with ``delta`` (None: nothing to add)."""
    if law.traj is None or law.q_D_waypoints is None:
        return None
    q_D = law.q_D(t_task)
    r = hold.reference(q, q_D, s, stop)
    if r is None:
        return None
    return hold_reference_torque(law.terms, _stiffness(law, delta), r, q_D)


def nominal_with_hold(law, hold: NullspaceHold, q, t_task: float, s: float, stop: bool, tau_d, terms, dq_err):
    """Supervisor side: (k^d + g, Δq) of the nominal law (``law.nominal`` at t_task gave
    tau_d, terms, dq_err) with the null-space reference r of :class:`NullspaceHold`:
    τ^d + Nᵀ k_n Z (r − q_D), Δq = r − q; unchanged when not anchored."""
    q_D = law.q_D(t_task)
    r = hold.reference(q, q_D, s, stop)
    if r is None:
        return tau_d, dq_err
    return tau_d + hold_reference_torque(terms, _stiffness(law, None), r, q_D), r - np.asarray(q, dtype=float)

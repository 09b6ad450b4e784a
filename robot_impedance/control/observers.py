"""External-torque observers: De Luca's generalized-momentum residual (seed 1, §2.3).

Sign convention (the project's one, robot_impedance.model.dynamics)::

    M(q) q̈ + C(q, q̇) q̇ + g(q) = τ + τ_ext

τ_ext [Nm] is the joint torque exerted ON the robot BY the environment. Seed 1
writes eq. (1) as M q̈ + C q̇ + g + τ_ext = τ, i.e. its τ_ext is minus ours. Its
eq. (9) ṙ = −K_I r − K_I τ_ext, "r → −τ_ext", therefore reads in our convention

    ṙ = K_I (τ_ext − r),        r → +τ_ext,

r is τ_ext through the first-order low-pass K_I/(s + K_I) per joint. The seed's
estimation error r̃ = r + τ_ext (eq. (11)) is r − τ_ext here. The control term
−Jᵀ J^{#T} r of eq. (10) reads the same in both conventions (it cancels the task
space part of the external torque either way).

Why (continuous time): p = M q̇, ṗ = M q̈ + Ṁ q̇ and Ṁ = C + Cᵀ (Pinocchio's C,
`Dynamics.coriolis_matrix`), so ṗ = τ + τ_ext + Cᵀ q̇ − g; eq. (8)
r = K_I (p − p(0) − ∫ (τ + Cᵀ q̇ − g + r) dσ) then gives ṙ = K_I (τ_ext − r).
(The seed's "p(0) = 0" assumes a start at rest; we subtract p(0) so the observer can
start, or restart, in motion.)

Discrete time (what `MomentumObserver.update` computes). Samples k = 0, 1, ... at
times t_k with state (q_k, q̇_k); τ_k is the torque APPLIED OVER [t_{k−1}, t_k]
(what the simulator's joint_states effort at state k carries: the zero-order-held
command of the period that led to state k). Left rectangle on [t_{k−1}, t_k], with
the torque of that interval and the state at its start:

    β_j  = C(q_j, q̇_j)ᵀ q̇_j − g(q_j)
    r_k  = K_I ( p_k − p_0 − Σ_{j=1..k} Δt_j (τ_j + β_{j−1} + r_{j−1}) ),   r_0 = 0,
    Δt_j = t_j − t_{j−1},

computed in the equivalent incremental form (one state, any rate)

    r_k = r_{k−1} + K_I ⊙ ( p_k − p_{k−1} − Δt_k (τ_k + β_{k−1} + r_{k−1}) ).

Why this one: over [t_{k−1}, t_k] the momentum balance is exactly
p_k − p_{k−1} = ∫ (τ + τ_ext + β) dt, τ being constant (zero-order hold) over the
interval, so using τ_k is exact and only β (slowly varying: velocities, gravity)
is sampled, at the interval's start where it is known. Taking the effort of the
state k−1 instead (the torque of the PREVIOUS interval) would be off by a whole
period of the command; the torque at state k is the one that produced the
motion. With the momentum balance exact, the recursion becomes

    r_k = r_{k−1} + K_I Δt_k (τ̄_ext,k − r_{k−1})        (★)

τ̄_ext,k the mean of τ_ext over [t_{k−1}, t_k]: the forward-Euler discretisation of
K_I/(s + K_I), pole 1 − K_I Δt per joint (stable for K_I Δt < 2, without ringing
for K_I Δt ≤ 1). We require K_I Δt < 1: an interval that violates it, or is longer
than ``max_dt``, is not integrated (see `MomentumObserver.update`). (★) is what the
tests compare the residual with (the remaining error: β sampled at the interval's
start, and M(q) changing within it).

Units: q [rad], q̇ [rad/s], τ, r [Nm], K_I [1/s], t [s]; wrenches [N, Nm] in world
axes at the origin of the named frame (LOCAL_WORLD_ALIGNED, as the Jacobians).

Pure module: numpy and robot_impedance.model.dynamics; no ROS.
"""
from __future__ import annotations

import math
from enum import Enum

import numpy as np

from robot_impedance.model.dynamics import Dynamics
from robot_impedance.kernels import laws as _k

__all__ = ['MomentumObserver', 'Sample', 'contact_detected', 'wrench_from_torque']


class Sample(str, Enum):
    """What `MomentumObserver.update` did with the last sample."""

    INITIALISED = 'initialised'        # first sample: the integrator starts here, r = 0
    INTEGRATED = 'integrated'          # the normal case
    NOT_AFTER_LAST = 'not_after_last'  # t ≤ the last time: refused, the last r returned
    GAP_RESET = 'gap_reset'            # Δt > max_dt or K_I Δt ≥ 1: restarted here, r = 0
    DIVERGED = 'diverged'              # r non-finite or ‖r‖ > max_residual: restarted, r = 0


class MomentumObserver:
    """Generalized-momentum residual r [Nm] ≈ τ_ext filtered by K_I/(s + K_I)
    (seed 1, eqs. (8)-(9); discretisation in the module docstring).

    Args:
        dyn: the model (`Dynamics`). `update` and `reset` call ``dyn.update(q, dq)``
            with every sample they use (not with a refused one), so afterwards dyn
            holds the state the returned r belongs to (the node reads the wrench
            Jacobian from it); share it only with code that expects that.
        K_I: observer gain [1/s], a scalar (K_I I) or one value per joint (the
            diagonal of K_I); each finite and > 0.
        dt: nominal sample period [s] (> 0). Integration uses the sample times; dt
            is only the step after a `reset` without a time, and sets the default
            ``max_dt``. K_I dt < 1 is required (stable, monotone filter at the
            nominal rate).
        max_dt: longest interval [s] integrated (default 10 dt). A longer gap in
            the state stream restarts the integrator at the new sample.
        max_residual: bound [Nm] on ‖r‖₂ (default inf); above it, or non-finite,
            the residual is declared diverged and the integrator restarted.

    Not thread-safe; one instance per state stream.
    """

    def __init__(self, dyn: Dynamics, K_I, dt: float, *, max_dt: float | None = None,
                 max_residual: float = math.inf) -> None:
        self.dyn = dyn
        self.n = dyn.nq
        dt = float(dt)
        if not (math.isfinite(dt) and dt > 0.0):
            raise ValueError(f'dt must be a finite period > 0 s, got {dt}')
        self.dt = dt
        self.configure(K_I=K_I, max_dt=10.0 * dt if max_dt is None else max_dt, max_residual=max_residual)
        self.refused = 0  # samples not after the last one
        self.gaps = 0  # restarts on a gap
        self.divergences = 0  # restarts on a diverged residual
        self.last: Sample | None = None
        self.diverged_value: np.ndarray | None = None  # the offending r of the last DIVERGED
        self._t: float | None = None
        self._ready = False
        self._r = np.zeros(self.n)
        self._p = np.zeros(self.n)
        self._beta = np.zeros(self.n)
        self._spare = (np.empty(self.n), np.empty(self.n), np.empty(self.n))  # next (r, p, β)

    # ------------------------------------------------------------ settings

    def configure(self, *, K_I=None, max_dt: float | None = None, max_residual: float | None = None) -> None:
        """Change settings (None keeps one), in force from the next sample; all or
        nothing: any invalid value raises ValueError and changes none.

        K_I [1/s], scalar or (n,): finite, > 0, and K_I dt < 1 for the nominal dt.
        The residual r is the filter's state and is kept: a gain change changes the
        bandwidth, it does not rescale r. max_dt [s]: finite, ≥ dt. max_residual
        [Nm]: > 0 (inf: no bound).
        """
        k = getattr(self, 'K_I', None)
        if K_I is not None:
            k = np.asarray(K_I, dtype=np.float64)
            if k.ndim == 0:
                k = np.full(self.n, float(k))
            if k.shape != (self.n,):
                raise ValueError(f'K_I must be a scalar or have shape ({self.n},), got {k.shape}')
            if not (np.all(np.isfinite(k)) and np.all(k > 0.0)):
                raise ValueError(f'K_I must be finite and > 0 1/s, got {k.tolist()}')
            if k.max() * self.dt >= 1.0:
                raise ValueError(f'K_I dt must be < 1 (stable filter): max K_I {k.max()} 1/s, dt {self.dt} s')
            k = k.copy()
            k.setflags(write=False)
        if k is None:
            raise ValueError('K_I is required')
        mdt = getattr(self, 'max_dt', None) if max_dt is None else float(max_dt)
        if not (math.isfinite(mdt) and mdt >= self.dt):
            raise ValueError(f'max_dt must be finite and >= dt = {self.dt} s, got {mdt}')
        mres = getattr(self, 'max_residual', None) if max_residual is None else float(max_residual)
        if not mres > 0.0:  # inf allowed (no bound), NaN refused
            raise ValueError(f'max_residual must be > 0 Nm, got {mres}')
        self.K_I, self._k_max = k, float(k.max())
        self.max_dt = mdt
        self.max_residual, self._max_r2 = mres, mres * mres

    def set_gain(self, K_I) -> None:
        """``configure(K_I=K_I)``."""
        self.configure(K_I=K_I)

    # ------------------------------------------------------------ state

    @property
    def r(self) -> np.ndarray:
        """The last residual [Nm] (copy)."""
        return self._r.copy()

    @property
    def t(self) -> float | None:
        """Time [s] of the last sample used, or None."""
        return self._t

    @property
    def ready(self) -> bool:
        return self._ready

    def reset(self, q, dq, t: float | None = None) -> None:
        """Start the integrator at state (q [rad], dq [rad/s]): r = 0, p_0 = M(q) q̇.

        With ``t`` [s] the next sample is integrated over (t, t_next]; without it
        the next sample is taken to be one nominal dt later. Raises ValueError
        (state unchanged) on a wrong shape or a non-finite value.
        """
        q, dq = self._vec(q, 'q'), self._vec(dq, 'dq')
        if t is not None:
            t = float(t)
            if not math.isfinite(t):
                raise ValueError(f't must be finite, got {t}')
        self._restart(q, dq, t)

    def update(self, t: float, q, dq, tau_applied) -> np.ndarray:
        """One sample: time t [s], state (q [rad], dq [rad/s]) and the torque
        tau_applied [Nm] applied over the interval that ENDED at t. Returns r_k [Nm]
        (a fresh array) and sets `last` to what was done:

        * no reset yet: the integrator starts here (INITIALISED), r = 0;
        * t ≤ the last time: nothing integrated (Δt ≤ 0 never is), the last r is
          returned, NOT_AFTER_LAST, `refused` += 1;
        * Δt > max_dt, or K_I Δt ≥ 1 (the explicit filter would ring or diverge):
          restarted here (GAP_RESET), r = 0, `gaps` += 1;
        * r non-finite or ‖r‖₂ > max_residual: restarted here (DIVERGED), r = 0,
          the offending value kept in `diverged_value`, `divergences` += 1;
        * else INTEGRATED.

        Raises ValueError (nothing changed, dyn untouched) on a wrong shape or a
        non-finite input.
        """
        t = float(t)
        q, dq = self._arr(q, 'q'), self._arr(dq, 'dq')
        tau = self._arr(tau_applied, 'tau_applied')
        # One compiled finiteness test for all inputs (kernels.laws.all_finite); the
        # slow per-array check only runs to name the culprit.
        if not _k.all_finite(q, dq, tau, t):
            if not math.isfinite(t):
                raise ValueError(f't must be finite, got {t}')
            for name, a in (('q', q), ('dq', dq), ('tau_applied', tau)):
                if not np.all(np.isfinite(a)):
                    raise ValueError(f'{name} must be finite, got {a.tolist()}')
        if not self._ready:
            self._restart(q, dq, t)
            self.last = Sample.INITIALISED
            return self._r.copy()
        dt = self.dt if self._t is None else t - self._t
        if not dt > 0.0:
            self.refused += 1
            self.last = Sample.NOT_AFTER_LAST
            return self._r.copy()
        if dt > self.max_dt or self._k_max * dt >= 1.0:
            self._restart(q, dq, t)
            self.gaps += 1
            self.last = Sample.GAP_RESET
            return self._r.copy()
        dyn = self.dyn
        dyn.update(q, dq)
        # p = M q̇, r = r_prev + K_I ⊙ (p − p_prev − Δt (τ + β_prev + r_prev)) and the next
        # β = Cᵀ q̇ − g in one compiled call (kernels.laws.momentum_update) on the model's
        # own buffers. The results go to spare arrays, swapped with the state's only if r
        # is kept (the state's arrays are this object's own: `r` and `update` hand out
        # copies).
        M, _, g = dyn.raw_terms()
        r, p, beta = self._spare
        r2 = _k.momentum_update(M, dyn.coriolis_matrix_view(), g, dq, self._r, self._p, self._beta,
                                self.K_I, dt, tau, r, p, beta)
        if not r2 <= self._max_r2:  # NaN fails too
            self.diverged_value = r.copy()
            self._restart(q, dq, t)
            self.divergences += 1
            self.last = Sample.DIVERGED
            return self._r.copy()
        self._spare = (self._r, self._p, self._beta)
        self._r, self._p, self._beta, self._t = r, p, beta, t
        self.last = Sample.INTEGRATED
        return r.copy()

    # ------------------------------------------------------------ internal

    def _restart(self, q: np.ndarray, dq: np.ndarray, t: float | None) -> None:
        dyn = self.dyn
        dyn.update(q, dq)
        self._p = dyn.mass() @ dq
        self._beta = dyn.coriolis_matrix().T @ dq - dyn.gravity()
        self._r = np.zeros(self.n)
        self._t = t
        self._ready = True

    def _arr(self, x, name: str) -> np.ndarray:
        a = np.asarray(x, dtype=np.float64)
        if a.shape != (self.n,):
            raise ValueError(f'{name} must have shape ({self.n},), got {a.shape}')
        return a

    def _vec(self, x, name: str) -> np.ndarray:
        a = self._arr(x, name)
        if not np.all(np.isfinite(a)):
            raise ValueError(f'{name} must be finite, got {a.tolist()}')
        return a


def wrench_from_torque(dyn: Dynamics, r, frame: str, *, eps: float = 1e-6) -> np.ndarray:
    """The wrench F = [f [N]; m [Nm]] (6,) at the origin of ``frame``, world axes,
    that explains the joint torque r [Nm] through the dynamically consistent
    inverse (seed 1, after eq. (5)):

        F = J^{#T} r = Λ J M⁻¹ r,   Λ = (J M⁻¹ Jᵀ)⁻¹,   J^# = M⁻¹ Jᵀ Λ,

    J the 6-row pose Jacobian of ``frame`` (LOCAL_WORLD_ALIGNED, [linear; angular])
    at dyn's current state. For r = Jᵀ F this returns F exactly (J of full row
    rank); any r also gives the F whose task acceleration J M⁻¹ r it produces.

    Near a singularity Λ blows up along the lost direction. A = J M⁻¹ Jᵀ (symmetric,
    positive semi-definite) is inverted through its eigen-decomposition A = V S Vᵀ
    with damping: Λ = V diag(s_i / (s_i² + λ²)) Vᵀ, λ² = max(0, s_thr² − s_min²),
    s_thr = eps · s_max. So Λ = A⁻¹ exactly while s_min ≥ s_thr (condition number
    ≤ 1/eps; the LWR4's is ~1e5 at the seed's q_d, mixed units), and a direction
    with s → 0 gets no force at all instead of an unbounded one.
    """
    r = np.asarray(r, dtype=np.float64)
    if r.shape != (dyn.nq,):
        raise ValueError(f'r must have shape ({dyn.nq},), got {r.shape}')
    J = dyn.frame_jacobian(frame, 'pose')
    # Compiled (kernels.laws.wrench_from_torque): the damped inverse above, with the
    # eigen-decomposition by Jacobi rotations (LAPACK's eigh alone costs ~20 µs here)
    # and J M⁻¹ solved with M's Cholesky factor.
    return _k.wrench_from_torque(J, dyn.raw_terms()[0], r, float(eps))


def contact_detected(r, threshold: float) -> bool:
    """Contact iff ‖r‖₂ > threshold [Nm], or r is not finite (a broken residual is
    never read as "no contact").

    One Euclidean norm over the joints rather than per-joint thresholds: it needs
    one number per robot, does not depend on which joint the contact loads, and the
    residual's noise floor (model error, friction) is what sets it either way.
    """
    n2 = float(np.dot(r, r))
    return not (math.isfinite(n2) and n2 <= threshold * threshold)

"""Limits in the command path (pure numpy): what every torque command passes through
between the control law and the robot, in the controller node and in the
in-process loop alike (the same object, the same numbers).

Per answered state k (stamp t_k) the law's torque τ_law goes through, in order:

1. **Non-finite refusal**: a τ_law with NaN/Inf is replaced by the hold torque
   (libfranka refuses non-finite torques; here the arm keeps being held).
2. **Start-up ramp**: for ``ramp_time`` seconds of stamp time after the first
   state (and again after a gap in the states, see 4) the command blends from the
   hold torque to the law's, τ = (1 − a) τ_hold + a τ_law, a = (t_k − t_0)/ramp_time.
   The hold torque is gravity compensation with a damped stop,
   τ_hold = g(q) − d M(q) q̇ (d = ``hold_damping``, capped at 0.5/nominal_dt for
   discrete-time stability). *Reading of the issue's "ramp from zero torque"*: a
   ramp from literally zero torque lets the arm fall under gravity during the ramp
   (and a torque-controlled arm such as the Panda never sees that zero: its
   firmware adds g(q) to the user torque). The ramp therefore starts from "zero
   torque on top of gravity compensation", with damping.
3. **Torque-rate limit**: |τ_k − τ_{k−1}| ≤ ``rate_max`` · Δt per joint, Δt the
   stamp difference between the two answered states (libfranka's 1000 Nm/s by
   default). A Δt ≤ 0 (clock jump, use_sim_time switch) or longer than
   ``max_dt`` is not trusted: the nominal period is used, never Δt ≤ 0. The first
   command after a (re)start has no predecessor and is not rate limited (it is the
   hold torque: a = 0).
4. A stamp gap longer than ``max_dt`` between answered states also restarts the
   ramp (the arm may have moved while the controller did not hear it).
5. **Saturation** at each joint's torque limit ±tau_max (the robot description's
   effort limits unless configured lower). Clipping to the box after the rate
   limit keeps both bounds (the box is convex and the previous command is in it).
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from robot_impedance.kernels.sim import NONFINITE, RATE_LIMITED, SATURATED, limit_command

__all__ = ['LimitParams', 'CommandLimiter', 'DEFAULTS']

_F64 = np.dtype(np.float64)

# Defaults of the controller's parameters of the same names (controller_node.PARAMS).
DEFAULTS = {
    'torque_limits': [0.0] * 7,     # 0 = the robot description's effort limit of that joint
    'torque_rate_limit': 1000.0,    # Nm/s (libfranka's kMaxTorqueRate)
    'ramp_time': 0.5,               # s of stamp time
    'hold_damping': 20.0,           # 1/s
    'nominal_period': 0.001,        # s
    'max_stamp_gap': 0.1,           # s
}


@dataclass(frozen=True)
class LimitParams:
    tau_max: np.ndarray                 # (n,) [Nm], > 0
    rate_max: float = 1000.0            # [Nm/s], > 0 (math.inf: off)
    ramp_time: float = 0.5              # [s], 0: no ramp
    hold_damping: float = 20.0          # [1/s]
    nominal_dt: float = 0.001           # [s], > 0
    max_dt: float = 0.1                 # [s], > 0

    def __post_init__(self):
        tau_max = np.array(self.tau_max, dtype=float).reshape(-1)   # an own (writable) copy, for the kernels
        if tau_max.size == 0 or not np.all(np.isfinite(tau_max)) or np.any(tau_max <= 0):
            raise ValueError(f'tau_max must be finite and positive, got {tau_max}')
        for name in ('rate_max', 'nominal_dt', 'max_dt'):
            v = getattr(self, name)
            if not (v > 0) or math.isnan(v):
                raise ValueError(f'{name} must be positive, got {v}')
        if not (0.0 <= self.ramp_time < math.inf) or not (0.0 <= self.hold_damping < math.inf):
            raise ValueError('ramp_time and hold_damping must be finite and non-negative')
        object.__setattr__(self, 'tau_max', tau_max)

    @classmethod
    def from_params(cls, robot_tau_max, p) -> 'LimitParams':
        """From the controller's parameter snapshot (missing keys: DEFAULTS). A
        ``torque_limits`` entry of 0 (or above the robot's limit) is the robot's limit."""
        robot = np.asarray(robot_tau_max, dtype=float).reshape(-1)
        get = (lambda k: p.get(k, DEFAULTS[k])) if hasattr(p, 'get') else (lambda k: DEFAULTS[k])
        lim = np.asarray(get('torque_limits'), dtype=float).reshape(-1)
        if lim.size != robot.size:
            raise ValueError(f'torque_limits needs {robot.size} values, got {lim.size}')
        tau_max = np.where((lim > 0) & (lim < robot), lim, robot)
        return cls(tau_max=tau_max, rate_max=float(get('torque_rate_limit')), ramp_time=float(get('ramp_time')),
                   hold_damping=float(get('hold_damping')), nominal_dt=float(get('nominal_period')),
                   max_dt=float(get('max_stamp_gap')))


def hold_torque(dyn, damping: float, nominal_dt: float) -> np.ndarray:
    """g(q) − d M(q) q̇ at the state ``dyn`` holds (d capped at 0.5/nominal_dt)."""
    d = min(float(damping), 0.5 / nominal_dt)
    g = dyn.gravity()
    if d == 0.0:
        return np.array(g, dtype=float)
    # np.dot: the same BLAS gemv as ``@`` on a C-ordered matrix and a vector (bit for
    # bit), without matmul's ufunc dispatch (~1 µs)
    return g - d * np.dot(dyn.mass(), dyn.dq)


class CommandLimiter:
    """The command path's limits with their state (last command, ramp start).

    ``apply(t_ns, tau_law, hold)``: ``hold`` is the hold torque or a callable that
    returns it (evaluated only when needed). ``__call__(t_ns, tau_law, dyn)`` takes
    it from a Dynamics-like object (gravity(), mass(), dq) that holds the state.
    Counters: ``saturated``, ``rate_limited``, ``nonfinite`` (commands affected),
    ``ramps`` (ramp starts), ``bad_dt`` (stamp steps replaced by the nominal period).
    """

    def __init__(self, params: LimitParams):
        self.params = params
        self.saturated = self.rate_limited = self.nonfinite = self.ramps = self.bad_dt = 0
        self.reset()

    @classmethod
    def from_params(cls, robot_tau_max, p) -> 'CommandLimiter':
        return cls(LimitParams.from_params(robot_tau_max, p))

    def configure(self, params: LimitParams) -> None:
        """New limits from the next command on; the ramp and the last command are kept."""
        self.params = params

    def reset(self) -> None:
        """Forget the last command: the next one starts a new ramp from the hold torque."""
        self._t0 = None
        self._t_prev = None
        self._prev = None
        self.ramp_alpha = 0.0
        self.last_dt = None
        self._steady = None     # the params of a finished ramp with a last command (see apply)

    @property
    def ramping(self) -> bool:
        return self._t0 is not None and self.ramp_alpha < 1.0

    def __call__(self, t_ns: int, tau_law, dyn) -> np.ndarray:
        p = self.params
        return self.apply(t_ns, tau_law, lambda: hold_torque(dyn, p.hold_damping, p.nominal_dt))

    def apply(self, t_ns: int, tau_law, hold) -> np.ndarray:
        p = self.params
        t_ns = int(t_ns)
        t_prev = self._t_prev
        if p is self._steady:
            # The usual tick in fewer steps: the ramp ended under these params (a = 1,
            # and it stays 1 for any later stamp) and there is a last command; a stamp
            # step in (0, max_dt] is used as it is. The same computation as below.
            dt = (t_ns - t_prev) * 1e-9
            if 0.0 < dt <= p.max_dt:
                self.last_dt = dt
                tau = _vector(tau_law, p.tau_max.shape)
                out = np.empty(tau.shape[0])
                prev = self._prev
                step = p.rate_max * dt
                flags = limit_command(tau, tau, 1.0, prev, True, step, p.tau_max, out)
                if flags:
                    self._count(flags, tau, hold, None, 1.0, prev, step, out)
                self._prev = out
                self._t_prev = t_ns
                return out.copy()
        dt = None
        if t_prev is not None:
            dt = (t_ns - t_prev) * 1e-9
            if dt > p.max_dt:
                self.reset()               # a gap: the arm may have moved; ramp again
                dt = t_prev = None
        t0 = self._t0
        if t0 is None:
            t0 = self._t0 = t_ns
            self.ramps += 1
        if p.ramp_time <= 0.0:
            a = 1.0
        else:
            # min(1, max(0, elapsed / ramp_time)) (elapsed = (t_ns − t0)·1e-9 s, finite)
            a = (t_ns - t0) * 1e-9 / p.ramp_time
            a = 1.0 if a >= 1.0 else (a if a > 0.0 else 0.0)
        self.ramp_alpha = a
        prev = self._prev
        step = 0.0
        if prev is not None:
            if dt is None or not (dt > 0.0):
                self.bad_dt += 1
                dt = p.nominal_dt
            step = p.rate_max * dt
        self.last_dt = dt
        tau_max = p.tau_max
        tau = _vector(tau_law, tau_max.shape)
        hold_v = _vector(hold() if callable(hold) else hold, tau.shape) if a < 1.0 else None
        # 1, 2, 3 and 5 in one compiled call (the numpy formulas, element by element);
        # a non-finite law torque is refused by it, and the hold torque takes its place.
        out = np.empty(tau.shape[0])
        flags = limit_command(tau, tau if hold_v is None else hold_v, a, tau if prev is None else prev,
                              prev is not None, step, tau_max, out)
        if flags:
            self._count(flags, tau, hold, hold_v, a, prev, step, out)
        self._prev = out
        if t_prev is None or t_ns > t_prev:
            self._t_prev = t_ns
        self._steady = p if a == 1.0 else None
        return out.copy()

    def _count(self, flags, tau, hold, hold_v, a, prev, step, out) -> None:
        """apply's flags: a refused (non-finite) law torque is replaced by the hold
        torque's limited value in ``out``; the counters of the limits that acted."""
        tau_max = self.params.tau_max
        if flags & NONFINITE:
            self.nonfinite += 1
            if hold_v is None:
                hold_v = _vector(hold() if callable(hold) else hold, tau.shape)
            flags = _limit(hold_v, hold_v, a, prev, step, tau_max, out)
            if flags & NONFINITE:          # the hold is not finite either: numpy's way, NaN through
                out[:], flags = _limit_numpy(hold_v, hold_v, a, prev, step, tau_max)
        if flags & RATE_LIMITED:
            self.rate_limited += 1
        if flags & SATURATED:
            self.saturated += 1


def _vector(x, shape) -> np.ndarray:
    """x as a float64 array of ``shape`` (no copy when it is one already; the kernel
    takes read-only arrays, e.g. a Dynamics result, as they are)."""
    a = x if type(x) is np.ndarray and x.dtype == _F64 else np.asarray(x, dtype=float)
    if a.shape != shape:
        raise ValueError(f'a torque of shape {a.shape}, expected {shape}')
    return a


def _limit(tau, hold, a, prev, step, tau_max, out) -> int:
    """kernels.sim.limit_command (tau, hold: _vector's; prev, out and tau_max: the
    limiter's own)."""
    return limit_command(tau, tau if hold is None else hold, a, tau if prev is None else prev, prev is not None,
                         step, tau_max, out)


def _limit_numpy(tau, hold, a, prev, step, tau_max) -> tuple[np.ndarray, int]:
    """The numpy formulas of limit_command, with its flags: the reference, used for
    values the kernel refuses (a hold torque that is not finite either)."""
    flags = 0
    if a < 1.0:
        tau = (1.0 - a) * hold + a * tau
    if prev is not None:
        lo, hi = prev - step, prev + step
        if np.any(tau < lo) or np.any(tau > hi):
            flags |= RATE_LIMITED
            tau = np.clip(tau, lo, hi)
    if np.any(np.abs(tau) > tau_max):
        flags |= SATURATED
        tau = np.clip(tau, -tau_max, tau_max)
    return tau, flags


# ---------------------------------------------------------------- the laws' own bounds
# What the laws limit before the command limiter above has to (issue 14): the tool
# reference they follow (ReferenceFilter, Workspace), the task error they act on
# (kernels.bounds.clip_task_error), the torque they ask for (priority_saturate), and
# what the controller does around them (LawHost: bumpless law switch; Watchdog).

# Defaults of the controller's parameters of the same names (controller_node.PARAMS).
BOUND_DEFAULTS = {
    'max_tool_speed': 0.25,          # m/s
    'max_tool_accel': 1.0,           # m/s^2
    'max_tool_rotation_speed': 1.0,  # rad/s
    'min_reach_sigma': 0.08,          # smallest singular value of the pose Jacobian at a running law's waypoint
    'max_task_error': 0.05,          # m
    'workspace_center': (0.0, 0.0, 0.31),   # m, world (the robot file gives each robot's)
    'workspace_radius': 0.85,        # m
    'workspace_z_min': 0.05,         # m
    'law_blend_time': 0.5,           # s
    'max_rest_speed': 0.5,           # rad/s (norm over the joints)
    'max_rest_accel': 2.0,           # rad/s^2
    'min_null_damping_ratio': 0.04,  # ζ_min of the null-space impedance per joint
    'max_damping_period_ratio': 0.5,     # c_B: B_d,i ≤ c_B m_i / T, K_v ≤ c_B / T
    'max_stiffness_period_ratio': 0.01,  # c_K: K_d,i ≤ c_K m_i / T², K_p ≤ c_K / T²
    'nominal_period': 0.001,         # s
    'min_task_damping_ratio': 0.05,  # ζ_min of Cases I and III's task loop (K_v ≥ 2 ζ_min √K_p)
    'max_joint_speed_factor': 1.0,   # × the robot description's velocity limits
    'max_power': 1000.0,             # W, Σ |τ_i q̇_i|
}


def _get(p, key):
    return p.get(key, BOUND_DEFAULTS[key]) if hasattr(p, 'get') else BOUND_DEFAULTS[key]


def torque_limits(robot_tau_max, p) -> np.ndarray:
    """The per-joint limits the command is saturated at (LimitParams.from_params' rule:
    a ``torque_limits`` entry of 0, or above the robot's limit, is the robot's limit)."""
    robot = np.asarray(robot_tau_max, dtype=float).reshape(-1)
    get = p.get if hasattr(p, 'get') else (lambda k, d: d)
    lim = np.asarray(get('torque_limits', DEFAULTS['torque_limits']), dtype=float).reshape(-1)
    if lim.size != robot.size:
        return robot.copy()
    return np.where((lim > 0) & (lim < robot), lim, robot)


class Workspace:
    """The tool targets a law accepts: a ball of ``workspace_radius`` around
    ``workspace_center`` (the shoulder), above the plane z = ``workspace_z_min``
    (world). A target outside is replaced by its projection on the boundary (the
    nearest point of the ball, then lifted to z_min) and the law reports it
    (``note``): the arm stops at the boundary, never stretches into a singularity."""

    def __init__(self, center, radius: float, z_min: float):
        self.center = np.asarray(center, dtype=float).reshape(3)
        self.radius = float(radius)
        self.z_min = float(z_min)

    @classmethod
    def from_params(cls, p) -> 'Workspace':
        return cls(_get(p, 'workspace_center'), _get(p, 'workspace_radius'), _get(p, 'workspace_z_min'))

    def project(self, x) -> tuple[np.ndarray, str]:
        """(the target inside, '' or the warning when it had to be moved)."""
        x = np.asarray(x, dtype=float).reshape(3)
        y = x.copy()
        d = y - self.center
        r = float(np.sqrt(d @ d))
        if r > self.radius:
            y = self.center + d * (self.radius / r)
        if y[2] < self.z_min:
            y[2] = self.z_min
            d = y - self.center
            r2 = float(d @ d)
            if r2 > self.radius ** 2:           # lifted out of the ball: back onto its rim at z_min
                h = self.z_min - self.center[2]
                rho = math.sqrt(max(self.radius ** 2 - h * h, 0.0))
                dxy = math.hypot(d[0], d[1])
                if dxy > 0.0:
                    y[:2] = self.center[:2] + d[:2] * (rho / dxy)
        if np.array_equal(x, y):
            return y, ''
        return y, (f'tool target {np.round(x, 4).tolist()} m is outside the workspace (ball of '
                   f'{self.radius:g} m around {np.round(self.center, 4).tolist()}, z >= {self.z_min:g}); '
                   f'stopping at its boundary {np.round(y, 4).tolist()}')


class ReferenceFilter:
    """A rate limiter of a reference r toward the goal x_g (the tool position, world,
    m; or with ``dim`` = n the null-space rest configuration q_d, rad), per tick of
    stamp time Δt (a step that is not in (0, 0.1] s moves nothing):

        d = x_g − r,  v* = d/‖d‖ · min(v_max, v_b(‖d‖), ‖d‖/Δt),
        v ← v + sat_{a_max Δt}(v* − v),   r ← r + v Δt,
        v_b(d) = a_max Δt (√(1/4 + 2 d/(a_max Δt²)) − 1/2),

    the speed ≤ v_max, the acceleration ≤ a_max (norms); v_b is the discrete braking
    curve (from v_b, slowing by a_max Δt a step covers exactly d), so r arrives at x_g
    without overshoot (at ‖d‖ < a_max Δt² with ‖v‖ ≤ a_max Δt it is set to x_g). A typed step of the goal
    becomes a smooth
    trapezoidal (or triangular) motion of r, as franka_ros2 filters its targets."""

    def __init__(self, v_max: float, a_max: float, dim: int = 3):
        self.v_max, self.a_max = float(v_max), float(a_max)
        self.dim = int(dim)
        self.r = None
        self.v = np.zeros(self.dim)
        self.goal = None
        self.active = False
        self._t = None

    def reset(self, r) -> None:
        """r = the given point (the present tool position), at rest (r's array is kept:
        a law may read it where it lives)."""
        if self.r is None:
            self.r = np.array(r, dtype=float).reshape(self.dim)
        else:
            self.r[:] = np.asarray(r, dtype=float).reshape(self.dim)
        self.v = np.zeros(self.dim)
        self.active = self.goal is not None and not np.array_equal(self.goal, self.r)

    def set_goal(self, goal) -> None:
        self.goal = np.array(goal, dtype=float).reshape(self.dim)
        self.active = self.r is not None and not (np.array_equal(self.goal, self.r) and not self.v.any())

    def step(self, t: float) -> np.ndarray:
        """r at stamp t [s] (the same array object, updated in place)."""
        t_prev, self._t = self._t, t
        if not self.active:
            return self.r
        dt = 0.0 if t_prev is None else t - t_prev
        if not (0.0 < dt <= 0.1):
            return self.r
        d = self.goal - self.r
        dist = math.sqrt(float(d @ d))
        a_dt = self.a_max * dt
        vn = math.sqrt(float(self.v @ self.v))
        if dist <= a_dt * dt and vn <= a_dt:
            self.r[:] = self.goal
            self.v[:] = 0.0
            self.active = False
            return self.r
        speed = min(self.v_max, a_dt * (math.sqrt(0.25 + 2.0 * dist / (a_dt * dt)) - 0.5), dist / dt)
        dv = (d * (speed / dist) if dist > 0.0 else np.zeros(self.dim)) - self.v
        dvn = math.sqrt(float(dv @ dv))
        if dvn > a_dt:
            dv *= a_dt / dvn
        self.v += dv
        self.r += self.v * dt
        return self.r


def priority_saturate(h, tau_task, tau_null, tau_max) -> tuple[np.ndarray, float]:
    """(τ, level) of kernels.bounds.priority_scale: h + α (τ_task + β τ_null), the
    null-space part scaled first (β), then the task as a whole (α), so every joint is
    within ±τ_max and the task's direction is kept (never clipped joint by joint)."""
    from robot_impedance.kernels.bounds import priority_scale  # noqa: PLC0415
    out = np.empty(len(h))
    level = priority_scale(np.asarray(h, dtype=float), np.asarray(tau_task, dtype=float),
                           np.asarray(tau_null, dtype=float), np.asarray(tau_max, dtype=float), out)
    return out, level


class Watchdog:
    """Joint-speed and power watchdog of the controller: a state with some
    |q̇_i| > ``max_joint_speed_factor`` · q̇_max,i (the robot description's velocity
    limits) or a mechanical power Σ |τ_i q̇_i| > ``max_power`` (τ the last command)
    trips it. ``check`` returns the reason ('' when the state is within both)."""

    def __init__(self, dq_max, factor: float, max_power: float):
        self.dq_lim = np.asarray(dq_max, dtype=float).reshape(-1) * float(factor)
        self._lim = self.dq_lim.tolist()     # the same limits as Python floats (`check`'s usual tick)
        self.max_power = float(max_power)
        self.trips = 0

    @classmethod
    def from_params(cls, dq_max, p) -> 'Watchdog':
        return cls(dq_max, _get(p, 'max_joint_speed_factor'), _get(p, 'max_power'))

    def check(self, dq, tau_prev) -> str:
        # The usual tick (float64 (n,) arrays, every joint finite and within its limit, the
        # power clearly below max_power) in Python floats: ~2 µs against ~9.5 for the numpy
        # form below, which decides everything else. The same verdict: |q̇_i| > lim_i or a
        # non-finite q̇_i is what the numpy form trips on; the power is summed in another
        # order than numpy's, so only a sum below max_power by far more than any rounding
        # of 7 non-negative terms (relative 1e-12) is taken here.
        lim = self._lim
        if (type(dq) is np.ndarray and dq.dtype == np.float64 and dq.shape == (len(lim),)
                and (tau_prev is None or (type(tau_prev) is np.ndarray and tau_prev.dtype == np.float64
                                          and tau_prev.shape == dq.shape))):
            v = dq.tolist()
            for x, lx in zip(v, lim):
                if abs(x) > lx or not math.isfinite(x):
                    break
            else:
                if tau_prev is None:
                    return ''
                power = 0.0
                for t, x in zip(tau_prev.tolist(), v):
                    power += abs(t * x)
                if power * (1.0 + 1e-12) < self.max_power:
                    return ''
        return self._check_numpy(dq, tau_prev)

    def _check_numpy(self, dq, tau_prev) -> str:
        dq = np.asarray(dq, dtype=float)
        over = np.abs(dq) > self.dq_lim
        if over.any() or not np.all(np.isfinite(dq)):
            i = int(np.argmax(np.abs(dq) / self.dq_lim))
            return (f'watchdog: joint {i + 1} at {dq[i]:.3g} rad/s, beyond its limit {self.dq_lim[i]:.3g} rad/s; '
                    'holding (gravity compensation, damped)')
        if tau_prev is not None:
            power = float(np.abs(np.asarray(tau_prev, dtype=float) * dq).sum())
            if power > self.max_power:
                return f'watchdog: power {power:.4g} W beyond max_power {self.max_power:g} W; holding'
        return ''


class LawHost:
    """The law in force and its switches (ControllerCore's: closed_loop hands it to its on_tick hook).

    ``switch(name, params, present)`` builds the new law (and the fallback of a law that
    needs the observer) with its targets from the present state where the switch does
    not set them: ``explicit`` names those that it does (e.g. x_d changed in the same
    parameter update, an ee_target); the others become the present tool position (x_d)
    and configuration (q_d). For ``law_blend_time`` s of stamp time after the switch the
    command blends bumplessly from the old law's torque to the new one's,
    τ = (1 − a) τ_old + a τ_new, a = (t − t_switch)/law_blend_time, both laws computed
    on the same state (the old law only while it blends, and only if it does not fail)."""

    def __init__(self, make, dyn, tool_frame: str, name: str, params):
        self._make, self.dyn, self.frame = make, dyn, tool_frame
        self.name = name
        self.law = make(name, dyn, params)
        self.fallback = make('nullspace_impedance', dyn, params) if self.law.needs_external_torque else None
        self.blend_time = float(_get(params, 'law_blend_time'))
        self._old = None
        self._t_switch = None
        self.blend_alpha = 1.0
        self.switches = 0

    def present_params(self, params, explicit=()) -> dict:
        """``params`` with x_d and q_d taken from the present state (dyn's) unless named
        in ``explicit``."""
        p = dict(params)
        if 'x_d' not in explicit:
            p['x_d'] = tuple(self.dyn.frame_origin(self.dyn.frame_id(self.frame)).tolist())
        if 'q_d' not in explicit:
            p['q_d'] = tuple(np.asarray(self.dyn.q, dtype=float).tolist())
        return p

    def switch(self, name: str, params, explicit=(), target=None) -> None:
        old = self.law
        # An explicit q_d of a law with a rate-limited rest reference (set_rest) is its
        # goal: the law starts at the present configuration and moves there, bounded.
        rest = 'q_d' in explicit and self.dyn.q is not None
        p = self.present_params(params, [k for k in explicit if k != 'q_d']) if self.dyn.q is not None \
            else dict(params)
        self.law = self._make(name, self.dyn, p)
        if rest and not hasattr(self.law, 'set_rest'):
            p['q_d'] = params['q_d']
            self.law = self._make(name, self.dyn, p)
        self.fallback = self._make('nullspace_impedance', self.dyn, p) if self.law.needs_external_torque else None
        if rest:
            for law in (self.law, self.fallback):
                if law is not None and hasattr(law, 'set_rest'):
                    law.set_rest(params['q_d'])
        if target is not None:
            for law in (self.law, self.fallback):
                if law is not None and hasattr(law, 'set_target'):
                    law.set_target(target)
        self.name = name
        self.blend_time = float(_get(params, 'law_blend_time'))
        self._old = old if self.blend_time > 0.0 else None
        self._t_switch = None
        self.switches += 1

    @property
    def blending(self) -> bool:
        return self._old is not None

    def blend(self, x, tau_new):
        """The command of this tick: τ_new, or during a switch's blend the mix with the
        old law's torque on the same state x (a LawInput)."""
        old = self._old
        if old is None:
            return tau_new
        if self._t_switch is None:
            self._t_switch = x.t
        a = (x.t - self._t_switch) / self.blend_time
        if not (a < 1.0):
            self._old, self.blend_alpha = None, 1.0
            return tau_new
        a = max(a, 0.0)
        self.blend_alpha = a
        try:
            if old.needs_external_torque and x.tau_ext is None:
                raise ValueError('no residual for the old law')
            tau_old = np.asarray(old.compute(x), dtype=float)
        except Exception:  # noqa: BLE001 (the old law cannot answer this state: no blend)
            self._old, self.blend_alpha = None, 1.0
            return tau_new
        if not np.all(np.isfinite(tau_old)):
            self._old, self.blend_alpha = None, 1.0
            return tau_new
        return (1.0 - a) * tau_old + a * np.asarray(tau_new, dtype=float)

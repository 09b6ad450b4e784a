"""A simulated human operator for co-manipulation (seed 1, §3) — pure numpy.

The operator's hand holds the tool and guides it along a planar path drawn on a
horizontal sheet (a writing task), or holds it still and shakes it (the stability
test of §3.1). Its force reaches the robot through the simulator (a force at the
tool point) and is what the simulated F/T sensor (``ee_wrench``) measures.

Model (all per subject, config/operators/subjects.yaml; world axes):
  * hand: a point mass m_h at x_h, moved by the arm's muscles as an impedance
    that chases the intention x_i:  F_arm = K_a (x_i − x_h) + D_a (ẋ_i − ẋ_h);
  * grip: the hand holds the handle through a spring–damper,
    F_grip = K_g (x_h − x) + D_g (ẋ_h − ẋ): the force on the tool (x: tool point);
    m_h ẍ_h = F_arm − F_grip (semi-implicit Euler at the physics step; the weight
    of the hand is carried by the operator and does not load the tool);
  * intention: a minimum-jerk profile in arc length along the path,
    s(φ) = l_d (10 u³ − 15 u⁴ + 6 u⁵), u = φ / T, over the subject's preferred
    time T; the plan clock φ advances at rate ρ ≤ 1 and the operator slows down
    when the tool resists:  ρ = min(1, F_c / ‖F_grip(t − τ_r)‖)  (F_c the
    subject's comfortable force);
  * vision: the operator sees the tool with the reaction delay τ_r and corrects
    the deviation from the path in the sheet plane: x_i = p(s) + k_c (p(s*) − x(t − τ_r))
    projected on the sheet, s* the arc length of the nearest path point (searched
    near the last one), height held at the sheet;
  * noise: an Ornstein–Uhlenbeck process of standard deviation σ and corner
    frequency f_n added to x_i in the sheet plane (planning noise), seeded per subject;
  * signal-dependent motor noise (Harris & Wolpert 1998): a force added to the
    arm's, F_sdn = k_sdn ‖F_arm‖ n(t) in the sheet plane, n a unit-variance OU
    process of corner f_sdn (the muscles' low-pass), so its standard deviation grows
    with the motor command: faster movements (larger forces) scatter more;
  * physiological tremor: a force F_tr in the sheet plane, band-limited around
    f_tr (8–12 Hz: a resonant AR(2) filter of white noise, centre f_tr, −3 dB
    bandwidth ±2 Hz) of standard deviation σ_tr [N] per axis.
  Both are off when their gains are 0 (then no random number is drawn for them, so
  the other noise's sequence is unchanged); seeded by the subject's seed.
The path's first point is placed at the tool position of the initial state (the
marker touches the sheet there at ``t_start``); before ``t_start`` the hand holds
the tool where it is. After the plan ends the operator keeps holding the end point.

Shake (``task: shake``): x_i = x_0 + A sin(2π f (t − t_start)) along ``axis`` for
``shake_time`` s, then x_0: the operator "shaking the end effector in a
neighbourhood of an initial configuration" of §3.1.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field, fields

import numpy as np
import yaml

from robot_impedance.kernels.sim import path_project
from robot_impedance.model.resources import find_config

__all__ = ['Subject', 'OperatorConfig', 'PlanarPath', 'Operator', 'load_subjects', 'load_path', 'free_reach',
           'fitts_study']


@dataclass(frozen=True)
class Subject:
    """One simulated person (SI units)."""

    name: str = 'subject'
    hand_mass: float = 1.0          # m_h [kg]
    arm_stiffness: float = 300.0    # K_a [N/m]
    arm_damping: float = 30.0       # D_a [N s/m]
    grip_stiffness: float = 2000.0  # K_g [N/m]
    grip_damping: float = 20.0      # D_g [N s/m]
    reaction_delay: float = 0.15    # τ_r [s]
    noise_std: float = 0.002        # σ [m]
    noise_hz: float = 2.0           # f_n [Hz]
    plan_time: float = 8.0          # T [s]
    comfort_force: float = 6.0      # F_c [N]
    correction: float = 0.5         # k_c [-]
    sdn_gain: float = 0.0           # k_sdn [-]: motor noise std / ‖F_arm‖ (0: off)
    sdn_hz: float = 5.0             # f_sdn [Hz]: its corner
    tremor_std: float = 0.0         # σ_tr [N] per axis (0: off)
    tremor_hz: float = 10.0         # f_tr [Hz]: the tremor band's centre
    seed: int = 0

    def __post_init__(self):
        for f in fields(self):
            v = getattr(self, f.name)
            if f.name in ('name', 'seed'):
                continue
            if not (isinstance(v, (int, float)) and np.isfinite(v) and v >= 0):
                raise ValueError(f'subject {self.name}: {f.name} must be a finite number >= 0, got {v!r}')
        if self.hand_mass <= 0 or self.plan_time <= 0 or self.comfort_force <= 0:
            raise ValueError(f'subject {self.name}: hand_mass, plan_time and comfort_force must be > 0')
        if not (0 < self.sdn_hz <= 100 and 2 <= self.tremor_hz <= 40 and self.sdn_gain <= 1):
            raise ValueError(f'subject {self.name}: sdn_hz in (0, 100], tremor_hz in [2, 40], sdn_gain <= 1')


def load_subjects(name: str = 'subjects') -> dict:
    with open(find_config('operators', name)) as f:
        data = yaml.safe_load(f) or {}
    return {k: Subject(name=k, **v) for k, v in data['subjects'].items()}


def load_path(name: str) -> np.ndarray:
    """Sheet-plane points (N, 2) [m] of config/paths/<name>.yaml (``points``, or a
    parametric ``curve``), relative to the first point."""
    with open(find_config('paths', name)) as f:
        data = yaml.safe_load(f) or {}
    if 'points' in data:
        pts = np.asarray(data['points'], dtype=float)
    elif data.get('curve') == 'lemniscate':
        a = float(data['size']) / 2.0
        th = np.linspace(0.0, 2 * np.pi, int(data.get('samples', 400)) + 1)
        # Bernoulli's lemniscate, started at its centre crossing
        pts = np.stack([a * np.sin(th) / (1 + np.cos(th) ** 2),
                        a * np.sin(th) * np.cos(th) / (1 + np.cos(th) ** 2)], axis=1)
    else:
        raise ValueError(f'path {name}: needs points or curve: lemniscate')
    if pts.ndim != 2 or pts.shape[1] != 2 or len(pts) < 2 or not np.all(np.isfinite(pts)):
        raise ValueError(f'path {name}: points must be N >= 2 finite (u, v) pairs')
    return pts - pts[0]


class PlanarPath:
    """A polyline on the sheet, resampled every ``ds`` metres; world points."""

    def __init__(self, uv: np.ndarray, origin: np.ndarray, ds: float = 0.001):
        uv = np.asarray(uv, dtype=float)
        seg = np.linalg.norm(np.diff(uv, axis=0), axis=1)
        s = np.concatenate([[0.0], np.cumsum(seg)])
        self.length = float(s[-1])
        n = max(int(np.ceil(self.length / ds)), 1) + 1
        self.s = np.linspace(0.0, self.length, n)
        u = np.interp(self.s, s, uv[:, 0])
        v = np.interp(self.s, s, uv[:, 1])
        self.points = np.stack([origin[0] + u, origin[1] + v, np.full(n, origin[2])], axis=1)
        self.origin = np.asarray(origin, dtype=float)
        self.origin_z = float(self.origin[2])

        # the same numbers as Python floats, for the per-step evaluations (a numpy
        # call on a 3-vector costs ~1 µs, a float operation ~0.05 µs)
        self._s_list = self.s.tolist()
        self._n_seg = len(self._s_list) - 1
        self._pts_list = [tuple(p) for p in self.points.tolist()]
        self._uv = np.ascontiguousarray(self.points[:, :2])

    def _segment(self, s: float):
        """(i, s clamped to the path): the resampled segment [i, i + 1] holding s."""
        # min(max(s, 0), L) and min(int(s / L · n_seg), n_seg − 1) as comparisons (the same
        # values, -0.0 and NaN included; ~0.5 µs less than the builtins a call)
        L = self.length
        if s < 0.0:
            s = 0.0
        elif s > L:
            s = L
        n_seg = self._n_seg
        i = int(s / L * n_seg)
        return (i if i < n_seg else n_seg - 1), s

    def _parts(self, s: float):
        """(a, b − a, f) of the segment [a, b] holding s (clamped), f its fraction there."""
        i, s = self._segment(s)
        si = self._s_list
        (a0, a1, a2), (b0, b1, b2) = self._pts_list[i], self._pts_list[i + 1]
        return (a0, a1, a2), (b0 - a0, b1 - a1, b2 - a2), (s - si[i]) / (si[i + 1] - si[i])

    def at_tuple(self, s: float) -> tuple:
        """``at`` as a tuple of floats."""
        (a0, a1, a2), (d0, d1, d2), f = self._parts(s)
        return a0 + f * d0, a1 + f * d1, a2 + f * d2

    def tangent_tuple(self, s: float) -> tuple:
        """``tangent`` as a tuple of floats."""
        return _unit(self._parts(s)[1])

    def at_tangent_tuple(self, s: float) -> tuple:
        """(``at_tuple(s)``, ``tangent_tuple(s)``): the same numbers, one segment lookup."""
        (a0, a1, a2), d, f = self._parts(s)
        return (a0 + f * d[0], a1 + f * d[1], a2 + f * d[2]), _unit(d)

    def at(self, s: float) -> np.ndarray:
        return np.array(self.at_tuple(s))

    def tangent(self, s: float) -> np.ndarray:
        return np.array(self.tangent_tuple(s))

    def project(self, p, s_near: float, window: float = 0.05) -> float:
        """Arc length of the path point nearest to p (sheet plane) within
        ``window`` m of arc length around ``s_near``."""
        return path_project(self.s, self._uv, float(s_near), float(window), float(p[0]), float(p[1]))


def _unit(d) -> tuple:
    """d / ‖d‖ (‖d‖ floored at 1e-12): the Euclidean norm summed left to right (tests
    compare with numpy's within a few ULP)."""
    d0, d1, d2 = d
    nd = max(math.sqrt(d0 * d0 + d1 * d1 + d2 * d2), 1e-12)
    return d0 / nd, d1 / nd, d2 / nd


_NOISE_BLOCK = 256   # normals drawn at a time for the planning noise (even: pairs)


def _min_jerk(u: float):
    # min(max(u, 0), 1) as comparisons (builtins' semantics: max(a, b) is b only if b > a)
    if 0.0 > u:
        u = 0.0
    if 1.0 < u:
        u = 1.0
    return u ** 3 * (10 - 15 * u + 6 * u * u), 30 * u * u * (1 - u) ** 2


@dataclass(frozen=True)
class OperatorConfig:
    task: str = 'path'              # 'path' | 'shake'
    path: str = 'lemniscate'        # config/paths/<path>.yaml
    subject: str = 's1'             # a subject of config/operators/<subjects>.yaml
    subjects: str = 'subjects'
    t_start: float = 0.5
    shake_amplitude: float = 0.02   # [m]
    shake_frequency: float = 2.0    # [Hz]
    shake_time: float = 1.0         # [s]
    shake_axis: tuple = (1.0, 0.0, 0.0)
    subject_overrides: dict = field(default_factory=dict)

    def __post_init__(self):
        if self.task not in ('path', 'shake'):
            raise ValueError(f"operator.task must be 'path' or 'shake', got {self.task!r}")
        ax = np.asarray(self.shake_axis, dtype=float).reshape(-1)
        if ax.shape != (3,) or not np.linalg.norm(ax) > 0:
            raise ValueError('operator.shake_axis must be a non-zero 3-vector')
        object.__setattr__(self, 'shake_axis', tuple(ax / np.linalg.norm(ax)))

    def resolve_subject(self) -> Subject:
        base = load_subjects(self.subjects)[self.subject]
        if not self.subject_overrides:
            return base
        d = {f.name: getattr(base, f.name) for f in fields(Subject)}
        d.update(self.subject_overrides)
        return Subject(**d)


class Operator:
    """State and force of the simulated operator; call ``force`` once per physics
    step with the tool position and velocity at that step.

    The per-step arithmetic is done on Python floats (3-vectors as tuples): the same
    IEEE operations, in the same order, as numpy's on arrays, at a tenth of the
    cost; the state is exposed as arrays (``x_h``, ``v_h``, ``x_i``, ``f_grip``)."""

    def __init__(self, cfg: OperatorConfig, dt: float, tool_p: np.ndarray):
        self.cfg, self.dt = cfg, float(dt)
        self.subj = s = cfg.resolve_subject()
        p0 = np.asarray(tool_p, dtype=float).copy()
        self.x0 = p0
        self.path = PlanarPath(load_path(cfg.path), p0) if cfg.task == 'path' else None
        self._x0 = tuple(p0.tolist())
        self._x_h = self._x0
        self._v_h = (0.0, 0.0, 0.0)
        self.phi = 0.0
        self.s_seen = 0.0
        self._noise = (0.0, 0.0)
        self._rng = np.random.default_rng(self.subj.seed)
        self._w_buf, self._w_next = [], 0     # its normals drawn ahead (_intention), and the next one's index
        # OU noise, exact discretisation: n ← a n + b w, w ~ N(0, 1) (numpy's exp and sqrt)
        a = np.exp(-2 * np.pi * s.noise_hz * self.dt)
        self._noise_a, self._noise_b = float(a), float(s.noise_std * np.sqrt(1 - a * a))
        # signal-dependent noise and tremor: their own generator, used only when on
        self._motor = s.sdn_gain > 0 or s.tremor_std > 0
        self._rng_m = np.random.default_rng([int(s.seed), 1998]) if self._motor else None
        a_s = float(np.exp(-2 * np.pi * s.sdn_hz * self.dt))
        self._sdn_a, self._sdn_b = a_s, float(np.sqrt(1 - a_s * a_s))     # unit-variance OU
        self._sdn = (0.0, 0.0)
        # tremor: y_k = c1 y_{k-1} + c2 y_{k-2} + b w_k, poles r e^{±iθ}, θ = 2π f_tr dt,
        # r = exp(−2π (2 Hz) dt) (−3 dB half-bandwidth ≈ 2 Hz), b for stationary std σ_tr
        r, th = float(np.exp(-2 * np.pi * 2.0 * self.dt)), 2 * np.pi * s.tremor_hz * self.dt
        c1, c2 = 2 * r * float(np.cos(th)), -r * r
        var1 = (1 - c2) / ((1 + c2) * ((1 - c2) ** 2 - c1 * c1))          # variance for b = 1
        self._tr_c1, self._tr_c2, self._tr_b = c1, c2, float(s.tremor_std / np.sqrt(var1))
        self._tr = ((0.0, 0.0), (0.0, 0.0))                                  # (y_{k-1}, y_{k-2})
        self._f_motor = (0.0, 0.0)
        nd = max(int(round(self.subj.reaction_delay / self.dt)), 0) + 1
        self._buf_p = [self._x0] * nd        # what the operator saw, τ_r ago (ring buffer)
        self._buf_f = [0.0] * nd
        self._k = 0
        self._f_grip = (0.0, 0.0, 0.0)
        self._x_i = self._x0
        self.t = 0.0

    x_h = property(lambda self: np.array(self._x_h), doc='hand position [m]')
    v_h = property(lambda self: np.array(self._v_h), doc='hand velocity [m/s]')
    x_i = property(lambda self: np.array(self._x_i), doc='intention [m]')
    f_grip = property(lambda self: np.array(self._f_grip), doc='force on the tool [N]')
    noise = property(lambda self: np.array(self._noise), doc='planning noise in the sheet plane [m]')
    f_motor = property(lambda self: np.array(self._f_motor),
                       doc='signal-dependent noise + tremor force on the hand, sheet plane [N]')

    @property
    def plan_done(self) -> bool:
        return self.path is not None and self.phi >= self.subj.plan_time

    def _intention(self, t: float, p_seen: tuple, f_seen: float):
        """(x_i, ẋ_i) at scene time t, as tuples."""
        c, s = self.cfg, self.subj
        if t < c.t_start:
            return self._x0, (0.0, 0.0, 0.0)
        if self.path is None:
            tt = t - c.t_start
            if tt >= c.shake_time:
                return self._x0, (0.0, 0.0, 0.0)
            w = 2 * np.pi * c.shake_frequency
            a_sin = c.shake_amplitude * float(np.sin(w * tt))
            a_cos = c.shake_amplitude * w * float(np.cos(w * tt))
            x0, ax = self._x0, c.shake_axis
            return (tuple(x0[k] + a_sin * ax[k] for k in range(3)), tuple(a_cos * ax[k] for k in range(3)))
        # min(1, F_c / f) and min(φ + ρ dt, T) as comparisons (min(a, b) is b only if b < a)
        rho = 1.0
        if f_seen > 0:
            r = s.comfort_force / f_seen
            if r < 1.0:
                rho = r
        phi = self.phi + rho * self.dt
        self.phi = s.plan_time if s.plan_time < phi else phi
        sm, dsm = _min_jerk(self.phi / s.plan_time)
        path = self.path
        L = path.length
        arc = L * sm
        target, (d0, d1, d2) = path.at_tangent_tuple(arc)
        T = s.plan_time
        vel = (d0 * L * dsm / T * rho, d1 * L * dsm / T * rho, d2 * L * dsm / T * rho)
        self.s_seen = path.project(p_seen, self.s_seen)
        seen = path.at_tuple(self.s_seen)
        # motor noise (OU, exact discretisation), sheet plane
        # two standard normals of _rng, drawn in blocks (the same sequence: numpy's
        # Generator fills an array normal by normal; ~0.1 µs a pair against ~1.5)
        k, buf = self._w_next, self._w_buf
        if k + 2 > len(buf):
            buf = self._w_buf = self._rng.standard_normal(_NOISE_BLOCK).tolist()
            k = 0
        w0, w1 = buf[k], buf[k + 1]
        self._w_next = k + 2
        a, b = self._noise_a, self._noise_b
        n0, n1 = self._noise
        self._noise = n0, n1 = a * n0 + b * w0, a * n1 + b * w1
        # x_i = target + k_c (seen − p_seen) in the sheet plane, + noise; at the sheet's height
        k_c = s.correction
        x_i = (target[0] + k_c * (seen[0] - p_seen[0]) + n0, target[1] + k_c * (seen[1] - p_seen[1]) + n1,
               path.origin_z)
        return x_i, vel

    def _motor_noise(self, a0: float, a1: float, a2: float):
        """The arm's force (sheet plane) plus signal-dependent noise and tremor."""
        s = self.subj
        w = self._rng_m.standard_normal(4).tolist()
        a, b = self._sdn_a, self._sdn_b
        n0, n1 = self._sdn
        self._sdn = n0, n1 = a * n0 + b * w[0], a * n1 + b * w[1]
        g = s.sdn_gain * math.sqrt(a0 * a0 + a1 * a1 + a2 * a2)
        (y0, y1), (z0, z1) = self._tr
        c1, c2, bt = self._tr_c1, self._tr_c2, self._tr_b
        u0, u1 = c1 * y0 + c2 * z0 + bt * w[2], c1 * y1 + c2 * z1 + bt * w[3]
        self._tr = (u0, u1), (y0, y1)
        f0, f1 = g * n0 + u0, g * n1 + u1
        self._f_motor = f0, f1
        return a0 + f0, a1 + f1

    def force(self, t: float, p, v) -> np.ndarray:
        """F_grip on the tool [N] for one physics step at scene time t (p, v: the
        tool's position and velocity, not kept)."""
        s = self.subj
        nd = len(self._buf_p)
        j = self._k % nd                         # oldest sample = τ_r ago
        x_i, v_i = self._intention(t, self._buf_p[j], self._buf_f[j])
        self._x_i = x_i
        p = tuple((p if type(p) is np.ndarray and p.dtype == np.float64 else np.asarray(p, dtype=float)).tolist())
        v = (v if type(v) is np.ndarray and v.dtype == np.float64 else np.asarray(v, dtype=float)).tolist()
        ka, da, kg, dg = s.arm_stiffness, s.arm_damping, s.grip_stiffness, s.grip_damping
        dt, m = self.dt, s.hand_mass
        (xh0, xh1, xh2), (vh0, vh1, vh2) = self._x_h, self._v_h
        (xi0, xi1, xi2), (vi0, vi1, vi2) = x_i, v_i
        (p0, p1, p2), (u0, u1, u2) = p, v
        # F_grip = K_g (x_h − x) + D_g (ẋ_h − ẋ); F_arm = K_a (x_i − x_h) + D_a (ẋ_i − ẋ_h)
        g0, g1, g2 = kg * (xh0 - p0) + dg * (vh0 - u0), kg * (xh1 - p1) + dg * (vh1 - u1), \
            kg * (xh2 - p2) + dg * (vh2 - u2)
        a0, a1, a2 = ka * (xi0 - xh0) + da * (vi0 - vh0), ka * (xi1 - xh1) + da * (vi1 - vh1), \
            ka * (xi2 - xh2) + da * (vi2 - vh2)
        if self._motor and t >= self.cfg.t_start:
            a0, a1 = self._motor_noise(a0, a1, a2)
        # semi-implicit Euler of the hand
        vh0, vh1, vh2 = vh0 + dt * (a0 - g0) / m, vh1 + dt * (a1 - g1) / m, vh2 + dt * (a2 - g2) / m
        self._v_h = vh0, vh1, vh2
        self._x_h = xh0 + dt * vh0, xh1 + dt * vh1, xh2 + dt * vh2
        f_grip = g0, g1, g2
        self._buf_p[j] = p
        # the Euclidean norm, summed left to right (tests compare with numpy's within a few ULP)
        self._buf_f[j] = math.sqrt(g0 * g0 + g1 * g1 + g2 * g2)
        self._k += 1
        self._f_grip = f_grip
        self.t = t
        return np.array(f_grip)


def free_reach(cfg: 'OperatorConfig', tool_mass: float = 0.2, dt: float = 0.001, settle: float = 0.0):
    """The operator alone: it moves a free point mass ``tool_mass`` [kg] (a light
    tool against nothing, no robot) along ``cfg``'s path, semi-implicit Euler at
    ``dt``. Returns (tool position at the end of the plan + ``settle`` s, the
    operator): the endpoint of one aimed movement."""
    x = np.zeros(3) + 0.0
    x[:] = (0.5, 0.0, 0.3)
    v = np.zeros(3)
    op = Operator(cfg, dt, x.copy())
    n = int(round((cfg.t_start + op.subj.plan_time + settle) / dt))
    for k in range(n):
        f = op.force(k * dt, x, v)
        v = v + dt * f / tool_mass
        x = x + dt * v
    return x, op


def fitts_study(subject: str = 's1', plan_times=(0.3, 0.45, 0.7, 1.1), trials: int = 16, path: str = 'reach_10cm',
                subjects: str = 'subjects_motor', tool_mass: float = 0.2, seed0: int = 100) -> dict:
    """Fitts' law of the simulated operator alone (no robot): for each movement time
    MT = plan time T, ``trials`` seeded reaches of the path's length A (a straight
    line: config/paths/reach_10cm.yaml, 0.1 m) with a free ``tool_mass``; the
    endpoint scatter along the movement, SD, gives the effective width
    W_e = 4.133 SD and the effective index of difficulty ID_e = log2(A / W_e + 1)
    (MacKenzie's Shannon form, ISO 9241-9); MT = a + b ID_e fitted by least squares.
    A speed–accuracy trade-off is SD growing as MT shrinks, i.e. b > 0."""
    rows = []
    A = None
    for T in plan_times:
        ends = []
        for k in range(trials):
            cfg = OperatorConfig(task='path', path=path, subject=subject, subjects=subjects, t_start=0.1,
                                 subject_overrides={'plan_time': float(T), 'seed': seed0 + k})
            x, op = free_reach(cfg, tool_mass)
            A = op.path.length
            ends.append(x - op.path.points[0])
        ends = np.array(ends)
        d = op.path.points[-1] - op.path.points[0]
        d = d / np.linalg.norm(d)
        along = ends @ d
        sd = float(np.std(along, ddof=1))
        perp = float(np.std(ends[:, :2] @ np.array([-d[1], d[0]]), ddof=1))
        we = 4.133 * sd
        rows.append({'MT_s': float(T), 'endpoint_sd_mm': 1e3 * sd, 'endpoint_sd_perp_mm': 1e3 * perp,
                     'mean_undershoot_mm': 1e3 * float(A - along.mean()), 'W_e_mm': 1e3 * we,
                     'ID_e_bits': float(np.log2(A / we + 1))})
    ide = np.array([r['ID_e_bits'] for r in rows])
    mt = np.array([r['MT_s'] for r in rows])
    b, a = np.polyfit(ide, mt, 1)
    r = float(np.corrcoef(ide, mt)[0, 1])
    return {'subject': subject, 'subjects': subjects, 'amplitude_m': A, 'trials': trials, 'tool_mass_kg': tool_mass,
            'rows': rows, 'fitts_a_s': float(a), 'fitts_b_s_per_bit': float(b), 'r': r}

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
    frequency f_n added to x_i in the sheet plane (motor noise), seeded per subject.
The path's first point is placed at the tool position of the initial state (the
marker touches the sheet there at ``t_start``); before ``t_start`` the hand holds
the tool where it is. After the plan ends the operator keeps holding the end point.

Shake (``task: shake``): x_i = x_0 + A sin(2π f (t − t_start)) along ``axis`` for
``shake_time`` s, then x_0: the operator "shaking the end effector in a
neighbourhood of an initial configuration" of §3.1.
"""
from __future__ import annotations

from dataclasses import dataclass, field, fields

import numpy as np
import yaml

from robot_impedance.resources import find_config

__all__ = ['Subject', 'OperatorConfig', 'PlanarPath', 'Operator', 'load_subjects', 'load_path']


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

    def at(self, s: float) -> np.ndarray:
        s = min(max(s, 0.0), self.length)
        i = min(int(s / self.length * (len(self.s) - 1)), len(self.s) - 2)
        f = (s - self.s[i]) / (self.s[i + 1] - self.s[i])
        return self.points[i] + f * (self.points[i + 1] - self.points[i])

    def tangent(self, s: float) -> np.ndarray:
        i = min(int(min(max(s, 0.0), self.length) / self.length * (len(self.s) - 1)), len(self.s) - 2)
        d = self.points[i + 1] - self.points[i]
        return d / max(np.linalg.norm(d), 1e-12)

    def project(self, p: np.ndarray, s_near: float, window: float = 0.05) -> float:
        """Arc length of the path point nearest to p (sheet plane) within
        ``window`` m of arc length around ``s_near``."""
        lo = np.searchsorted(self.s, s_near - window)
        hi = np.searchsorted(self.s, s_near + window) + 1
        d = self.points[lo:hi, :2] - p[:2]
        return float(self.s[lo + int(np.argmin(np.einsum('ij,ij->i', d, d)))])


def _min_jerk(u: float):
    u = min(max(u, 0.0), 1.0)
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
    step with the tool position and velocity at that step."""

    def __init__(self, cfg: OperatorConfig, dt: float, tool_p: np.ndarray):
        self.cfg, self.dt = cfg, float(dt)
        self.subj = cfg.resolve_subject()
        p0 = np.asarray(tool_p, dtype=float).copy()
        self.x0 = p0
        self.path = PlanarPath(load_path(cfg.path), p0) if cfg.task == 'path' else None
        self.x_h = p0.copy()
        self.v_h = np.zeros(3)
        self.phi = 0.0
        self.s_seen = 0.0
        self.noise = np.zeros(2)
        self._rng = np.random.default_rng(self.subj.seed)
        nd = max(int(round(self.subj.reaction_delay / self.dt)), 0) + 1
        self._buf_p = np.tile(p0, (nd, 1))
        self._buf_f = np.zeros(nd)
        self._k = 0
        self.f_grip = np.zeros(3)
        self.x_i = p0.copy()
        self.t = 0.0

    @property
    def plan_done(self) -> bool:
        return self.path is not None and self.phi >= self.subj.plan_time

    def _intention(self, t: float, p_seen: np.ndarray, f_seen: float):
        """(x_i, ẋ_i) at scene time t."""
        c, s = self.cfg, self.subj
        if t < c.t_start:
            return self.x0, np.zeros(3)
        if self.path is None:
            tt = t - c.t_start
            if tt >= c.shake_time:
                return self.x0, np.zeros(3)
            w = 2 * np.pi * c.shake_frequency
            ax = np.asarray(c.shake_axis)
            return self.x0 + c.shake_amplitude * np.sin(w * tt) * ax, c.shake_amplitude * w * np.cos(w * tt) * ax
        rho = min(1.0, s.comfort_force / f_seen) if f_seen > 0 else 1.0
        self.phi = min(self.phi + rho * self.dt, s.plan_time)
        sm, dsm = _min_jerk(self.phi / s.plan_time)
        L = self.path.length
        arc = L * sm
        target = self.path.at(arc)
        vel = self.path.tangent(arc) * L * dsm / s.plan_time * rho
        self.s_seen = self.path.project(p_seen, self.s_seen)
        corr = self.path.at(self.s_seen) - p_seen
        corr[2] = 0.0
        # motor noise (OU, exact discretisation), sheet plane
        a = np.exp(-2 * np.pi * s.noise_hz * self.dt)
        self.noise = a * self.noise + s.noise_std * np.sqrt(1 - a * a) * self._rng.standard_normal(2)
        x_i = target + s.correction * corr
        x_i[:2] += self.noise
        x_i[2] = self.path.origin[2]
        return x_i, vel

    def force(self, t: float, p: np.ndarray, v: np.ndarray) -> np.ndarray:
        """F_grip on the tool [N] for one physics step at scene time t."""
        s = self.subj
        nd = len(self._buf_p)
        j = self._k % nd                         # oldest sample = τ_r ago
        p_seen, f_seen = self._buf_p[j].copy(), float(self._buf_f[j])
        self.x_i, v_i = self._intention(t, p_seen, f_seen)
        f_arm = s.arm_stiffness * (self.x_i - self.x_h) + s.arm_damping * (v_i - self.v_h)
        f_grip = s.grip_stiffness * (self.x_h - p) + s.grip_damping * (self.v_h - v)
        self.v_h = self.v_h + self.dt * (f_arm - f_grip) / s.hand_mass
        self.x_h = self.x_h + self.dt * self.v_h
        self._buf_p[j] = p
        self._buf_f[j] = np.linalg.norm(f_grip)
        self._k += 1
        self.f_grip = f_grip
        self.t = t
        return f_grip

"""Scene descriptions for the simulator, read from YAML (pure: no rclpy, no MuJoCo).

A scene names the robot, the physics and control steps, the friction of the
simulated arm (which the controller's model does not contain), the initial
configuration and the objects around the arm. Every field has a default, so
``SceneConfig.from_dict({})`` is a valid Panda scene; unknown keys are refused so
that a misspelt option cannot be silently ignored.

Example (see config/scenes/ for the shipped ones)::

    robot: lwr4
    physics_dt: 0.001
    control_period: 0.002
    friction: {viscous: [0.5, 0.5, 0.3, 0.3, 0.2, 0.1, 0.1], coulomb: [0.3, ...]}
    initial_q: [0.785, -0.524, 0.0, -1.745, 0.524, -0.785, 0.0]
    ball:
      radius: 0.06
      stiffness: 1200.0
      start: [0.1, 0.2, 0.6]
      direction: [-1, 0, 0]
      speed: 0.045
      t_start: 1.0
      travel: 0.05
      hold: 10.0
    head: {radius: 0.1, position: [0.5, 0.5, 0.5]}
    tool_force: {force: [0, 0, -5], t_start: 1.0, t_end: 2.0}
    operator: {task: path, path: lemniscate, subject: s1, t_start: 0.5}   # robot_impedance/sim/operator.py
"""
from __future__ import annotations

import math

from dataclasses import dataclass, field, fields
from pathlib import Path

import numpy as np
import yaml

from robot_impedance.model.resources import find_config

from robot_impedance.sim.operator import OperatorConfig

__all__ = ['BallConfig', 'HeadConfig', 'ToolForceConfig', 'ElasticityConfig', 'SceneConfig', 'load_scene',
           'scene_path']


def _vec(value, n, name):
    arr = np.asarray(value, dtype=float).reshape(-1)
    if arr.size == 1 and n > 1:
        arr = np.full(n, float(arr[0]))
    if arr.size != n or not np.all(np.isfinite(arr)):
        raise ValueError(f'{name} must be {n} finite numbers, got {value!r}')
    return arr


def _build(cls, data: dict, where: str):
    if data is None:
        return None
    if not isinstance(data, dict):
        raise ValueError(f'{where} must be a mapping, got {data!r}')
    names = {f.name for f in fields(cls)}
    unknown = set(data) - names
    if unknown:
        raise ValueError(f'unknown keys {sorted(unknown)} in {where}; allowed: {sorted(names)}')
    return cls(**data)


@dataclass(frozen=True)
class BallConfig:
    """An elastic ball on a position-controlled mover (seed 1, §2.4).

    The mover goes from ``start`` along ``direction`` at ``speed`` for ``travel``
    metres (approach), stays there ``hold`` seconds, and returns to ``start`` at the
    same speed (retreat). The ball pushes on the robot as a linear spring of
    ``stiffness`` N/m on the penetration depth, with ``damping`` Ns/m on its rate.
    """

    radius: float = 0.06
    stiffness: float = 1200.0
    damping: float = 5.0
    start: tuple = (0.5, 0.5, 0.5)
    direction: tuple = (-1.0, 0.0, 0.0)
    speed: float = 0.045
    t_start: float = 1.0
    travel: float = 0.05
    hold: float = 10.0

    def __post_init__(self):
        object.__setattr__(self, 'start', tuple(_vec(self.start, 3, 'ball.start')))
        d = _vec(self.direction, 3, 'ball.direction')
        if np.linalg.norm(d) < 1e-9:
            raise ValueError('ball.direction must be non-zero')
        object.__setattr__(self, 'direction', tuple(d / np.linalg.norm(d)))
        for name in ('radius', 'stiffness', 'speed'):
            if not float(getattr(self, name)) > 0:
                raise ValueError(f'ball.{name} must be > 0')
        for name in ('damping', 't_start', 'travel', 'hold'):
            if not float(getattr(self, name)) >= 0:
                raise ValueError(f'ball.{name} must be >= 0')
        # the phase ends, computed once (`offset` runs every physics step); not a field
        t1 = self.t_start + self.travel / self.speed
        t2 = t1 + self.hold
        object.__setattr__(self, '_phase', (t1, t2, t2 + self.travel / self.speed))

    @property
    def t_contact_phase(self):
        """(approach end, hold end, retreat end) in scene seconds."""
        return self._phase

    def offset(self, t: float) -> float:
        """The mover's distance s [m] from ``start`` along ``direction`` at scene time t [s]."""
        t1, t2, t3 = self.t_contact_phase
        if t <= self.t_start:
            return 0.0
        if t <= t1:
            return self.speed * (t - self.t_start)
        if t <= t2:
            return self.travel
        if t <= t3:
            return self.travel - self.speed * (t - t2)
        return 0.0

    def position(self, t: float) -> np.ndarray:
        """Mover position at scene time t [s] (world frame, m)."""
        return np.asarray(self.start) + self.offset(t) * np.asarray(self.direction)


@dataclass(frozen=True)
class HeadConfig:
    """A sphere standing for the operator's head; it follows ``head_pose`` when a
    pose arrives, and sits at ``position`` until then. With ``contact`` false it is
    only drawn (it passes through the arm), so that runs that are compared tick by
    tick are not perturbed by a collision."""

    radius: float = 0.1
    position: tuple = (1.5, 1.5, 0.5)
    contact: bool = True

    def __post_init__(self):
        object.__setattr__(self, 'position', tuple(_vec(self.position, 3, 'head.position')))
        if not isinstance(self.contact, bool):
            raise ValueError('head.contact must be true or false')
        if not float(self.radius) > 0:
            raise ValueError('head.radius must be > 0')


# A scene's scripted tool force may not exceed these (the tool wrench topic has its own
# limits, sim_bridge parameters max_tool_force / max_tool_torque).
MAX_SCENE_FORCE = 1000.0   # N
MAX_SCENE_TORQUE = 100.0   # Nm


@dataclass(frozen=True)
class ToolForceConfig:
    """A force/torque the scene applies at the tool point (world axes) during
    [t_start, t_end) scene seconds; it is part of the external torque."""

    force: tuple = (0.0, 0.0, 0.0)
    torque: tuple = (0.0, 0.0, 0.0)
    t_start: float = 0.0
    t_end: float = float('inf')

    def __post_init__(self):
        object.__setattr__(self, 'force', tuple(_vec(self.force, 3, 'tool_force.force')))
        object.__setattr__(self, 'torque', tuple(_vec(self.torque, 3, 'tool_force.torque')))
        if math.hypot(*self.force) > MAX_SCENE_FORCE or math.hypot(*self.torque) > MAX_SCENE_TORQUE:
            raise ValueError(f'tool_force beyond {MAX_SCENE_FORCE} N / {MAX_SCENE_TORQUE} Nm: {self.force} '
                             f'{self.torque}')


@dataclass(frozen=True)
class ElasticityConfig:
    """Elastic joints, a two-mass model per joint (Spong's reduced model: the rotor's
    gyroscopic coupling neglected): the motor side θ of inertia B (reflected through
    the gear) is driven by the motor torque and coupled to the link side q by the
    harmonic drive and torque sensor, a spring K with damping D,
        B θ̈ = τ_m − τ_j,   τ_j = K (θ − q) + D (θ̇ − q̇),
    and τ_j is what acts on the link (MuJoCo's joint). Per joint, SI units
    (docs/MODELS.md for the values and their sources)."""

    stiffness: tuple = (15000.0, 15000.0, 15000.0, 15000.0, 8000.0, 8000.0, 8000.0)     # K [Nm/rad]
    damping: tuple = (20.0, 20.0, 12.0, 12.0, 4.0, 3.0, 3.0)                          # D [Nm s/rad]
    motor_inertia: tuple = (0.8, 0.8, 0.4, 0.4, 0.15, 0.1, 0.1)                        # B [kg m²]

    def __post_init__(self):
        for name in ('stiffness', 'damping', 'motor_inertia'):
            v = np.asarray(getattr(self, name), dtype=float).reshape(-1)
            if not (np.all(np.isfinite(v)) and np.all(v >= 0)) or (name != 'damping' and not np.all(v > 0)):
                raise ValueError(f'joint_elasticity.{name} must be finite and > 0 (damping >= 0), got {v!r}')
            object.__setattr__(self, name, tuple(float(x) for x in v))

    def arrays(self, n: int):
        """(K, D, B) as (n,) arrays."""
        return tuple(_vec(getattr(self, k), n, f'joint_elasticity.{k}')
                     for k in ('stiffness', 'damping', 'motor_inertia'))


@dataclass(frozen=True)
class SceneConfig:
    robot: str = 'panda'
    physics_dt: float = 0.001
    control_period: float = 0.001
    friction: dict = field(default_factory=dict)
    initial_q: tuple | None = None
    ball: BallConfig | None = None
    head: HeadConfig | None = None
    tool_force: ToolForceConfig | None = None
    operator: OperatorConfig | None = None
    # Hardware non-idealities (0 = ideal): the F/T sensor's own first-order low-pass
    # [Hz] (what ee_wrench reports), and whole control periods between a command and
    # its application (communication and the drives' torque loops).
    ft_filter_hz: float = 0.0
    actuation_delay: int = 0
    duration: float = 0.0
    # What limits a real torque loop (each off by default): elastic joints (a
    # two-mass model per joint, ElasticityConfig), the drives' torque-loop bandwidth
    # (a first-order lag on the motor torque, cutoff [Hz]), and the F/T sensor's
    # white noise per physics step [N, Nm] (before its filter, ft_filter_hz), seeded.
    joint_elasticity: ElasticityConfig | None = None
    torque_bandwidth_hz: float = 0.0
    ft_noise_force: float = 0.0
    ft_noise_torque: float = 0.0
    ft_noise_seed: int = 0

    def __post_init__(self):
        if not 1e-5 <= self.physics_dt <= 0.01:
            raise ValueError(f'physics_dt {self.physics_dt} s outside [1e-5, 0.01]')
        ratio = self.control_period / self.physics_dt
        if self.control_period < self.physics_dt or abs(ratio - round(ratio)) > 1e-9:
            raise ValueError(f'control_period {self.control_period} s must be a whole multiple of '
                             f'physics_dt {self.physics_dt} s')
        unknown = set(self.friction) - {'viscous', 'coulomb', 'armature'}
        if unknown:
            raise ValueError(f'unknown friction keys {sorted(unknown)}; allowed: viscous, coulomb, armature')
        if self.duration < 0:
            raise ValueError('duration must be >= 0 (0 = run until stopped)')
        if not (np.isfinite(self.ft_filter_hz) and self.ft_filter_hz >= 0):
            raise ValueError('ft_filter_hz must be >= 0 (0 = unfiltered)')
        for k in ('torque_bandwidth_hz', 'ft_noise_force', 'ft_noise_torque'):
            if not (np.isfinite(getattr(self, k)) and getattr(self, k) >= 0):
                raise ValueError(f'{k} must be >= 0 (0 = off)')
        if not (isinstance(self.actuation_delay, int) and 0 <= self.actuation_delay <= 100):
            raise ValueError('actuation_delay must be a whole number of control periods in [0, 100]')

    @property
    def substeps(self) -> int:
        return int(round(self.control_period / self.physics_dt))

    def friction_arrays(self, n: int):
        """(viscous [Nm s/rad], coulomb [Nm], armature [kg m^2]) per joint."""
        return tuple(_vec(self.friction.get(k, 0.0), n, f'friction.{k}') for k in ('viscous', 'coulomb', 'armature'))

    @classmethod
    def from_dict(cls, data: dict, **overrides) -> 'SceneConfig':
        data = dict(data or {})
        data.update({k: v for k, v in overrides.items() if v is not None})
        allowed = {f.name for f in fields(cls)}
        unknown = set(data) - allowed
        if unknown:
            raise ValueError(f'unknown scene keys {sorted(unknown)}; allowed: {sorted(allowed)}')
        data['ball'] = _build(BallConfig, data.get('ball'), 'ball')
        data['head'] = _build(HeadConfig, data.get('head'), 'head')
        data['tool_force'] = _build(ToolForceConfig, data.get('tool_force'), 'tool_force')
        data['operator'] = _build(OperatorConfig, data.get('operator'), 'operator')
        je = data.get('joint_elasticity')
        data['joint_elasticity'] = (ElasticityConfig() if je is True else None if je is False
                                    else _build(ElasticityConfig, je, 'joint_elasticity'))
        if data.get('initial_q') is not None:
            data['initial_q'] = tuple(float(v) for v in data['initial_q'])
        if data.get('friction') is None:
            data['friction'] = {}
        for k in ('physics_dt', 'control_period', 'duration', 'ft_filter_hz', 'torque_bandwidth_hz', 'ft_noise_force',
                  'ft_noise_torque'):
            if k in data:
                data[k] = float(data[k])
        return cls(**data)


def scene_path(name_or_path: str) -> Path:
    """A scene file: a path, or the name of a scene shipped in config/scenes."""
    return find_config('scenes', name_or_path)


def load_scene(name_or_path: str | None, **overrides) -> SceneConfig:
    data = {}
    if name_or_path:
        with open(scene_path(name_or_path)) as f:
            data = yaml.safe_load(f) or {}
    return SceneConfig.from_dict(data, **overrides)

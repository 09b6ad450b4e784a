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
Later issues add the null-space impedance laws of seed 1 and the Cartesian
null-space compliance of seed 2.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .dynamics import Dynamics

__all__ = ['LawInput', 'GravityCompensation', 'ZeroTorque', 'LAWS', 'make_law']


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

    def compute(self, x: LawInput) -> np.ndarray:
        return self.dyn.gravity() - self.damping * x.dq


class ZeroTorque:
    needs_external_torque = False

    def __init__(self, dyn: Dynamics):
        self.n = dyn.nq

    @classmethod
    def from_params(cls, dyn: Dynamics, p) -> 'ZeroTorque':
        return cls(dyn)

    def compute(self, x: LawInput) -> np.ndarray:
        return np.zeros(self.n)


LAWS = {'gravity_compensation': GravityCompensation, 'zero': ZeroTorque}


def make_law(name: str, dyn: Dynamics, params):
    try:
        cls = LAWS[name]
    except KeyError:
        raise ValueError(f'unknown law {name!r}; one of {sorted(LAWS)}') from None
    return cls.from_params(dyn, params)

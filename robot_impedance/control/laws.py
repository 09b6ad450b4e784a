"""Control laws (pure: numpy and robot_impedance.model.dynamics, no rclpy).

Every law maps the measured state at one control tick to a joint torque command
τ [Nm] in the sign convention of robot_impedance.model.dynamics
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
  * ``admittance``: seed 1, §3, eq. (12) with (14), redundancy by manipulability
    or DCI (robot_impedance.control.admittance).
  * ``cartesian_nullspace_compliance``: seed 2, eqs. (13)–(16): Cartesian impedance
    of the tool pose without inertia shaping, plus null-space compliance with Park's
    decomposition, its stiffness and damping varied by the SCBF supervisor.

Seed 1 writes its model as M q̈ + C q̇ + g + τ_ext = τ (its τ_ext is the torque the
robot exerts on the environment); ours is M q̈ + C q̇ + g = τ + τ_ext. Derived in our
convention (docs/SEED1.md), eqs. (5), (6) and (10) hold exactly as printed, with τ̂
and r estimates of our τ_ext; eq. (9)'s "r → −τ_ext" reads r → +τ_ext in ours.

The laws live in their own modules: ``law_input`` (LawInput), ``laws_seed1`` (Cases I–III),
``laws_seed2`` (seed 2's law and its PoseTrajectory), ``admittance``; this module holds the
two plain laws and the table ``LAWS`` that ``make_law`` builds a law from by name.
"""
from __future__ import annotations

import numpy as np

from robot_impedance.control.admittance import Admittance
from robot_impedance.control.law_input import LawInput
from robot_impedance.control.laws_seed1 import NullSpaceImpedance, TaskObserver
from robot_impedance.control.laws_seed2 import CartesianNullspaceCompliance, PoseTrajectory
from robot_impedance.control.laws_seed2 import _exp3  # noqa: F401 - test_kernels_scbf's reference
from robot_impedance.model.dynamics import Dynamics

__all__ = ['LawInput', 'GravityCompensation', 'ZeroTorque', 'NullSpaceImpedance', 'TaskObserver',
           'PoseTrajectory', 'CartesianNullspaceCompliance', 'LAWS', 'make_law']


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
        if self.damping == 0.0:
            # g − 0 q̇ (q̇ finite: Dynamics.update checks it): one copy of the model's g
            return self.dyn.raw_terms()[2].copy()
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


LAWS = {
    'gravity_compensation': GravityCompensation,
    'zero': ZeroTorque,
    'nullspace_impedance': lambda dyn, p: NullSpaceImpedance.from_params(dyn, p, use_residual=False),
    'task_observer': TaskObserver.from_params,
    'momentum_observer': lambda dyn, p: NullSpaceImpedance.from_params(dyn, p, use_residual=True),
    'cartesian_nullspace_compliance': CartesianNullspaceCompliance.from_params,
    'admittance': Admittance.from_params,
}


def make_law(name: str, dyn: Dynamics, params):
    try:
        build = LAWS[name]
    except KeyError:
        raise ValueError(f'unknown law {name!r}; one of {sorted(LAWS)}') from None
    return build(dyn, params) if not isinstance(build, type) else build.from_params(dyn, params)

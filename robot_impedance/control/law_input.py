"""The input of every control law at one tick (pure: numpy only)."""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = ['LawInput']


@dataclass(frozen=True, init=False)
class LawInput:
    """One tick's measurement: t [s] (sim or wall time of the state), q [rad],
    dq [rad/s], tau_ext [Nm] (an estimate of the external torque) or None,
    nullspace_delta (Δk_n [Nm/rad], Δd_n [Nm s/rad]) from the SCBF supervisor or None,
    wrench (6: force [N], torque [Nm]) the environment applies to the tool, world
    axes, at the tool point: the F/T sensor's ``ee_wrench`` stamped like the state,
    or None when it did not come; non-finite entries mean it came but was refused."""

    t: float
    q: np.ndarray
    dq: np.ndarray
    tau_ext: np.ndarray | None = None
    nullspace_delta: tuple | None = None
    wrench: np.ndarray | None = None

    def __init__(self, t: float, q: np.ndarray, dq: np.ndarray, tau_ext: np.ndarray | None = None,
                 nullspace_delta: tuple | None = None, wrench: np.ndarray | None = None):
        # The generated frozen __init__ sets each field through object.__setattr__
        # (~2.5 µs a tick); writing the instance dict directly is the same, in half.
        d = self.__dict__
        d['t'], d['q'], d['dq'], d['tau_ext'], d['nullspace_delta'], d['wrench'] = \
            t, q, dq, tau_ext, nullspace_delta, wrench

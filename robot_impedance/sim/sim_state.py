"""What the simulator publishes after each control period (pure: numpy only)."""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = ['SimState']


@dataclass(frozen=True, init=False)
class SimState:
    """The state published after a control period.

    t_ns: simulated time [ns]; q [rad], dq [rad/s]; tau [Nm] the torque applied over
    the period that led here; tau_ext [Nm] the true external torque (see module);
    ee_force / ee_torque [N, Nm]: the wrench the environment applies to the tool
    (bodies distal of the wrist flange), at the tool point, world axes (the ideal
    F/T sensor: no tool gravity or inertia in it)."""

    t_ns: int
    q: np.ndarray
    dq: np.ndarray
    tau: np.ndarray
    tau_ext: np.ndarray
    ee_force: np.ndarray
    ee_torque: np.ndarray

    def __init__(self, t_ns: int, q: np.ndarray, dq: np.ndarray, tau: np.ndarray, tau_ext: np.ndarray,
                 ee_force: np.ndarray, ee_torque: np.ndarray):
        # The generated frozen __init__ sets each field through object.__setattr__
        # (~2 µs a state); writing the instance dict directly is the same, in less.
        d = self.__dict__
        d['t_ns'], d['q'], d['dq'], d['tau'], d['tau_ext'], d['ee_force'], d['ee_torque'] = \
            t_ns, q, dq, tau, tau_ext, ee_force, ee_torque

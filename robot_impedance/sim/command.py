"""The guard between a controller's torque command and the physics: a command that is
not finite, has the wrong size or is beyond what a controller could mean is refused
(CommandError); each joint is clamped at its effort limit (pure: numpy and a kernel).
"""
from __future__ import annotations

import numpy as np

from robot_impedance.kernels.sim import clamp_count

__all__ = ['CommandError', 'sanitize_command']

_F64 = np.dtype(np.float64)


class CommandError(ValueError):
    """A torque command that must not reach the physics."""


def sanitize_command(tau, tau_max: np.ndarray, plausible: np.ndarray | None = None) -> tuple[np.ndarray, int]:
    """Refuse a non-finite or mis-sized command, and one beyond ``plausible`` (per
    joint: corrupt, not a torque a controller meant); clamp each joint at ±tau_max.

    Returns (clamped torque, number of joints that were clamped).
    """
    tau = np.asarray(tau, dtype=float)
    if tau.shape != tau_max.shape:
        raise CommandError(f'torque command has shape {tau.shape}, expected {tau_max.shape}')
    if plausible is not None and tau.ndim == 1:
        for k, (x, b) in enumerate(zip(tau.tolist(), plausible.tolist())):
            if not -b <= x <= b:     # (NaN fails too)
                raise CommandError(f'implausible torque command: joint {k} {x:.6g} Nm beyond ±{b:.6g} Nm '
                                   '(refused as corrupt, not clamped)')
    if tau.ndim == 1 and tau_max.dtype == _F64:
        # the usual case in one compiled call: the same clip and count as below (tau is
        # float64 here; the kernel takes read-only arrays as well)
        clamped = np.empty(tau.shape[0])
        count = clamp_count(tau, tau_max, clamped)
        if count < 0:
            raise CommandError(f'non-finite torque command {tau.tolist()}')
        return clamped, count
    if not np.all(np.isfinite(tau)):
        raise CommandError(f'non-finite torque command {tau.tolist()}')
    clamped = np.clip(tau, -tau_max, tau_max)
    return clamped, int(np.count_nonzero(clamped != tau))

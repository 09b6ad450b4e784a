"""Kernels of the controller's model (robot_impedance.model.dynamics); see the package's rules.

`store_state` replaces the input check and the state copies of `Dynamics.update`
(numpy's finiteness test and two ``copy`` calls, ~0.4–0.8 µs each on a 7-vector), and
tells an unchanged state (the observer's and the controller's update of one shared model
in the same tick) so that `update` can skip Pinocchio's pass.
"""
from __future__ import annotations

import math

from robot_impedance.kernels import kernel

__all__ = ['store_state']

# Inputs typed read-only (a writable array converts to them, not the reverse); the
# outputs are Dynamics' own contiguous buffers.
_V = 'Array(float64, 1, "A", readonly=True)'


@kernel(f'int64({_V}, {_V}, float64[::1], float64[::1])')
def store_state(q, dq, q_out, dq_out):
    """0 if an entry of q or dq is not finite (the outputs untouched); else 2 if q and
    dq equal q_out and dq_out bit for bit (nothing written), else 1 after q_out = q,
    dq_out = dq. q_out, dq_out have q's and dq's sizes (not checked). Finite as in
    kernels.laws.all_finite: x · 0 is 0 for a finite x, NaN otherwise. Bit for bit:
    equal and of the same sign (0.0 and -0.0 differ)."""
    z = 0.0
    for i in range(q.size):
        z += q[i] * 0.0
    for i in range(dq.size):
        z += dq[i] * 0.0
    if z != 0.0:
        return 0
    same = True
    for i in range(q.size):
        if q[i] != q_out[i] or math.copysign(1.0, q[i]) != math.copysign(1.0, q_out[i]):
            same = False
            break
    if same:
        for i in range(dq.size):
            if dq[i] != dq_out[i] or math.copysign(1.0, dq[i]) != math.copysign(1.0, dq_out[i]):
                same = False
                break
    if same:
        return 2
    for i in range(q.size):
        q_out[i] = q[i]
    for i in range(dq.size):
        dq_out[i] = dq[i]
    return 1

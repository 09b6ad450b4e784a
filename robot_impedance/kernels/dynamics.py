"""Kernels of the controller's model (robot_impedance.model.dynamics); see the package's rules.

`store_state` replaces the input check and the state copies of `Dynamics.update`
(numpy's finiteness test and two ``copy`` calls, ~0.4–0.8 µs each on a 7-vector).
"""
from __future__ import annotations

from robot_impedance.kernels import kernel

__all__ = ['store_state']

# Inputs typed read-only (a writable array converts to them, not the reverse); the
# outputs are Dynamics' own contiguous buffers.
_V = 'Array(float64, 1, "A", readonly=True)'


@kernel(f'boolean({_V}, {_V}, float64[::1], float64[::1])')
def store_state(q, dq, q_out, dq_out):
    """If every entry of q and dq is finite: q_out = q, dq_out = dq, True; else False
    and the outputs untouched. q_out, dq_out have q's and dq's sizes (not checked).
    Finite as in kernels.laws.all_finite: x · 0 is 0 for a finite x, NaN otherwise."""
    z = 0.0
    for i in range(q.size):
        z += q[i] * 0.0
    for i in range(dq.size):
        z += dq[i] * 0.0
    if z != 0.0:
        return False
    for i in range(q.size):
        q_out[i] = q[i]
    for i in range(dq.size):
        dq_out[i] = dq[i]
    return True

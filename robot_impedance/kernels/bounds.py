"""Kernels of the laws' bounds (robot_impedance.control.command_limits: ReferenceFilter,
priority_saturate; robot_impedance.control.laws' bounded task error), see the package's rules.

They are the per-tick checks that must cost next to nothing while no bound binds:
one compiled call each instead of the handful of numpy calls (1–2 µs apiece) they
replace. The numpy references are in test/unit/test_bounded_laws.py.
"""
from __future__ import annotations

import math

from robot_impedance.kernels import kernel

__all__ = ['clip_task_error', 'exceeds', 'priority_scale']

_V = 'Array(float64, 1, "A", readonly=True)'


@kernel('float64(float64[:], ' + _V + ', ' + _V + ', float64)')
def clip_task_error(G, r, x, e_max):
    """G[:3] = x + sat(r − x), sat(e) = e · min(1, e_max/‖e‖): the reference the law
    sees, its task error x̃ = G[:3] − x bounded to e_max in norm along the true error's
    direction. Returns ‖r − x‖ (NaN if a size does not fit)."""
    if G.size < 3 or r.size != 3 or x.size != 3:
        return math.nan
    e0, e1, e2 = r[0] - x[0], r[1] - x[1], r[2] - x[2]
    nrm = math.sqrt(e0 * e0 + e1 * e1 + e2 * e2)
    if nrm > e_max:
        s = e_max / nrm
        e0, e1, e2 = e0 * s, e1 * s, e2 * s
    G[0], G[1], G[2] = x[0] + e0, x[1] + e1, x[2] + e2
    return nrm


@kernel('boolean(' + _V + ', ' + _V + ')')
def exceeds(tau, tau_max):
    """True iff some |τ_i| > τ_max,i or τ_i is not finite (sizes must match: else True)."""
    if tau.size != tau_max.size:
        return True
    for i in range(tau.size):
        a = tau[i]
        if not (abs(a) <= tau_max[i]):
            return True
    return False


@kernel('float64(' + _V + ', ' + _V + ', ' + _V + ', ' + _V + ', float64[:])')
def priority_scale(h, t_task, t_null, tau_max, out):
    """Task-priority saturation: out = h + α (τ_task + β τ_null) with the largest
    β ∈ [0, 1] at α = 1 that keeps every |out_i| ≤ τ_max,i; if no β ∈ [0, 1] fits,
    β = 0 and the largest α ∈ [0, 1] that fits; if h alone does not fit (gravity and
    Coriolis beyond the limits), α = 0 and out = h (the command limiter clips it).
    Returns β + α (2: nothing scaled, in [1, 2): the null space scaled, < 1: the task
    scaled too)."""
    n = h.size
    full = True                        # the usual tick: nothing to scale
    for i in range(n):
        if not (abs(h[i] + t_task[i] + t_null[i]) <= tau_max[i]):
            full = False
            break
    if full:
        for i in range(n):
            out[i] = h[i] + t_task[i] + t_null[i]
        return 2.0
    # β: each joint keeps |a_i + β b_i| ≤ L_i (a = h + τ_task, b = τ_null) on an interval
    # of β; the largest β of their intersection with [0, 1] (which need not hold 0: the
    # null-space torque may pull a joint back inside its limit).
    lo, hi = 0.0, 1.0
    for i in range(n):
        a = h[i] + t_task[i]
        b = t_null[i]
        L = tau_max[i]
        if b > 0.0:
            lo = max(lo, (-L - a) / b)
            hi = min(hi, (L - a) / b)
        elif b < 0.0:
            lo = max(lo, (L - a) / b)
            hi = min(hi, (-L - a) / b)
        elif not (abs(a) <= L):
            lo, hi = 1.0, 0.0          # this joint cannot fit at any β
    if lo <= hi:
        beta = hi
        for i in range(n):
            out[i] = h[i] + t_task[i] + beta * t_null[i]
        return 1.0 + beta
    alpha = 1.0
    for i in range(n):                 # α for a = h, b = τ_task
        a = h[i]
        b = t_task[i]
        L = tau_max[i]
        if abs(a) > L:
            alpha = 0.0
            break
        v = a + b
        if v > L:
            alpha = min(alpha, (L - a) / b)
        elif v < -L:
            alpha = min(alpha, (-L - a) / b)
    alpha = max(alpha, 0.0)
    for i in range(n):
        out[i] = h[i] + alpha * t_task[i]
    return alpha

"""Kernels of the simulation bridge and the command path (see the package's rules).

What they replace is numpy glue around small vectors, each a handful of numpy calls
of 1–6 µs whatever their flops: the ball's broad phase over the robot's geoms, the
bridge's refusal and clamping of a torque command, the controller's ramp, rate
limit and saturation (robot_impedance.control.command_limits), and the simulated operator's
search of the path point nearest to the tool (robot_impedance.sim.operator).

Every kernel does exactly the element-wise operations of the numpy code it
replaces, in the same order, so the results are bit-identical; in particular the
clamps are numpy's ``np.clip`` of floats, min(max(x, lo), hi) with
max(x, lo) = x if x is NaN or x > lo else lo (and min alike), so that a NaN
propagates and a tie keeps the bound as there; the few sums (of squares) are taken
in numpy's order for 3-vectors, left to right.

Arrays a kernel only reads are typed read-only, so that a Dynamics result (read-only)
is accepted as it is; the others (outputs, ball_near's inputs) take writable arrays
only: numba refuses a read-only one with a TypeError that costs ~0.3 ms.
"""
from __future__ import annotations

import math

import numba

from robot_impedance.kernels import kernel

__all__ = ['ball_near', 'clamp_count', 'limit_command', 'path_project', 'RATE_LIMITED', 'SATURATED', 'NONFINITE']

# limit_command's flags
RATE_LIMITED = 1
SATURATED = 2
NONFINITE = 4


@numba.njit(inline='always')
def _clip(x, lo, hi):
    """np.clip of one float (numpy's _NPY_CLIP)."""
    y = x if (x != x or x > lo) else lo
    return y if (y != y or y < hi) else hi


@kernel('int64(float64[:, :], int64[:], float64[:], float64, float64[:], int64[:])')
def ball_near(geom_xpos, ids, c, radius, rbound, out):
    """Broad phase of the ball contact: writes to ``out`` the positions k (into
    ``ids``) of the geoms whose bounding sphere reaches the ball,
    ‖xpos[ids[k]] − c‖ ≤ radius + rbound[k]; returns how many."""
    m = 0
    for k in range(ids.shape[0]):
        g = ids[k]
        d0 = geom_xpos[g, 0] - c[0]
        d1 = geom_xpos[g, 1] - c[1]
        d2 = geom_xpos[g, 2] - c[2]
        if math.sqrt(d0 * d0 + d1 * d1 + d2 * d2) <= radius + rbound[k]:
            out[m] = k
            m += 1
    return m


# read-only inputs (a writable array converts to them, not the reverse)
_RV = 'Array(float64, 1, "A", readonly=True)'


@kernel(f'int64({_RV}, {_RV}, float64[:])')
def clamp_count(tau, tau_max, out):
    """out = clip(tau, −tau_max, tau_max); returns the number of clamped joints, or
    −1 (out untouched) when tau has a non-finite value."""
    for i in range(tau.shape[0]):
        if not math.isfinite(tau[i]):
            return -1
    count = 0
    for i in range(tau.shape[0]):
        x = tau[i]
        lo = -tau_max[i]
        hi = tau_max[i]
        y = _clip(x, lo, hi)
        if y != x:
            count += 1
        out[i] = y
    return count


@kernel(f'int64({_RV}, {_RV}, float64, {_RV}, boolean, float64, {_RV}, float64[:])')
def limit_command(tau, hold, a, prev, has_prev, step, tau_max, out):
    """The command limiter's element-wise part (robot_impedance.control.command_limits, steps
    2, 3 and 5) into ``out``:
      a < 1: the ramp, τ = (1 − a) τ_hold + a τ (``hold`` is not read otherwise);
      has_prev: clip τ to [prev − step, prev + step] when any joint is outside;
      clip τ to ±tau_max when any |τ| exceeds it.
    Returns the flags RATE_LIMITED | SATURATED of the limits that acted, or
    NONFINITE alone (out untouched) when tau has a NaN or an infinity."""
    n = tau.shape[0]
    for i in range(n):
        if not math.isfinite(tau[i]):
            return NONFINITE
    for i in range(n):
        out[i] = tau[i]
    if a < 1.0:
        b = 1.0 - a
        for i in range(n):
            out[i] = b * hold[i] + a * tau[i]
    flags = 0
    if has_prev:
        outside = False
        for i in range(n):
            if out[i] < prev[i] - step or out[i] > prev[i] + step:
                outside = True
        if outside:
            flags |= RATE_LIMITED
            for i in range(n):
                lo = prev[i] - step
                hi = prev[i] + step
                out[i] = _clip(out[i], lo, hi)
    over = False
    for i in range(n):
        if abs(out[i]) > tau_max[i]:
            over = True
    if over:
        flags |= SATURATED
        for i in range(n):
            lo = -tau_max[i]
            hi = tau_max[i]
            out[i] = _clip(out[i], lo, hi)
    return flags


@numba.njit(inline='always')
def _search_left(a, v):
    """np.searchsorted(a, v) (side 'left') on a sorted a: the first i with a[i] >= v."""
    lo = 0
    hi = a.shape[0]
    while lo < hi:
        mid = (lo + hi) // 2
        if a[mid] < v:
            lo = mid + 1
        else:
            hi = mid
    return lo


@kernel('float64(float64[:], float64[:, :], float64, float64, float64, float64)')
def path_project(s, points, s_near, window, px, py):
    """robot_impedance.sim.operator.PlanarPath.project: the arc length s[k] of the path point
    nearest to (px, py) in the sheet plane among those within ``window`` of arc
    length around ``s_near`` (the first of equal ones, as np.argmin; a NaN distance
    wins, as there)."""
    lo = _search_left(s, s_near - window)
    hi = min(_search_left(s, s_near + window) + 1, s.shape[0])
    best = lo
    d_best = math.inf
    for k in range(lo, hi):
        d0 = points[k, 0] - px
        d1 = points[k, 1] - py
        d = d0 * d0 + d1 * d1
        if d != d:
            return s[k]
        if d < d_best:
            d_best = d
            best = k
    return s[best]

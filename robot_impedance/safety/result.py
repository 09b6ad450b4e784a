"""The result of one SafetySupervisor.step (robot_impedance.safety.supervisor): an
immutable record without a __dict__, built in one call each tick.

Pure module: numpy only; no ROS.
"""
from __future__ import annotations

import functools
import math
from types import MappingProxyType
from typing import Mapping, NamedTuple

import numpy as np

from robot_impedance.safety.qp import QPStatus

__all__ = ['SupervisorResult']


class SupervisorResult(NamedTuple):
    """Output of one `SafetySupervisor.step` (immutable, no __dict__: built in one call
    each tick; compared by identity, as an object).

    Attributes:
        z: applied [Δk_n, Δd_n] (2,) [Nm/rad, Nm s/rad].
        delta_tau: Δτ_ns = Nᵀ (Δk_n Z Δq - Δd_n v_N) [Nm] (n,) (eq. 25), to ADD to the
            nominal torque.
        k_n, d_n: applied null-space stiffness k_n + Δk_n and damping d_n + Δd_n.
        status: QPStatus of this tick (SHUTDOWN while latched).
        shutdown: True while the safety shutdown is latched (until `reset`).
        reason: why it is latched / failed ('' when solved).
        active: (L + 5,) bool, active rows, in row_names order (all False when not solved).
        row_names: ('bf:<link>', ..., 'tank', 'k_n>=eps', 'd_n>=eps', 'k_n<=k_max',
            'd_n<=d_max').
        h: (L,) barrier values [m/s], or None when the head is unknown.
        h_min, h_min_link: smallest h and its link (-inf, None when unknown).
        distance_min: smallest head-centre-to-link-surface distance [m] (nan when unknown).
        tank_energy: T after this tick [J].
        alpha_bound: right side of eq. (19) at the applied gains [1/s].
        solve_time_us: the QP solver's own solve time [µs] (exact kernel or ProxSuite;
            nan when the QP was not solved). With the fused step kernel (the default
            exact solver on a revolute chain) the rows and the solve are one call: its time.
        qp_time_us: QP update + solve + checks [µs]; step_time_us: the whole step [µs].
        iterations: ProxSuite iterations (0 with the exact solver).
        row_state: (L,) int, per link ROW_ACTIVE / ROW_MONITOR / ROW_FAR /
            ROW_NO_AUTHORITY (ROW_STATES names them), or None when the head is unknown.
        unmovable: links whose h_i < recover_margin and whose row is not in the QP for
            want of authority or being monitored only: what the null space cannot move
            away (for a Cartesian-level reaction).
        violated: with status RELAXED, {row name: normalised violation} of the rows the
            applied z still violates.
        alpha: the α used in the tank row this tick [1/s].
    """

    z: np.ndarray
    delta_tau: np.ndarray
    k_n: float
    d_n: float
    status: QPStatus
    shutdown: bool
    reason: str
    active: np.ndarray
    row_names: tuple[str, ...]
    h: np.ndarray | None
    h_min: float
    h_min_link: str | None
    distance_min: float
    tank_energy: float
    alpha_bound: float
    solve_time_us: float
    qp_time_us: float
    step_time_us: float
    iterations: int
    row_state: np.ndarray | None = None
    unmovable: tuple = ()
    violated: Mapping = MappingProxyType({})   # read-only: one shared empty default
    alpha: float = math.nan

    __eq__ = object.__eq__
    __ne__ = object.__ne__
    __hash__ = object.__hash__


_result = functools.partial(tuple.__new__, SupervisorResult)  # SupervisorResult of all its fields, in order

"""The energy tank of seed 2, eqs. (38)-(43): the null-space stiffness variation is paid
from a virtual reservoir filled by the damping, which never drops below δ (eq. 38).
Derivation and choices in docs/SEED2.md §tank. Pure module: numpy only; no ROS.
"""
from __future__ import annotations

import math

import numpy as np

from robot_impedance.safety.params import TankParams

__all__ = ['EnergyTank', 'TankDepletedError']


class TankDepletedError(RuntimeError):
    """An update would take the tank below δ; the update was not applied."""


class EnergyTank:
    """Virtual energy storage of seed 2, eqs. (38)-(43), discretised per control period.

    Over one period [t_s, t_f], dt = t_f - t_s, with the state of t_s:
        ∫ P_D ≈ dt (d_n + Δd_n)/2 ‖w‖²,  w = v_N - α Z Δq            (39)
        ∫ P_K ≈ (Δk_n(t_f) - Δk_n(t_s))/2 ‖Δq‖²                       (40)
    (k̇_n ≈ (Δk_n(t_f) - Δk_n(t_s))/dt, so dt cancels: no division), and
        T(t_f) = T(t_s) + ∫ P_D - ∫ P_K ≥ δ                            (38)
    is linear in z = [Δk_n(t_f), Δd_n(t_f)]:  A_T z ≤ b_T with           (41)
        A_T = [ ½ ‖Δq‖²,  -dt/2 ‖w‖² ]                                   (42)
        b_T = d_n dt/2 ‖w‖² + Δk_n(t_s)/2 ‖Δq‖² + T(t_s) - δ            (43)
    (b_T additionally minus params.margin). `update` applies exactly the same
    discrete formula, so a z satisfying the row keeps T ≥ δ, and it refuses
    (TankDepletedError, state unchanged) any z that would not.
    """

    def __init__(self, params: TankParams) -> None:
        self.params = params
        self._T = float(params.T0)
        self._dk_prev = 0.0

    @property
    def energy(self) -> float:
        """Stored energy T [J]."""
        return self._T

    @property
    def dk_prev(self) -> float:
        """Δk_n(t_s), the stiffness variation applied in the last period [Nm/rad]."""
        return self._dk_prev

    def reset(self, energy: float | None = None, dk_prev: float | None = None) -> None:
        T = self.params.T0 if energy is None else float(energy)
        if not (math.isfinite(T) and self.params.delta <= T <= self.params.T_max):
            raise ValueError(f'tank energy must be in [delta, T_max], got {T}')
        self._T = T
        if dk_prev is not None:
            self._dk_prev = float(dk_prev)

    def row(self, dq_err_sq: float, w_sq: float, d_n: float, dt: float) -> tuple[np.ndarray, float]:
        """(A_T (2,), b_T) of eqs. (42), (43); dq_err_sq = ‖Δq‖² [rad²], w_sq = ‖w‖² [rad²/s²]."""
        A = np.array((0.5 * dq_err_sq, -0.5 * dt * w_sq))
        b = 0.5 * d_n * dt * w_sq + 0.5 * self._dk_prev * dq_err_sq + self._T - self.params.delta - self.params.margin
        return A, b

    def predict(self, z, dq_err_sq: float, w_sq: float, d_n: float, dt: float) -> float:
        """T(t_f) [J] if z = [Δk_n, Δd_n] is applied over the period (before the T_max cap)."""
        dk, dd = float(z[0]), float(z[1])
        return self._T + 0.5 * dt * (d_n + dd) * w_sq - 0.5 * (dk - self._dk_prev) * dq_err_sq

    def update(self, z, dq_err_sq: float, w_sq: float, d_n: float, dt: float) -> float:
        """Apply z over one period; returns the new energy [J] (capped at T_max).

        Raises TankDepletedError (nothing changed) if T would drop below δ, and
        ValueError for non-finite input.
        """
        T = self.predict(z, dq_err_sq, w_sq, d_n, dt)
        if not math.isfinite(T):
            raise ValueError(f'tank update with non-finite values: z={z}, |dq|²={dq_err_sq}, |w|²={w_sq}')
        if T < self.params.delta:
            raise TankDepletedError(f'tank would drop to {T:.6g} J < delta {self.params.delta:g} J')
        self._T = min(T, self.params.T_max)
        self._dk_prev = float(z[0])
        return self._T

"""Seed 1, §3: the tool as a mass–damper for human co-manipulation, with
redundancy resolution by manipulability or by the dynamic conditioning index
(pure: numpy, Pinocchio through robot_impedance.model.dynamics; no rclpy).

Main task: the tool position x (m = 3; orientation free, as in the seed). Desired
tool dynamics, eq. (12):

    Λ_d ẍ + D_d(ẋ) ẋ = F_ext,        Λ_d = Λ I (``virtual_mass``), D_d diagonal,

with F_ext the force the operator applies to the tool, measured by the F/T sensor
(``ee_wrench``, world axes; our sign convention: the force the environment exerts
on the robot). Implemented on the torque-controlled arm as inverse dynamics in the
dynamically consistent decomposition of §2 (J# = M⁻¹ Jᵀ Λ(q), N# = I − J# J,
Λ(q) = (J M⁻¹ Jᵀ)⁻¹):

    ẍ_c = Λ_d⁻¹ (F_ext − D_d ẋ),                                            (A1)
    τ = Jᵀ Λ(q) (ẍ_c − J̇ q̇) − Jᵀ F_ext + N#ᵀ τ_0 + C q̇ + g.                 (A2)

With M q̈ + C q̇ + g = τ + Jᵀ F_ext (robot_impedance.model.dynamics) this gives
ẍ = J q̈ + J̇ q̇ = ẍ_c exactly (J M⁻¹ N#ᵀ = 0): the tool obeys (12) whatever the
robot's own inertia Λ(q) — the controller shapes it to Λ_d, which is why the
ratio Λ(q)/Λ_d is what limits stability (§3.1). The −Jᵀ F_ext term compensates
the measured force; the sensor samples it at the state, so it acts one control
period late (the simulation's only departure from ideal, besides joint friction).

Damping, constant (``damping_mode: constant``, D_d = D I) or variable per
principal (world) direction i by eq. (14), read as a lower saturation:

    D_i(ẋ_i) = max{a e^{−b |ẋ_i|}, D_min},   a = 60 Ns/m, b = 4 s/m, D_min = 5 Ns/m.

With ``damping_argument: speed`` the argument is the tool speed ‖ẋ‖ (the text's
"absolute value of the end-effector Cartesian velocity"), D_d = max{a e^{−b‖ẋ‖}, D_min} I.

The extracted eq. (14) prints ``min{a e^{−b|x'|}, 5}``, which would never exceed
5 Ns/m; the text says the damping varies within [5, 60] Ns/m and that "a
saturation to the minimum value of 5 Ns/m is introduced in case of high
velocity": that is the max above (docs/SEED1.md, §3).

Null space (secondary task, ``redundancy``): τ_0 = ± k ∇ρ(q) − B_n q̇, where ρ is
the manipulability w (ascended, gain ``k_manipulability``) or the DCI ψ of the
tool's inertia (descended, gain ``k_dci``), gradients in
robot_impedance.control.redundancy; 'none' keeps only the null-space damping B_n. The DCI
(``dci_objective``) is the distance of Λ(q) to an isotropic inertia ('isotropy',
½ Σ_{i≤j} (Λ − tr Λ/3 I)_ij²) or its off-diagonal terms ('decoupling',
½ Σ_{i<j} Λ_ij², the seed's stated aim of decoupling the tool's directions).

Bad force input: a wrench that is missing (None), non-finite or has a force above
``force_limit`` is not integrated. The tool is then held where it was at the first
bad sample: F_ext is not used (neither in A1 nor in the compensation of A2) and
the tool is held by a plain Cartesian spring–damper on the robot's own inertia,
τ = Jᵀ (K_h (x_hold − x) − D_h ẋ) + N#ᵀ (−B_n q̇) + C q̇ + g (``wrench_hold_stiffness``
[N/m], ``wrench_hold_damping`` [N s/m]: a stiffness felt in newtons per metre in every
direction, whatever Λ(q) and Λ_d), the null space damped only. The fault is
reported in ``fault`` and lasts until ``fault_hold_time`` s of good samples have
passed; then admittance resumes from where the tool is.
"""
from __future__ import annotations

import math

import numpy as np

from robot_impedance.model.dynamics import Dynamics, inv3
from robot_impedance.kernels import laws as _k
from robot_impedance.kernels import redundancy as _kr
from robot_impedance.control.params import P
from robot_impedance.control.redundancy import RedundancyIndices

__all__ = ['PARAMS', 'Admittance', 'variable_damping']

PARAMS = [
    P('virtual_mass', 1.1, 'admittance: virtual mass Λ of eq. (12), Λ_d = Λ I.', lo=0.01, hi=100.0, unit='kg'),
    P('damping_mode', 'constant', "admittance: 'constant' (D_d = D I) or 'variable' (eq. 14 per principal "
      "direction).", choices=('constant', 'variable')),
    P('damping', 60.0, 'admittance: constant damping D of eq. (12).', lo=0.0, hi=1e4, unit='N s/m'),
    P('damping_a', 60.0, 'admittance: a of eq. (14).', lo=0.0, hi=1e4, unit='N s/m'),
    P('damping_b', 4.0, 'admittance: b of eq. (14).', lo=0.0, hi=1e3, unit='s/m'),
    P('damping_min', 5.0, 'admittance: lower saturation of eq. (14).', lo=0.0, hi=1e4, unit='N s/m'),
    P('damping_argument', 'axis', "admittance: the velocity of eq. (14): 'axis' (|v_i| per world axis, a "
      "damping per axis) or 'speed' (the tool speed |v|, one damping on every axis).", choices=('axis', 'speed')),
    P('redundancy', 'dci', "admittance: secondary task in the null space: 'manipulability' (maximised), 'dci' "
      "(dynamic conditioning index of the tool inertia, minimised) or 'none'.",
      choices=('none', 'manipulability', 'dci')),
    P('k_manipulability', 50.0, 'admittance: gain on the manipulability gradient.', lo=0.0, hi=1e5,
      unit='Nm/m^3'),
    P('k_dci', 0.5, 'admittance: gain on the DCI gradient.', lo=0.0, hi=1e4, unit='Nm/kg^2'),
    P('dci_objective', 'isotropy', "admittance: what the DCI of the tool inertia measures: 'isotropy' (distance "
      "to an isotropic inertia, diagonal and off-diagonal terms) or 'decoupling' (the off-diagonal terms only).",
      choices=('isotropy', 'decoupling')),
    P('null_damping', 1.0, 'admittance: null-space joint damping B_n.', lo=0.0, hi=1e3, unit='Nm s/rad'),
    P('force_limit', 100.0, 'admittance: a measured force above this is a fault (not integrated; tool held).',
      lo=0.1, hi=1e4, unit='N'),
    P('wrench_hold_stiffness', 3000.0, 'admittance: Cartesian stiffness of the fault hold.', lo=0.0, hi=1e5,
      unit='N/m'),
    P('wrench_hold_damping', 100.0, 'admittance: Cartesian damping of the fault hold.', lo=0.0, hi=1e4,
      unit='N s/m'),
    P('fault_hold_time', 0.5, 'admittance: good samples needed after a bad one before admittance resumes.',
      lo=0.0, hi=60.0, unit='s'),
]


def _frozen(a: np.ndarray) -> np.ndarray:
    a.setflags(write=False)
    return a


_ZERO3 = _frozen(np.zeros(3))     # the task error while admitting (read-only: shared by every tick)


def variable_damping(v: np.ndarray, a: float, b: float, d_min: float, speed: bool = False) -> np.ndarray:
    """Eq. (14) per direction, max{a e^{−b|v_i|}, d_min}, or with ``speed`` on the tool
    speed, max{a e^{−b‖v‖}, d_min} on every direction."""
    if speed:
        return np.full(3, max(a * math.exp(-b * math.sqrt(float(v @ v))), d_min))
    return np.maximum(a * np.exp(-b * np.abs(v)), d_min)


class Admittance:
    """The law ``admittance``: (A1)–(A2) above."""

    needs_external_torque = False
    needs_wrench = True

    def __init__(self, dyn: Dynamics, frame: str, p):
        self.dyn, self.frame = dyn, frame
        self.indices = RedundancyIndices(dyn, frame)
        self.estimate = None
        self.fault = ''
        self.faults = 0
        self._hold = None          # x_hold while the force is not trusted
        self._bad_t = None         # time of the last bad sample
        self.damping_now = np.zeros(3)
        self._v, self._Y, self._Lam = np.empty(3), np.empty((3, dyn.nq)), np.empty((3, 3))  # kernel buffers
        self._fid = None
        self.index_value = float('nan')
        self.configure(p)

    @classmethod
    def from_params(cls, dyn, p):
        return cls(dyn, p['tool_frame'], p)

    def configure(self, p) -> None:
        self.mass = float(p['virtual_mass'])
        self.variable = p['damping_mode'] == 'variable'
        self.D = float(p['damping'])
        self._damping_constant = _frozen(np.full(3, self.D))   # D_d = D I, the same array each tick
        self.a, self.b, self.d_min = float(p['damping_a']), float(p['damping_b']), float(p['damping_min'])
        self.speed = p.get('damping_argument', 'axis') == 'speed'
        self.offdiag = p.get('dci_objective', 'isotropy') == 'decoupling'
        self.redundancy = p['redundancy']
        self.k_man, self.k_dci = float(p['k_manipulability']), float(p['k_dci'])
        self.Bn = float(p['null_damping'])
        self.f_lim = float(p['force_limit'])
        self.Kh, self.Dh = float(p['wrench_hold_stiffness']), float(p['wrench_hold_damping'])
        self.t_resume = float(p['fault_hold_time'])
        g = np.empty(_kr.N_GAINS)            # the constants of kernels.redundancy.admittance_dci_step
        g[_kr.GAIN_MASS], g[_kr.GAIN_BN], g[_kr.GAIN_K_DCI] = self.mass, self.Bn, self.k_dci
        g[_kr.GAIN_VARIABLE], g[_kr.GAIN_D] = float(self.variable), self.D
        g[_kr.GAIN_A], g[_kr.GAIN_B], g[_kr.GAIN_D_MIN] = self.a, self.b, self.d_min
        g[_kr.GAIN_DCI_OFFDIAG], g[_kr.GAIN_SPEED] = float(self.offdiag), float(self.speed)
        self._gains = g

    def _check_force(self, t: float, w, x) -> np.ndarray | None:
        """The force to integrate, or None (hold) — with the fault bookkeeping."""
        f, why = self._force_verdict(w)
        return self._book(t, f, why, x)

    def _force_verdict(self, w) -> tuple[np.ndarray | None, str | None]:
        """(f, why): the measured force and why it is not to be integrated (None: it is
        good); no bookkeeping."""
        if w is None:
            return None, 'no ee_wrench for this state'
        # In Python scalars (the numpy form costs ~5 µs a tick): finite, then ‖f‖.
        f = np.asarray(w[:3], dtype=float)
        fx, fy, fz = f.tolist()
        if not (math.isfinite(fx) and math.isfinite(fy) and math.isfinite(fz)):
            return f, 'non-finite ee_wrench'
        norm = math.sqrt(fx * fx + fy * fy + fz * fz)
        if norm > self.f_lim:
            return f, f'ee_wrench force {norm:.1f} N above force_limit {self.f_lim:g} N'
        return f, None

    def _admits(self, t: float, why) -> bool:
        """Whether `_book` will return the force (and not hold), without booking."""
        return why is None and (self._hold is None or t - self._bad_t >= self.t_resume)

    def _book(self, t: float, f, why, x) -> np.ndarray | None:
        """The fault bookkeeping of a sample with verdict (f, why) at tool position x:
        the force to integrate, or None (hold)."""
        if why is not None:
            if self._hold is None:
                self._hold = x.copy()
                self.faults += 1
            self.fault = f'{why}: force not integrated, tool held at {np.round(self._hold, 4).tolist()}'
            self._bad_t = t
            return None
        if self._hold is not None:
            if t - self._bad_t < self.t_resume:
                return None
            self._hold, self.fault = None, ''
        return f

    def compute(self, x) -> np.ndarray:
        # The algebra of (A1)–(A2) in compiled calls. Admitting with the DCI (the
        # default): one call, kernels.redundancy.admittance_dci_step, taken only when
        # the sample is to be integrated and the kernel's det(J M⁻¹ Jᵀ) is finite and
        # non-zero, the bookkeeping done after it; otherwise (nothing booked yet) the
        # general form: kernels.laws.admittance_terms before the force check,
        # admittance_torque after the null-space gradient. The numpy form
        # (`_compute_numpy`) decides what the kernels do not take (a singular or
        # non-finite J M⁻¹ Jᵀ: inv3 raises as before; a wrong size or type), before the
        # fault bookkeeping has seen the sample.
        dyn = self.dyn
        if self._fid is None:
            self._fid = dyn.frame_id(self.frame)  # at the first tick (an unknown frame raises there)
        # p: a view on the model's buffer, read in this tick only (the hold copies it)
        p, J6, a6 = dyn.frame_terms(self._fid)
        M, nle, _ = dyn.raw_terms()
        if self.redundancy == 'dci':
            f, why = self._force_verdict(x.wrench)
            if self._admits(x.t, why):
                ind = self.indices
                try:
                    out = _kr.admittance_dci_step(J6, a6, M, nle, x.dq, f, self._gains, dyn.q, ind.parent, ind.chain)
                except TypeError:
                    out = None
                n = dyn.nq
                if out is not None and out[n + 1] != 0.0 and math.isfinite(out[n + 1]):
                    self._book(x.t, f, why, p)            # admits: ends a finished hold
                    self.task_error = _ZERO3
                    self.damping_now = out[n + 2:]
                    self.index_value = float(out[n])
                    return out[:n]
        J = J6[:3]
        v, JMinv, Lam = self._v, self._Y, self._Lam   # this tick's intermediates (not kept)
        try:
            det = _k.admittance_terms(J, M, x.dq, v, JMinv, Lam)
        except TypeError:
            det = math.nan
        if not (det != 0.0 and math.isfinite(det)):
            return self._compute_numpy(x)
        F = self._check_force(x.t, x.wrench, p)
        if self._hold is None:
            self.task_error = _ZERO3
        else:
            self.task_error = self._hold - p
        k, grad = 0.0, v                    # no gradient term (grad not read when k = 0)
        if F is not None:
            self.damping_now = variable_damping(v, self.a, self.b, self.d_min, self.speed) if self.variable \
                else self._damping_constant
            if self.redundancy == 'manipulability':
                self.index_value, grad = self.indices.manipulability(J6)
                k = self.k_man
            elif self.redundancy == 'dci':
                self.index_value, grad, _ = self.indices.dci((J6, JMinv, Lam), self.offdiag)
                k = -self.k_dci
        hold = p if self._hold is None else self._hold
        return _k.admittance_torque(J, JMinv, Lam, a6[:3], nle, x.dq, v, p if F is None else F,
                                    self.damping_now, self.mass, F is None, hold, p, self.Kh, self.Dh, self.Bn,
                                    grad, k)

    def _compute_numpy(self, x) -> np.ndarray:
        dyn = self.dyn
        p, J, Jdqd = dyn.position_task_terms(self.frame)
        J6 = dyn.frame_jacobian(self.frame, 'pose') if self.redundancy != 'none' else None
        v = J @ x.dq
        Minv = dyn.mass_inverse()
        JMinv = J @ Minv
        Lam = inv3(JMinv @ J.T)
        F = self._check_force(x.t, x.wrench, p)
        if F is None:
            tau = J.T @ (self.Kh * (self._hold - p) - self.Dh * v)          # the hold
        else:
            self.damping_now = variable_damping(v, self.a, self.b, self.d_min, self.speed) if self.variable \
                else np.full(3, self.D)
            acc = (F - self.damping_now * v) / self.mass                     # (A1)
            tau = J.T @ (Lam @ (acc - Jdqd) - F)                              # (A2)
        tau0 = -self.Bn * x.dq
        if F is not None and self.redundancy == 'manipulability':
            self.index_value, g = self.indices.manipulability(J6)
            tau0 += self.k_man * g
        elif F is not None and self.redundancy == 'dci':
            self.index_value, g, _ = self.indices.dci((J6, JMinv, Lam), self.offdiag)
            tau0 -= self.k_dci * g
        # N#ᵀ τ_0 = τ_0 − Jᵀ J#ᵀ τ_0 = τ_0 − Jᵀ Λ J M⁻¹ τ_0
        tau += tau0 - J.T @ (Lam @ (JMinv @ tau0))
        tau += dyn.nonlinear()
        self.task_error = np.zeros(3) if self._hold is None else self._hold - p
        return tau

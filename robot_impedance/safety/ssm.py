"""Layer 3: speed and separation monitoring (ISO/TS 15066 §5.5.4) for what the null
space cannot move (beyond seed 2; issue 15 item 3).

Two pure halves, one per node, driven the same way by the in-process loop
(seed2.run_inprocess):

- supervisor side, :class:`SeparationLayer`: per tick, the separation S of the head's
  protective sphere (radius r_o) from each *monitored* link's capsule — the hand and
  link 7 (``ssm_links``) and every link whose null-space row had no authority at the
  previous tick (SupervisorResult.row_state ROW_NO_AUTHORITY: ‖A'_BF‖ below
  ``authority_min``) — against the protective separation distance of ISO/TS 15066
  (eq. 1, constant speeds)

      S_p = S_h + S_r + S_s + C + Z_d + Z_r,
      S_h = v_h (T_r + T_s),   S_r = v_r T_r,

  v_h the head's speed toward the link's closest point (measured, at least
  ``ssm_v_h_min``), v_r that point's speed toward the head, T_r the reaction time,
  T_s and S_s the robot's stopping time and distance (measured in simulation:
  experiments/stopping.py, stored per robot in config/robots/<robot>.yaml), C the
  intrusion distance, Z = Z_d + Z_r the position uncertainties. Of the monitored links
  the one with the smallest S − S_p governs; SeparationMonitor (below) turns it into a
  reference-speed scale in [0, 1] (1 at S_p + scale_band, 0 at S_p) and, once S ≤ S_p
  (the distance kept falling through the band), a protective stop (Category 2: the
  pose is held, power stays on) released only after S > S_p + release has held for
  release_hold (hysteresis). An unknown head is a stop. The published scale falls at
  once and rises at most ``ssm_resume_rate`` per second (a smooth resume).

- controller side, :class:`ScaleFollower` and :func:`scaled_reference_torque`
  (control/speed_scale.py, its equations there): the main task's time scaling, the
  pose trajectory sampled at the task time τ. The supervisor runs its own
  ScaleFollower on the scales it publishes, so its nominal law (k^d, q_D) is the
  controller's.

On the wire: see control/speed_scale.py.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import NamedTuple, Sequence

import numpy as np

from numba import types as nt

from robot_impedance.kernels import kernel
from robot_impedance.kernels import barrier as _kb
from robot_impedance.control.params import P
from robot_impedance.control.speed_scale import (  # noqa: F401  (the controller side, re-exported)
    CONTROLLER_PARAMS, NullspaceHold, ScaleFollower, check_scale, law_hold_torque, nominal_with_hold,
    scaled_reference_torque)
from robot_impedance.safety.barrier import ROW_NO_AUTHORITY, _capsule_geometry
from robot_impedance.safety.params import _check_positive

_R1, _R3 = (nt.Array(nt.float64, d, 'A', readonly=True) for d in (1, 3))
_B1 = nt.Array(nt.boolean, 1, 'A', readonly=True)


@kernel(nt.int64(_R3, _R3, _R1, _R3, _R1, _R1, _R1, nt.float64, _B1, _R1, nt.float64[:], nt.float64[:],
                 nt.float64[:], nt.float64[:]))
def separation_kernel(Hf, J6, dq, P, radius, p_o, v_o, r_o, mask, iso, S, vh, vr, Sp):
    """For each link l with mask[l] (S, vh, vr, Sp[l]; the others untouched): the closest point ρ
    of its capsule segment (end points P[l] (4, 2), homogeneous, link frame; pose Hf[l],
    pose Jacobian J6[l] [linear; angular] at the frame origin) to the head centre p_o,
    S = ‖ρ − p_o‖ − radius[l] − r_o, n̂ = (ρ − p_o)/‖ρ − p_o‖, vh = max(n̂ᵀ v_o, 0) (the
    head toward the link), vr = max(−n̂ᵀ v_ρ, 0) (the point toward the head), v_ρ = v +
    ω × (ρ − o), and S_p = max(vh, v_h_min) (T_r + T_s) + vr T_r + S_s + C + Z
    (SeparationMonitor.separation_distance) for iso = (T_r, T_s, S_s, C, Z, v_h_min).
    Returns the link with the smallest S − S_p (−1 when no link is masked)."""
    n = dq.shape[0]
    k = -1
    best = math.inf
    for l in range(Hf.shape[0]):
        if not mask[l]:
            continue
        H = Hf[l]
        a = np.empty(3)
        b = np.empty(3)
        for i in range(3):
            a[i] = H[i, 0] * P[l, 0, 0] + H[i, 1] * P[l, 1, 0] + H[i, 2] * P[l, 2, 0] + H[i, 3] * P[l, 3, 0]
            b[i] = H[i, 0] * P[l, 0, 1] + H[i, 1] * P[l, 1, 1] + H[i, 2] * P[l, 2, 1] + H[i, 3] * P[l, 3, 1]
        u0, u1, u2 = b[0] - a[0], b[1] - a[1], b[2] - a[2]
        uu = u0 * u0 + u1 * u1 + u2 * u2
        num = (p_o[0] - a[0]) * u0 + (p_o[1] - a[1]) * u1 + (p_o[2] - a[2]) * u2
        s = min(max(num, 0.0) / max(uu, 1e-300), 1.0)
        r0, r1, r2 = a[0] + s * u0, a[1] + s * u1, a[2] + s * u2
        e0, e1, e2 = r0 - p_o[0], r1 - p_o[1], r2 - p_o[2]
        dst = math.sqrt(e0 * e0 + e1 * e1 + e2 * e2)
        d = max(dst, 1e-9)
        n0, n1, n2 = e0 / d, e1 / d, e2 / d
        v0 = v1 = v2 = w0 = w1 = w2 = 0.0
        for j in range(n):
            v0 += J6[l, 0, j] * dq[j]
            v1 += J6[l, 1, j] * dq[j]
            v2 += J6[l, 2, j] * dq[j]
            w0 += J6[l, 3, j] * dq[j]
            w1 += J6[l, 4, j] * dq[j]
            w2 += J6[l, 5, j] * dq[j]
        x0, x1, x2 = r0 - H[0, 3], r1 - H[1, 3], r2 - H[2, 3]
        v0 += w1 * x2 - w2 * x1
        v1 += w2 * x0 - w0 * x2
        v2 += w0 * x1 - w1 * x0
        S[l] = dst - radius[l] - r_o
        h_ = max(n0 * v_o[0] + n1 * v_o[1] + n2 * v_o[2], 0.0)
        r_ = max(-(n0 * v0 + n1 * v1 + n2 * v2), 0.0)
        vh[l], vr[l] = h_, r_
        Sp[l] = max(h_, iso[5]) * (iso[0] + iso[1]) + r_ * iso[0] + iso[2] + iso[3] + iso[4]
        if S[l] - Sp[l] < best:
            best, k = S[l] - Sp[l], l
    return k


__all__ = ['SUPERVISOR_PARAMS', 'CONTROLLER_PARAMS', 'ssm_params', 'SSMParams', 'SeparationMonitor', 'SeparationLayer',
           'SSMResult', 'ScaleFollower', 'scaled_reference_torque', 'check_scale', 'NullspaceHold', 'law_hold_torque',
           'nominal_with_hold']


@dataclass(frozen=True)
class SSMParams:
    """Speed and separation monitoring (ISO/TS 15066 §5.5.4) for what the null space
    cannot move (SupervisorResult.unmovable; beyond the seed).

    Protective separation distance (ISO/TS 15066 eq. 1, constant speeds):
        S_p = v_h (T_r + T_s) + v_r T_r + S_s + C + Z_d + Z_r
    with v_h the head's approach speed (measured toward the link, at least
    v_h_min), v_r the robot's closest point's speed toward the head, T_r the reaction
    time, T_s and S_s the robot's stopping time and distance (measured in simulation),
    C the intrusion distance, Z_d + Z_r the sensing and robot position uncertainties.

    Attributes (all ≥ 0): T_r [s], T_s [s], S_s [m], C [m], Z [m] (= Z_d + Z_r),
        v_h_min [m/s], scale_band [m]: the reference speed scales linearly from 1 at
        S_p + scale_band to 0 at S_p; below S_p (or the distance falling while scaled
        to 0) a protective stop (Category 2: hold the pose), which clears once the
        distance exceeds S_p + release for release_hold seconds of ticks.
    """

    T_r: float = 0.01
    T_s: float = 0.1
    S_s: float = 0.02
    C: float = 0.0
    Z: float = 0.03
    v_h_min: float = 0.0
    scale_band: float = 0.15
    release: float = 0.05
    release_hold: float = 0.5
    dt: float = 1e-3

    def __post_init__(self) -> None:
        _check_positive(self, ('T_r', 'T_s', 'S_s', 'C', 'Z', 'v_h_min', 'scale_band', 'release', 'release_hold',
                               'dt'), allow_zero=('T_r', 'T_s', 'S_s', 'C', 'Z', 'v_h_min', 'release',
                                                  'release_hold'))


class SeparationMonitor:
    """Layer 3: the main task's reference-speed scale and the protective stop from the
    separation of the head to the links the null space cannot move (pure; one `step`
    per tick). A pose-trajectory time scaling follows `scale` (d s/dt = scale); `stop`
    means hold the present pose (Category 2)."""

    def __init__(self, params: SSMParams) -> None:
        self.params = params
        self._stop = False
        self._hold = 0.0
        self.stops = 0

    def separation_distance(self, v_h: float, v_r: float) -> float:
        p = self.params
        v_h = max(float(v_h), p.v_h_min)
        return v_h * (p.T_r + p.T_s) + max(float(v_r), 0.0) * p.T_r + p.S_s + p.C + p.Z

    def step(self, distance: float, v_h: float, v_r: float) -> tuple[float, bool, str]:
        """(scale in [0, 1], protective stop, reason) for the smallest head-to-link
        surface distance [m] among the monitored links (nan: head unknown → stop; inf: none
        monitored → 1), v_h the head's approach speed and v_r the link's speed toward
        the head [m/s]."""
        p = self.params
        if not math.isfinite(distance) and not (distance == math.inf):
            self._hold = 0.0
            if not self._stop:
                self.stops += 1
            self._stop = True
            return 0.0, True, 'head unknown: protective stop'
        S_p = self.separation_distance(v_h, v_r)
        if distance <= S_p:
            if not self._stop:
                self.stops += 1
            self._stop, self._hold = True, 0.0
            return 0.0, True, f'separation {distance:.3f} m <= S_p {S_p:.3f} m: protective stop'
        if self._stop:
            if distance > S_p + p.release:
                self._hold += p.dt
                if self._hold + 1e-12 >= p.release_hold:
                    self._stop, self._hold = False, 0.0
            else:
                self._hold = 0.0
            if self._stop:
                return 0.0, True, f'separation {distance:.3f} m: protective stop until > {S_p + p.release:.3f} m held'
        scale = min(1.0, (distance - S_p) / p.scale_band)
        return scale, False, '' if scale >= 1.0 else f'separation {distance:.3f} m: speed scaled to {scale:.2f}'


_D = SSMParams()

# scbf_supervisor's layer-3 parameters (T_s, S_s: per robot, config/robots/<robot>.yaml).
SUPERVISOR_PARAMS = [
    P('ssm', False, 'Layer 3 (ISO/TS 15066 speed and separation monitoring): publish scbf/speed_scale and '
      'sample the nominal law at the task time the controller follows (its speed_scaling true).', read_only=True),
    P('ssm_links', ['panda_link7', 'panda_hand'], 'Links always monitored by layer 3 (besides every link whose '
      'row has less null-space authority than authority_min).', read_only=True),
    P('ssm_T_r', _D.T_r, 'Reaction time T_r of S_p (sensing to the controller acting).', lo=0.0, hi=10.0, unit='s'),
    P('ssm_T_s', _D.T_s, 'Stopping time T_s of S_p (measured in simulation, per robot).', lo=0.0, hi=10.0,
      unit='s'),
    P('ssm_S_s', _D.S_s, 'Stopping distance S_s of S_p (measured in simulation, per robot).', lo=0.0, hi=5.0,
      unit='m'),
    P('ssm_C', _D.C, 'Intrusion distance C of S_p.', lo=0.0, hi=5.0, unit='m'),
    P('ssm_Z', _D.Z, 'Position uncertainties Z_d + Z_r of S_p.', lo=0.0, hi=5.0, unit='m'),
    P('ssm_v_h_min', _D.v_h_min, 'Smallest head approach speed used in S_p.', lo=0.0, hi=10.0, unit='m/s'),
    P('ssm_scale_band', _D.scale_band, 'The reference speed scales from 1 at S_p + this to 0 at S_p.', lo=1e-3,
      hi=5.0, unit='m'),
    P('ssm_release', _D.release, 'A protective stop is released once S > S_p + this ...', lo=0.0, hi=5.0, unit='m'),
    P('ssm_release_hold', _D.release_hold, '... has held for this long.', lo=0.0, hi=60.0, unit='s'),
    P('ssm_resume_rate', 2.0, 'The published scale rises at most this fast (a smooth resume after a stop or a '
      'slow-down); it falls at once.', lo=0.01, hi=1e6, unit='1/s'),
]


def ssm_params(v, dt: float) -> SSMParams:
    """SSMParams from a supervisor parameter snapshot."""
    return SSMParams(T_r=v['ssm_T_r'], T_s=v['ssm_T_s'], S_s=v['ssm_S_s'], C=v['ssm_C'], Z=v['ssm_Z'],
                     v_h_min=v['ssm_v_h_min'], scale_band=v['ssm_scale_band'], release=v['ssm_release'],
                     release_hold=v['ssm_release_hold'], dt=dt)


class SSMResult(NamedTuple):
    """One tick of layer 3: scale in [0, 1], stop, reason, the governing link, its
    separation S [m] (NaN: head unknown; inf: nothing monitored), S_p [m] and the
    speeds v_h, v_r [m/s] it was computed with."""

    scale: float
    stop: bool
    reason: str
    link: str | None
    separation: float
    S_p: float
    v_h: float
    v_r: float


class SeparationLayer:
    """Supervisor side of layer 3 (pure; one `step` per tick after SafetySupervisor.step,
    on the same updated Dynamics)."""

    def __init__(self, dyn, capsules, params: SSMParams, *, links: Sequence[str], r_o: float,
                 resume_rate: float = 2.0) -> None:
        self.dyn = dyn
        self.capsules = tuple(capsules)
        names = [c.link for c in self.capsules]
        unknown = set(links) - set(names)
        if unknown:
            raise ValueError(f'ssm_links names links without a capsule: {sorted(unknown)}')
        self._always = np.array([n in set(links) for n in names])
        self._names = names
        fids, Pc, radius, _, chain = _capsule_geometry(dyn, self.capsules)
        self._fids = [int(f) for f in fids]
        self._P = np.ascontiguousarray(Pc, dtype=float)   # (L, 4, 2) homogeneous end points in the link frame
        self._radius = np.asarray(radius, dtype=float)
        self._chain = chain       # kernels.barrier.chain_frames' constants (None: Dynamics.frames_kinematics)
        L = len(self.capsules)
        self._Hf, self._J6, self._a6 = np.empty((L, 4, 4)), np.empty((L, 6, dyn.nq)), np.empty((L, 6))
        self._S, self._vh, self._vr, self._Sp = np.empty(L), np.empty(L), np.empty(L), np.empty(L)
        self._iso_src = None
        self._iso = np.empty(6)
        self._zero3 = np.zeros(3)
        self.r_o = float(r_o)
        self.resume_rate = float(resume_rate)
        self._out = 1.0        # the scale published at the last tick (rate-limited on the way up)
        self.monitor = SeparationMonitor(params)
        self.stopped_ticks = 0
        self.scaled_ticks = 0

    def configure(self, params: SSMParams, r_o: float, resume_rate: float = 2.0) -> None:
        """New parameters between ticks; the stop and its hold are kept."""
        self.monitor.params = params
        self.r_o = float(r_o)
        self.resume_rate = float(resume_rate)

    @property
    def stops(self) -> int:
        return self.monitor.stops

    def _kernel(self, head, head_vel, row_state):
        mask = self._always
        if row_state is not None:
            mask = mask | (row_state == ROW_NO_AUTHORITY)
        dyn = self.dyn
        q, dq = dyn._q, dyn._dq    # the updated state's own buffers (read only here)
        if self._chain is not None:
            _kb.chain_frames(q, dq, *self._chain, self._Hf, self._J6, self._a6)
            Hf, J6 = self._Hf, self._J6
        else:
            Hf, J6, _ = dyn.frames_kinematics(self._fids)
        p = self.monitor.params
        if self._iso_src is not p:
            self._iso[:] = (p.T_r, p.T_s, p.S_s, p.C, p.Z, p.v_h_min)
            self._iso_src = p
        v_o = self._zero3 if head_vel is None else head_vel
        j = separation_kernel(Hf, J6, dq, self._P, self._radius, head, v_o, self.r_o, mask, self._iso, self._S,
                              self._vh, self._vr, self._Sp)
        return mask, j

    def separations(self, head, head_vel, row_state=None):
        """(links, S [m], v_h, v_r [m/s]) of the monitored links (the always-monitored ones
        and those of row_state ROW_NO_AUTHORITY), in capsule order."""
        mask, _ = self._kernel(np.asarray(head, dtype=np.float64),
                               None if head_vel is None else np.asarray(head_vel, dtype=np.float64),
                               None if row_state is None else np.asarray(row_state))
        return ([self._names[i] for i in np.flatnonzero(mask)], self._S[mask].copy(), self._vh[mask].copy(),
                self._vr[mask].copy())

    def step(self, head, head_vel, row_state=None) -> SSMResult:
        """This tick's scale and stop (head and head_vel float64 (3,) or None: head
        unknown → a protective stop)."""
        mon = self.monitor
        if head is None:
            sc, stop, why = mon.step(math.nan, 0.0, 0.0)
            res = SSMResult(sc, stop, 'head unknown: protective stop', None, math.nan, math.nan, math.nan, math.nan)
        else:
            _, j = self._kernel(head, head_vel, row_state)
            if j < 0:
                sc, stop, why = mon.step(math.inf, 0.0, 0.0)
                res = SSMResult(sc, stop, why, None, math.inf, math.nan, 0.0, 0.0)
            else:
                sj, hj, rj = float(self._S[j]), float(self._vh[j]), float(self._vr[j])
                sc, stop, why = mon.step(sj, hj, rj)
                link = self._names[j]
                res = SSMResult(sc, stop, f'{link}: {why}' if why else '', link, sj, float(self._Sp[j]), hj, rj)
        # Down at once, up at most resume_rate per second (no step of the reference speed).
        out = min(res.scale, self._out + self.resume_rate * self.monitor.params.dt) if not res.stop else 0.0
        self._out = out
        if out != res.scale:
            res = res._replace(scale=out, reason=res.reason or f'resuming: speed scaled to {out:.2f}')
        self.stopped_ticks += int(res.stop)
        self.scaled_ticks += int(not res.stop and res.scale < 1.0)
        return res

"""Seed 2's law: Cartesian impedance of the tool pose with null-space compliance,
eqs. (13)–(16), and the timed tool poses it follows (pure: numpy and
robot_impedance.model.dynamics).

  * ``PoseTrajectory``: waypoints interpolated with a minimum-jerk profile;
  * ``CartesianNullspaceCompliance``: eqs. (14), (15), (25) with Park's decomposition
    (robot_impedance.control.nullspace) and q_D of eq. (16)
    (robot_impedance.control.desired_configuration).

Built through the law table (robot_impedance.control.laws).
"""
from __future__ import annotations

import math

import numpy as np

from robot_impedance.control.command_limits import BOUND_DEFAULTS, Workspace
from robot_impedance.control.law_input import LawInput
from robot_impedance.model.dynamics import Dynamics
from robot_impedance.kernels import nullspace as _kn
from robot_impedance.io.msgconv import matrix_from_quat
from robot_impedance.io.msgconv import quat_from_matrix
from robot_impedance.control.desired_configuration import QDSolveError, _log3, pose_error, solve_qD
from robot_impedance.control.nullspace import (
    COND_TOL, NullBasisTracker, NullSpaceTerms, _check_r1, _projector_terms, cartesian_compliance_tick,
    nullspace_torque)

__all__ = ['PoseTrajectory', 'CartesianNullspaceCompliance']


def _exp3(w: np.ndarray) -> np.ndarray:
    """Rodrigues: exp([w]x) = I + sin θ/θ K + (1 − cos θ)/θ² K², K = [w]x, in Python
    scalars (one array built; the numpy form costs ~10 small-array calls). The sampler
    uses its kernel form (kernels.nullspace.exp3); this one is test_kernels_scbf's reference."""
    x, y, z = w.tolist()
    th = math.sqrt(x * x + y * y + z * z)
    if th < 1e-12:
        a, b = 1.0, 0.0
    else:
        a, b = math.sin(th) / th, (1.0 - math.cos(th)) / th ** 2
    xx, yy, zz, xy, xz, yz = x * x, y * y, z * z, x * y, x * z, y * z
    # K² = w wᵀ − θ² I
    return np.array(((1.0 - b * (yy + zz), b * xy - a * z, b * xz + a * y),
                     (b * xy + a * z, 1.0 - b * (xx + zz), b * yz - a * x),
                     (b * xz - a * y, b * yz + a * x, 1.0 - b * (xx + yy))))


class PoseTrajectory:
    """Timed tool poses, interpolated with a minimum-jerk profile
    s(τ) = 10τ³ − 15τ⁴ + 6τ⁵ (zero velocity and acceleration at each waypoint):
    position linearly in s, orientation along the geodesic R_i exp(s log(R_iᵀ R_{i+1})).
    Holds the first pose before the first time and the last after the end.
    ``waypoints``: flat list of (t, x, y, z, qx, qy, qz, qw) per waypoint, world."""

    def __init__(self, waypoints):
        w = np.asarray(waypoints, dtype=float).reshape(-1)
        if w.size == 0 or w.size % 8:
            raise ValueError(f'pose waypoints need 8 numbers each (t, x, y, z, qx, qy, qz, qw), got {w.size}')
        w = w.reshape(-1, 8)
        if not np.all(np.isfinite(w)) or np.any(np.diff(w[:, 0]) <= 0):
            raise ValueError('pose waypoint times must be finite and strictly increasing')
        self.t = w[:, 0]
        self.p = w[:, 1:4]
        self.R = [matrix_from_quat(x) for x in w[:, 4:8]]
        # Per segment (constant): Δp, the body-axes rotation vector w_i = log(R_iᵀ R_{i+1})
        # and R_i w_i (world axes), so a sample costs one exp.
        self._dp = np.diff(self.p, axis=0)
        self._w = [_log3(self.R[i].T @ self.R[i + 1]) for i in range(len(self.R) - 1)]
        self._Rw = [self.R[i] @ self._w[i] for i in range(len(self.R) - 1)]
        # The same as stacked float arrays for the kernel (kernels.nullspace.pose_reference).
        self._P = np.ascontiguousarray(self.p)
        self._Rs = np.array(self.R, dtype=float).reshape(-1, 3, 3)
        self._W = np.array(self._w, dtype=float).reshape(-1, 3)
        self._RW = np.array(self._Rw, dtype=float).reshape(-1, 3)
        self._noQ = np.empty((0, 0))
        self._noq = np.empty(0)

    def __len__(self):
        return len(self.t)

    def sample(self, t: float):
        """(p_D [m], R_D, v_D [m/s], ω_D [rad/s]) at time t [s], world axes.

        s = s((t − t_i)/T_i), ṡ = 30 τ² (1 − τ)² / T_i on the segment holding t:
        p_D = p_i + s Δp_i, R_D = R_i exp(s w_i), v_D = ṡ Δp_i, ω_D = ṡ R_i w_i (one kernel,
        kernels.nullspace.pose_reference)."""
        return self.reference(t)[:4]

    def reference(self, t: float, Q=None):
        """(p_D, R_D, v_D, ω_D, q_D) at time t: `sample` and, with Q (one row per
        waypoint, e.g. q_D of each waypoint), Q interpolated with the same s (else None)."""
        p, R, v, w = np.empty(3), np.empty((3, 3)), np.empty(3), np.empty(3)
        qD = np.empty(Q.shape[1]) if Q is not None else None
        if not _kn.pose_reference(float(t), self.t, self._P, self._Rs, self._dp, self._W, self._RW,
                                  self._noQ if Q is None else Q, p, R, v, w, self._noq if qD is None else qD):
            raise ValueError(f'PoseTrajectory: time must be a number, got {t!r}')
        return p, R, v, w, qD


class CartesianNullspaceCompliance:
    """Seed 2, §III: Cartesian impedance of the tool pose plus null-space compliance.
    One class over 200 lines: the reference (waypoints, their bounds and q_D of each,
    solved when they change) and the tick that reads it share the trajectory's arrays and
    the last tick's state (the supervisor reads ``terms`` and ``tool_jacobian``).

        τ = Jᵀ (K Δξ + D (ξ̇_D − ξ̇)) + g(q) + Nᵀ ((k_n + Δk_n) Z Δq − (d_n + Δd_n) v_N)

    Eqs. (14) and (8), (15), (25). J is the 6×7 pose Jacobian (world axes), Δξ the
    pose error [p_D − p; log(R_D Rᵀ)] (a proper orientation error: the rotation
    vector of R_D Rᵀ, exact for large errors, equal to the quaternion-error form to
    first order), K = diag(K_t I, K_r I), D = diag(D_t I, D_r I). The virtual
    inertia is the robot's own (no inertia shaping) and, as in eqs. (13) and (17),
    C q̇ is not compensated; G_ξ and the null-space gravity together are g(q).
    Eq. (14) is written for a fixed reference; along a moving reference the damping
    acts on the velocity error ξ̇_D − ξ̇ (documented addition, zero at rest).
    With ``decouple_task`` (default) the Coriolis/centrifugal terms that couple the
    null-space motion into the task are compensated, as §II-B says full decoupling
    needs: + Jᵀ Λ (J M⁻¹ C q̇ − J̇ q̇); the task then ignores the null-space motion.
    Z, N, v_N: Park's decomposition (robot_impedance.control.nullspace, eqs. 3–6, W = M).
    q_D: eq. (16), the configuration closest to q_mid with the tool at each waypoint
    pose, solved once per waypoint; between waypoints it is interpolated with the
    same minimum-jerk s (a documented simplification: exact at the waypoints).
    Variants (parameter ``nullspace``): 'none' — no null-space motion (k_n = 0, the
    null space only damped by d_n so it does not drift); 'compliance' — eq. (15) with
    constant k_n, d_n; 'scbf' — eq. (15) with k_n + Δk_n, d_n + Δd_n from the
    supervisor (``needs_supervisor``).
    """

    needs_external_torque = False
    target_warnings = 0
    warning = ''
    _ticked = False
    # The tool's pose Jacobian (6, n) of the last tick, at the Dynamics state it ran on
    # (None before the first): for a caller that needs it at that state too (the
    # predictive supervisor's margin), instead of a second Pinocchio query of the same
    # numbers.
    tool_jacobian = None

    def __init__(self, dyn: Dynamics, frame: str, p):
        self.dyn, self.frame = dyn, frame
        self._solver_dyn = Dynamics(dyn.desc)
        self.tracker = NullBasisTracker()
        self.traj = None
        self.q_D_waypoints = None
        self._terms = None
        self._last = None   # (kernel output, M_N, v_N) of the last kernel tick; `terms` built from it on demand
        self._fid = None    # the tool's frame id and a view on its rotation, at the first tick
        self._R = None
        self.estimate = None
        self.configure(p)

    @property
    def terms(self):
        """NullSpaceTerms of the last tick (None before the first). The kernel tick only
        keeps its output array: the terms are built from it at the first read."""
        if self._terms is None and self._last is not None:
            out, m_n, v = self._last
            n = self.dyn.nq
            # Z and N: rows of one read-only view on the kernel's output (the views of a
            # read-only view are read-only: one setflags for both); M_N and v_N views on one
            # read-only pair. The same arrays as _terms_r1 builds, ~3 µs less.
            zn = out[n + 6:3 * n + 6].reshape(2, n)
            zn.setflags(write=False)
            mv = np.array((m_n, v))
            mv.setflags(write=False)
            t = object.__new__(NullSpaceTerms)
            t.__dict__.update(Z=zn[:1], N=zn[1:], v_N=mv[1:], M_N=mv[:1].reshape(1, 1), lambda_max=m_n)
            self._terms = t
        return self._terms

    @terms.setter
    def terms(self, value):
        self._terms, self._last = value, None

    @classmethod
    def from_params(cls, dyn, p):
        return cls(dyn, p['tool_frame'], p)

    def configure(self, p) -> None:
        self.Kt, self.Kr = float(p['K_t']), float(p['K_r'])
        self.Dt, self.Dr = float(p['D_t']), float(p['D_r'])
        self._K6 = np.array((self.Kt,) * 3 + (self.Kr,) * 3)
        self._D6 = np.array((self.Dt,) * 3 + (self.Dr,) * 3)
        self._KD = np.concatenate((self._K6, self._D6))  # the kernel's gains argument
        self.k_n, self.d_n = float(p['k_n']), float(p['d_n'])
        self.decouple = bool(p.get('decouple_task', True))
        self.variant = p['nullspace']
        self.needs_supervisor = self.variant == 'scbf'
        get = p.get if hasattr(p, 'get') else (lambda k, d=None: p[k])
        self._bounded = bool(get('law_bounds', True))
        self.workspace = Workspace.from_params(p)
        self.v_max = float(get('max_tool_speed', BOUND_DEFAULTS['max_tool_speed']))
        self.a_max = float(get('max_tool_accel', BOUND_DEFAULTS['max_tool_accel']))
        self.w_max = float(get('max_tool_rotation_speed', BOUND_DEFAULTS['max_tool_rotation_speed']))
        self.sigma_min = float(get('min_reach_sigma', BOUND_DEFAULTS['min_reach_sigma']))
        wp = tuple(p['pose_waypoints'])
        if self.traj is None or wp != getattr(self, '_wp_param', None):
            self._wp_param = self._wp = wp
            self.traj = PoseTrajectory(wp) if len(wp) >= 8 else None
            self.q_D_waypoints = None  # solved again from the next state

    def set_target(self, x_d) -> None:
        """A new tool position goal (ee_target): one waypoint at the orientation the
        reference ends with, reached as `_bound_waypoints` says."""
        x_d = np.asarray(x_d, dtype=float).reshape(3)
        if self.traj is not None:
            quat = quat_from_matrix(self.traj.R[-1])
        else:
            quat = quat_from_matrix(self.dyn.frame_pose(self.frame)[1]) if self.dyn.q is not None else \
                np.array([0.0, 0.0, 0.0, 1.0])
        self._wp = (0.0, *x_d.tolist(), *np.asarray(quat, dtype=float).tolist())
        self.traj = PoseTrajectory(self._wp)
        self.q_D_waypoints = None

    def _bound_waypoints(self, t: float) -> None:
        """Bounds of the tool reference (``law_bounds``; docs/SEED2.md): each waypoint
        position is projected into the workspace (command_limits.Workspace, a warning);
        waypoints given to a running law (a new ``pose_waypoints``, an ee_target) are
        reached from the present tool pose at the present time t, each segment lasting
        at least T = max(1.875 d / v_max, √(5.77 d / a_max), 1.875 θ / ω_max) (d, θ: its
        distance and rotation angle; the minimum-jerk profile's peak speed is 1.875 d/T,
        its peak acceleration 5.77 d/T²): the reference moves no faster than
        ``max_tool_speed``, ``max_tool_accel``, ``max_tool_rotation_speed``."""
        w = np.asarray(self._wp, dtype=float).reshape(-1, 8).copy()
        why = ''
        for row in w:
            row[1:4], note = self.workspace.project(row[1:4])
            why = why or note
        if why:
            self.target_warnings += 1
            self.warning = why
        if self._ticked:
            p0, R0 = self.dyn.frame_pose(self.frame)
            rows = [np.concatenate(([t], p0, quat_from_matrix(R0)))]
            for row in w:
                prev = rows[-1]
                d = float(np.linalg.norm(row[1:4] - prev[1:4]))
                Ra, Rb = matrix_from_quat(prev[4:8]), matrix_from_quat(row[4:8])
                th = float(np.linalg.norm(_log3(Ra.T @ Rb)))
                T = 1e-3
                if self.v_max > 0.0:
                    T = max(T, 1.875 * d / self.v_max, math.sqrt(5.77 * d / self.a_max))
                if self.w_max > 0.0:
                    T = max(T, 1.875 * th / self.w_max)
                row = row.copy()
                row[0] = max(row[0], prev[0] + T)
                rows.append(row)
            w = np.array(rows)
        self.traj = PoseTrajectory(w.reshape(-1))

    def _prepare(self, q, t: float = 0.0) -> None:
        """At the first tick: the reference (the current tool pose when no waypoints
        are given) and q_D of every waypoint (eq. 16)."""
        if self.traj is None:
            p, R = self.dyn.frame_pose(self.frame)
            self.traj = PoseTrajectory(np.concatenate(([0.0], p, quat_from_matrix(R))))
        elif self._bounded:
            self._bound_waypoints(t)
        sd = self._solver_dyn
        q0 = np.asarray(q, dtype=float)
        out = []
        moved = False
        running = self._bounded and self._ticked
        for i in range(len(self.traj)):
            try:
                q0 = self._solve_waypoint(sd, self.traj.p[i], self.traj.R[i], q0, running and i > 0)
            except QDSolveError:
                if not (running and i > 0):
                    raise
                # A pose given to a running law that no configuration reaches well away
                # from a singularity (e.g. a workspace boundary point at the orientation
                # kept, where the arm would be stretched out): the waypoint is moved back
                # along the segment from the one before to the farthest point that is
                # reached with σ_min(J(q_D)) ≥ min_reach_sigma (bisection), and reported.
                a, b, p0 = 0.0, 1.0, self.traj.p[i - 1].copy()
                d = self.traj.p[i] - p0
                q_ok = q0
                for _ in range(12):
                    m = 0.5 * (a + b)
                    try:
                        q_ok = self._solve_waypoint(sd, p0 + m * d, self.traj.R[i], q0, True)
                        a = m
                    except QDSolveError:
                        b = m
                self.traj.p[i] = p0 + a * d
                moved = True
                q0 = q_ok
                self.target_warnings += 1
                self.warning = (f'tool waypoint {i} is not reachable at its orientation away from a singularity: '
                                f'stopping at {np.round(self.traj.p[i], 4).tolist()}')
            out.append(q0)
        if moved:
            w = np.column_stack((self.traj.t, self.traj.p, [quat_from_matrix(R) for R in self.traj.R]))
            self.traj = PoseTrajectory(w.reshape(-1))
        self.q_D_waypoints = np.array(out)

    def _solve_waypoint(self, sd, p, R, q0, margin: bool) -> np.ndarray:
        """q_D of one waypoint pose (eq. 16, solve_qD from q0); with ``margin`` (a waypoint
        given to a running law) a q_D whose pose Jacobian has its smallest singular value
        below ``min_reach_sigma`` is refused as unreachable too (QDSolveError): at the
        reach boundary the arm is stretched out, J loses rank and the law's joint speeds
        grow as ‖ξ̇‖ / σ_min, beyond the robot's limits (the Panda's elbow at 2.3 rad/s,
        limit 2.175)."""
        qD = solve_qD(sd, self.frame, (p, R), q0=q0)
        if margin and self.sigma_min > 0.0:
            sd.update(qD, np.zeros_like(qD))     # (the solver's own model: nothing else reads its state)
            sigma = float(np.linalg.svd(sd.frame_jacobian(self.frame, 'pose'), compute_uv=False)[-1])
            if sigma < self.sigma_min:
                raise QDSolveError(f'q_D has sigma_min(J) = {sigma:.4g} < min_reach_sigma {self.sigma_min}')
        return qD

    def q_D(self, t: float) -> np.ndarray:
        tr, Q = self.traj, self.q_D_waypoints
        if t <= tr.t[0] or len(tr.t) == 1:
            return Q[0]
        if t >= tr.t[-1]:
            return Q[-1]
        i = int(np.searchsorted(tr.t, t, side='right') - 1)
        tau = (t - tr.t[i]) / (tr.t[i + 1] - tr.t[i])
        s = tau ** 3 * (10 - 15 * tau + 6 * tau ** 2)
        return Q[i] + s * (Q[i + 1] - Q[i])

    def nominal(self, x: LawInput):
        """(τ without the null-space delta, NullSpaceTerms, Δq): what the supervisor
        needs (its k^d is τ − g)."""
        return self._tick(x, None)

    def _tick(self, x: LawInput, delta, terms: bool = True):
        """(τ, NullSpaceTerms, Δq) of this tick, τ including Nᵀ(Δk_n Z Δq − Δd_n v_N) for
        delta = (Δk_n, Δd_n) (eq. 25), none for delta None; with ``terms`` False (compute)
        the NullSpaceTerms are not built (None returned; `terms` builds them on demand).

        F = K Δξ + D (ξ̇_D − ξ̇), K = diag(K_t I, K_r I), D = diag(D_t I, D_r I), and with
        ``decouple``: seed 2 §II-B, decoupled task and null-space dynamics need a
        compensation of the Coriolis/centrifugal cross terms. τ_c = Jᵀ Λ (J M⁻¹ C q̇ − J̇ q̇)
        makes the task closed loop exactly Λ ξ̈ = K Δξ + D (ξ̇_D − ξ̇) + (external), free of
        the null-space velocity; the virtual inertia stays the robot's own Λ (no inertia
        shaping). Jᵀ F and τ_c share one product with Jᵀ. Z from this tick's J
        (null_basis), N, v_N of Park's decomposition (eqs. 5, 6, W = M).
        r = 1 (a 7-joint arm, 6-D pose task): one kernel
        (nullspace.cartesian_compliance_tick); otherwise the numpy form below.
        Per tick (r = 1) the whole of it, the reference included, is one kernel on the
        model's raw terms (kernels.nullspace.cartesian_law_tick: no M⁻¹, no copies);
        whatever it does not take (a NaN time, an exactly singular J M⁻¹ Jᵀ, a wrong
        type or size) is decided by `_tick_parts`, which raises as before.
        """
        dyn = self.dyn
        if self.q_D_waypoints is None:
            self._prepare(x.q, x.t)
        self._ticked = True
        fid = self._fid
        if fid is None:
            fid = self._fid = dyn.frame_id(self.frame)
            # data.oMf[fid].rotation views the placement in the model's buffer, which every
            # update rewrites in place (as Dynamics.frame_terms' origin): taken once.
            self._R = dyn.data.oMf[fid].rotation
            self._R.setflags(write=False)
        p, J, jdq = dyn.frame_terms(fid)
        self.tool_jacobian = J
        if J.shape[1] - J.shape[0] == 1:
            M, nle, g = dyn.raw_terms()
            k_n = 0.0 if self.variant == 'none' else self.k_n
            dk, dd = (0.0, 0.0) if delta is None else (delta[0], delta[1])
            n = J.shape[1]
            out = np.empty(4 * n + 6)
            tr = self.traj
            try:
                zn, fro2, m_n, v, code = _kn.cartesian_law_tick(
                    x.t, tr.t, tr._P, tr._Rs, tr._dp, tr._W, tr._RW, self.q_D_waypoints, J, jdq, p, self._R, M, nle,
                    g, x.q, x.dq, self._KD, self.decouple, k_n, self.d_n, dk, dd, COND_TOL, out)
            except TypeError:
                code = -1
            if code == _kn.LAW_RANK_CHECK:
                _check_r1(J, zn, fro2, COND_TOL)   # null_basis' exact tests (ValueError, SingularJacobianError)
                code = _kn.LAW_OK
            if code == _kn.LAW_OK:
                self._terms, self._last = None, (out, m_n, v)
                self.task_error = out[n:n + 6]
                return out[:n], self.terms if terms else None, out[3 * n + 6:]
        return self._tick_parts(x, delta)

    def _tick_parts(self, x: LawInput, delta):
        """`_tick` from the model's accessors: for r = 1 through
        nullspace.cartesian_compliance_tick (M⁻¹, copies), otherwise the numpy form below.
        What decides whatever kernels.nullspace.cartesian_law_tick refuses."""
        dyn = self.dyn
        p_D, R_D, v_D, w_D, q_D = self.traj.reference(x.t, self.q_D_waypoints)  # q_D(t): eq. (16), interpolated
        J = self.tool_jacobian = dyn.frame_jacobian(self.frame, 'pose')
        k_n = 0.0 if self.variant == 'none' else self.k_n
        q = np.asarray(x.q, dtype=float)
        dq = np.asarray(x.dq, dtype=float)
        if J.shape[1] - J.shape[0] == 1:
            jdq = dyn.frame_jdot_qdot(self.frame, 'pose') if self.decouple else None
            tau, e, self.terms, dq_err = cartesian_compliance_tick(
                dyn, J, jdq, dyn.frame_pose(self.frame), (p_D, R_D, v_D, w_D), q, dq, q_D, self._K6,
                self._D6, self.decouple, k_n, self.d_n, delta)
            self.task_error = e
            return tau, self.terms, dq_err
        e = pose_error(dyn, self.frame, (p_D, R_D), 'pose')
        F = self._K6 * e + self._D6 * (np.concatenate((v_D, w_D)) - J @ dq)
        if self.decouple:
            JMinv = J @ dyn.mass_inverse()
            Lam = np.linalg.inv(JMinv @ J.T)
            F += Lam @ (JMinv @ dyn.coriolis() - dyn.frame_jdot_qdot(self.frame, 'pose'))
        tau = J.T @ F
        tau += dyn.gravity()
        self.task_error = e
        self.terms = _projector_terms(dyn.mass(), self.tracker.update(J), dq)
        dq_err = q_D - q
        tau += nullspace_torque(self.terms, dq_err, k_n, self.d_n)
        if delta is not None:
            tau += nullspace_torque(self.terms, dq_err, delta[0], delta[1])   # eq. (25)
        return tau, self.terms, dq_err

    def compute(self, x: LawInput) -> np.ndarray:
        if self.variant == 'scbf' and x.nullspace_delta is not None:
            # eq. (25): + Δτ_ns = Nᵀ(Δk_n Z Δq − Δd_n v_N)
            return self._tick(x, x.nullspace_delta, False)[0]
        return self._tick(x, None, False)[0]

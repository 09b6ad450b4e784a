"""The SCBF supervisor of seed 2 (§IV): null-space compliance variation, one `step` per tick.

Each tick: the barrier rows (34) of every link (kernels.barrier), the tank row (42)-(43)
(safety.tank), the positivity rows (44) and the QP (45) (safety.qp); the safety shutdown of
§VI and its recovery. Every equation, sign and choice is derived or justified in
docs/SEED2.md.

Sign conventions: M q̈ + C q̇ + g = τ + τ_ext (robot_impedance.model.dynamics, the seed's
eq. 7); the QP's plant input is u = τ + τ_ext - g (eq. 21), so q̈ = M⁻¹ (u - C q̇)
(eqs. 22, 23). World frame = robot base, metres, seconds, rad, Nm.

Pure module: numpy only (plus the project's nullspace/dynamics types); no ROS.
"""
from __future__ import annotations

import math
import time
from typing import Sequence

import numpy as np

from robot_impedance.kernels import barrier as _kb
from robot_impedance.kernels import qp2 as _kq
from robot_impedance.kernels import scbf as _ks
from robot_impedance.control.nullspace import NullSpaceTerms, alpha_bound
from robot_impedance.safety.barrier import ROW_ACTIVE, ROW_MONITOR, ROW_NO_AUTHORITY, ROW_STATES, _capsule_geometry
from robot_impedance.safety.params import SupervisorParams
from robot_impedance.safety.qp import SCBFQP, QPSolution, QPStatus, _EXACT_TOL, _frozen_new, positivity_rows
from robot_impedance.safety.result import SupervisorResult, _result
from robot_impedance.safety.tank import EnergyTank, TankDepletedError

__all__ = ['SafetySupervisor', 'SupervisorResult']


_F64 = np.dtype(np.float64)


def _f64(a) -> np.ndarray:
    """np.asarray(a, dtype=np.float64), without the call for what already is a float64
    ndarray (the supervisor's inputs every tick; ~0.4 µs saved each)."""
    return a if type(a) is np.ndarray and a.dtype is _F64 else np.asarray(a, dtype=np.float64)


def _finite3(v: np.ndarray) -> bool:
    """All 3 entries of v finite (np.isfinite(v).all() costs ~4 µs here)."""
    x, y, z = v.tolist()
    return math.isfinite(x) and math.isfinite(y) and math.isfinite(z)


class SafetySupervisor:
    """Null-space compliance variation with SCBFs (seed 2, §IV), one `step` per tick.

    (One class of ~500 lines on purpose: a tick is one state machine over one state, the
    latch and its hold, the tank, the previous z and ‖Z Δq‖, the QP and the workspace the
    kernels write into; its two paths, the fused kernel and the kernels one by one, end
    in the same `_conclude`, `_decide` and `_finish`, but for the fused kernel's accepted
    solution, applied at once. Split, the parts would share that private state.)

    Each tick: barrier rows (34) for all capsules, tank row (42)-(43), positivity
    rows (44), QP (45); the solution is accepted only if the QP reports it solved,
    it satisfies every original row, and the tank stays ≥ δ. The tank is then
    updated with the applied z.

    Infeasible QP (SupervisorParams.relaxed, default): the least-violating z of the
    slack-relaxed QP is applied (status RELAXED, `violated` names the rows); rows of links
    beyond `activation_distance` and rows without null-space authority are not in the
    QP (`row_state`), so neither can make it infeasible (the latter reported in
    `unmovable` when close).

    Safety shutdown (seed 2 §VI: "a hypothetical infeasibility of the QP problem
    would indicate the conditions for which a safety shutdown of the null-space motion
    was required"): on an infeasible QP with a violated row that no z improves (or any
    infeasible QP with relaxed False), a failed / max-iter QP, a non-finite input, or
    an unknown head, the supervisor enters the shutdown action:
        Δk_n = -k_n + ε_k   (null-space stiffness ~ 0: no spring drives the null-space
                             motion any more),
        Δd_n = 0            (damping at its nominal value: the designed, discretely
                             stable value, rather than a possibly large QP value).
    It only lowers stiffness and keeps the nominal damping, so the tank only gains
    energy (P_K ≤ 0, P_D ≥ 0): the shutdown itself is passive. Its reason names the
    link, the row and why. With `latch` (the seed's reading) it stays until `reset()`;
    otherwise it clears by itself once every h_i ≥ recover_margin for recover_hold.

    Unknown head (`head_pos=None`, or non-finite / wrong shape): the worst case is
    that the head could be anywhere, including on a link: every h_i must be taken
    as -∞, no z can satisfy the barrier rows, which is exactly an infeasible QP; so
    the shutdown is entered (status HEAD_UNKNOWN) for as long as it is unknown. The
    head is never assumed far away. Staleness, frame and jump checks of the head
    measurement are the caller's.

    Links rigidly attached to the task frame (for a 6-D pose task: panda_link7 and
    panda_hand) cannot be moved by dynamically consistent null-space torques
    (J M⁻¹ Nᵀ = 0), so their rows A'_BF,i are identically zero: with authority_min > 0
    they are reported (ROW_NO_AUTHORITY, `unmovable`), with the seed's rule
    (authority_min 0) such a violated row makes the QP infeasible. `monitor_only`
    lists links whose h is reported without constraining them.

    `reset()` clears the latch; the tank keeps its energy and Δk_n(t_s), so raising
    the stiffness back from ε_k is paid from the tank (the QP may restore it
    gradually).
    """

    def __init__(self, dyn, capsules, params: SupervisorParams, *, monitor_only: Sequence[str] = ()) -> None:
        self.dyn = dyn
        self.capsules = tuple(capsules)
        if not self.capsules:
            raise ValueError('SafetySupervisor needs at least one capsule')
        for c in self.capsules:
            dyn.frame_id(c.link)  # KeyError naming an unknown link, now rather than mid-run
        links = [c.link for c in self.capsules]
        unknown = set(monitor_only) - set(links)
        if unknown:
            raise ValueError(f'monitor_only names links without a capsule: {sorted(unknown)}')
        # Rows of monitored-only links are kept (same QP size) but always satisfied.
        self._constrained = np.array([ln not in set(monitor_only) for ln in links])
        self.params = params
        rows = tuple(f'bf:{c.link}' for c in self.capsules) + ('tank', 'k_n>=eps', 'd_n>=eps')
        self.qp = SCBFQP(len(rows), params.beta, z_upper=(params.k_max - params.k_n, params.d_max - params.d_n),
                         eps_abs=params.qp_eps_abs, max_iter=params.qp_max_iter, row_names=rows,
                         solver=params.qp_solver)
        self.row_names = rows + ('k_n<=k_max', 'd_n<=d_max')
        self.tank = EnergyTank(params.tank)
        self._A_kd, self._b_kd = positivity_rows(params.k_n, params.d_n, params.eps_k, params.eps_d)
        self._buffers()
        self._geo = None  # _capsule_geometry of (dyn, capsules), at the first step
        self._shutdown = False
        self._reason = ''
        self._z_prev = np.zeros(2)
        self._hold = 0.0        # seconds of ticks with every h ≥ recover_margin while shut down
        self._holding = False   # this tick under layer 3's protective stop (step's hold)
        self._zdq_prev = 0.0    # ‖Z Δq‖ of the previous tick (α adaptation)
        self.shutdowns = 0      # shutdowns entered
        self.recoveries = 0     # shutdowns cleared by the hysteresis

    def configure(self, params: SupervisorParams) -> None:
        """New parameters, whole, between two ticks (a parameter change of the node).

        The tank keeps its energy and the latch its state. The applied stiffness is
        continuous across a change of the nominal k_n: Δk_n(t_s) is re-expressed
        against the new nominal, so the tank row (42)-(43) charges any later change
        of k_n + Δk_n from its value before the change.
        """
        old = self.params
        k_total = old.k_n + self.tank.dk_prev
        rows = self.qp.row_names
        self.qp = SCBFQP(len(rows), params.beta, z_upper=(params.k_max - params.k_n, params.d_max - params.d_n),
                         eps_abs=params.qp_eps_abs, max_iter=params.qp_max_iter, row_names=rows,
                         solver=params.qp_solver)
        self.tank.params = params.tank
        self.tank._dk_prev = k_total - params.k_n
        self._z_prev = np.array((k_total - params.k_n, old.d_n + float(self._z_prev[1]) - params.d_n))
        self._A_kd, self._b_kd = positivity_rows(params.k_n, params.d_n, params.eps_k, params.eps_d)
        self.params = params
        self._buffers()

    def _buffers(self) -> None:
        """The per-tick buffers, views on one workspace the fused kernel writes
        (kernels.scbf.ws_layout): the QP rows (barrier rows, tank, positivity) assembled
        in place each tick; the positivity rows and the unit scales of the last three
        rows never change. (The QP copies them into ProxSuite at each update; they are
        not kept across ticks.)"""
        L, n = len(self.capsules), self.dyn.nq
        o = _ks.ws_layout(n, L)
        self._ws = ws = np.empty(o[-1])
        view = lambda k, *shape: ws[o[k]:o[k + 1]].reshape(shape)  # noqa: E731
        self._B, self._C_buf, self._u_buf, self._scale_buf, self._norms = (
            view(0, n, 2), view(1, L + 3, 2), view(2, L + 3), view(3, L + 3), view(4, 3))
        self._dist, self._clearance = view(5, L), view(6, L)
        self._Hf, self._J6, self._a6 = view(7, L, 4, 4), view(8, L, 6, n), view(9, L, 6)
        self._zdq = np.empty(1)  # Z Δq (r,)
        self._C_buf[L + 1:] = self._A_kd
        self._u_buf[L + 1:] = self._b_kd
        self._scale_buf[:] = 1.0
        self._st = np.zeros(_ks.ST_SIZE)  # the fused kernel's per-tick state (kernels.scbf ST_*)
        self._viol = np.empty((2, L + 3))
        self._zeros_n = np.zeros(n)
        self._zeros3 = np.zeros(3)
        self._kpar_src = None         # (SupervisorParams, SCBFQP) self._par was made for
        self._par = None

    @property
    def shutdown(self) -> bool:
        return self._shutdown

    @property
    def reason(self) -> str:
        return self._reason

    @property
    def last_z(self) -> np.ndarray:
        """The z applied at the last step (copy)."""
        return self._z_prev.copy()

    def reset(self) -> None:
        """Clear the latched shutdown (operator action). Tank state is kept."""
        self._shutdown = False
        self._reason = ''
        self._hold = 0.0

    def shutdown_z(self) -> np.ndarray:
        p = self.params
        return np.array((-p.k_n + p.eps_k, 0.0))

    def _alpha(self, ns) -> float:
        """α of this tick's tank row: tank.alpha, or with alpha_adapt the smaller of it and
        alpha_margin × eq. (19)'s bound at the previous tick's applied gains."""
        p = self.params
        a = p.tank.alpha
        if p.alpha_adapt:
            z0, z1 = self._z_prev.tolist()
            try:
                a = min(a, p.alpha_margin * alpha_bound(p.k_n + z0, p.d_n + z1, float(ns.lambda_max), p.k_C,
                                                        self._zdq_prev))
            except (ValueError, TypeError):
                pass  # no usable λ: the constant α
        return a

    def step(self, ns: NullSpaceTerms, dq_err, u_nominal, head_pos, *, head_vel=None,
             margin=None, hold: bool = False) -> SupervisorResult:
        """One tick. `self.dyn` must already be updated at the measured (q, q̇).

        Args:
            ns: NullSpaceTerms of this tick (`nullspace.null_projector_terms`).
            dq_err: Δq = q_D - q [rad] (n,).
            u_nominal: k^d = τ^d + τ_ext - g(q) [Nm] (n,), the nominal input of eq. (21)
                (τ^d the nominal command incl. gravity compensation, τ_ext an estimate
                of the external torque or 0).
            head_pos: operator head ρ_o, world [m] (3,), or None if unknown/stale.
            head_vel: head velocity, world [m/s] (3,), or None (= 0, as in the seed).
            margin: None (synchronous: the rows as the seed's), or the predictive mode's
                (ε_v, dt, G, Q, ‖q̇‖₁, c) of robot_impedance.control.prediction (this state is a
                one-step prediction): every active barrier row is tightened by the bound
                of its prediction error (kernels.barrier.row_margins, docs/SEED2.md §prediction).
            hold: layer 3's protective stop holds the configuration (control/speed_scale.py
                NullspaceHold; dq_err is then r − q): the positivity rows (44) become
                Δk_n ≥ 0, Δd_n ≥ 0 for this tick, so the QP (solved or relaxed) may stiffen
                or damp the hold but never soften it, and a violated row they cannot improve
                is left to the stop (RELAXED, no shutdown) (docs/SEED2.md, layer 3).

        For a chain of revolute joints and the exact QP solver (the supervisor's
        default) the algebra below is one kernel call (kernels.scbf.supervisor_step:
        input terms, link kinematics, barrier rows, tank row, QP, Δτ_ns); otherwise, or
        when that kernel refuses M, the same kernels one by one (`_step_parts`). Then
        (both paths, `_decide`): the relaxed QP if it was infeasible, the shutdown and
        its recovery.
        """
        t0 = time.perf_counter_ns()
        n = self.dyn.nq
        L = len(self.capsules)
        self._holding = bool(hold)
        if hold:
            self._u_buf[L + 1:] = 0.0
        elif self._u_buf[L + 1] != self._b_kd[0] or self._u_buf[L + 2] != self._b_kd[1]:
            self._u_buf[L + 1:] = self._b_kd
        dq_err = _f64(dq_err)
        u_nominal = _f64(u_nominal)
        Z = _f64(ns.Z)
        N = _f64(ns.N)
        v_N = _f64(ns.v_N)
        r = N.shape[0] if N.ndim == 2 else -1
        shapes_ok = (dq_err.shape == (n,) and u_nominal.shape == (n,) and N.shape == (r, n) and Z.shape == (r, n)
                     and v_N.shape == (r,))
        if r != self._zdq.shape[0]:
            self._zdq = np.empty(max(r, 0))
        head = None
        if head_pos is not None:
            hp = _f64(head_pos)
            if hp.shape == (3,) and _finite3(hp):
                head = hp
        hv = head_vel
        if hv is not None:
            hv = _f64(hv)
            if hv.shape != (3,) or not _finite3(hv):
                head = None  # a broken velocity makes the head estimate unusable
        geo = self._geo
        if geo is None:  # this supervisor's capsules and model never change: looked up once
            geo = self._geo = _capsule_geometry(self.dyn, self.capsules)
        st = self._st
        if margin is None:
            st[_ks.ST_MPAR] = 0.0
        else:
            st[_ks.ST_MPAR:_ks.ST_MPAR + 6] = margin
        lam = ns.lambda_max
        if not isinstance(lam, float):   # a 0-d array, np.float32 or int: the same float; None: the parts' path
            try:
                lam = float(lam)
            except (TypeError, ValueError):
                lam = None
        if shapes_ok and geo[4] is not None and self.qp.solver == 'exact' and lam is not None:
            res = self._step_fused(t0, ns, lam, Z, N, v_N, dq_err, u_nominal, head, hv, geo)
            if res is not None:
                return res
        return self._step_parts(t0, ns, Z, N, v_N, dq_err, u_nominal, shapes_ok, head, hv, geo, self._alpha(ns))

    def _kernel_params(self) -> np.ndarray:
        """The fused kernel's constants of this parameter set and QP (kernels.scbf PAR_*)."""
        p = self.params
        qp = self.qp
        src = self._kpar_src
        if src is None or src[0] is not p or src[1] is not qp:
            bp, tp = p.barrier, p.tank
            self._par = np.array((
                bp.a_br, bp.link_margin + bp.r_o, bp.h_eps, bp.gamma, bp.omega, 1.0 if bp.sliding_term else 0.0,
                p.activation_distance, p.authority_min if p.authority_min > 0.0 else -1.0,
                qp.feas_margin, qp.zero_row_tol, qp.active_tol, _EXACT_TOL, *qp._H_diag, *qp.z_upper,
                tp.delta, tp.margin, p.d_n, p.dt, 1.0 if tp.pricing == 'nullspace' else 0.0, tp.T_max, p.k_n,
                tp.alpha, 1.0 if p.alpha_adapt else 0.0, p.alpha_margin, p.k_C, p.recover_margin))
            assert self._par.shape == (_ks.PAR_SIZE,)
            self._kpar_src = (p, qp)
        return self._par

    def _priced(self, dq_sq: float, zdq_sq: float) -> float:
        """The squared norm the tank prices a stiffness change with (TankParams.pricing)."""
        return zdq_sq if self.params.tank.pricing == 'nullspace' else dq_sq

    def _may_recover(self, have_head: bool, inputs_ok: bool, h) -> bool:
        """Hysteresis of a shutdown (latch False): True once every h_i ≥ recover_margin
        has held for recover_hold seconds of ticks (counted here, one dt per call)."""
        p = self.params
        if p.latch or not (have_head and inputs_ok) or float(h.min()) < p.recover_margin:
            self._hold = 0.0
            return False
        self._hold += p.dt
        if self._hold + 1e-12 < p.recover_hold:
            return False
        self._shutdown = False
        self._reason = ''
        self._hold = 0.0
        self.recoveries += 1
        return True

    def _step_fused(self, t0, ns, lam, Z, N, v_N, dq_err, u_nominal, head, hv, geo):
        """`step` through kernels.scbf.supervisor_step (one call); None when it refuses M
        (not positive definite: `_step_parts` decides). A solution the kernel accepted
        (the tank checked and updated there) is applied here at once; the rest goes on
        as in `_step_parts`."""
        dyn, tank, qp, st = self.dyn, self.tank, self.qp, self._st
        L = len(self.capsules)
        fids, P, radius, links, chain = geo
        have_head = head is not None
        z0, z1 = self._z_prev.tolist()
        st[0], st[1], st[2], st[3], st[4], st[5] = tank._T, tank._dk_prev, z0, z1, self._zdq_prev, lam
        st[6] = 1.0 if have_head else 0.0
        st[7] = 0.0 if self._shutdown else 1.0
        h = np.empty(L)  # fresh: the result holds them
        z = np.empty(2)
        active = np.empty(qp.n_in + 2, dtype=bool)
        dtau = np.empty(dyn.nq)
        rowstate = np.empty(L, dtype=np.int64)
        M, nle, g = dyn.raw_terms()
        t1 = time.perf_counter_ns()
        inputs_ok, i, c_min, code, n_unmovable = _ks.supervisor_step(
            dyn._q, dyn._dq, *chain, P, radius, head if have_head else self._zeros3, self._zeros3 if hv is None else hv,
            M, nle, g, Z, N, v_N, dq_err, u_nominal, self._constrained, self._kernel_params(), st, self._ws, qp._info,
            self._zdq, h, z, active, dtau, rowstate)
        t2 = time.perf_counter_ns()
        if code == _kq.QP_SOLVED:
            # Solved, the tank checked (the kernel's): applied (as `_decide` and `_finish`).
            T, a_b, zn, k_tot, d_tot = st[_ks.ST_T_NEW:_ks.ST_SIZE].tolist()
            alpha = float(st[_ks.ST_ALPHA])
            tank._T = T
            tank._dk_prev = z[0].item()
            self._zdq_prev = zn
            z.setflags(write=False)
            dtau.setflags(write=False)
            active.setflags(write=False)
            self._z_prev = z
            unmovable = () if n_unmovable == 0 else tuple(
                links[k] for k in range(L) if (rowstate[k] == ROW_NO_AUTHORITY or rowstate[k] == ROW_MONITOR)
                and h[k] < self.params.recover_margin)
            st_us = (t2 - t1) / 1e3
            return _result((z, dtau, k_tot, d_tot, QPStatus.SOLVED, False, '', active, self.row_names, h, h[i].item(),
                            links[i], c_min, T, a_b, st_us, st_us, (time.perf_counter_ns() - t0) / 1e3, 0, rowstate,
                            unmovable, {}, alpha))
        if code == _ks.STEP_NOT_PD:
            return None
        st_us = (t2 - t1) / 1e3
        sol = None   # the kernel's solve (it ran only when not shut down, inputs accepted, head known)
        if code == _ks.STEP_TANK:  # solved, its z refused by the tank: `_decide` says so
            z.setflags(write=False)
            active.setflags(write=False)
            sol = _frozen_new(QPSolution, dict(
                z=z, status=QPStatus.SOLVED, reason='', active=active, max_violation=float(qp._info[0]), iterations=0,
                solve_time_us=st_us, wall_time_us=(time.perf_counter_ns() - t1) / 1e3, solver='exact'))
        elif code != _ks.STEP_NO_QP:
            sol = qp._exact_solution(code, self._C_buf, self._u_buf, self._scale_buf, z, active, st_us, t1)
        nanres = dict(h=h, h_min=float(h[i]), h_min_link=links[i], distance_min=c_min) if have_head else None
        return self._conclude(t0, ns, inputs_ok, have_head, h, rowstate if have_head else None, nanres, links,
                              float(st[_ks.ST_ALPHA]), sol)

    def _conclude(self, t0, ns, inputs_ok, have_head, h, rowstate, nanres, links, alpha, sol):
        """Either path, after the rows: the recovery of a shutdown, the status, the QP's
        solution (``sol``, or solved here when None) and `_decide`, or `_finish`."""
        dq_sq, w_sq, zdq_sq = self._norms.tolist()  # all 0 for refused inputs
        pq = self._priced(dq_sq, zdq_sq)
        C, u, scale = self._C_buf, self._u_buf, self._scale_buf
        if self._shutdown:
            self._may_recover(have_head, inputs_ok, h if h is not None else np.full(1, -math.inf))
        if self._shutdown:
            status, reason = QPStatus.SHUTDOWN, self._reason
        elif not inputs_ok:
            status, reason = QPStatus.FAILED, ('link (none), row (none): non-finite or mis-shaped dq_err / '
                                               'u_nominal / null-space terms')
        elif not have_head:
            status, reason = QPStatus.HEAD_UNKNOWN, ('link (all), row (all): head position unknown: worst case '
                                                     '(head anywhere) is infeasible')
        else:
            if sol is None:
                self._tank_rows(C, u, pq, w_sq)
                qp = self.qp
                sol = (qp.solve(C, u, row_scale=scale) if qp.solver != 'exact'
                       else qp._solve_exact(C, u, scale, time.perf_counter_ns()))
            return self._decide(t0, sol, dq_sq, w_sq, zdq_sq, pq, ns, self._B, nanres, rowstate, links, C, u, scale,
                                h, alpha)
        return self._finish(t0, None, status, reason, dq_sq, w_sq, zdq_sq, pq, ns, self._B, nanres, rowstate, links,
                            h, alpha)

    def _tank_rows(self, C, u, pq, w_sq) -> None:
        L = len(self.capsules)
        A_T, b_T = self.tank.row(pq, w_sq, self.params.d_n, self.params.dt)  # (42), (43)
        C[L] = A_T
        u[L] = b_T

    def _decide(self, t0, sol, dq_sq, w_sq, zdq_sq, pq, ns, B, nanres, rowstate, links, C, u, scale, h, alpha):
        """After the QP (head known, inputs accepted, not shut down): accept its solution,
        or, when infeasible, the relaxed QP's (status RELAXED) unless a violated row cannot
        be improved by z (then the shutdown, naming the link, the row and why)."""
        p = self.params
        status, reason = sol.status, sol.reason
        violated = {}
        L = len(links)
        if status is QPStatus.SOLVED and not self.tank.predict(sol.z, pq, w_sq, p.d_n, p.dt) >= p.tank.delta:
            status, reason = QPStatus.FAILED, 'link (none), row tank: solution would deplete the tank'
        elif status is QPStatus.INFEASIBLE:
            viol = self._viol
            zr = np.empty(2)
            qp = self.qp
            rc = _kq.qp2_relaxed(C, u, scale, L, qp._H_diag, qp.z_upper, qp.feas_margin, qp.zero_row_tol,
                                 p.relax_penalty, zr, viol) if p.relaxed else -1
            v_at, v_0 = viol[0], viol[1]
            if rc == 0:
                bad = [k for k in range(L) if v_at[k] > 1e-9 and v_at[k] >= v_0[k] - 1e-12 and v_0[k] > 0.0]
                if not self.tank.predict(zr, pq, w_sq, p.d_n, p.dt) >= p.tank.delta:   # NaN: refused too
                    reason = 'link (none), row tank: the relaxed solution would deplete the tank'
                    status = QPStatus.FAILED
                elif not bad or self._holding:
                    # (While layer 3's stop holds the configuration, a row Δk_n, Δd_n ≥ 0 cannot
                    # improve is the stop's, not a shutdown: the stop is the reaction to it.)
                    violated = {f'bf:{links[k]}': float(v_at[k]) for k in range(L) if v_at[k] > 1e-9}
                    status = QPStatus.RELAXED
                    worst = max(violated, key=violated.get) if violated else 'none'
                    reason = (f'infeasible QP relaxed: {len(violated)} rows violated, worst {worst}'
                              + (' (held by the protective stop)' if bad else ''))
                    zr.setflags(write=False)
                    sol = _frozen_new(QPSolution, dict(
                        z=zr, status=QPStatus.RELAXED, reason=reason, active=np.zeros(qp.n_in + 2, bool),
                        max_violation=max(violated.values(), default=0.0), iterations=0,
                        solve_time_us=sol.solve_time_us,
                        wall_time_us=sol.wall_time_us, solver='exact-relaxed'))
                else:
                    k = max(bad, key=lambda j: v_at[j])
                    reason = (f'link {links[k]}, row bf:{links[k]}: infeasible and violated by {v_at[k]:.3g} '
                              f'(normalised) whichever Δk_n, Δd_n (h = {h[k]:.3g} m/s, '
                              f'row {ROW_STATES[int(rowstate[k])]})')
            else:
                # No relaxation (relaxed False) or the hard rows admit nothing: name the
                # row most violated at z = 0.
                act = [k for k in range(L) if rowstate[k] == ROW_ACTIVE]
                k = min(act, key=lambda j: h[j]) if act else int(np.argmin(h))
                why = 'tank and positivity rows admit no z' if rc == 1 else sol.reason
                reason = f'link {links[k]}, row bf:{links[k]}: {why} (h = {h[k]:.3g} m/s)'
        elif status is not QPStatus.SOLVED:
            reason = f'link (none), row (see reason): {reason}'
        return self._finish(t0, sol, status, reason, dq_sq, w_sq, zdq_sq, pq, ns, B, nanres, rowstate, links, h,
                            alpha, violated)

    def _step_parts(self, t0, ns, Z, N, v_N, dq_err, u_nominal, inputs_ok, head, hv, geo, alpha):
        """`step` kernel by kernel (any model, either QP solver)."""
        p = self.params
        dyn = self.dyn
        nanres = None
        # B = Nᵀ [Z Δq, -v_N] (eq. 25, nullspace_input_matrix), Z Δq, ‖Δq‖², ‖w‖² (tank,
        # eqs. 39, 40) and ‖Z Δq‖² in one kernel, which also checks finiteness (overflow too).
        B, norms = self._B, self._norms  # buffers: Δτ_ns = B z in _finish is a fresh array
        if inputs_ok:
            inputs_ok = _ks.input_terms(Z, N, v_N, dq_err, u_nominal, alpha, B, self._zdq, norms)
        if inputs_ok:
            u_rows = u_nominal
        else:
            B[:] = 0.0
            norms[:] = 0.0  # shutdown z only lowers stiffness: the tank cannot lose energy
            u_rows = self._zeros_n
        fids, P, radius, links, chain = geo
        L = len(self.capsules)
        C, u, scale = self._C_buf, self._u_buf, self._scale_buf
        h = None
        rowstate = None
        if head is not None:
            # Barrier h_i (31) and rows (32)-(34) of every capsule in one kernel
            # (scbf.barrier, barrier_constraint and nullspace_barrier_rows, fused).
            dq_state = dyn.dq
            h = np.empty(L)  # fresh: the result holds it
            rowstate = np.empty(L, dtype=np.int64)
            dist, clearance = self._dist, self._clearance
            bp = p.barrier
            par = self._kernel_params()
            d_act, auth = float(par[6]), float(par[7])
            v_o = self._zeros3 if hv is None else hv
            if chain is not None:
                # The link frames' poses, Jacobians, J̇ q̇ (Dynamics.frames_kinematics' values,
                # test_kernels_scbf checks them) from the model's constants, then the rows: one call.
                i, c_min = _kb.chain_barrier_rows(
                    dyn.q, dq_state, *chain, self._Hf, self._J6, self._a6, P, radius, head, v_o, bp.a_br,
                    bp.link_margin + bp.r_o, bp.h_eps, bp.gamma, bp.omega, bp.sliding_term, dyn.mass_inverse(),
                    dyn.coriolis(), B, u_rows, self._constrained, C, u, scale, h, dist, clearance, d_act, auth,
                    rowstate)
            else:
                Hf, J6, a6 = dyn.frames_kinematics(fids)
                i, c_min = _kb.barrier_rows(Hf, J6, a6, P, radius, dq_state, head, v_o, bp.a_br,
                                            bp.link_margin + bp.r_o, bp.h_eps, bp.gamma, bp.omega, bp.sliding_term,
                                            dyn.mass_inverse(), dyn.coriolis(), B, u_rows, self._constrained, C, u,
                                            scale, h, dist, clearance, d_act, auth, rowstate)
            mpar = self._st[_ks.ST_MPAR:_ks.ST_MPAR + 6]
            if mpar[0] > 0.0:   # predictive: the prediction error's margin
                _kb.row_margins(self._Hf if chain is not None else Hf, self._J6 if chain is not None else J6, P,
                                radius, dq_state, head, v_o, bp.a_br, bp.link_margin + bp.r_o, bp.h_eps, bp.gamma,
                                bp.omega, mpar, rowstate, h, u)
            nanres = dict(h=h, h_min=float(h[i]), h_min_link=links[i], distance_min=c_min)

        return self._conclude(t0, ns, inputs_ok, head is not None, h, rowstate, nanres, links, alpha, None)

    def _enter_shutdown(self, status, reason) -> np.ndarray:
        """The safety shutdown (§VI) from this tick on, unless already shut down (its first
        reason kept); returns the shutdown's z."""
        if not self._shutdown:
            self._shutdown = True
            self._reason = f'{status.value}: {reason}'
            self._hold = 0.0
            self.shutdowns += 1
        return self.shutdown_z()

    def _finish(self, t0, sol, status, reason, dq_sq, w_sq, zdq_sq, pq, ns, B, nanres, rowstate, links, h, alpha,
                violated=None) -> SupervisorResult:
        """The tick's end on every path but the fused kernel's accepted solution: the applied
        z (the QP's, the relaxed QP's, or the shutdown's), the tank update, the result."""
        p = self.params
        if status is QPStatus.SOLVED or status is QPStatus.RELAXED:
            z = sol.z
        else:
            z = self._enter_shutdown(status, reason)
        try:
            self.tank.update(z, pq, w_sq, p.d_n, p.dt)  # the shutdown's z only adds energy: see class docstring
        except (ValueError, TankDepletedError):
            # Finite inputs whose energy terms overflow (‖Δq‖² near 1e306) give a non-finite
            # energy: the tank keeps its energy and the tick is the shutdown's, with the reason.
            status, reason = QPStatus.FAILED, 'link (none), row tank: non-finite tank energy (inputs out of range)'
            z = self._enter_shutdown(status, reason)
        self._zdq_prev = math.sqrt(zdq_sq)
        z0, z1 = z.tolist()
        k_tot, d_tot = p.k_n + z0, p.d_n + z1
        try:
            a_b = alpha_bound(k_tot, d_tot, ns.lambda_max, p.k_C, math.sqrt(zdq_sq))
        except (ValueError, TypeError):   # TypeError: lambda_max None
            a_b = math.nan
        delta_tau = B @ z
        zc = z  # fresh: the QP's read-only solution or shutdown_z's new array
        zc.setflags(write=False)
        self._z_prev = zc  # read-only; last_z hands out copies
        delta_tau.setflags(write=False)
        active = sol.active if (sol is not None and status is QPStatus.SOLVED) else np.zeros(len(self.row_names), bool)
        if nanres is None:
            nanres = dict(h=None, h_min=-math.inf, h_min_link=None, distance_min=math.nan)
        unmovable = ()
        if rowstate is not None and h is not None:
            unmovable = tuple(links[k] for k in range(len(links))
                              if (rowstate[k] == ROW_NO_AUTHORITY or rowstate[k] == ROW_MONITOR)
                              and h[k] < p.recover_margin)
        return SupervisorResult(
            z=zc, delta_tau=delta_tau, k_n=k_tot, d_n=d_tot, status=status, shutdown=self._shutdown,
            reason=self._reason if self._shutdown else (reason if status is QPStatus.RELAXED else ''), active=active,
            row_names=self.row_names, tank_energy=self.tank.energy, alpha_bound=a_b,
            solve_time_us=sol.solve_time_us if sol is not None else math.nan,
            qp_time_us=sol.wall_time_us if sol is not None else math.nan,
            step_time_us=(time.perf_counter_ns() - t0) / 1e3,
            iterations=sol.iterations if sol is not None else 0, row_state=rowstate if h is not None else None,
            unmovable=unmovable, violated=violated or {}, alpha=alpha, **nanres)

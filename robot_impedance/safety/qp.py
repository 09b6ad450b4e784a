"""The QP (45) of seed 2 and its positivity rows (44): z = [Δk_n, Δd_n] (eq. 26) varied
as little as possible (eq. 27, W_z = diag(1, β), eq. 28) subject to the barrier rows (34),
the tank row (41)-(43), positivity (44) and the upper bounds.

`SCBFQP` solves it with the exact 2-D kernel (kernels.qp2.qp2_solve, the supervisor's
default) or with ProxSuite, certified by `solve_qp2_exact` (docs/SEED2.md §QP). Pure
module: numpy and proxsuite only; no ROS.
"""
from __future__ import annotations

import enum
import math
import time
from dataclasses import dataclass
from typing import Sequence

import numpy as np
import proxsuite

from robot_impedance.kernels import qp2 as _kq
from robot_impedance.safety.params import QP_SOLVERS

__all__ = ['QPStatus', 'QPSolution', 'SCBFQP', 'solve_qp2_exact', 'positivity_rows']

_rsum = np.add.reduce  # x.sum(axis) without ndarray.sum's Python wrapper


def positivity_rows(k_n: float, d_n: float, eps_k: float, eps_d: float):
    """Eq. (44) with margins: -Δk_n ≤ k_n - ε_k, -Δd_n ≤ d_n - ε_d. Returns (A (2, 2), b (2,))."""
    return -np.eye(2), np.array((k_n - eps_k, d_n - eps_d))


def _frozen_new(cls, values: dict):
    """An instance of the frozen dataclass `cls` with its fields set from `values` (every
    field), without the generated __init__'s one object.__setattr__ per field (~0.3 µs
    each, 9 fields for QPSolution): the same object, still frozen."""
    obj = object.__new__(cls)
    obj.__dict__.update(values)
    return obj


class QPStatus(str, enum.Enum):
    SOLVED = 'solved'
    INFEASIBLE = 'infeasible'
    MAX_ITER = 'max_iter'
    FAILED = 'failed'
    HEAD_UNKNOWN = 'head_unknown'
    SHUTDOWN = 'shutdown'
    RELAXED = 'relaxed'


@dataclass(frozen=True, eq=False)
class QPSolution:
    """One solve of the QP (45).

    Attributes:
        z: [Δk_n, Δd_n] (2,), or None unless status is SOLVED.
        status: QPStatus (SOLVED, INFEASIBLE, MAX_ITER, FAILED).
        reason: human-readable detail ('' when solved by ProxSuite).
        active: (m + 2,) bool: the m rows, then the two upper bounds z ≤ z_upper,
            active at z (slack ≤ active_tol after row normalisation).
        max_violation: max_i (C_i z - u_i)/‖C_i‖ over the ORIGINAL rows (≤ 0 accepted).
        iterations: ProxSuite iterations (0 for the exact solver).
        solve_time_us: the solver's own solve time [µs]: ProxSuite's, or the exact
            kernel's call.
        wall_time_us: update + solve + checks, wall clock [µs].
        solver: 'proxsuite', or 'exact' when the exact 2-D solver decided (SCBFQP's
            default solver; with solver='proxsuite': ProxSuite reported infeasible /
            max-iter, or its result failed the KKT check).
    """

    z: np.ndarray | None
    status: QPStatus
    reason: str
    active: np.ndarray
    max_violation: float
    iterations: int
    solve_time_us: float
    wall_time_us: float
    solver: str = 'proxsuite'


_PROX_STATUS = {
    proxsuite.proxqp.QPSolverOutput.PROXQP_SOLVED: QPStatus.SOLVED,
    proxsuite.proxqp.QPSolverOutput.PROXQP_PRIMAL_INFEASIBLE: QPStatus.INFEASIBLE,
    proxsuite.proxqp.QPSolverOutput.PROXQP_SOLVED_CLOSEST_PRIMAL_FEASIBLE: QPStatus.INFEASIBLE,
    proxsuite.proxqp.QPSolverOutput.PROXQP_MAX_ITER_REACHED: QPStatus.MAX_ITER,
    proxsuite.proxqp.QPSolverOutput.PROXQP_DUAL_INFEASIBLE: QPStatus.FAILED,
    proxsuite.proxqp.QPSolverOutput.PROXQP_NOT_RUN: QPStatus.FAILED,
}

_PAIRS: dict[int, tuple[np.ndarray, np.ndarray]] = {}

# Feasibility tolerance of the exact kernel's candidates, relative to 1 + |u_i| + ‖z‖∞ (the
# candidate's own round-off); far below SCBFQP's feas_margin, so the residual check holds.
_EXACT_TOL = 1e-12


def solve_qp2_exact(H, C, u, *, tol: float = 1e-12):
    """Exact minimiser of ½ zᵀ H z s.t. C z ≤ u over z ∈ R² (H diagonal > 0), or None.

    The optimum of a strictly convex QP in R² is the minimiser of the objective on
    the affine set of at most two linearly independent active rows; so it is one of
    z = 0, the H-projections of 0 on each line C_i z = u_i, and the intersections of
    every pair of non-parallel lines. The feasible candidate (C z ≤ u + tol) with the
    smallest objective is the optimum; none feasible means the QP is infeasible (an
    exact certificate, up to tol). Vectorised; m rows give 1 + m + m(m-1)/2 candidates.
    """
    C = np.asarray(C, dtype=np.float64)
    u = np.asarray(u, dtype=np.float64)
    m = C.shape[0]
    hinv = 1.0 / np.diag(H)
    pairs = _PAIRS.get(m)
    if pairs is None:
        pairs = _PAIRS[m] = np.triu_indices(m, 1)
    I, K = pairs
    den = (C * C) @ hinv
    ok1 = den > 1e-300
    Z1 = (C * hinv) * np.where(ok1, u / np.where(ok1, den, 1.0), 0.0)[:, None]
    a, b = C[I], C[K]
    det = a[:, 0] * b[:, 1] - a[:, 1] * b[:, 0]
    ok2 = np.abs(det) > 1e-12
    dets = np.where(ok2, det, 1.0)
    Z2 = np.column_stack(((u[I] * b[:, 1] - u[K] * a[:, 1]) / dets, (a[:, 0] * u[K] - b[:, 0] * u[I]) / dets))
    Zc = np.vstack((np.zeros((1, 2)), Z1[ok1], Z2[ok2]))
    feas = np.all(Zc @ C.T <= u + tol, axis=1)
    if not np.any(feas):
        return None
    Zf = Zc[feas]
    f = 0.5 * (Zf * Zf) @ np.diag(H)
    return Zf[int(np.argmin(f))].copy()


class SCBFQP:
    """The QP (45): min ½ zᵀ W_zᵀ W_z z  s.t.  C z ≤ u, z ≤ z_upper, z ∈ R².

    (One class of ~250 lines on purpose: its two solvers share one preparation, one
    acceptance and one set of statuses (`_out`); ProxSuite's setup, its KKT check and
    the exact fallback are half of it.)

    Two solvers (``solver``), same preparation, same acceptance, same statuses:

    * ``'exact'`` (the supervisor's default, `SupervisorParams.qp_solver`): the exact
      2-D active-set/vertex solve in one compiled kernel (`robot_impedance.kernels.qp2.qp2_solve`, the method of
      `solve_qp2_exact`): the optimum of a strictly convex QP in R² is z = 0, the
      H-projection of 0 on one row's line, or the intersection of two rows' lines; the
      feasible candidate of least objective is the optimum, and no feasible candidate
      certifies infeasibility. No iterations, no tolerance-driven termination: ~1-3 µs
      for the supervisor's 13 rows (ProxSuite needs 10-15 iterations, ~130 µs, once a
      barrier row is active). test/unit/test_kernels_scbf.py checks it against ProxSuite on
      random feasible and infeasible problems and on the seed-2 experiment's QPs.
    * ``'proxsuite'`` (this class's default, for its direct users): ProxSuite, built once (``proxqp.dense.QP(2, 0, m,
      box_constraints=True)``, H = diag(1, β²), g = 0, l = -inf, the box z ≤ z_upper)
      and then, each tick, ``update(C=..., u=...)`` (by name; H, g, l and the box never
      change) and ``solve()``; its answer is certified as below.

    Each row is divided by its norm before the solve (the barrier rows span many
    orders of magnitude), and tightened by `feas_margin` so that a solution within
    the solver's tolerance satisfies the original rows exactly. A row with
    ‖C_i‖ ≤ `zero_row_tol` · row_scale_i cannot be influenced by z: it is satisfied
    iff u_i ≥ 0, else the problem is infeasible by construction (reported without
    calling the solver); otherwise it is dropped (replaced by 0 ≤ 1). Every solution
    must satisfy every original row (residual check, else FAILED).

    ProxSuite acceptance (docs/SEED2.md §QP): a ProxSuite SOLVED result must also pass
    a KKT check with ProxSuite's multipliers (stationarity, dual feasibility,
    complementarity); ProxSuite is run with its duality-gap check on. A ProxSuite
    INFEASIBLE / MAX_ITER report, or a failed KKT check, is decided by
    `solve_qp2_exact` instead (exact for n = 2): so an infeasible status is always
    certified, and a spurious one (ProxSuite flags some feasible but narrow problems
    at its default eps_primal_inf) never latches the shutdown.

    ProxSuite initial guess: cold (NO_INITIAL_GUESS) by default. Measured with
    ProxSuite 0.8 (docs/SEED2.md): WARM_START_WITH_PREVIOUS_RESULT returns the previous,
    stale solution after 0 iterations when only u changes between updates, and an
    explicit WARM_START from the previous x, z saves no iterations on this 2-variable
    problem while failing more often; `warm_start=True` selects the explicit WARM_START.
    """

    def __init__(self, n_in: int, beta: float, *, z_upper=None, eps_abs: float = 1e-9, max_iter: int = 100,
                 feas_margin: float = 1e-8, active_tol: float = 1e-6, zero_row_tol: float = 1e-9,
                 kkt_tol: float = 1e-6, warm_start: bool = False, row_names: Sequence[str] | None = None,
                 solver: str = 'proxsuite') -> None:
        if n_in < 1:
            raise ValueError('SCBFQP needs at least one inequality row')
        if solver not in QP_SOLVERS:
            raise ValueError(f'SCBFQP solver must be one of {QP_SOLVERS}, got {solver!r}')
        self.solver = solver
        self.n_in = int(n_in)
        self.row_names = tuple(row_names) if row_names is not None else tuple(f'row{i}' for i in range(n_in))
        if len(self.row_names) != self.n_in:
            raise ValueError('row_names must have n_in entries')
        self.feas_margin = float(feas_margin)
        self.active_tol = float(active_tol)
        self.zero_row_tol = float(zero_row_tol)
        self.kkt_tol = float(kkt_tol)
        self.warm_start = bool(warm_start)
        self.H = np.diag((1.0, float(beta) ** 2))  # W_zᵀ W_z, W_z = diag(1, β) (eq. 28)
        self.z_upper = np.full(2, np.inf) if z_upper is None else np.asarray(z_upper, dtype=np.float64).copy()
        if self.z_upper.shape != (2,) or np.any(np.isnan(self.z_upper)):
            raise ValueError(f'z_upper must be 2 numbers (inf = none), got {z_upper!r}')
        self._H_diag = self.H.diagonal().copy()
        self._z_up_tight = self.z_upper - self.feas_margin
        self._ones = np.ones(self.n_in)
        self._info = np.empty(2)
        # The box as rows, for the checks and the exact solver.
        self._box_C = np.eye(2)[np.isfinite(self.z_upper)]
        self._box_u = self.z_upper[np.isfinite(self.z_upper)]
        self._x_prev = np.zeros(2)
        self._y_prev = np.zeros(self.n_in)
        self._qp = None
        if solver == 'proxsuite':
            self._init_proxsuite(eps_abs, max_iter)

    def _init_proxsuite(self, eps_abs: float, max_iter: int) -> None:
        self._qp = proxsuite.proxqp.dense.QP(2, 0, self.n_in, True)  # box constraints: z ≤ z_upper
        st = self._qp.settings
        st.eps_abs = float(eps_abs)
        st.eps_rel = 0.0
        st.check_duality_gap = True
        st.eps_duality_gap_abs = float(eps_abs)
        st.eps_duality_gap_rel = 0.0
        st.eps_primal_inf = 1e-7
        st.max_iter = int(max_iter)
        st.max_iter_in = int(max_iter)  # bounds the worst-case time; the exact solver decides then
        st.compute_timings = True
        st.verbose = False
        IG = proxsuite.proxqp.InitialGuess
        st.initial_guess = IG.WARM_START if self.warm_start else IG.NO_INITIAL_GUESS
        self._l = np.full(self.n_in, -np.inf)
        self._qp.init(H=self.H, g=np.zeros(2), A=None, b=None, C=np.zeros((self.n_in, 2)), l=self._l,
                      u=np.ones(self.n_in), l_box=np.full(2, -np.inf), u_box=self.z_upper - self.feas_margin)

    def solve(self, C, u, *, row_scale=None) -> QPSolution:
        """Solve min ½ zᵀ H z s.t. C z ≤ u (and z ≤ z_upper) for C (n_in, 2), u (n_in,).

        row_scale (n_in,): a row counts as "no influence of z" when
        ‖C_i‖ ≤ zero_row_tol · row_scale_i (default 1: an absolute test). Pass e.g.
        ‖A_BF,i‖ ‖B‖ for the barrier rows, so that round-off of a structurally zero
        product A_BF B is recognised as zero.
        """
        if self._qp is not None:
            return self._solve_proxsuite(C, u, row_scale)
        t0 = time.perf_counter_ns()
        C = np.asarray(C, dtype=np.float64)
        u = np.asarray(u, dtype=np.float64)
        m = self.n_in
        if C.shape != (m, 2) or u.shape != (m,):
            raise ValueError(f'C must be ({m}, 2) and u ({m},), got {C.shape}, {u.shape}')
        scale = self._ones if row_scale is None else np.asarray(row_scale, dtype=np.float64)
        if scale.shape != (m,):
            raise ValueError(f'row_scale must be ({m},), got {scale.shape}')
        return self._solve_exact(C, u, scale, t0)

    def _solve_exact(self, C: np.ndarray, u: np.ndarray, scale: np.ndarray, t0: int) -> QPSolution:
        """`solve` with the exact kernel, for float64 C (n_in, 2), u and scale (n_in,)
        (checked by `solve`; the supervisor passes its own buffers); t0 the start time."""
        m = self.n_in
        z = np.empty(2)
        active = np.empty(m + 2, dtype=bool)
        info = self._info
        t1 = time.perf_counter_ns()
        code = _kq.qp2_solve(C, u, scale, self._H_diag, self.z_upper, self.feas_margin, self.zero_row_tol,
                             self.active_tol, _EXACT_TOL, z, active, info)
        st = (time.perf_counter_ns() - t1) / 1e3
        return self._exact_solution(code, C, u, scale, z, active, st, t0)

    def _exact_solution(self, code: int, C, u, scale, z, active, st: float, t0: int) -> QPSolution:
        """The QPSolution of qp2_solve's `code` (its z, active, self._info written), st the
        solve time [µs], t0 the start time (also for SafetySupervisor's fused kernel)."""
        info = self._info
        out = self._out
        if code == _kq.QP_SOLVED:
            return out(t0, QPStatus.SOLVED, '', z=z, active=active, viol=float(info[0]), st=st, solver='exact')
        if code == _kq.QP_INFEASIBLE:
            return out(t0, QPStatus.INFEASIBLE, 'exact 2-D solve: infeasible', st=st, solver='exact')
        if code == _kq.QP_ZERO_ROW_INFEASIBLE:
            norms = np.sqrt(_rsum(C * C, 1))
            bad = [self.row_names[i] for i in np.flatnonzero((norms <= self.zero_row_tol * scale) & (u < 0.0))]
            return out(t0, QPStatus.INFEASIBLE, f'rows {bad} need u >= 0 but z has no influence on them (C_i = 0)',
                       solver='exact')
        if code == _kq.QP_NONFINITE:
            bad = [self.row_names[i] for i in np.flatnonzero(~(np.isfinite(C).all(axis=1) & np.isfinite(u)))]
            return out(t0, QPStatus.FAILED, f'non-finite constraint rows or scales: {bad}', solver='exact')
        names = self.row_names + ('z0<=upper', 'z1<=upper')
        viol = float(info[0])
        return out(t0, QPStatus.FAILED, f'residual check: row {names[int(info[1])]} violated by {viol:.3e} '
                   '(normalised)', viol=viol, st=st, solver='exact')

    def _solve_proxsuite(self, C, u, row_scale) -> QPSolution:
        """`solve` with ProxSuite (solver='proxsuite'), certified as the class says."""
        t0 = time.perf_counter_ns()
        C = np.asarray(C, dtype=np.float64)
        u = np.asarray(u, dtype=np.float64)
        if C.shape != (self.n_in, 2) or u.shape != (self.n_in,):
            raise ValueError(f'C must be ({self.n_in}, 2) and u ({self.n_in},), got {C.shape}, {u.shape}')
        out = self._out
        # A sum is non-finite iff an entry is (or it overflowed: also refused).
        if row_scale is None:
            scale_ref = None
            finite = math.isfinite(float(C.sum()) + float(u.sum()))
        else:
            scale_ref = np.asarray(row_scale, dtype=np.float64)
            finite = math.isfinite(float(C.sum()) + float(u.sum()) + float(scale_ref.sum()))
        if not finite:
            bad = [self.row_names[i] for i in np.flatnonzero(~(np.isfinite(C).all(axis=1) & np.isfinite(u)))]
            return out(t0, QPStatus.FAILED, f'non-finite constraint rows or scales: {bad}')
        norms = np.sqrt(_rsum(C * C, 1))
        zero = norms <= (self.zero_row_tol if scale_ref is None else self.zero_row_tol * scale_ref)
        if zero.any():
            if (zero & (u < 0.0)).any():
                bad = [self.row_names[i] for i in np.flatnonzero(zero & (u < 0.0))]
                return out(t0, QPStatus.INFEASIBLE, f'rows {bad} need u >= 0 but z has no influence on them (C_i = 0)',
                           solver='exact')
            scale = np.where(zero, 1.0, norms)
            Cn = np.where(zero[:, None], 0.0, C / scale[:, None])
            un = np.where(zero, 1.0, u / scale)
        else:
            Cn = C / norms[:, None]
            un = u / norms
        ut = un - self.feas_margin  # tightened rows handed to the solver
        self._qp.update(C=Cn, u=ut)
        if self.warm_start:
            self._qp.solve(self._x_prev, None, self._y_prev)
        else:
            self._qp.solve()
        res = self._qp.results
        info = res.info
        status = _PROX_STATUS.get(info.status, QPStatus.FAILED)
        it, st = int(info.iter), float(info.solve_time)
        z = np.array(res.x, dtype=np.float64)
        reason, solver = '', 'proxsuite'
        Cz = None
        if status is QPStatus.SOLVED and math.isfinite(float(z.sum())):
            Cz = Cn @ z
            if not self._kkt_ok(Cn, ut, z, res.z, Cz):
                status, reason = QPStatus.MAX_ITER, 'ProxSuite result failed the KKT check'
        elif status is QPStatus.SOLVED:
            status, reason = QPStatus.FAILED, 'ProxSuite returned a non-finite z'
        if status is not QPStatus.SOLVED and status is not QPStatus.FAILED:
            # Decide exactly (n = 2): certify infeasibility, or recover a solution.
            Ce = np.vstack((Cn, self._box_C))
            ue = np.concatenate((ut, self._box_u - self.feas_margin))
            ze = solve_qp2_exact(self.H, Ce, ue)
            if ze is None:
                return out(t0, QPStatus.INFEASIBLE, f'{reason}; exact 2-D check: infeasible', it=it, st=st,
                           solver='exact')
            z, reason, solver = ze, f'{reason}; solved exactly', 'exact'
            Cz = Cn @ z
        elif status is QPStatus.FAILED:
            return out(t0, status, reason, it=it, st=st)
        slack = np.concatenate((un - Cz, self.z_upper - z))
        viol = -float(slack.min())
        if viol > 0.0:
            names = self.row_names + ('z0<=upper', 'z1<=upper')
            return out(t0, QPStatus.FAILED, f'residual check: row {names[int(np.argmax(-slack))]} violated by '
                       f'{viol:.3e} (normalised)', viol=viol, it=it, st=st, solver=solver)
        active = slack <= self.active_tol + self.feas_margin
        if solver == 'proxsuite':
            self._x_prev, self._y_prev = z.copy(), np.asarray(res.z[: self.n_in], dtype=np.float64).copy()
        return out(t0, QPStatus.SOLVED, reason, z=z, active=active, viol=viol, it=it, st=st, solver=solver)

    def _out(self, t0, status, reason, z=None, active=None, viol=math.nan, it=0, st=math.nan, solver='proxsuite'):
        if active is None:
            active = np.zeros(self.n_in + 2, dtype=bool)
        if z is not None:
            z.setflags(write=False)
            active.setflags(write=False)
        return _frozen_new(QPSolution, dict(z=z, status=status, reason=reason, active=active, max_violation=viol,
                                            iterations=it, solve_time_us=st,
                                            wall_time_us=(time.perf_counter_ns() - t0) / 1e3, solver=solver))

    def _kkt_ok(self, Cn, ut, z, y, Cz=None) -> bool:
        """KKT of ½zᵀHz s.t. Cn z ≤ ut, z ≤ z_upper with ProxSuite's multipliers y (m + 2):
        stationarity H z + Cnᵀ y_in + y_box = 0, y ≥ 0, complementarity y_i · slack_i = 0.
        Cz: Cn z if the caller has it."""
        m = self.n_in
        y = np.asarray(y, dtype=np.float64)[: m + 2]
        Hz = self._H_diag * z
        tol = self.kkt_tol * (1.0 + float(np.abs(Hz).max()))
        grad = Hz + y[:m] @ Cn + y[m:]
        slack = np.empty(m + 2)
        slack[:m] = ut - (Cn @ z if Cz is None else Cz)
        slack[m:] = np.minimum(self._z_up_tight - z, 1e6)  # inf bounds: y must be 0
        return bool(np.abs(grad).max() <= tol and y.min() >= -tol and np.abs(y * np.minimum(slack, 1e6)).max() <= tol)

"""The desired configuration q_D of seed 2, eq. (16): the configuration closest to the
joint-range midpoints with the tool at a given pose, within the joint limits
(``solve_qD``), and the task error it is solved on (``pose_error``).

Seed 2: J. M. Salt Ducaju et al., IROS 2023 (robot_impedance.control.nullspace gives
the notation); every choice is written down in docs/SEED2.md.

Pure module: numpy and robot_impedance.model.dynamics only; no ROS.
"""
from __future__ import annotations

import math

import numpy as np

from robot_impedance.model.dynamics import Dynamics

__all__ = ['QDSolveError', 'pose_error', 'solve_qD']


class QDSolveError(RuntimeError):
    """solve_qD found no configuration meeting its tolerances (eq. 16)."""


def _log3(R: np.ndarray) -> np.ndarray:
    """Rotation vector w (‖w‖ = angle ∈ [0, π]) with exp([w]x) = R."""
    r00, r01, r02, r10, r11, r12, r20, r21, r22 = R.ravel().tolist()
    c = 0.5 * ((r00 + r11 + r22) - 1.0)
    theta = math.acos(min(1.0, max(-1.0, c)))
    v0, v1, v2 = 0.5 * (r21 - r12), 0.5 * (r02 - r20), 0.5 * (r10 - r01)  # sin θ · axis
    if theta < 1e-6:
        return np.array((v0, v1, v2))  # sin θ ≈ θ
    if math.pi - theta > 1e-4:
        f = theta / math.sin(theta)
        return np.array((f * v0, f * v1, f * v2))
    v = np.array((v0, v1, v2))
    # Near π: axis from the symmetric part, sign from v.
    B = 0.5 * (R + np.eye(3))
    k = int(np.argmax(np.diag(B)))
    axis = B[:, k] / math.sqrt(max(B[k, k], 1e-300))
    axis /= np.linalg.norm(axis)
    if axis @ v < 0:
        axis = -axis
    return theta * axis


def _tangent_basis(Jf: np.ndarray) -> np.ndarray:
    """Orthonormal columns (k, n_f - rank) spanning N(Jf), from the SVD."""
    _, s, Vt = np.linalg.svd(Jf)
    rank = int(np.sum(s > 1e-10 * max(s[0], 1e-300))) if s.size else 0
    return Vt[rank:].T


def _newton_direction(dyn, frame, kind, q, J_full, free, g, zero, eps=1e-6):
    """Riemannian Newton step on {ξ(q) = ξ_D} for ½‖q - q_mid‖², or None.

    With T (n, k) an orthonormal basis of the tangent space N(J_f) (free joints) and
    λ = -(J Jᵀ)⁻¹ J ∇f the least-squares multipliers, a curve q(s) on the manifold
    with q' = t has J q'' + (∂J/∂q · t) t = 0, so the second derivative of the cost
    along it is ‖t‖² + λᵀ (∂J/∂q · t) t. Hence the reduced Hessian
    H = I + sym(λᵀ D_i t_j), D_i = ∂J/∂q · t_i by central differences. Returns
    T H⁻¹ Tᵀ g (g = q_mid - q) if H is positive definite, else None (the caller then
    uses the gradient direction).
    """
    n = q.shape[0]
    Tf = _tangent_basis(J_full[:, free])
    if Tf.shape[1] == 0:
        return None
    T = np.zeros((n, Tf.shape[1]))
    T[free] = Tf
    lam = -np.linalg.lstsq(J_full[:, free].T, -g[free], rcond=None)[0]
    D = []
    for i in range(T.shape[1]):
        dyn.update(q + eps * T[:, i], zero)
        Jp = dyn.frame_jacobian(frame, kind)
        dyn.update(q - eps * T[:, i], zero)
        Jm = dyn.frame_jacobian(frame, kind)
        D.append((Jp - Jm) / (2 * eps))
    dyn.update(q, zero)
    k = T.shape[1]
    H = np.eye(k)
    for i in range(k):
        for j in range(k):
            H[i, j] += lam @ (D[i] @ T[:, j])
    H = 0.5 * (H + H.T)
    w = np.linalg.eigvalsh(H)
    if w[0] <= 1e-3:
        return None
    return T @ np.linalg.solve(H, T.T @ g)


def pose_error(dyn: Dynamics, frame: str, xi_D, kind: str) -> np.ndarray:
    """Task error ξ_D - ξ(q) at dyn's state, world axes.

    kind='position': xi_D = p_D (3,) [m] -> (3,) p_D - p.
    kind='pose': xi_D = (p_D, R_D) -> (6,) [p_D - p; log3(R_D Rᵀ)] [m; rad]; to first
    order d/dt of the rotation part is -ω, so J⁺ e is a Gauss-Newton step.
    """
    p, R = dyn.frame_pose(frame)
    if kind == 'position':
        return np.asarray(xi_D, dtype=np.float64) - p
    if kind == 'pose':
        p_D, R_D = xi_D
        return np.concatenate((np.asarray(p_D, dtype=np.float64) - p, _log3(np.asarray(R_D, dtype=np.float64) @ R.T)))
    raise ValueError(f"kind must be 'pose' or 'position', got {kind!r}")


def _check_xi(xi_D, kind: str) -> None:
    if kind == 'position':
        a = np.asarray(xi_D, dtype=np.float64)
        ok = a.shape == (3,) and np.all(np.isfinite(a))
    elif kind == 'pose':
        try:
            p, R = xi_D
            p = np.asarray(p, dtype=np.float64)
            R = np.asarray(R, dtype=np.float64)
        except (TypeError, ValueError):
            ok = False
        else:
            ok = (p.shape == (3,) and R.shape == (3, 3) and np.all(np.isfinite(p)) and np.all(np.isfinite(R))
                  and np.allclose(R.T @ R, np.eye(3), atol=1e-6) and np.linalg.det(R) > 0)
    else:
        raise ValueError(f"kind must be 'pose' or 'position', got {kind!r}")
    if not ok:
        raise ValueError(f'xi_D is not a valid {kind} target: {xi_D!r}')


def solve_qD(dyn: Dynamics, frame: str, xi_D, q_mid=None, q0=None, *, kind: str = 'pose',
             tol_pos: float = 1e-7, tol_rot: float = 1e-7, tol_opt: float = 1e-6,
             max_iter: int = 500, max_step: float = 0.5, damping: float = 1e-9) -> np.ndarray:
    """Desired configuration q_D of seed 2, eq. (16), within the joint limits.

        q_D = argmin ½ ‖q - q_mid‖²  s.t.  ξ(q) = ξ_D,  q_lower ≤ q ≤ q_upper.

    Args:
        dyn: Dynamics of the robot. `dyn.update` is called on trial configurations;
            the state found on entry (if any) is restored before returning.
        frame: task frame (e.g. desc.tool_frame).
        xi_D: (p_D, R_D) for kind='pose', p_D for kind='position' (world, [m]).
        q_mid: (n,) [rad], default the joint-range midpoints (q_lower + q_upper) / 2.
        q0: (n,) start [rad], default the current dyn state (else q_mid). Typically the
            current configuration, which already has the tool at ξ_D.
        tol_pos [m], tol_rot [rad]: task-error tolerances (∞-norm of each part).
        tol_opt [rad]: stationarity tolerance, ‖P_free (q - q_mid)‖ (the part of the
            cost gradient tangent to the constraint manifold, over the joints not
            held at a limit).
        max_iter: cap on outer iterations (restoration steps + descent steps).
        max_step [rad]: cap on the norm of one Gauss-Newton step.
        damping: Levenberg damping λ² of the pseudo-inverse Jᵀ (J Jᵀ + λ² I)⁻¹.

    Method (a feasible descent on the constraint manifold):
      1. Restoration: damped Gauss-Newton q ← clip(q + J_f⁺ e) from q0 until the task
         error is within tolerance (J_f: columns of the joints not at a limit).
      2. Descent: direction d = P_f (q_mid - q), the projection of the negative cost
         gradient on the tangent space of {ξ(q) = ξ_D} (P_f = I - J_f⁺ J_f); joints at
         a limit whose component of d points outward are held (active set). A trial
         q + t d is pulled back onto the manifold by Gauss-Newton (retraction) and
         accepted only if it meets the task tolerance and lowers the cost; else t is
         halved (t doubles again after a success, up to 1).
      3. Converged when ‖d‖ ≤ tol_opt. Every accepted iterate is feasible, so the
         result has ‖q_D - q_mid‖ ≤ ‖q_restored - q_mid‖ (= ‖q0 - q_mid‖ when q0
         already has the tool at ξ_D).

    Returns q_D (n,), a local minimiser (eq. 16 is nonconvex; the result is the one
    reached from q0).

    Raises:
        QDSolveError: no feasible configuration found (target unreachable within the
            limits) or no stationary point within `max_iter`; the message gives the
            residuals. A wrong q_D is never returned.
        ValueError: bad arguments.
    """
    desc = dyn.desc
    n = dyn.nq
    lo, hi = np.asarray(desc.q_lower, dtype=np.float64), np.asarray(desc.q_upper, dtype=np.float64)
    _check_xi(xi_D, kind)
    q_mid = 0.5 * (lo + hi) if q_mid is None else np.asarray(q_mid, dtype=np.float64)
    if q_mid.shape != (n,) or not np.all(np.isfinite(q_mid)):
        raise ValueError(f'q_mid must be {n} finite values, got {q_mid!r}')
    try:
        dyn.mass()  # raises RuntimeError before the first update
        saved = (dyn.q, dyn.dq)
    except RuntimeError:
        saved = None
    if q0 is None:
        q0 = saved[0] if saved is not None else q_mid
    q = np.asarray(q0, dtype=np.float64).copy()
    if q.shape != (n,) or not np.all(np.isfinite(q)):
        raise ValueError(f'q0 must be {n} finite values, got {q0!r}')
    q = np.clip(q, lo, hi)
    zero = np.zeros(n)
    m = 6 if kind == 'pose' else 3
    tol = np.concatenate((np.full(3, tol_pos), np.full(m - 3, tol_rot)))

    def err_at(qq):
        dyn.update(qq, zero)
        return pose_error(dyn, frame, xi_D, kind)

    def ok(e) -> bool:
        return bool(np.all(np.abs(e) <= tol))

    def free_mask(qq, direction):
        at_lo = qq <= lo + 1e-12
        at_hi = qq >= hi - 1e-12
        return ~((at_lo & (direction < 0)) | (at_hi & (direction > 0)))

    def gn_step(qq, e, free):
        J = dyn.frame_jacobian(frame, kind)[:, free]
        step = np.zeros(n)
        step[free] = J.T @ np.linalg.solve(J @ J.T + damping * np.eye(m), e)
        nrm = np.linalg.norm(step)
        if nrm > max_step:
            step *= max_step / nrm
        return np.clip(qq + step, lo, hi)

    def retract(qq, free, iters=30):
        # Gauss-Newton to round-off (not just to tol): a residual of size tol would
        # move the cost by ~tol·‖q - q_mid‖ and swamp the descent near the optimum.
        e = err_at(qq)
        best = np.abs(e).max()
        for _ in range(iters):
            if best <= 1e-13:
                break
            qn = gn_step(qq, e, free)
            en = err_at(qn)
            bn = np.abs(en).max()
            if bn >= best and ok(e):
                break  # stagnated at round-off
            qq, e, best = qn, en, bn
        dyn.update(qq, zero)
        return qq, e

    it = 0
    try:
        # 1. Restoration.
        e = err_at(q)
        while not ok(e):
            if it >= max_iter:
                raise QDSolveError(
                    f'solve_qD: task target not reached from q0 within {max_iter} iterations '
                    f'(|error| = {np.abs(e).max():.3e}, tolerances {tol_pos:g} m / {tol_rot:g} rad); '
                    'unreachable within the joint limits?')
            q = gn_step(q, e, np.ones(n, dtype=bool))
            e = err_at(q)
            it += 1
        q, e = retract(q, np.ones(n, dtype=bool))
        # 2. Descent on the manifold.
        cost = 0.5 * float((q - q_mid) @ (q - q_mid))
        while True:
            dyn.update(q, zero)
            J_full = dyn.frame_jacobian(frame, kind)
            g = q_mid - q  # negative cost gradient
            free = np.ones(n, dtype=bool)
            for _ in range(n):  # active set: hold joints pushed outward at a limit
                # Exact (undamped) tangent projection: a damped pseudo-inverse would leak
                # λ²/σ² of the large normal gradient component into d near singularities.
                Tf = _tangent_basis(J_full[:, free])
                d = np.zeros(n)
                d[free] = Tf @ (Tf.T @ g[free])
                new_free = free & free_mask(q, d)
                if np.array_equal(new_free, free):
                    break
                free = new_free
            if np.linalg.norm(d) <= tol_opt:
                return q.copy()
            if it >= max_iter:
                raise QDSolveError(
                    f'solve_qD: not stationary after {max_iter} iterations (|P(q - q_mid)| = '
                    f'{np.linalg.norm(d):.3e} > tol_opt {tol_opt:g})')
            it += 1
            directions = [d]
            newton = _newton_direction(dyn, frame, kind, q, J_full, free, g, zero)
            if newton is not None:
                directions.insert(0, newton)
            accepted = False
            for direction in directions:
                t = 1.0
                while t >= 1e-10:
                    qt, et = retract(np.clip(q + t * direction, lo, hi), free)
                    ct = 0.5 * float((qt - q_mid) @ (qt - q_mid))
                    if ok(et) and ct < cost:
                        q, cost, accepted = qt, ct, True
                        break
                    t *= 0.5
                if accepted:
                    break
            if not accepted:
                if np.linalg.norm(d) <= 10.0 * tol_opt:
                    # Stationary to within round-off of the retraction: the cost can no
                    # longer be lowered measurably by a feasible step.
                    return q.copy()
                raise QDSolveError(
                    f'solve_qD: line search failed at |P(q - q_mid)| = {np.linalg.norm(d):.3e} '
                    f'> tol_opt {tol_opt:g} (no feasible descent step)')
    finally:
        if saved is not None:
            dyn.update(*saved)

"""Per-tick kernels of the seed-1 laws (robot_impedance.control.laws, robot_impedance.control.admittance)
and of the momentum observer (robot_impedance.control.observers).

Each kernel does, in one compiled call, the algebra a law's tick does after its
Pinocchio calls; the equations (and their numbers in seed 1) are those of the
calling module, which keeps the documentation. Conventions of the callers:

  * J (3, n) is the tool position Jacobian, M (n, n) the joint inertia, Y = J M⁻¹
    (solved with M's Cholesky factor, no M⁻¹ formed: `Dynamics.mass_inverse` and its
    copy cost ~4 µs a tick, and Y agrees with J @ M⁻¹ to ~1e-15), Λ = (Y Jᵀ)⁻¹ (3, 3);
  * Λ is the closed-form inverse of `dynamics.inv3`, evaluated with the same
    operations; a kernel that forms Λ returns det(Y Jᵀ) last, NaN if an input has
    the wrong size. The caller takes its numpy path (which raises, or does what it
    always did) unless the det is finite and non-zero, so a kernel never sees an
    input the numpy code would have refused;
  * arrays come back freshly allocated (the caller may keep them), several results in
    one array where the caller keeps them (each array handed back to Python costs
    ~1 µs); intermediates the caller does not keep go to buffers it passes.

The numpy references these are compared with live in test/unit/test_kernels_laws.py.
"""
from __future__ import annotations

import math

import numpy as np

from robot_impedance.kernels import kernel
from robot_impedance.kernels._linalg import cholesky_lower, solve_rows

__all__ = ['all_finite', 'inv3_into', 'seed1_impedance', 'seed1_task_observer', 'admittance_terms', 'admittance_torque',
           'momentum_update', 'wrench_from_torque']

# Inputs are typed read-only (a writable array converts to them, not the reverse):
# the views of Dynamics.raw_terms and its frozen M⁻¹ are read-only.
_V = 'Array(float64, 1, "A", readonly=True)'
_M = 'Array(float64, 2, "A", readonly=True)'
_W = 'float64[:, :]'      # a buffer a kernel writes
_OV = 'float64[::1]'      # results, freshly allocated
_OM = 'float64[:, ::1]'


def _sig(ret: str, *args: str) -> str:
    return f'{ret}({", ".join(args)})'


@kernel(_sig('boolean', _V, _V, _V, 'float64'))
def all_finite(a, b, c, t):
    """True iff every entry of a, b, c and t is finite (x · 0 is 0 for a finite x and
    NaN for NaN or ±inf; no overflow, unlike a sum of squares), for the input checks
    of `Dynamics.update` and `MomentumObserver.update` (~1 µs less than numpy's)."""
    z = t * 0.0
    for i in range(a.size):
        z += a[i] * 0.0
    for i in range(b.size):
        z += b[i] * 0.0
    for i in range(c.size):
        z += c[i] * 0.0
    return z == 0.0


@kernel(_sig('float64', _M, _W))
def inv3_into(A, out):
    """out = A⁻¹ (3×3) by the adjugate, as `dynamics.inv3` writes it; returns det A
    (out is meaningless when det is 0 or not finite)."""
    a, b, c = A[0, 0], A[0, 1], A[0, 2]
    d, e, f = A[1, 0], A[1, 1], A[1, 2]
    g, h, i = A[2, 0], A[2, 1], A[2, 2]
    c00, c10, c20 = e * i - f * h, f * g - d * i, d * h - e * g
    det = a * c00 + b * c10 + c * c20
    r = 1.0 / det
    out[0, 0], out[0, 1], out[0, 2] = c00 * r, (c * h - b * i) * r, (b * f - c * e) * r
    out[1, 0], out[1, 1], out[1, 2] = c10 * r, (a * i - c * g) * r, (c * d - a * f) * r
    out[2, 0], out[2, 1], out[2, 2] = c20 * r, (b * g - a * h) * r, (a * e - b * d) * r
    return det


@kernel(_sig('boolean', _M, _M, _W))
def _solve_mass(J, M, Y):
    """Y = J M⁻¹ (m×n) by the Cholesky factor of the symmetric positive definite M
    (M Y_rᵀ = J_rᵀ for each row r): no M⁻¹ formed, the same to ~1e-15 relative on
    these arms. False (Y not written) if M is not positive definite or a shape does
    not fit."""
    m, n = J.shape
    if M.shape[0] != n or M.shape[1] != n or Y.shape[0] != m or Y.shape[1] != n:
        return False
    L = np.zeros((n, n))
    if not cholesky_lower(M, L):
        return False
    solve_rows(L, J, Y)
    return True


@kernel(_sig('float64', _M, _M, _W, _W))
def _task_inertia(J, M, Y, Lam):
    """Y = J M⁻¹ (from M itself, `_solve_mass`) and Λ = (Y Jᵀ)⁻¹ into the buffers;
    returns det(Y Jᵀ), NaN if M is not positive definite or the shapes do not fit
    (J 3×n, M n×n, Y 3×n, Λ 3×3)."""
    n = J.shape[1]
    if J.shape[0] != 3 or not _solve_mass(J, M, Y):
        return math.nan
    A = np.empty((3, 3))
    for r in range(3):
        for c in range(3):
            acc = 0.0
            for k in range(n):
                acc += Y[r, k] * J[c, k]
            A[r, c] = acc
    return inv3_into(A, Lam)


@kernel(_sig('boolean', 'int64', _V, _V, _V, _V, _V, _V))
def _sizes_ok(n, a, b, c, d, e, f):
    return a.size == n and b.size == n and c.size == n and d.size == n and e.size == n and f.size == n


@kernel(_sig('boolean', _M, _V, _V, _M, _V, _V, _V, _V))
def _seed1_sizes_ok(J6, a6, x, M, nle, G, q, dq):
    n = J6.shape[1]
    return (J6.shape[0] >= 3 and a6.size >= 3 and x.size == 3 and M.shape[0] == n
            and M.shape[1] == n and nle.size == n and G.size == 3 + 3 * n and q.size == n and dq.size == n)


@kernel(_sig('void', _V, _V, _V, 'float64[:]'))
def _joint_impedance(G, q, dq, f):
    """f = K_d (q_d − q) − B_d q̇ into f (n), G = [x_d (3) | q_d | K_d | B_d] (n each)."""
    n = f.size
    for k in range(n):
        f[k] = G[3 + n + k] * (G[3 + k] - q[k]) - G[3 + 2 * n + k] * dq[k]


@kernel(_sig('void', _V, _V, _M, _V, _M, _V, 'float64[:]', 'float64[:]', 'float64[:]'))
def _task_rows(G, x, J, dq, Y, g, e, Jdq, Yg):
    """Per task row i (3): x̃_i = x_d,i − x_i into e, (J q̇)_i into Jdq, (Y g)_i into Yg."""
    n = dq.size
    for i in range(3):
        e[i] = G[i] - x[i]
        a, b = 0.0, 0.0
        for k in range(n):
            a += J[i, k] * dq[k]
            b += Y[i, k] * g[k]
        Jdq[i] = a
        Yg[i] = b


@kernel(_sig('void', _V, _V, _V, 'float64[:]'))
def _bounded_reference(G, B, x, Xr):
    """The reference the task error is taken from, into Xr (3): G[:3] (x_d) when the
    bounds are off (B.size < 5 or B[4] = 0); else x + sat(r − x), r = B[:3],
    sat(e) = e · min(1, e_max/‖e‖), e_max = B[3] (0: no saturation)."""
    if B.size < 5 or B[4] == 0.0:
        for i in range(3):
            Xr[i] = G[i]
        return
    d0, d1, d2 = B[0] - x[0], B[1] - x[1], B[2] - x[2]
    nrm = math.sqrt(d0 * d0 + d1 * d1 + d2 * d2)
    em = B[3]
    if em > 0.0 and nrm > em:
        sc = em / nrm
        d0, d1, d2 = d0 * sc, d1 * sc, d2 * sc
    Xr[0], Xr[1], Xr[2] = x[0] + d0, x[1] + d1, x[2] + d2


@kernel(_sig('float64', _V, 'float64[:]'))
def _exceeds_limits(B, tau):
    """1.0 if the bounds are on (B[4] ≠ 0) and some |τ_k| > τ_max,k = B[5 + k] or τ_k is
    not finite, else 0.0."""
    n = tau.size
    if B.size < 5 + n or B[4] == 0.0:
        return 0.0
    for k in range(n):
        if not (abs(tau[k]) <= B[5 + k]):
            return 1.0
    return 0.0


@kernel(_sig(_OV, _M, _V, _V, _M, _V, _V, _V, _V, 'float64', 'float64', _V, 'boolean', _V))
def seed1_impedance(J6, a6, x, M, nle, G, q, dq, Kp, Kv, r, use_r, B):
    """Cases I and III (laws_seed1.NullSpaceImpedance): one array [τ (n) | x̃ (3) | det] with
        f = K_d (q_d − q) − B_d q̇,   g = f + r (use_r) or f,
        τ = Jᵀ Λ (K_p x̃ − K_v J q̇ − J̇ q̇ − J M⁻¹ g) + f + h,   x̃ = x_d − x,
    J = J6[:3], J̇ q̇ = a6[:3] (the tool frame's pose Jacobian and acceleration), x its
    position, G = [x_d (3) | q_d | K_d | B_d] (n each). One result array:
    each array handed back to Python costs ~1 µs.
    Bounds (laws_seed1._Seed1Law), B = [r (3) | e_max | on | τ_max (n)]: with on ≠ 0 the
    task error is x̃ = sat_{e_max}(r − x) (`_bounded_reference`) and out[n + 4] is 1.0
    if τ exceeds a limit (`_exceeds_limits`), else 0.0: [τ | x̃ | det | exceeded]."""
    n = J6.shape[1]
    out = np.empty(n + 5)
    tau, e = out[:n], out[n:n + 3]
    out[n + 4] = 0.0
    Y, Lam = np.empty((3, n)), np.empty((3, 3))
    if not (_seed1_sizes_ok(J6, a6, x, M, nle, G, q, dq) and (r.size == n or not use_r)):
        out[n + 3] = math.nan
        return out
    J = J6[:3]
    out[n + 3] = _task_inertia(J, M, Y, Lam)
    f, g = np.empty(n), np.empty(n)
    _joint_impedance(G, q, dq, f)
    for k in range(n):
        g[k] = f[k] + r[k] if use_r else f[k]
    Jdq, Yg, w, Xr = np.empty(3), np.empty(3), np.empty(3), np.empty(3)
    _bounded_reference(G, B, x, Xr)
    _task_rows(Xr, x, J, dq, Y, g, e, Jdq, Yg)
    for i in range(3):
        w[i] = Kp * e[i] - Kv * Jdq[i] - a6[i] - Yg[i]
    u0 = Lam[0, 0] * w[0] + Lam[0, 1] * w[1] + Lam[0, 2] * w[2]
    u1 = Lam[1, 0] * w[0] + Lam[1, 1] * w[1] + Lam[1, 2] * w[2]
    u2 = Lam[2, 0] * w[0] + Lam[2, 1] * w[1] + Lam[2, 2] * w[2]
    for k in range(n):
        tau[k] = J[0, k] * u0 + J[1, k] * u1 + J[2, k] * u2 + f[k] + nle[k]
    out[n + 4] = _exceeds_limits(B, tau)
    return out


@kernel(_sig(_OV, _M, _V, _V, _M, _V, _V, _V, _V, 'float64', 'float64', _V, _V, 'float64', 'float64',
             'boolean', _V))
def seed1_task_observer(J6, a6, x, M, nle, G, q, dq, P, K, est, prev, dt, c, have_prev, B):
    """Case II (laws_seed1.TaskObserver), one tick: one array
    [τ (n) | x̃ (3) | J# s (n) | τ̂ (n) | Λ (9, row-major) | det | exceeded] with
        τ̂ = τ̂_prev − c J# s_prev if have_prev else τ̂_prev (c = Γ_f per sample, or
        Δt Γ_f for the explicit Euler reading: the caller's choice; 0 while the last
        command was saturated: anti-windup),
        x̃̇ = −J q̇,  s = x̃̇ + P x̃,  f = K_d (q_d − q) − B_d q̇,
        τ = Jᵀ [Λ (P x̃̇ − J̇ q̇ − J M⁻¹ (τ̂ + f)) + K s + ½ Λ̇ s] + f + h,
    Λ̇ = (Λ − Λ_prev)/Δt if have_prev else 0 (the term left out); J# s_prev and Λ_prev
    are read from ``prev``, the previous tick's array (not read unless have_prev);
    J6, a6, x, G, B (the bounds, and `exceeded`) as in `seed1_impedance`."""
    n = J6.shape[1]
    out = np.empty(3 * n + 14)
    out[3 * n + 13] = 0.0
    tau, e, Js, est_new = out[:n], out[n:n + 3], out[n + 3:2 * n + 3], out[2 * n + 3:3 * n + 3]
    Lam = out[3 * n + 3:3 * n + 12].reshape((3, 3))
    Y = np.empty((3, n))
    if not (_seed1_sizes_ok(J6, a6, x, M, nle, G, q, dq) and est.size == n and prev.size == 3 * n + 14):
        out[3 * n + 12] = math.nan
        return out
    Js_prev = prev[n + 3:2 * n + 3]
    Lam_prev = prev[3 * n + 3:3 * n + 12]
    J = J6[:3]
    out[3 * n + 12] = _task_inertia(J, M, Y, Lam)
    f, g = np.empty(n), np.empty(n)
    _joint_impedance(G, q, dq, f)
    for k in range(n):
        est_new[k] = est[k] - c * Js_prev[k] if have_prev else est[k]
        g[k] = est_new[k] + f[k]
    Jdq, Yg, Xr = np.empty(3), np.empty(3), np.empty(3)
    _bounded_reference(G, B, x, Xr)
    _task_rows(Xr, x, J, dq, Y, g, e, Jdq, Yg)
    de, s, w = np.empty(3), np.empty(3), np.empty(3)
    for i in range(3):
        de[i] = -Jdq[i]
        s[i] = de[i] + P * e[i]
        w[i] = P * de[i] - a6[i] - Yg[i]
    inner, Ls = np.empty(3), np.empty(3)
    for i in range(3):
        inner[i] = (Lam[i, 0] * w[0] + Lam[i, 1] * w[1] + Lam[i, 2] * w[2]) + K * s[i]
        Ls[i] = Lam[i, 0] * s[0] + Lam[i, 1] * s[1] + Lam[i, 2] * s[2]
    if have_prev:
        for i in range(3):
            acc = 0.0
            for j in range(3):
                acc += (Lam[i, j] - Lam_prev[3 * i + j]) / dt * s[j]
            inner[i] += 0.5 * acc
    for k in range(n):
        tau[k] = J[0, k] * inner[0] + J[1, k] * inner[1] + J[2, k] * inner[2] + f[k] + nle[k]
        Js[k] = Y[0, k] * Ls[0] + Y[1, k] * Ls[1] + Y[2, k] * Ls[2]
    out[3 * n + 13] = _exceeds_limits(B, tau)
    return out


@kernel(_sig('float64', _M, _M, _V, 'float64[:]', _W, _W))
def admittance_terms(J, M, dq, v, Y, Lam):
    """v = J q̇, Y = J M⁻¹, Λ = (Y Jᵀ)⁻¹ of the admittance tick, into the caller's
    buffers (3; 3×n; 3×3); returns det(Y Jᵀ), NaN if a size does not fit."""
    n = J.shape[1]
    if dq.size != n or v.size != 3 or Y.shape[0] != 3 or Y.shape[1] != n or Lam.shape[0] != 3 \
            or Lam.shape[1] != 3:
        return math.nan
    det = _task_inertia(J, M, Y, Lam)
    for i in range(3):
        acc = 0.0
        for k in range(n):
            acc += J[i, k] * dq[k]
        v[i] = acc
    return det


@kernel(_sig(_OV, _M, _M, _M, _V, _V, _V, _V, _V, _V, 'float64', 'boolean', _V, _V, 'float64', 'float64',
             'float64', _V, 'float64'))
def admittance_torque(J, Y, Lam, Jdqd, nle, dq, v, F, damping, mass, held, hold, p, Kh, Dh, Bn, grad, k):
    """τ of (A1)–(A2) (admittance.Admittance), or of the hold when ``held``:
        admitting: τ = Jᵀ (Λ ((F − D v)/m − J̇ q̇) − F),   held: τ = Jᵀ (K_h (x_hold − x) − D_h v),
    then τ += N#ᵀ τ_0 + h with τ_0 = −B_n q̇ + k ∇ (k = 0: no gradient term) and
    N#ᵀ τ_0 = τ_0 − Jᵀ Λ Y τ_0."""
    n = J.shape[1]
    w = np.empty(3)
    if held:
        for i in range(3):
            w[i] = Kh * (hold[i] - p[i]) - Dh * v[i]
    else:
        a = np.empty(3)
        for i in range(3):
            a[i] = (F[i] - damping[i] * v[i]) / mass - Jdqd[i]
        for i in range(3):
            w[i] = (Lam[i, 0] * a[0] + Lam[i, 1] * a[1] + Lam[i, 2] * a[2]) - F[i]
    t0 = np.empty(n)
    for j in range(n):
        t0[j] = -Bn * dq[j] + k * grad[j] if k != 0.0 else -Bn * dq[j]
    z = np.zeros(3)
    for i in range(3):
        for j in range(n):
            z[i] += Y[i, j] * t0[j]
    u0 = Lam[0, 0] * z[0] + Lam[0, 1] * z[1] + Lam[0, 2] * z[2]
    u1 = Lam[1, 0] * z[0] + Lam[1, 1] * z[1] + Lam[1, 2] * z[2]
    u2 = Lam[2, 0] * z[0] + Lam[2, 1] * z[1] + Lam[2, 2] * z[2]
    tau = np.empty(n)
    for j in range(n):
        main = J[0, j] * w[0] + J[1, j] * w[1] + J[2, j] * w[2]
        tau[j] = main + (t0[j] - (J[0, j] * u0 + J[1, j] * u1 + J[2, j] * u2)) + nle[j]
    return tau


@kernel(_sig('float64', _M, _M, _V, _V, _V, _V, _V, _V, 'float64', _V, 'float64[:]', 'float64[:]',
             'float64[:]'))
def momentum_update(M, C, g, dq, r_prev, p_prev, beta_prev, K_I, dt, tau, r, p, beta):
    """One integrated sample of the momentum residual (observers.MomentumObserver),
    into the caller's buffers r, p, β (n each, none of them an input):
        p = M q̇,   r = r_prev + K_I ⊙ (p − p_prev − Δt (τ + β_prev + r_prev)),
        β = Cᵀ q̇ − g   (for the next sample);
    returns r·r, NaN if a size does not fit."""
    n = dq.size
    if not (M.shape[0] == n and M.shape[1] == n and C.shape[0] == n and C.shape[1] == n
            and _sizes_ok(n, g, r_prev, p_prev, beta_prev, K_I, tau) and r.size == n and p.size == n
            and beta.size == n):
        return math.nan
    r2 = 0.0
    for i in range(n):
        acc, bc = 0.0, 0.0
        for j in range(n):
            acc += M[i, j] * dq[j]
            bc += C[j, i] * dq[j]
        p[i] = acc
        beta[i] = bc - g[i]
        r[i] = r_prev[i] + K_I[i] * (acc - p_prev[i] - dt * (tau[i] + beta_prev[i] + r_prev[i]))
        r2 += r[i] * r[i]
    return r2


@kernel(_sig('void', _W, _W))
def _sym_eig(A, V):
    """Eigen-decomposition of the symmetric A in place by cyclic Jacobi rotations:
    afterwards diag(A) holds the eigenvalues in ascending order and the columns of V
    the eigenvectors (A = V diag Vᵀ on entry). Off-diagonal entries below 1e-18 ‖A‖_F
    are taken as zero (their effect on eigenvalues is second order, far below ε)."""
    n = A.shape[0]
    for i in range(n):
        for j in range(n):
            V[i, j] = 1.0 if i == j else 0.0
    fro = 0.0
    for i in range(n):
        for j in range(n):
            fro += A[i, j] * A[i, j]
    tol = 1e-18 * math.sqrt(fro)
    for _sweep in range(60):
        rotated = False
        for p in range(n - 1):
            for q in range(p + 1, n):
                apq = A[p, q]
                if not abs(apq) > tol:
                    continue
                rotated = True
                theta = (A[q, q] - A[p, p]) / (2.0 * apq)
                t = 1.0 / (abs(theta) + math.sqrt(theta * theta + 1.0))
                if theta < 0.0:
                    t = -t
                c = 1.0 / math.sqrt(t * t + 1.0)
                s = t * c
                for k in range(n):        # A R
                    akp, akq = A[k, p], A[k, q]
                    A[k, p] = c * akp - s * akq
                    A[k, q] = s * akp + c * akq
                for k in range(n):        # Rᵀ (A R)
                    apk, aqk = A[p, k], A[q, k]
                    A[p, k] = c * apk - s * aqk
                    A[q, k] = s * apk + c * aqk
                A[p, q] = A[q, p] = 0.0
                for k in range(n):        # V R
                    vkp, vkq = V[k, p], V[k, q]
                    V[k, p] = c * vkp - s * vkq
                    V[k, q] = s * vkp + c * vkq
        if not rotated:
            break
    for i in range(1, n):                 # insertion sort, ascending, columns of V along
        j = i
        while j > 0 and A[j - 1, j - 1] > A[j, j]:
            A[j - 1, j - 1], A[j, j] = A[j, j], A[j - 1, j - 1]
            for k in range(n):
                V[k, j - 1], V[k, j] = V[k, j], V[k, j - 1]
            j -= 1


@kernel(_sig(_OV, _M, _M, _V, 'float64'))
def wrench_from_torque(J6, M, r, eps):
    """F = Λ J M⁻¹ r (observers.wrench_from_torque) with A = J M⁻¹ Jᵀ inverted through
    its eigen-decomposition, damped: Λ = V diag(s_i/(s_i² + λ²)) Vᵀ,
    λ² = max(0, (ε s_max)² − s_min²), s clipped at 0; F = 0 when s_max ≤ 0.
    All NaN if M is not positive definite or a size does not fit (J6 6×n, M n×n, r n)."""
    m, n = J6.shape
    Y = np.empty((m, n))
    F = np.zeros(m)
    if r.size != n or not _solve_mass(J6, M, Y):
        F[:] = math.nan
        return F
    A = np.empty((m, m))
    for i in range(m):
        for j in range(m):
            acc = 0.0
            for k in range(n):
                acc += Y[i, k] * J6[j, k]
            A[i, j] = acc
    S = np.empty((m, m))
    for i in range(m):
        for j in range(m):
            S[i, j] = 0.5 * (A[i, j] + A[j, i])
    V = np.empty((m, m))
    _sym_eig(S, V)
    s = np.empty(m)
    for i in range(m):
        s[i] = max(S[i, i], 0.0)
    if not s[m - 1] > 0.0:
        return F
    s_thr = eps * s[m - 1]
    lam2 = max(0.0, s_thr * s_thr - s[0] * s[0])
    b = np.zeros(m)                       # b = J M⁻¹ r
    for i in range(m):
        for k in range(n):
            b[i] += Y[i, k] * r[k]
    for i in range(m):                    # c = diag(s_inv) Vᵀ b, F = V c
        acc = 0.0
        for k in range(m):
            acc += V[k, i] * b[k]
        ci = (1.0 / s[i]) * acc if lam2 == 0.0 else (s[i] / (s[i] * s[i] + lam2)) * acc
        for k in range(m):
            F[k] += V[k, i] * ci
    return F

"""Co-manipulation metrics (eq. 13, execution time, oscillation) and the tool-inertia
configurations of Figs. 7–8 (worst case, the paper's Λ̄). Pure functions of arrays and
models; :mod:`robot_impedance.experiments.comanip` runs the studies.
"""

from __future__ import annotations

import numpy as np

from robot_impedance.control.redundancy import manipulability
from robot_impedance.model.dynamics import Dynamics
from robot_impedance.model.robots import load_robot
from robot_impedance.sim.operator import PlanarPath
from robot_impedance.sim.scene import load_scene

SCENE = 'lwr4_comanip'
DONE_RADIUS = 0.01     # [m] the path is complete when the tool is this close to its end (after covering it)
DONE_ARC = 0.02        # [m] ... and its progress along the path is within this of the path length


# ---------------------------------------------------------------- metrics
def writing_metrics(t, x, force, path: PlanarPath, t_start: float) -> dict:
    """Eq. (13) and the execution time from the tool trajectory alone (so a bag and
    an in-process trace give the same numbers).

    Progress: the arc length s* of the nearest path point, tracked within ±5 cm
    of the last one from t_start. Complete at the first sample with
    s* ≥ l_d − DONE_ARC and ‖x − end‖ < DONE_RADIUS (sheet plane): H is that time
    minus t_start (the marker touches the sheet at t_start). l_e: length of the
    tool's trace in the sheet plane over [t_start, completion] at the control
    samples, plus the straight rest from the completion point to the path's end. Mean/peak
    contact force: ‖F‖ of the F/T sensor over the same interval."""
    t, x, force = np.asarray(t), np.asarray(x), np.asarray(force)
    i0 = int(np.searchsorted(t, t_start))
    end = path.points[-1]
    s_prev, done = 0.0, None
    prog = np.zeros(len(t))
    for i in range(i0, len(t)):
        s_prev = path.project(x[i], s_prev)
        prog[i] = s_prev
        if s_prev >= path.length - DONE_ARC and np.linalg.norm(x[i, :2] - end[:2]) < DONE_RADIUS:
            done = i
            break
    i1 = done if done is not None else len(t) - 1
    seg = np.linalg.norm(np.diff(x[i0:i1 + 1, :2], axis=0), axis=1)
    # completion fires up to DONE_RADIUS before the end: the straight rest to the
    # end point is counted, so a perfect trace has e = 0
    l_e = float(seg.sum()) + (float(np.linalg.norm(x[i1, :2] - end[:2])) if done is not None else 0.0)
    fn = np.linalg.norm(force[i0:i1 + 1, :3], axis=1)
    # deviation from the path (sheet plane): distance to the nearest path point
    dev = np.array([np.min(np.linalg.norm(path.points[:, :2] - p[:2], axis=1)) for p in x[i0:i1 + 1:10]])
    return {'completed': done is not None, 'l_d_m': path.length, 'l_e_m': l_e,
            'e_m': abs(path.length - l_e), 'H_s': float(t[i1] - t_start) if done is not None else None,
            'progress_m': float(prog[i1]), 'force_mean_N': float(fn.mean()), 'force_peak_N': float(fn.max()),
            'deviation_rms_mm': 1e3 * float(np.sqrt(np.mean(dev ** 2))), 'deviation_max_mm': 1e3 * float(dev.max())}


def oscillation_verdict(t, x, tau, tau_max, shake_end: float, *, v_thr: float = 0.005, ratio_thr: float = 0.5,
                        x0=None, max_excursion: float = 0.25) -> dict:
    """Stable or not, from a shake test's tool trajectory (the seed: "vibrations can
    be felt by an operator shaking the end effector").

    After the shake ends the operator holds still, so a stable closed loop settles.
    The run is *unstable* if any of:
      * oscillating: the tool's RMS speed over the last 1 s is above v_thr
        (5 mm/s) **and** is at least ratio_thr (0.5) of its RMS speed over the
        0.5 s right after the shake (not decaying);
      * diverged: non-finite state, or the tool more than max_excursion (0.25 m)
        from where the shake started;
      * saturated: a joint torque command at its limit in more than 5 % of the
        ticks after the shake.
    Returns the verdict and the figures behind it."""
    t, x, tau = np.asarray(t), np.asarray(x), np.asarray(tau)
    x0 = x[0] if x0 is None else np.asarray(x0)
    if not (np.all(np.isfinite(x)) and np.all(np.isfinite(tau))):
        return {'stable': False, 'reason': 'non-finite state'}
    v = np.linalg.norm(np.diff(x, axis=0), axis=1) / np.diff(t)
    tv = t[1:]
    after = (tv > shake_end) & (tv <= shake_end + 0.5)
    last = tv > tv[-1] - 1.0
    rms_after = float(np.sqrt(np.mean(v[after] ** 2))) if after.any() else 0.0
    rms_last = float(np.sqrt(np.mean(v[last] ** 2)))
    excursion = float(np.linalg.norm(x - x0, axis=1).max())
    sat = float(np.mean(np.any(np.abs(tau[t > shake_end]) >= 0.999 * np.asarray(tau_max), axis=1)))
    ratio = rms_last / rms_after if rms_after > 0 else 0.0
    out = {'rms_speed_last_1s_mm_s': 1e3 * rms_last, 'rms_speed_after_shake_mm_s': 1e3 * rms_after,
           'decay_ratio': ratio, 'excursion_m': excursion, 'saturated_fraction': sat}
    if excursion > max_excursion:
        out.update(stable=False, reason='diverged')
    elif sat > 0.05:
        out.update(stable=False, reason='torque saturated')
    elif rms_last > v_thr and ratio >= ratio_thr:
        out.update(stable=False, reason='sustained oscillation')
    else:
        out.update(stable=True, reason='settled')
    return out


def _inertia(dyn: Dynamics, J: np.ndarray) -> np.ndarray:
    """Λ = (J M⁻¹ Jᵀ)⁻¹ at the configuration ``dyn`` holds, J its tool position Jacobian."""
    return np.linalg.inv(J @ dyn.mass_inverse() @ J.T)


def tool_inertia(dyn: Dynamics, q, frame: str = 'tool') -> np.ndarray:
    dyn.update(np.asarray(q, dtype=float), np.zeros(dyn.nq))
    return _inertia(dyn, dyn.frame_jacobian(frame, 'position'))


def worst_case_configuration(robot: str = 'lwr4', samples: int = 3000, seed: int = 7) -> dict:
    """The configuration with the most uneven tool inertia (largest λ_max/λ_min of
    Λ(q)) among ``samples`` seeded random configurations within 80 % of the joint
    ranges whose tool is in front of the robot above the table (0.1 ≤ z ≤ 0.6 m,
    0.35 ≤ ‖(x, y)‖ ≤ 0.7 m) and whose manipulability is at least half that of the
    writing configuration (no near-singular poses)."""
    desc = load_robot(robot)
    dyn = Dynamics(desc)
    q_ref = np.asarray(load_scene(SCENE).initial_q)
    dyn.update(q_ref, np.zeros(desc.nq))
    w_ref = manipulability(dyn.frame_jacobian(desc.tool_frame, 'position'))
    lo, hi = np.asarray(desc.q_lower), np.asarray(desc.q_upper)
    mid, half = (lo + hi) / 2, 0.8 * (hi - lo) / 2
    rng = np.random.default_rng(seed)
    best = None
    for _ in range(samples):
        q = mid + half * rng.uniform(-1, 1, desc.nq)
        dyn.update(q, np.zeros(desc.nq))
        p = dyn.frame_pose(desc.tool_frame)[0]
        if not (0.1 <= p[2] <= 0.6 and 0.35 <= np.hypot(p[0], p[1]) <= 0.7):
            continue
        J = dyn.frame_jacobian(desc.tool_frame, 'position')
        if manipulability(J) < 0.5 * w_ref:
            continue
        ev = np.linalg.eigvalsh(_inertia(dyn, J))
        if best is None or ev[-1] / ev[0] > best[0]:
            best = (ev[-1] / ev[0], q)
    q = best[1]
    Lam_ref = tool_inertia(dyn, q_ref, desc.tool_frame)
    Lam = tool_inertia(dyn, q, desc.tool_frame)
    ev, V = np.linalg.eigh(Lam)
    return {'q': q.tolist(), 'eigenvalues_kg': ev.tolist(), 'Lambda_bar_kg': float(ev[-1]),
            'axis': V[:, -1].tolist(), 'ratio': float(ev[-1] / ev[0]),
            'tool_position_m': dyn.frame_pose(desc.tool_frame)[0].tolist(),
            'writing_q': q_ref.tolist(), 'writing_eigenvalues_kg': np.linalg.eigvalsh(Lam_ref).tolist(),
            'writing_Lambda_bar_kg': float(np.linalg.eigvalsh(Lam_ref)[-1]), 'samples': samples, 'seed': seed}


PAPER_LAMBDA_BAR = 4.2456    # [kg] the seed's largest tool-inertia eigenvalue (§3.1)
# --limits: what limits the real loop, on (scene options; values and sources in docs/MODELS.md)
LIMITS = {'joint_elasticity': True, 'torque_bandwidth_hz': 30.0, 'ft_filter_hz': 30.0, 'ft_noise_force': 0.1,
          'ft_noise_torque': 0.005, 'ft_noise_seed': 16}


def paper_lambda_configuration(target: float = PAPER_LAMBDA_BAR, robot: str = 'lwr4') -> dict:
    """The configuration nearest the writing one (the scene's initial_q) whose
    largest tool-inertia eigenvalue is ``target``: minimise
    (λ_max(Λ(q)) − target)² + 10⁻⁴ ‖q − q_ref‖² from q_ref (Nelder–Mead, seeded by
    its start; joint ranges clipped)."""
    from scipy.optimize import minimize
    desc = load_robot(robot)
    dyn = Dynamics(desc)
    q_ref = np.asarray(load_scene(SCENE).initial_q, dtype=float)
    lo, hi = np.asarray(desc.q_lower), np.asarray(desc.q_upper)

    def lam(q):
        return np.linalg.eigvalsh(tool_inertia(dyn, np.clip(q, lo, hi), desc.tool_frame))[-1]

    def cost(q):
        return (lam(q) - target) ** 2 + 1e-4 * float(np.sum((q - q_ref) ** 2))
    r = minimize(cost, q_ref, method='Nelder-Mead', options={'xatol': 1e-6, 'fatol': 1e-12, 'maxiter': 4000})
    q = np.clip(r.x, lo, hi)
    Lam = tool_inertia(dyn, q, desc.tool_frame)
    ev, V = np.linalg.eigh(Lam)
    return {'q': q.tolist(), 'eigenvalues_kg': ev.tolist(), 'Lambda_bar_kg': float(ev[-1]), 'axis': V[:, -1].tolist(),
            'ratio': float(ev[-1] / ev[0]), 'tool_position_m': dyn.frame_pose(desc.tool_frame)[0].tolist(),
            'writing_q': q_ref.tolist(), 'writing_eigenvalues_kg': np.linalg.eigvalsh(tool_inertia(
                dyn, q_ref, desc.tool_frame)).tolist(), 'writing_Lambda_bar_kg': float(lam(q_ref)),
            'target_kg': target, 'distance_from_writing_q_rad': float(np.linalg.norm(q - q_ref))}

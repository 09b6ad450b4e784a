"""Seed 1, §2.4: the elastic-ball experiment on the LWR4, Cases I–III, in one command.

    python -m robot_impedance.experiments.seed1 [--out DIR] [--no-ros]

For each case it runs the scenario ``config/scenarios/seed1_case<N>.yaml`` through
ROS (every node a separate process, lockstep; a bag per case) and the same loop in
process (robot_impedance.experiments.closed_loop), checks that both give the same joint
trajectories, and writes per case a figure like the seed's Figs. 2–4 (task error;
estimated against true external torque; joint positions; contact interval marked),
plus a table comparing the cases (markdown and JSON). In process only: the
friction-off variants (the observer check of eq. 9 and the joints' return to q_d),
Case II under the other reading of eq. (6) (``observer_discretization``), the three
cases on the real loop (``REAL_LOOP``: the scene ``lwr4_ball`` with elastic joints
and a 30 Hz torque loop, the hypothesis for Case III's oscillations) and on the
variant scene ``lwr4_ball_lateral``. The claims table
(`claims`: claim | paper's figure | ours | verdict | reading) goes into the report
and, with ``--write-docs``, between the markers of docs/SEED1.md.
"""
from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np

from robot_impedance.sim.scene import load_scene

from robot_impedance.experiments.closed_loop import Trace, run_closed_loop
from robot_impedance.experiments.comanip_metrics import LIMITS
from robot_impedance.nodes.procs import experiment_cli
from robot_impedance.experiments.scenario import load_scenario

__all__ = ['CASES', 'claim_row', 'claims', 'claims_markdown', 'controller_params', 'metrics', 'run',
           'run_inprocess', 'main']

CASES = {'I': 'seed1_case1', 'II': 'seed1_case2', 'III': 'seed1_case3'}
# The real loop's reading of Case III (docs/SEED1.md): the scene lwr4_ball on an arm
# with elastic joints and a finite torque-loop bandwidth, the values of the
# co-manipulation study's LIMITS (docs/MODELS.md, *What limits the real torque loop*).
REAL_LOOP = {k: LIMITS[k] for k in ('joint_elasticity', 'torque_bandwidth_hz')}
REAL_LOOP_READING = ('lwr4_ball with elastic joints (two masses per joint) and a 30 Hz torque loop '
                     '(docs/MODELS.md); the same reading of the claim')


def _scenario(name: str) -> dict:
    return load_scenario(name)


def controller_params(scenario: dict) -> dict:
    """The controller's full parameter snapshot for a scenario: the node's declared
    defaults overlaid with the scenario's values (what the node would hold)."""
    from robot_impedance.nodes.controller_node import PARAMS
    from robot_impedance.model.resources import robot_defaults
    p = {s.name: s.default for s in PARAMS}
    node = scenario['nodes']['impedance_controller']
    p.update(robot_defaults(node.get('robot', p['robot']), 'impedance_controller'))
    p.update(node)
    return p


def _scene(scenario: dict, **overrides):
    return load_scene(scenario['nodes']['sim_bridge']['scene'], **overrides)


def run_inprocess(case: str, params: dict | None = None, scene: str | None = None,
                  **scene_overrides) -> tuple[Trace, dict]:
    """Case ``case`` in process: the scenario's controller parameters updated with
    ``params``, on its scene (or the scene named ``scene``) with ``scene_overrides``."""
    sc = _scenario(CASES[case])
    p = controller_params(sc)
    p.update(params or {})
    k_i = np.asarray(sc['nodes'].get('torque_observer', {}).get('K_I', 8.0), dtype=float)
    sc_obj = load_scene(scene, **scene_overrides) if scene else _scene(sc, **scene_overrides)
    return run_closed_loop(sc_obj, p['law'], p, observer_gain=k_i), p


def first_order(u: np.ndarray, t: np.ndarray, k: float) -> np.ndarray:
    """u through K/(s + K), forward Euler on the sample times (the observer's own
    discretisation, observers.py (★)): y_k = y_{k−1} + K Δt (u_k − y_{k−1}), where
    u_k is the mean over the interval ending at t_k."""
    y = np.zeros_like(u)
    for i in range(1, len(t)):
        y[i] = y[i - 1] + k * (t[i] - t[i - 1]) * (u[i] - y[i - 1])
    return y


def contact_interval(tr: Trace):
    on = np.linalg.norm(tr.tau_ext, axis=1) > 0
    if not on.any():
        return None
    idx = np.flatnonzero(on)
    return float(tr.t[idx[0]]), float(tr.t[idx[-1]])


def high_frequency(err: np.ndarray, width: int = 25) -> np.ndarray:
    """‖x̃ − its centred moving average over ``width`` samples‖ per sample (50 ms at the
    2 ms period): the oscillating part of the task error, for "the task space error
    shows high frequency oscillations" (Case III)."""
    k = np.ones(width) / width
    pad = width // 2
    ext = np.pad(err, ((pad, width - 1 - pad), (0, 0)), mode='edge')
    avg = np.stack([np.convolve(ext[:, i], k, mode='valid') for i in range(err.shape[1])], axis=1)
    return np.linalg.norm(err - avg, axis=1)


def metrics(tr: Trace, p: dict, scene, k_i: float = 8.0) -> dict:
    """The seed's comparison figures for one run (all measured, none assumed)."""
    x_d = np.asarray(p['x_d'])
    q_d = np.asarray(p['q_d'])
    err = np.linalg.norm(x_d - tr.x, axis=1)
    ci = contact_interval(tr)
    out = {'law': p['law'], 'duration_s': float(tr.t[-1] - tr.t[0])}
    t1, t2, t3 = scene.ball.t_contact_phase
    if ci is None:
        out['contact'] = None
        return out
    c0, c1 = ci
    inc = (tr.t >= c0) & (tr.t <= c1)
    hold_end = (tr.t > t2 - 1.0) & (tr.t <= t2)
    # the push constant (the hold, its first 0.5 s left out) and changing (approach and
    # retreat while in contact)
    hold = (tr.t > t1 + 0.5) & (tr.t <= t2)
    ramp = inc & ((tr.t <= t1) | (tr.t > t2))
    hf = high_frequency(x_d - tr.x)
    after = tr.t > c1
    tail = tr.t > tr.t[-1] - 1.0
    ext_peak = float(np.linalg.norm(tr.tau_ext, axis=1).max())

    def mm(x, mask, how):
        # A window the run does not reach (a shortened run) gives None, never NaN.
        if not mask.any():
            return None
        v = x[mask]
        return 1e3 * float(v.max() if how == 'max' else v.mean() if how == 'mean' else np.sqrt(np.mean(v ** 2)))

    out.update({
        'contact': [c0, c1],
        'hold': [t1, t2],
        'task_error_peak_mm': mm(err, inc, 'max'),
        'task_error_rms_mm': mm(err, inc, 'rms'),
        'task_error_end_of_hold_mm': mm(err, hold_end, 'mean'),
        'task_error_after_release_max_mm': mm(err, after, 'max'),
        'task_error_final_mm': mm(err, tail, 'mean'),
        'task_error_hold_rms_mm': mm(err, hold, 'rms'),
        'task_error_changing_rms_mm': mm(err, ramp, 'rms'),
        'task_error_hf_hold_rms_mm': mm(hf, hold, 'rms'),
        'task_error_hf_changing_rms_mm': mm(hf, ramp, 'rms'),
        'tau_ext_hold_Nm': np.round(tr.tau_ext[hold_end].mean(axis=0), 3).tolist() if hold_end.any() else None,
        'tau_ext_peak_norm_Nm': ext_peak,
        'joint_deflection_max_deg': np.degrees(np.abs(tr.q[inc] - q_d).max(axis=0)).round(3).tolist(),
        'joint_offset_final_deg': np.degrees(np.abs(tr.q[tail] - q_d).mean(axis=0)).round(3).tolist(),
        'joint_offset_final_max_deg': float(np.degrees(np.abs(tr.q[tail] - q_d).mean(axis=0)).max()),
        'friction_dead_band_deg': dead_band_deg(scene, p),
        'dead_band_margin_final': dead_band_margin(scene, p, tr.q[tail].mean(axis=0)),
    })
    if tr.r is not None:
        filt = first_order(tr.tau_ext, tr.t, k_i)
        dev = np.linalg.norm(tr.r - filt, axis=1)
        out['residual_vs_filtered_max_rel'] = float(dev.max() / ext_peak)
        # What the observer sees besides τ_ext: the arm's own friction (and the
        # discretisation), over the whole run and during contact.
        out['residual_non_external_rms_Nm'] = float(np.sqrt(np.mean(dev ** 2)))
        out['residual_non_external_max_Nm'] = float(dev.max())
    if tr.tau_hat is not None:
        out['tau_hat_final_Nm'] = np.round(tr.tau_hat[-1], 4).tolist()
    return out


def dead_band_deg(scene, p: dict) -> list:
    """Per joint, the Coulomb friction c_i over the null-space stiffness K_d,i [deg]:
    where friction can hold a joint against the pull back to q_d (0 without friction)."""
    n = len(p['q_d'])
    c = scene.friction_arrays(n)[1]
    kd = np.asarray(p['K_d'], dtype=float) * np.ones(n)
    return np.degrees(c / kd).round(3).tolist()


def dead_band_margin(scene, p: dict, q: np.ndarray) -> float:
    """How much of the Coulomb friction holding the arm at rest in q the null-space
    pull back to q_d needs: the least t such that K_d (q_d − q) = τ_f + Jᵀ λ with
    |τ_f,i| ≤ t c_i (Jᵀ λ any task-space torque: the task loop, and in Cases II–III
    the estimate, supply it). t ≤ 1: q is inside the friction dead band around q_d
    (the joints are coupled by the held tool, so c_i/K_d per joint is not the band).
    A small linear programme (scipy)."""
    from scipy.optimize import linprog

    from robot_impedance.model.dynamics import Dynamics
    from robot_impedance.model.robots import load_robot
    desc = load_robot(scene.robot)
    dyn = Dynamics(desc)
    q = np.asarray(q, dtype=float)
    n = len(q)
    dyn.update(q, np.zeros(n))
    _, J, _ = dyn.position_task_terms(p.get('tool_frame', desc.tool_frame))
    f = np.asarray(p['K_d'], dtype=float) * (np.asarray(p['q_d']) - q)
    c = scene.friction_arrays(n)[1]
    if not np.all(c > 0):
        return float('inf') if np.abs(f).max() > 1e-12 else 0.0
    # variables (λ (3), t): minimise t, −t c ≤ f − Jᵀ λ ≤ t c
    A = np.block([[-J.T, -c[:, None]], [J.T, -c[:, None]]])
    b = np.concatenate((-f, f))
    res = linprog(np.r_[np.zeros(3), 1.0], A_ub=A, b_ub=b, bounds=[(None, None)] * 3 + [(0, None)])
    return float(res.x[-1]) if res.success else float('inf')


# ---------------------------------------------------------------- figures
def figure(tr: Trace, p: dict, title: str, path: Path, estimate=None, est_label='estimate') -> None:
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt
    fig, ax = plt.subplots(3, 1, figsize=(9, 10), sharex=True)
    err = (np.asarray(p['x_d']) - tr.x) * 1e3
    for i, lab in enumerate('xyz'):
        ax[0].plot(tr.t, err[:, i], label=f'$\\tilde{{x}}_{lab}$')
    ax[0].set_ylabel('task error [mm]')
    ax[0].legend(loc='upper right', ncol=3)
    colors = plt.rcParams['axes.prop_cycle'].by_key()['color']
    for j in range(tr.tau_ext.shape[1]):
        c = colors[j % len(colors)]
        ax[1].plot(tr.t, tr.tau_ext[:, j], color=c, lw=1.0, label=f'true τ{j + 1}')
        if estimate is not None:
            ax[1].plot(tr.t, estimate[:, j], color=c, lw=1.0, ls='--')
    ax[1].set_ylabel('external torque [Nm]\n(solid: true, dashed: ' + est_label + ')')
    ax[1].legend(loc='upper right', ncol=4, fontsize=7)
    ax[2].plot(tr.t, np.degrees(tr.q))
    ax[2].set_ylabel('joint positions [deg]')
    ax[2].set_xlabel('t [s]')
    ci = contact_interval(tr)
    if ci is not None:
        for a in ax:
            a.axvline(ci[0], color='k', lw=0.8)
            a.axvline(ci[1], color='k', lw=0.8)
    fig.suptitle(title)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)


# ---------------------------------------------------------------- ROS runs
def ros_trace(bag: Path, joint_names) -> dict:
    """Joint states (deduplicated by stamp: lockstep re-sends keep the last) of a
    recorded run, as arrays keyed by stamp; messages with other joint names than
    ``joint_names`` (another robot's) are refused and counted (``refused``)."""
    from robot_impedance.io.bag import joint_state_series, read_bag
    data = read_bag(bag, topics=['/joint_states'])
    js = joint_state_series(data['/joint_states'], names=joint_names)
    _, last = np.unique(js.stamp_ns[::-1], return_index=True)
    keep = len(js.stamp_ns) - 1 - last
    order = np.argsort(js.stamp_ns[keep])
    keep = keep[order]
    return {'stamp_ns': js.stamp_ns[keep], 'q': js.position[keep], 'refused': int(js.refused)}


def compare(ros: dict, tr: Trace) -> dict:
    t_ns = np.round(tr.t * 1e9).astype(np.int64)
    common, i_ros, i_tr = np.intersect1d(ros['stamp_ns'], t_ns, return_indices=True)
    diff = np.abs(ros['q'][i_ros] - tr.q[i_tr]) if common.size else np.array([np.inf])
    return {'states_ros': int(len(ros['stamp_ns'])), 'states_inprocess': int(len(t_ns)),
            'joint_states_refused': int(ros.get('refused', 0)),
            'states_compared': int(common.size), 'max_joint_difference_rad': float(diff.max())}


# ---------------------------------------------------------------- command
def _table(results: dict) -> str:
    rows = [
        ('task error peak over contact [mm]', 'task_error_peak_mm'),
        ('task error RMS over contact [mm]', 'task_error_rms_mm'),
        ('task error, last 1 s of the hold [mm]', 'task_error_end_of_hold_mm'),
        ('task error, last 1 s of the run [mm]', 'task_error_final_mm'),
        ('task error RMS, push constant (hold) [mm]', 'task_error_hold_rms_mm'),
        ('task error RMS, push changing (approach, retreat) [mm]', 'task_error_changing_rms_mm'),
        ('oscillating part RMS, push constant [mm]', 'task_error_hf_hold_rms_mm'),
        ('oscillating part RMS, push changing [mm]', 'task_error_hf_changing_rms_mm'),
        ('peak ‖τ_ext‖ [Nm]', 'tau_ext_peak_norm_Nm'),
        ('largest final joint offset from q_d [deg]', 'joint_offset_final_max_deg'),
        ('max ‖r − filtered τ_ext‖ / peak ‖τ_ext‖', 'residual_vs_filtered_max_rel'),
    ]
    cols = list(results)
    lines = ['| metric | ' + ' | '.join(cols) + ' |', '|---|' + '---|' * len(cols)]
    for label, key in rows:
        cells = []
        for c in cols:
            v = results[c].get(key)
            cells.append('—' if v is None else f'{v:.4g}')
        lines.append(f'| {label} | ' + ' | '.join(cells) + ' |')
    return '\n'.join(lines)


def _ratio(a: float, b: float) -> float:
    return a / b if b > 0 else float('inf')


def claim_row(paper: str, claim: str, paper_value: str, ours, ok: bool | None, unit: str = '',
              note: str = '', judged: bool = True) -> dict:
    """One row of a claims table: the paper's claim and its figure or number, ours, and
    the verdict (``reproduced`` / ``not reproduced``; ``not measured`` when ``ok`` is
    None: the run did not reach it; ``compared`` for a number set beside the paper's
    without a verdict, ``judged`` False). The seed-2 experiment and the main job's
    summary page use the same rows."""
    if isinstance(ours, float) and not np.isfinite(ours):
        ours, ok = None, None      # the run did not reach what it measures
    if isinstance(ours, float):
        ours = f'{ours:.3g}{" " + unit if unit else ""}'
    elif ours is None:
        ours = '—'
    if not judged:
        verdict = 'compared' if ours != '—' else 'not measured'
    else:
        verdict = 'not measured' if ok is None else ('reproduced' if ok else 'not reproduced')
    return {'paper': paper, 'claim': claim, 'paper_value': paper_value, 'ours': str(ours), 'verdict': verdict,
            'note': note}


def claims_markdown(rows: list) -> list:
    """The claims table as markdown lines, one row per claim (the experiment reports,
    docs/SEED1.md and the main job's summary page show the same rows)."""
    esc = lambda x: str(x).replace('|', '\\|')   # noqa: E731
    lines = ['| paper | claim | in the paper | ours | verdict | reading |', '|---|---|---|---|---|---|']
    for r in rows:
        v = r['verdict'] if r['verdict'] != 'not reproduced' else '**not reproduced**'
        lines.append(f"| {esc(r['paper'])} | {esc(r['claim'])} | {esc(r['paper_value'])} | {esc(r['ours'])} | {v} | "
                     f"{esc(r.get('note', ''))} |")
    return lines


PAPER = 'Ficuciello et al. §2.4'


CLAIMS = [
    ('Case II task errors more than three times lower than Case I', 'Figs. 2, 3'),
    ('Case II: constant push (hold), the task error converges to zero', 'Fig. 3'),
    ('Case II: task error goes to zero after contact (friction compensated)', 'Fig. 3'),
    ('Case I: task error small but non-null after contact, due to joint friction', 'Fig. 2'),
    ('Case III: works very well while the push is constant', 'Fig. 4'),
    ('Case III: high-frequency oscillations of the task error while the push changes', 'Fig. 4'),
    ('Momentum residual r = τ_ext through K_I/(s + K_I) (eq. 9)', 'Fig. 4 (r against sensors)'),
    ('As soon as the contact is lost, the robot comes back to its desired configuration', 'Fig. 2'),
    ('The push loads the arm (external torques on several joints, Case I errors of mm)', 'Fig. 2'),
]


def _oscillation(cs: dict) -> tuple[str, bool]:
    """Case III's "high-frequency oscillations while the push changes" on one scene's
    cases: (ours, verdict). The oscillating part (x̃ − its 50 ms mean) while the push
    changes against the hold and against Case I's while the push changes."""
    I, III = cs['I'], cs['III']
    h_ch, h_hold, h_I = (III['task_error_hf_changing_rms_mm'], III['task_error_hf_hold_rms_mm'],
                         I['task_error_hf_changing_rms_mm'])
    return (f"oscillating part (x̃ − its 50 ms mean) RMS: {h_ch:.2g} mm changing vs {h_hold:.2g} mm "
            f"constant; Case I {h_I:.2g} mm changing", bool(h_ch > 3 * h_hold and h_ch > 1.5 * h_I))


def claims(results: dict) -> list[dict]:
    """The seed's §2.4 claims against a run's results (``results.json`` of
    :func:`run`, as a dict): one :func:`claim_row` each (the claim, the paper's figure,
    ours, the verdict; the note names the reading the verdict rests on). A run that did
    not reach the release of every case (a shortened run) gives its claims as not
    measured."""
    cs = results.get('cases', {})
    if not cs or any(c.get('task_error_after_release_max_mm') is None for c in cs.values()) \
            or 'II_vs_I_peak_ratio' not in results.get('checks', {}):
        rows = [claim_row(PAPER, c, f, None, None, note='the run ended before the contact was released')
                for c, f in CLAIMS]
        d = results.get('checks', {}).get('ros_vs_inprocess_max_joint_difference_rad')
        if d is not None:
            rows.append(claim_row('(ours)', 'through ROS and in process give the same numbers', '—',
                                  f'largest joint difference {d:g} rad',
                                  d == 0.0, note='lockstep, every node a process'))
        return rows
    cs, ck = results['cases'], results['checks']
    I, II, III = cs['I'], cs['II'], cs['III']
    cont = results.get('case_II_continuous')
    ok = bool
    rows = []
    pk, rms = ck['II_vs_I_peak_ratio'], ck['II_vs_I_rms_ratio']
    ours = f'I/II = {pk:.2f} (peak), {rms:.2f} (RMS)'
    if cont:
        ours += (f"; continuous reading: {_ratio(I['task_error_peak_mm'], cont['task_error_peak_mm']):.2f}, "
                 f"{_ratio(I['task_error_rms_mm'], cont['task_error_rms_mm']):.2f}")
    rows.append(('Case II task errors more than three times lower than Case I', 'Figs. 2, 3', ours,
                 ok(pk >= 3 and rms >= 3), 'eq. (6) per control sample (Γ_f = 0.125 per 2 ms sample)'))
    rows.append(('Case II: constant push (hold), the task error converges to zero', 'Fig. 3',
                 f"{II['task_error_end_of_hold_mm']:.4f} mm in the last 1 s of the hold "
                 f"(Case I {I['task_error_end_of_hold_mm']:.3f} mm)",
                 ok(II['task_error_end_of_hold_mm'] < 0.01 * I['task_error_end_of_hold_mm']),
                 'eq. (6) per sample; "zero" read as < 1 % of Case I'))
    rows.append(('Case II: task error goes to zero after contact (friction compensated)', 'Fig. 3',
                 f"{II['task_error_final_mm']:.4f} mm in the last 1 s (Case I {I['task_error_final_mm']:.3f} mm)",
                 ok(II['task_error_final_mm'] < 0.1 * I['task_error_final_mm']),
                 'joint friction in the simulated arm only; "zero" read as < 10 % of Case I'))
    rows.append(('Case I: task error small but non-null after contact, due to joint friction', 'Fig. 2',
                 f"{I['task_error_final_mm']:.3f} mm with friction, "
                 f"{I['friction_off']['task_error_final_mm']:.2g} mm without",
                 ok(I['task_error_final_mm'] > 10 * I['friction_off']['task_error_final_mm']),
                 'friction model of the scene (viscous + Coulomb)'))
    best = min(cs, key=lambda c: cs[c]['task_error_hold_rms_mm'])
    rows.append(('Case III: works very well while the push is constant', 'Fig. 4',
                 f"hold RMS: III {III['task_error_hold_rms_mm']:.4f}, II {II['task_error_hold_rms_mm']:.4f}, "
                 f"I {I['task_error_hold_rms_mm']:.3f} mm", ok(best == 'III'),
                 'hold from 0.5 s after the mover stops; "very well" read as lowest of the three'))
    rows.append(('Case III: high-frequency oscillations of the task error while the push changes', 'Fig. 4',
                 *_oscillation(cs), 'rigid arm (lwr4_ball); approach and retreat in contact vs the hold; read as '
                 '> 3× the hold and > 1.5× Case I\'s'))
    real = results.get('real_loop') or {}
    if set(real) == set(CASES):
        rows.append(('Case III: high-frequency oscillations of the task error while the push changes', 'Fig. 4',
                     *_oscillation(real), REAL_LOOP_READING))
        rI, rII = real['I'], real['II']
        pk_r, rms_r = (_ratio(rI['task_error_peak_mm'], rII['task_error_peak_mm']),
                       _ratio(rI['task_error_rms_mm'], rII['task_error_rms_mm']))
        rows.append(('(ours) on the real-loop scene Cases I and II keep their claims', 'Figs. 2, 3',
                     f"I/II = {pk_r:.2f} (peak), {rms_r:.2f} (RMS); Case II {rII['task_error_end_of_hold_mm']:.4f} mm "
                     f"at the end of the hold (I {rI['task_error_end_of_hold_mm']:.3f}), "
                     f"{rII['task_error_final_mm']:.4f} mm after release (I {rI['task_error_final_mm']:.3f})",
                     ok(pk_r >= 3 and rms_r >= 3
                        and rII['task_error_end_of_hold_mm'] < 0.01 * rI['task_error_end_of_hold_mm']
                        and rII['task_error_final_mm'] < 0.1 * rI['task_error_final_mm']),
                     'lwr4_ball with elastic joints and a 30 Hz torque loop; the readings of the rows above'))
    rows.append(('Momentum residual r = τ_ext through K_I/(s + K_I) (eq. 9)', 'Fig. 4 (r against sensors)',
                 f"max ‖r − filtered τ_ext‖ = "
                 f"{100 * ck['III_residual_vs_filtered_friction_off']:.2f} % of the peak "
                 f"(friction off); {ck['III_residual_non_external_friction_on_rms_Nm']:.2f} Nm RMS with friction "
                 f"(the arm's own friction)", ok(ck['III_residual_vs_filtered_friction_off'] < 0.01),
                 'K_I = 8, the observer\'s own discretisation; friction off for the check'))
    worst = max(r['dead_band_margin_final'] for r in cs.values())
    rows.append(('As soon as the contact is lost, the robot comes back to its desired configuration', 'Fig. 2',
                 f"largest final offset {ck['joint_offset_friction_on_max_deg']:.2f}° with friction, where the "
                 f"null-space pull back needs at most {worst:.2f} of the Coulomb friction; "
                 f"{ck['joint_offset_friction_off_max_deg']:.3f}° without friction",
                 ok(worst <= 1.0 and ck['joint_offset_friction_off_max_deg'] < 0.1),
                 'back within the friction dead band: K_d q̃ = τ_f + Jᵀ λ with |τ_f,i| ≤ c_i'))
    loaded = [j + 1 for j, v in enumerate(I['tau_ext_hold_Nm']) if abs(v) > 0.1 * max(map(abs, I['tau_ext_hold_Nm']))]
    rows.append(('The push loads the arm (external torques on several joints, Case I errors of mm)', 'Fig. 2',
                 f"τ_ext in the hold {I['tau_ext_hold_Nm'][:4]} Nm (joints {loaded}); Case I peak "
                 f"{I['task_error_peak_mm']:.2f} mm", ok(len(loaded) >= 3 and I['task_error_peak_mm'] >= 1.0),
                 'ball on link 4 0.15 m past A4, half across and half in the arm\'s plane (lwr4_ball)'))
    if 'ros_vs_inprocess_max_joint_difference_rad' in ck:
        d = ck['ros_vs_inprocess_max_joint_difference_rad']
        rows.append(('(ours) through ROS and in process give the same numbers', '—',
                     f'largest joint difference {d:g} rad', ok(d == 0.0), 'lockstep, every node a process'))
    return [claim_row(PAPER, claim, fig, ours, verdict, note=reading) for claim, fig, ours, verdict, reading in rows]


DOC = Path(__file__).resolve().parents[2] / 'docs' / 'SEED1.md'
MARK = ('<!-- seed1 claims: begin (written by python -m robot_impedance.experiments.seed1 --write-docs) -->',
        '<!-- seed1 claims: end -->')


def write_docs(block: str, path: Path = DOC) -> None:
    """Replace what stands between the markers of docs/SEED1.md with ``block``
    (markdown: the claims table and the measured tables)."""
    text = path.read_text()
    a, b = text.index(MARK[0]) + len(MARK[0]), text.index(MARK[1])
    path.write_text(text[:a] + '\n\n' + block.strip() + '\n\n' + text[b:])


def _add_args(ap) -> None:
    ap.add_argument('--write-docs', action='store_true', help="write the claims table into docs/SEED1.md")
    ap.add_argument('--duration', type=float, help='simulated seconds per run (default the scene\'s)')


_SHORT = ('task_error_peak_mm', 'task_error_rms_mm', 'task_error_end_of_hold_mm', 'task_error_final_mm')


def run(out: Path, *, ros: bool = True, domain_id: int | None = None, duration: float | None = None,
        write_docs_block: bool = False, variants: bool = True, real_loop: bool = True, say=print) -> dict:
    """The experiment: per case the in-process loop (friction on and off) and, with
    ``ros``, the scenario through ROS (on ``domain_id``) compared with it; Case II under
    the continuous reading of eq. (6); with ``real_loop``, the three cases on the
    real loop (lwr4_ball with the options REAL_LOOP) and, with ``variants``, on the
    variant scene lwr4_ball_lateral (both in process). ``duration``: simulated seconds
    instead of the scene's (a shortened run). Writes figures, report.md and
    results.json into ``out`` (and, with ``write_docs_block``, the claims block of
    docs/SEED1.md); returns the results, what :func:`claims` reads."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    over = {} if duration is None else {'duration': float(duration)}
    results, checks = {}, {}
    labels = {'I': 'Case I: null-space impedance, no observer (eqs. 2–3)',
              'II': 'Case II: task-error based observer (eqs. 5–6)',
              'III': 'Case III: momentum-based observer (eqs. 8, 10)'}
    for case in CASES:
        sc = _scenario(CASES[case])
        scene = _scene(sc, **over)
        say(f'seed1 case {case}: in process (friction on, off)')
        tr, p = run_inprocess(case, **over)
        m = metrics(tr, p, scene)
        est, lab = (tr.tau_hat, 'τ̂ of eq. (6)') if case == 'II' else (tr.r, 'momentum residual r')
        figure(tr, p, labels[case] + ' — friction on', out / f'case{case}.png', est, lab)
        tr_nf, _ = run_inprocess(case, friction={}, **over)
        m_nf = metrics(tr_nf, p, _scene(sc, friction={}, **over))
        figure(tr_nf, p, labels[case] + ' — friction off', out / f'case{case}_no_friction.png',
               tr_nf.tau_hat if case == 'II' else tr_nf.r, lab)
        m['friction_off'] = m_nf
        if ros:
            from robot_impedance.experiments import scenario as runner
            say(f'seed1 case {case}: through ROS')
            s = runner.run(CASES[case], out=out / f'case{case}_ros', domain_id=domain_id, report=False,
                           duration=duration)
            m['ros'] = compare(ros_trace(out / f'case{case}_ros' / 'bag', tr.joint_names), tr)
            m['ros']['ok'] = s['ok']
        results[case] = m
        say(f'case {case}: ' + json.dumps({k: m.get(k) for k in _SHORT}))
    # Case II under the other reading of eq. (6): Γ_f a continuous-time gain (explicit Euler).
    tr_c, p_c = run_inprocess('II', {'observer_discretization': 'continuous'}, **over)
    m_c = metrics(tr_c, p_c, _scene(_scenario(CASES['II']), **over))
    figure(tr_c, p_c, labels['II'] + ' — continuous reading of eq. (6)', out / 'caseII_continuous.png',
           tr_c.tau_hat, 'τ̂ of eq. (6)')
    # The variant scene (the lateral push on link 3), in process.
    lateral = {}
    for case in (CASES if variants else ()):
        tr_v, p_v = run_inprocess(case, scene='lwr4_ball_lateral', **over)
        lateral[case] = metrics(tr_v, p_v, load_scene('lwr4_ball_lateral', **over))
    # The real loop's reading of Case III's oscillations (the same ball on an arm with
    # the real loop's limits), in process.
    real = {}
    for case in (CASES if real_loop else ()):
        say(f'seed1 case {case}: in process on the real loop {REAL_LOOP}')
        tr_v, p_v = run_inprocess(case, **REAL_LOOP, **over)
        real[case] = metrics(tr_v, p_v, _scene(_scenario(CASES[case]), **REAL_LOOP, **over))
        est, lab = (tr_v.tau_hat, 'τ̂ of eq. (6)') if case == 'II' else (tr_v.r, 'momentum residual r')
        figure(tr_v, p_v, labels[case] + ' — real loop (elastic joints, 30 Hz torque loop)',
               out / f'case{case}_real_loop.png', est, lab)
    I, II, III = results['I'], results['II'], results['III']
    if all(r.get('contact') is not None for r in results.values()):
        checks['II_vs_I_peak_ratio'] = I['task_error_peak_mm'] / II['task_error_peak_mm']
        checks['II_vs_I_rms_ratio'] = I['task_error_rms_mm'] / II['task_error_rms_mm']
        checks['I_residual_error_after_release_mm'] = I['task_error_final_mm']
        checks['III_residual_vs_filtered_friction_off'] = III['friction_off'].get('residual_vs_filtered_max_rel')
        checks['III_residual_non_external_friction_on_rms_Nm'] = III.get('residual_non_external_rms_Nm')
        checks['joint_offset_friction_off_max_deg'] = max(
            r['friction_off']['joint_offset_final_max_deg'] for r in results.values())
        checks['joint_offset_friction_on_max_deg'] = max(r['joint_offset_final_max_deg'] for r in results.values())
    if ros:
        checks['ros_vs_inprocess_max_joint_difference_rad'] = max(
            r['ros']['max_joint_difference_rad'] for r in results.values())
        checks['ros_runs_ok'] = all(r['ros']['ok'] for r in results.values())
        checks['joint_states_refused'] = sum(r['ros']['joint_states_refused'] for r in results.values())
    doc = {'cases': results, 'checks': checks, 'case_II_continuous': m_c, 'lateral': lateral, 'real_loop': real}
    try:
        rows = claims(doc)
    except (KeyError, TypeError):
        rows = []      # a shortened run that did not reach the contact's phases
    table = _table({f'Case {k}': v for k, v in results.items()} | {'Case II (continuous)': m_c})
    table_nf = _table({f'Case {k}': v['friction_off'] for k, v in results.items()})
    block = (['### Claims', ''] + claims_markdown(rows)
             + ['', '### Friction on (the scenario; Case II under both readings of eq. 6)', '', table, '',
                '### Friction off (in process)', '', table_nf])
    if real:
        block += ['', '### The real loop: lwr4_ball with elastic joints and a 30 Hz torque loop (friction on, '
                  'in process)', '',
                  _table({f'Case {k}': v for k, v in real.items()})]
    if lateral:
        block += ['', '### Variant scene lwr4_ball_lateral (friction on, in process)', '',
                  _table({f'Case {k}': v for k, v in lateral.items()})]
    md = ['# Seed 1, §2.4: elastic ball on the LWR4', ''] + block + ['', '### Checks', '']
    md += [f'- {k}: {v:.4g}' if isinstance(v, float) else f'- {k}: {v}' for k, v in checks.items()]
    figs = sorted(x.name for x in out.glob('*.png'))
    md += ['', 'Figures: ' + ', '.join(figs)]
    (out / 'report.md').write_text('\n'.join(md) + '\n')
    doc['figures'] = [str(out / f) for f in figs]
    (out / 'results.json').write_text(json.dumps(doc, indent=2, default=_jsonable))
    if write_docs_block:
        write_docs('\n'.join(block))
    return doc


def _jsonable(o):
    if isinstance(o, np.generic):
        return o.item()
    if isinstance(o, np.ndarray):
        return o.tolist()
    return str(o)


def main(argv=None) -> int:
    a, out = experiment_cli('seed1', __doc__, argv, _add_args)
    res = run(out, ros=not a.no_ros, domain_id=a.domain_id, duration=a.duration, write_docs_block=a.write_docs)
    print((out / 'report.md').read_text())
    print(f'\nwritten to {out}')
    return 0 if res['checks'].get('ros_runs_ok', True) else 1


if __name__ == '__main__':
    sys.exit(main())

"""Seed 2's analysis and report: the metrics of a run (like the seed's Table I), a run's
trace read back from its bag, the figures (like Figs. 3 and 4), the checks of the issue
and the claims beside the seed's (robot_impedance.experiments.seed2 runs the experiments).
"""
from __future__ import annotations

from pathlib import Path

import numpy as np

__all__ = ['metrics', 'ros_trace', 'pose_errors_from_bag', 'figures', 'checks', 'report_section', 'claims', 'PAPER',
           'PAPER_NAME', 'LABELS']

# The seed's Table I and Fig. 3 (the paper's experiment, NS + QP).
PAPER_NAME = 'Salt Ducaju et al.'
PAPER = {'D_min_m': 0.25, 'TTC_s': 0.37, 'constraint_active_from_s': 1.18, 'feasible_while_active_s': 2.7}
LABELS = {'no_ns': 'No NS', 'ns': 'NS, no QP', 'ns_qp': 'NS + QP'}


def metrics(tr: dict) -> dict:
    t, h = tr['t'], tr['h_min']
    i = int(np.nanargmin(h))
    d = tr['distance']
    # Time to collision at the highest-risk instant: the distance over its closing
    # speed (−d(D)/dt, central difference), for a constant relative velocity.
    dd = np.gradient(d, t)
    closing = -dd[i]
    ttc = float(d[i] / closing) if closing > 1e-9 else float('inf')
    act = tr['active']
    interval = [float(t[act][0]), float(t[act][-1])] if act.any() else None
    st = tr.get('status')
    ok = (st == 'solved') if st is not None else ~tr['shutdown']
    # The longest stretch of ticks with the constraint active and the QP solved (feasible).
    best = run = 0
    for a_, o_ in zip(act, ok):
        run = run + 1 if (a_ and o_) else 0
        best = max(best, run)
    dt = float(np.median(np.diff(t))) if len(t) > 1 else 0.0
    qn = np.linalg.norm(tr['q'] - tr['q_mid'], axis=1)
    return {
        'h_min_min': float(np.nanmin(h)), 'time_of_highest_risk_s': float(t[i]), 'D_min_m': float(d[i]),
        'TTC_s': ttc, 'closing_speed_mps': float(closing), 'constraint_active_interval_s': interval,
        'active_ticks': int(act.sum()), 'feasible_while_active_s': best * dt,
        'relaxed_ticks': int(np.sum(st == 'relaxed')) if st is not None else 0,
        'k_total_min': float(np.nanmin(tr['k_n'])), 'd_total_min': float(np.nanmin(tr['d_n'])),
        'k_total_max': float(np.nanmax(tr['k_n'])), 'd_total_max': float(np.nanmax(tr['d_n'])),
        'tank_min_J': float(np.nanmin(tr['tank'])), 'shutdown': bool(np.any(tr['shutdown'])),
        'q_minus_qmid_final': float(qn[-1]), 'q_minus_qmid_at_3s': float(qn[min(np.searchsorted(t, 3.0), len(t) - 1)]),
        'pos_error_max_mm': 1e3 * float(np.linalg.norm(tr['e'][:, :3], axis=1).max()),
        'qp_solve_median_us': float(np.nanmedian(tr['solve_us'])),
        'qp_solve_p99_us': float(np.nanpercentile(tr['solve_us'], 99)),
    }


def ros_trace(bag: Path, q_names) -> dict:
    """The same fields from a recorded run, one row per simulator state (by stamp;
    re-sent states counted once). scbf/state carries the supervisor's named values;
    a state it did not answer (before the first head pose) has NaN there. Messages
    whose joint names are not ``q_names`` (another robot's) or not the supervisor's
    fields are refused, counted in ``refused``."""
    from robot_impedance.io.bag import joint_state_series, read_bag
    from robot_impedance.safety.supervisor_core import STATE_FIELDS
    data = read_bag(bag, topics=['/joint_states', '/scbf/state'])
    js = joint_state_series(data['/joint_states'], names=q_names)
    ss = joint_state_series(data['/scbf/state'], names=STATE_FIELDS)
    stamps, first = np.unique(js.stamp_ns, return_index=True)
    row = {int(st): k for k, st in enumerate(ss.stamp_ns)}   # the last record per stamp wins
    cols = np.full((len(stamps), len(STATE_FIELDS)), np.nan)
    for i, st in enumerate(stamps):
        k = row.get(int(st))
        if k is not None:
            cols[i] = ss.position[k]
    col = {f: cols[:, k] for k, f in enumerate(STATE_FIELDS)}
    return {'t': stamps * 1e-9, 'q': js.position[first], 'h_min': col['h_min'], 'distance': col['distance_min'],
            'k_n': col['k_n'], 'd_n': col['d_n'], 'tank': col['tank_energy'],
            'active': np.nan_to_num(col['constraint_active']) > 0.5, 'solve_us': col['solve_time_us'],
            'shutdown': np.nan_to_num(col['shutdown']) > 0.5, 'refused': int(js.refused + ss.refused)}


def pose_errors_from_bag(bag: Path, cp: dict) -> dict:
    """Task error of a recorded run: ee_pose against the controller's reference, sampled
    at the controller's task time (with speed_scaling: ssm.ScaleFollower over the
    recorded scbf/speed_scale, as the controller ran it; else the stamp time)."""
    from robot_impedance.io.bag import read_bag
    from robot_impedance.control.laws_seed2 import PoseTrajectory
    from robot_impedance.io.msgconv import matrix_from_quat
    from robot_impedance.control.desired_configuration import _log3
    from robot_impedance.safety.ssm import ScaleFollower
    traj = PoseTrajectory(cp['pose_waypoints'])
    topics = ['/ee_pose'] + (['/scbf/speed_scale'] if cp.get('speed_scaling') else [])
    data = read_bag(bag, topics=topics)
    scales = {}
    for _, m in data.get('/scbf/speed_scale', []):
        scales.setdefault(m.header.stamp.sec * 1_000_000_000 + m.header.stamp.nanosec, (m.vector.x, m.vector.y == 1.0))
    fol = ScaleFollower(int(round(cp['nominal_period'] * 1e9)), int(round(cp['max_stamp_gap'] * 1e9)))
    poses = {}
    for _, m in data['/ee_pose']:
        poses.setdefault(m.header.stamp.sec * 1_000_000_000 + m.header.stamp.nanosec, m)
    out = {}
    for s in sorted(poses):
        m = poses[s]
        t = fol.advance(s, *scales.get(s, (0.0, True)))[0] if cp.get('speed_scaling') else s * 1e-9
        p = np.array([m.pose.position.x, m.pose.position.y, m.pose.position.z])
        o = m.pose.orientation
        R = matrix_from_quat([o.x, o.y, o.z, o.w])
        p_D, R_D, _, _ = traj.sample(t)
        out[s] = np.concatenate((p_D - p, _log3(R_D @ R.T)))
    return out


def figures(traces: dict, path: Path, title: str) -> None:
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt
    qp = traces['ns_qp']
    fig, ax = plt.subplots(3, 1, figsize=(8, 8), sharex=True)
    act = qp['active']
    for a in ax:
        if act.any():
            a.fill_between(qp['t'], 0, 1, where=act, color='gold', alpha=0.35, transform=a.get_xaxis_transform(),
                           label='constraint (34) active')
    ax[0].plot(qp['t'], qp['h_min'], label='$h_{min}$ (NS + QP)')
    ax[0].plot(traces['ns']['t'], traces['ns']['h_min'], '--', label='$h_{min}$ (NS, no QP)')
    ax[0].axhline(0, color='k', lw=0.8)
    ax[0].set_ylabel('$h_{min}$ [m/s]')
    ax[0].legend(loc='upper right', fontsize=8)
    ax[1].plot(qp['t'], qp['k_n'])
    ax[1].set_ylabel('$k_n + \\Delta k_n$ [Nm/rad]')
    ax[2].plot(qp['t'], qp['d_n'])
    ax[2].set_ylabel('$d_n + \\Delta d_n$ [Nm s/rad]')
    ax[2].set_xlabel('t [s]')
    fig.suptitle(title + ' — like Fig. 3')
    fig.tight_layout()
    fig.savefig(path / 'fig3_barrier_and_gains.png', dpi=110)
    plt.close(fig)
    fig, ax = plt.subplots(figsize=(8, 4))
    for v, tr in traces.items():
        ax.plot(tr['t'], np.linalg.norm(tr['q'] - tr['q_mid'], axis=1), label=LABELS[v])
    ax.set_ylabel('$||q - q_{mid}||$ [rad]')
    ax.set_xlabel('t [s]')
    ax.legend()
    fig.suptitle(title + ' — like Fig. 4')
    fig.tight_layout()
    fig.savefig(path / 'fig4_q_minus_qmid.png', dpi=110)
    plt.close(fig)


def checks(traces: dict, delta: float) -> dict:
    qp, ns = traces['ns_qp'], traces['ns']
    n = min(len(qp['t']), len(ns['t']))
    out = {
        'h_min_with_qp_min': float(np.nanmin(qp['h_min'])),
        'h_min_with_qp_nonnegative_every_tick': bool(np.all(qp['h_min'][np.isfinite(qp['h_min'])] >= 0)),
        'ticks_without_supervisor_answer': int(np.sum(~np.isfinite(qp['h_min']))),
        'h_min_without_qp_min': float(np.nanmin(ns['h_min'])),
        'h_min_without_qp_goes_negative': bool(np.nanmin(ns['h_min']) < 0),
        'tank_min_J': float(np.nanmin(qp['tank'])), 'tank_never_below_delta': bool(np.nanmin(qp['tank']) >= delta),
        'gains_positive_always': bool(np.nanmin(qp['k_n']) > 0 and np.nanmin(qp['d_n']) > 0),
        'qp_solve_median_us': float(np.nanmedian(qp['solve_us'])),
        'qp_solve_p99_us': float(np.nanpercentile(qp['solve_us'], 99)),
    }
    if 'e' in qp and 'e' in ns:
        if not np.allclose(qp['t'][:n], ns['t'][:n]):
            raise ValueError('the runs compared tick by tick do not share their state times')
        de = qp['e'][:n] - ns['e'][:n]
        out['pose_error_difference_max_mm'] = 1e3 * float(np.nanmax(np.linalg.norm(de[:, :3], axis=1)))
        out['pose_error_difference_max_rad'] = float(np.nanmax(np.linalg.norm(de[:, 3:], axis=1)))
    qn = {k: np.linalg.norm(v['q'] - v['q_mid'], axis=1) for k, v in traces.items()}
    m = min(len(x) for x in qn.values())
    out['q_minus_qmid_final'] = {k: float(v[m - 1]) for k, v in qn.items()}
    out['both_ns_variants_below_no_ns_at_end'] = bool(qn['ns'][m - 1] < qn['no_ns'][m - 1]
                                                      and qn['ns_qp'][m - 1] < qn['no_ns'][m - 1])
    return out


def report_section(results: dict, chk: dict, where: str) -> list:
    qp = results['ns_qp']
    lines = [f'## {where}', '', '### Highest-risk situation (like Table I), NS + QP', '',
             '| time t | minimum distance D_min | time-to-collision TTC |', '|---|---|---|',
             f"| {qp['time_of_highest_risk_s']:.3f} s | {qp['D_min_m']:.3f} m | {qp['TTC_s']:.3g} s |", '',
             f"Constraint (34) active: {qp['constraint_active_interval_s']} s ({qp['active_ticks']} ticks). "
             f"Shutdown latched: {qp['shutdown']}.", '', '### Variants', '',
             '| metric | ' + ' | '.join(LABELS[v] for v in results) + ' |', '|---|' + '---|' * len(results)]
    for key in ('h_min_min', 'k_total_min', 'k_total_max', 'd_total_min', 'd_total_max', 'tank_min_J',
                'q_minus_qmid_at_3s', 'q_minus_qmid_final', 'qp_solve_median_us', 'qp_solve_p99_us'):
        lines.append(f'| {key} | ' + ' | '.join(f'{r[key]:.4g}' for r in results.values()) + ' |')
    lines += ['', '### Checks', '']
    lines += [f'- {k}: {v:.4g}' if isinstance(v, float) else f'- {k}: {v}' for k, v in chk.items()]
    return lines + ['']


def claims(report: dict) -> list[dict]:
    """The seed's claims beside ours, from main()'s report (results.json: {'paper':
    {'inprocess': {'variants': ..., 'checks': ...}, 'ros': ...}, ...}) or a bare
    {'variants', 'checks'} entry. Rows: claim, paper (the seed's figure), ours, verdict
    (:func:`robot_impedance.experiments.seed1.claim_row`: reproduced, not reproduced, not measured)."""
    r = report
    if 'paper' in r:
        r = r['paper']
    if 'inprocess' in r:
        r = r.get('ros') or r['inprocess']
    qp = r['variants']['ns_qp']
    chk = r['checks']
    rows = []

    from robot_impedance.experiments.seed1 import claim_row

    def row(claim, paper, ours, ok):
        rows.append(claim_row(PAPER_NAME, claim, paper, ours, None if ok is None else bool(ok)))

    row('h ≥ 0 throughout with the QP (Fig. 3)', 'h_min ≥ 0', f"h_min = {qp['h_min_min']:.3g} m/s",
        qp['h_min_min'] >= 0)
    row('h < 0 without the QP (Fig. 3)', 'h_min < 0', f"h_min = {chk['h_min_without_qp_min']:.3g} m/s",
        chk['h_min_without_qp_goes_negative'])
    row('D_min at the highest-risk instant (Table I)', f"{PAPER['D_min_m']} m", f"{qp['D_min_m']:.3f} m",
        qp['D_min_m'] > 0)
    row('TTC at the highest-risk instant (Table I)', f"{PAPER['TTC_s']} s", f"{qp['TTC_s']:.3g} s",
        bool(np.isfinite(qp['TTC_s'])) and qp['TTC_s'] < 10)
    iv = qp['constraint_active_interval_s']
    row('constraint becomes active while the head approaches (Fig. 3)', f"{PAPER['constraint_active_from_s']} s",
        f'{iv[0]:.2f} s' if iv else 'never', iv is not None)
    row('QP feasible while active, k and d varying (Fig. 3)', f"{PAPER['feasible_while_active_s']} s",
        f"{qp.get('feasible_while_active_s', float('nan')):.2f} s", qp.get('feasible_while_active_s', 0) > 0.5)
    row('no safety shutdown', 'none', 'shutdown' if qp['shutdown'] else 'none', not qp['shutdown'])
    row('main task unperturbed (< 1 mm)', '—', f"{chk.get('pose_error_difference_max_mm', float('nan')):.3g} mm",
        chk.get('pose_error_difference_max_mm', np.inf) < 1.0 if 'pose_error_difference_max_mm' in chk else None)
    row('tank ≥ δ', 'T ≥ δ', f"{chk['tank_min_J']:.3g} J", chk['tank_never_below_delta'])
    ok = chk.get('runs_ok')
    if isinstance(ok, dict):
        rows.append(claim_row('(ours)', 'Every ROS run exits cleanly', '—',
                              ', '.join(f'{k}: {"ok" if v else "FAILED"}' for k, v in ok.items()), all(ok.values())))
    return rows

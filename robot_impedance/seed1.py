"""Seed 1, §2.4: the elastic-ball experiment on the LWR4, Cases I–III, in one command.

    python -m robot_impedance.seed1 [--out DIR] [--no-ros]

For each case it runs the scenario ``config/scenarios/seed1_case<N>.yaml`` through
ROS (every node a separate process, lockstep; a bag per case) and the same loop in
process (robot_impedance.closed_loop), checks that both give the same joint
trajectories, and writes per case a figure like the seed's Figs. 2–4 (task error;
estimated against true external torque; joint positions; contact interval marked),
plus a table comparing the cases (markdown and JSON). Friction-off variants run in
process only: the observer check of eq. (9) and the joints' return to q_d.
"""
from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np

from sim_bridge.scene import load_scene

from .closed_loop import Trace, run_closed_loop
from .procs import experiment_cli
from .scenario import load_scenario

__all__ = ['CASES', 'controller_params', 'metrics', 'run_inprocess', 'main']

CASES = {'I': 'seed1_case1', 'II': 'seed1_case2', 'III': 'seed1_case3'}


def _scenario(name: str) -> dict:
    return load_scenario(name)


def controller_params(scenario: dict) -> dict:
    """The controller's full parameter snapshot for a scenario: the node's declared
    defaults overlaid with the scenario's values (what the node would hold)."""
    from .controller_node import PARAMS
    from .resources import robot_defaults
    p = {s.name: s.default for s in PARAMS}
    node = scenario['nodes']['impedance_controller']
    p.update(robot_defaults(node.get('robot', p['robot']), 'impedance_controller'))
    p.update(node)
    return p


def _scene(scenario: dict, **overrides):
    return load_scene(scenario['nodes']['sim_bridge']['scene'], **overrides)


def run_inprocess(case: str, **scene_overrides) -> tuple[Trace, dict]:
    sc = _scenario(CASES[case])
    p = controller_params(sc)
    k_i = np.asarray(sc['nodes'].get('torque_observer', {}).get('K_I', 8.0), dtype=float)
    return run_closed_loop(_scene(sc, **scene_overrides), p['law'], p, observer_gain=k_i), p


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
    after = tr.t > c1
    tail = tr.t > tr.t[-1] - 1.0
    ext_peak = float(np.linalg.norm(tr.tau_ext, axis=1).max())
    out.update({
        'contact': [c0, c1],
        'hold': [t1, t2],
        'task_error_peak_mm': 1e3 * float(err[inc].max()),
        'task_error_rms_mm': 1e3 * float(np.sqrt(np.mean(err[inc] ** 2))),
        'task_error_end_of_hold_mm': 1e3 * float(err[hold_end].mean()),
        'task_error_after_release_max_mm': 1e3 * float(err[after].max()) if after.any() else None,
        'task_error_final_mm': 1e3 * float(err[tail].mean()),
        'tau_ext_peak_norm_Nm': ext_peak,
        'joint_deflection_max_deg': np.degrees(np.abs(tr.q[inc] - q_d).max(axis=0)).round(3).tolist(),
        'joint_offset_final_deg': np.degrees(np.abs(tr.q[tail] - q_d).mean(axis=0)).round(3).tolist(),
        'joint_offset_final_max_deg': float(np.degrees(np.abs(tr.q[tail] - q_d).mean(axis=0)).max()),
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
    recorded run, as arrays keyed by stamp."""
    from .bag import joint_state_series, read_bag
    data = read_bag(bag, topics=['/joint_states'])
    js = joint_state_series(data['/joint_states'], names=joint_names)
    _, last = np.unique(js.stamp_ns[::-1], return_index=True)
    keep = len(js.stamp_ns) - 1 - last
    order = np.argsort(js.stamp_ns[keep])
    keep = keep[order]
    return {'stamp_ns': js.stamp_ns[keep], 'q': js.position[keep]}


def compare(ros: dict, tr: Trace) -> dict:
    t_ns = np.round(tr.t * 1e9).astype(np.int64)
    common, i_ros, i_tr = np.intersect1d(ros['stamp_ns'], t_ns, return_indices=True)
    diff = np.abs(ros['q'][i_ros] - tr.q[i_tr]) if common.size else np.array([np.inf])
    return {'states_ros': int(len(ros['stamp_ns'])), 'states_inprocess': int(len(t_ns)),
            'states_compared': int(common.size), 'max_joint_difference_rad': float(diff.max())}


# ---------------------------------------------------------------- command
def _table(results: dict) -> str:
    rows = [
        ('task error peak over contact [mm]', 'task_error_peak_mm'),
        ('task error RMS over contact [mm]', 'task_error_rms_mm'),
        ('task error, last 1 s of the hold [mm]', 'task_error_end_of_hold_mm'),
        ('task error, last 1 s of the run [mm]', 'task_error_final_mm'),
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


def main(argv=None) -> int:
    a, out = experiment_cli('seed1', __doc__, argv)
    results, checks = {}, {}
    labels = {'I': 'Case I: null-space impedance, no observer (eqs. 2–3)',
              'II': 'Case II: task-error based observer (eqs. 5–6)',
              'III': 'Case III: momentum-based observer (eqs. 8, 10)'}
    for case in CASES:
        sc = _scenario(CASES[case])
        scene = _scene(sc)
        tr, p = run_inprocess(case)
        m = metrics(tr, p, scene)
        est, lab = (tr.tau_hat, 'τ̂ of eq. (6)') if case == 'II' else (tr.r, 'momentum residual r')
        figure(tr, p, labels[case] + ' — friction on', out / f'case{case}.png', est, lab)
        tr_nf, _ = run_inprocess(case, friction={})
        m_nf = metrics(tr_nf, p, _scene(sc, friction={}))
        figure(tr_nf, p, labels[case] + ' — friction off', out / f'case{case}_no_friction.png',
               tr_nf.tau_hat if case == 'II' else tr_nf.r, lab)
        m['friction_off'] = m_nf
        if not a.no_ros:
            from . import scenario as runner
            s = runner.run(CASES[case], out=out / f'case{case}_ros', domain_id=a.domain_id, report=False)
            m['ros'] = compare(ros_trace(out / f'case{case}_ros' / 'bag', tr.joint_names), tr)
            m['ros']['ok'] = s['ok']
        results[case] = m
        print(f'case {case}: ' + json.dumps({k: m[k] for k in ('task_error_peak_mm', 'task_error_rms_mm',
                                                                 'task_error_final_mm')}))
    # Case II's observer gain: the seed's Γ_f = 0.125 adapts with time constants of
    # 15-130 s here (docs/SEED1.md); how the comparison with Case I moves with it.
    sweep = {}
    sc2 = _scenario(CASES['II'])
    for gf in (0.125, 1.0, 8.0, 32.0, 128.0):
        p2 = controller_params(sc2)
        p2['Gamma_f'] = gf
        tr2 = run_closed_loop(_scene(sc2), p2['law'], p2, observer_gain=8.0)
        m2 = metrics(tr2, p2, _scene(sc2))
        sweep[gf] = {k: m2[k] for k in ('task_error_peak_mm', 'task_error_rms_mm', 'task_error_end_of_hold_mm',
                                        'task_error_final_mm')}
        sweep[gf]['peak_ratio_I_over_II'] = results['I']['task_error_peak_mm'] / m2['task_error_peak_mm']
        sweep[gf]['rms_ratio_I_over_II'] = results['I']['task_error_rms_mm'] / m2['task_error_rms_mm']
    I, II, III = results['I'], results['II'], results['III']
    checks['II_vs_I_peak_ratio'] = I['task_error_peak_mm'] / II['task_error_peak_mm']
    checks['II_vs_I_rms_ratio'] = I['task_error_rms_mm'] / II['task_error_rms_mm']
    checks['II_end_of_hold_below_1mm'] = II['task_error_end_of_hold_mm'] < 1.0
    checks['II_after_release_below_0.5mm'] = II['task_error_final_mm'] < 0.5
    checks['I_residual_error_after_release_mm'] = I['task_error_final_mm']
    checks['III_residual_vs_filtered_friction_off'] = III['friction_off']['residual_vs_filtered_max_rel']
    checks['III_residual_non_external_friction_on_rms_Nm'] = III['residual_non_external_rms_Nm']
    checks['joint_offset_friction_off_max_deg'] = max(r['friction_off']['joint_offset_final_max_deg']
                                                     for r in results.values())
    checks['joint_offset_friction_on_max_deg'] = max(r['joint_offset_final_max_deg'] for r in results.values())
    if not a.no_ros:
        checks['ros_vs_inprocess_max_joint_difference_rad'] = max(r['ros']['max_joint_difference_rad']
                                                                 for r in results.values())
    table = _table({f'Case {k}': v for k, v in results.items()})
    table_nf = _table({f'Case {k}': v['friction_off'] for k, v in results.items()})
    md = ['# Seed 1, §2.4: elastic ball on the LWR4', '', '## Friction on (the scenario)', '', table, '',
          '## Friction off', '', table_nf, '', '## Checks', '']
    md += [f'- {k}: {v:.4g}' if isinstance(v, float) else f'- {k}: {v}' for k, v in checks.items()]
    md += ['', '## Case II against its observer gain Γ_f (friction on, in process)', '',
           '| Γ_f | peak [mm] | RMS [mm] | end of hold [mm] | final [mm] | Case I / II peak | Case I / II RMS |',
           '|---|---|---|---|---|---|---|']
    for gf, m2 in sweep.items():
        md.append(f"| {gf:g} | {m2['task_error_peak_mm']:.4g} | {m2['task_error_rms_mm']:.4g} | "
                  f"{m2['task_error_end_of_hold_mm']:.4g} | {m2['task_error_final_mm']:.4g} | "
                  f"{m2['peak_ratio_I_over_II']:.3g} | {m2['rms_ratio_I_over_II']:.3g} |")
    md += ['', 'Figures: ' + ', '.join(sorted(x.name for x in out.glob('*.png')))]
    (out / 'report.md').write_text('\n'.join(md) + '\n')
    (out / 'results.json').write_text(json.dumps({'cases': results, 'checks': checks,
                                                  'gamma_f_sweep': {str(k): v for k, v in sweep.items()}},
                                                 indent=2))
    print('\n'.join(md))
    print(f'\nwritten to {out}')
    return 0


if __name__ == '__main__':
    sys.exit(main())

"""Seed 2: the SCBF supervisor keeps the Panda's links away from the operator's head.

    python -m robot_impedance.seed2 [--out DIR] [--no-ros]

Three variants, as in the seed's Fig. 4: no null-space motion (``no_ns``), null-space
compliance without the QP (``ns``), null-space compliance with the QP (``ns_qp``).
Each runs through ROS (every node a separate process, lockstep, a bag each:
config/scenarios/seed2_<variant>.yaml) and in process (the same core objects). The
report gives a table like the seed's Table I (time of highest risk, D_min, TTC), the
interval in which the barrier constraint was active, time histories like Fig. 3
(h_min, k_n + Δk_n, d_n + Δd_n) and Fig. 4 (‖q − q_mid‖), and the checks of the
issue: h_min ≥ 0 with the QP and < 0 without, main task unperturbed, tank ≥ δ,
positive gains, QP solve time.
"""
from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np

from sim_bridge.scene import load_scene
from sim_bridge.simulator import Simulator, sanitize_command

from .capsules import default_capsules
from .dynamics import Dynamics
from .head_trajectory import load_yaml as load_head
from .laws import CartesianNullspaceCompliance, LawInput, make_law
from .procs import experiment_cli
from .scenario import load_scenario
from .scbf import SafetySupervisor

__all__ = ['VARIANTS', 'run_inprocess', 'metrics', 'main']

VARIANTS = {'no_ns': 'seed2_no_ns', 'ns': 'seed2_ns', 'ns_qp': 'seed2_ns_qp'}
LABELS = {'no_ns': 'No NS', 'ns': 'NS, no QP', 'ns_qp': 'NS + QP'}


def _scenario(name):
    return load_scenario(name)


def node_params(sc: dict):
    """(controller, supervisor) parameter snapshots as the nodes would hold them."""
    from .controller_node import PARAMS as CP
    from .supervisor_node import PARAMS as SP
    from .resources import robot_defaults
    c = {s.name: s.default for s in CP}
    c.update(robot_defaults(sc['nodes']['impedance_controller'].get('robot', c['robot']), 'impedance_controller'))
    c.update(sc['nodes']['impedance_controller'])
    s = {x.name: x.default for x in SP}
    s.update(sc['nodes']['scbf_supervisor'])
    return c, s


def build_graph(sc: dict, scene):
    """The core objects of a seed-2 scenario, each as its node builds it:
    (simulator, head trajectory, controller Dynamics and law, supervisor Dynamics,
    its nominal law and the SafetySupervisor)."""
    from .supervisor_node import _supervisor_params
    cp, sp = node_params(sc)
    head = load_head(sc['nodes']['head_pose_publisher']['trajectory'])
    sim = Simulator(scene)
    dyn = Dynamics(sim.desc)
    law = make_law(cp['law'], dyn, cp)
    sdyn = Dynamics(sim.desc)
    slaw = CartesianNullspaceCompliance(sdyn, sp['tool_frame'], dict(sp, nullspace='compliance'))
    sup = SafetySupervisor(sdyn, default_capsules(sim.desc), _supervisor_params(sp),
                           monitor_only=tuple(sp['monitor_only']))
    return sim, head, dyn, law, sdyn, slaw, sup


def run_inprocess(variant: str) -> dict:
    """The closed loop in one process, in the order of the ROS graph: the head at
    the state's time, the supervisor's step on the state, the controller's law with
    the supervisor's delta (variant ns_qp only) through the controller's command
    limits, the simulator's step."""
    sc = _scenario(VARIANTS[variant])
    sp = node_params(sc)[1]
    scene = load_scene(sc['nodes']['sim_bridge']['scene'], duration=sc['nodes']['sim_bridge'].get('duration'))
    sim, head, dyn, law, sdyn, slaw, sup = build_graph(sc, scene)
    from .command_limits import CommandLimiter
    limiter = CommandLimiter.from_params(sim.desc.tau_max, node_params(sc)[0])   # as the controller
    rows = []
    st = sim.state()
    t_end = int(round(scene.duration * 1e9))
    while True:
        t = st.t_ns * 1e-9
        h = np.asarray(head.position(t), dtype=float)
        sim.set_head(h)
        sdyn.update(st.q, st.dq)
        tau_d, terms, dq_err = slaw.nominal(LawInput(t, st.q, st.dq))
        res = sup.step(terms, dq_err, tau_d - sdyn.gravity(), h, head_vel=np.asarray(head.velocity(t), dtype=float))
        dyn.update(st.q, st.dq)
        delta = tuple(res.z) if law.needs_supervisor else None
        tau = limiter(st.t_ns, law.compute(LawInput(t, st.q, st.dq, None, delta)), dyn)
        n_bf = len(sup.capsules)
        rows.append(dict(t=t, q=st.q, e=np.array(law.task_error), h_min=res.h_min, distance=res.distance_min,
                         k_n=res.k_n, d_n=res.d_n, tank=res.tank_energy, active=bool(np.any(res.active[:n_bf])),
                         status=res.status.value, solve_us=res.solve_time_us, shutdown=res.shutdown))
        if st.t_ns >= t_end:
            break
        st = sim.step(sanitize_command(tau, sim.tau_max)[0])
    out = {k: np.array([r[k] for r in rows]) for k in rows[0]}
    out['q_mid'] = 0.5 * (np.asarray(sim.desc.q_lower) + np.asarray(sim.desc.q_upper))
    out['delta'] = sp['delta']
    return out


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
    qn = np.linalg.norm(tr['q'] - tr['q_mid'], axis=1)
    return {
        'h_min_min': float(np.nanmin(h)), 'time_of_highest_risk_s': float(t[i]), 'D_min_m': float(d[i]),
        'TTC_s': ttc, 'constraint_active_interval_s': interval, 'active_ticks': int(act.sum()),
        'k_total_min': float(np.nanmin(tr['k_n'])), 'd_total_min': float(np.nanmin(tr['d_n'])),
        'k_total_max': float(np.nanmax(tr['k_n'])), 'd_total_max': float(np.nanmax(tr['d_n'])),
        'tank_min_J': float(np.nanmin(tr['tank'])), 'shutdown': bool(np.any(tr['shutdown'])),
        'q_minus_qmid_final': float(qn[-1]), 'q_minus_qmid_at_3s': float(qn[np.searchsorted(t, 3.0)]),
        'pos_error_max_mm': 1e3 * float(np.linalg.norm(tr['e'][:, :3], axis=1).max()),
        'qp_solve_median_us': float(np.nanmedian(tr['solve_us'])),
        'qp_solve_p99_us': float(np.nanpercentile(tr['solve_us'], 99)),
    }


def ros_trace(bag: Path, q_names) -> dict:
    """The same fields from a recorded run, one row per simulator state (by stamp;
    re-sent states counted once). scbf/state carries the supervisor's named values;
    a state it did not answer (before the first head pose) has NaN there."""
    from .bag import joint_state_series, read_bag
    from .supervisor_node import STATE_FIELDS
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
            'shutdown': np.nan_to_num(col['shutdown']) > 0.5}


def _pose_errors_from_bag(bag: Path, cp: dict) -> dict:
    """Task error of a recorded run: ee_pose against the controller's reference."""
    from .bag import read_bag
    from .laws import PoseTrajectory
    from .msgconv import matrix_from_quat
    from .nullspace import _log3
    traj = PoseTrajectory(cp['pose_waypoints'])
    out = {}
    for t_ns, m in read_bag(bag, topics=['/ee_pose'])['/ee_pose']:
        s = m.header.stamp.sec * 1_000_000_000 + m.header.stamp.nanosec
        p = np.array([m.pose.position.x, m.pose.position.y, m.pose.position.z])
        o = m.pose.orientation
        R = matrix_from_quat([o.x, o.y, o.z, o.w])
        p_D, R_D, _, _ = traj.sample(s * 1e-9)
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
    qp, ns, no = traces['ns_qp'], traces['ns'], traces['no_ns']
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


def _md(results: dict, chk: dict, where: str) -> list:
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


def main(argv=None) -> int:
    a, out = experiment_cli('seed2', __doc__, argv)
    delta = node_params(_scenario(VARIANTS['ns_qp']))[1]['delta']
    md = ['# Seed 2: SCBF supervisor on the Panda', '']
    report = {}
    traces = {v: run_inprocess(v) for v in VARIANTS}
    res = {v: metrics(tr) for v, tr in traces.items()}
    chk = checks(traces, delta)
    (out / 'inprocess').mkdir(exist_ok=True)
    figures(traces, out / 'inprocess', 'In process')
    md += _md(res, chk, 'In process')
    report['inprocess'] = {'variants': res, 'checks': chk}
    if not a.no_ros:
        from . import scenario as runner
        rtr, ok = {}, {}
        for v, name in VARIANTS.items():
            s = runner.run(name, out=out / f'{v}_ros', domain_id=a.domain_id, report=False)
            ok[v] = s['ok']
            cp, _ = node_params(_scenario(name))
            from .robots import load_robot
            tr = ros_trace(out / f'{v}_ros' / 'bag', load_robot('panda').joint_names)
            errs = _pose_errors_from_bag(out / f'{v}_ros' / 'bag', cp)
            stamps = np.round(tr['t'] * 1e9).astype(np.int64)
            tr['e'] = np.array([errs.get(int(s), np.full(6, np.nan)) for s in stamps])
            tr['q_mid'] = traces[v]['q_mid']
            rtr[v] = tr
        rres = {v: metrics(tr) for v, tr in rtr.items()}
        rchk = checks(rtr, delta)
        rchk['runs_ok'] = ok
        figures(rtr, out, 'Through ROS')
        md += _md(rres, rchk, 'Through ROS (every node a process, lockstep)')
        report['ros'] = {'variants': rres, 'checks': rchk}
    (out / 'report.md').write_text('\n'.join(md))
    (out / 'results.json').write_text(json.dumps(report, indent=2, default=str))
    print('\n'.join(md))
    print(f'written to {out}')
    return 0


if __name__ == '__main__':
    sys.exit(main())

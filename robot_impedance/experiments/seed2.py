"""Seed 2: the SCBF supervisor keeps the Panda's links away from the operator's head.

    python -m robot_impedance.experiments.seed2 [--out DIR] [--no-ros]
    python -m robot_impedance.experiments.seed2 heads [--n 200] [--seed 0] [--workers 1]

Two experiments (EXPERIMENTS): ``paper``, the seed's (the tool moves A → B → A while
the null space optimises toward q_mid and the operator's head walks toward the elbow at
0.5 m/s during the first motion: config/scenarios/seed2_paper_<variant>.yaml), and
``static_head`` (the head stands beside the elbow from t = 0 while the null space
reconfigures, then leaves; the tool moves only after: config/scenarios/seed2_<variant>.yaml).
``heads`` runs the seeded random head set (head_trajectory.random_head_path) on the
paper's task with the supervisor, one independent run per path (`run_one`), and prints
its table.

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
import math
import sys
import time
from pathlib import Path

import numpy as np

from robot_impedance.sim.scene import load_scene
from robot_impedance.sim.simulator import Simulator, sanitize_command

from robot_impedance.safety.capsules import default_capsules
from robot_impedance.model.dynamics import Dynamics
from robot_impedance.sim.head_trajectory import load_yaml as load_head
from robot_impedance.control.laws import LawInput, make_law
from robot_impedance.nodes.procs import experiment_cli
from robot_impedance.experiments.scenario import load_scenario

__all__ = ['VARIANTS', 'EXPERIMENTS', 'run', 'run_inprocess', 'metrics', 'run_one', 'heads_table', 'claims',
           'main']

VARIANTS = {'no_ns': 'seed2_no_ns', 'ns': 'seed2_ns', 'ns_qp': 'seed2_ns_qp'}
EXPERIMENTS = {'paper': {v: f'seed2_paper_{v}' for v in VARIANTS}, 'static_head': VARIANTS}
# The seed's Table I and Fig. 3 (the paper's experiment, NS + QP).
PAPER_NAME = 'Salt Ducaju et al.'
PAPER = {'D_min_m': 0.25, 'TTC_s': 0.37, 'constraint_active_from_s': 1.18, 'feasible_while_active_s': 2.7}
LABELS = {'no_ns': 'No NS', 'ns': 'NS, no QP', 'ns_qp': 'NS + QP'}


def _scenario(name):
    return load_scenario(name)


def node_params(sc: dict):
    """(controller, supervisor) parameter snapshots as the nodes would hold them in a
    lockstep run of the scenario runner (each with its robot's defaults,
    config/robots/<robot>.yaml, under the scenario's; scenario.seed2_prediction: the
    supervisor mode, synchronous unless the scenario says predictive, and the
    controller's command limits for the supervisor's prediction)."""
    from robot_impedance.control.controller_core import PARAMS as CP
    from robot_impedance.nodes.procs import seed2_prediction
    from robot_impedance.safety.supervisor_core import PARAMS as SP
    from robot_impedance.model.resources import robot_defaults
    nodes = {k: dict(v) for k, v in sc['nodes'].items()}
    seed2_prediction(nodes, 'lockstep')
    c = {s.name: s.default for s in CP}
    c.update(robot_defaults(nodes['impedance_controller'].get('robot', c['robot']), 'impedance_controller'))
    c.update(nodes['impedance_controller'])
    s = {x.name: x.default for x in SP}
    s.update(robot_defaults(nodes['scbf_supervisor'].get('robot', s['robot']), 'scbf_supervisor'))
    s.update(nodes['scbf_supervisor'])
    return c, s


def build_graph(sc: dict, scene):
    """The core objects of a seed-2 scenario, each as its node builds it:
    (simulator, head trajectory, controller Dynamics and law, supervisor Dynamics,
    its nominal law and the SafetySupervisor; the last three are the SupervisorCore's,
    :func:`_supervisor_core`)."""
    sim, head, dyn, law, core = _build(sc, scene)
    return sim, head, dyn, law, core.dyn, core.law, core.sup


def _head(sc: dict, sp: dict):
    """The supervisor's own head source when it samples the trajectory (head_source
    trajectory), else the publisher's: what the supervisor node would see."""
    return load_head(sp['head_trajectory'] if sp.get('head_source') == 'trajectory'
                     else sc['nodes']['head_pose_publisher']['trajectory'])


def _supervisor_core(desc, sp: dict, head):
    """The scbf_supervisor node's core on parameters ``sp``, its head ``head`` sampled at
    each answer's stamp (in process the head pose is never late, never lost)."""
    from robot_impedance.safety.supervisor_core import SupervisorCore
    return SupervisorCore(desc, sp, capsules=default_capsules(desc), head_trajectory=head)


def _build(sc: dict, scene, head=None):
    """(simulator, head trajectory, controller Dynamics and law, SupervisorCore) of a
    seed-2 scenario; ``head``: a HeadTrajectory in place of the scenario's."""
    cp, sp = node_params(sc)
    head = _head(sc, sp) if head is None else head
    sim = Simulator(scene)
    dyn = Dynamics(sim.desc)
    law = make_law(cp['law'], dyn, cp)
    return sim, head, dyn, law, _supervisor_core(sim.desc, sp, head)


def _timed(fn, timings: dict, wall: str, cpu: str, status: bool = False):
    """``fn`` timed per call into ``timings[wall]`` (perf counter) and ``timings[cpu]``
    (thread CPU) [ns], and (``status``) its result's QP status into ``timings['status']``."""
    def call(*a, **kw):
        c0, w0 = time.thread_time_ns(), time.perf_counter_ns()
        out = fn(*a, **kw)
        w1, c1 = time.perf_counter_ns(), time.thread_time_ns()
        timings.setdefault(wall, []).append(w1 - w0)
        timings.setdefault(cpu, []).append(c1 - c0)
        if status:
            timings.setdefault('status', []).append(out.status.value)
        return out
    return call


def run_inprocess(variant: str, experiment: str = 'static_head', *, head=None, supervisor=None, controller=None,
                  duration: float | None = None, stop_at: float | None = None, timings: dict | None = None,
                  prediction: str | None = None, check_prediction: bool = False) -> dict:
    """The closed loop in one process, in the order of the ROS graph: the head at
    the state's time, the supervisor's layer 3 (ssm.SeparationLayer, its scale and stop)
    and its step on the state, the controller's law with the supervisor's delta (variant
    ns_qp only) and, with the controller's ``speed_scaling``, the scale (the task time
    of ssm.ScaleFollower) through the controller's command limits, the simulator's
    step. `head`: a HeadTrajectory in place of the scenario's; `supervisor`, `controller`:
    parameters over the scenario's; `stop_at` [s]: a protective stop commanded from then
    on whatever layer 3 says (the stopping measurement, experiments/stopping.py); `timings`: a
    dict that receives per-tick lists 'layer3_ns', 'step_ns' (wall) and 'layer3_cpu_ns',
    'step_cpu_ns' (thread CPU) of layer 3's and SafetySupervisor.step's calls, and each
    tick's QP 'status' (robot_impedance.bench.ssm); `prediction`: the supervisor mode
    (synchronous, predictive: `_run_predictive`, without layer 3) over the scenario's
    (whose lockstep default is synchronous); `check_prediction` (predictive): each row
    also carries h of every link at the true state (h_true, a check outside the loop)."""
    sc = _scenario(EXPERIMENTS[experiment][variant])
    if supervisor:
        sc['nodes']['scbf_supervisor'] = {**sc['nodes']['scbf_supervisor'], **supervisor}
    if controller:
        sc['nodes']['impedance_controller'] = {**sc['nodes']['impedance_controller'], **controller}
    if prediction:
        for k in ('scbf_supervisor', 'impedance_controller'):
            sc['nodes'][k] = {**sc['nodes'][k], 'prediction': prediction}
    cp, sp = node_params(sc)
    scene = load_scene(sc['nodes']['sim_bridge']['scene'],
                       duration=duration if duration is not None else sc['nodes']['sim_bridge'].get('duration'))
    sim, head, dyn, law, core = _build(sc, scene, head)
    if sp['prediction'] == 'predictive':
        if sp['ssm'] or stop_at is not None or (cp['speed_scaling'] and law.needs_supervisor):
            raise ValueError('the in-process predictive loop has no layer 3 (ssm, stop_at): run it synchronous')
        return _run_predictive(sc, scene, sim, head, core, check_prediction)
    from robot_impedance.control.command_limits import CommandLimiter
    from robot_impedance.safety.ssm import NullspaceHold, ScaleFollower, law_hold_torque, scaled_reference_torque
    limiter = CommandLimiter.from_params(sim.desc.tau_max, cp)   # as the controller
    # As the controller node: the law is sampled at the task time of the scales it
    # follows (speed_scaling), those the supervisor's core answered.
    c_scaling = bool(cp['speed_scaling']) and law.needs_supervisor or stop_at is not None
    cfol = ScaleFollower(int(round(cp['nominal_period'] * 1e9)), int(round(cp['max_stamp_gap'] * 1e9)))
    chold = NullspaceHold()     # the controller's held configuration of a stop (the core holds the supervisor's)
    sup, sdyn, layer = core.sup, core.dyn, core.layer
    if timings is not None:
        if layer is not None:
            layer.step = _timed(layer.step, timings, 'layer3_ns', 'layer3_cpu_ns')
        sup.step = _timed(sup.step, timings, 'step_ns', 'step_cpu_ns', status=True)
    mon_fids = [sdyn.frame_id(c.link) for c in sup.capsules if c.link in set(sp['ssm_links'])]
    mon_pts = [np.array([list(c.p0) + [1.0], list(c.p1) + [1.0]]).T for c in sup.capsules
               if c.link in set(sp['ssm_links'])]
    n_bf = len(sup.capsules)
    rows = []
    st = sim.state()
    t_end = int(round(scene.duration * 1e9))
    while True:
        t = st.t_ns * 1e-9
        h = np.asarray(head.position(t), dtype=float)
        sim.set_head(h)
        core.forced_stop = stop_at is not None and t >= stop_at - 1e-12
        core.on_state(st.t_ns, lambda: (st.q, st.dq))   # the supervisor's answer to the state
        a = core.answer
        res = a.result
        scale, stop, sep = a.scale if a.scale is not None else (1.0, False, math.nan)
        dyn.update(st.q, st.dq)
        delta = tuple(a.z) if law.needs_supervisor else None
        tau_c, s_c = cfol.advance(st.t_ns, scale, stop) if c_scaling else (t, 1.0)
        cmd = law.compute(LawInput(tau_c, st.q, st.dq, None, delta))
        corr = scaled_reference_torque(law, tau_c, s_c)
        if corr is not None:
            cmd = cmd + corr
        if c_scaling:
            corr = law_hold_torque(law, chold, st.q, tau_c, s_c, stop, delta)
            if corr is not None:
                cmd = cmd + corr
        tau = limiter(st.t_ns, cmd, dyn)
        pts = np.concatenate([(sdyn._oMf[f].homogeneous @ P)[:3].T for f, P in zip(mon_fids, mon_pts)]) \
            if mon_fids else np.zeros((0, 3))
        rows.append(dict(t=t, q=st.q, dq=st.dq, tau_cmd=tau, e=np.array(law.task_error), head=h,
                         **_result_columns(res, n_bf),
                         scale=s_c, stop=bool(stop), task_time=tau_c, capsule_points=pts, separation=sep))
        if st.t_ns >= t_end:
            break
        st = sim.step(sanitize_command(tau, sim.tau_max)[0])
    out = _trace(rows, sim, sp, sup)
    out['protective_stops'] = layer.stops if layer is not None else 0
    return out


def _result_columns(res, n_bf: int) -> dict:
    """A supervisor result's columns of a trace row (both in-process loops)."""
    return dict(h_min=res.h_min, h=np.full(n_bf, np.nan) if res.h is None else np.array(res.h[:n_bf], dtype=float),
                row_state=np.full(n_bf, -1) if res.row_state is None else np.array(res.row_state[:n_bf]),
                distance=res.distance_min, relaxed=res.status.value == 'relaxed',
                unmovable=bool(res.unmovable), k_n=res.k_n, d_n=res.d_n, tank=res.tank_energy,
                active=bool(np.any(res.active[:n_bf])), status=res.status.value, solve_us=res.solve_time_us,
                shutdown=res.shutdown)


def _trace(rows, sim, sp, sup) -> dict:
    """The rows stacked into arrays, with the run's constants (both in-process loops)."""
    out = {k: np.array([r[k] for r in rows]) for k in rows[0]}
    out['q_mid'] = 0.5 * (np.asarray(sim.desc.q_lower) + np.asarray(sim.desc.q_upper))
    out['delta'] = sp['delta']
    out['shutdowns'] = sup.shutdowns
    return out


def _run_predictive(sc, scene, sim, head, score, check: bool = False) -> dict:
    """run_inprocess in predictive mode, the same objects and order as the ROS graph:
    the controller's core (ControllerCore, as the node) answers state k at once with
    the delta stamped for it; the supervisor's core ``score`` (SupervisorCore, as the
    node, its PredictiveSupervisor) answers state k with the delta for t_{k+1}, which
    reaches the controller before state k+1 (lockstep_wait_delta). Row k carries the
    supervisor's answer stamped t_k (computed at state k-1 for its prediction of state
    k; none at k = 0, NaN), and the prediction's error at state k: err_v = ‖q̇ − q̇̂‖,
    err_q = ‖q − q̂‖, bound_v = ε_v (eq. P0), with ``check`` h_true (h of every link at
    the true state; else NaN) beside h_pred (the answer's)."""
    from robot_impedance.control.controller_core import ControllerCore, NullSink
    from robot_impedance.safety.barrier import barrier
    from robot_impedance.safety.supervisor_core import supervisor_params
    cp, sp = node_params(sc)
    sink = NullSink()
    core = ControllerCore(sim.desc, cp, sink)
    pred, sup = score.predictor, score.sup
    bp = supervisor_params(sp).barrier
    tdyn = Dynamics(sim.desc)   # the true state's h (a check, not part of the loop)
    n_bf = len(sup.capsules)
    rows = []
    st = sim.state()
    t_end = int(round(scene.duration * 1e9))
    res = None
    while True:
        t = st.t_ns * 1e-9
        h = np.asarray(head.position(t), dtype=float)
        hv = np.asarray(head.velocity(t), dtype=float)
        sim.set_head(h)
        p = pred.predicted
        err_q = float(np.linalg.norm(st.q - p[1])) if p is not None and p[0] == st.t_ns else np.nan
        core.on_state(st.t_ns, lambda: (st.q, st.dq))
        tau = sink.tau
        e = np.array(core.law.task_error)
        h_true = np.full(n_bf, np.nan)
        if check:
            tdyn.update(st.q, st.dq)
            h_true = barrier(st.q, st.dq, tdyn, sup.capsules, h, bp, head_vel=hv).h
        row = dict(t=t, q=st.q, dq=st.dq, e=e, head=h, err_q=err_q, h_true=h_true)
        if res is None:
            row.update(h_min=np.nan, h=np.full(n_bf, np.nan), row_state=np.full(n_bf, -1), distance=np.nan,
                       relaxed=False, unmovable=False, k_n=np.nan, d_n=np.nan, tank=np.nan, active=False,
                       status='none', solve_us=np.nan, shutdown=False, h_pred=np.full(n_bf, np.nan))
        else:
            row.update(**_result_columns(res, n_bf), h_pred=res.h if res.h is not None else np.full(n_bf, np.nan))
        score.on_state(st.t_ns, lambda: (st.q, st.dq))   # the check of state k, the answer for k+1
        row.update(err_v=pred.error_v if p is not None else np.nan, bound_v=pred.bound_v if p is not None else np.nan)
        rows.append(row)
        a = score.answer
        res = a.result
        core.on_delta(a.out, float(a.z[0]), float(a.z[1]))
        if st.t_ns >= t_end:
            break
        st = sim.step(sanitize_command(tau, sim.tau_max)[0])
    out = _trace(rows, sim, sp, sup)
    out['delta_kinds'] = dict(core.delta_kinds)
    out['prediction_violations'] = pred.violations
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


def _pose_errors_from_bag(bag: Path, cp: dict) -> dict:
    """Task error of a recorded run: ee_pose against the controller's reference, sampled
    at the controller's task time (with speed_scaling: ssm.ScaleFollower over the
    recorded scbf/speed_scale, as the controller ran it; else the stamp time)."""
    from robot_impedance.io.bag import read_bag
    from robot_impedance.control.laws import PoseTrajectory
    from robot_impedance.io.msgconv import matrix_from_quat
    from robot_impedance.control.nullspace import _log3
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


HEADS_SEED = 0
HEADS_N = 200
HAND_REACH = 0.3    # [m] a head path closer than this to the hand's path A-B is within the hand's reach
TOWARD_SPEED = 0.05  # [m/s] a contact counts against the robot when its closest point moved toward the head faster


def _task_geometry():
    """Link points at the paper task's initial configuration and the hand's A, B (the
    targets of head_trajectory.random_head_path)."""
    sc = _scenario(EXPERIMENTS['paper']['ns_qp'])
    scene = load_scene(sc['nodes']['sim_bridge']['scene'])
    sim = Simulator(scene)
    dyn = Dynamics(sim.desc)
    dyn.update(np.asarray(scene.initial_q, dtype=float), np.zeros(len(scene.initial_q)))
    targets = {}
    for c in default_capsules(sim.desc):
        targets[c.link] = dyn.point_position(c.link, 0.5 * (np.asarray(c.p0) + np.asarray(c.p1)))
    w = np.asarray(sc['nodes']['impedance_controller']['pose_waypoints'], dtype=float).reshape(-1, 8)
    return targets, w[0, 1:4], w[2, 1:4], float(scene.duration)


_NS_CACHE = {}


def _unsupervised_error():
    """Task error of the paper task without any supervisor (variant ns): the head does
    not touch the simulated arm (the scene's head does not collide), so one run serves
    every head path."""
    if 'e' not in _NS_CACHE:
        tr = run_inprocess('ns', 'paper')
        _NS_CACHE['e'], _NS_CACHE['t'] = tr['e'], tr['t']
    return _NS_CACHE['t'], _NS_CACHE['e']


def run_one(params) -> dict:
    """One head path of the random set on the paper's task, supervised, in process;
    independent of every other run (no shared state but a cached unsupervised run), so
    runs may go in parallel. `params`: an int (the path index, seed HEADS_SEED) or a
    dict with 'index' and optionally 'seed', 'ssm' (layer 3 on: the supervisor's ssm and
    the controller's speed_scaling, as config/scenarios/seed2_paper_ns_qp_ssm.yaml;
    default True), 'variant' ('ns_qp', or 'ns' for the unsupervised compare), 'duration'
    (simulated seconds, default the scenario's), 'prediction' (the supervisor mode, default
    the scenario's: synchronous; predictive runs without layer 3). Returns a flat dict: the
    path's description, h_min, the
    smallest clearance of the head sphere (the scene's radius) from the capsules [m],
    shutdowns (and those entered while every h ≥ recover_margin), relaxed ticks,
    protective stops and scaled ticks (layer 3), contact ticks (clearance < 0),
    contact ticks while the robot's closest point moved toward the head faster than
    TOWARD_SPEED, the task-error difference to the unsupervised run on the ticks with
    neither a stop nor a scaling, and whether the head stays out of the hand's reach
    and approaches no faster than 0.5 m/s (the issue's h ≥ 0 class)."""
    from robot_impedance.sim.head_trajectory import random_head_path
    p = {'index': int(params)} if not isinstance(params, dict) else dict(params)
    seed, idx, variant = int(p.get('seed', HEADS_SEED)), int(p['index']), p.get('variant', 'ns_qp')
    on = bool(p.get('ssm', p.get('prediction') != 'predictive')) and variant == 'ns_qp'
    targets, a, b, duration = _task_geometry()
    traj, info = random_head_path(seed, idx, targets, a, b, duration=duration)
    sc = _scenario(EXPERIMENTS['paper'][variant])
    r_head = float(load_scene(sc['nodes']['sim_bridge']['scene']).head.radius)
    tr = run_inprocess(variant, 'paper', head=traj, supervisor={'ssm': on} if variant == 'ns_qp' else None,
                       controller={'speed_scaling': on} if variant == 'ns_qp' else None, duration=p.get('duration'),
                       prediction=p.get('prediction'))
    d = tr['distance'] - r_head
    contact = d < 0.0
    toward = 0
    if contact.any():
        # The robot's closest point's own speed toward the head (the head's motion left
        # out): −n̂ᵀ J q̇ of the link with the smallest clearance, n̂ from the head to it.
        from robot_impedance.safety.barrier import barrier
        sim = Simulator(load_scene(sc['nodes']['sim_bridge']['scene']))
        dyn = Dynamics(sim.desc)
        caps = default_capsules(sim.desc)
        from robot_impedance.safety.supervisor_core import supervisor_params
        bp = supervisor_params(node_params(sc)[1]).barrier
        for k in np.flatnonzero(contact):
            dyn.update(tr['q'][k], tr['dq'][k])
            bt = barrier(tr['q'][k], tr['dq'][k], dyn, caps, tr['head'][k], bp)
            i = int(np.argmin(bt.clearance))
            toward += int(-bt.ddot[i] > TOWARD_SPEED)
    # Out of the hand's reach: the whole head path (centre) stays farther than HAND_REACH
    # from the hand's path A-B.
    ab = b - a
    P = np.asarray(tr['head'])
    s_ab = np.clip((P - a) @ ab / float(ab @ ab), 0.0, 1.0)
    hand_reach = float(np.linalg.norm(P - (a + s_ab[:, None] * ab), axis=1).min())
    h = tr['h_min'][np.isfinite(tr['h_min'])]
    sd = tr['shutdown']
    entered = np.flatnonzero(sd & ~np.concatenate(([False], sd[:-1])))
    margin = node_params(sc)[1]['recover_margin']
    # The task error against the unsupervised run's at the same point of the task (its
    # error at the task time τ), on the ticks with neither a stop nor a scaling.
    t_ns, e_ns = _unsupervised_error()
    if 'scale' not in tr:          # the predictive loop has no layer 3: never scaled, τ = t
        tr = {**tr, 'scale': np.ones(len(tr['t'])), 'stop': np.zeros(len(tr['t']), dtype=bool),
              'task_time': np.asarray(tr['t'], dtype=float), 'protective_stops': 0}
    free = (tr['scale'] == 1.0) & ~tr['stop'] & (tr['task_time'] <= t_ns[-1])
    e_at = np.stack([np.interp(tr['task_time'][free], t_ns, e_ns[:, j]) for j in range(3)], axis=1)
    de = np.linalg.norm(tr['e'][free, :3] - e_at, axis=1)
    return dict(seed=seed, **{k: v for k, v in info.items() if k not in ('start', 'end')}, variant=variant, ssm=on,
                prediction=p.get('prediction') or 'synchronous',
                h_min=float(h.min()), h_nonneg=bool(h.min() >= 0.0), clearance_min_m=float(np.nanmin(d)),
                shutdowns=int(tr['shutdowns']), shutdown_ticks=int(np.sum(sd)),
                shutdowns_above_margin=int(sum(tr['h_min'][k] >= margin for k in entered)),
                relaxed_ticks=int(np.sum(tr['relaxed'])), unmovable_ticks=int(np.sum(tr['unmovable'])),
                protective_stops=int(tr['protective_stops']) if on else 0,
                stop_ticks=int(np.sum(tr['stop'])) if on else 0,
                scaled_ticks=int(np.sum((tr['scale'] < 1.0) & ~tr['stop'])) if on else 0,
                contact_ticks=int(contact.sum()), contact_toward_ticks=toward,
                slow_and_out_of_reach=bool(info['speed'] <= 0.5 and hand_reach > HAND_REACH),
                head_to_hand_path_min_m=hand_reach,
                task_error_vs_unsupervised_mm=1e3 * float(de.max()) if de.size else 0.0,
                pos_error_max_mm=1e3 * float(np.linalg.norm(tr['e'][:, :3], axis=1).max()))


def heads_table(results) -> list[str]:
    """Markdown table of run_one results, overall and per kind."""
    rows = [('all', results)] + [(k, [r for r in results if r['kind'] == k])
                                 for k in sorted({r['kind'] for r in results})]
    rows.append(('slow, out of reach', [r for r in results if r['slow_and_out_of_reach']]))
    out = ['| paths | n | h ≥ 0 throughout | min clearance [m] | protective stops | shutdowns (above margin) | '
           'paths with contact | contacts while the robot moved toward the head | task error vs unsupervised, '
           'unscaled ticks [mm] |', '|---|---|---|---|---|---|---|---|---|']
    for name, rs in rows:
        if not rs:
            continue
        out.append(f"| {name} | {len(rs)} | {np.mean([r['h_nonneg'] for r in rs]):.2f} | "
                   f"{min(r['clearance_min_m'] for r in rs):.3f} | {sum(r['protective_stops'] for r in rs)} | "
                   f"{sum(r['shutdowns'] for r in rs)} ({sum(r['shutdowns_above_margin'] for r in rs)}) | "
                   f"{sum(r['contact_ticks'] > 0 for r in rs)} | {sum(r['contact_toward_ticks'] > 0 for r in rs)} | "
                   f"{max(r['task_error_vs_unsupervised_mm'] for r in rs):.3g} |")
    return out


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


def heads_main(argv) -> int:
    import argparse
    ap = argparse.ArgumentParser(prog='seed2 heads', description='the random head set on the paper task')
    ap.add_argument('--n', type=int, default=HEADS_N)
    ap.add_argument('--seed', type=int, default=HEADS_SEED)
    ap.add_argument('--workers', type=int, default=1)
    ap.add_argument('--out', type=Path)
    ap.add_argument('--no-ssm', action='store_true', help='layer 3 off (the supervisor\'s QP alone)')
    a = ap.parse_args(argv)
    params = [dict(seed=a.seed, index=i, ssm=not a.no_ssm) for i in range(a.n)]
    rows = None
    if a.out:
        a.out.mkdir(parents=True, exist_ok=True)
        rows = open(a.out / 'heads.jsonl', 'w')   # one row per finished path, as it finishes (in order)
    results = []
    if a.workers > 1:
        from concurrent.futures import ProcessPoolExecutor
        with ProcessPoolExecutor(a.workers) as ex:
            it = ex.map(run_one, params)
            for r in it:
                results.append(r)
                if rows:
                    rows.write(json.dumps(r) + '\n')
                    rows.flush()
    else:
        for x in params:
            results.append(run_one(x))
            if rows:
                rows.write(json.dumps(results[-1]) + '\n')
                rows.flush()
    if rows:
        rows.close()
    lines = heads_table(results)
    print('\n'.join(lines))
    if a.out:
        a.out.mkdir(parents=True, exist_ok=True)
        (a.out / 'heads.json').write_text(json.dumps(results, indent=2))
        (a.out / 'heads.md').write_text('\n'.join(lines) + '\n')
    return 0


def _experiment(exp: str, names: dict, out: Path, md: list, *, ros: bool, domain_id: int | None,
                duration: float | None, say=print) -> dict:
    """One experiment's three variants in process and (with ``ros``) through ROS on
    ``domain_id``; ``duration`` simulated seconds instead of the scenarios'."""
    delta = node_params(_scenario(names['ns_qp']))[1]['delta']
    report = {}
    say(f'seed2 {exp}: every variant in process')
    traces = {v: run_inprocess(v, exp, duration=duration) for v in names}
    res = {v: metrics(tr) for v, tr in traces.items()}
    chk = checks(traces, delta)
    (out / 'inprocess').mkdir(exist_ok=True)
    figures(traces, out / 'inprocess', f'{exp}, in process')
    md += _md(res, chk, f'{exp}: in process')
    report['inprocess'] = {'variants': res, 'checks': chk}
    if ros:
        from robot_impedance.experiments import scenario as runner
        from robot_impedance.model.robots import load_robot
        rtr, ok = {}, {}
        for v, name in names.items():
            say(f'seed2 {exp} {v}: through ROS')
            s = runner.run(name, out=out / f'{v}_ros', domain_id=domain_id, report=False, duration=duration)
            ok[v] = s['ok']
            cp, _ = node_params(_scenario(name))
            tr = ros_trace(out / f'{v}_ros' / 'bag', load_robot('panda').joint_names)
            errs = _pose_errors_from_bag(out / f'{v}_ros' / 'bag', cp)
            stamps = np.round(tr['t'] * 1e9).astype(np.int64)
            tr['e'] = np.array([errs.get(int(s), np.full(6, np.nan)) for s in stamps])
            tr['q_mid'] = traces[v]['q_mid']
            rtr[v] = tr
        rres = {v: metrics(tr) for v, tr in rtr.items()}
        rchk = checks(rtr, delta)
        rchk['runs_ok'] = ok
        rchk['joint_states_refused'] = int(sum(tr['refused'] for tr in rtr.values()))
        figures(rtr, out, f'{exp}, through ROS')
        md += _md(rres, rchk, f'{exp}: through ROS (every node a process, lockstep)')
        report['ros'] = {'variants': rres, 'checks': rchk}
    return report


def run(out: Path, *, ros: bool = True, domain_id: int | None = None, duration: float | None = None,
        experiments=None, say=print) -> dict:
    """The experiments (``experiments``: names of EXPERIMENTS, default all: the paper's
    approaching head, then the static head), each variant in process and, with ``ros``,
    through ROS; ``duration`` simulated seconds instead of the scenarios' (a shortened
    run). Writes figures, report.md and results.json into ``out``; returns the results
    keyed by experiment (plus ``figures``), what :func:`claims` reads."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    md = ['# Seed 2: SCBF supervisor on the Panda', '']
    report = {}
    for exp in (experiments or EXPERIMENTS):
        eout = out / exp
        eout.mkdir(exist_ok=True)
        report[exp] = _experiment(exp, EXPERIMENTS[exp], eout, md, ros=ros, domain_id=domain_id,
                                  duration=duration, say=say)
    from robot_impedance.experiments.seed1 import claims_markdown
    md += ['## Claims (the paper\'s experiment)', ''] + claims_markdown(claims(report))
    (out / 'report.md').write_text('\n'.join(md) + '\n')
    figs = sorted(out.glob('*/*.png')) or sorted(out.glob('*/inprocess/*.png'))   # ROS's if run
    report['figures'] = [str(f) for f in figs]
    (out / 'results.json').write_text(json.dumps(report, indent=2, default=str))
    return report


def main(argv=None) -> int:
    argv = sys.argv[1:] if argv is None else list(argv)
    if argv[:1] == ['heads']:
        return heads_main(argv[1:])
    a, out = experiment_cli('seed2', __doc__, argv, lambda ap: ap.add_argument(
        '--duration', type=float, help='simulated seconds per run (default the scenarios\')'))
    res = run(out, ros=not a.no_ros, domain_id=a.domain_id, duration=a.duration)
    print((out / 'report.md').read_text())
    print(f'written to {out}')
    ok = [v for e in EXPERIMENTS
          for v in ((res[e].get('ros') or {}).get('checks', {}).get('runs_ok', {}) or {}).values()]
    return 0 if all(ok) else 1


if __name__ == '__main__':
    sys.exit(main())

"""Seed 2: the SCBF supervisor keeps the Panda's links away from the operator's head.

    python -m robot_impedance.experiments.seed2 [--out DIR] [--no-ros]
    python -m robot_impedance.experiments.seed2 heads [--n 200] [--seed 0] [--workers 1]

Two experiments (EXPERIMENTS): ``paper``, the seed's (the tool moves A → B → A while
the null space optimises toward q_mid and the operator's head walks toward the elbow at
0.5 m/s during the first motion: config/scenarios/seed2_paper_<variant>.yaml), and
``static_head`` (the head stands beside the elbow from t = 0 while the null space
reconfigures, then leaves; the tool moves only after: config/scenarios/seed2_<variant>.yaml).
``heads`` runs the seeded random head set (head_trajectory.random_head_path) on the
paper's task with the supervisor, one independent run per path, and prints its table
(robot_impedance.experiments.seed2_heads).

Three variants, as in the seed's Fig. 4: no null-space motion (``no_ns``), null-space
compliance without the QP (``ns``), null-space compliance with the QP (``ns_qp``).
Each runs through ROS (every node a separate process, lockstep, a bag each:
config/scenarios/seed2_<variant>.yaml) and in process (the same core objects). The
report gives a table like the seed's Table I (time of highest risk, D_min, TTC), the
interval in which the barrier constraint was active, time histories like Fig. 3
(h_min, k_n + Δk_n, d_n + Δd_n) and Fig. 4 (‖q − q_mid‖), and the checks of the
issue: h_min ≥ 0 with the QP and < 0 without, main task unperturbed, tank ≥ δ,
positive gains, QP solve time (robot_impedance.experiments.seed2_report).
"""
from __future__ import annotations

import json
import math
import sys
import time
from pathlib import Path

import numpy as np

from robot_impedance.sim.scene import load_scene
from robot_impedance.sim.command import sanitize_command
from robot_impedance.sim.simulator import Simulator
from robot_impedance.safety.capsules import default_capsules
from robot_impedance.model.dynamics import Dynamics
from robot_impedance.sim.head_trajectory import load_yaml as load_head
from robot_impedance.control.laws import make_law
from robot_impedance.nodes.procs import experiment_cli
from robot_impedance.experiments.scenario import load_scenario
from robot_impedance.experiments.seed2_report import (
    checks, claims, figures, metrics, pose_errors_from_bag, report_section, ros_trace)

# run and claims: the interface of an experiment module (experiments.main_job).
__all__ = ['VARIANTS', 'EXPERIMENTS', 'run', 'claims', 'run_inprocess', 'main']

VARIANTS = {'no_ns': 'seed2_no_ns', 'ns': 'seed2_ns', 'ns_qp': 'seed2_ns_qp'}
EXPERIMENTS = {'paper': {v: f'seed2_paper_{v}' for v in VARIANTS}, 'static_head': VARIANTS}
# The seeded random head set on the paper's task (robot_impedance.experiments.seed2_heads).
HEADS_SEED = 0
HEADS_N = 200


def _scenario(name):
    return load_scenario(name)


def node_params(sc: dict):
    """(controller, supervisor) parameter snapshots as the nodes would hold them in a
    lockstep run of the scenario runner (each with its robot's defaults,
    config/robots/<robot>.yaml, under the scenario's; scenario.seed2_prediction: the
    supervisor mode, synchronous unless the scenario says predictive, and the
    controller's command limits for the supervisor's prediction). Raises ValueError for
    what the nodes refuse at start: an unknown parameter, a value out of its spec."""
    from robot_impedance.control.controller_params import PARAMS as CP, check_params
    from robot_impedance.control.params import check_snapshot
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
    # refused as the nodes refuse them at start (an unknown name, a value out of its spec)
    check_snapshot(CP, c, check=check_params, where='impedance_controller')
    check_snapshot(SP, s, where='scbf_supervisor')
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
    and its step on the state (SupervisorCore), the controller's answer to the state
    (ControllerCore, as the node: the law with the supervisor's delta, variant ns_qp
    only, and with the controller's ``speed_scaling`` the scale it follows, the task time
    of speed_scale.ScaleFollower, through its command limits), the simulator's step.
    `head`: a HeadTrajectory in place of the scenario's; `supervisor`, `controller`:
    parameters over the scenario's; `stop_at` [s]: a protective stop commanded from then
    on whatever layer 3 says (the stopping measurement, experiments/stopping.py; the
    controller follows the scales then, so the law must need the supervisor); `timings`: a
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
    from robot_impedance.control.controller_core import ControllerCore, NullSink
    # The controller's core (ControllerCore, as the node): with the controller's
    # ``speed_scaling`` (or ``stop_at``) its law is sampled at the task time of the scales
    # it follows, those the supervisor's core answered.
    c_scaling = bool(cp['speed_scaling']) and law.needs_supervisor or stop_at is not None
    if c_scaling and not law.needs_supervisor:
        raise ValueError(f'stop_at: law {cp["law"]} follows no speed scale (it needs no supervisor)')
    if c_scaling and stop_at is None and not sp['ssm']:
        # The supervisor publishes scbf/speed_scale only with layer 3 on: in the graph this
        # controller waits for a scale that never comes and stops (fault scale_silent).
        raise ValueError('the controller\'s speed_scaling follows the supervisor\'s scale, which it gives only '
                         'with ssm on: through ROS this controller would hold a protective stop (scale_silent)')
    sink = NullSink()
    # The controller's model is the supervisor core's object here (each node has its own,
    # of the same robot): both update it with the tick's state, the supervisor first.
    ccore = ControllerCore(sim.desc, {**cp, 'speed_scaling': c_scaling}, sink, dyn=core.dyn)
    law = ccore.law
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
        ccore.on_state(st.t_ns, lambda: (st.q, st.dq))   # the controller's answer, once its inputs came
        if law.needs_supervisor:
            ccore.on_delta(st.t_ns, float(a.z[0]), float(a.z[1]))
        if c_scaling:
            ccore.on_scale(st.t_ns, scale, float(stop))   # (in process layer 3's scale is never lost)
        if sink.stamp != st.t_ns:   # never the previous tick's torque: the core refused an input of this one
            raise RuntimeError(f'the controller core did not answer the state at t = {t:.6f} s')
        tau = sink.tau
        tau_c, s_c = ccore.follower.last if c_scaling else (t, 1.0)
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
        if sink.stamp != st.t_ns:   # never the previous tick's torque: the core refused an input of this one
            raise RuntimeError(f'the controller core did not answer the state at t = {t:.6f} s')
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
    md += report_section(res, chk, f'{exp}: in process')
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
            errs = pose_errors_from_bag(out / f'{v}_ros' / 'bag', cp)
            stamps = np.round(tr['t'] * 1e9).astype(np.int64)
            tr['e'] = np.array([errs.get(int(s), np.full(6, np.nan)) for s in stamps])
            tr['q_mid'] = traces[v]['q_mid']
            rtr[v] = tr
        rres = {v: metrics(tr) for v, tr in rtr.items()}
        rchk = checks(rtr, delta)
        rchk['runs_ok'] = ok
        rchk['joint_states_refused'] = int(sum(tr['refused'] for tr in rtr.values()))
        figures(rtr, out, f'{exp}, through ROS')
        md += report_section(rres, rchk, f'{exp}: through ROS (every node a process, lockstep)')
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
        from robot_impedance.experiments.seed2_heads import heads_main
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

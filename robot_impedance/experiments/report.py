"""Report tool: a bag -> PNG figures of JointState topics + a metrics table (md and JSON).

Run::

    python -m robot_impedance.experiments.report bags/run1 --out out/run1 [--topic /joint_states]
        [--joints panda_joint1 ...] [--recover]

Writes into ``--out``: ``metrics.json``, ``metrics.md`` and, per JointState topic,
``<topic>_joints.png`` (one row per joint, one column per field the topic carries:
position, velocity, effort vs time) and, for a topic with positions,
``<topic>_drift.png`` (q - q(0) per joint). No figure without data is written.

Simulated time: every time axis, duration and rate comes from the messages' header
stamps (the simulated time the publisher stamped; a state re-sent in lockstep counts
once). The recorder's receive times (wall clock) give only the separately labelled
"receive rate [Hz, wall clock]".

Only the robot's messages count: on a JointState topic a message whose joint names
are not the robot's (``--robot``, or the known robot ``/joint_states`` carries; the
supervisor's ``/scbf/state`` its named fields) is refused, counted per topic
(``refused``) and in the headline, and never enters a number or a plot.

A report ``kind`` (a scenario's ``report:`` key) adds a headline and its checks
(each shown as PASS or FAILED): ``joint_hold`` (gravity compensation: drift of the
measured joint state, effort peaks), ``seed1`` (task error peak/RMS over the contact
interval and after release, momentum residual against the true τ_ext), ``seed2``
(h_min, D_min, TTC, safety shutdown, ‖q − q_mid‖), ``comanip`` (length error e,
execution time H, contact force). An unknown kind is an error naming the known ones.
Register more with :func:`register_kind`.

The pieces are small so that later scenarios can compose their own reports:
loaders (:func:`load_joint_states`, :func:`topic_times`), metric functions that take
arrays (:func:`joint_state_metrics`, :func:`topic_metrics`), plotting functions that
draw on a given matplotlib Axes (:func:`plot_field`, :func:`plot_drift`) or build a
whole Figure (:func:`joint_grid_figure`, :func:`drift_figure`), and writers
(:func:`save_figure`, :func:`metrics_markdown`, :func:`write_metrics`).
The loaders, metrics and tables live in :mod:`~robot_impedance.experiments.report_data`,
the figures in :mod:`~robot_impedance.experiments.report_figures`; this module
re-exports them and holds the report kinds and the command.

Figures are built with ``matplotlib.figure.Figure`` (Agg canvas, no pyplot state), so
this works headless and does not touch the caller's backend. Time axes are simulated
seconds (header stamps), so topics of one bag line up and an event of the scene
(a contact at 1.7 s) is plotted at its scene time.
"""

from __future__ import annotations

import argparse
import os
import re
import sys
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from robot_impedance.experiments.report_data import (  # noqa: F401 - re-exported (__all__)
    FIELDS, JOINT_STATE, SIM_TIME_LABEL, UNITS, _json_safe, _named_value_topics, bag_start_ns, expected_names,
    joint_state_metrics, joint_state_topics, load_joint_states, metrics_markdown, robot_joint_names,
    topic_metrics, topic_times, write_metrics)
from robot_impedance.experiments.report_figures import (  # noqa: F401 - re-exported (__all__)
    drift_figure, has_data, joint_grid_figure, plot_drift, plot_field, save_figure)
from robot_impedance.io import bag


__all__ = [
    'FIELDS',
    'KINDS',
    'Report',
    'bag_start_ns',
    'drift_figure',
    'joint_grid_figure',
    'joint_state_metrics',
    'joint_state_topics',
    'load_joint_states',
    'main',
    'metrics_markdown',
    'check_kind',
    'expected_names',
    'robot_joint_names',
    'plot_drift',
    'plot_field',
    'register_kind',
    'save_figure',
    'topic_metrics',
    'topic_times',
    'write_metrics',
    'write_report',
]


# --------------------------------------------------------------------------------------
# All together
# --------------------------------------------------------------------------------------

@dataclass(frozen=True)
class Report:
    metrics: dict[str, Any]
    metrics_json: Path
    metrics_md: Path
    figures: tuple[Path, ...]

    @property
    def ok(self) -> bool:
        """Every check of the headline passed (True without a kind)."""
        return bool(self.metrics.get('ok', True))

    def as_dict(self) -> dict[str, Any]:
        """Paths and headline, JSON-ready (e.g. for a scenario's summary.json)."""
        return {'kind': self.metrics.get('kind'), 'ok': self.ok, 'headline': self.metrics.get('headline'),
                'metrics_json': str(self.metrics_json), 'metrics_md': str(self.metrics_md),
                'figures': [str(p) for p in self.figures]}


@dataclass(frozen=True)
class Context:
    """What a report kind computes its headline from: the metrics so far, the
    JointState series (the robot's messages only), the bag, and the scenario's node
    parameters (``{executable: params}``, empty when unknown)."""

    metrics: dict[str, Any]
    series: dict[str, bag.JointStateSeries]
    bag_path: Path
    params: dict[str, dict[str, Any]]
    robot_names: tuple[str, ...] | None


Headline = Callable[[Context], dict[str, Any]]
KINDS: dict[str, Headline] = {}
"""Report kinds: name -> function(Context) -> headline dict (its ``checks``: name ->
{value, needs, ok})."""


def register_kind(name: str) -> Callable[[Headline], Headline]:
    """Decorator adding a report kind (a headline computed from a :class:`Context`)."""
    def add(func: Headline) -> Headline:
        KINDS[name] = func
        return func
    return add


def check_kind(kind: str | None) -> None:
    """Raise ValueError naming the known kinds unless ``kind`` is one (or None)."""
    if kind is not None and kind not in KINDS:
        raise ValueError(f'unknown report kind {kind!r}; known: {", ".join(sorted(KINDS))}')


def check(value: Any, ok: bool | None, needs: str) -> dict[str, Any]:
    """One check of a headline; ``ok`` None (not computable) counts as failed."""
    return {'value': value, 'needs': needs, 'ok': bool(ok) if ok is not None else False}


@register_kind('joint_hold')
def _joint_hold(ctx: Context) -> dict[str, Any]:
    """How still the arm stayed: drift of the measured joint state, and effort peaks."""
    js = ctx.metrics['joint_states']
    state = '/joint_states' if '/joint_states' in js else next(iter(js), None)
    head: dict[str, Any] = {'state_topic': state}
    if state is not None:
        m = js[state]
        finals = [abs(j['final_drift']) for j in m['joints'].values()
                  if j['final_drift'] is not None]
        head.update({'max_drift_rad': m['max_drift'], 'max_drift_joint': m['max_drift_joint'],
                     'max_final_drift_rad': max(finals) if finals else None,
                     'duration_s': m['duration_s'], 'samples': m['samples']})
    head['max_abs_effort'] = {topic: m['max_abs_effort'] for topic, m in js.items()}
    head['checks'] = {'joint states recorded': check(head.get('samples'), bool(head.get('samples')), '> 0')}
    return head


def _stamped(samples: Sequence[tuple[int, Any]]) -> dict[int, Any]:
    """{header stamp ns: message}, the last message of a stamp winning."""
    return {int(m.header.stamp.sec) * 1_000_000_000 + int(m.header.stamp.nanosec): m for _, m in samples}


def _states(ctx: Context) -> tuple[np.ndarray, np.ndarray]:
    """The robot's states, one per stamp: (stamps ns, q)."""
    js = ctx.series['/joint_states']
    stamps, first = np.unique(js.stamp_ns, return_index=True)
    return stamps, js.position[first]


def _efforts_at(ctx: Context, topic: str, stamps: np.ndarray) -> np.ndarray | None:
    """A JointState topic's efforts at the given stamps (NaN where none)."""
    s = ctx.series.get(topic)
    if s is None or not len(s):
        return None
    row = {int(st): k for k, st in enumerate(s.stamp_ns)}
    out = np.full((len(stamps), s.effort.shape[1]), np.nan)
    for i, st in enumerate(stamps):
        k = row.get(int(st))
        if k is not None:
            out[i] = s.effort[k]
    return out


@register_kind('seed1')
def _seed1(ctx: Context) -> dict[str, Any]:
    """Seed 1, §2.4: the task error over the contact interval and after release, and
    the momentum residual against the true τ_ext, by seed1.metrics (the function the
    experiment reports with) on the recorded run."""
    from types import SimpleNamespace

    from robot_impedance.sim.scene import load_scene

    from robot_impedance.experiments import seed1
    p = seed1.controller_params({'nodes': ctx.params}) if ctx.params.get('impedance_controller') else None
    if p is None or '/joint_states' not in ctx.series or not len(ctx.series['/joint_states']):
        return {'checks': {'run recorded with its parameters': check(None, False, 'joint_states and x_d')}}
    stamps, q = _states(ctx)
    poses = _stamped(bag.read_bag(ctx.bag_path, ['/ee_pose'])['/ee_pose'])
    x = np.array([[poses[int(s)].pose.position.x, poses[int(s)].pose.position.y, poses[int(s)].pose.position.z]
                  if int(s) in poses else [np.nan] * 3 for s in stamps])
    tau_ext = _efforts_at(ctx, '/sim/external_torque', stamps)
    r = _efforts_at(ctx, '/external_torque', stamps)
    tau_hat = _efforts_at(ctx, '/task_observer/external_torque', stamps)
    ok = np.isfinite(x).all(axis=1) & (np.isfinite(tau_ext).all(axis=1) if tau_ext is not None else False)
    if r is not None:
        ok &= np.isfinite(r).all(axis=1)
    tr = SimpleNamespace(t=stamps[ok] * 1e-9, q=q[ok], x=x[ok], tau_ext=tau_ext[ok] if tau_ext is not None else None,
                         r=r[ok] if r is not None else None,
                         tau_hat=tau_hat[ok] if tau_hat is not None and np.isfinite(tau_hat[ok]).all() else None)
    scene = load_scene(ctx.params['sim_bridge'].get('scene'))
    k_i = float(np.mean(ctx.params.get('torque_observer', {}).get('K_I', 8.0)))
    m = seed1.metrics(tr, p, scene, k_i=k_i) if tr.tau_ext is not None and len(tr.t) else {'contact': None}
    head = {'law': p['law'], 'states': int(ok.sum()), 'contact_interval_s': m.get('contact')}
    for key in ('task_error_peak_mm', 'task_error_rms_mm', 'task_error_after_release_max_mm', 'task_error_final_mm',
                'tau_ext_peak_norm_Nm', 'residual_vs_filtered_max_rel', 'residual_non_external_rms_Nm',
                'residual_non_external_max_Nm'):
        if key in m:
            head[key] = m[key]
    if tr.r is not None and tr.tau_ext is not None and len(tr.t):
        head['residual_vs_true_tau_ext_max_Nm'] = float(np.linalg.norm(tr.r - tr.tau_ext, axis=1).max())
    head['checks'] = {
        'contact seen': check(m.get('contact'), m.get('contact') is not None, 'τ_ext ≠ 0 in the run'),
        'task error bounded over contact': check(m.get('task_error_peak_mm'),
                                                 m.get('task_error_peak_mm') is not None
                                                 and m['task_error_peak_mm'] < 10.0, '< 10 mm'),
    }
    return head


@register_kind('seed2')
def _seed2(ctx: Context) -> dict[str, Any]:
    """Seed 2: h_min, D_min and TTC at the highest-risk instant, the safety shutdown,
    ‖q − q_mid‖, by seed2_report.metrics (the experiment's own) on the recorded run."""
    from robot_impedance.experiments import seed2, seed2_report
    from robot_impedance.model.robots import load_robot
    if not ctx.series.get('/joint_states') or not ctx.series.get('/scbf/state') \
            or not len(ctx.series['/scbf/state']) or not len(ctx.series['/joint_states']):
        return {'checks': {'supervisor state recorded': check(None, False, 'joint_states and scbf/state')}}
    desc = load_robot(ctx.params.get('scbf_supervisor', {}).get('robot', 'panda'))
    tr = seed2_report.ros_trace(ctx.bag_path, desc.joint_names)
    tr['q_mid'] = 0.5 * (np.asarray(desc.q_lower) + np.asarray(desc.q_upper))
    tr['e'] = np.zeros((len(tr['t']), 6))
    if 'impedance_controller' in ctx.params and ctx.params['impedance_controller'].get('pose_waypoints'):
        cp, _ = seed2.node_params({'nodes': {**ctx.params, 'scbf_supervisor': ctx.params.get('scbf_supervisor', {})}})
        errs = seed2_report.pose_errors_from_bag(ctx.bag_path, cp)
        stamps = np.round(tr['t'] * 1e9).astype(np.int64)
        tr['e'] = np.array([errs.get(int(s), np.full(6, np.nan)) for s in stamps])
    m = seed2_report.metrics(tr)
    applied = ctx.params.get('impedance_controller', {}).get('nullspace') == 'scbf'
    head = {'supervisor_gains_applied': applied}
    for key in ('h_min_min', 'time_of_highest_risk_s', 'D_min_m', 'TTC_s', 'constraint_active_interval_s',
                'shutdown', 'q_minus_qmid_final', 'tank_min_J', 'pos_error_max_mm'):
        head[key] = m.get(key)
    head['checks'] = {'no safety shutdown': check(m['shutdown'], not m['shutdown'], 'no shutdown latched')}
    if applied:
        head['checks']['h_min ≥ 0 (safe set kept)'] = check(m['h_min_min'], m['h_min_min'] >= 0, '≥ 0')
    return head


@register_kind('comanip')
def _comanip(ctx: Context) -> dict[str, Any]:
    """Seed 1, §3: the length error e, the execution time H and the contact force of
    the writing task (comanip.writing_metrics, as the experiment computes them)."""
    from robot_impedance.sim.scene import load_scene

    from robot_impedance.experiments import comanip
    if not ctx.series.get('/joint_states') or not len(ctx.series['/joint_states']):
        return {'checks': {'joint states recorded': check(None, False, '> 0')}}
    scene = load_scene(ctx.params['sim_bridge'].get('scene'))
    m = comanip.bag_writing_metrics(ctx.bag_path, scene, ctx.robot_names)
    head = {k: m.get(k) for k in ('e_m', 'H_s', 'l_d_m', 'l_e_m', 'force_mean_N', 'force_peak_N',
                                  'deviation_rms_mm', 'completed')}
    head['checks'] = {'writing completed': check(m.get('completed'), m.get('completed'), 'path end reached')}
    return head


def _slug(topic: str) -> str:
    return re.sub(r'[^A-Za-z0-9]+', '_', topic).strip('_') or 'root'


def write_report(
    bag_path: str | os.PathLike[str],
    out: str | os.PathLike[str],
    *,
    topics: Sequence[str] | None = None,
    joints: Sequence[str] | None = None,
    kind: str | None = None,
    robot: str | None = None,
    params: Mapping[str, Mapping[str, Any]] | None = None,
) -> Report:
    """Figures and metrics of a bag.

    Args:
        bag_path: rosbag2 directory.
        out: output directory (created).
        topics: JointState topics to plot and analyse (a leading ``/`` is added if
            missing); default all of them.
        joints: joint names (columns), matched by name; default the robot's.
        kind: a key of :data:`KINDS` adding a headline and its checks, or None.
        robot: the robot whose messages count (default: the known robot whose joints
            /joint_states carries); another robot's messages are refused and counted.
        params: the scenario's node parameters (``{executable: params}``), for kinds
            that need them (seed1's x_d, the scene).

    Raises:
        ValueError: unknown kind (the message names the known ones).
        bag.BagError: unreadable bag, or a topic that is not JointState.
    """
    check_kind(kind)
    bag_path = Path(bag_path)
    out = Path(out)
    if topics is not None:
        topics = [t if t.startswith('/') else '/' + t for t in topics]
    types = bag.topic_types(bag_path)
    stamps = bag.topic_stamps(bag_path)
    if topics is None:
        topics = [t for t in sorted(types) if types[t] == JOINT_STATE]
    if missing := [t for t in topics if t not in types]:
        raise bag.BagError(f'{bag_path} has no topic {missing}; it has {sorted(types)}')
    if bad := {t: types[t] for t in topics if types[t] != JOINT_STATE}:
        raise bag.BagError(f'not JointState topics of {bag_path}: {bad}')
    all_js = [t for t in sorted(types) if types[t] == JOINT_STATE]
    data = bag.read_bag(bag_path, sorted(set(all_js) | set(topics))) if all_js else {}
    robot_names = robot_joint_names(data, robot)
    every = {}
    for t in data:
        expect = expected_names(t, data[t], robot_names)
        cols = expect if joints is None or t in _named_value_topics() else [n for n in joints
                                                                            if expect is None or n in expect]
        every[t] = bag.joint_state_series(data[t], cols, expect=expect, strict=False)
    series = {t: every[t] for t in topics}
    refused = {t: s.refused for t, s in every.items()}
    # Accepted messages only: the robot's stamps (another robot's never set a time).
    for t, s in every.items():
        stamps[t] = (np.sort(s.t_ns), s.stamp_ns)
    total = sum(len(v[0]) for v in stamps.values())
    sim = [v[1] for v in stamps.values() if v[1] is not None and len(v[1])]
    logs = [v[0] for v in stamps.values() if len(v[0])]
    s0 = min((int(v.min()) for v in sim), default=0)
    s1 = max((int(v.max()) for v in sim), default=s0)
    w0 = min((int(v[0]) for v in logs), default=0)
    w1 = max((int(v[-1]) for v in logs), default=w0)
    metrics: dict[str, Any] = {
        'bag': {'path': str(bag_path), 'message_count': total, 'duration_s': (s1 - s0) * 1e-9,
                'start_s': s0 * 1e-9, 'wall_duration_s': (w1 - w0) * 1e-9, 'start_ns': w0},
        'robot_joints': list(robot_names) if robot_names else None,
        'topics': topic_metrics(stamps, types, refused),
        'joint_states': {t: joint_state_metrics(s) for t, s in series.items()},
        'kind': kind,
        'headline': None,
        'ok': True,
    }
    if kind is not None:
        ctx = Context(metrics, every, bag_path, {k: dict(v) for k, v in (params or {}).items()}, robot_names)
        head = KINDS[kind](ctx)
        head['messages_refused'] = int(sum(refused.values()))
        metrics['headline'] = _json_safe(head)
        metrics['ok'] = all(c['ok'] for c in (head.get('checks') or {}).values())
    figures = []
    for topic, s in series.items():
        if not len(s) or not any(has_data(s, f) for f in FIELDS):
            continue
        figures.append(save_figure(joint_grid_figure(s, title=f'{topic} (simulated time)'),
                                   out / f'{_slug(topic)}_joints.png'))
        if has_data(s, 'position'):
            figures.append(save_figure(drift_figure(s, title=f'{topic}: drift (simulated time)'),
                                       out / f'{_slug(topic)}_drift.png'))
    js, md = write_metrics(metrics, out)
    return Report(metrics, js, md, tuple(figures))


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the ``report`` executable."""
    parser = argparse.ArgumentParser(
        prog='report', description='Plots and a metrics table (md + json) of a rosbag2 bag.')
    parser.add_argument('bag', type=Path, help='rosbag2 directory (MCAP)')
    parser.add_argument('--out', type=Path, required=True, help='output directory')
    parser.add_argument('--topic', action='append', dest='topics',
                        help='JointState topic to report (repeatable); default all')
    parser.add_argument('--joints', nargs='+', help='joint names (columns); default the robot\'s')
    parser.add_argument('--kind', choices=sorted(KINDS), help='add the headline of a report kind')
    parser.add_argument('--robot', help='the robot whose messages count (default: the known robot on '
                        '/joint_states); other joint names are refused and counted')
    parser.add_argument('--scenario', help='the scenario the bag is from (its node parameters, for --kind)')
    parser.add_argument('--recover', action='store_true',
                        help='first make a bag whose recorder was killed readable (in place)')
    args = parser.parse_args(argv)
    try:
        if args.recover and not bag.bag_is_complete(args.bag):
            counts = bag.recover_bag(args.bag)
            print(f'recovered {sum(counts.values())} messages: {counts}')
        params = None
        if args.scenario:
            from robot_impedance.experiments.scenario import load_scenario
            params = load_scenario(args.scenario)['nodes']
        report = write_report(args.bag, args.out, topics=args.topics, joints=args.joints,
                              kind=args.kind, robot=args.robot, params=params)
    except (bag.BagError, FileNotFoundError, ValueError) as exc:
        print(f'report: {exc}', file=sys.stderr)
        return 2
    print(f'wrote {report.metrics_md}, {report.metrics_json}'
          + ''.join(f', {p}' for p in report.figures))
    if not report.ok:
        print('report: a check FAILED (see the headline)', file=sys.stderr)
        return 1
    return 0


if __name__ == '__main__':
    sys.exit(main())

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

Figures are built with ``matplotlib.figure.Figure`` (Agg canvas, no pyplot state), so
this works headless and does not touch the caller's backend. Time axes are simulated
seconds (header stamps), so topics of one bag line up and an event of the scene
(a contact at 1.7 s) is plotted at its scene time.
"""

from __future__ import annotations

import argparse
import functools
import json
import math
import os
import re
import sys
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from matplotlib.axes import Axes
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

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

FIELDS = ('position', 'velocity', 'effort')
UNITS = {'position': 'rad', 'velocity': 'rad/s', 'effort': 'N m'}  # m, m/s, N if prismatic
JOINT_STATE = 'sensor_msgs/msg/JointState'
SIM_TIME_LABEL = 'simulated time [s] (header stamps)'


# --------------------------------------------------------------------------------------
# Loading
# --------------------------------------------------------------------------------------

def joint_state_topics(path: str | os.PathLike[str]) -> list[str]:
    """Topics of type sensor_msgs/msg/JointState, sorted."""
    return sorted(t for t, typ in bag.topic_types(path).items() if typ == JOINT_STATE)


def topic_times(path: str | os.PathLike[str]) -> dict[str, np.ndarray]:
    """``{topic: int64 log times in ns}`` for every topic, without decoding messages."""
    from rosbags.rosbag2 import Reader

    path = Path(path)
    bag.topic_counts(path)  # refuses an incomplete bag with a clear message
    times: dict[str, list[int]] = {}
    with Reader(path) as reader:
        for conn in reader.connections:
            times.setdefault(conn.topic, [])
        for conn, t_ns, _ in reader.messages():
            times[conn.topic].append(t_ns)
    return {t: np.asarray(v, dtype=np.int64) for t, v in times.items()}


def bag_start_ns(times: Mapping[str, np.ndarray]) -> int:
    """The earliest log time over all topics (0 for an empty bag)."""
    firsts = [int(v[0]) for v in times.values() if len(v)]
    return min(firsts) if firsts else 0


def load_joint_states(
    path: str | os.PathLike[str],
    topics: Sequence[str] | None = None,
    names: Sequence[str] | None = None,
    *,
    robot: str | None = None,
) -> dict[str, bag.JointStateSeries]:
    """``{topic: JointStateSeries}`` of the given (default: all) JointState topics,
    each message checked against the names its topic must carry
    (:func:`expected_names`): another robot's are refused and counted."""
    topics = list(topics) if topics is not None else joint_state_topics(path)
    data = bag.read_bag(path, topics) if topics else {}
    robot_names = robot_joint_names(data, robot)
    out = {}
    for t in topics:
        expect = expected_names(t, data[t], robot_names)
        cols = names if names is not None else expect
        if names is not None and expect is not None and not set(names) <= set(expect):
            cols = [n for n in names if n in expect]
        out[t] = bag.joint_state_series(data[t], cols, expect=expect, strict=False)
    return out


# JointState topics that carry named values, not the robot's joints.
def _named_value_topics() -> dict[str, tuple[str, ...]]:
    from robot_impedance.nodes.supervisor_node import STATE_FIELDS
    return {'/scbf/state': tuple(STATE_FIELDS)}


def robot_joint_names(data: Mapping[str, Sequence[tuple[int, Any]]],
                      robot: str | None = None) -> tuple[str, ...] | None:
    """The robot's joint names: those of ``robot`` when given, else of the known robot
    (robots.ROBOT_NAMES) whose joints the most ``/joint_states`` messages carry; None when
    no known robot's are there."""
    from robot_impedance.model.robots import ROBOT_NAMES
    if robot is not None:
        return _joint_names_of(robot)
    samples = data.get('/joint_states') or next((v for k, v in sorted(data.items())
                                                 if k not in _named_value_topics()), [])
    best, votes = None, 0
    for name in ROBOT_NAMES:
        want = frozenset(_joint_names_of(name))
        n = sum(1 for _, m in samples if frozenset(str(x) for x in m.name) == want)
        if n > votes:
            best, votes = _joint_names_of(name), n
    return best


@functools.lru_cache(maxsize=None)
def _joint_names_of(robot: str) -> tuple[str, ...]:
    from robot_impedance.model.robots import load_robot
    return tuple(load_robot(robot).joint_names)


def expected_names(topic: str, samples: Sequence[tuple[int, Any]],
                   robot_names: Sequence[str] | None) -> tuple[str, ...] | None:
    """The joint names every message of ``topic`` must carry: the supervisor's fields
    on /scbf/state, else the robot's (None: nothing known, every message kept)."""
    named = _named_value_topics()
    if topic in named:
        return named[topic]
    return tuple(robot_names) if robot_names is not None else None


# --------------------------------------------------------------------------------------
# Metrics (arrays in, plain dicts out; NaN/absent -> None so that JSON stays valid)
# --------------------------------------------------------------------------------------

def _finite_or_none(x: float) -> float | None:
    return float(x) if x is not None and math.isfinite(x) else None


def _nanmax_abs(a: np.ndarray) -> np.ndarray:
    """Column-wise max |a| ignoring NaN; NaN for an all-NaN column."""
    out = np.full(a.shape[1], np.nan)
    ok = ~np.all(np.isnan(a), axis=0) if a.shape[0] else np.zeros(a.shape[1], bool)
    if ok.any():
        out[ok] = np.nanmax(np.abs(a[:, ok]), axis=0)
    return out


def _first_valid(a: np.ndarray) -> np.ndarray:
    """Per column, the first non-NaN value (NaN if none)."""
    out = np.full(a.shape[1], np.nan)
    for j in range(a.shape[1]):
        valid = np.flatnonzero(~np.isnan(a[:, j]))
        if valid.size:
            out[j] = a[valid[0], j]
    return out


def _rate(t_ns: np.ndarray) -> tuple[float, float | None]:
    """(duration s, mean rate Hz) of a time vector; equal times count once (a
    state re-sent in lockstep is one sample of simulated time)."""
    t = np.unique(np.asarray(t_ns))
    if len(t) < 2:
        return 0.0, None
    duration = float(t[-1] - t[0]) * 1e-9
    return duration, ((len(t) - 1) / duration if duration > 0 else None)


def _receive_rate(log_ns: np.ndarray) -> float | None:
    """Messages per wall-clock second at the recorder (receive times)."""
    if len(log_ns) < 2 or log_ns[-1] <= log_ns[0]:
        return None
    return (len(log_ns) - 1) / (float(log_ns[-1] - log_ns[0]) * 1e-9)


def topic_metrics(stamps: Mapping[str, tuple[np.ndarray, np.ndarray | None]], types: Mapping[str, str],
                  refused: Mapping[str, int] | None = None) -> dict[str, Any]:
    """Per topic: type, messages, messages refused (another robot's), duration and
    rate in simulated time (header stamps; None for a type without a header), and
    the receive rate in wall-clock time, labelled as such."""
    out = {}
    refused = refused or {}
    for topic in sorted(stamps):
        log_ns, st = stamps[topic]
        duration, rate = _rate(st) if st is not None else (None, None)
        out[topic] = {'type': types.get(topic), 'count': int(len(log_ns)), 'refused': int(refused.get(topic, 0)),
                      'duration_s': duration, 'rate_hz': _finite_or_none(rate),
                      'receive_rate_hz_wall': _finite_or_none(_receive_rate(log_ns))}
    return out


def joint_state_metrics(series: bag.JointStateSeries) -> dict[str, Any]:
    """Drift and extrema of one JointState series.

    Drift of joint j is q_j(t) - q_j(t0), t0 its first sample with a position.

    Returns:
        samples, refused (another robot's messages), duration_s and rate_hz in
        simulated time (stamps; re-sent states once); ``joints``: per joint max |drift|, final drift,
        max |velocity|, max |effort|; and the maxima over joints with the joint
        that attains them (``max_drift``, ``max_drift_joint``, ``max_abs_effort``,
        ``max_abs_effort_joint``, ``max_abs_velocity``, ``max_abs_velocity_joint``).
    """
    drift = series.position - _first_valid(series.position)
    max_drift = _nanmax_abs(drift)
    final = np.array([_last_valid(drift[:, j]) for j in range(drift.shape[1])])
    max_vel = _nanmax_abs(series.velocity)
    max_eff = _nanmax_abs(series.effort)
    duration, rate = _rate(series.stamp_ns)
    out: dict[str, Any] = {
        'samples': len(series),
        'refused': int(series.refused),
        'duration_s': duration,
        'rate_hz': _finite_or_none(rate),
        'joints': {
            name: {'max_abs_drift': _finite_or_none(max_drift[j]),
                   'final_drift': _finite_or_none(final[j]),
                   'max_abs_velocity': _finite_or_none(max_vel[j]),
                   'max_abs_effort': _finite_or_none(max_eff[j])}
            for j, name in enumerate(series.names)
        },
    }
    for key, values in (('max_drift', max_drift), ('max_abs_velocity', max_vel),
                        ('max_abs_effort', max_eff)):
        if np.isnan(values).all():
            out[key], out[f'{key}_joint'] = None, None
        else:
            j = int(np.nanargmax(values))
            out[key], out[f'{key}_joint'] = float(values[j]), series.names[j]
    return out


def _last_valid(column: np.ndarray) -> float:
    valid = np.flatnonzero(~np.isnan(column))
    return float(column[valid[-1]]) if valid.size else math.nan


# --------------------------------------------------------------------------------------
# Figures
# --------------------------------------------------------------------------------------

def has_data(series: bag.JointStateSeries, field: str) -> bool:
    """Whether any sample carries a value of ``field``."""
    values = getattr(series, field)
    return bool(values.size) and bool(np.isfinite(values).any())


def plot_field(ax: Axes, series: bag.JointStateSeries, field: str, *,
               joints: Sequence[str] | None = None) -> None:
    """Draw one field (position/velocity/effort) of the given joints vs simulated
    time (header stamps) on ``ax``."""
    if field not in FIELDS:
        raise ValueError(f'field must be one of {FIELDS}, got {field!r}')
    t = series.sim_seconds()
    values = getattr(series, field)
    for name in joints or series.names:
        ax.plot(t, values[:, series.column(name)], label=name, linewidth=0.9)
    ax.set_ylabel(f'{field} [{UNITS[field]}]')
    ax.grid(True, alpha=0.3)


def plot_drift(ax: Axes, series: bag.JointStateSeries) -> None:
    """Draw q_j(t) - q_j(t0) of every joint vs simulated time on ``ax``."""
    t = series.sim_seconds()
    drift = series.position - _first_valid(series.position)
    for j, name in enumerate(series.names):
        ax.plot(t, drift[:, j], label=name, linewidth=0.9)
    ax.set_ylabel(f'q - q(0) [{UNITS["position"]}]')
    ax.set_xlabel(SIM_TIME_LABEL)
    ax.grid(True, alpha=0.3)
    ax.legend(fontsize='small', ncol=2)


def joint_grid_figure(series: bag.JointStateSeries, *, title: str = '',
                      fields: Sequence[str] | None = None) -> Figure:
    """One row per joint, one column per field (default: each field the series
    carries), shared simulated-time axis."""
    fields = [f for f in FIELDS if has_data(series, f)] if fields is None else list(fields)
    if not fields:
        raise ValueError('no field with data to plot')
    n_rows, n_cols = max(len(series.names), 1), len(fields)
    height = 1.6 * n_rows + 0.9
    fig = Figure(figsize=(4.2 * n_cols, height))
    FigureCanvasAgg(fig)
    # fixed margins: a layout engine costs seconds on a 7 x 3 grid
    fig.subplots_adjust(left=0.09, right=0.99, bottom=0.5 / height, top=1 - 0.75 / height,
                        hspace=0.15, wspace=0.28)
    axes = fig.subplots(n_rows, n_cols, sharex=True, squeeze=False)
    for r, name in enumerate(series.names):
        for c, field in enumerate(fields):
            ax = axes[r, c]
            plot_field(ax, series, field, joints=[name])
            ax.set_ylabel(f'{name}\n[{UNITS[field]}]' if c == 0 else f'[{UNITS[field]}]',
                          fontsize='small')
            if r == 0:
                ax.set_title(field)
    for ax in axes[-1]:
        ax.set_xlabel(SIM_TIME_LABEL)
    if title:
        fig.suptitle(title, y=1 - 0.12 / height, va='top')
    return fig


def drift_figure(series: bag.JointStateSeries, *, title: str = '') -> Figure:
    if not has_data(series, 'position'):
        raise ValueError('no positions: no drift to plot')
    fig = Figure(figsize=(8, 4), layout='constrained')
    FigureCanvasAgg(fig)
    plot_drift(fig.subplots(), series)
    if title:
        fig.suptitle(title)
    return fig


def save_figure(fig: Figure, path: str | os.PathLike[str], *, dpi: int = 110) -> Path:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=dpi)
    return path


# --------------------------------------------------------------------------------------
# Tables
# --------------------------------------------------------------------------------------

def _fmt(x: Any, digits: int = 4) -> str:
    if x is None:
        return '-'
    if isinstance(x, float):
        return f'{x:.{digits}g}'
    return str(x)


def checks_markdown(checks: Mapping[str, Mapping[str, Any]]) -> list[str]:
    """A checks table: each check PASS or FAILED, with its value and what it needs."""
    if not checks:
        return []
    lines = ['| check | value | needs | result |', '| --- | --- | --- | --- |']
    for name, c in checks.items():
        lines.append(f'| {name} | {_fmt(c.get("value"))} | {c.get("needs", "")} | '
                     f'{"PASS" if c.get("ok") else "**FAILED**"} |')
    return lines + ['']


def metrics_markdown(metrics: Mapping[str, Any]) -> str:
    """Markdown tables of what :func:`write_report` computes."""
    b = metrics['bag']
    lines = [f'# Report: {b["path"]}', '']
    if metrics.get('kind'):
        verdict = 'all checks pass' if metrics.get('ok') else '**a check FAILED**'
        lines += [f'## Headline ({metrics["kind"]}): {verdict}', '']
        head = metrics.get('headline') or {}
        lines += ['| metric | value |', '| --- | --- |']
        for key, value in head.items():
            if key == 'checks':
                continue
            if isinstance(value, Mapping):
                lines += [f'| {key} `{sub}` | {_fmt(v)} |' for sub, v in value.items()]
            else:
                lines.append(f'| {key} | {_fmt(value)} |')
        lines.append('')
        lines += checks_markdown(head.get('checks') or {})
    refused = sum(m.get('refused', 0) for m in metrics['topics'].values())
    lines += ['| bag | value |', '| --- | --- |',
              f'| messages | {b["message_count"]} |',
              f'| messages refused (not the robot\'s joint names) | {refused} |',
              f'| simulated duration [s] (header stamps) | {_fmt(b["duration_s"])} |',
              f'| simulated start [s] | {_fmt(b["start_s"])} |',
              f'| recording wall-clock duration [s] (receive times) | {_fmt(b["wall_duration_s"])} |', '',
              '## Topics', '',
              'Duration and rate in simulated time (distinct header stamps); the receive rate is the '
              'recorder\'s, in wall-clock time.', '',
              '| topic | type | messages | refused | duration [s, sim] | rate [Hz, sim] '
              '| receive rate [Hz, wall clock] |',
              '| --- | --- | ---: | ---: | ---: | ---: | ---: |']
    for topic, m in metrics['topics'].items():
        lines.append(f'| `{topic}` | {m["type"]} | {m["count"]} | {m["refused"]} | {_fmt(m["duration_s"])} '
                     f'| {_fmt(m["rate_hz"])} | {_fmt(m["receive_rate_hz_wall"])} |')
    for topic, js in metrics.get('joint_states', {}).items():
        lines += ['', f'## JointState `{topic}`', '',
                  f'{js["samples"]} samples over {_fmt(js["duration_s"])} s of simulated time '
                  f'({_fmt(js["rate_hz"])} Hz){"; " + str(js["refused"]) + " refused" if js["refused"] else ""}. '
                  f'Max drift from the initial configuration: {_fmt(js["max_drift"])} rad '
                  f'({js["max_drift_joint"] or "-"}); max |effort|: '
                  f'{_fmt(js["max_abs_effort"])} N m ({js["max_abs_effort_joint"] or "-"}).', '',
                  '| joint | max abs drift [rad] | final drift [rad] | max abs velocity [rad/s] '
                  '| max abs effort [N m] |',
                  '| --- | ---: | ---: | ---: | ---: |']
        for name, j in js['joints'].items():
            lines.append(f'| {name} | {_fmt(j["max_abs_drift"])} | {_fmt(j["final_drift"])} '
                         f'| {_fmt(j["max_abs_velocity"])} | {_fmt(j["max_abs_effort"])} |')
    return '\n'.join(lines) + '\n'


def write_metrics(metrics: Mapping[str, Any], out: str | os.PathLike[str]) -> tuple[Path, Path]:
    """Write ``metrics.json`` and ``metrics.md`` into ``out``; return their paths."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    js = out / 'metrics.json'
    md = out / 'metrics.md'
    js.write_text(json.dumps(_json_safe(metrics), indent=2, allow_nan=False) + '\n')
    md.write_text(metrics_markdown(metrics))
    return js, md


def _json_safe(o: Any) -> Any:
    if isinstance(o, Mapping):
        return {str(k): _json_safe(v) for k, v in o.items()}
    if isinstance(o, (list, tuple)):
        return [_json_safe(v) for v in o]
    if isinstance(o, np.ndarray):
        return _json_safe(o.tolist())
    if isinstance(o, (np.bool_, bool)):
        return bool(o)
    if isinstance(o, (np.integer,)):
        return int(o)
    if isinstance(o, (float, np.floating)):
        return _finite_or_none(float(o))
    return o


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
    ‖q − q_mid‖, by seed2.metrics (the experiment's own) on the recorded run."""
    from robot_impedance.experiments import seed2
    from robot_impedance.model.robots import load_robot
    if not ctx.series.get('/joint_states') or not ctx.series.get('/scbf/state') \
            or not len(ctx.series['/scbf/state']) or not len(ctx.series['/joint_states']):
        return {'checks': {'supervisor state recorded': check(None, False, 'joint_states and scbf/state')}}
    desc = load_robot(ctx.params.get('scbf_supervisor', {}).get('robot', 'panda'))
    tr = seed2.ros_trace(ctx.bag_path, desc.joint_names)
    tr['q_mid'] = 0.5 * (np.asarray(desc.q_lower) + np.asarray(desc.q_upper))
    tr['e'] = np.zeros((len(tr['t']), 6))
    if 'impedance_controller' in ctx.params and ctx.params['impedance_controller'].get('pose_waypoints'):
        cp, _ = seed2.node_params({'nodes': {**ctx.params, 'scbf_supervisor': ctx.params.get('scbf_supervisor', {})}})
        errs = seed2._pose_errors_from_bag(ctx.bag_path, cp)
        stamps = np.round(tr['t'] * 1e9).astype(np.int64)
        tr['e'] = np.array([errs.get(int(s), np.full(6, np.nan)) for s in stamps])
    m = seed2.metrics(tr)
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

"""Report tool: a bag -> PNG figures of JointState topics + a metrics table (md and JSON).

Run::

    python -m robot_impedance.report bags/run1 --out out/run1 [--topic /joint_states]
        [--joints panda_joint1 ...] [--recover]

Writes into ``--out``: ``metrics.json``, ``metrics.md`` and, per JointState topic,
``<topic>_joints.png`` (one row per joint: position, velocity, effort vs time) and
``<topic>_drift.png`` (q - q(0) per joint).

A report ``kind`` (a scenario's ``report:`` key) adds a headline to the metrics:
``joint_hold`` (gravity compensation: the arm should stay where it started) gives the
largest drift of ``/joint_states`` from its initial configuration and the largest
|effort| per JointState topic. Register more with :func:`register_kind`.

The pieces are small so that later scenarios can compose their own reports:
loaders (:func:`load_joint_states`, :func:`topic_times`), metric functions that take
arrays (:func:`joint_state_metrics`, :func:`topic_metrics`), plotting functions that
draw on a given matplotlib Axes (:func:`plot_field`, :func:`plot_drift`) or build a
whole Figure (:func:`joint_grid_figure`, :func:`drift_figure`), and writers
(:func:`save_figure`, :func:`metrics_markdown`, :func:`write_metrics`).

Figures are built with ``matplotlib.figure.Figure`` (Agg canvas, no pyplot state), so
this works headless and does not touch the caller's backend. Time axes are seconds
since the bag's first message (log time), so topics of one bag line up.
"""

from __future__ import annotations

import argparse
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

from robot_impedance import bag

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
) -> dict[str, bag.JointStateSeries]:
    """``{topic: JointStateSeries}`` of the given (default: all) JointState topics."""
    topics = list(topics) if topics is not None else joint_state_topics(path)
    data = bag.read_bag(path, topics) if topics else {}
    return {t: bag.joint_state_series(data[t], names) for t in topics}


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
    """(duration s, mean rate Hz) of a sorted time vector."""
    if len(t_ns) < 2:
        return 0.0, None
    duration = float(t_ns[-1] - t_ns[0]) * 1e-9
    return duration, ((len(t_ns) - 1) / duration if duration > 0 else None)


def topic_metrics(times: Mapping[str, np.ndarray], types: Mapping[str, str]) -> dict[str, Any]:
    """Per topic: type, message count, duration (s, first to last), mean rate (Hz)."""
    out = {}
    for topic in sorted(times):
        duration, rate = _rate(times[topic])
        out[topic] = {'type': types.get(topic), 'count': int(len(times[topic])),
                      'duration_s': duration, 'rate_hz': _finite_or_none(rate)}
    return out


def joint_state_metrics(series: bag.JointStateSeries) -> dict[str, Any]:
    """Drift and extrema of one JointState series.

    Drift of joint j is q_j(t) - q_j(t0), t0 its first sample with a position.

    Returns:
        samples, duration_s, rate_hz; ``joints``: per joint max |drift|, final drift,
        max |velocity|, max |effort|; and the maxima over joints with the joint
        that attains them (``max_drift``, ``max_drift_joint``, ``max_abs_effort``,
        ``max_abs_effort_joint``, ``max_abs_velocity``, ``max_abs_velocity_joint``).
    """
    drift = series.position - _first_valid(series.position)
    max_drift = _nanmax_abs(drift)
    final = np.array([_last_valid(drift[:, j]) for j in range(drift.shape[1])])
    max_vel = _nanmax_abs(series.velocity)
    max_eff = _nanmax_abs(series.effort)
    duration, rate = _rate(series.t_ns)
    out: dict[str, Any] = {
        'samples': len(series),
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

def plot_field(ax: Axes, series: bag.JointStateSeries, field: str, *,
               t0_ns: int | None = None, joints: Sequence[str] | None = None) -> None:
    """Draw one field (position/velocity/effort) of the given joints vs time on ``ax``."""
    if field not in FIELDS:
        raise ValueError(f'field must be one of {FIELDS}, got {field!r}')
    t = series.seconds(t0_ns)
    values = getattr(series, field)
    for name in joints or series.names:
        ax.plot(t, values[:, series.column(name)], label=name, linewidth=0.9)
    ax.set_ylabel(f'{field} [{UNITS[field]}]')
    ax.grid(True, alpha=0.3)


def plot_drift(ax: Axes, series: bag.JointStateSeries, *, t0_ns: int | None = None) -> None:
    """Draw q_j(t) - q_j(t0) of every joint on ``ax``."""
    t = series.seconds(t0_ns)
    drift = series.position - _first_valid(series.position)
    for j, name in enumerate(series.names):
        ax.plot(t, drift[:, j], label=name, linewidth=0.9)
    ax.set_ylabel(f'q - q(0) [{UNITS["position"]}]')
    ax.set_xlabel('time [s]')
    ax.grid(True, alpha=0.3)
    ax.legend(fontsize='small', ncol=2)


def joint_grid_figure(series: bag.JointStateSeries, *, title: str = '',
                      fields: Sequence[str] = FIELDS, t0_ns: int | None = None) -> Figure:
    """One row per joint, one column per field, shared time axis."""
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
            plot_field(ax, series, field, t0_ns=t0_ns, joints=[name])
            ax.set_ylabel(f'{name}\n[{UNITS[field]}]' if c == 0 else f'[{UNITS[field]}]',
                          fontsize='small')
            if r == 0:
                ax.set_title(field)
    for ax in axes[-1]:
        ax.set_xlabel('time [s]')
    if title:
        fig.suptitle(title, y=1 - 0.12 / height, va='top')
    return fig


def drift_figure(series: bag.JointStateSeries, *, title: str = '',
                 t0_ns: int | None = None) -> Figure:
    fig = Figure(figsize=(8, 4), layout='constrained')
    FigureCanvasAgg(fig)
    plot_drift(fig.subplots(), series, t0_ns=t0_ns)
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


def metrics_markdown(metrics: Mapping[str, Any]) -> str:
    """Markdown tables of what :func:`write_report` computes."""
    b = metrics['bag']
    lines = [f'# Report: {b["path"]}', '']
    if metrics.get('headline'):
        lines += [f'## Headline ({metrics["kind"]})', '', '| metric | value |', '| --- | --- |']
        for key, value in metrics['headline'].items():
            if isinstance(value, Mapping):
                lines += [f'| {key} `{sub}` | {_fmt(v)} |' for sub, v in value.items()]
            else:
                lines.append(f'| {key} | {_fmt(value)} |')
        lines.append('')
    lines += ['| bag | value |', '| --- | --- |',
             f'| messages | {b["message_count"]} |',
             f'| duration [s] | {_fmt(b["duration_s"])} |',
             f'| start [ns since epoch, log time] | {b["start_ns"]} |', '',
             '## Topics', '',
             '| topic | type | messages | duration [s] | rate [Hz] |',
             '| --- | --- | ---: | ---: | ---: |']
    for topic, m in metrics['topics'].items():
        lines.append(f'| `{topic}` | {m["type"]} | {m["count"]} | {_fmt(m["duration_s"])} '
                     f'| {_fmt(m["rate_hz"])} |')
    for topic, js in metrics.get('joint_states', {}).items():
        lines += ['', f'## JointState `{topic}`', '',
                  f'{js["samples"]} samples over {_fmt(js["duration_s"])} s '
                  f'({_fmt(js["rate_hz"])} Hz). '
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
    js.write_text(json.dumps(metrics, indent=2, allow_nan=False) + '\n')
    md.write_text(metrics_markdown(metrics))
    return js, md


# --------------------------------------------------------------------------------------
# All together
# --------------------------------------------------------------------------------------

@dataclass(frozen=True)
class Report:
    metrics: dict[str, Any]
    metrics_json: Path
    metrics_md: Path
    figures: tuple[Path, ...]

    def as_dict(self) -> dict[str, Any]:
        """Paths and headline, JSON-ready (e.g. for a scenario's summary.json)."""
        return {'kind': self.metrics.get('kind'), 'headline': self.metrics.get('headline'),
                'metrics_json': str(self.metrics_json), 'metrics_md': str(self.metrics_md),
                'figures': [str(p) for p in self.figures]}


Headline = Callable[[dict[str, Any], dict[str, bag.JointStateSeries]], dict[str, Any]]
KINDS: dict[str, Headline] = {}
"""Report kinds: name -> function(metrics, JointState series by topic) -> headline dict."""


def register_kind(name: str) -> Callable[[Headline], Headline]:
    """Decorator adding a report kind (a headline computed from the metrics and series)."""
    def add(func: Headline) -> Headline:
        KINDS[name] = func
        return func
    return add


@register_kind('joint_hold')
def _joint_hold(metrics: dict[str, Any],
                series: dict[str, bag.JointStateSeries]) -> dict[str, Any]:
    """How still the arm stayed: drift of the measured joint state, and effort peaks."""
    js = metrics['joint_states']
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
) -> Report:
    """Figures and metrics of a bag.

    Args:
        bag_path: rosbag2 directory.
        out: output directory (created).
        topics: JointState topics to plot and analyse (a leading ``/`` is added if
            missing); default all of them.
        joints: joint names (columns), matched by name; default all, in order of appearance.
        kind: a key of :data:`KINDS` adding a headline, or None.

    Raises:
        ValueError: unknown kind.
        bag.BagError: unreadable bag, or a topic that is not JointState.
    """
    if kind is not None and kind not in KINDS:
        raise ValueError(f'unknown report kind {kind!r}; known: {sorted(KINDS)}')
    bag_path = Path(bag_path)
    out = Path(out)
    if topics is not None:
        topics = [t if t.startswith('/') else '/' + t for t in topics]
    types = bag.topic_types(bag_path)
    times = topic_times(bag_path)
    t0 = bag_start_ns(times)
    if topics is None:
        topics = [t for t in sorted(types) if types[t] == JOINT_STATE]
    if missing := [t for t in topics if t not in types]:
        raise bag.BagError(f'{bag_path} has no topic {missing}; it has {sorted(types)}')
    if bad := {t: types[t] for t in topics if types[t] != JOINT_STATE}:
        raise bag.BagError(f'not JointState topics of {bag_path}: {bad}')
    series = load_joint_states(bag_path, topics, joints)
    total = sum(len(v) for v in times.values())
    last = max((int(v[-1]) for v in times.values() if len(v)), default=t0)
    metrics: dict[str, Any] = {
        'bag': {'path': str(bag_path), 'message_count': total,
                'duration_s': (last - t0) * 1e-9, 'start_ns': t0},
        'topics': topic_metrics(times, types),
        'joint_states': {t: joint_state_metrics(s) for t, s in series.items()},
        'kind': kind,
        'headline': None,
    }
    if kind is not None:
        metrics['headline'] = KINDS[kind](metrics, series)
    figures = []
    for topic, s in series.items():
        if not len(s):
            continue
        figures.append(save_figure(joint_grid_figure(s, title=topic, t0_ns=t0),
                                   out / f'{_slug(topic)}_joints.png'))
        figures.append(save_figure(drift_figure(s, title=f'{topic}: drift', t0_ns=t0),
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
    parser.add_argument('--joints', nargs='+', help='joint names (columns); default all')
    parser.add_argument('--kind', choices=sorted(KINDS), help='add the headline of a report kind')
    parser.add_argument('--recover', action='store_true',
                        help='first make a bag whose recorder was killed readable (in place)')
    args = parser.parse_args(argv)
    try:
        if args.recover and not bag.bag_is_complete(args.bag):
            counts = bag.recover_bag(args.bag)
            print(f'recovered {sum(counts.values())} messages: {counts}')
        report = write_report(args.bag, args.out, topics=args.topics, joints=args.joints,
                              kind=args.kind)
    except (bag.BagError, FileNotFoundError) as exc:
        print(f'report: {exc}', file=sys.stderr)
        return 2
    print(f'wrote {report.metrics_md}, {report.metrics_json}'
          + ''.join(f', {p}' for p in report.figures))
    return 0


if __name__ == '__main__':
    sys.exit(main())

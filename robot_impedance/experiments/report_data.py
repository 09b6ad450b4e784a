"""Report tool, the data side: loading a bag's JointState topics (the robot's
messages only), metrics from arrays, and the metrics tables (markdown and JSON).

Pure functions; :mod:`robot_impedance.experiments.report` composes them.
"""

from __future__ import annotations

import functools
import json
import math
import os
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from robot_impedance.io import bag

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

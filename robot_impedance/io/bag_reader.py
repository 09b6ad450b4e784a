"""Reading rosbag2 MCAP bags back through rosbags: messages, counts, stamps, joint states.

Pure module (no rclpy); the layout is in :mod:`robot_impedance.io.bag`.
"""

from __future__ import annotations

import os
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from robot_impedance.io.bag_format import BagError, BagIncompleteError, bag_is_complete


# --------------------------------------------------------------------------------------
# Reading
# --------------------------------------------------------------------------------------

def _check_readable(path: Path) -> None:
    if not (path / 'metadata.yaml').is_file():
        raise BagError(f'{path} is not a rosbag2 directory (no metadata.yaml)')
    if not bag_is_complete(path):
        raise BagIncompleteError(
            f'{path}: MCAP file has no footer (its writer was killed); '
            f'robot_impedance.io.bag.recover_bag({str(path)!r}) makes it readable')


def read_bag(
    path: str | os.PathLike[str],
    topics: Iterable[str] | None = None,
) -> dict[str, list[tuple[int, Any]]]:
    """Decode a bag with rosbags' AnyReader, using the definitions embedded in it.

    Returns:
        ``{topic: [(log_time_ns, message), ...]}`` in log-time order, every topic of the
        bag (or of ``topics``) listed, including those without messages. Messages are
        rosbags dataclasses with the fields of the ROS message (arrays as numpy).
    """
    from rosbags.highlevel import AnyReader

    path = Path(path)
    _check_readable(path)
    wanted = None if topics is None else set(topics)
    out: dict[str, list[tuple[int, Any]]] = {}
    with AnyReader([path]) as reader:
        conns = [c for c in reader.connections if wanted is None or c.topic in wanted]
        for c in conns:
            out.setdefault(c.topic, [])
        if wanted is not None and (missing := wanted - out.keys()):
            have = sorted({c.topic for c in reader.connections})
            raise BagError(f'{path}: no topic {sorted(missing)} (has {have})')
        if not conns:
            return out  # an empty connection list would mean "all" to rosbags
        store = reader.typestore
        for conn, t_ns, raw in reader.messages(connections=conns):
            out[conn.topic].append((t_ns, _deserialize(store, raw, conn.msgtype)))
    return out


def _deserialize(store: Any, raw: bytes, msgtype: str) -> Any:
    """CDR bytes -> rosbags message, tolerating trailing bytes.

    rosbags refuses more than 3 bytes after the message. Bytes taken from the wire
    have none, but rclpy.serialization.serialize_message of a message with an empty
    float64 sequence returns its size estimate, i.e. up to 8 bytes of trailing
    garbage; such bytes written to a bag are still one valid message.
    """
    from rosbags.serde import SerdeError

    try:
        return store.deserialize_cdr(raw, msgtype)
    except SerdeError as exc:
        if 'size mismatch' not in str(exc) or raw[1] != 1:  # only little-endian CDR here
            raise
        msgdef = store.get_msgdef(msgtype)
        return msgdef.deserialize_cdr_le(raw[4:], 0, msgdef.cls, store)[0]


def topic_counts(path: str | os.PathLike[str]) -> dict[str, int]:
    """``{topic: message count}`` as rosbags' Reader reports them."""
    from rosbags.rosbag2 import Reader

    path = Path(path)
    _check_readable(path)
    with Reader(path) as reader:
        return {name: info.msgcount for name, info in reader.topics.items()}


def _stamp_offset(store: Any, msgtype: str) -> bool:
    """Whether a message of ``msgtype`` begins with a builtin_interfaces/Time (a
    std_msgs/Header, or rosgraph_msgs/Clock's clock): its CDR then holds the stamp
    at bytes 4..12 (after the 4-byte encapsulation header), sec int32, nanosec uint32."""
    fields = store.fielddefs.get(msgtype)
    if not fields or not fields[1]:
        return False
    first = fields[1][0][1]
    name = first[1] if isinstance(first, tuple) and len(first) > 1 else None
    name = name[0] if isinstance(name, tuple) else name
    if name == 'std_msgs/msg/Header':
        return True
    return name == 'builtin_interfaces/msg/Time'


def topic_stamps(path: str | os.PathLike[str]) -> dict[str, tuple[np.ndarray, np.ndarray | None]]:
    """``{topic: (log times ns, header stamps ns or None)}`` of every topic, in log
    order, read from the raw CDR without decoding the messages. The stamp is the
    message's own time (the simulated time the publisher stamped), None for a type
    without a header."""
    from rosbags.highlevel import AnyReader

    path = Path(path)
    _check_readable(path)
    log: dict[str, list[int]] = {}
    stamps: dict[str, list[int] | None] = {}
    with AnyReader([path]) as reader:
        store = reader.typestore
        for c in reader.connections:
            log.setdefault(c.topic, [])
            stamps.setdefault(c.topic, [] if _stamp_offset(store, c.msgtype) else None)
        if reader.connections:
            for conn, t_ns, raw in reader.messages():
                log[conn.topic].append(t_ns)
                st = stamps[conn.topic]
                if st is not None:
                    little = raw[1] == 1
                    sec = int.from_bytes(raw[4:8], 'little' if little else 'big', signed=True)
                    nsec = int.from_bytes(raw[8:12], 'little' if little else 'big')
                    st.append(sec * 1_000_000_000 + nsec)
    return {t: (np.asarray(log[t], dtype=np.int64),
                None if stamps[t] is None else np.asarray(stamps[t], dtype=np.int64)) for t in log}


def topic_types(path: str | os.PathLike[str]) -> dict[str, str]:
    """``{topic: 'pkg/msg/Type'}``."""
    from rosbags.rosbag2 import Reader

    path = Path(path)
    _check_readable(path)
    with Reader(path) as reader:
        return {name: info.msgtype for name, info in reader.topics.items()}


# --------------------------------------------------------------------------------------
# JointState series
# --------------------------------------------------------------------------------------

@dataclass(frozen=True)
class JointStateSeries:
    """JointState messages of one topic as arrays, joints in the order of ``names``.

    Attributes:
        names: joint names, the columns of the arrays.
        t_ns: (N,) int64 log (receive) time, ns.
        stamp_ns: (N,) int64 header stamp, ns.
        position: (N, J) rad or m; NaN where a message lacks the joint or the field.
        velocity: (N, J) rad/s or m/s; NaN likewise.
        effort: (N, J) N m or N; NaN likewise.
        refused: messages left out because their joint names were not ``names``
            (another robot's graph on the topic): counted, never a row.
    """

    names: tuple[str, ...]
    t_ns: np.ndarray
    stamp_ns: np.ndarray
    position: np.ndarray
    velocity: np.ndarray
    effort: np.ndarray
    refused: int = 0

    def __len__(self) -> int:
        return int(self.t_ns.shape[0])

    def seconds(self, t0_ns: int | None = None) -> np.ndarray:
        """Log time in s relative to ``t0_ns`` (default: the first sample)."""
        if t0_ns is None:
            t0_ns = int(self.t_ns[0]) if len(self) else 0
        return (self.t_ns - t0_ns).astype(np.float64) * 1e-9

    def sim_seconds(self) -> np.ndarray:
        """Header stamps in s: the simulated time of each sample (stamps count from
        the simulation's start, 0)."""
        return self.stamp_ns.astype(np.float64) * 1e-9

    def column(self, joint: str) -> int:
        """Index of ``joint`` in the arrays."""
        try:
            return self.names.index(joint)
        except ValueError:
            raise KeyError(f'no joint {joint!r} in {self.names}') from None


def joint_state_series(
    samples: Sequence[tuple[int, Any]],
    names: Sequence[str] | None = None,
    *,
    expect: Sequence[str] | None = None,
    strict: bool = True,
) -> JointStateSeries:
    """Turn ``[(t_ns, JointState), ...]`` into arrays, matching joints by name.

    Args:
        samples: as :func:`read_bag` returns for one topic; messages need ``header``,
            ``name``, ``position``, ``velocity``, ``effort``.
        names: columns wanted; default every joint in order of first appearance.
        expect: the joint names a message must carry, exactly (as a set): the
            robot's. Default ``names`` when ``strict``. A message with other names
            (another robot's joint_states: a foreign graph on the topic) is refused:
            no row, counted in ``refused``; a foreign graph can then never turn
            into a number.
        strict: False and no ``expect``: every message gives a row, NaN in the
            joints it lacks.
    """
    refused = 0
    if expect is None and strict and names is not None:
        expect = names
    if expect is not None:
        want = frozenset(str(n) for n in expect)
        kept = [(t, m) for t, m in samples
                if len(m.name) == len(want) and frozenset(str(n) for n in m.name) == want]
        refused = len(samples) - len(kept)
        samples = kept
    if names is None:
        seen: dict[str, None] = {}
        for _, msg in samples:
            for n in msg.name:
                seen.setdefault(str(n), None)
        names = list(seen)
    names = tuple(str(n) for n in names)
    n_rows, n_cols = len(samples), len(names)
    arrays = {f: np.full((n_rows, n_cols), np.nan) for f in ('position', 'velocity', 'effort')}
    t_ns = np.empty(n_rows, dtype=np.int64)
    stamp_ns = np.empty(n_rows, dtype=np.int64)
    for row, (t, msg) in enumerate(samples):
        t_ns[row] = t
        stamp_ns[row] = int(msg.header.stamp.sec) * 1_000_000_000 + int(msg.header.stamp.nanosec)
        index = {str(n): i for i, n in enumerate(msg.name)}
        cols = [(c, index[n]) for c, n in enumerate(names) if n in index]
        if not cols:
            continue
        dst = np.array([c for c, _ in cols])
        src = np.array([i for _, i in cols])
        for field, arr in arrays.items():
            values = np.asarray(getattr(msg, field), dtype=np.float64)
            ok = src < values.shape[0]  # an empty or short field stays NaN
            arr[row, dst[ok]] = values[src[ok]]
    return JointStateSeries(names, t_ns, stamp_ns, arrays['position'], arrays['velocity'],
                            arrays['effort'], refused)


def read_joint_states(
    path: str | os.PathLike[str],
    topic: str,
    names: Sequence[str] | None = None,
    *,
    expect: Sequence[str] | None = None,
) -> JointStateSeries:
    """:func:`joint_state_series` of one JointState topic of a bag (messages whose
    joint names are not ``expect``, default ``names``, refused and counted)."""
    return joint_state_series(read_bag(path, [topic])[topic], names, expect=expect)

"""The one module that knows both numpy and ROS messages.

Joints are always matched by name, never by position: a message whose names are a
permutation of the expected ones gives the same arrays as the ordered message. A
message with unknown, missing or duplicated names, a wrong count or a non-finite
value raises :class:`BadMessage` with a reason; nodes count and log it and keep
their safe state. Nothing here touches a node, an executor or a clock, and importing it loads no
message package (the two functions that make a message import its class).

Stamps are carried as integer nanoseconds (``int``) so that lockstep matching of a
command to the state it answers is exact.
"""
from __future__ import annotations

import array
import math

from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:   # the message classes are imported where one is made (nodes only)
    from builtin_interfaces.msg import Time
    from geometry_msgs.msg import PoseStamped, WrenchStamped
    from sensor_msgs.msg import JointState

__all__ = [
    'BadMessage', 'JointIndex', 'stamp_to_ns', 'ns_to_stamp', 'set_stamp',
    'make_joint_state', 'fill_joint_state', 'pose_to_arrays', 'fill_pose',
    'wrench_to_arrays', 'fill_wrench', 'quat_from_matrix', 'matrix_from_quat',
]


class BadMessage(ValueError):
    """An input message that must not be used; the text says why."""


def stamp_to_ns(stamp: Time) -> int:
    return int(stamp.sec) * 1_000_000_000 + int(stamp.nanosec)


def ns_to_stamp(t_ns: int) -> Time:
    from builtin_interfaces.msg import Time
    t = Time()
    t.sec, t.nanosec = divmod(int(t_ns), 1_000_000_000)
    return t


def set_stamp(header, t_ns: int) -> None:
    stamp = header.stamp
    stamp.sec, stamp.nanosec = divmod(int(t_ns), 1_000_000_000)


class JointIndex:
    """Maps a JointState's name order onto the robot's joint order.

    The permutation is cached for the last name list seen, so a steady stream of
    messages with the same order costs one tuple comparison per message.
    """

    def __init__(self, joint_names):
        self.names = tuple(joint_names)
        self.n = len(self.names)
        self._pos = {name: i for i, name in enumerate(self.names)}
        self._last_names: tuple | None = None
        self._perm: np.ndarray | None = None

    def permutation(self, names) -> np.ndarray:
        """Index array p with robot_value[i] = msg_value[p[i]]."""
        names = tuple(names)
        if names == self._last_names:
            return self._perm
        if len(names) != self.n:
            raise BadMessage(f'expected {self.n} joints {list(self.names)}, got {len(names)}: {list(names)}')
        unknown = [n for n in names if n not in self._pos]
        if unknown:
            raise BadMessage(f'unknown joint names {unknown}; expected {list(self.names)}')
        if len(set(names)) != len(names):
            raise BadMessage(f'duplicated joint names in {list(names)}')
        perm = np.empty(self.n, dtype=np.intp)
        for k, name in enumerate(names):
            perm[self._pos[name]] = k
        self._last_names, self._perm = names, perm
        return perm

    def _field(self, values, perm, field: str, required: bool) -> np.ndarray | None:
        n = len(values)
        if n == 0 and not required:
            return None
        if n != self.n:
            raise BadMessage(f'{field} has {n} values for {self.n} joints')
        # rclpy gives float64[] fields as array.array('d'): numpy reads it through the
        # buffer protocol, and the fancy index makes the (robot-ordered) copy.
        arr = np.asarray(values, dtype=float)[perm]
        # Python's sum of the values is finite iff they all are (barring an overflow
        # of finite values, which the exact test below then lets through); it costs a
        # tenth of np.isfinite(...).all().
        if not math.isfinite(sum(arr.tolist()) if not isinstance(values, array.array) else sum(values)):
            if not np.all(np.isfinite(arr)):
                raise BadMessage(f'non-finite {field}: {arr.tolist()}')
        return arr

    def read(self, msg: JointState, *, position=False, velocity=False, effort=False):
        """Return (position, velocity, effort) in robot order; a field not asked for
        is ``None`` unless present. Raises BadMessage."""
        perm = self.permutation(msg.name)
        return (self._field(msg.position, perm, 'position', position),
                self._field(msg.velocity, perm, 'velocity', velocity),
                self._field(msg.effort, perm, 'effort', effort))


def make_joint_state(joint_names, frame_id: str = '') -> JointState:
    """A preallocated JointState for a publisher to refill each tick."""
    from sensor_msgs.msg import JointState
    msg = JointState()
    msg.header.frame_id = frame_id
    msg.name = list(joint_names)
    return msg


def _doubles(values) -> array.array:
    """A float64 sequence as array.array('d'), what rclpy keeps for float64[] fields
    (its setter copies an array.array with one memcpy; anything else, a numpy array
    too, element by element)."""
    a = np.asarray(values, dtype=float)
    if a.ndim != 1:
        raise TypeError(f'a JointState field takes a sequence of floats, got shape {a.shape}')
    return array.array('d', a.tobytes())


def fill_joint_state(msg: JointState, t_ns: int, position=None, velocity=None, effort=None) -> JointState:
    set_stamp(msg.header, t_ns)
    # Fresh arrays (copies) keep the message independent of the caller's buffers; an
    # absent field is emptied (left alone when it is empty already).
    if position is not None:
        msg.position = _doubles(position)
    elif len(msg.position):
        msg.position = []
    if velocity is not None:
        msg.velocity = _doubles(velocity)
    elif len(msg.velocity):
        msg.velocity = []
    if effort is not None:
        msg.effort = _doubles(effort)
    elif len(msg.effort):
        msg.effort = []
    return msg


def quat_from_matrix(R: np.ndarray) -> np.ndarray:
    """Unit quaternion (x, y, z, w) of a rotation matrix, w >= 0."""
    # on Python floats (a numpy scalar index costs ~0.1 µs; the arithmetic is the same)
    (m00, m01, m02), (m10, m11, m12), (m20, m21, m22) = np.asarray(R, dtype=float).tolist()
    tr = m00 + m11 + m22
    if tr > 0.0:
        s = 2.0 * math.sqrt(tr + 1.0)
        q = [(m21 - m12) / s, (m02 - m20) / s, (m10 - m01) / s, 0.25 * s]
    elif m00 > m11 and m00 > m22:
        s = 2.0 * math.sqrt(1.0 + m00 - m11 - m22)
        q = [0.25 * s, (m01 + m10) / s, (m02 + m20) / s, (m21 - m12) / s]
    elif m11 > m22:
        s = 2.0 * math.sqrt(1.0 + m11 - m00 - m22)
        q = [(m01 + m10) / s, 0.25 * s, (m12 + m21) / s, (m02 - m20) / s]
    else:
        s = 2.0 * math.sqrt(1.0 + m22 - m00 - m11)
        q = [(m02 + m20) / s, (m12 + m21) / s, 0.25 * s, (m10 - m01) / s]
    x, y, z, w = q
    # the Euclidean norm, summed left to right (tests compare with numpy's within a few ULP)
    n = math.sqrt(x * x + y * y + z * z + w * w)
    x, y, z, w = x / n, y / n, z / n, w / n
    return np.array((-x, -y, -z, -w) if w < 0 else (x, y, z, w))


def matrix_from_quat(q) -> np.ndarray:
    x, y, z, w = (float(v) for v in q)
    n = x * x + y * y + z * z + w * w
    if not math.isfinite(n) or n < 1e-12:
        raise BadMessage(f'invalid quaternion {[x, y, z, w]}')
    s = 2.0 / n
    return np.array([
        [1 - s * (y * y + z * z), s * (x * y - z * w), s * (x * z + y * w)],
        [s * (x * y + z * w), 1 - s * (x * x + z * z), s * (y * z - x * w)],
        [s * (x * z - y * w), s * (y * z + x * w), 1 - s * (x * x + y * y)],
    ])


def _floats3(v) -> list:
    """A 3-vector as three Python floats (what the message's float64 fields hold)."""
    out = np.asarray(v, dtype=float).ravel().tolist()
    if len(out) != 3:
        raise ValueError(f'expected 3 values, got {len(out)}')
    return out


def _finite(*values) -> bool:
    """Whether all the floats are finite: their sum is, unless one is not (or finite
    ones overflowed, which the exact test then lets through)."""
    return math.isfinite(sum(values)) or all(math.isfinite(v) for v in values)


def pose_to_arrays(msg: PoseStamped):
    """(t_ns, frame_id, position (3,), quaternion xyzw (4,)); raises BadMessage on non-finite."""
    p, o = msg.pose.position, msg.pose.orientation
    pos = (p.x, p.y, p.z)
    quat = (o.x, o.y, o.z, o.w)
    if not _finite(*pos, *quat):
        raise BadMessage(f'non-finite pose {list(pos)} {list(quat)}')
    return stamp_to_ns(msg.header.stamp), msg.header.frame_id, np.array(pos), np.array(quat)


def fill_pose(msg: PoseStamped, t_ns: int, frame_id: str, position, R_or_quat) -> PoseStamped:
    set_stamp(msg.header, t_ns)
    msg.header.frame_id = frame_id
    pose = msg.pose
    p = pose.position
    p.x, p.y, p.z = _floats3(position)
    q = np.asarray(R_or_quat, dtype=float)
    if q.shape == (3, 3):
        q = quat_from_matrix(q)
    o = pose.orientation
    o.x, o.y, o.z, o.w = q.ravel().tolist()
    return msg


def wrench_to_arrays(msg: WrenchStamped):
    """(t_ns, frame_id, force (3,), torque (3,)); raises BadMessage on non-finite."""
    f, m = msg.wrench.force, msg.wrench.torque
    force = (f.x, f.y, f.z)
    torque = (m.x, m.y, m.z)
    if not _finite(*force, *torque):
        raise BadMessage(f'non-finite wrench {list(force)} {list(torque)}')
    return stamp_to_ns(msg.header.stamp), msg.header.frame_id, np.array(force), np.array(torque)


def fill_wrench(msg: WrenchStamped, t_ns: int, frame_id: str, force, torque) -> WrenchStamped:
    set_stamp(msg.header, t_ns)
    msg.header.frame_id = frame_id
    w = msg.wrench
    f, m = w.force, w.torque
    f.x, f.y, f.z = _floats3(force)
    m.x, m.y, m.z = _floats3(torque)
    return msg

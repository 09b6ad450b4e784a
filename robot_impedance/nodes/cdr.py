"""The wire form of the control-rate messages, written and read without rclpy's
message objects.

Why: converting a JointState to rclpy's Python message object and serializing it
costs ~35 µs per publish here (``fill_joint_state`` + ``serialize_message``), and
the reverse (``deserialize_message`` + `msgconv.JointIndex.read`) ~60 µs per take:
more than a control law. A node's control-rate messages always have the same joint
names and frame, so their serialized form is a fixed template in which only the
stamp and the float64 values change. :class:`JointStateWire` keeps that template
and writes / reads the values through numpy views (a few µs).

The encoding is the one ROS 2's rmw layers put on the wire: the 4-byte
encapsulation header ``00 01 00 00`` (CDR, little endian) followed by the OMG CDR
(XCDR1) body, every primitive aligned to its own size counted from the end of the
header: ``int32 sec, uint32 nanosec`` (the stamp), a string as ``uint32 length``
(counting the terminating NUL) and its bytes, a sequence as ``uint32 count`` and its
elements. test_cdr.py checks the bytes against rclpy's ``serialize_message`` and
``deserialize_message``.

Reading keeps msgconv's contract (joints matched by name; unknown, missing or
duplicated names, a wrong count or a non-finite value raise BadMessage): a message
laid out like the template is read from the views, any other one (another name
order, another frame, other field counts, big endian) is deserialized and read by
`msgconv.JointIndex`, so it gives the same arrays, only slower.

Pure module apart from rclpy's serializer, used only on that slow path.
"""
from __future__ import annotations

import math
import struct

import numpy as np
from rclpy.serialization import deserialize_message
from geometry_msgs.msg import WrenchStamped
from sensor_msgs.msg import JointState

from robot_impedance.io.msgconv import BadMessage, JointIndex, quat_from_matrix, stamp_to_ns, wrench_to_arrays

__all__ = ['JointStateWire', 'PoseStampedWire', 'WrenchStampedWire', 'encode_joint_state', 'header_stamp']

_FIELDS = ('position', 'velocity', 'effort')
_ENCAPSULATION = b'\x00\x01\x00\x00'   # CDR little endian, no options
_CDR_LE = _ENCAPSULATION[:2]           # what a reader checks: the options bytes (XTypes uses
# them for the end padding) do not change the layout
_BODY = len(_ENCAPSULATION)            # alignment counts from here


def _pad(buf: bytearray, align: int) -> None:
    buf.extend(b'\x00' * (-(len(buf) - _BODY) % align))


def _put_string(buf: bytearray, s: str) -> None:
    raw = s.encode('utf-8') + b'\x00'
    _pad(buf, 4)
    buf.extend(struct.pack('<I', len(raw)))
    buf.extend(raw)


def header_stamp(data, msg_type) -> int:
    """The stamp [ns] of a serialized message that begins with a std_msgs/Header
    (JointState, WrenchStamped, ...): at a fixed place, so it is known even when the
    rest of the message is refused. Raises BadMessage if there is none."""
    if len(data) >= 12 and data[:2] == _CDR_LE:
        sec, nsec = struct.unpack_from('<iI', data, 4)
        return sec * 1_000_000_000 + nsec
    try:
        return stamp_to_ns(deserialize_message(bytes(data), msg_type).header.stamp)
    except Exception as e:  # noqa: BLE001 - a malformed buffer is a bad message
        raise BadMessage(f'undecodable {msg_type.__name__} ({type(e).__name__}: {e})') from None


class _Layout:
    """A JointState template: bytes, the stamp's offset, and per field its count's
    offset and its values' offset (or None for an empty field)."""

    def __init__(self, names, frame_id: str, counts: dict[str, int]):
        buf = bytearray(_ENCAPSULATION)
        buf.extend(b'\x00' * 8)                       # stamp: int32 sec, uint32 nanosec
        _put_string(buf, frame_id)
        _pad(buf, 4)
        buf.extend(struct.pack('<I', len(names)))
        for name in names:
            _put_string(buf, name)
        self.prefix_end = len(buf)                     # stamp .. last name: fixed bytes
        self.count_at, self.values_at = {}, {}
        for field in _FIELDS:
            n = counts[field]
            _pad(buf, 4)
            self.count_at[field] = len(buf)
            buf.extend(struct.pack('<I', n))
            if n:
                _pad(buf, 8)
                self.values_at[field] = len(buf)
                buf.extend(b'\x00' * (8 * n))
            else:
                self.values_at[field] = None
        self.template = bytes(buf)
        self.counts = counts
        self.size = len(buf)


class JointStateWire:
    """Writes and reads the serialized JointState of one joint list and frame.

    ``fields``: the float64 fields that carry one value per joint (the others are
    empty), e.g. ``('position', 'velocity', 'effort')`` for a state or
    ``('effort',)`` for a torque command.

    Writing (publisher side): :meth:`encode` returns the message's bytes, which
    ``Publisher.publish`` sends as they are.

    Reading (subscriber side, ``create_subscription(..., raw=True)``): :meth:`read`
    returns ``(t_ns, position, velocity, effort)`` in this object's joint order,
    with msgconv.JointIndex.read's semantics.
    """

    def __init__(self, joint_names, fields=_FIELDS, frame_id: str = ''):
        self.names = tuple(joint_names)
        self.n = len(self.names)
        unknown = set(fields) - set(_FIELDS)
        if unknown:
            raise ValueError(f'unknown JointState fields {sorted(unknown)}')
        self.fields = tuple(f for f in _FIELDS if f in fields)
        self._layout = _Layout(self.names, frame_id, {f: self.n if f in self.fields else 0 for f in _FIELDS})
        L = self._layout
        self._buf = bytearray(L.template)
        self._views = {f: np.frombuffer(self._buf, dtype='<f8', count=self.n, offset=L.values_at[f])
                       for f in self.fields}
        # What a message in this layout has at fixed places: the frame's and the names'
        # length words and characters, every field's count word. Padding bytes are not
        # compared: serializers leave whatever was in their buffer there.
        self._fixed = self._fixed_segments(frame_id)
        self._fixed += [(L.count_at[f], L.template[L.count_at[f]:L.count_at[f] + 4]) for f in _FIELDS]
        self._prefix = L.template[12:L.prefix_end]
        # The values of all present fields in one unpack: they are 8-aligned and
        # separated only by count words and padding, skipped as pad bytes.
        self._span_at = L.values_at[self.fields[0]] if self.fields else 0
        fmt, at = '<', self._span_at
        for f in self.fields:
            fmt += f'{L.values_at[f] - at}x{self.n}d'
            at = L.values_at[f] + 8 * self.n
        self._struct = struct.Struct(fmt.replace('<0x', '<'))
        self._index = JointIndex(self.names)

    def _fixed_segments(self, frame_id: str):
        """(offset, bytes) of the frame id's and the names' length words and text."""
        t = self._layout.template
        out, at = [], 12
        for k, s in enumerate((frame_id, None, *self.names)):
            if s is None:                 # the names' count word (4-aligned after the frame)
                at += -(at - _BODY) % 4
                out.append((at, t[at:at + 4]))
                at += 4
                continue
            at += -(at - _BODY) % 4
            size = 4 + len(s.encode('utf-8')) + 1
            out.append((at, t[at:at + size]))
            at += size
        return out

    # ------------------------------------------------------------- writing
    def encode(self, t_ns: int, position=None, velocity=None, effort=None) -> bytes:
        """The serialized message stamped ``t_ns`` [ns] with these values (each (n,),
        robot order). Every field of ``fields`` must be given; others must be None."""
        buf = self._buf
        struct.pack_into('<iI', buf, 4, *divmod(int(t_ns), 1_000_000_000))
        for field, values in (('position', position), ('velocity', velocity), ('effort', effort)):
            view = self._views.get(field)
            if view is None:
                if values is not None:
                    raise ValueError(f'{field} is not a field of this JointStateWire {self.fields}')
                continue
            view[:] = values
        return bytes(buf)

    # ------------------------------------------------------------- reading
    def matches(self, data) -> bool:
        """True if ``data`` has this layout (same frame, names in this order, counts)."""
        if len(data) < self._layout.size or data[:2] != _CDR_LE:
            return False
        if data[12:self._layout.prefix_end] != self._prefix:   # not our zero padding: each piece
            for at, want in self._fixed[:-3]:
                if data[at:at + len(want)] != want:
                    return False
        for at, want in self._fixed[-3:]:
            if data[at:at + 4] != want:
                return False
        return True

    def read(self, data, *, position=False, velocity=False, effort=False):
        """``(t_ns, position, velocity, effort)`` of a serialized JointState (bytes):
        each field in robot order as a fresh float array, or None when the message
        leaves it empty and it is not asked for. Raises BadMessage (wrong names or
        count, non-finite values)."""
        if not self.matches(data):
            return self._read_slow(data, position, velocity, effort)
        for field, required in (('position', position), ('velocity', velocity), ('effort', effort)):
            if required and field not in self.fields:
                raise BadMessage(f'{field} has 0 values for {self.n} joints')
        sec, nsec = struct.unpack_from('<iI', data, 4)
        out = {}
        if self.fields:
            vals = self._struct.unpack_from(data, self._span_at)
            s = sum(vals)
            a = np.array(vals)
            n = self.n
            if s - s != 0.0:   # NaN or inf somewhere (inf - inf is NaN); the exact check decides
                for k, f in enumerate(self.fields):
                    if not np.all(np.isfinite(a[k * n:(k + 1) * n])):
                        raise BadMessage(f'non-finite {f}: {a[k * n:(k + 1) * n].tolist()}')
            out = {f: a[k * n:(k + 1) * n] for k, f in enumerate(self.fields)}
        return (sec * 1_000_000_000 + nsec, out.get('position'), out.get('velocity'), out.get('effort'))

    @staticmethod
    def stamp(data) -> int:
        """The header stamp [ns] of any serialized JointState, also of one that
        `read` refuses. Raises BadMessage if there is none."""
        return header_stamp(data, JointState)

    def state_input(self, data, refused, *, effort: bool = False):
        """A node's joint-state input for its core: ``(stamp, read)``, ``read()`` giving
        (q, dq) or, with ``effort``, (q, dq, τ), decoded only when the core calls it
        (raising BadMessage, a ValueError, for a state it cannot use); or None when the
        message has no stamp (refused through ``refused`` with the reason)."""
        try:
            stamp = header_stamp(data, JointState)
        except BadMessage as e:
            refused(str(e))
            return None

        def read():
            _, q, dq, tau = self.read(data, position=True, velocity=True, effort=effort)
            return (q, dq, tau) if effort else (q, dq)
        return stamp, read

    def _read_slow(self, data, position, velocity, effort):
        try:
            msg = deserialize_message(bytes(data), JointState)
        except Exception as e:  # noqa: BLE001 - a malformed buffer is a bad message
            raise BadMessage(f'undecodable JointState ({type(e).__name__}: {e})') from None
        return (stamp_to_ns(msg.header.stamp),
                *self._index.read(msg, position=position, velocity=velocity, effort=effort))


class _StampedDoubles:
    """A message that is a std_msgs/Header of one frame followed by ``n`` float64
    (8-aligned): WrenchStamped (force, torque), PoseStamped (position, orientation)."""

    n = 0

    def __init__(self, frame_id: str):
        buf = bytearray(_ENCAPSULATION)
        buf.extend(b'\x00' * 8)
        _put_string(buf, frame_id)
        self._fixed = bytes(buf[12:])
        _pad(buf, 8)
        self._at = len(buf)
        buf.extend(b'\x00' * (8 * self.n))
        self._buf = buf
        self._values = struct.Struct(f'<{self.n}d')
        self.frame_id = frame_id

    def _encode(self, t_ns: int, values) -> bytes:
        buf = self._buf
        struct.pack_into('<iI', buf, 4, *divmod(int(t_ns), 1_000_000_000))
        self._values.pack_into(buf, self._at, *values)
        return bytes(buf)

    def _read(self, data):
        """(t_ns, values) of a message in this frame's layout, else None."""
        if len(data) >= self._at + 8 * self.n and data[:2] == _CDR_LE and \
                data[12:12 + len(self._fixed)] == self._fixed:
            sec, nsec = struct.unpack_from('<iI', data, 4)
            return sec * 1_000_000_000 + nsec, self._values.unpack_from(data, self._at)
        return None


class WrenchStampedWire(_StampedDoubles):
    """Writes and reads the serialized geometry_msgs/WrenchStamped of one frame."""

    n = 6

    def encode(self, t_ns: int, force, torque) -> bytes:
        fx, fy, fz = force
        mx, my, mz = torque
        return self._encode(t_ns, (fx, fy, fz, mx, my, mz))

    def read(self, data):
        """(t_ns, frame_id, force (3,), torque (3,)) like msgconv.wrench_to_arrays;
        raises BadMessage on non-finite values or an undecodable buffer."""
        got = self._read(data)
        if got is not None:
            t_ns, v = got
            s = sum(v)
            if s - s != 0.0 and not all(map(math.isfinite, v)):
                raise BadMessage(f'non-finite wrench {list(v[:3])} {list(v[3:])}')
            a = np.array(v)
            return t_ns, self.frame_id, a[:3], a[3:]
        try:
            msg = deserialize_message(bytes(data), WrenchStamped)
        except Exception as e:  # noqa: BLE001 - a malformed buffer is a bad message
            raise BadMessage(f'undecodable WrenchStamped ({type(e).__name__}: {e})') from None
        return wrench_to_arrays(msg)


class PoseStampedWire(_StampedDoubles):
    """Writes the serialized geometry_msgs/PoseStamped of one frame (the controller's
    ee_pose); the quaternion as msgconv.quat_from_matrix gives it."""

    n = 7

    def encode(self, t_ns: int, position, R) -> bytes:
        px, py, pz = position
        qx, qy, qz, qw = quat_from_matrix(R).tolist()
        return self._encode(t_ns, (px, py, pz, qx, qy, qz, qw))


def encode_joint_state(joint_names, t_ns: int, position=None, velocity=None, effort=None,
                       frame_id: str = '') -> bytes:
    """One-off serialized JointState (tests and tools; nodes keep a JointStateWire)."""
    fields = [f for f, v in zip(_FIELDS, (position, velocity, effort)) if v is not None]
    return JointStateWire(joint_names, fields, frame_id).encode(t_ns, position, velocity, effort)

"""robot_impedance.nodes.cdr: the wire form of JointState and WrenchStamped against
rclpy's own serializer and deserializer, and msgconv's reading contract."""
import math

import numpy as np
import pytest
from geometry_msgs.msg import WrenchStamped
from rclpy.serialization import deserialize_message, serialize_message
from sensor_msgs.msg import JointState

from robot_impedance.nodes.cdr import JointStateWire, WrenchStampedWire, encode_joint_state, header_stamp
from robot_impedance.io.msgconv import BadMessage, JointIndex, fill_joint_state, fill_wrench, make_joint_state
from robot_impedance.model.robots import load_robot

ROBOTS = ('panda', 'lwr4')
STAMPS = (0, 1, 999_999_999, 1_000_000_000, 123_456_789_012, 2**31 * 1_000_000_000 - 1)


def _names(robot):
    return load_robot(robot).joint_names


def _rclpy_bytes(names, t_ns, p=None, v=None, e=None, frame=''):
    return serialize_message(fill_joint_state(make_joint_state(names, frame), t_ns, p, v, e))


@pytest.mark.parametrize('robot', ROBOTS)
@pytest.mark.parametrize('fields', [('position', 'velocity', 'effort'), ('effort',), ('position', 'effort'),
                                    ('position',), ()])
def test_encode_is_what_rclpy_deserializes(robot, fields):
    names = _names(robot)
    rng = np.random.default_rng(len(fields))
    wire = JointStateWire(names, fields)
    for t in STAMPS:
        vals = {f: rng.normal(size=len(names)) * 10 for f in fields}
        msg = deserialize_message(wire.encode(t, **vals), JointState)
        assert msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec == t
        assert msg.header.frame_id == ''
        assert list(msg.name) == list(names)
        for f in ('position', 'velocity', 'effort'):
            got = np.asarray(getattr(msg, f))
            if f in vals:
                assert np.array_equal(got, vals[f])      # bit for bit
            else:
                assert got.size == 0


@pytest.mark.parametrize('robot', ROBOTS)
def test_encode_equals_rclpy_bytes_up_to_padding(robot):
    """Same length and the same bytes wherever rclpy's are not padding: its own
    deserializer reads both alike, and ours reads its bytes on the fast path."""
    names = _names(robot)
    q, dq, tau = np.random.default_rng(0).normal(size=(3, len(names)))
    wire = JointStateWire(names)
    ours = wire.encode(42_000_001, q, dq, tau)
    theirs = _rclpy_bytes(names, 42_000_001, q, dq, tau)
    assert len(ours) <= len(theirs)
    assert wire.matches(theirs) and wire.matches(ours)
    for data in (ours, theirs):
        t, p, v, e = wire.read(data, position=True, velocity=True, effort=True)
        assert t == 42_000_001
        assert np.array_equal(p, q) and np.array_equal(v, dq) and np.array_equal(e, tau)


@pytest.mark.parametrize('robot', ROBOTS)
def test_read_matches_jointindex_for_any_name_order(robot):
    """A permutation (another publisher's order) takes the slow path and gives the
    arrays of msgconv.JointIndex, in robot order."""
    names = _names(robot)
    rng = np.random.default_rng(3)
    wire = JointStateWire(names)
    index = JointIndex(names)
    for _ in range(5):
        perm = rng.permutation(len(names))
        q, dq, tau = rng.normal(size=(3, len(names)))
        msg = fill_joint_state(make_joint_state([names[i] for i in perm]), 7, q[perm], dq[perm], tau[perm])
        data = serialize_message(msg)
        assert not wire.matches(data)
        t, p, v, e = wire.read(data, position=True, velocity=True, effort=True)
        ref = index.read(msg, position=True, velocity=True, effort=True)
        assert t == 7
        for a, b, c in zip((p, v, e), ref, (q, dq, tau)):
            assert np.array_equal(a, b) and np.array_equal(a, c)


def test_read_refuses_what_jointindex_refuses():
    names = _names('panda')
    wire = JointStateWire(names)
    q = np.zeros(7)
    cases = {
        'unknown joint names': _rclpy_bytes(list(names[:6]) + ['elbow'], 1, q, q, q),
        'expected 7 joints': _rclpy_bytes(names[:6], 1, q[:6], q[:6], q[:6]),
        'duplicated': _rclpy_bytes(list(names[:6]) + [names[0]], 1, q, q, q),
        'velocity has 6 values': serialize_message(JointState(name=list(names), position=list(q),
                                                              velocity=list(q[:6]), effort=list(q))),
        'position has 0 values': _rclpy_bytes(names, 1, None, q, q),
        'undecodable': b'\x00\x01\x00\x00\x01\x02',
    }
    for why, data in cases.items():
        with pytest.raises(BadMessage, match=why):
            wire.read(data, position=True, velocity=True)
    for k, bad in enumerate((math.nan, math.inf, -math.inf)):
        for f in range(3):
            vals = [q.copy(), q.copy(), q.copy()]
            vals[f][k + 2] = bad
            for data in (wire.encode(5, *vals), _rclpy_bytes(names, 5, *vals)):
                with pytest.raises(BadMessage, match=f'non-finite {("position", "velocity", "effort")[f]}'):
                    wire.read(data, position=True, velocity=True, effort=True)
    # big endian (another CDR kind): read through rclpy, which refuses or decodes it alike
    with pytest.raises(BadMessage):
        wire.read(b'\x00\x00' + wire.encode(5, q, q, q)[2:], position=True)
    # the encapsulation's options bytes (end padding in XTypes) do not change the layout
    data = bytearray(wire.encode(5, q + 1, q, q))
    data[3] = 2
    assert wire.matches(bytes(data)) and np.array_equal(wire.read(bytes(data), position=True)[1], q + 1)
    # huge finite values whose sum overflows are not refused
    big = np.full(7, 1e308)
    assert np.array_equal(wire.read(wire.encode(5, big, big, big), position=True)[1], big)


def test_effort_only_reader():
    """A torque command: effort only; asking for a missing field is refused, an
    unasked missing field is None (msgconv's rule)."""
    names = _names('lwr4')
    wire = JointStateWire(names, ('effort',))
    tau = np.arange(7.0)
    data = wire.encode(3, effort=tau)
    t, p, v, e = wire.read(data, effort=True)
    assert (t, p, v) == (3, None, None) and np.array_equal(e, tau)
    with pytest.raises(BadMessage, match='position has 0 values'):
        wire.read(data, position=True)
    # a full state read by the effort-only reader: the slow path, effort in robot order
    t, p, v, e = wire.read(_rclpy_bytes(names, 4, tau, tau, tau), effort=True)
    assert t == 4 and np.array_equal(p, tau) and np.array_equal(e, tau)
    with pytest.raises(ValueError, match='not a field'):
        wire.encode(3, position=tau, effort=tau)


def test_values_are_fresh():
    names = _names('panda')
    wire = JointStateWire(names)
    data = wire.encode(1, np.ones(7), np.ones(7), np.ones(7))
    _, p, _, _ = wire.read(data, position=True)
    wire.encode(2, np.zeros(7), np.zeros(7), np.zeros(7))
    p[0] = 5.0
    assert np.array_equal(wire.read(data, position=True)[1], np.ones(7))
    assert deserialize_message(data, JointState).position[0] == 1.0


def test_frame_and_stamp():
    names = _names('panda')
    wire = JointStateWire(names, frame_id='base')
    data = wire.encode(9, np.ones(7), np.ones(7), np.ones(7))
    assert deserialize_message(data, JointState).header.frame_id == 'base'
    assert not JointStateWire(names).matches(data)
    assert JointStateWire(names).read(data, position=True)[0] == 9
    assert JointStateWire.stamp(_rclpy_bytes(['x'], 77)) == 77      # even of a refused message
    assert header_stamp(encode_joint_state(names, 5, effort=np.zeros(7)), JointState) == 5
    with pytest.raises(BadMessage):
        header_stamp(b'junk', JointState)


@pytest.mark.parametrize('frame', ['world', '', 'tool_link'])
def test_wrench(frame):
    wire = WrenchStampedWire(frame)
    rng = np.random.default_rng(1)
    for t in STAMPS:
        f, m = rng.normal(size=(2, 3))
        data = wire.encode(t, f, m)
        msg = deserialize_message(data, WrenchStamped)
        assert (msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec, msg.header.frame_id) == (t, frame)
        assert [msg.wrench.force.x, msg.wrench.force.y, msg.wrench.force.z] == f.tolist()
        assert [msg.wrench.torque.x, msg.wrench.torque.y, msg.wrench.torque.z] == m.tolist()
        theirs = serialize_message(fill_wrench(WrenchStamped(), t, frame, f, m))
        for d in (data, theirs):
            got = wire.read(d)
            assert got[:2] == (t, frame) and np.array_equal(got[2], f) and np.array_equal(got[3], m)
    other = serialize_message(fill_wrench(WrenchStamped(), 3, 'elsewhere', (1, 2, 3), (4, 5, 6)))
    assert wire.read(other)[1] == 'elsewhere'          # another frame: read, and the caller decides
    with pytest.raises(BadMessage, match='non-finite wrench'):
        wire.read(wire.encode(1, (0, math.nan, 0), (0, 0, 0)))
    with pytest.raises(BadMessage, match='non-finite wrench'):
        wire.read(serialize_message(fill_wrench(WrenchStamped(), 1, frame, (0, 0, 0), (math.inf, 0, 0))))


@pytest.mark.parametrize('frame', ['world', 'base_link'])
def test_pose(frame):
    """PoseStampedWire: what rclpy deserializes is msgconv.fill_pose's message."""
    from geometry_msgs.msg import PoseStamped

    from robot_impedance.nodes.cdr import PoseStampedWire
    from robot_impedance.io.msgconv import fill_pose, matrix_from_quat
    wire = PoseStampedWire(frame)
    rng = np.random.default_rng(4)
    for t in STAMPS:
        p = rng.normal(size=3)
        q = rng.normal(size=4)
        R = matrix_from_quat(q)
        got = deserialize_message(wire.encode(t, p, R), PoseStamped)
        want = fill_pose(PoseStamped(), t, frame, p, R)
        assert got == want

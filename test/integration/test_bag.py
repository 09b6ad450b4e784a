"""robot_impedance.io.bag: bags written from rclpy-serialized bytes, read back with rosbags."""

import json
import os

os.environ.setdefault('ROS_DOMAIN_ID', str(1 + os.getpid() % 100))
os.environ.setdefault('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')

import signal  # noqa: E402
import subprocess  # noqa: E402
import sys  # noqa: E402
import textwrap  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402
import pytest  # noqa: E402
import yaml  # noqa: E402
from geometry_msgs.msg import PoseStamped, WrenchStamped  # noqa: E402
from rclpy.serialization import serialize_message  # noqa: E402
from rosbags.highlevel import AnyReader  # noqa: E402
from rosbags.rosbag2 import Reader  # noqa: E402
from rosbags.typesys import Stores, get_typestore  # noqa: E402
from sensor_msgs.msg import JointState  # noqa: E402
from std_msgs.msg import Bool  # noqa: E402

from robot_impedance.io import bag  # noqa: E402

JOINTS = [f'panda_joint{i}' for i in range(1, 8)]
REPO = Path(__file__).resolve().parents[2]


def joint_state(k: int, rng: np.random.Generator) -> JointState:
    msg = JointState()
    msg.header.stamp.sec = 1000 + k // 1000
    msg.header.stamp.nanosec = (k % 1000) * 1_000_000
    msg.header.frame_id = 'base'
    msg.name = list(JOINTS)
    msg.position = rng.normal(size=7).tolist()
    msg.velocity = rng.normal(size=7).tolist()
    msg.effort = rng.normal(size=7).tolist()
    return msg


def wrench(k: int, rng: np.random.Generator) -> WrenchStamped:
    msg = WrenchStamped()
    msg.header.frame_id = 'ee'
    msg.header.stamp.sec = k
    f, t = rng.normal(size=3), rng.normal(size=3)
    msg.wrench.force.x, msg.wrench.force.y, msg.wrench.force.z = map(float, f)
    msg.wrench.torque.x, msg.wrench.torque.y, msg.wrench.torque.z = map(float, t)
    return msg


def pose(k: int, rng: np.random.Generator) -> PoseStamped:
    msg = PoseStamped()
    msg.header.frame_id = 'world'
    msg.header.stamp.sec = k
    p = rng.normal(size=3)
    q = rng.normal(size=4)
    q /= np.linalg.norm(q)
    msg.pose.position.x, msg.pose.position.y, msg.pose.position.z = map(float, p)
    (msg.pose.orientation.x, msg.pose.orientation.y, msg.pose.orientation.z,
     msg.pose.orientation.w) = map(float, q)
    return msg


def flag(k: int, rng: np.random.Generator) -> Bool:
    return Bool(data=bool(k % 3 == 0))


TOPICS = {
    '/joint_states': ('sensor_msgs/msg/JointState', joint_state),
    '/wrench': ('geometry_msgs/msg/WrenchStamped', wrench),
    '/ee_pose': ('geometry_msgs/msg/PoseStamped', pose),
    '/engaged': ('std_msgs/msg/Bool', flag),
}


def write_sample_bag(path: Path, n: int, **writer_kw) -> dict[str, list]:
    """Write n messages per topic (interleaved, 1 ms apart); return the rclpy messages."""
    rng = np.random.default_rng(7)
    sent: dict[str, list] = {t: [] for t in TOPICS}
    t0 = 1_700_000_000_000_000_000
    with bag.BagWriter(path, **writer_kw) as writer:
        for topic, (msgtype, _) in TOPICS.items():
            writer.add_topic(topic, msgtype)
        for k in range(n):
            for j, (topic, (_, make)) in enumerate(TOPICS.items()):
                msg = make(k, rng)
                sent[topic].append(msg)
                writer.write(topic, serialize_message(msg), t0 + k * 1_000_000 + j,
                             publish_time_ns=t0 + k * 1_000_000)
    return sent


@pytest.mark.parametrize('compression', bag.COMPRESSIONS)
def test_round_trip_through_rosbags(tmp_path: Path, compression: str) -> None:
    path = tmp_path / 'run'
    n = 300
    sent = write_sample_bag(path, n, compression=compression, chunk_size=16 * 1024)

    assert sorted(p.name for p in path.iterdir()) == ['metadata.yaml', 'run_0.mcap']
    info = yaml.safe_load((path / 'metadata.yaml').read_text())['rosbag2_bagfile_information']
    assert info['version'] == 9
    assert info['storage_identifier'] == 'mcap'
    assert info['relative_file_paths'] == ['run_0.mcap']
    assert info['message_count'] == n * len(TOPICS)
    assert info['duration']['nanoseconds'] == (n - 1) * 1_000_000 + len(TOPICS) - 1

    with Reader(path) as reader:
        assert {k: (v.msgtype, v.msgcount) for k, v in reader.topics.items()} == {
            t: (msgtype, n) for t, (msgtype, _) in TOPICS.items()}
        qos = reader.connections[0].ext.offered_qos_profiles
        assert qos[0].reliability.name == 'RELIABLE'
    assert bag.topic_counts(path) == {t: n for t in TOPICS}
    assert bag.topic_types(path) == {t: v[0] for t, v in TOPICS.items()}

    got = bag.read_bag(path)
    assert {t: len(v) for t, v in got.items()} == {t: n for t in TOPICS}
    for k in (0, 1, n // 2, n - 1):
        js_sent, (_, js) = sent['/joint_states'][k], got['/joint_states'][k]
        assert list(js.name) == JOINTS
        assert js.header.frame_id == 'base'
        assert (js.header.stamp.sec, js.header.stamp.nanosec) == (
            js_sent.header.stamp.sec, js_sent.header.stamp.nanosec)
        np.testing.assert_array_equal(js.position, js_sent.position)
        np.testing.assert_array_equal(js.velocity, js_sent.velocity)
        np.testing.assert_array_equal(js.effort, js_sent.effort)
        w_sent, (_, w) = sent['/wrench'][k], got['/wrench'][k]
        assert (w.wrench.force.z, w.wrench.torque.x) == (
            w_sent.wrench.force.z, w_sent.wrench.torque.x)
        p_sent, (_, p) = sent['/ee_pose'][k], got['/ee_pose'][k]
        assert (p.pose.position.y, p.pose.orientation.w) == (
            p_sent.pose.position.y, p_sent.pose.orientation.w)
        assert got['/engaged'][k][1].data == sent['/engaged'][k].data
    times = [t for t, _ in got['/wrench']]
    assert times == sorted(times)


def test_embedded_definitions_are_full_and_hash_like_jazzy(tmp_path: Path) -> None:
    path = tmp_path / 'defs'
    write_sample_bag(path, 2)
    jazzy = get_typestore(Stores.ROS2_JAZZY)
    with AnyReader([path]) as reader:  # verifies type_description_hash against the msgdefs
        for conn in reader.connections:
            assert conn.msgdef.data == bag.message_definition(conn.msgtype)
            assert conn.digest == jazzy.hash_rihs01(conn.msgtype)
    pose_def = bag.message_definition('geometry_msgs/msg/PoseStamped')
    assert pose_def.startswith('# A Pose with reference coordinate frame and timestamp')
    for dep in ('std_msgs/Header', 'builtin_interfaces/Time', 'geometry_msgs/Pose',
                'geometry_msgs/Point', 'geometry_msgs/Quaternion'):
        assert f'{"=" * 80}\nMSG: {dep}\n' in pose_def
    assert 'float64 w 1' in pose_def  # defaults kept, from the .msg file


def test_mcap_is_a_ros2_mcap_for_other_readers(tmp_path: Path) -> None:
    """The mcap library (Foxglove's format) reads it with its ros2 decoder too."""
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory

    path = tmp_path / 'foxglove'
    sent = write_sample_bag(path, 20, compression='lz4')
    with open(path / 'foxglove_0.mcap', 'rb') as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        assert reader.get_header().profile == 'ros2'
        summary = reader.get_summary()
        assert summary.statistics.message_count == 20 * len(TOPICS)
        assert {s.encoding for s in summary.schemas.values()} == {'ros2msg'}
        assert {c.message_encoding for c in summary.channels.values()} == {'cdr'}
        efforts = [m.effort for _, c, _, m in reader.iter_decoded_messages(
            topics=['/joint_states'])]
    assert [list(e) for e in efforts] == [list(m.effort) for m in sent['/joint_states']]


def test_refuses_to_overwrite(tmp_path: Path) -> None:
    path = tmp_path / 'once'
    write_sample_bag(path, 1)
    before = (path / 'once_0.mcap').read_bytes()
    with pytest.raises(bag.BagExistsError, match='refusing to overwrite'):
        bag.BagWriter(path)
    (tmp_path / 'empty_dir').mkdir()
    with pytest.raises(FileExistsError):
        bag.BagWriter(tmp_path / 'empty_dir')
    assert (path / 'once_0.mcap').read_bytes() == before


def test_writer_rejects_misuse(tmp_path: Path) -> None:
    with bag.BagWriter(tmp_path / 'misuse') as writer:
        writer.add_topic('/a', 'std_msgs/msg/Bool')
        with pytest.raises(bag.BagError, match='added already'):
            writer.add_topic('/a', 'std_msgs/msg/Bool')
        with pytest.raises(bag.BagError, match='not added'):
            writer.write('/b', b'', 0)
        with pytest.raises(bag.BagError, match='no message definition'):
            writer.add_topic('/c', 'nope_msgs/msg/Nothing')
    with pytest.raises(bag.BagError, match='closed'):
        writer.write('/a', serialize_message(Bool()), 1)
    assert bag.topic_counts(tmp_path / 'misuse') == {'/a': 0}
    with pytest.raises(bag.BagError, match='compression'):
        bag.BagWriter(tmp_path / 'bad', compression='gzip')


def test_joint_state_series_matches_joints_by_name() -> None:
    ordered = JointState(name=['a', 'b', 'c'], position=[1.0, 2.0, 3.0],
                         velocity=[10.0, 20.0, 30.0], effort=[])
    shuffled = JointState(name=['c', 'a'], position=[33.0, 11.0], velocity=[], effort=[5.0, 6.0])
    shuffled.header.stamp.sec, shuffled.header.stamp.nanosec = 2, 500
    series = bag.joint_state_series([(100, ordered), (200, shuffled)], names=['a', 'b', 'c'], strict=False)
    np.testing.assert_array_equal(series.position, [[1, 2, 3], [11, np.nan, 33]])
    np.testing.assert_array_equal(series.velocity, [[10, 20, 30], [np.nan] * 3])
    np.testing.assert_array_equal(series.effort, [[np.nan] * 3, [6, np.nan, 5]])
    np.testing.assert_array_equal(series.t_ns, [100, 200])
    np.testing.assert_array_equal(series.stamp_ns, [0, 2_000_000_500])
    np.testing.assert_allclose(series.seconds(), [0, 1e-7])
    assert series.column('c') == 2
    assert bag.joint_state_series([(0, shuffled), (1, ordered)]).names == ('c', 'a', 'b')


def test_joint_state_series_refuses_another_robots_messages() -> None:
    """With the robot's names given, a message with other joint names (another
    robot's graph on the topic, or a partial one) gives no row and is counted."""
    ours = JointState(name=['a', 'b'], position=[1.0, 2.0], velocity=[], effort=[])
    theirs = JointState(name=['x1', 'x2'], position=[9.0, 9.0], velocity=[], effort=[])
    partial = JointState(name=['b'], position=[5.0], velocity=[], effort=[])
    mixed = JointState(name=['a', 'b', 'x1'], position=[7.0, 7.0, 7.0], velocity=[], effort=[])
    samples = [(0, ours), (1, theirs), (2, partial), (3, mixed), (4, ours)]
    series = bag.joint_state_series(samples, names=['b', 'a'])
    assert series.refused == 3 and len(series) == 2
    np.testing.assert_array_equal(series.position, [[2, 1], [2, 1]])
    np.testing.assert_array_equal(series.t_ns, [0, 4])
    cols = bag.joint_state_series(samples, names=['a'], expect=['a', 'b'])
    assert cols.refused == 3 and cols.position.tolist() == [[1.0], [1.0]]


def test_read_joint_states_from_bag(tmp_path: Path) -> None:
    path = tmp_path / 'js'
    sent = write_sample_bag(path, 50)
    series = bag.read_joint_states(path, '/joint_states', names=JOINTS[::-1])
    assert series.names == tuple(JOINTS[::-1])
    js = sent['/joint_states']
    np.testing.assert_array_equal(series.position[:, 0], [m.position[6] for m in js])
    np.testing.assert_array_equal(series.effort[:, 6], [m.effort[0] for m in js])
    with pytest.raises(bag.BagError, match='no topic'):
        bag.read_bag(path, ['/missing'])


KILLED_WRITER = textwrap.dedent('''
    import os, signal, sys
    from rclpy.serialization import serialize_message
    from sensor_msgs.msg import JointState
    from std_msgs.msg import Bool
    from robot_impedance.io.bag import BagWriter

    path, n_flushed, n_lost = sys.argv[1], int(sys.argv[2]), int(sys.argv[3])
    writer = BagWriter(path, chunk_size=8 * 1024)  # several complete chunks on the way
    writer.add_topic('/js', 'sensor_msgs/msg/JointState')
    writer.add_topic('/flag', 'std_msgs/msg/Bool')
    writer.add_topic('/never', 'std_msgs/msg/Bool')
    for k in range(n_flushed + n_lost):
        writer.write('/js', serialize_message(JointState(name=['j'], position=[float(k)])), k)
        writer.write('/flag', serialize_message(Bool(data=True)), k)
        if k == n_flushed - 1:
            writer.flush()
    print('written', flush=True)
    os.kill(os.getpid(), signal.SIGKILL)
''')


@pytest.mark.timeout(60)
def test_killed_writer_bag_is_recovered(tmp_path: Path) -> None:
    path = tmp_path / 'killed'
    n_flushed, n_lost = 1000, 20  # the last 20 are in the chunk being built: lost
    proc = subprocess.run(
        [sys.executable, '-c', KILLED_WRITER, str(path), str(n_flushed), str(n_lost)],
        env={**os.environ, 'PYTHONPATH': f'{REPO}{os.pathsep}{os.environ.get("PYTHONPATH", "")}'},
        capture_output=True, text=True, timeout=50)
    assert proc.returncode == -signal.SIGKILL, proc.stderr
    assert 'written' in proc.stdout

    assert not bag.bag_is_complete(path)
    with pytest.raises(bag.BagIncompleteError, match='recover_bag'):
        bag.read_bag(path)
    # metadata.yaml was rewritten by flush(): it already tells what survived
    info = yaml.safe_load((path / 'metadata.yaml').read_text())['rosbag2_bagfile_information']
    assert info['message_count'] == 2 * n_flushed

    counts = bag.recover_bag(path)
    assert counts == {'/js': n_flushed, '/flag': n_flushed, '/never': 0}
    assert bag.bag_is_complete(path)
    assert (path / 'killed_0.mcap.truncated').is_file()
    assert bag.topic_counts(path) == counts
    got = bag.read_bag(path)
    assert [m.position[0] for _, m in got['/js']] == [float(k) for k in range(n_flushed)]
    assert [t for t, _ in got['/flag']] == list(range(n_flushed))
    assert bag.topic_types(path)['/never'] == 'std_msgs/msg/Bool'
    assert bag.recover_bag(path) == counts  # a complete bag is left alone


@pytest.mark.timeout(60)
def test_torn_chunk_is_dropped_not_misread(tmp_path: Path) -> None:
    """A file cut inside a chunk record (SIGKILL mid-write) keeps the chunks before it."""
    path = tmp_path / 'torn'
    with bag.BagWriter(path, chunk_size=4 * 1024, compression='none') as writer:
        writer.add_topic('/js', 'sensor_msgs/msg/JointState')
        for k in range(2000):
            writer.write('/js', serialize_message(JointState(name=['j'], position=[float(k)])), k)
    data = (path / 'torn_0.mcap').read_bytes()
    (path / 'torn_0.mcap').write_bytes(data[: len(data) // 2])
    counts = bag.recover_bag(path)
    assert 0 < counts['/js'] < 2000
    got = bag.read_bag(path)['/js']
    assert [m.position[0] for _, m in got] == [float(k) for k in range(counts['/js'])]


def test_writer_keeps_every_message_of_five_busy_topics(tmp_path: Path) -> None:
    """The writer keeps every message of 5 topics x 10 000 7-joint JointStates (its rate is printed)."""
    rng = np.random.default_rng(0)
    payloads = [serialize_message(joint_state(k, rng)) for k in range(1000)]
    topics = [f'/arm{i}/joint_states' for i in range(5)]
    rates = {}
    for compression in bag.COMPRESSIONS:
        n = 0
        with bag.BagWriter(tmp_path / compression, compression=compression) as writer:
            for t in topics:
                writer.add_topic(t, 'sensor_msgs/msg/JointState')
            start = time.perf_counter()
            for k in range(10_000):
                for t in topics:
                    writer.write(t, payloads[k % 1000], k * 1_000_000)
                    n += 1
            writer.close()
            rates[compression] = n / (time.perf_counter() - start)
        assert bag.topic_counts(tmp_path / compression) == {t: 10_000 for t in topics}
    print('writer throughput (msgs/s):', {k: round(v) for k, v in rates.items()})
    # The rate is a figure (printed above), never an assert: speed goals are benchmark figures.


# -- report (robot_impedance.experiments.report reads through this module's loaders) -----------------

def write_drifting_arm(path: Path, n: int = 500) -> dict:
    """JointState at 1 kHz: joint 3 drifts 1e-4 rad per sample, efforts = joint index * sin."""
    q0 = np.linspace(-1.0, 1.0, 7)
    with bag.BagWriter(path) as writer:
        writer.add_topic('/joint_states', 'sensor_msgs/msg/JointState')
        writer.add_topic('/engaged', 'std_msgs/msg/Bool')
        for k in range(n):
            q = q0.copy()
            q[2] += 1e-4 * k
            effort = np.arange(7) * np.sin(k / 50.0)
            # joints in a different order each message: the report must match by name
            order = np.roll(np.arange(7), k % 7)
            msg = JointState(name=[JOINTS[i] for i in order], position=q[order].tolist(),
                             velocity=[0.0] * 7, effort=effort[order].tolist())
            msg.header.stamp.sec, msg.header.stamp.nanosec = divmod(2_000_000_000 + k * 1_000_000, 10**9)
            # received at half the simulated rate's pace (a wall clock 2x faster)
            writer.write('/joint_states', serialize_message(msg), 5_000_000_000 + k * 500_000)
            if k % 100 == 0:
                writer.write('/engaged', serialize_message(Bool(data=True)),
                             5_000_000_000 + k * 500_000)
    peak_effort = float(np.max(np.abs(6 * np.sin(np.arange(n) / 50))))
    return {'drift': 1e-4 * (n - 1), 'effort': peak_effort}


def test_report_metrics_and_figures(tmp_path: Path) -> None:
    from robot_impedance.experiments import report

    path = tmp_path / 'arm'
    expected = write_drifting_arm(path)
    out = tmp_path / 'report'
    result = report.write_report(path, out, kind='joint_hold')
    m = result.metrics
    head = m['headline']
    assert head['state_topic'] == '/joint_states'
    assert head['max_drift_rad'] == pytest.approx(expected['drift'], rel=1e-9)
    assert head['max_drift_joint'] == 'panda_joint3'
    assert head['max_abs_effort'] == {'/joint_states': pytest.approx(expected['effort'])}
    summary = json.loads(json.dumps(result.as_dict()))
    assert summary['headline']['max_drift_joint'] == 'panda_joint3'
    with pytest.raises(ValueError, match='unknown report kind'):
        report.write_report(path, tmp_path / 'x', kind='no_such_kind')
    with pytest.raises(bag.BagError, match='no topic'):
        report.write_report(path, tmp_path / 'x', topics=['missing'])
    js = m['joint_states']['/joint_states']
    assert js['samples'] == 500
    assert js['max_drift_joint'] == 'panda_joint3'
    assert js['max_drift'] == pytest.approx(expected['drift'], rel=1e-9)
    assert js['joints']['panda_joint1']['max_abs_drift'] == 0.0
    assert js['joints']['panda_joint3']['final_drift'] == pytest.approx(expected['drift'])
    assert js['max_abs_effort_joint'] == 'panda_joint7'
    assert js['max_abs_effort'] == pytest.approx(expected['effort'])
    # simulated time from the stamps (1 kHz, 0.499 s from t = 2 s); the receive
    # rate in wall-clock time apart
    assert js['rate_hz'] == pytest.approx(1000.0)
    assert js['duration_s'] == pytest.approx(0.499)
    assert m['topics']['/joint_states']['receive_rate_hz_wall'] == pytest.approx(2000.0)
    assert m['topics']['/engaged'] == {'type': 'std_msgs/msg/Bool', 'count': 5, 'refused': 0,
                                       'duration_s': None, 'rate_hz': None,
                                       'receive_rate_hz_wall': pytest.approx(20.0)}
    assert m['bag']['message_count'] == 505
    assert m['bag']['duration_s'] == pytest.approx(0.499)
    assert m['bag']['start_s'] == pytest.approx(2.0)
    assert m['bag']['wall_duration_s'] == pytest.approx(0.2495)
    assert json.loads((out / 'metrics.json').read_text()) == json.loads(json.dumps(m))
    md = (out / 'metrics.md').read_text()
    assert '| panda_joint3 | 0.0499 |' in md and '`/engaged`' in md
    assert '## Headline (joint_hold): all checks pass' in md and '| max_drift_joint | panda_joint3 |' in md
    assert 'receive rate [Hz, wall clock]' in md
    assert sorted(p.name for p in result.figures) == ['joint_states_drift.png',
                                                      'joint_states_joints.png']
    for png in result.figures:
        assert png.read_bytes()[:8] == b'\x89PNG\r\n\x1a\n' and png.stat().st_size > 10_000


def test_report_cli(tmp_path: Path) -> None:
    path = tmp_path / 'arm'
    write_drifting_arm(path, n=50)
    env = {**os.environ, 'PYTHONPATH': f'{REPO}{os.pathsep}{os.environ.get("PYTHONPATH", "")}'}
    cli = [sys.executable, '-m', 'robot_impedance.experiments.report']
    done = subprocess.run([*cli, str(path), '--out', str(tmp_path / 'out'),
                           '--kind', 'joint_hold', '--topic', 'joint_states',
                           '--joints', 'panda_joint2', 'panda_joint3'],
                          env=env, capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stderr
    metrics = json.loads((tmp_path / 'out' / 'metrics.json').read_text())
    assert metrics['headline']['max_drift_joint'] == 'panda_joint3'
    assert list(metrics['joint_states']['/joint_states']['joints']) == ['panda_joint2',
                                                                        'panda_joint3']
    bad = subprocess.run([*cli, str(path), '--out', str(tmp_path / 'o2'), '--topic', '/engaged'],
                         env=env, capture_output=True, text=True, timeout=120)
    assert bad.returncode == 2 and 'not JointState' in bad.stderr

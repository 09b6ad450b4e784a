"""The recorder as a real process on real topics: it records exactly what was sent."""

import os

os.environ.setdefault('ROS_DOMAIN_ID', str(1 + os.getpid() % 100))
os.environ.setdefault('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')

import json  # noqa: E402
import signal  # noqa: E402
import subprocess  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402
from collections.abc import Callable, Iterator  # noqa: E402
from pathlib import Path  # noqa: E402

import pytest  # noqa: E402
import rclpy  # noqa: E402
import yaml  # noqa: E402
from geometry_msgs.msg import WrenchStamped  # noqa: E402
from rclpy.context import Context  # noqa: E402
from rclpy.duration import Duration  # noqa: E402
from rclpy.executors import SingleThreadedExecutor  # noqa: E402
from rclpy.node import Node  # noqa: E402
from rclpy.qos import QoSProfile, ReliabilityPolicy  # noqa: E402
from sensor_msgs.msg import JointState  # noqa: E402
from std_msgs.msg import Bool, String  # noqa: E402

from robot_impedance.io import bag  # noqa: E402
from robot_impedance.nodes.recorder import (  # noqa: E402
    Recorder,
    RecorderError,
    TopicSpec,
    parse_topic_spec,
    subscription_qos,
)

REPO = Path(__file__).resolve().parents[2]
JOINTS = [f'panda_joint{i}' for i in range(1, 8)]
_TEST_RUN = f'{os.getpid()}'  # topic prefix: no crosstalk with another run on this domain


def topic(name: str) -> str:
    return f'/t{_TEST_RUN}/{name}'


# -- fixtures ---------------------------------------------------------------------------

@pytest.fixture
def ros() -> Iterator[tuple[Node, SingleThreadedExecutor]]:
    """An in-test node in its own Context."""
    context = Context()
    rclpy.init(context=context)
    node = rclpy.create_node('recorder_test_publisher', context=context)
    executor = SingleThreadedExecutor(context=context)
    executor.add_node(node)
    yield node, executor
    executor.shutdown()
    node.destroy_node()
    rclpy.shutdown(context=context)


@pytest.fixture
def start_recorder(tmp_path: Path) -> Iterator[Callable[..., subprocess.Popen]]:
    """Start ``python -m robot_impedance.nodes.recorder`` with ROS parameters; killed at teardown."""
    procs: list[subprocess.Popen] = []

    def start(**params: str) -> subprocess.Popen:
        args = [sys.executable, '-m', 'robot_impedance.nodes.recorder', '--ros-args']
        for key, value in params.items():
            args += ['-p', f'{key}:={value}']
        env = {**os.environ,
               'PYTHONPATH': os.pathsep.join([str(REPO), os.environ.get('PYTHONPATH', '')]),
               'PYTHONUNBUFFERED': '1'}
        log = open(tmp_path / f'recorder{len(procs)}.log', 'w')
        proc = subprocess.Popen(args, env=env, stdout=log, stderr=subprocess.STDOUT, cwd=tmp_path)
        log.close()
        procs.append(proc)
        return proc

    yield start
    for proc in procs:
        if proc.poll() is None:
            proc.kill()
            proc.wait(timeout=5)


def recorder_log(tmp_path: Path, index: int = 0) -> str:
    return (tmp_path / f'recorder{index}.log').read_text()


def topics_param(specs: list[str]) -> str:
    """The quoted form, as a --params-file or a careful user writes it."""
    return '[' + ', '.join(f"'{s}'" for s in specs) + ']'


def reliable(depth: int) -> QoSProfile:
    return QoSProfile(depth=depth, reliability=ReliabilityPolicy.RELIABLE)


def wait_for_subscriber(executor, publishers, proc: subprocess.Popen, log: Callable[[], str],
                        timeout: float = 20.0) -> None:
    deadline = time.monotonic() + timeout
    while min(p.get_subscription_count() for p in publishers) < 1:
        assert proc.poll() is None, f'recorder exited early:\n{log()}'
        assert time.monotonic() < deadline, f'recorder never subscribed:\n{log()}'
        executor.spin_once(timeout_sec=0.05)


def publish_paced(publishers_and_messages, n: int, rate_hz: float) -> None:
    """Publish message k (k < n) on every publisher at rate_hz, without drifting."""
    start = time.perf_counter()
    for k in range(n):
        while (wait := start + k / rate_hz - time.perf_counter()) > 0:
            time.sleep(wait)
        for publisher, make in publishers_and_messages:
            publisher.publish(make(k))


def stop(proc: subprocess.Popen, sig: int, log: Callable[[], str]) -> float:
    """Send sig, wait for the exit; return the seconds the recorder took to exit."""
    sent = time.monotonic()
    proc.send_signal(sig)
    proc.wait(timeout=10)
    took = time.monotonic() - sent
    assert proc.returncode == 0, log()
    return took


def joint_state(k: int) -> JointState:
    msg = JointState(name=list(JOINTS), position=[k * 1e-3 + i for i in range(7)],
                     velocity=[float(k)] * 7, effort=[-float(k)] * 7)
    msg.header.stamp.sec, msg.header.stamp.nanosec = k // 1000, (k % 1000) * 1_000_000
    return msg


def wrench(k: int) -> WrenchStamped:
    msg = WrenchStamped()
    msg.header.frame_id = 'ee'
    msg.wrench.force.z = float(k)
    return msg


def flag(k: int) -> Bool:
    return Bool(data=k % 2 == 0)


# -- pure helpers -----------------------------------------------------------------------

def test_parse_topic_spec() -> None:
    assert parse_topic_spec('/js') == TopicSpec('/js', None)
    assert parse_topic_spec(' /js:sensor_msgs/msg/JointState ') == (
        '/js', 'sensor_msgs/msg/JointState')
    assert parse_topic_spec('/js:sensor_msgs/JointState').msgtype == 'sensor_msgs/msg/JointState'
    for bad in ('', ':std_msgs/msg/Bool', '/a:Bool', '/a:std_msgs/srv/Bool'):
        with pytest.raises(RecorderError):
            parse_topic_spec(bad)


def test_subscription_qos_follows_publishers() -> None:
    be = bag.qos_profile_dict(reliability='best_effort')
    latched = bag.qos_profile_dict(durability='transient_local')
    assert subscription_qos([], 10) == {'history': 'keep_last', 'depth': 10,
                                        'reliability': 'reliable', 'durability': 'volatile'}
    assert subscription_qos([be, latched], 5)['reliability'] == 'best_effort'
    assert subscription_qos([latched], 5)['durability'] == 'transient_local'
    assert subscription_qos([latched, bag.qos_profile_dict()], 5)['durability'] == 'volatile'


@pytest.mark.timeout(30)
def test_parameters_are_validated_in_process(tmp_path: Path) -> None:
    from rclpy.parameter import Parameter

    context = Context()
    rclpy.init(context=context)
    try:
        with pytest.raises(RecorderError, match='topics is required'):
            Recorder(context=context)
        with pytest.raises(RecorderError, match='compression'):
            Recorder(context=context, parameter_overrides=[
                Parameter('topics', value=['/a:std_msgs/msg/Bool']),
                Parameter('compression', value='gzip')])
        with pytest.raises(RecorderError, match='within 0.2 s'):
            Recorder(context=context, parameter_overrides=[
                Parameter('topics', value=[topic('nobody_publishes_this')]),
                Parameter('discovery_timeout', value=0.2)])
        node = Recorder(context=context, parameter_overrides=[
            Parameter('topics', value=['/a:std_msgs/msg/Bool']),
            Parameter('output', value=str(tmp_path / 'in_process'))])
        # read-only: structure is fixed for the life of the node
        result = node.set_parameters([Parameter('qos_depth', value=5)])[0]
        assert not result.successful
        assert node.get_parameter('qos_depth').value == 1000
        assert node.close() == {'/a': 0}
        node.destroy_node()
        assert bag.topic_types(tmp_path / 'in_process') == {'/a': 'std_msgs/msg/Bool'}
    finally:
        rclpy.shutdown(context=context)


# -- real processes ---------------------------------------------------------------------

@pytest.mark.timeout(90)
def test_sigint_records_exactly_what_was_sent(ros, start_recorder, tmp_path: Path) -> None:
    node, executor = ros
    n = 1500
    js, wr, fl = topic('joint_states'), topic('wrench'), topic('engaged')
    pubs = [node.create_publisher(JointState, js, reliable(n)),
            node.create_publisher(WrenchStamped, wr, reliable(n)),
            node.create_publisher(Bool, fl, reliable(n))]
    out = tmp_path / 'sigint_bag'
    # js has no type: the recorder discovers it from the graph (the publisher exists)
    # the documented, unquoted form: -p topics:=[a, b:pkg/msg/T]
    proc = start_recorder(
        topics=f'[{js}, {wr}:geometry_msgs/msg/WrenchStamped, {fl}:std_msgs/msg/Bool]',
        output=str(out))
    log = lambda: recorder_log(tmp_path)  # noqa: E731
    wait_for_subscriber(executor, pubs, proc, log)

    publish_paced(list(zip(pubs, (joint_state, wrench, flag))), n, rate_hz=1000.0)
    assert all(p.wait_for_all_acked(Duration(seconds=20)) for p in pubs)
    took = stop(proc, signal.SIGINT, log)  # at once: the last ones are still queued

    assert took < 15.0, f'recorder took {took:.2f} s to exit'  # exits by itself; the 1 s goal is the benchmark's
    assert bag.bag_is_complete(out)
    assert bag.topic_types(out) == {js: 'sensor_msgs/msg/JointState',
                                    wr: 'geometry_msgs/msg/WrenchStamped',
                                    fl: 'std_msgs/msg/Bool'}
    assert bag.topic_counts(out) == {js: n, wr: n, fl: n}
    data = bag.read_bag(out)
    assert [m.wrench.force.z for _, m in data[wr]] == [float(k) for k in range(n)]
    assert [m.data for _, m in data[fl]] == [k % 2 == 0 for k in range(n)]
    series = bag.joint_state_series(data[js])
    assert series.names == tuple(JOINTS)
    assert series.velocity[:, 3].tolist() == [float(k) for k in range(n)]
    t = series.seconds()
    assert (t[1:] >= t[:-1]).all() and 1.0 < t[-1] < 30.0  # receive times, ~1 kHz
    log_text = log()
    assert f'{js}={n}' in log_text and f'{wr}={n}' in log_text, log_text


@pytest.mark.timeout(90)
@pytest.mark.parametrize('executor_kind', ['single', 'batch'])
def test_sigterm_closes_the_bag_and_keeps_publish_times(ros, start_recorder, tmp_path, executor_kind) -> None:
    from mcap.reader import make_reader

    node, executor = ros
    n = 1000
    js, wr = topic('js_term'), topic('wrench_term')
    pubs = [node.create_publisher(JointState, js, reliable(n)),
            node.create_publisher(WrenchStamped, wr, reliable(n))]
    status: list[dict] = []
    node.create_subscription(String, '/recorder/status',
                             lambda m: status.append(json.loads(m.data)), 10)
    out = tmp_path / 'sigterm_bag'
    proc = start_recorder(
        topics=topics_param([f'{js}:sensor_msgs/msg/JointState',
                             f'{wr}:geometry_msgs/msg/WrenchStamped']),
        output=str(out), executor=executor_kind, compression='lz4', status_period='0.2')
    log = lambda: recorder_log(tmp_path)  # noqa: E731
    wait_for_subscriber(executor, pubs, proc, log)

    publish_paced(list(zip(pubs, (joint_state, wrench))), n, rate_hz=2000.0)
    assert all(p.wait_for_all_acked(Duration(seconds=20)) for p in pubs)
    deadline = time.monotonic() + 10
    while not status or status[-1]['counts'] != {js: n, wr: n}:
        assert time.monotonic() < deadline, f'status: {status[-1:]}\n{log()}'
        executor.spin_once(timeout_sec=0.05)
    assert status[-1]['recording'] and status[-1]['output'] == str(out)
    assert status[-1]['matched'] == {js: 1, wr: 1}   # the publishers its subscriptions matched
    took = stop(proc, signal.SIGTERM, log)

    assert took < 15.0, f'recorder took {took:.2f} s to exit'  # exits by itself; the 1 s goal is the benchmark's
    assert bag.topic_counts(out) == {js: n, wr: n}
    assert bag.topic_types(out) == {js: 'sensor_msgs/msg/JointState',
                                    wr: 'geometry_msgs/msg/WrenchStamped'}
    with open(out / 'sigterm_bag_0.mcap', 'rb') as f:
        reader = make_reader(f)
        messages = list(reader.iter_messages())
        channels = reader.get_summary().channels.values()
    assert len(messages) == 2 * n
    # publishers discovered after the subscription still reach the MCAP channel records
    for channel in channels:
        assert yaml.safe_load(channel.metadata['offered_qos_profiles'])[0]['reliability'] == (
            'reliable')
    # single and batch pass the publisher's source timestamp: sent before received; batch
    # writes the receive times in order though it takes messages in bursts (a message
    # stamped by the middleware just as a burst was taken may open the next one)
    lags = [m.log_time - m.publish_time for _, _, m in messages]
    log_times = [m.log_time for _, _, m in messages]
    assert all(b >= a - 1_000_000 for a, b in zip(log_times, log_times[1:]))
    assert all(0 <= lag < 5_000_000_000 for lag in lags)
    assert any(lag > 0 for lag in lags)
    info = yaml.safe_load((out / 'metadata.yaml').read_text())['rosbag2_bagfile_information']
    offered = info['topics_with_message_count'][0]['topic_metadata']['offered_qos_profiles']
    assert offered and offered[0]['reliability'] == 'reliable'


@pytest.mark.timeout(120)
def test_keeps_up_with_five_joint_state_topics_at_1khz(ros, start_recorder, tmp_path) -> None:
    node, executor = ros
    seconds, rate = 3, 1000.0
    n = int(seconds * rate)
    names = [topic(f'arm{i}/joint_states') for i in range(5)]
    pubs = [node.create_publisher(JointState, t, reliable(n)) for t in names]
    out = tmp_path / 'rate_bag'
    proc = start_recorder(topics=topics_param([f'{t}:sensor_msgs/msg/JointState' for t in names]),
                          output=str(out))
    log = lambda: recorder_log(tmp_path)  # noqa: E731
    wait_for_subscriber(executor, pubs, proc, log)
    msgs = [joint_state(k) for k in range(100)]
    publish_paced([(p, lambda k: msgs[k % 100]) for p in pubs], n, rate_hz=rate)
    assert all(p.wait_for_all_acked(Duration(seconds=30)) for p in pubs)
    stop(proc, signal.SIGINT, log)
    assert bag.topic_counts(out) == {t: n for t in names}


@pytest.mark.timeout(60)
def test_refuses_existing_output_and_unknown_type(start_recorder, tmp_path: Path) -> None:
    existing = tmp_path / 'exists'
    existing.mkdir()
    proc = start_recorder(topics=topics_param(['/a:std_msgs/msg/Bool']), output=str(existing))
    assert proc.wait(timeout=30) == 2
    assert 'refusing to overwrite' in recorder_log(tmp_path, 0)
    assert list(existing.iterdir()) == []

    proc = start_recorder(topics=topics_param([topic('silent')]), discovery_timeout='0.3',
                          output=str(tmp_path / 'never'))
    assert proc.wait(timeout=30) == 2
    assert 'name:pkg/msg/Type' in recorder_log(tmp_path, 1)
    assert not (tmp_path / 'never').exists()


@pytest.mark.timeout(60)
def test_signal_during_discovery_exits_promptly(start_recorder, tmp_path: Path) -> None:
    proc = start_recorder(topics=topics_param([topic('later')]), discovery_timeout='60.0',
                          output=str(tmp_path / 'none'))
    time.sleep(2.0)  # well inside the discovery wait
    took = stop(proc, signal.SIGINT, lambda: recorder_log(tmp_path))
    assert took < 15.0  # exits by itself; the 1 s goal is the benchmark's
    assert not (tmp_path / 'none').exists()


@pytest.mark.timeout(90)
def test_sigkill_loses_at_most_the_last_flush_period(ros, start_recorder, tmp_path) -> None:
    node, executor = ros
    n = 1500
    js = topic('js_kill')
    pub = node.create_publisher(JointState, js, reliable(n))
    out = tmp_path / 'killed_bag'
    proc = start_recorder(topics=topics_param([f'{js}:sensor_msgs/msg/JointState']),
                          output=str(out), flush_period='0.5')
    log = lambda: recorder_log(tmp_path)  # noqa: E731
    wait_for_subscriber(executor, [pub], proc, log)
    publish_paced([(pub, joint_state)], n, rate_hz=1000.0)
    assert pub.wait_for_all_acked(Duration(seconds=20))
    time.sleep(1.5)  # > flush_period: everything received is in a complete chunk
    proc.kill()
    proc.wait(timeout=10)

    assert not bag.bag_is_complete(out)
    assert bag.recover_bag(out) == {js: n}
    series = bag.read_joint_states(out, js)
    assert series.velocity[:, 0].tolist() == [float(k) for k in range(n)]


@pytest.mark.timeout(90)
def test_log_time_is_the_node_clock_under_use_sim_time(ros, start_recorder, tmp_path) -> None:
    from rosgraph_msgs.msg import Clock

    node, executor = ros
    n = 200
    sim_start_ns = 1_000 * 1_000_000_000  # far from the wall clock
    clock_pub = node.create_publisher(Clock, '/clock', reliable(10))
    js = topic('js_sim')
    pub = node.create_publisher(JointState, js, reliable(n))
    out = tmp_path / 'sim_bag'
    proc = start_recorder(topics=topics_param([f'{js}:sensor_msgs/msg/JointState']),
                          output=str(out), use_sim_time='true')
    log = lambda: recorder_log(tmp_path)  # noqa: E731
    wait_for_subscriber(executor, [pub, clock_pub], proc, log)

    def tick(k: int) -> None:
        t = sim_start_ns + k * 1_000_000
        clock = Clock()
        clock.clock.sec, clock.clock.nanosec = divmod(t, 1_000_000_000)
        clock_pub.publish(clock)

    tick(0)
    time.sleep(0.5)  # the recorder's clock has its first sim time before any message

    def step(k: int) -> JointState:
        tick(k)
        time.sleep(0.002)  # the tick gets there first (two topics: no order guarantee)
        return joint_state(k)

    publish_paced([(pub, step)], n, rate_hz=200.0)
    assert pub.wait_for_all_acked(Duration(seconds=20))
    stop(proc, signal.SIGINT, log)
    t_ns = bag.read_joint_states(out, js).t_ns
    assert len(t_ns) == n
    assert (t_ns >= sim_start_ns).all() and (t_ns <= sim_start_ns + n * 1_000_000).all()
    assert (t_ns[1:] >= t_ns[:-1]).all()
    assert t_ns[-1] - t_ns[0] >= (n - 10) * 1_000_000  # it followed the ticks


def test_topics_argument_is_quoted_for_rcl() -> None:
    from robot_impedance.nodes.recorder import quote_topics_argument

    argv = ['recorder', '--ros-args', '-p', 'topics:=[/a, /b:std_msgs/msg/Bool]', '-p', 'x:=1']
    assert quote_topics_argument(argv) == [
        'recorder', '--ros-args', '-p', "topics:=['/a', '/b:std_msgs/msg/Bool']", '-p', 'x:=1']
    assert quote_topics_argument(['-p', 'topics:=/a:std_msgs/msg/Bool']) == [
        '-p', "topics:=['/a:std_msgs/msg/Bool']"]
    quoted = ['--param', "topics:=['/a:x/msg/Y']"]
    assert quote_topics_argument(quoted) == quoted
    # and rcl accepts the result
    context = Context()
    rclpy.init(context=context, args=quote_topics_argument(
        ['x', '--ros-args', '-p', 'topics:=[joint_states:sensor_msgs/msg/JointState, /b]']))
    try:
        node = rclpy.create_node('quoted', context=context,
                                 automatically_declare_parameters_from_overrides=True)
        assert node.get_parameter('topics').value == [
            'joint_states:sensor_msgs/msg/JointState', '/b']
        node.destroy_node()
    finally:
        rclpy.shutdown(context=context)

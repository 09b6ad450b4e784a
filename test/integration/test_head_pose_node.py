"""Node-level tests of head_pose_publisher: a real process, real topics, real
parameter services. Every published pose is checked against HeadTrajectory at its
own stamp, pose = trajectory(stamp − t0), with t0 from the node's status (or set)."""
from __future__ import annotations

import math
import signal
import subprocess
import time

import numpy as np
import pytest
import yaml
from diagnostic_msgs.msg import DiagnosticStatus
from geometry_msgs.msg import PoseStamped
from rcl_interfaces.srv import DescribeParameters
from rosgraph_msgs.msg import Clock

from robot_impedance.nodes.head_pose_node import PARAMS
from robot_impedance.sim.head_trajectory import HeadTrajectory, load_csv, load_yaml
from robot_impedance.io.msgconv import fill_pose, ns_to_stamp, pose_to_arrays, stamp_to_ns
from robot_impedance.nodes.procs import REPO_ROOT, NodeProcess
from rosutil import CONTROL_QOS, LATCHED_QOS, client, exit_limit, running, status_values

pytestmark = pytest.mark.timeout(120)

NODE = 'head_pose_publisher'


def head_proc(tmp_path, params_file=None, **params) -> NodeProcess:
    return NodeProcess(NODE, params_file=params_file, params={'status_period': 0.1, **params},
                       log_path=tmp_path / 'head.log')


class Probe:
    """Collects head_pose (with wall arrival times) and the status."""

    def __init__(self, c):
        self.c = c
        self.poses, self.arrivals = [], []
        self.status, self.level, self.message = {}, None, ''
        self.sub = c.node.create_subscription(PoseStamped, 'head_pose', self._on_pose, CONTROL_QOS)
        c.node.create_subscription(DiagnosticStatus, f'{NODE}/status', self._on_status, LATCHED_QOS)

    def _on_pose(self, msg):
        self.poses.append(msg)
        self.arrivals.append(time.monotonic())

    def _on_status(self, msg):
        self.status, self.level, self.message = status_values(msg), msg.level, msg.message

    def connect(self, proc, poses=True):
        ok = self.c.spin_until(lambda: self.status and (not poses or self.poses), 30)
        assert ok, f'{NODE} did not come up:\n' + proc.log_text()[-3000:]

    def status_when(self, pred, timeout=5.0):
        assert self.c.spin_until(lambda: bool(self.status) and pred(self.status), timeout), (self.status,
                                                                                             self.message)
        return self.status

    def stamps(self, poses=None):
        return np.array([stamp_to_ns(m.header.stamp) for m in (self.poses if poses is None else poses)])


def check_poses(poses, traj: HeadTrajectory, t0_ns: int, frame='world'):
    """Each pose is the trajectory at its own stamp (to 1e-9)."""
    for m in poses:
        t_ns, fr, pos, quat = pose_to_arrays(m)
        assert fr == frame
        p, q = traj.pose((t_ns - t0_ns) * 1e-9)
        np.testing.assert_allclose(pos, p, rtol=0, atol=1e-9)
        np.testing.assert_allclose(quat, q, rtol=0, atol=1e-9)


@pytest.mark.timeout(60)
def test_parameter_file_loads_and_every_parameter_is_described(tmp_path):
    path = REPO_ROOT / 'config' / 'nodes' / f'{NODE}.yaml'
    values = yaml.safe_load(path.read_text())[NODE]['ros__parameters']
    assert set(values) == {spec.name for spec in PARAMS}
    assert values == {s.name: list(s.default) if isinstance(s.default, list) else s.default for s in PARAMS}
    proc = head_proc(tmp_path, params_file=path, status_period=values['status_period'])
    with client() as c, running(proc):
        got = c.get_params(NODE, list(values), timeout=30)
        for k, want in values.items():
            assert (list(got[k]) if isinstance(want, list) else got[k]) == want, k
        res = c.call(DescribeParameters, f'/{NODE}/describe_parameters',
                     DescribeParameters.Request(names=[spec.name for spec in PARAMS]))
        for spec, d in zip(PARAMS, res.descriptors):
            assert d.description, spec.name
            assert d.read_only == spec.read_only, spec.name
            if isinstance(spec.default, float):
                assert d.floating_point_range, spec.name
        for ro in ({'source': 'relay'}, {'trajectory': 'seed2_sway'}, {'frame_id': 'map'}, {'t0': 3.0}):
            assert c.set_params(NODE, ro)[0].successful is False, ro


def test_publishes_the_trajectory_at_its_stamps_at_the_rate(tmp_path):
    """System time: about `rate` poses per second, stamps strictly increasing on the
    grid t0 + k/rate, each the trajectory at stamp − t0 (t0_ns from the status: the
    first clock value, i.e. the first pose is trajectory time 0)."""
    traj = load_yaml('seed2_sway')   # orientations, and a loop from the file
    rate = 50.0
    proc = head_proc(tmp_path, rate=rate, trajectory='seed2_sway')
    with client() as c, running(proc):
        pr = Probe(c)
        pr.connect(proc)
        st = pr.status_when(lambda s: s.get('t0_ns', '') != '')
        t0_ns = int(st['t0_ns'])
        n0 = len(pr.poses)
        c.spin_for(3.0)
        poses, arrivals = pr.poses[n0:], pr.arrivals[n0:]
        st = pr.status_when(lambda s: int(s['published']) >= len(poses) + n0)
    stamps = pr.stamps(poses)
    assert st['source'] == 'trajectory' and st['holding'] == 'False' and st['frame_id'] == 'world'
    assert np.all(np.diff(stamps) > 0)
    period_ns = int(1e9 / rate)
    assert np.all((pr.stamps() - t0_ns) % period_ns == 0)     # on the grid t0 + k/rate
    check_poses(pr.poses, traj, t0_ns)
    assert stamp_to_ns(pr.poses[0].header.stamp) >= t0_ns   # t0 is the stamp of the very first pose
    assert stamps[0] - t0_ns > 0 and (stamps[-1] - t0_ns) * 1e-9 > 2.5
    assert np.ptp([pose_to_arrays(m)[2][1] for m in poses]) > 0.1            # the head moved ...
    assert np.ptp([pose_to_arrays(m)[3][3] for m in poses]) > 0.05           # ... and turned
    # Rate: by the stamps (node clock) and by the arrivals (wall).
    period = np.diff(stamps) * 1e-9
    mean_rate = 1.0 / period.mean()
    wall_rate = (len(arrivals) - 1) / (arrivals[-1] - arrivals[0])
    print(f'\nrate {rate} Hz: stamps {mean_rate:.3f} Hz (period p50 {np.median(period) * 1e3:.3f} ms, '
          f'p99 {np.percentile(period, 99) * 1e3:.3f} ms, max {period.max() * 1e3:.3f} ms), arrivals '
          f'{wall_rate:.3f} Hz, {len(poses)} poses')
    # Stamps are exact grid points, so a period is a whole number of 1/rate; a tick
    # late by a whole period is skipped and counted, which lowers the mean on a
    # loaded machine (the bounds leave room for that; an idle one gives 50.00 Hz).
    missed = int(np.sum(np.diff(stamps) // period_ns - 1))
    assert int(st['missed_ticks']) >= missed
    assert np.median(np.diff(stamps)) == period_ns
    assert mean_rate == pytest.approx(rate, rel=0.2) and wall_rate == pytest.approx(rate, rel=0.2)


def test_csv_source_with_loop_and_an_explicit_t0(tmp_path):
    """A CSV trajectory, looped by the parameter, with t0 set: poses follow the
    looped trajectory at stamp − t0, and t0 is the one given."""
    closed = HeadTrajectory([0.0, 0.4, 0.8, 1.2], [[0, 0, 1], [0.2, 0, 1], [0.2, 0.2, 1], [0, 0, 1]])
    path = closed.to_csv(tmp_path / 'square.csv')
    t0 = math.floor(time.time()) - 10.0   # trajectory time ≈ 10 s: well into the loop
    proc = head_proc(tmp_path, source='csv', csv=str(path), loop=True, t0=t0, rate=100.0)
    ref = load_csv(path).with_loop(True)
    with client() as c, running(proc):
        pr = Probe(c)
        pr.connect(proc)
        c.spin_until(lambda: len(pr.poses) >= 150, 10)
        st = pr.status
    assert int(st['t0_ns']) == int(t0 * 1e9) and st['loop'] == 'True'
    assert len(pr.poses) >= 150
    check_poses(pr.poses, ref, int(t0 * 1e9))
    ts = (pr.stamps() - int(t0 * 1e9)) * 1e-9
    assert ts.min() > 9.0 and np.ptp(ts) > 1.2      # more than one period seen
    xs = np.array([pose_to_arrays(m)[2] for m in pr.poses])
    assert xs[:, 0].max() > 0.15 and xs[:, 1].max() > 0.15    # the whole square


def test_sim_time_plays_the_trajectory_and_a_clock_going_back_holds(tmp_path):
    """use_sim_time with /clock from the test: stamps are on the grid k/rate of the
    simulated clock, poses are the trajectory at the stamp (t0 = 0 given). The clock then jumps back: nothing older
    than (or as old as) the last stamp is published, the jump is counted and the
    status says holding; once the clock passes the last stamp again the same
    pose(stamp) mapping resumes."""
    traj = load_yaml('seed2_approach')
    proc = head_proc(tmp_path, use_sim_time=True, t0=0.0, rate=100.0)
    with client() as c, running(proc):
        pr = Probe(c)
        clock_pub = c.node.create_publisher(Clock, '/clock', 10)
        pr.connect(proc, poses=False)
        assert c.spin_until(lambda: clock_pub.get_subscription_count() > 0, 20)
        assert pr.poses == [] and pr.message == 'waiting for the clock'
        sent = set()

        def play(t_from_ns, t_to_ns, step_ns=2_000_000):
            for t in range(t_from_ns, t_to_ns + 1, step_ns):
                clock_pub.publish(Clock(clock=ns_to_stamp(t)))
                sent.add(t)
                c.spin_for(0.002)

        play(1_000_000_000, 3_000_000_000)
        c.spin_for(0.3)
        before = list(pr.poses)
        assert len(before) > 100, len(before)
        stamps = pr.stamps(before)
        assert np.all(np.diff(stamps) > 0) and set(stamps.tolist()) <= sent
        assert stamps[0] >= 1_000_000_000 and np.all(stamps % 10_000_000 == 0)   # the grid k/rate
        check_poses(before, traj, 0)
        st = pr.status_when(lambda s: int(s['published']) == len(before))
        assert int(st['t0_ns']) == 0
        missed = int(np.sum(np.diff(stamps) // 10_000_000 - 1))
        assert int(st['missed_ticks']) == missed and missed < len(stamps), (st, missed)
        last = int(stamps[-1])
        # Back by 1.5 s (a rewinding reset): hold.
        play(1_500_000_000, 2_500_000_000)
        st = pr.status_when(lambda s: s['clock_jumps_back'] == '1' and s['holding'] == 'True')
        assert pr.level == DiagnosticStatus.ERROR and 'holding' in pr.message
        assert len(pr.poses) == len(before), 'published while the clock was behind the last stamp'
        # Forward past the last stamp: publishing resumes on the same mapping.
        play(2_502_000_000, 4_000_000_000)
        st = pr.status_when(lambda s: s['holding'] == 'False' and int(s['published']) == len(pr.poses))
        after = pr.poses[len(before):]
        assert len(after) > 50 and pr.level == DiagnosticStatus.OK
        all_stamps = pr.stamps()
        assert np.all(np.diff(all_stamps) > 0) and all_stamps[len(before)] > last
        assert np.all(all_stamps % 10_000_000 == 0)
        check_poses(after, traj, 0)
        assert st['clock_jumps_back'] == '1'


def test_switching_to_sim_time_never_publishes_an_older_stamp(tmp_path):
    """use_sim_time switched on at run time, /clock far behind system time: the node
    holds (publishes nothing) and says so, instead of publishing older stamps."""
    proc = head_proc(tmp_path, rate=50.0)
    with client() as c, running(proc):
        pr = Probe(c)
        clock_pub = c.node.create_publisher(Clock, '/clock', 10)
        pr.connect(proc)
        c.spin_for(0.3)
        assert c.set_params(NODE, {'use_sim_time': True})[0].successful
        n = len(pr.poses)
        for k in range(200):
            clock_pub.publish(Clock(clock=ns_to_stamp(100_000_000_000 + k * 5_000_000)))
            c.spin_for(0.005)
        st = pr.status_when(lambda s: s['holding'] == 'True' and int(s['clock_jumps_back']) >= 1)
        assert pr.level == DiagnosticStatus.ERROR
        c.spin_for(0.3)
        stamps = pr.stamps()
        assert np.all(np.diff(stamps) > 0)
        assert len(pr.poses) <= n + 2    # at most the ticks in flight before the switch
        assert int(st['last_stamp_ns']) == stamps[-1] > 100e9 + 1e9


def _pose(t_ns, frame='world', pos=(0.1, 0.2, 0.3), quat=(0.0, 0.0, 0.0, 1.0)):
    return fill_pose(PoseStamped(), t_ns, frame, pos, quat)


def test_relay_forwards_valid_poses_and_refuses_bad_ones(tmp_path):
    proc = head_proc(tmp_path, source='relay', relay_topic='tracker/pose')
    with client() as c, running(proc):
        pr = Probe(c)
        pub = c.node.create_publisher(PoseStamped, 'tracker/pose', CONTROL_QOS)
        pr.connect(proc, poses=False)
        assert c.spin_until(lambda: pub.get_subscription_count() > 0 and pr.sub.get_publisher_count() > 0, 20)
        c.spin_for(0.3)
        s, c_ = math.sin(0.3), math.cos(0.3)

        def send(msg, n_expected):
            pub.publish(msg)
            assert c.spin_until(lambda: len(pr.poses) >= n_expected, 5 if n_expected > len(pr.poses) else 0.4)
            assert len(pr.poses) == n_expected

        send(_pose(1_000_000_000, pos=(0.5, -0.25, 1.5), quat=(0.0, 0.0, s, c_)), 1)
        t, fr, pos, quat = pose_to_arrays(pr.poses[0])
        assert t == 1_000_000_000 and fr == 'world'          # the tracker's stamp kept
        np.testing.assert_array_equal(pos, [0.5, -0.25, 1.5])
        np.testing.assert_array_equal(quat, [0.0, 0.0, s, c_])
        send(_pose(2_000_000_000, pos=(math.nan, 0.0, 0.0)), 1)        # NaN position
        send(_pose(2_100_000_000, quat=(0.0, math.inf, 0.0, 1.0)), 1)  # inf orientation
        send(_pose(2_200_000_000, quat=(0.0, 0.0, 0.0, 0.0)), 1)       # not a rotation
        send(_pose(2_300_000_000, frame='camera'), 1)                  # another frame
        send(_pose(500_000_000), 1)                                    # older than the last
        send(_pose(1_000_000_000), 1)                                  # as old as the last
        st = pr.status_when(lambda s: s['refused_inputs'] == '3' and s['wrong_frame_inputs'] == '1'
                            and s['stale_inputs'] == '2')
        assert st['published'] == '1'
        send(_pose(3_000_000_000, frame=''), 2)                        # '' is accepted by default
        assert pose_to_arrays(pr.poses[-1])[:2] == (3_000_000_000, 'world')
        # Accepting the camera frame explicitly: republished as world, untransformed.
        assert c.set_params(NODE, {'accept_frames': ['', 'camera']})[0].successful
        send(_pose(4_000_000_000, frame='camera', pos=(1.0, 2.0, 3.0)), 3)
        t, fr, pos, _ = pose_to_arrays(pr.poses[-1])
        assert (t, fr) == (4_000_000_000, 'world')
        np.testing.assert_array_equal(pos, [1.0, 2.0, 3.0])
        # Re-stamped with the node clock (system time here).
        assert c.set_params(NODE, {'restamp': True})[0].successful
        send(_pose(5_000_000_000), 4)
        assert abs(stamp_to_ns(pr.poses[-1].header.stamp) * 1e-9 - time.time()) < 5.0
    log = proc.log_text()
    assert 'refused tracker pose' in log and 'another frame' in log


def test_bad_parameters_are_refused_with_a_reason_and_a_rate_change_applies(tmp_path):
    proc = head_proc(tmp_path, rate=50.0)
    with client() as c, running(proc):
        pr = Probe(c)
        pr.connect(proc)
        for bad in (-1.0, math.nan, math.inf, 0.0, 1e6):
            res = c.set_params(NODE, {'rate': bad})[0]
            assert not res.successful and 'rate' in res.reason, (bad, res.reason)
            print(f'rate={bad}: {res.reason}')
        for name, bad in (('status_period', math.nan), ('status_period', -0.5), ('restamp', 'yes'),
                          ('rate', 'fast'), ('accept_frames', 3)):
            res = c.set_params(NODE, {name: bad})[0]
            assert not res.successful and res.reason, (name, bad)
        assert c.get_params(NODE, ['rate', 'status_period']) == {'rate': 50.0, 'status_period': 0.1}
        assert c.set_params(NODE, {'rate': 20.0})[0].successful
        c.spin_for(0.3)
        n = len(pr.poses)
        c.spin_for(2.0)
        stamps = pr.stamps(pr.poses[n:])
        assert len(stamps) >= 30 and np.all(np.diff(stamps) % 50_000_000 == 0), np.diff(stamps)
        assert np.median(np.diff(stamps)) == 50_000_000
        assert pr.status_when(lambda s: s['rate'] == '20.0')


@pytest.mark.timeout(60)
def test_sigterm_exits_cleanly_within_its_exit_limit(tmp_path):
    proc = head_proc(tmp_path)
    with client() as c:
        proc.start()
        try:
            pr = Probe(c)
            pr.connect(proc)
            t = time.monotonic()
            proc.signal(signal.SIGTERM)
            code = proc.wait(timeout=5.0)
            took = time.monotonic() - t
        finally:
            proc.stop()
    assert code == 0, proc.log_text()
    assert took < exit_limit(), (took, exit_limit())


@pytest.mark.timeout(60)
@pytest.mark.parametrize('params, message', [
    ({'frame_id': 'map'}, "is in frame 'world', not frame_id 'map'"),
    ({'trajectory': 'walk_by_nonexistent'}, 'seed2_approach'),
    ({'source': 'csv'}, 'source csv needs the parameter csv'),
    ({'source': 'csv', 'csv': 'walk_by', 'loop': True}, 'closing waypoint'),
    ({'rate': -5.0}, 'rate out of range'),
])
def test_a_bad_configuration_fails_at_start_with_a_reason(tmp_path, params, message):
    proc = head_proc(tmp_path, **params)
    proc.start()
    try:
        code = proc.wait(timeout=30)
    except subprocess.TimeoutExpired:
        proc.stop()
        raise
    proc.stop()
    assert code == 1 and message in proc.log_text(), proc.log_text()

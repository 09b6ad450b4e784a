"""Node-level tests of scbf_supervisor: a real process, real topics and services.
Bad head input is treated as the worst case (a latched safety shutdown of the
null-space motion), never as "far away"."""
from __future__ import annotations

import math

import numpy as np
import pytest
from diagnostic_msgs.msg import DiagnosticStatus
from geometry_msgs.msg import PoseStamped, Vector3Stamped
from sensor_msgs.msg import JointState
from std_srvs.srv import Trigger

from robot_impedance.io.msgconv import fill_joint_state, fill_pose, make_joint_state, stamp_to_ns
from robot_impedance.nodes.procs import NodeProcess
from robot_impedance.model.robots import load_robot
from robot_impedance.nodes.supervisor_node import STATE_FIELDS
from rosutil import CONTROL_QOS, LATCHED_QOS, client, status_values

pytestmark = pytest.mark.timeout(120)

Q0 = [0.877, -0.969, -0.511, -2.328, -0.419, 1.437, 1.296]
FAR = [-0.16, 0.9, 0.62]


class Probe:
    def __init__(self, c):
        self.desc = load_robot('panda')
        self.deltas, self.states, self.status = [], [], {}
        self.pub_js = c.node.create_publisher(JointState, 'joint_states', CONTROL_QOS)
        self.pub_head = c.node.create_publisher(PoseStamped, 'head_pose', CONTROL_QOS)
        c.node.create_subscription(Vector3Stamped, 'scbf/nullspace_delta', self.deltas.append, CONTROL_QOS)
        c.node.create_subscription(JointState, 'scbf/state', self.states.append, CONTROL_QOS)
        c.node.create_subscription(DiagnosticStatus, 'scbf_supervisor/status',
                                   lambda m: self.status.update(status_values(m)), LATCHED_QOS)

    def state(self, t_ns, q=Q0):
        m = make_joint_state(self.desc.joint_names)
        fill_joint_state(m, t_ns, np.asarray(q, float), np.zeros(7), np.zeros(7))
        self.pub_js.publish(m)

    def head(self, t_ns, pos, frame='world'):
        self.pub_head.publish(fill_pose(PoseStamped(), t_ns, frame, pos, [0, 0, 0, 1.0]))

    def field(self, msg, name):
        return msg.position[STATE_FIELDS.index(name)]


@pytest.fixture
def supervisor(tmp_path):
    p = NodeProcess('scbf_supervisor', params={'robot': 'panda', 'head_max_age': 0.05},
                    log_path=tmp_path / 'sup.log')
    p.start()
    yield p
    assert p.stop() == 0, p.log_text()


def _step(c, pr, t_ns, n_before):
    pr.state(t_ns)
    assert c.spin_until(lambda: len(pr.deltas) > n_before, 10), 'no answer'
    d = pr.deltas[-1]
    assert stamp_to_ns(d.header.stamp) == t_ns
    return d


def _until(c, pr, t_ns, shutdown: bool, tries: int = 30):
    """Answers to states t_ns, t_ns + 1 µs, ... until the shutdown flag is as
    expected: head_pose and joint_states are separate topics, so on a loaded machine
    the state may overtake the head pose it should be judged with. Returns the
    answer, or fails after ``tries`` states (30 µs of stamps, far below any age
    limit)."""
    for i in range(tries):
        d = _step(c, pr, t_ns + i * 1000, len(pr.deltas))
        if (d.vector.z == 1.0) == shutdown:
            return d
        c.spin_for(0.05)
    raise AssertionError(f'shutdown never became {shutdown}')


def test_head_far_away_leaves_the_nominal_gains_and_bad_heads_shut_down(supervisor):
    with client() as c:
        pr = Probe(c)
        assert c.spin_until(lambda: pr.pub_js.get_subscription_count() > 0 and
                            pr.pub_head.get_subscription_count() > 0, 30)
        c.spin_for(0.3)
        # Before any head pose: the shutdown action, not latched.
        d = _step(c, pr, 1_000_000, 0)
        assert d.vector.z == 1.0 and d.vector.x < 0
        # A head far away: solved, small variation, h_min positive and finite.
        t = 2_000_000
        pr.head(t, FAR)
        c.spin_for(0.2)
        d = _until(c, pr, t, shutdown=False)
        t = stamp_to_ns(d.header.stamp)
        assert c.spin_until(lambda: pr.states and stamp_to_ns(pr.states[-1].header.stamp) == t, 5)
        s = pr.states[-1]
        assert pr.field(s, 'h_min') > 0 and pr.field(s, 'qp_status') == 0
        # A NaN head: the worst case, latched shutdown; stiffness to ~0, never "far".
        t = 3_000_000
        pr.head(t, [math.nan, 0.0, 0.5])
        c.spin_for(0.2)
        d = _until(c, pr, t, shutdown=True)
        assert d.vector.x == pytest.approx(-10.0 + 0.01)
        # A good head again does not clear the latch ...
        t = 4_000_000
        pr.head(t, FAR)
        c.spin_for(0.2)
        assert _step(c, pr, t, len(pr.deltas)).vector.z == 1.0
        # ... the reset service does.
        assert c.call(Trigger, '/scbf_supervisor/reset', Trigger.Request()).success
        t = 5_000_000
        pr.head(t, FAR)
        c.spin_for(0.2)
        _until(c, pr, t, shutdown=False)
        assert c.spin_until(lambda: int(pr.status.get('refused_head_poses', 0)) >= 1, 5), pr.status


@pytest.mark.parametrize('fault', ['stale', 'frame', 'jump'])
def test_stale_wrong_frame_or_jumping_head_is_the_worst_case(supervisor, fault):
    with client() as c:
        pr = Probe(c)
        assert c.spin_until(lambda: pr.pub_js.get_subscription_count() > 0 and
                            pr.pub_head.get_subscription_count() > 0, 30)
        c.spin_for(0.3)
        pr.head(1_000_000, FAR)
        c.spin_for(0.2)
        _until(c, pr, 1_000_000, shutdown=False)
        if fault == 'stale':
            t = 1_000_000 + 200_000_000          # 0.2 s after the last head pose > head_max_age
        elif fault == 'frame':
            t = 2_000_000
            pr.head(t, FAR, frame='camera')
        else:
            t = 2_000_000
            pr.head(t, [FAR[0], FAR[1] - 0.5, FAR[2]])  # 0.5 m in 1 ms: 500 m/s
        c.spin_for(0.2)
        d = _until(c, pr, t, shutdown=True)
        t = stamp_to_ns(d.header.stamp)
        assert c.spin_until(lambda: pr.states and stamp_to_ns(pr.states[-1].header.stamp) == t, 5)
        assert pr.field(pr.states[-1], 'qp_status') in (4, 5)   # head_unknown / shutdown


def test_gains_refused_with_a_reason(supervisor):
    with client() as c:
        for bad in ({'gamma': -1.0}, {'a_br': float('nan')}, {'head_max_speed': 0.0}):
            res = c.set_params('scbf_supervisor', bad)
            assert not res[0].successful and res[0].reason, bad
        assert c.set_params('scbf_supervisor', {'gamma': 2.0})[0].successful


def test_a_gain_change_reaches_the_qp_at_the_next_state(supervisor):
    """k_n is a bound of the QP (positivity, eq. 44): after k_n changes the shutdown
    action, Δk_n = −k_n + ε_k, follows the new value at the next state."""
    with client() as c:
        pr = Probe(c)
        assert c.spin_until(lambda: pr.pub_js.get_subscription_count() > 0, 30)
        c.spin_for(0.3)
        assert _step(c, pr, 1_000_000, 0).vector.x == pytest.approx(-10.0 + 0.01)
        assert c.set_params('scbf_supervisor', {'k_n': 20.0})[0].successful
        assert _step(c, pr, 2_000_000, len(pr.deltas)).vector.x == pytest.approx(-20.0 + 0.01)


def test_stale_head_shuts_down_while_stale_then_recovers(tmp_path):
    """Real time: a stale head gives the shutdown action for as long as it is stale;
    with fresh poses again (every h above its margin) it clears by itself after
    recover_hold of ticks (latch false, the default)."""
    p = NodeProcess('scbf_supervisor', params={'robot': 'panda', 'head_max_age': 0.05, 'recover_hold': 0.005},
                    log_path=tmp_path / 'sup.log')
    p.start()
    try:
        with client() as c:
            pr = Probe(c)
            assert c.spin_until(lambda: pr.pub_js.get_subscription_count() > 0 and
                                pr.pub_head.get_subscription_count() > 0, 30)
            c.spin_for(0.3)
            pr.head(1_000_000, FAR)
            c.spin_for(0.2)
            _until(c, pr, 1_000_000, shutdown=False)
            d = _step(c, pr, 300_000_000, len(pr.deltas))       # 0.3 s after the head: stale
            assert d.vector.z == 1.0
            assert _step(c, pr, 301_000_000, len(pr.deltas)).vector.z == 1.0   # still stale
            t = 400_000_000
            pr.head(t, FAR)
            c.spin_for(0.2)
            d = _until(c, pr, t, shutdown=False)                  # after recover_hold / dt ticks
            assert stamp_to_ns(d.header.stamp) >= t + 4 * 1000
    finally:
        assert p.stop() == 0, p.log_text()


def test_head_sampled_from_the_trajectory_by_the_state_stamp(tmp_path):
    """head_source trajectory: no head_pose at all, the head is the trajectory at each
    state's stamp (lockstep: sim time, so a loaded head publisher cannot leave gaps)."""
    p = NodeProcess('scbf_supervisor', params={'robot': 'panda', 'head_source': 'trajectory',
                                               'head_trajectory': 'seed2_paper'}, log_path=tmp_path / 'sup.log')
    p.start()
    try:
        with client() as c:
            pr = Probe(c)
            assert c.spin_until(lambda: pr.pub_js.get_subscription_count() > 0, 30)
            c.spin_for(0.3)
            h = []
            # states 0.4 s apart (within max_stamp_lead of the one before: a larger jump is refused)
            for k, t in enumerate((100_000_000, 500_000_000, 900_000_000, 1_300_000_000, 1_700_000_000,
                                   2_000_000_000)):
                d = _step(c, pr, t, len(pr.deltas))
                assert d.vector.z == 0.0    # answered with a head from the first state on
                assert c.spin_until(lambda: pr.states and stamp_to_ns(pr.states[-1].header.stamp) == t, 5)
                h.append(pr.field(pr.states[-1], 'distance_min'))
            assert math.isfinite(h[0]) and math.isfinite(h[-1]) and h[-1] < h[0] - 0.2   # the head came closer
    finally:
        assert p.stop() == 0, p.log_text()

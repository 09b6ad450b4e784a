"""Node-level tests of impedance_controller: a real process, real topics, real
parameter services."""
from __future__ import annotations

import math

import numpy as np
import pytest
from geometry_msgs.msg import PoseStamped
from sensor_msgs.msg import JointState

from robot_impedance.dynamics import Dynamics
from robot_impedance.msgconv import JointIndex, fill_joint_state, make_joint_state, matrix_from_quat, stamp_to_ns
from robot_impedance.procs import NodeProcess
from robot_impedance.robots import load_robot
from rosutil import CONTROL_QOS, client

pytestmark = pytest.mark.timeout(120)


class Probe:
    def __init__(self, c, robot):
        self.desc = load_robot(robot)
        self.dyn = Dynamics(self.desc)
        self.index = JointIndex(self.desc.joint_names)
        self.cmds, self.poses = [], []
        self.pub = c.node.create_publisher(JointState, 'joint_states', CONTROL_QOS)
        c.node.create_subscription(JointState, 'joint_torque_command', self.cmds.append, CONTROL_QOS)
        c.node.create_subscription(PoseStamped, 'ee_pose', self.poses.append, CONTROL_QOS)

    def state(self, t_ns, q, dq, names=None):
        msg = make_joint_state(names or self.desc.joint_names)
        fill_joint_state(msg, t_ns, q, dq, np.zeros(len(q)))
        self.pub.publish(msg)


@pytest.fixture
def controller(tmp_path):
    p = NodeProcess('impedance_controller', params={'robot': 'lwr4'}, log_path=tmp_path / 'ctl.log')
    p.start()
    yield p
    assert p.stop() == 0, p.log_text()


def _connect(c, probe):
    assert c.spin_until(lambda: probe.pub.get_subscription_count() > 0, 30)
    c.spin_for(0.3)


def test_answers_each_state_with_its_stamp_gravity_and_pose(controller):
    rng = np.random.default_rng(3)
    with client() as c:
        pr = Probe(c, 'lwr4')
        _connect(c, pr)
        for k in range(1, 6):
            q = rng.uniform(pr.desc.q_lower, pr.desc.q_upper)
            dq = rng.uniform(-1, 1, 7)
            pr.state(k * 1_000_000, q, dq)
            assert c.spin_until(lambda: len(pr.cmds) == k and len(pr.poses) == k, 10)
            cmd, pose = pr.cmds[-1], pr.poses[-1]
            assert stamp_to_ns(cmd.header.stamp) == k * 1_000_000 == stamp_to_ns(pose.header.stamp)
            _, _, tau = pr.index.read(cmd, effort=True)
            pr.dyn.update(q, dq)
            np.testing.assert_allclose(tau, pr.dyn.gravity(), atol=1e-12)
            p, R = pr.dyn.frame_pose(pr.desc.tool_frame)
            o = pose.pose.orientation
            np.testing.assert_allclose([pose.pose.position.x, pose.pose.position.y, pose.pose.position.z], p,
                                       atol=1e-12)
            np.testing.assert_allclose(matrix_from_quat([o.x, o.y, o.z, o.w]), R, atol=1e-9)
        # A re-sent state gets the same answer again; an older one none.
        pr.state(5 * 1_000_000, q, dq)
        assert c.spin_until(lambda: len(pr.cmds) == 6, 10)
        assert list(pr.cmds[-1].effort) == list(pr.cmds[-2].effort)
        pr.state(2 * 1_000_000, q, dq)
        c.spin_for(0.5)
        assert len(pr.cmds) == 6


def test_bad_states_are_not_answered(controller):
    with client() as c:
        pr = Probe(c, 'lwr4')
        _connect(c, pr)
        names = list(pr.desc.joint_names)
        q = np.array(pr.desc.q_home, dtype=float)
        bad_q = q.copy()
        bad_q[2] = math.nan
        pr.state(1_000_000, bad_q, np.zeros(7))
        pr.state(2_000_000, q, np.array([0, 0, math.inf, 0, 0, 0, 0.0]))
        pr.state(3_000_000, q, np.zeros(7), names=names[:-1] + ['elbow'])
        msg = make_joint_state(names[:-1])
        fill_joint_state(msg, 4_000_000, q[:-1], np.zeros(6))
        pr.pub.publish(msg)
        c.spin_for(0.8)
        assert pr.cmds == []
        pr.state(5_000_000, q[::-1], np.zeros(7), names=names[::-1])  # permuted: valid
        assert c.spin_until(lambda: len(pr.cmds) == 1, 10)
        _, _, tau = pr.index.read(pr.cmds[0], effort=True)
        pr.dyn.update(q, np.zeros(7))
        np.testing.assert_allclose(tau, pr.dyn.gravity(), atol=1e-12)
    assert 'refused joint state' in controller.log_text()


def test_gain_change_takes_effect_at_the_next_tick_and_bad_values_are_refused(controller):
    with client() as c:
        pr = Probe(c, 'lwr4')
        _connect(c, pr)
        q, dq = np.array(pr.desc.q_home, dtype=float), np.full(7, 0.5)
        pr.dyn.update(q, dq)
        g = pr.dyn.gravity()
        for bad in (-1.0, math.nan, 1e6):
            res = c.set_params('impedance_controller', {'joint_damping': bad})
            assert not res[0].successful and res[0].reason
        res = c.set_params('impedance_controller', {'law': 'no_such_law'})
        assert not res[0].successful and 'one of' in res[0].reason
        pr.state(1_000_000, q, dq)
        assert c.spin_until(lambda: len(pr.cmds) == 1, 10)
        np.testing.assert_allclose(pr.index.read(pr.cmds[-1], effort=True)[2], g, atol=1e-12)
        assert c.set_params('impedance_controller', {'joint_damping': 3.0})[0].successful
        pr.state(2_000_000, q, dq)
        assert c.spin_until(lambda: len(pr.cmds) == 2, 10)
        np.testing.assert_allclose(pr.index.read(pr.cmds[-1], effort=True)[2], g - 3.0 * dq, atol=1e-12)
        assert c.get_params('impedance_controller', ['joint_damping'])['joint_damping'] == 3.0

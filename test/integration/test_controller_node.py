"""Node-level tests of impedance_controller: a real process, real topics, real
parameter services."""
from __future__ import annotations

import math

import numpy as np
import pytest
from geometry_msgs.msg import PoseStamped
from sensor_msgs.msg import JointState

from robot_impedance.model.dynamics import Dynamics
from robot_impedance.io.msgconv import JointIndex, fill_joint_state, make_joint_state, matrix_from_quat, stamp_to_ns
from robot_impedance.nodes.procs import NodeProcess
from robot_impedance.model.robots import load_robot
from rosutil import CONTROL_QOS, client

pytestmark = pytest.mark.timeout(120)

# These tests check the law path, command for command: the command limits (start-up
# ramp, torque-rate limit) are off here; test_faults_limits.py tests them.
# The laws' own bounds are off too (the equations as printed; test_bounded_laws.py tests them).
UNLIMITED = {'ramp_time': 0.0, 'torque_rate_limit': 1e6, 'law_bounds': False}


class Probe:
    def __init__(self, c, robot):
        self.desc = load_robot(robot)
        self.dyn = Dynamics(self.desc)
        self.index = JointIndex(self.desc.joint_names)
        self.cmds, self.poses = [], []
        self.pub = c.node.create_publisher(JointState, 'joint_states', CONTROL_QOS)
        self.subs = [c.node.create_subscription(JointState, 'joint_torque_command', self.cmds.append, CONTROL_QOS),
                     c.node.create_subscription(PoseStamped, 'ee_pose', self.poses.append, CONTROL_QOS)]

    def state(self, t_ns, q, dq, names=None):
        msg = make_joint_state(names or self.desc.joint_names)
        fill_joint_state(msg, t_ns, q, dq, np.zeros(len(q)))
        self.pub.publish(msg)


@pytest.fixture
def controller(tmp_path):
    p = NodeProcess('impedance_controller', params={'robot': 'lwr4', **UNLIMITED}, log_path=tmp_path / 'ctl.log')
    p.start()
    yield p
    assert p.stop() == 0, p.log_text()


def _connect(c, probe, answers=None):
    """Both directions matched: the node hears the probe's states and the probe its
    answers, on ``answers`` (subscriptions; default: the controller's command and pose).
    Matching is asynchronous in each process: one side matched says nothing of the
    other, and an answer sent before the probe's reader matched is lost."""
    subs = probe.subs if answers is None else answers
    assert c.spin_until(lambda: probe.pub.get_subscription_count() > 0
                        and all(s.get_publisher_count() > 0 for s in subs), 30)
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


def _law_params(**kw):
    from robot_impedance.nodes.controller_node import PARAMS
    p = {s.name: s.default for s in PARAMS}
    p.update(law_bounds=False)
    p.update(kw)
    return p


def _expected(law, q, dq, r=None, **kw):
    from robot_impedance.control.laws import LawInput, make_law
    desc = load_robot('lwr4')
    dyn = Dynamics(desc)
    ctl = make_law(law, dyn, _law_params(law=law, **kw))
    dyn.update(q, dq)
    return ctl.compute(LawInput(0.001, q, dq, r))


@pytest.fixture
def observer_law_controller(tmp_path):
    p = NodeProcess('impedance_controller', params={'robot': 'lwr4', 'law': 'momentum_observer', **UNLIMITED,
                                                    'observer_timeout': 0.5},
                    log_path=tmp_path / 'ctl.log')
    p.start()
    yield p
    assert p.stop() == 0, p.log_text()


def test_momentum_observer_law_waits_for_the_residual_of_the_same_state(observer_law_controller):
    """Case III answers a state only with the residual stamped like it; a residual
    for another stamp is not used; a NaN residual is refused; without a residual the
    documented fallback (Case I) answers after observer_timeout and the fault shows."""
    from diagnostic_msgs.msg import DiagnosticStatus
    from rosutil import LATCHED_QOS, status_values
    rng = np.random.default_rng(5)
    with client() as c:
        pr = Probe(c, 'lwr4')
        pub_r = c.node.create_publisher(JointState, 'external_torque', CONTROL_QOS)
        status = {}
        c.node.create_subscription(DiagnosticStatus, 'controller/status',
                                   lambda m: status.update(status_values(m), _msg=m.message), LATCHED_QOS)
        _connect(c, pr)
        assert c.spin_until(lambda: pub_r.get_subscription_count() > 0, 20)
        q = np.array(pr.desc.q_home) + rng.normal(0, 0.05, 7)
        dq = rng.normal(0, 0.2, 7)
        r = rng.normal(0, 2.0, 7)

        def residual(t_ns, values):
            m = make_joint_state(pr.desc.joint_names)
            fill_joint_state(m, t_ns, effort=values)
            pub_r.publish(m)

        residual(1_000_000, r)          # the residual may come first ...
        c.spin_for(0.1)
        pr.state(1_000_000, q, dq)      # ... or second: matched by stamp either way
        assert c.spin_until(lambda: len(pr.cmds) == 1, 10)
        tau = pr.index.read(pr.cmds[0], effort=True)[2]
        np.testing.assert_allclose(tau, _expected('momentum_observer', q, dq, r), atol=1e-9)
        assert np.abs(tau - _expected('nullspace_impedance', q, dq)).max() > 1e-3  # r mattered

        residual(2_000_000, np.full(7, np.nan))   # refused
        residual(7_000_000, r)                     # another state's: not used for this one
        pr.state(2_000_000, q, dq)
        c.spin_for(0.2)
        assert len(pr.cmds) == 1, 'answered without its residual'
        assert c.spin_until(lambda: len(pr.cmds) == 2, 5), 'no fallback after observer_timeout'
        tau = pr.index.read(pr.cmds[1], effort=True)[2]
        np.testing.assert_allclose(tau, _expected('nullspace_impedance', q, dq), atol=1e-9)
        assert c.spin_until(lambda: 'observer silent' in status.get('fault', ''), 5), status
        assert int(status['refused_residuals']) >= 1
        # Residuals resume: the fault clears with the next matched answer.
        pr.state(3_000_000, q, dq)
        residual(3_000_000, r)
        assert c.spin_until(lambda: len(pr.cmds) == 3, 5)
        np.testing.assert_allclose(pr.index.read(pr.cmds[2], effort=True)[2],
                                   _expected('momentum_observer', q, dq, r), atol=1e-9)
        assert c.spin_until(lambda: status.get('fault') == '', 5), status


def test_law_gains_change_at_the_next_tick(tmp_path):
    p = NodeProcess('impedance_controller', params={'robot': 'lwr4', 'law': 'nullspace_impedance', **UNLIMITED},
                    log_path=tmp_path / 'ctl.log')
    with client() as c:
        p.start()
        try:
            pr = Probe(c, 'lwr4')
            _connect(c, pr)
            q = np.array(pr.desc.q_home) + 0.05
            dq = np.full(7, 0.1)
            pr.state(1_000_000, q, dq)
            assert c.spin_until(lambda: len(pr.cmds) == 1, 10)
            np.testing.assert_allclose(pr.index.read(pr.cmds[0], effort=True)[2],
                                       _expected('nullspace_impedance', q, dq), atol=1e-9)
            res = c.set_params('impedance_controller', {'K_p': 500.0, 'K_d': 20.0, 'x_d': [-0.2, -0.1, 0.9]})
            assert all(r.successful for r in res)
            for bad in ({'K_p': float('nan')}, {'K_d': -1.0}, {'x_d': [0.0, 0.0]}, {'q_d': [0.0] * 6}):
                res = c.set_params('impedance_controller', bad)
                assert not res[0].successful and res[0].reason, bad
            pr.state(2_000_000, q, dq)
            assert c.spin_until(lambda: len(pr.cmds) == 2, 10)
            np.testing.assert_allclose(pr.index.read(pr.cmds[1], effort=True)[2],
                                       _expected('nullspace_impedance', q, dq, K_p=500.0, K_d=20.0,
                                                 x_d=[-0.2, -0.1, 0.9]), atol=1e-9)
        finally:
            assert p.stop() == 0, p.log_text()


def test_bad_state_after_a_good_one_gets_the_safe_command(controller):
    """The documented safe law for an unusable state: gravity compensation of the
    last valid configuration (no stiffness, no damping on a velocity it cannot trust)."""
    with client() as c:
        pr = Probe(c, 'lwr4')
        _connect(c, pr)
        q = np.array(pr.desc.q_home) + 0.1
        pr.state(1_000_000, q, np.zeros(7))
        assert c.spin_until(lambda: len(pr.cmds) == 1, 10)
        bad = q.copy()
        bad[0] = math.nan
        pr.state(2_000_000, bad, np.zeros(7))
        assert c.spin_until(lambda: len(pr.cmds) == 2, 10)
        assert stamp_to_ns(pr.cmds[1].header.stamp) == 2_000_000
        pr.dyn.update(q, np.zeros(7))
        np.testing.assert_allclose(pr.index.read(pr.cmds[1], effort=True)[2], pr.dyn.gravity(), atol=1e-12)

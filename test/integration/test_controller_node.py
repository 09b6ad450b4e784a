"""Node-level tests of impedance_controller: a real process, real topics, real
parameter services.

The tests that need no fresh process share one controller (``controller``, module
scope; they come first): their stamps continue above every stamp it has seen
(``LINE``), and a parameter a test changes is set back at its end. A test that needs
a node that has never seen a valid state, or other start parameters, starts its own
(``solo``: the shared one stopped first)."""
from __future__ import annotations

import math

import numpy as np
import pytest
from diagnostic_msgs.msg import DiagnosticStatus
from sensor_msgs.msg import JointState

from robot_impedance.io.msgconv import fill_joint_state, make_joint_state, matrix_from_quat
from robot_impedance.nodes.procs import NodeProcess
from probes import UNLIMITED, SharedNode, StampLine, connect, expected_torque
from probes import ControllerProbe as Probe
from rosutil import CONTROL_QOS, LATCHED_QOS, client, status_values

pytestmark = pytest.mark.timeout(120)

# These tests check the law path, command for command: the command limits (start-up
# ramp, torque-rate limit) are off here (probes.UNLIMITED); test_faults_limits.py tests them.
# The laws' own bounds are off too (the equations as printed; test_bounded_laws.py tests them).
PARAMS = {'robot': 'lwr4', **UNLIMITED}
LINE = StampLine()      # the stamps the shared controller has seen


def _start(tmp_path, **params):
    p = NodeProcess('impedance_controller', params={**PARAMS, **params}, log_path=tmp_path / 'ctl.log')
    p.start()
    return p


def _ready(proc, tries: int = 20):
    """States until one is answered (an answer sent before the probe's reader matched
    in the node is lost: the next state gets another)."""
    with client('test_ready') as c:
        pr = Probe(c, 'lwr4', LINE)
        connect(c, pr)
        q = np.array(pr.desc.q_home, dtype=float)
        for k in range(1, tries + 1):
            pr.state(k * 1_000_000, q, np.zeros(7))
            if c.spin_until(lambda: pr.cmds, 3):
                return
    raise AssertionError(f'the shared controller answered none of {tries} states:\n{proc.log_text()[-3000:]}')


@pytest.fixture(scope='module')
def shared(tmp_path_factory):
    d = tmp_path_factory.mktemp('controller')
    node = SharedNode(lambda: NodeProcess('impedance_controller', params=PARAMS, log_path=d / 'ctl.log'), _ready)
    yield node
    node.stop()


@pytest.fixture
def controller(shared):
    """The module's controller, for the tests that need no fresh process."""
    return shared.get()


@pytest.fixture
def solo(shared):
    """No shared controller while the test runs a controller of its own."""
    shared.stop()


@pytest.fixture
def fresh_controller(solo, tmp_path):
    """A controller of its own: one that has never seen a valid state."""
    p = _start(tmp_path)
    yield p
    assert p.stop() == 0, p.log_text()


def test_answers_each_state_with_its_stamp_gravity_and_pose(controller):
    rng = np.random.default_rng(3)
    with client() as c:
        pr = Probe(c, 'lwr4', LINE)
        connect(c, pr)
        for k in range(1, 6):
            q = rng.uniform(pr.desc.q_lower, pr.desc.q_upper)
            dq = rng.uniform(-1, 1, 7)
            pr.state(k * 1_000_000, q, dq)
            assert c.spin_until(lambda: len(pr.cmds) == k and len(pr.poses) == k, 10)
            cmd, pose = pr.cmds[-1], pr.poses[-1]
            assert pr.stamp(cmd) == k * 1_000_000 == pr.stamp(pose)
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


def test_gain_change_takes_effect_at_the_next_tick_and_bad_values_are_refused(controller):
    with client() as c:
        pr = Probe(c, 'lwr4', LINE)
        connect(c, pr)
        q, dq = np.array(pr.desc.q_home, dtype=float), np.full(7, 0.5)
        pr.dyn.update(q, dq)
        g = pr.dyn.gravity()
        damping = c.get_params('impedance_controller', ['joint_damping'])['joint_damping']
        assert damping == 0.0       # the default: the command below is g alone
        try:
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
        finally:
            assert c.set_params('impedance_controller', {'joint_damping': damping})[0].successful


def test_bad_state_after_a_good_one_gets_the_safe_command(controller):
    """The documented safe law for an unusable state: gravity compensation of the
    last valid configuration (no stiffness, no damping on a velocity it cannot trust)."""
    with client() as c:
        pr = Probe(c, 'lwr4', LINE)
        connect(c, pr)
        q = np.array(pr.desc.q_home) + 0.1
        pr.state(1_000_000, q, np.zeros(7))
        assert c.spin_until(lambda: len(pr.cmds) == 1, 10)
        bad = q.copy()
        bad[0] = math.nan
        pr.state(2_000_000, bad, np.zeros(7))
        assert c.spin_until(lambda: len(pr.cmds) == 2, 10)
        assert pr.stamp(pr.cmds[1]) == 2_000_000
        pr.dyn.update(q, np.zeros(7))
        np.testing.assert_allclose(pr.index.read(pr.cmds[1], effort=True)[2], pr.dyn.gravity(), atol=1e-12)


def test_bad_states_are_not_answered(fresh_controller):
    """(Its own process: after a valid state, an unusable one gets the safe command.)"""
    with client() as c:
        pr = Probe(c, 'lwr4')
        connect(c, pr)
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
    assert 'refused joint state' in fresh_controller.log_text()


@pytest.fixture
def observer_law_controller(solo, tmp_path):
    p = _start(tmp_path, law='momentum_observer', observer_timeout=0.5)
    yield p
    assert p.stop() == 0, p.log_text()


def test_momentum_observer_law_waits_for_the_residual_of_the_same_state(observer_law_controller):
    """Case III answers a state only with the residual stamped like it; a residual
    for another stamp is not used; a NaN residual is refused; without a residual the
    documented fallback (Case I) answers after observer_timeout and the fault shows."""
    rng = np.random.default_rng(5)
    with client() as c:
        pr = Probe(c, 'lwr4')
        pub_r = c.node.create_publisher(JointState, 'external_torque', CONTROL_QOS)
        status = {}
        c.node.create_subscription(DiagnosticStatus, 'controller/status',
                                   lambda m: status.update(status_values(m), _msg=m.message), LATCHED_QOS)
        connect(c, pr)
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
        np.testing.assert_allclose(tau, expected_torque('momentum_observer', q, dq, r), atol=1e-9)
        assert np.abs(tau - expected_torque('nullspace_impedance', q, dq)).max() > 1e-3  # r mattered

        residual(2_000_000, np.full(7, np.nan))   # refused
        residual(7_000_000, r)                     # another state's: not used for this one
        pr.state(2_000_000, q, dq)
        c.spin_for(0.2)
        assert len(pr.cmds) == 1, 'answered without its residual'
        assert c.spin_until(lambda: len(pr.cmds) == 2, 5), 'no fallback after observer_timeout'
        tau = pr.index.read(pr.cmds[1], effort=True)[2]
        np.testing.assert_allclose(tau, expected_torque('nullspace_impedance', q, dq), atol=1e-9)
        assert c.spin_until(lambda: 'observer silent' in status.get('fault', ''), 5), status
        assert int(status['refused_residuals']) >= 1
        # Residuals resume: the fault clears with the next matched answer.
        pr.state(3_000_000, q, dq)
        residual(3_000_000, r)
        assert c.spin_until(lambda: len(pr.cmds) == 3, 5)
        np.testing.assert_allclose(pr.index.read(pr.cmds[2], effort=True)[2],
                                   expected_torque('momentum_observer', q, dq, r), atol=1e-9)
        assert c.spin_until(lambda: status.get('fault') == '', 5), status


def test_law_gains_change_at_the_next_tick(solo, tmp_path):
    p = NodeProcess('impedance_controller', params={**PARAMS, 'law': 'nullspace_impedance'},
                    log_path=tmp_path / 'ctl.log')
    with client() as c:
        p.start()
        try:
            pr = Probe(c, 'lwr4')
            connect(c, pr)
            q = np.array(pr.desc.q_home) + 0.05
            dq = np.full(7, 0.1)
            pr.state(1_000_000, q, dq)
            assert c.spin_until(lambda: len(pr.cmds) == 1, 10)
            np.testing.assert_allclose(pr.index.read(pr.cmds[0], effort=True)[2],
                                       expected_torque('nullspace_impedance', q, dq), atol=1e-9)
            res = c.set_params('impedance_controller', {'K_p': 500.0, 'K_d': 20.0, 'x_d': [-0.2, -0.1, 0.9]})
            assert all(r.successful for r in res)
            for bad in ({'K_p': float('nan')}, {'K_d': -1.0}, {'x_d': [0.0, 0.0]}, {'q_d': [0.0] * 6}):
                res = c.set_params('impedance_controller', bad)
                assert not res[0].successful and res[0].reason, bad
            pr.state(2_000_000, q, dq)
            assert c.spin_until(lambda: len(pr.cmds) == 2, 10)
            np.testing.assert_allclose(pr.index.read(pr.cmds[1], effort=True)[2],
                                       expected_torque('nullspace_impedance', q, dq, K_p=500.0, K_d=20.0,
                                                       x_d=[-0.2, -0.1, 0.9]), atol=1e-9)
        finally:
            assert p.stop() == 0, p.log_text()

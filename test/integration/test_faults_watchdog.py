"""Fault injection, the controller's watchdog and bad input (real processes, real
topics): joint_states that stop arriving latch a fault on controller/status that
~/clear_faults refuses to clear while the cause lasts and clears once states come
again; NaN or Inf on every input topic of the controller and of the supervisor is
refused, counted and never reaches a command."""
from __future__ import annotations

import math

import numpy as np
import pytest
from diagnostic_msgs.msg import DiagnosticStatus
from geometry_msgs.msg import PoseStamped, Vector3Stamped, WrenchStamped
from sensor_msgs.msg import JointState
from std_srvs.srv import Trigger

from robot_impedance.io.msgconv import fill_joint_state, fill_pose, make_joint_state, set_stamp, stamp_to_ns
from robot_impedance.nodes.procs import NodeProcess
from rosutil import CONTROL_QOS, LATCHED_QOS, client, status_values
from probes import UNLIMITED, connect, expected_torque
from probes import ControllerProbe as Probe

pytestmark = pytest.mark.timeout(180)
MS = 1_000_000
OK, ERROR = 0, 2   # DiagnosticStatus levels (bytes in the message)


class Status:
    def __init__(self, c, topic):
        self.v, self.level = {}, None
        c.node.create_subscription(DiagnosticStatus, topic, self._on, LATCHED_QOS)

    def _on(self, m):
        self.v = status_values(m)
        self.level = int.from_bytes(m.level, 'little') if isinstance(m.level, bytes) else m.level


def test_state_that_stops_arriving_latches_a_fault_until_cleared_after_it_resumes(tmp_path):
    proc = NodeProcess('impedance_controller', params={'robot': 'lwr4', 'state_timeout': 0.3, **UNLIMITED},
                       log_path=tmp_path / 'ctl.log')
    proc.start()
    try:
        with client() as c:
            st = Status(c, 'controller/status')
            pr = Probe(c, 'lwr4')
            connect(c, pr)
            q = np.array(pr.desc.q_home, float)
            pr.state(MS, q, np.zeros(7))
            assert c.spin_until(lambda: len(pr.cmds) == 1, 10)
            # No more states: detected within state_timeout (+ the status period).
            assert c.spin_until(lambda: 'joint_states silent' in st.v.get('fault', ''), 10), st.v
            assert st.level == ERROR
            res = c.call(Trigger, '/impedance_controller/clear_faults', Trigger.Request())
            assert not res.success and 'cause still present' in res.message and 'joint_states silent' in res.message
            # States resume (every 20 ms from now on): the cause is gone, the fault stays
            # latched until cleared.
            k = [1]

            def tick():
                k[0] += 1
                pr.state(k[0] * MS, q, np.zeros(7))
            c.node.create_timer(0.02, tick)
            assert c.spin_until(lambda: len(pr.cmds) >= 2, 10)
            assert c.spin_until(lambda: st.v.get('fault') == '' and 'joint_states silent' in
                                st.v.get('latched_faults', ''), 10), st.v
            assert st.level == ERROR
            res = c.call(Trigger, '/impedance_controller/clear_faults', Trigger.Request())
            assert res.success and 'state_silent' in res.message, res.message
            assert c.spin_until(lambda: st.v.get('latched_faults') == '' and st.level == OK, 10), \
                st.v
    finally:
        assert proc.stop() == 0, proc.log_text()


def test_nan_and_inf_on_every_input_topic_are_refused(tmp_path):
    ctl = NodeProcess('impedance_controller', params={'robot': 'lwr4', 'law': 'momentum_observer',
                                                      'observer_timeout': 0.3, **UNLIMITED},
                      log_path=tmp_path / 'ctl.log')
    sup = NodeProcess('scbf_supervisor', params={'robot': 'panda'}, log_path=tmp_path / 'sup.log')
    ctl.start()
    sup.start()
    try:
        with client() as c:
            cs = Status(c, 'controller/status')
            ss = Status(c, 'scbf_supervisor/status')
            pr = Probe(c, 'lwr4')
            pubs = {t: c.node.create_publisher(m, t, CONTROL_QOS) for t, m in (
                ('external_torque', JointState), ('ee_target', PoseStamped),
                ('scbf/nullspace_delta', Vector3Stamped), ('ee_wrench', WrenchStamped),
                ('head_pose', PoseStamped))}
            deltas = []
            c.node.create_subscription(Vector3Stamped, 'scbf/nullspace_delta', deltas.append, CONTROL_QOS)
            connect(c, pr)
            assert c.spin_until(lambda: all(p.get_subscription_count() > 0 for p in pubs.values()), 30)
            c.spin_for(0.3)
            q = np.array(pr.desc.q_home, float) + 0.05
            dq = np.full(7, 0.1)
            n_ref = 0
            for bad in (math.nan, math.inf, -math.inf):
                # joint_states: q and dq (one at a time: only the newest queued state is read)
                bq = q.copy()
                bq[1] = bad
                bdq = dq.copy()
                bdq[4] = bad
                for qq, vv in ((bq, dq), (q, bdq)):
                    pr.state(MS, qq, vv)
                    n_ref += 1
                    assert c.spin_until(lambda: int(cs.v.get('refused_states', 0)) >= n_ref, 10), cs.v
                # external_torque, ee_target, scbf/nullspace_delta, ee_wrench
                m = make_joint_state(pr.desc.joint_names)
                fill_joint_state(m, MS, effort=np.full(7, bad))
                pubs['external_torque'].publish(m)
                pubs['ee_target'].publish(fill_pose(PoseStamped(), MS, 'world', [0.0, bad, 0.5], [0, 0, 0, 1.0]))
                d = Vector3Stamped()
                set_stamp(d.header, MS)
                d.vector.x = bad
                pubs['scbf/nullspace_delta'].publish(d)
                w = WrenchStamped()
                set_stamp(w.header, MS)
                w.header.frame_id = 'world'
                w.wrench.force.z = bad
                pubs['ee_wrench'].publish(w)
            keys = ('refused_states', 'refused_residuals', 'refused_targets', 'refused_deltas', 'refused_wrenches')
            assert c.spin_until(lambda: all(int(cs.v.get(k, 0)) >= 3 for k in keys), 10), cs.v
            assert pr.cmds == []      # nothing valid yet: no command at all
            # The state itself, then no valid residual for it: the documented fallback
            # (Case I, the trusted targets x_d, q_d without the residual) after observer_timeout.
            pr.state(2 * MS, q, dq)
            assert c.spin_until(lambda: len(pr.cmds) == 1, 10)
            np.testing.assert_allclose(pr.index.read(pr.cmds[0], effort=True)[2],
                                       expected_torque('nullspace_impedance', q, dq), atol=1e-9)
            # ee_target was refused: x_d unchanged (the fallback above used the default x_d).
            # The supervisor: NaN/Inf joint_states refused (no answer), NaN/Inf head poses
            # are the worst case (shutdown of the null-space motion).
            names = ['panda_joint%d' % i for i in range(1, 8)]
            pub_js = c.node.create_publisher(JointState, 'joint_states', CONTROL_QOS)
            for i, bad in enumerate((math.nan, math.inf)):
                js = make_joint_state(names)
                qq = np.array([0.877, -0.969, -0.511, -2.328, -0.419, 1.437, 1.296])
                qq[0] = bad
                fill_joint_state(js, 3 * MS, qq, np.zeros(7), np.zeros(7))
                pub_js.publish(js)
                assert c.spin_until(lambda: int(ss.v.get('refused_states', 0)) >= i + 1, 15), ss.v
                pubs['head_pose'].publish(fill_pose(PoseStamped(), 3 * MS, 'world', [bad, 0.9, 0.6], [0, 0, 0, 1.0]))
            assert c.spin_until(lambda: int(ss.v.get('refused_states', 0)) >= 2 and
                                int(ss.v.get('refused_head_poses', 0)) >= 2, 15), ss.v
            assert not [d for d in deltas if stamp_to_ns(d.header.stamp) == 3 * MS]
            assert all(np.all(np.isfinite(m.effort)) for m in pr.cmds)
    finally:
        assert sup.stop() == 0, sup.log_text()
        assert ctl.stop() == 0, ctl.log_text()

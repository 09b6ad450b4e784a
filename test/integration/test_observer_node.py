"""Node-level tests of torque_observer: a real process, real topics, real parameter
services, driven with joint_states from an in-process simulator run (the ball push of
test_observers) and checked against MomentumObserver run in-process on the same
states: the same numbers must come back through ROS."""
from __future__ import annotations

import math

import numpy as np
import pytest
import yaml
from diagnostic_msgs.msg import DiagnosticStatus
from rcl_interfaces.srv import DescribeParameters
from geometry_msgs.msg import WrenchStamped
from sensor_msgs.msg import JointState
from std_msgs.msg import Bool

from robot_impedance.model.dynamics import Dynamics
from robot_impedance.io.msgconv import JointIndex, fill_joint_state, make_joint_state, stamp_to_ns, wrench_to_arrays
from robot_impedance.nodes.observer_node import NOMINAL_DT, PARAMS
from robot_impedance.control.observers import MomentumObserver, contact_detected, wrench_from_torque
from robot_impedance.nodes.procs import REPO_ROOT, NodeProcess
from robot_impedance.model.robots import load_robot
from rosutil import CONTROL_QOS, LATCHED_QOS, client, running, status_values
from test_observers import ball_push, contact_span

pytestmark = pytest.mark.timeout(180)

NODE = 'torque_observer'
DEFAULTS = {'K_I': [8.0] * 7, 'max_dt': 0.05, 'max_residual': 1000.0, 'contact_threshold': 2.0}


def observer_proc(tmp_path, params_file=None, **params) -> NodeProcess:
    p = {'robot': 'lwr4', 'status_period': 0.1, **params}
    return NodeProcess(NODE, params_file=params_file, params=p, log_path=tmp_path / 'observer.log')


class Probe:
    """Publishes joint_states, collects the observer's three answers and its status."""

    def __init__(self, c):
        self.c = c
        self.desc = load_robot('lwr4')
        self.names = list(self.desc.joint_names)
        self.index = JointIndex(self.names)
        self.torques, self.wrenches, self.contacts = [], [], []
        self.status = {}
        self.pub = c.node.create_publisher(JointState, 'joint_states', CONTROL_QOS)
        self.sub_r = c.node.create_subscription(JointState, 'external_torque', self.torques.append, CONTROL_QOS)
        c.node.create_subscription(WrenchStamped, 'external_wrench', self.wrenches.append, CONTROL_QOS)
        c.node.create_subscription(Bool, 'contact', lambda m: self.contacts.append(m.data), CONTROL_QOS)
        c.node.create_subscription(DiagnosticStatus, f'{NODE}/status', self._on_status, LATCHED_QOS)

    def _on_status(self, msg):
        self.status = status_values(msg)
        self.status['_level'] = msg.level
        self.status['_message'] = msg.message

    def connect(self, proc):
        ok = self.c.spin_until(lambda: self.pub.get_subscription_count() > 0
                               and self.sub_r.get_publisher_count() > 0 and self.status, 30)
        assert ok, 'torque_observer did not come up:\n' + proc.log_text()[-3000:]
        self.c.spin_for(0.3)

    def publish(self, t_ns, q, dq, tau, names=None, order=None):
        order = np.arange(7) if order is None else np.asarray(order)
        msg = make_joint_state([self.names[i] for i in order] if names is None else names)
        fill_joint_state(msg, t_ns, np.asarray(q)[order], np.asarray(dq)[order], np.asarray(tau)[order])
        self.pub.publish(msg)

    def answered(self, n):
        return len(self.torques) >= n and len(self.wrenches) >= n and len(self.contacts) >= n

    def step(self, t_ns, q, dq, tau, **kw):
        """Publish a state and wait for its three answers; returns (r, wrench, contact)."""
        n = len(self.torques) + 1
        self.publish(t_ns, q, dq, tau, **kw)
        assert self.c.spin_until(lambda: self.answered(n), 10), f'no answer to the state at {t_ns} ns'
        r_msg, w_msg = self.torques[-1], self.wrenches[-1]
        assert stamp_to_ns(r_msg.header.stamp) == t_ns
        t_w, frame, force, torque = wrench_to_arrays(w_msg)
        assert t_w == t_ns and frame == 'world'
        return self.index.read(r_msg, effort=True)[2], np.concatenate([force, torque]), self.contacts[-1]

    def status_when(self, pred, timeout=5.0):
        assert self.c.spin_until(lambda: bool(self.status) and pred(self.status), timeout), self.status
        return self.status


def reference(**kw) -> MomentumObserver:
    p = {**DEFAULTS, **kw}
    return MomentumObserver(Dynamics(load_robot('lwr4')), p['K_I'], NOMINAL_DT, max_dt=p['max_dt'],
                            max_residual=p['max_residual'])


@pytest.mark.timeout(60)
def test_parameter_file_loads_and_every_parameter_is_described(tmp_path):
    path = REPO_ROOT / 'config' / 'nodes' / f'{NODE}.yaml'
    values = yaml.safe_load(path.read_text())[NODE]['ros__parameters']
    assert set(values) == {spec.name for spec in PARAMS}
    proc = observer_proc(tmp_path, params_file=path, status_period=values['status_period'])
    with client() as c, running(proc):
        names = [k for k in values if k != 'robot']
        got = c.get_params(NODE, names, timeout=30)
        for k in names:
            want = values[k]
            assert (list(got[k]) if isinstance(want, list) else got[k]) == want, k
        assert c.get_params(NODE, ['robot'])['robot'] == 'lwr4'  # the override after the file
        res = c.call(DescribeParameters, f'/{NODE}/describe_parameters',
                     DescribeParameters.Request(names=[spec.name for spec in PARAMS]))
        for spec, d in zip(PARAMS, res.descriptors):
            assert d.description, spec.name
            if isinstance(spec.default, float):
                assert d.floating_point_range, spec.name
            elif isinstance(spec.default, list):
                assert str(spec.lo) in d.additional_constraints, spec.name
        assert c.set_params(NODE, {'robot': 'panda'})[0].successful is False  # read-only


def test_the_residual_through_ros_is_the_in_process_residual(tmp_path):
    """The whole ball push through the node: the same r to 1e-12, stamps kept, the
    same wrench, contact during contact; re-sent states get the same answer; joint
    order by name."""
    run = ball_push(hold=1.0, t_start=0.2)
    proc = observer_proc(tmp_path)
    ref = reference()
    t_on, t_off = contact_span(run)
    _, t1, t2, _ = run.phases
    with client() as c, running(proc):
        pr = Probe(c)
        pr.connect(proc)
        max_err = 0.0
        resent = 0
        contacts = []
        for k in range(len(run.t)):
            order = np.arange(7)[::-1] if k % 3 == 1 else None
            r, w, contact = pr.step(int(run.t_ns[k]), run.q[k], run.dq[k], run.tau[k], order=order)
            r_ref = ref.update(run.t_ns[k] * 1e-9, run.q[k], run.dq[k], run.tau[k])
            w_ref = wrench_from_torque(ref.dyn, r_ref, 'tool') if r_ref.any() else np.zeros(6)
            np.testing.assert_allclose(r, r_ref, rtol=0, atol=1e-12)
            np.testing.assert_allclose(w, w_ref, rtol=0, atol=1e-12 * max(1.0, np.abs(w_ref).max()))
            assert contact == contact_detected(r_ref, DEFAULTS['contact_threshold'])
            contacts.append(contact)
            max_err = max(max_err, np.abs(r - r_ref).max())
            if k % 200 == 7:
                # Re-sent (with other numbers, to show it is not recomputed): same answer.
                r2, w2, c2 = pr.step(int(run.t_ns[k]), run.q[k] + 0.1, run.dq[k], run.tau[k] + 1.0)
                assert r2.tolist() == r.tolist() and w2.tolist() == w.tolist() and c2 == contact
                resent += 1
        print(f'\n{len(run.t)} states through ROS: max |r_ros − r_in_process| = {max_err:.1e} Nm')
        contacts = np.array(contacts)
        assert not contacts[run.t < t_on].any()
        assert contacts[(run.t > t1) & (run.t < t2)].all()
        # An older stamp: ignored, counted.
        n = len(pr.torques)
        pr.publish(int(run.t_ns[5]), run.q[5], run.dq[5], run.tau[5])
        st = pr.status_when(lambda s: s.get('stale_states') == '1')
        assert len(pr.torques) == n
        assert st['answered'] == str(len(run.t)) and st['resent_states'] == str(resent)
        assert st['refused_states'] == '0' and st['gaps'] == '0' and st['faults'] == '0'
        assert st['_level'] == DiagnosticStatus.OK
    assert proc.poll() == 0, proc.log_text()


def test_bad_states_are_refused_and_counted(tmp_path):
    run = ball_push(hold=1.0, t_start=0.2)
    proc = observer_proc(tmp_path)
    with client() as c, running(proc):
        pr = Probe(c)
        pr.connect(proc)
        q, dq, tau = run.q[1], run.dq[1], run.tau[1]
        names = pr.names
        r0, _, _ = pr.step(int(run.t_ns[0]), run.q[0], run.dq[0], run.tau[0])
        assert not r0.any()
        t = int(run.t_ns[1])
        bad = []
        for field in range(3):
            for value in (math.nan, math.inf):
                x = [q.copy(), dq.copy(), tau.copy()]
                x[field][3] = value
                bad.append(x)
        for x in bad:
            pr.publish(t, *x)
        pr.publish(t, q, dq, tau, names=names[:-1] + ['elbow'])               # unknown name
        pr.publish(t, q, dq, tau, names=names[:-1] + [names[0]])              # duplicated name
        msg = make_joint_state(names[:-1])                                     # a joint missing
        fill_joint_state(msg, t, q[:-1], dq[:-1], tau[:-1])
        pr.pub.publish(msg)
        msg = make_joint_state(names)                                          # wrong effort count
        fill_joint_state(msg, t, q, dq, tau[:-1])
        pr.pub.publish(msg)
        msg = make_joint_state(names)                                          # no effort at all
        fill_joint_state(msg, t, q, dq)
        pr.pub.publish(msg)
        n_bad = len(bad) + 5
        st = pr.status_when(lambda s: s.get('refused_states') == str(n_bad))
        assert len(pr.torques) == 1 and st['answered'] == '1' and st['_level'] == DiagnosticStatus.OK
        # The good state with the same stamp is then answered as if nothing had come.
        ref = reference()
        ref.update(run.t_ns[0] * 1e-9, run.q[0], run.dq[0], run.tau[0])
        r, _, _ = pr.step(t, q, dq, tau)
        np.testing.assert_allclose(r, ref.update(t * 1e-9, q, dq, tau), rtol=0, atol=1e-12)
    log = proc.log_text()
    assert 'refused joint state' in log
    # Logged once per burst, not once per message.
    assert log.count('refused joint state') < n_bad


def test_a_gain_change_takes_effect_at_the_next_state_and_bad_gains_are_refused(tmp_path):
    run = ball_push(hold=1.0, t_start=0.2)
    t_on, _ = contact_span(run)
    start = int(np.searchsorted(run.t, t_on - 0.05))
    ks = range(start, start + 300)
    switch = start + 150
    new_k = [12.0, 10.0, 9.0, 8.0, 6.0, 4.0, 2.0]
    proc = observer_proc(tmp_path)
    ref, unchanged = reference(), reference()
    with client() as c, running(proc):
        pr = Probe(c)
        pr.connect(proc)
        for k in ks:
            if k == switch:
                for bad, why in (([8.0] * 6 + [1000.0], 'above the maximum'), ([8.0] * 6 + [math.nan], 'not finite'),
                                 ([8.0] * 6, 'needs 7 values'), ([-1.0] * 7, 'below the minimum'),
                                 ([0.0] * 7, 'below the minimum')):
                    res = c.set_params(NODE, {'K_I': bad})
                    assert not res[0].successful and why in res[0].reason, res[0].reason
                assert c.get_params(NODE, ['K_I'])['K_I'].tolist() == DEFAULTS['K_I']
                for bad in (-1.0, math.nan):
                    res = c.set_params(NODE, {'contact_threshold': bad})
                    assert not res[0].successful and res[0].reason
                assert c.set_params(NODE, {'K_I': new_k})[0].successful
                ref.set_gain(new_k)
            r, _, _ = pr.step(int(run.t_ns[k]), run.q[k], run.dq[k], run.tau[k])
            r_ref = ref.update(run.t_ns[k] * 1e-9, run.q[k], run.dq[k], run.tau[k])
            r_old = unchanged.update(run.t_ns[k] * 1e-9, run.q[k], run.dq[k], run.tau[k])
            np.testing.assert_allclose(r, r_ref, rtol=0, atol=1e-12)
            if k == switch:
                # The state right after the change already used the new gain whole.
                assert np.abs(r - r_old).max() > 1e-6
        assert np.abs(r).max() > 0.5  # the ball was pushing: the gains mattered
        assert c.get_params(NODE, ['K_I'])['K_I'].tolist() == new_k
        st = pr.status_when(lambda s: s.get('K_I') == str(new_k))
        assert st['refused_states'] == '0'


def test_a_gap_restarts_and_a_divergence_latches_a_fault_with_contact(tmp_path):
    run = ball_push(hold=1.0, t_start=0.2)
    proc = observer_proc(tmp_path, max_residual=200.0)
    hold_ns = int(5.0 / 8.0 * 1e9)
    with client() as c, running(proc):
        pr = Probe(c)
        pr.connect(proc)
        # At rest, held by exactly gravity: no external torque, r stays 0.
        q, dq = run.q[0], np.zeros(7)
        dyn = Dynamics(pr.desc)
        dyn.update(q, dq)
        tau = dyn.gravity()
        t = 1_000_000_000
        for _ in range(3):
            r, _, contact = pr.step(t, q, dq, tau)
            assert not contact
            t += 2_000_000
        # A 0.2 s gap (> max_dt): restarted, r = 0, but contact held (r forgot any push).
        t += 200_000_000
        r, _, contact = pr.step(t, q, dq, tau)
        assert not r.any() and contact
        pr.status_when(lambda s: s['gaps'] == '1' and s['_level'] == DiagnosticStatus.OK)
        t_gap = t
        while t < t_gap + hold_ns + 10_000_000:
            t += 2_000_000
            r, _, contact = pr.step(t, q, dq, tau)
            assert contact == (t < t_gap + hold_ns), (t - t_gap, contact)
        # A divergence: an absurd (finite) torque makes ‖r‖ > max_residual.
        t += 2_000_000
        r, w, contact = pr.step(t, q, dq, np.full(7, 1e5))
        assert not r.any() and not w.any() and contact
        st = pr.status_when(lambda s: s['faults'] == '1')
        assert st['_level'] == DiagnosticStatus.ERROR and st['fault_latched'] == 'True'
        assert 'diverged' in st['_message']
        # Integration resumes; contact held for the settling time; the fault stays latched.
        t_div = t
        t += 2_000_000
        r, _, contact = pr.step(t, q, dq, tau)
        assert np.abs(r).max() < 1e-6 and contact
        while t < t_div + hold_ns + 10_000_000:
            t += 2_000_000
            r, _, contact = pr.step(t, q, dq, tau)
            assert contact == (t < t_div + hold_ns), (t - t_div, contact)
        c.spin_for(0.3)
        assert pr.status['_level'] == DiagnosticStatus.ERROR and pr.status['faults'] == '1'
        assert pr.status['gaps'] == '1'
    assert 'residual diverged' in proc.log_text()

"""Fault injection, guarded inputs (real processes, real topics): what an adversarial
user can send each node is refused with a counted, reported reason and leaves the
node working — stamps from the future, duplicates, targets and heads out of range,
parameter arrays of the wrong shape, tool wrenches and torques beyond plausibility;
the simulator writes its summary when stopped by a signal; a fault that comes and
goes is logged throttled."""
from __future__ import annotations

import json

import numpy as np
import pytest
from diagnostic_msgs.msg import DiagnosticStatus
from geometry_msgs.msg import PoseStamped, WrenchStamped
from sensor_msgs.msg import JointState

from robot_impedance.io.msgconv import fill_pose, fill_wrench, stamp_to_ns
from robot_impedance.nodes.procs import NodeProcess
from probes import UNLIMITED, ArmClient, connect, gravity, sim_proc
from probes import ControllerProbe as Probe
from rosutil import CONTROL_QOS, LATCHED_QOS, client, running, status_values

pytestmark = pytest.mark.timeout(180)
MS = 1_000_000
S = 1_000_000_000


def _status(c, topic):
    st = {}
    c.node.create_subscription(DiagnosticStatus, topic, lambda m: st.update(status_values(m)), LATCHED_QOS)
    return st


def _ctl(tmp_path, **params):
    return NodeProcess('impedance_controller', params={'robot': 'lwr4', 'status_period': 0.05, **UNLIMITED, **params},
                       log_path=tmp_path / 'ctl.log')


# ---------------------------------------------------------------- stamps
def test_a_state_from_the_future_is_refused_and_a_new_time_line_resynchronises(tmp_path):
    """One joint_states stamped +1e6 s is refused (counted), the real states after it
    are answered; a stream that restarts from an older time (a simulator restarted)
    is re-synchronised to after resync_after states instead of freezing the node."""
    with client() as c, running(_ctl(tmp_path)) as (proc,):
        st = _status(c, 'controller/status')
        pr = Probe(c, 'lwr4')
        connect(c, pr)
        q, dq = np.array(pr.desc.q_home, float), np.zeros(7)
        t = 10 * S
        pr.state(t, q, dq)
        assert c.spin_until(lambda: len(pr.cmds) == 1, 10)
        pr.state(t + 1_000_000 * S, q, dq)
        assert c.spin_until(lambda: st.get('future_states') == '1', 5), st
        for k in range(1, 4):
            pr.state(t + k * MS, q, dq)
            assert c.spin_until(lambda: len(pr.cmds) == 1 + k, 5), f'the real state {k} was not answered: {st}'
        assert stamp_to_ns(pr.cmds[-1].header.stamp) == t + 3 * MS
        assert 'more than max_stamp_lead' in st['last_refusal'], st
        # A new time line from 1 s (older): answered again after at most resync_after (10) states.
        n = len(pr.cmds)
        for k in range(40):
            pr.state(S + k * MS, q, dq)
            if c.spin_until(lambda: len(pr.cmds) > n, 0.1):
                break
        assert len(pr.cmds) > n, st
        assert c.spin_until(lambda: st.get('resyncs') == '1', 5), st
        assert S <= stamp_to_ns(pr.cmds[-1].header.stamp) < 2 * S
    assert proc.poll() == 0


def test_the_observer_refuses_a_state_from_the_future(tmp_path):
    obs = NodeProcess('torque_observer', params={'robot': 'lwr4', 'status_period': 0.05},
                      log_path=tmp_path / 'obs.log')
    with client() as c, running(obs):
        st = _status(c, 'torque_observer/status')
        pr = Probe(c, 'lwr4')
        res = []
        sub = c.node.create_subscription(JointState, 'external_torque', res.append, CONTROL_QOS)
        connect(c, pr, [sub])
        q, dq = np.array(pr.desc.q_home, float), np.zeros(7)
        pr.state(10 * S, q, dq)
        assert c.spin_until(lambda: len(res) == 1, 10)
        pr.state(10 * S + 1_000_000 * S, q, dq)
        assert c.spin_until(lambda: st.get('future_states') == '1', 5), st
        for k in range(1, 4):
            pr.state(10 * S + k * MS, q, dq)
            assert c.spin_until(lambda: len(res) == 1 + k, 5), f'the real state {k} was not answered: {st}'
        assert st['fault_latched'] == 'False'


def test_a_head_pose_from_the_future_does_not_blind_the_supervisor(tmp_path):
    """A head pose stamped +100 s is refused (counted); the real poses after it are
    used: the supervisor does not fall into the unknown-head shutdown."""
    sup = NodeProcess('scbf_supervisor', params={'robot': 'panda', 'head_max_age': 0.05, 'status_period': 0.05},
                      log_path=tmp_path / 'sup.log')
    from probes import FAR, SupervisorProbe as SupProbe
    with client() as c, running(sup):
        pr = SupProbe(c)
        assert c.spin_until(lambda: pr.pub_js.get_subscription_count() > 0 and pr.pub_head.get_subscription_count() > 0,
                            90)
        c.spin_for(0.3)
        t = 10 * S
        pr.head(t, FAR)
        c.spin_for(0.1)
        pr.state(t)
        assert c.spin_until(lambda: pr.deltas, 10)
        pr.head(t + 100 * S, [3.0, 0.0, 0.0])
        assert c.spin_until(lambda: pr.status.get('future_head_poses') == '1', 5), pr.status
        answers = []
        for k in range(1, 30):
            pr.head(t + k * MS, FAR)
            c.spin_for(0.02)
            n = len(pr.deltas)
            pr.state(t + k * MS)
            assert c.spin_until(lambda: len(pr.deltas) > n, 10)
            answers.append(pr.deltas[-1].vector.z)
        assert answers[-1] == 0.0 and answers.count(0.0) >= 20, answers
        assert 'more than max_stamp_lead' in pr.status.get('last_refusal', ''), pr.status


def test_a_second_command_with_a_used_stamp_is_counted_and_the_first_kept(tmp_path):
    """Real time: each state answered twice, the second command different; only the
    first ever reaches the joints."""
    sim = sim_proc(tmp_path, 'lwr4_gravity', duration=0.5, mode='realtime', status_period=0.05)
    with client() as c, running(sim):
        a = ArmClient(c, 'lwr4', gravity)
        second = []

        def law(a, q, dq):
            g = gravity(a, q, dq)
            second.append(g + 5.0)
            return g
        a.law = law
        orig = a._on_state

        def on_state(msg):
            orig(msg)
            a.send(stamp_to_ns(msg.header.stamp), second[-1])
        c.node.destroy_subscription(next(s for s in c.node.subscriptions if s.topic_name.endswith('joint_states')))
        c.node.create_subscription(JointState, 'joint_states', on_state, CONTROL_QOS)
        assert c.spin_until(lambda: sim.poll() is not None, 60), sim.log_text()[-3000:]
        c.spin_for(0.2)
        assert int(a.status['duplicate_commands']) > 10, a.status
        applied = np.array([s[3] for s in a.states[1:]])
        wrong = [tau for tau in applied if any(np.abs(tau - s2).max() < 1e-9 for s2 in second[-len(applied) - 5:])]
        assert not wrong, f'{len(wrong)} periods applied the second command'


# ---------------------------------------------------------------- values
def test_an_ee_target_is_checked_like_x_d(tmp_path):
    with client() as c, running(_ctl(tmp_path, law='nullspace_impedance')):
        st = _status(c, 'controller/status')
        pub = c.node.create_publisher(PoseStamped, 'ee_target', CONTROL_QOS)
        assert c.spin_until(lambda: pub.get_subscription_count() > 0 and st, 30)
        c.spin_for(0.3)
        for pos, quat in (([10.0, 0.0, 0.5], [0, 0, 0, 1.0]), ([1e30, 0.0, 0.5], [0, 0, 0, 1.0]),
                          ([0.3, 0.0, 0.5], [0, 0, 0, 2.0])):
            pub.publish(fill_pose(PoseStamped(), 0, 'world', pos, quat))
        assert c.spin_until(lambda: st.get('refused_targets') == '3', 5), st
        pub.publish(fill_pose(PoseStamped(), 0, 'world', [0.3, 0.0, 0.5], [0, 0, 0, 1.0]))
        c.spin_for(0.3)
        assert st['refused_targets'] == '3', st
        assert 'not a unit one' in st['last_refusal'], st


@pytest.mark.parametrize('node', ['impedance_controller', 'scbf_supervisor'])
def test_pose_waypoints_are_checked_when_set_never_at_the_next_tick(tmp_path, node):
    params = {'robot': 'lwr4', **UNLIMITED} if node == 'impedance_controller' else {'robot': 'panda'}
    proc = NodeProcess(node, params={**params, 'status_period': 0.05}, log_path=tmp_path / 'n.log')
    wp = [0.0, 0.3, 0.0, 0.5, 0.0, 0.0, 0.0, 1.0]
    with client() as c, running(proc):
        bad = {'9 numbers': wp + [1.0], 'zero quaternion': wp[:4] + [0.0] * 4,
               'times not increasing': wp + wp, 'beyond 5 m': [0.0, 9.0] + wp[2:]}
        for why, value in bad.items():
            res = c.set_params(node, {'pose_waypoints': value}, timeout=60.0)[0]
            assert not res.successful, why
            assert res.reason.startswith('pose_waypoints'), res.reason
        assert c.set_params(node, {'pose_waypoints': wp + [1.0] + wp[1:]})[0].successful
        assert c.set_params(node, {'pose_waypoints': [0.0]})[0].successful
        # the node is alive and answers a state
        pr = Probe(c, 'lwr4' if node == 'impedance_controller' else 'panda')
        got, answers = [], None
        if node == 'scbf_supervisor':
            from geometry_msgs.msg import Vector3Stamped
            answers = [c.node.create_subscription(Vector3Stamped, 'scbf/nullspace_delta', got.append, CONTROL_QOS)]
        connect(c, pr, answers)
        pr.state(MS, np.array(pr.desc.q_home, float), np.zeros(7))
        assert c.spin_until(lambda: (pr.cmds if node == 'impedance_controller' else got), 10)
    assert proc.poll() == 0, proc.log_text()


def test_tool_wrenches_beyond_the_limits_are_refused_and_a_lifetime_ends_one(tmp_path):
    sim = sim_proc(tmp_path, 'lwr4_gravity', duration=1.0, status_period=0.05, tool_wrench_lifetime=0.05)
    with client() as c, running(sim):
        a = ArmClient(c, 'lwr4', gravity)
        ft = []
        c.node.create_subscription(WrenchStamped, 'ee_wrench', lambda m: ft.append(
            (stamp_to_ns(m.header.stamp), m.wrench.force.z)), CONTROL_QOS)
        pub = c.node.create_publisher(WrenchStamped, 'sim/tool_wrench', CONTROL_QOS)
        assert c.spin_until(lambda: pub.get_subscription_count() > 0 and a.states, 30)
        for f in (1e6, 1e30):
            pub.publish(fill_wrench(WrenchStamped(), 0, 'world', [0.0, 0.0, f], [0.0, 0.0, 0.0]))
        assert c.spin_until(lambda: a.status.get('refused_tool_wrenches') == '2', 10), a.status
        pub.publish(fill_wrench(WrenchStamped(), 0, 'world', [0.0, 0.0, -10.0], [0.0, 0.0, 0.0]))
        assert c.spin_until(lambda: sim.poll() is not None, 60), sim.log_text()[-3000:]
        c.spin_for(0.2)
        on = [t for t, fz in ft if fz == -10.0]
        assert on, 'the valid wrench was never applied'
        # on for its lifetime (to a control period: 2 ms)
        assert (max(on) - min(on)) * 1e-9 == pytest.approx(0.05, abs=0.0025), (max(on) - min(on)) * 1e-9
        assert ft[-1][1] == 0.0
        q = np.array([s[1] for s in a.states])
        assert np.all(np.isfinite(q)) and a.status['unstable_states'] == '0', a.status


def test_an_implausible_torque_command_is_refused_not_clamped(tmp_path):
    sim = sim_proc(tmp_path, 'lwr4_gravity', duration=0.05, status_period=0.05)
    with client() as c, running(sim):
        sent = []

        def law(a, q, dq):
            tau = gravity(a, q, dq).copy()
            if len(sent) == 0:
                a.send(a.states[-1][0], tau + np.r_[1e30, np.zeros(6)])   # corrupt: refused
            elif len(sent) == 1:
                tau[0] = 1.5 * a.desc.tau_max[0]                           # plausible: clamped
            sent.append(tau)
            return tau
        a = ArmClient(c, 'lwr4', law)
        assert c.spin_until(lambda: sim.poll() is not None, 60), sim.log_text()[-3000:]
        c.spin_for(0.2)
        assert a.status['refused_commands'] == '1' and a.status['clamped_commands'] == '1', a.status
        assert 'implausible' in a.status['last_refusal']
        assert max(abs(s[3][0]) for s in a.states) <= a.desc.tau_max[0]


# ---------------------------------------------------------------- small items
def test_sim_bridge_writes_its_summary_when_stopped_by_a_signal(tmp_path):
    summary = tmp_path / 'summary.json'
    sim = sim_proc(tmp_path, 'lwr4_gravity', duration=0.0, summary_file=str(summary))
    with client() as c, running(sim):
        a = ArmClient(c, 'lwr4', gravity)
        assert c.spin_until(lambda: len(a.states) > 50, 30)
        assert sim.stop() == 0, sim.log_text()
    data = json.loads(summary.read_text())
    # 51 states seen: the first and 50 answered periods
    assert data['_message'] == 'stopped by a signal' and int(data['periods']) >= 50, data


def test_a_fault_that_comes_and_goes_is_logged_throttled(tmp_path):
    """Bad and good states in turn for ~2 s: the refusal is counted each time and
    logged a few times, not once per state."""
    with client() as c, running(_ctl(tmp_path)) as (proc,):
        st = _status(c, 'controller/status')
        pr = Probe(c, 'lwr4')
        connect(c, pr)
        q, dq = np.array(pr.desc.q_home, float), np.zeros(7)
        bad = q.copy()
        bad[2] = np.nan
        t = S
        for k in range(200):
            t += MS
            pr.state(t, bad if k % 2 else q, dq)
            c.spin_for(0.01)
        assert c.spin_until(lambda: int(st.get('refused_states', 0)) >= 50, 5), st
        proc.stop()
        lines = [ln for ln in proc.log_text().splitlines() if 'refused joint state' in ln]
        assert 1 <= len(lines) <= 8, f'{len(lines)} log lines for {st["refused_states"]} refusals'

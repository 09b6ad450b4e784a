"""The laws' bounds through the real nodes (issue 14): sim_bridge in lockstep and
impedance_controller started with ``robot: panda`` (its defaults from
config/robots/panda.yaml), driven by ``ee_target`` messages and parameter changes."""
from __future__ import annotations

import numpy as np
import pytest
from diagnostic_msgs.msg import DiagnosticStatus
from geometry_msgs.msg import PoseStamped
from sensor_msgs.msg import JointState

from robot_impedance.control.command_limits import Workspace
from robot_impedance.io.msgconv import stamp_to_ns
from robot_impedance.nodes.procs import NodeProcess
from robot_impedance.model.resources import robot_defaults
from rosutil import CONTROL_QOS, LATCHED_QOS, client, status_values

pytestmark = pytest.mark.timeout(240)


@pytest.fixture
def panda_graph(tmp_path):
    """(Function scope: the other tests publish joint_states and read sim/status themselves.)"""
    d = tmp_path
    sim = NodeProcess('sim_bridge', params={'scene': 'panda_gravity', 'duration': 0.0, 'mode': 'lockstep',
                                            'on_timeout': 'hold'}, log_path=d / 'sim.log')
    ctl = NodeProcess('impedance_controller', params={'robot': 'panda', 'law': 'nullspace_impedance'},
                      log_path=d / 'ctl.log')
    ctl.start()
    sim.start()
    yield sim, ctl
    ctl.stop()
    sim.stop()


class Watch:
    def __init__(self, c):
        self.pose, self.t, self.status, self.cmds = None, 0.0, {}, []
        c.node.create_subscription(PoseStamped, 'ee_pose', self._pose, CONTROL_QOS)
        c.node.create_subscription(JointState, 'joint_torque_command',
                                   lambda m: self.cmds.append(np.array(m.effort)), CONTROL_QOS)
        c.node.create_subscription(DiagnosticStatus, 'controller/status',
                                   lambda m: self.status.update(status_values(m)), LATCHED_QOS)
        self.pub = c.node.create_publisher(PoseStamped, 'ee_target', 10)

    def _pose(self, m):
        p = m.pose.position
        self.pose, self.t = np.array([p.x, p.y, p.z]), stamp_to_ns(m.header.stamp) * 1e-9

    def target(self, x):
        m = PoseStamped()
        m.header.frame_id = 'world'
        m.pose.position.x, m.pose.position.y, m.pose.position.z = (float(v) for v in x)
        m.pose.orientation.w = 1.0
        self.pub.publish(m)

    def run_for(self, c, seconds):
        t0 = self.t
        assert c.spin_until(lambda: self.t >= t0 + seconds, 120), (self.t, t0)


def test_panda_ee_target_steps_settle_and_an_outside_one_stops_at_the_boundary(panda_graph):
    sim, ctl = panda_graph
    pa = robot_defaults('panda', 'impedance_controller')
    with client() as c:
        w = Watch(c)
        assert c.spin_until(lambda: w.t > 1.0, 120), ctl.log_text()
        # The Panda's own defaults (no LWR4 value): the arm holds its home pose.
        got = c.get_params('impedance_controller', ['x_d', 'q_d', 'K_p'])
        np.testing.assert_allclose(got['x_d'], pa['x_d'])
        np.testing.assert_allclose(got['q_d'], pa['q_d'])
        assert got['K_p'] == pa['K_p']
        x0 = w.pose.copy()
        assert np.linalg.norm(x0 - np.array(pa['x_d'])) < 1e-3
        # Law zero is refused unless explicitly allowed.
        res = c.set_params('impedance_controller', {'law': 'zero'})
        assert not res[0].successful and 'allow_zero_law' in res[0].reason
        # The step that diverged without the bounds (8.3 cm up), then 10 cm more.
        for step in (np.array([0.0, 0.0, 0.083]), np.array([0.0, 0.1, 0.0])):
            goal = w.pose + step
            w.target(goal)
            w.run_for(c, 2.0)
            assert np.linalg.norm(w.pose - goal) < 1e-3, (w.pose, goal)
        assert 'watchdog' not in w.status.get('latched_keys', ''), w.status
        # Outside the workspace: stops at the boundary, with a warning in the status.
        ws = Workspace(pa['workspace_center'], pa['workspace_radius'], pa['workspace_z_min'])
        out = np.array([2.0, 0.0, 0.5])
        edge, why = ws.project(out)
        assert why
        w.target(out)
        w.run_for(c, 3.5)
        assert np.linalg.norm(w.pose - edge) < 1e-3, (w.pose, edge)
        assert c.spin_until(lambda: 'outside the workspace' in w.status.get('target_warning', ''), 5), w.status
        assert int(w.status['target_warnings']) == 1
        assert 'outside the workspace' in ctl.log_text()
        # A law switch at run time is bumpless: the command does not jump.
        # The new law starts from the present pose (x_d, q_d not given with the switch).
        w.target(x0)
        w.run_for(c, 3.0)
        n, here = len(w.cmds), w.pose.copy()
        assert c.set_params('impedance_controller', {'law': 'task_observer'})[0].successful
        w.run_for(c, 1.0)
        cmds = np.array(w.cmds[max(n - 5, 0):])
        assert np.abs(np.diff(cmds, axis=0)).max() < 0.5, np.abs(np.diff(cmds, axis=0)).max()
        assert np.linalg.norm(w.pose - here) < 1e-3, (w.pose, here)
        assert int(w.status.get('law_switches', 0)) == 1 or c.spin_until(
            lambda: int(w.status.get('law_switches', 0)) == 1, 5)


def test_controller_watchdog_holds_latches_and_clears_once_the_cause_is_gone(tmp_path):
    """A state faster than a joint's velocity limit: the hold torque g − d M q̇ is
    commanded and the fault latches; ~/clear_faults refuses while it lasts, clears
    after, and the law comes back through the start-up ramp."""
    from std_srvs.srv import Trigger

    from robot_impedance.control.command_limits import hold_torque
    from probes import ControllerProbe as Probe
    from probes import connect
    ctl = NodeProcess('impedance_controller', params={'robot': 'panda', 'law': 'nullspace_impedance',
                                                      'ramp_time': 0.0}, log_path=tmp_path / 'ctl.log')
    ctl.start()
    try:
        with client() as c:
            pr = Probe(c, 'panda')
            st = {}
            c.node.create_subscription(DiagnosticStatus, 'controller/status', lambda m: st.update(status_values(m)),
                                       LATCHED_QOS)
            connect(c, pr)
            q = np.array(pr.desc.q_home)
            fast = np.zeros(7)
            fast[1] = 1.2 * pr.desc.dq_max[1]
            k = 0
            for dq in (np.zeros(7), fast, fast, np.zeros(7)):
                k += 1
                pr.state(k * 1_000_000, q, dq)
                assert c.spin_until(lambda: len(pr.cmds) == k, 10)
                if k == 3:
                    res = c.call(Trigger, '/impedance_controller/clear_faults', Trigger.Request())
                    assert not res.success and 'watchdog' in res.message
            tau = [pr.index.read(m, effort=True)[2] for m in pr.cmds]
            for i in (1, 2, 3):                     # held: the fast states and the one after
                pr.dyn.update(q, fast if i < 3 else np.zeros(7))
                hold = hold_torque(pr.dyn, 20.0, 0.001)
                step = np.clip(hold - tau[i - 1], -1.0, 1.0)    # the torque-rate limit, 1000 Nm/s × 1 ms
                np.testing.assert_allclose(tau[i], tau[i - 1] + step, atol=1e-9)
            assert c.spin_until(lambda: 'watchdog' in st.get('latched_keys', ''), 5), st
            assert 'beyond its limit' in st['latched_faults']
            res = c.call(Trigger, '/impedance_controller/clear_faults', Trigger.Request())
            assert res.success, res.message
            pr.state(5_000_000, q, np.zeros(7))
            assert c.spin_until(lambda: len(pr.cmds) == 5, 10)
            assert c.spin_until(lambda: int(st.get('watchdog_trips', 0)) == 2 and st.get('latched_keys') == '', 5), st
    finally:
        assert ctl.stop() == 0, ctl.log_text()


def test_simulator_reports_joint_speeds_beyond_the_robots_limits(tmp_path):
    from probes import ArmClient, run_to_end, sim_proc
    from rosutil import running
    sim = sim_proc(tmp_path, 'panda_gravity', duration=1.0)
    with client() as c, running(sim):
        def spin_wrist(a, q, dq):
            a.dyn.update(q, dq)
            tau = a.dyn.gravity().copy()
            tau[6] += 12.0                        # the wrist at its torque limit: it spins up
            return tau
        a = ArmClient(c, 'panda', spin_wrist)
        assert run_to_end(c, sim, 60) == 0, sim.log_text()[-3000:]
        dq7 = np.array([s[2][6] for s in a.states])
        over = int((np.abs(dq7) > a.desc.dq_max[6]).sum())
        assert over > 0
        assert int(a.status['overspeed_states']) >= over, a.status   # (a re-sent state counts again)
        assert 'joint 7' in a.status['overspeed'] and float(a.status['max_speed_ratio']) > 1.0


@pytest.fixture
def seed2_graph(tmp_path):
    """The seed-2 graph's arm (seed2_ns: sim_bridge on panda_seed2 in lockstep, the
    controller on cartesian_nullspace_compliance with null-space compliance, no ramp);
    no supervisor: in that variant it only reports, and no head is near the tool."""
    sim = NodeProcess('sim_bridge', params={'scene': 'panda_seed2', 'duration': 0.0, 'mode': 'lockstep',
                                            'on_timeout': 'hold', 'status_period': 0.1},
                      log_path=tmp_path / 'sim.log')
    ctl = NodeProcess('impedance_controller', params={'robot': 'panda', 'law': 'cartesian_nullspace_compliance',
                                                      'nullspace': 'compliance', 'ramp_time': 0.0,
                                                      'status_period': 0.1},
                      log_path=tmp_path / 'ctl.log')
    ctl.start()
    sim.start()
    yield sim, ctl
    assert (ctl.stop(), sim.stop()) == (0, 0), (ctl.log_text()[-2000:], sim.log_text()[-2000:])


def test_seed2_law_ee_target_steps_through_the_nodes_stay_within_the_watchdog_limits(seed2_graph):
    """Typed ee_target steps on the seed-2 law (the arm's null space still moving toward
    q_D): a 10 cm step converges within 1 mm; one outside the workspace stops short of
    the boundary, still, with a reported warning; a target with a non-unit quaternion
    is refused, counted in the status, and nothing moves. Every state of the run: each
    joint below its velocity limit, the speed watchdog never trips."""
    from robot_impedance.model.robots import load_robot
    sim, ctl = seed2_graph
    desc = load_robot('panda')
    pa = robot_defaults('panda', 'impedance_controller')
    with client() as c:
        w = Watch(c)
        ratio = [0.0]
        dq_last = [np.zeros(7)]

        def on_state(m):
            dq = np.abs(np.array(m.velocity))
            dq_last[0] = dq
            ratio[0] = max(ratio[0], float((dq / np.asarray(desc.dq_max)).max()))
        c.node.create_subscription(JointState, 'joint_states', on_state, CONTROL_QOS)
        assert c.spin_until(lambda: w.t > 4.0 and w.status, 180), ctl.log_text()[-2000:]
        x0 = w.pose.copy()
        d = np.array([0.0, 0.5, 1.0]) / np.linalg.norm([0.0, 0.5, 1.0])
        goal = x0 + 0.1 * d
        w.target(goal)
        w.run_for(c, 3.0)
        assert np.linalg.norm(w.pose - goal) < 1e-3, (w.pose, goal)
        assert int(w.status.get('target_warnings', -1)) == 0, w.status
        # Outside the workspace ball (through the present pose, away from its centre).
        ws = Workspace(pa['workspace_center'], pa['workspace_radius'], pa['workspace_z_min'])
        here = w.pose.copy()
        out = ws.center + (here - ws.center) / np.linalg.norm(here - ws.center) * (ws.radius + 1.0)
        edge, why = ws.project(out)
        assert why
        w.target(out)
        w.run_for(c, 5.0)      # (its stop lies near the reach: the last millimetres converge slowly)
        assert c.spin_until(lambda: int(w.status.get('target_warnings', 0)) >= 1, 5), w.status
        assert 'singularity' in w.status['target_warning'] or 'outside' in w.status['target_warning'], w.status
        stop = w.pose.copy()
        seg = edge - here
        s = float((stop - here) @ seg / (seg @ seg))
        assert 0.0 < s <= 1.0 + 1e-3 and np.linalg.norm(stop - (here + s * seg)) < 2e-3, (stop, here, edge)
        assert np.linalg.norm(stop - ws.center) <= ws.radius + 1e-3
        w.run_for(c, 1.0)
        assert np.linalg.norm(w.pose - stop) < 1e-3, (w.pose, stop)      # converged
        assert dq_last[0].max() < 0.05, dq_last[0]                       # still
        stop = w.pose.copy()
        # Refused: a non-unit quaternion (counted, reported); the tool stays.
        n = int(w.status.get('refused_targets', 0))
        m = PoseStamped()
        m.header.frame_id = 'world'
        m.pose.position.x, m.pose.position.y, m.pose.position.z = (float(v) for v in x0)
        m.pose.orientation.w = 2.0
        w.pub.publish(m)
        w.run_for(c, 0.5)
        assert c.spin_until(lambda: int(w.status.get('refused_targets', 0)) == n + 1, 5), w.status
        assert np.linalg.norm(w.pose - stop) < 1e-3, (w.pose, stop)
        assert ratio[0] < 1.0, ratio[0]
        assert int(w.status.get('watchdog_trips', -1)) == 0 and 'watchdog' not in w.status.get('latched_keys', ''), \
            w.status

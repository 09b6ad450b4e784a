"""Fault injection, kill -9 mid-run (real processes: sim_bridge in lockstep, the
controller and the producer it depends on): the controller notices a dead observer
or supervisor, goes to its documented safe behaviour and latches the fault; a
restarted observer rejoins the graph and the controller resumes using its residuals;
~/clear_faults then clears the latched record."""
from __future__ import annotations

import signal

import pytest
from diagnostic_msgs.msg import DiagnosticStatus
from std_srvs.srv import Trigger

from robot_impedance.nodes.procs import NodeProcess
from rosutil import LATCHED_QOS, client, running, status_values

pytestmark = pytest.mark.timeout(240)


class Status:
    def __init__(self, c, topic):
        self.v = {}
        c.node.create_subscription(DiagnosticStatus, topic, lambda m: self.v.update(status_values(m)), LATCHED_QOS)

    def int(self, key):
        return int(self.v.get(key, 0))


def _sim(tmp_path, scene, listeners):
    return NodeProcess('sim_bridge', params={'scene': scene, 'mode': 'lockstep', 'duration': 0.0,
                                             'on_timeout': 'hold',
                                             'require_subscribers': [f'joint_states:{listeners}']},
                       log_path=tmp_path / 'sim.log')


# observer_timeout 1 s: above the simulator's resend period (0.25 s), so a first state
# that a late-matching producer missed is re-sent before the controller falls back.


def _kill9(proc):
    proc.signal(signal.SIGKILL)
    proc.wait(timeout=10)


def test_kill_9_of_the_observer_then_a_restart(tmp_path):
    obs = NodeProcess('torque_observer', params={'robot': 'lwr4'}, log_path=tmp_path / 'obs.log')
    ctl = NodeProcess('impedance_controller', params={'robot': 'lwr4', 'law': 'momentum_observer',
                                                      'observer_timeout': 1.0}, log_path=tmp_path / 'ctl.log')
    sim = _sim(tmp_path, 'lwr4_gravity', 2)
    obs2 = NodeProcess('torque_observer', params={'robot': 'lwr4'}, log_path=tmp_path / 'obs2.log')
    with client() as c, running(ctl, obs, sim):
        st = Status(c, 'controller/status')
        # Running with residuals: answered grows, no fallback. (The first states may fall
        # back: the controller's reader of the residuals matches the observer's publisher
        # asynchronously, after the simulator has seen both nodes on joint_states.)
        assert c.spin_until(lambda: st.int('answered') > 200, 60), st.v
        n_fb, n_ans = st.int('fallback_ticks'), st.int('answered')
        assert c.spin_until(lambda: st.int('answered') > n_ans + 200, 60), st.v
        assert st.int('fallback_ticks') == n_fb and st.v.get('fault') == '', st.v
        _kill9(obs)
        assert c.spin_until(lambda: 'observer silent' in st.v.get('fault', ''), 30), st.v
        assert 'observer_silent' in st.v['latched_keys']
        n = st.int('fallback_ticks')
        assert c.spin_until(lambda: st.int('fallback_ticks') > n + 3, 30), st.v   # the run goes on, safely
        res = c.call(Trigger, '/impedance_controller/clear_faults', Trigger.Request())
        assert not res.success and 'observer silent' in res.message
        try:
            obs2.start()   # rejoins the graph: the controller matches its residuals again
            assert c.spin_until(lambda: st.v.get('fault') == '', 60), st.v
            n_fb, n_ans = st.int('fallback_ticks'), st.int('answered')
            assert c.spin_until(lambda: st.int('answered') > n_ans + 200, 60), st.v
            assert st.int('fallback_ticks') == n_fb, 'still falling back with the observer back'
            assert 'observer_silent' in st.v['latched_keys']       # the record stays until cleared
            res = c.call(Trigger, '/impedance_controller/clear_faults', Trigger.Request())
            assert res.success, res.message
            assert c.spin_until(lambda: st.v.get('latched_keys') == '', 10), st.v
        finally:
            assert obs2.stop() == 0, obs2.log_text()
    assert sim.proc.returncode == 0, sim.log_text()
    assert ctl.proc.returncode == 0, ctl.log_text()


def test_kill_9_of_the_supervisor_turns_the_nullspace_stiffness_off_until_cleared(tmp_path):
    sup = NodeProcess('scbf_supervisor', params={'robot': 'panda'}, log_path=tmp_path / 'sup.log')
    ctl = NodeProcess('impedance_controller', params={'robot': 'panda', 'law': 'cartesian_nullspace_compliance',
                                                      'nullspace': 'scbf', 'observer_timeout': 1.0},
                      log_path=tmp_path / 'ctl.log')
    sim = _sim(tmp_path, 'panda_gravity', 2)
    sup2 = NodeProcess('scbf_supervisor', params={'robot': 'panda'}, log_path=tmp_path / 'sup2.log')
    with client() as c, running(ctl, sup, sim):
        st = Status(c, 'controller/status')
        # As with the observer, the first states may fall back: the controller's reader of
        # the deltas matches the supervisor's publisher asynchronously. That start-up
        # silence latches like any other; once the deltas arrive it clears.
        assert c.spin_until(lambda: st.int('answered') > 100 and st.v.get('fault') == '', 60), st.v
        if st.v.get('nullspace_stiffness_off') == 'True':
            assert 'supervisor_silent' in st.v['latched_keys'], st.v
            assert c.call(Trigger, '/impedance_controller/clear_faults', Trigger.Request()).success
            assert c.spin_until(lambda: st.v.get('nullspace_stiffness_off') == 'False', 10), st.v
        n_fb, n_ans = st.int('fallback_ticks'), st.int('answered')
        assert c.spin_until(lambda: st.int('answered') > n_ans + 200, 60), st.v
        assert st.int('fallback_ticks') == n_fb and st.v['nullspace_stiffness_off'] == 'False', st.v
        _kill9(sup)
        assert c.spin_until(lambda: 'supervisor silent' in st.v.get('fault', ''), 30), st.v
        assert st.v['nullspace_stiffness_off'] == 'True'
        try:
            sup2.start()
            assert c.spin_until(lambda: st.v.get('fault') == '', 60), st.v
            n = st.int('answered')
            assert c.spin_until(lambda: st.int('answered') > n + 100, 60), st.v
            # The supervisor is back, but the null-space stiffness stays off until cleared.
            assert st.v['nullspace_stiffness_off'] == 'True' and 'supervisor_silent' in st.v['latched_keys']
            res = c.call(Trigger, '/impedance_controller/clear_faults', Trigger.Request())
            assert res.success, res.message
            assert c.spin_until(lambda: st.v.get('nullspace_stiffness_off') == 'False', 10), st.v
        finally:
            assert sup2.stop() == 0, sup2.log_text()

"""Node-level tests of sim_bridge: a real process, driven through real topics and services."""
from __future__ import annotations

import json
import math

import numpy as np
import pytest
from sensor_msgs.msg import JointState
from std_srvs.srv import Trigger

from robot_impedance.io.msgconv import fill_joint_state, stamp_to_ns
from probes import ArmClient, gravity, run_to_end, sim_proc, zero
from rosutil import CONTROL_QOS, client, running

pytestmark = pytest.mark.timeout(180)


@pytest.mark.parametrize('robot', ['panda', 'lwr4'])
def test_gravity_compensation_through_ros_holds_the_arm_still(tmp_path, robot):
    sim = sim_proc(tmp_path, f'{robot}_gravity', duration=10.0)
    with client() as c, running(sim):
        a = ArmClient(c, robot, gravity)
        assert run_to_end(c, sim, 120) == 0, sim.log_text()[-3000:]
        q = np.array([s[1] for s in a.states])
        t = np.array([s[0] for s in a.states]) * 1e-9
        assert t[-1] - t[0] == pytest.approx(10.0, abs=0.01)
        drift = np.abs(q - q[0]).max()
        assert drift < 1e-3, f'{robot} drifted {drift} rad under gravity compensation'
        # The applied torque echoed in joint_states is the one the client sent.
        a.dyn.update(a.states[-2][1], a.states[-2][2])
        np.testing.assert_allclose(a.states[-1][3], a.dyn.gravity(), atol=1e-9)
        assert a.status.get('refused_commands') == '0'


@pytest.mark.parametrize('robot', ['panda', 'lwr4'])
def test_zero_torque_lets_the_arm_fall(tmp_path, robot):
    sim = sim_proc(tmp_path, f'{robot}_gravity', duration=1.0)
    with client() as c, running(sim):
        a = ArmClient(c, robot, zero)
        assert run_to_end(c, sim, 60) == 0, sim.log_text()[-3000:]
        q = np.array([s[1] for s in a.states])
        assert np.abs(q[-1] - q[0]).max() > 0.05, 'the arm should fall without gravity compensation'


def test_permuted_joint_order_gives_the_same_motion(tmp_path):
    """Commands are matched by name: a reversed name order must not change anything."""
    runs = []
    for order in (None, list(reversed(range(7)))):
        sim = sim_proc(tmp_path, 'lwr4_gravity', duration=0.5)
        with client() as c, running(sim):
            a = ArmClient(c, 'lwr4', lambda a, q, dq: gravity(a, q, dq) * 0.9, order=order)
            assert run_to_end(c, sim, 60) == 0
            runs.append(np.array([s[1] for s in a.states]))
    assert runs[0].shape == runs[1].shape
    assert np.array_equal(runs[0], runs[1])
    assert np.abs(runs[0][-1] - runs[0][0]).max() > 1e-3  # it did move


def test_bad_commands_never_reach_the_physics(tmp_path):
    """NaN, Inf, unknown or missing names and wrong counts are refused and counted;
    an effort beyond the limit is clamped; the valid command that follows is used."""
    sim = sim_proc(tmp_path, 'lwr4_gravity', duration=0.1, status_period=0.05)
    with client() as c, running(sim):
        a = ArmClient(c, 'lwr4', gravity)
        a.answer = False
        assert c.spin_until(lambda: a.states, 30), sim.log_text()
        t0, q0, dq0, _ = a.states[0]
        names = list(a.desc.joint_names)
        a.dyn.update(q0, dq0)
        g = a.dyn.gravity()
        bad = []
        for value in (math.nan, math.inf, -math.inf):
            tau = g.copy()
            tau[3] = value
            bad.append((names, tau))
        bad.append((names[:-1] + ['not_a_joint'], g))      # unknown name
        bad.append((names[:-1], g[:-1]))                     # missing joint, 6 values
        bad.append((names, g[:-1]))                          # wrong count of efforts
        bad.append((names[:-1] + [names[0]], g))             # duplicated name
        for nm, tau in bad:
            msg = JointState(name=nm)
            fill_joint_state(msg, t0, effort=tau)
            a.pub.publish(msg)
        c.spin_for(0.5)
        # None of them answered the state: the simulator has not stepped.
        assert len(a.states) == 1
        # A command beyond the torque limit (within command_plausibility of it) is clamped at it.
        over = g.copy()
        over[0] = 1.5 * a.desc.tau_max[0]
        a.send(t0, over)
        assert c.spin_until(lambda: len(a.states) >= 2, 10)
        applied = a.states[1][3]
        assert applied[0] == pytest.approx(a.desc.tau_max[0])
        np.testing.assert_allclose(applied[1:], g[1:])
        a.answer = True
        a.send(a.states[-1][0], gravity(a, a.states[-1][1], a.states[-1][2]))
        assert run_to_end(c, sim, 30) == 0
        assert c.spin_until(lambda: a.status.get('refused_commands') == str(len(bad)), 5), a.status
        assert a.status['clamped_commands'] == '1'
        log = sim.log_text()
        assert 'refused torque command' in log
        # Logged once per burst, not once per message.
        assert log.count('refused torque command') < len(bad)


def test_missing_commands_end_in_a_clear_timeout(tmp_path):
    sim = sim_proc(tmp_path, 'lwr4_gravity', duration=5.0, lockstep_timeout=1.0)
    with client() as c, running(sim):
        a = ArmClient(c, 'lwr4', gravity)
        assert c.spin_until(lambda: len(a.states) > 10, 30)
        a.answer = False
        code = run_to_end(c, sim, 20)
        assert code == 4
        assert 'lockstep timeout' in a.status.get('fault', '') or 'lockstep timeout' in a.status.get('_message', '')
        assert 'lockstep timeout' in sim.log_text()


def test_lockstep_hold_applies_the_safe_torque(tmp_path):
    """on_timeout=hold: the documented safe torque (gravity compensation of the
    simulator's own model with joint damping) keeps the arm up while no command comes."""
    sim = sim_proc(tmp_path, 'lwr4_gravity', duration=0.0, lockstep_timeout=0.2, on_timeout='hold')
    with client() as c, running(sim):
        a = ArmClient(c, 'lwr4', gravity)
        assert c.spin_until(lambda: len(a.states) > 5, 30)
        a.answer = False
        n = len(a.states)
        assert c.spin_until(lambda: len(a.states) > n + 20, 30), 'the bridge stopped stepping in hold mode'
        q = np.array([s[1] for s in a.states])
        assert np.abs(q[-1] - q[0]).max() < 1e-3
        a.dyn.update(a.states[-2][1], np.zeros(7))
        np.testing.assert_allclose(a.states[-1][3], a.dyn.gravity(), atol=1e-3)
        assert int(a.status.get('safe_periods', '0')) > 0 or c.spin_until(
            lambda: int(a.status.get('safe_periods', '0')) > 0, 5)
    # The fallback is a warning, not an error (a session by hand holds until commands resume).
    log = sim.log_text()
    assert '[WARN]' in log and 'falling back to the safe torque' in log, log[-2000:]
    assert '[ERROR]' not in log, log[-2000:]


def test_reset_service_restores_the_initial_state_and_time_goes_on(tmp_path):
    sim = sim_proc(tmp_path, 'lwr4_gravity', duration=0.0)
    with client() as c, running(sim):
        a = ArmClient(c, 'lwr4', zero)
        assert c.spin_until(lambda: len(a.states) > 200, 60)
        q_init = a.states[0][1]
        assert np.abs(a.states[-1][1] - q_init).max() > 1e-3
        a.answer = False
        res = c.call(Trigger, '/sim_bridge/reset', Trigger.Request())
        assert res.success
        n = len(a.states)
        a.answer = True
        a.send(a.states[-1][0], np.zeros(7))
        assert c.spin_until(lambda: len(a.states) > n + 1, 10)
        t_prev, t_reset = a.states[n - 1][0], a.states[n][0]
        np.testing.assert_allclose(a.states[n][1], q_init, atol=1e-12)
        np.testing.assert_allclose(a.states[n][2], 0.0, atol=1e-12)
        assert t_reset > t_prev


def test_parameters_refuse_bad_values_and_keep_the_old(tmp_path):
    sim = sim_proc(tmp_path, 'lwr4_gravity', duration=0.0)
    with client() as c, running(sim):
        a = ArmClient(c, 'lwr4', gravity)
        assert c.spin_until(lambda: a.states, 30)
        for bad in (-1.0, math.nan, 1e9):
            res = c.set_params('sim_bridge', {'safe_damping': bad})
            assert not res[0].successful and res[0].reason
        assert c.get_params('sim_bridge', ['safe_damping'])['safe_damping'] == 20.0
        res = c.set_params('sim_bridge', {'safe_damping': 7.5})
        assert res[0].successful
        assert c.get_params('sim_bridge', ['safe_damping'])['safe_damping'] == 7.5
        res = c.set_params('sim_bridge', {'mode': 'realtime'})
        assert not res[0].successful  # structure is read-only


def test_realtime_mode_paces_to_the_wall_clock_and_counts_late_periods(tmp_path):
    import time
    sim = sim_proc(tmp_path, 'lwr4_gravity', mode='realtime', duration=2.0, status_period=0.1)
    with client() as c, running(sim):
        a = ArmClient(c, 'lwr4', gravity)
        assert c.spin_until(lambda: a.states, 30)
        t0 = time.monotonic()
        assert run_to_end(c, sim, 30) == 0
        wall = time.monotonic() - t0
        # Paced: never faster than the wall clock (an upper bound would only time the machine).
        assert wall > 1.7, f'2 s simulated took only {wall} s of wall time'
        assert 'late' in a.status and int(a.status['periods']) == 1000
        q = np.array([s[1] for s in a.states])
        assert np.abs(q - q[0]).max() < 1e-3


def test_does_not_step_before_its_publishers_have_matched_the_required_subscribers(tmp_path):
    """require_subscribers counts the subscriptions the bridge's publisher has matched,
    not those in the graph: a subscription discovered but not (yet) matched gets
    nothing of what is published before the match. Here one never matches (it asks
    for transient-local, joint_states offers volatile): the bridge does not step and
    ends with the start timeout. With a matching subscription it starts, and in real
    time (no re-sends) that subscription gets the very first state."""
    from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
    unmatched_qos = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE,
                               durability=DurabilityPolicy.TRANSIENT_LOCAL)
    params = dict(mode='realtime', duration=1.0, require_subscribers=['joint_states:1'], require_publishers=[''])
    with client() as c:
        states = []
        c.node.create_subscription(JointState, 'joint_states', lambda m: states.append(m), unmatched_qos)
        summary = tmp_path / 'unmatched.json'
        sim = sim_proc(tmp_path, 'lwr4_gravity', start_timeout=3.0, summary_file=str(summary), **params)
        with running(sim):
            code = run_to_end(c, sim, 60)
        assert code == 3, sim.log_text()[-2000:]
        assert 'start timeout' in sim.log_text()
        assert not summary.exists()      # it never ran: no summary
        assert not states

        matched = []
        c.node.create_subscription(JointState, 'joint_states', lambda m: matched.append(stamp_to_ns(m.header.stamp)),
                                   CONTROL_QOS)
        summary = tmp_path / 'matched.json'
        sim = sim_proc(tmp_path, 'lwr4_gravity', start_timeout=60.0, summary_file=str(summary), **params)
        with running(sim):
            code = run_to_end(c, sim, 60)
        assert code == 0, sim.log_text()[-2000:]
        assert int(json.loads(summary.read_text())['periods']) > 0
        assert matched[:1] == [0], 'the matched subscription missed the first state'

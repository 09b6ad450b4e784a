"""Fault injection, the controller's command path (real process, real topics): the
first commands after start are ramped from the hold torque; a step to beyond the
limit is slew limited and saturated; with 10 % of the states dropped the torque rate
stays bounded; a burst of 1000 states and out-of-order stamps answer only the newest
valid one; a clock jump or a use_sim_time switch never gives dt <= 0; bad limit
parameters are refused and the old kept."""
from __future__ import annotations

import math

import numpy as np
import pytest
from diagnostic_msgs.msg import DiagnosticStatus

from robot_impedance.control.command_limits import hold_torque
from robot_impedance.io.msgconv import stamp_to_ns
from robot_impedance.nodes.procs import NodeProcess
from rosutil import LATCHED_QOS, client, status_values
from probes import ControllerProbe as Probe
from probes import connect, expected_torque

pytestmark = pytest.mark.timeout(180)
MS = 1_000_000


def _ctl(tmp_path, **params):
    p = NodeProcess('impedance_controller', params={'robot': 'lwr4', 'law_bounds': False, **params},
                    log_path=tmp_path / 'ctl.log')
    p.start()
    return p


def _tau(pr, i):
    return pr.index.read(pr.cmds[i], effort=True)[2]


def _send(c, pr, t_ns, q, dq, n_expected):
    pr.state(t_ns, q, dq)
    assert c.spin_until(lambda: len(pr.cmds) >= n_expected, 10), f'no answer to the state at {t_ns}'
    return _tau(pr, -1)


def _status(c):
    st = {}
    c.node.create_subscription(DiagnosticStatus, 'controller/status', lambda m: st.update(status_values(m)),
                               LATCHED_QOS)
    return st


def test_first_commands_after_start_are_ramped_from_the_damped_hold(tmp_path):
    proc = _ctl(tmp_path, law='nullspace_impedance', ramp_time=0.01, torque_rate_limit=1e6)
    try:
        with client() as c:
            pr = Probe(c, 'lwr4')
            connect(c, pr)
            q = np.array(pr.desc.q_home) + 0.05     # away from q_d: the law's torque is not g(q)
            dq = np.full(7, 0.05)
            pr.dyn.update(q, dq)
            hold = hold_torque(pr.dyn, 20.0, 0.001)
            np.testing.assert_allclose(hold, pr.dyn.gravity() - 20.0 * pr.dyn.mass() @ dq)
            law = expected_torque('nullspace_impedance', q, dq)
            assert np.abs(law - hold).max() > 1.0
            for k in range(13):
                tau = _send(c, pr, MS + k * MS, q, dq, k + 1)
                a = min(1.0, k / 10)
                want = np.clip((1 - a) * hold + a * law, -pr.desc.tau_max, pr.desc.tau_max)
                np.testing.assert_allclose(tau, want, atol=1e-9, err_msg=f'tick {k}')
            # First command: exactly the hold torque (not zero, not the law's).
            np.testing.assert_allclose(_tau(pr, 0), hold, atol=1e-9)
    finally:
        assert proc.stop() == 0, proc.log_text()


def test_step_to_beyond_the_limit_is_slew_limited_then_saturated(tmp_path):
    # dq = 5 rad/s is beyond the LWR4's velocity limits: the watchdog's limits raised so
    # the command path itself is what is tested here
    proc = _ctl(tmp_path, law='gravity_compensation', ramp_time=0.0, max_joint_speed_factor=10.0, max_power=1e5)
    try:
        with client() as c:
            st = _status(c)
            pr = Probe(c, 'lwr4')
            connect(c, pr)
            q, dq = np.array(pr.desc.q_home, float), np.full(7, 5.0)
            pr.dyn.update(q, dq)
            g = pr.dyn.gravity()
            t = MS
            np.testing.assert_allclose(_send(c, pr, t, q, dq, 1), g, atol=1e-9)
            # 0 -> beyond the limit: −100·5 = −500 Nm of damping on every joint.
            assert c.set_params('impedance_controller', {'joint_damping': 100.0})[0].successful
            for k in range(1, 4):      # default 1000 Nm/s: exactly 1 Nm per 1 ms
                t += MS
                np.testing.assert_allclose(_send(c, pr, t, q, dq, k + 1), g - k * 1.0, atol=1e-9)
            assert c.set_params('impedance_controller', {'torque_rate_limit': 40000.0})[0].successful
            n = len(pr.cmds)
            for k in range(40):
                t += MS
                _send(c, pr, t, q, dq, n + k + 1)
            taus = np.array([_tau(pr, i) for i in range(len(pr.cmds))])
            steps = np.abs(np.diff(taus, axis=0))
            assert steps[:3].max() <= 1.0 + 1e-9 and steps[3:].max() <= 40.0 + 1e-9
            tau_max = np.asarray(pr.desc.tau_max)
            assert np.all(np.abs(taus) <= tau_max + 1e-9)
            np.testing.assert_allclose(taus[-1], -tau_max, atol=1e-9)   # saturated at each joint's limit
            assert c.spin_until(lambda: int(st.get('saturated_commands', 0)) > 0
                                and int(st.get('rate_limited_commands', 0)) >= 4, 5), st
    finally:
        assert proc.stop() == 0, proc.log_text()


def test_random_drops_keep_the_torque_rate_bounded(tmp_path):
    proc = _ctl(tmp_path, law='nullspace_impedance', ramp_time=0.0)
    rng = np.random.default_rng(7)
    try:
        with client() as c:
            pr = Probe(c, 'lwr4')
            connect(c, pr)
            q0 = np.array(pr.desc.q_home, float)
            sent = []
            for k in range(1, 301):
                if rng.random() < 0.1:
                    continue                      # 10 % of the states lost
                q = q0 + 0.3 * np.sin(0.05 * k + np.arange(7))  # a law torque that moves fast
                _send(c, pr, k * MS, q, np.zeros(7), len(sent) + 1)
                sent.append(k * MS)
            assert len(sent) < 290
            stamps = np.array([stamp_to_ns(m.header.stamp) for m in pr.cmds])
            assert np.array_equal(stamps, sent)
            taus = np.array([_tau(pr, i) for i in range(len(pr.cmds))])
            dt = np.diff(stamps) * 1e-9
            rate = np.abs(np.diff(taus, axis=0)).max(axis=1) / dt
            assert rate.max() <= 1000.0 * (1 + 1e-9), rate.max()
            assert (np.diff(stamps) > MS).any()     # some steps did span a drop (2 ms: 2 Nm allowed)
            assert (rate > 999.0).any()             # the limit was reached, so it was tested
    finally:
        assert proc.stop() == 0, proc.log_text()


def test_clock_jump_and_use_sim_time_switch_never_give_dt_le_0(tmp_path):
    proc = _ctl(tmp_path, law='gravity_compensation', ramp_time=0.0, max_joint_speed_factor=10.0, max_power=1e5)
    try:
        with client() as c:
            st = _status(c)
            pr = Probe(c, 'lwr4')
            connect(c, pr)
            q = np.array(pr.desc.q_home, float)
            dq = np.zeros(7)
            t = 10_000 * MS
            _send(c, pr, t, q, dq, 1)
            assert c.set_params('impedance_controller', {'joint_damping': 100.0})[0].successful
            # The clock jumps back: older stamps are ignored (no answer, no dt <= 0).
            pr.state(t - 5_000 * MS, q, np.full(7, 5.0))
            pr.state(t - 1, q, np.full(7, 5.0))
            c.spin_for(0.5)
            assert len(pr.cmds) == 1
            # use_sim_time switched on mid-run: stamps still rule, answers go on.
            assert c.set_params('impedance_controller', {'use_sim_time': True})[0].successful
            t += MS
            tau = _send(c, pr, t, q, np.full(7, 5.0), 2)
            np.testing.assert_allclose(tau, _tau(pr, 0) - 1.0, atol=1e-9)   # 1 ms of 1000 Nm/s
            # A jump forward by 1000 s: beyond max_stamp_lead, refused until it is a
            # new time line (resync_after states in order); then not a dt of 1000 s for
            # the rate limit: the ramp restarts from the hold torque.
            assert c.set_params('impedance_controller', {'ramp_time': 0.002})[0].successful
            t += 1_000_000 * MS
            for k in range(9):     # one at a time (joint_states is taken newest-only)
                pr.state(t + k * MS, q, np.full(7, 5.0))
                assert c.spin_until(lambda: int(st.get('future_states', 0)) == k + 1, 5), st
            assert len(pr.cmds) == 2
            t += 9 * MS
            tau = _send(c, pr, t, q, np.full(7, 5.0), 3)
            assert c.spin_until(lambda: int(st.get('resyncs', 0)) == 1, 5), st
            pr.dyn.update(q, np.full(7, 5.0))
            np.testing.assert_allclose(tau, np.clip(hold_torque(pr.dyn, 20.0, 0.001), -pr.desc.tau_max,
                                                    pr.desc.tau_max), atol=1e-9)
            assert all(np.all(np.isfinite(_tau(pr, i))) for i in range(3))
            assert c.spin_until(lambda: int(st.get('ramps', 0)) == 2, 5), st
    finally:
        assert proc.stop() == 0, proc.log_text()


def test_a_burst_of_1000_states_answers_the_newest_and_out_of_order_is_ignored(tmp_path):
    proc = _ctl(tmp_path, law='gravity_compensation', ramp_time=0.0, torque_rate_limit=1e6)
    try:
        with client() as c:
            pr = Probe(c, 'lwr4')
            connect(c, pr)
            q0 = np.array(pr.desc.q_home, float)
            _send(c, pr, MS, q0, np.zeros(7), 1)
            qs = {}
            for k in range(2, 1002):
                qs[k * MS] = q0 + 1e-4 * k
                pr.state(k * MS, qs[k * MS], np.zeros(7))
            newest = 1001 * MS
            assert c.spin_until(lambda: stamp_to_ns(pr.cmds[-1].header.stamp) == newest, 30)
            c.spin_for(0.5)
            stamps = [stamp_to_ns(m.header.stamp) for m in pr.cmds]
            assert stamps == sorted(set(stamps)), 'an answer out of order or twice'
            assert stamps[-1] == newest
            pr.dyn.update(qs[newest], np.zeros(7))
            np.testing.assert_allclose(_tau(pr, -1), pr.dyn.gravity(), atol=1e-9)
            n = len(pr.cmds)
            for k in (500, 1000, 3):          # out of order: older than the newest answered
                pr.state(k * MS, q0, np.zeros(7))
            c.spin_for(0.5)
            assert len(pr.cmds) == n
    finally:
        assert proc.stop() == 0, proc.log_text()


def test_bad_limit_parameters_are_refused_and_the_old_kept(tmp_path):
    proc = _ctl(tmp_path)
    try:
        with client() as c:
            for name, bad in (('torque_rate_limit', -1.0), ('torque_rate_limit', math.nan),
                              ('torque_rate_limit', 1e9), ('ramp_time', -0.1), ('ramp_time', math.inf),
                              ('hold_damping', -1.0), ('nominal_period', 0.0), ('max_stamp_gap', math.nan),
                              ('state_timeout', 0.0), ('torque_limits', [10.0] * 6),
                              ('torque_limits', [-1.0] + [0.0] * 6), ('torque_limits', [math.nan] * 7)):
                res = c.set_params('impedance_controller', {name: bad})
                assert not res[0].successful and res[0].reason, (name, bad)
            got = c.get_params('impedance_controller', ['torque_rate_limit', 'ramp_time', 'torque_limits'])
            assert got['torque_rate_limit'] == 1000.0 and got['ramp_time'] == 0.5
            assert list(got['torque_limits']) == [0.0] * 7
    finally:
        assert proc.stop() == 0, proc.log_text()

"""The law admittance (seed 1 §3): the tool obeys eq. (12) in MuJoCo, eq. (14)'s
lower saturation, the hold on bad force input, and the same numbers in process
and through the ROS graph."""
from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from robot_impedance.experiments import comanip
from robot_impedance.experiments import seed1
from robot_impedance.control.admittance import variable_damping
from robot_impedance.experiments.closed_loop import run_closed_loop
from robot_impedance.model.dynamics import Dynamics
from robot_impedance.control.laws import LawInput, make_law
from robot_impedance.model.robots import load_robot
from robot_impedance.sim.scene import ToolForceConfig, load_scene

F = np.array([4.0, -2.0, 3.0])
# The controller's command limits (start-up ramp, 1000 Nm/s) are a layer of their
# own (test_faults_*); the law's physics is checked without them.
UNLIMITED = {'ramp_time': 0.0, 'torque_rate_limit': 1e6}


def _pushed_scene(force=F, t0=0.2, t1=1.2, **kw):
    sc = load_scene('lwr4_comanip')
    return replace(sc, operator=None, friction={}, actuation_delay=0,
                   tool_force=ToolForceConfig(force=tuple(force), t_start=t0, t_end=t1), **kw)


def _probe(st, law, sim):
    return {'f': st.ee_force, 'fault': bool(law.fault)}


@pytest.mark.parametrize('mass,D', [(2.0, 20.0), (4.0, 60.0)])  # D T / Λ ≪ 1 (2 ms)
def test_tool_obeys_the_mass_damper_of_eq12_in_mujoco(mass, D):
    """A constant force on the tool in MuJoCo: the simulated arm's tool velocity
    approaches F/D with the time constant Λ/D of eq. (12) along every axis. (The
    F/T sample lags one control period, so in the first period the force acts on
    the arm's own inertia: an initial velocity offset that then decays with the
    same time constant; the check uses the decay rate and the final value.)"""
    p = comanip.controller_params(virtual_mass=mass, damping=D, damping_mode='constant', redundancy='none',
                                  **UNLIMITED)
    tr = run_closed_loop(_pushed_scene(), 'admittance', p, observer_gain=None, duration=1.2, probe=_probe)
    v = np.diff(tr.x, axis=0) / np.diff(tr.t)[:, None]
    t = tr.t[1:]
    tc = mass / D
    i1, i2 = np.searchsorted(t, 0.2 + 0.2 * tc), np.searchsorted(t, 0.2 + 1.5 * tc)
    err1, err2 = F / D - v[i1], F / D - v[i2]
    decay = np.exp(-(t[i2] - t[i1]) / tc)
    np.testing.assert_allclose(err2, err1 * decay, atol=0.01 * np.abs(F / D).max())
    # steady state: v = F / D along every axis (isotropic, decoupled)
    np.testing.assert_allclose(v[-1], F / D, rtol=0.01)
    # the sensor saw the applied force
    np.testing.assert_allclose(tr.extra['f'][-1], F, atol=1e-9)


def test_variable_damping_reads_eq14_as_a_lower_saturation():
    v = np.array([0.0, 0.1, 0.3, 0.62, 1.0, -1.0])
    d = variable_damping(v, 60.0, 4.0, 5.0)
    assert d[0] == 60.0
    assert d[1] == pytest.approx(60.0 * np.exp(-0.4))
    assert np.all(np.diff(d[:5]) < 0) or np.all(np.diff(d[:5]) <= 0)
    assert d[4] == 5.0 and d[5] == 5.0             # saturated at high speed, |ẋ|
    assert np.all((d >= 5.0) & (d <= 60.0))


def test_variable_damping_on_the_tool_speed():
    v = np.array([0.06, -0.08, 0.0])                 # speed 0.1 m/s, no axis above 0.08
    d = variable_damping(v, 60.0, 4.0, 5.0, speed=True)
    np.testing.assert_array_equal(d, np.full(3, 60.0 * np.exp(-0.4)))
    assert np.all(variable_damping(v, 60.0, 4.0, 5.0) > d)          # per axis: each |v_i| < ‖v‖
    assert np.all(variable_damping(np.array([0.5, 0.5, 0.5]), 60.0, 4.0, 5.0, speed=True) == 5.0)


def _law(**over):
    desc = load_robot('lwr4')
    dyn = Dynamics(desc)
    p = comanip.controller_params(**over)
    return dyn, make_law('admittance', dyn, p), desc


@pytest.mark.parametrize('bad', [None, np.array([np.nan, 0, 0, 0, 0, 0]), np.array([0, 0, 150.0, 0, 0, 0]),
                                 np.array([np.inf, 0, 0, 0, 0, 0])])
def test_bad_force_is_not_integrated_and_the_tool_is_held(bad):
    dyn, law, desc = _law(fault_hold_time=0.1)
    q = np.asarray(load_scene('lwr4_comanip').initial_q)
    dq = np.zeros(7)
    dyn.update(q, dq)
    good = law.compute(LawInput(0.0, q, dq, wrench=np.array([5.0, 0, 0, 0, 0, 0])))
    assert not law.fault
    dyn.update(q, dq)
    held = law.compute(LawInput(0.002, q, dq, wrench=bad))
    assert np.all(np.isfinite(held))
    assert law.fault and law.faults == 1
    # at rest at the hold point the command is exactly what no force gives: g + C q̇
    # (no force integrated, nothing compensated)
    np.testing.assert_allclose(held, dyn.nonlinear(), atol=1e-9)
    assert not np.allclose(good, held)
    # good samples again: still held until fault_hold_time has passed, then resumed
    dyn.update(q, dq)
    law.compute(LawInput(0.05, q, dq, wrench=np.array([5.0, 0, 0, 0, 0, 0])))
    assert law.fault
    dyn.update(q, dq)
    again = law.compute(LawInput(0.2, q, dq, wrench=np.array([5.0, 0, 0, 0, 0, 0])))
    assert not law.fault
    np.testing.assert_allclose(again, good, atol=1e-9)


def test_a_push_beyond_the_force_limit_is_held_in_mujoco():
    """150 N on the tool for 0.3 s (force_limit 100 N): the tool is held near where
    it was instead of accelerating away as eq. (12) would make it (v → F/D). Without
    the rate limit: at 1000 Nm/s the hold needs ~0.1 s to build the torque that
    resists a 150 N step, and the tool moves about 0.5 m first (docs/COMANIP.md)."""
    p = comanip.controller_params(virtual_mass=1.1, damping=20.0, damping_mode='constant', redundancy='none',
                                  **UNLIMITED)
    tr = run_closed_loop(_pushed_scene(force=(150.0, 0.0, 0.0), t0=0.8, t1=1.1), 'admittance', p,
                         observer_gain=None, duration=1.8, probe=_probe)
    assert tr.extra['fault'][(tr.t > 0.81) & (tr.t < 1.1)].all()
    # eq. (12) would have moved the tool by more than 1 m; the hold keeps it within centimetres
    assert np.linalg.norm(tr.x - tr.x[0], axis=1).max() < 0.08
    assert not tr.extra['fault'][-1]        # resumed after fault_hold_time of good samples


@pytest.mark.timeout(600)
def test_ros_graph_gives_the_inprocess_numbers(tmp_path):
    from robot_impedance.experiments.scenario import run
    dur = 1.5
    s = run('comanip_dci_variable', out=tmp_path / 'run', duration=dur, quiet=True, report=False)
    assert s['ok'], s
    sc = seed1._scenario('comanip_dci_variable')
    p = seed1.controller_params(sc)
    tr = run_closed_loop(seed1._scene(sc), p['law'], p, observer_gain=None, duration=dur)
    ros = seed1.ros_trace(tmp_path / 'run' / 'bag', tr.joint_names)
    cmp = seed1.compare(ros, tr)
    assert cmp['states_compared'] == len(tr.t)
    assert cmp['max_joint_difference_rad'] < 1e-9, cmp
    # the operator moved the tool (the run did something)
    assert np.linalg.norm(tr.x[-1] - tr.x[0]) > 0.005


# ---------------------------------------------------------------- the node
def test_controller_node_admittance_waits_for_the_wrench_and_holds_on_nan(tmp_path):
    """Through real topics: a state is answered once the ee_wrench with its stamp
    has come; the answer is the law's (A2) for that force; a NaN wrench is never
    integrated: the tool is held (the answer equals the in-process law given a
    refused wrench) and the fault is on controller/status."""
    from diagnostic_msgs.msg import DiagnosticStatus
    from geometry_msgs.msg import WrenchStamped
    from sensor_msgs.msg import JointState

    from robot_impedance.io.msgconv import JointIndex, fill_joint_state, fill_wrench, make_joint_state
    from robot_impedance.nodes.node_util import LATCHED_QOS
    from robot_impedance.nodes.procs import NodeProcess
    from rosutil import CONTROL_QOS, client, status_values

    # the studies' reading (comanip.controller_params applies it) given to the node too
    over = dict(virtual_mass=1.1, damping=20.0, damping_mode='constant', redundancy='dci',
                **comanip.READINGS[comanip.DEFAULT_READING])
    proc = NodeProcess('impedance_controller', params={'robot': 'lwr4', 'law': 'admittance', 'observer_timeout': 5.0,
                                                       'status_period': 0.1, **over, **UNLIMITED},
                       log_path=tmp_path / 'ctl.log')
    proc.start()
    dyn, law, desc = _law(**over)
    index = JointIndex(desc.joint_names)
    q = np.asarray(load_scene('lwr4_comanip').initial_q) + 0.05
    dq = np.linspace(-0.1, 0.1, 7)
    try:
        with client() as c:
            cmds, status = [], []
            pub_js = c.node.create_publisher(JointState, 'joint_states', CONTROL_QOS)
            pub_w = c.node.create_publisher(WrenchStamped, 'ee_wrench', CONTROL_QOS)
            c.node.create_subscription(JointState, 'joint_torque_command', cmds.append, CONTROL_QOS)
            c.node.create_subscription(DiagnosticStatus, 'controller/status', status.append, LATCHED_QOS)
            assert c.spin_until(lambda: pub_js.get_subscription_count() > 0 and pub_w.get_subscription_count() > 0,
                                30)
            c.spin_for(0.3)
            for k, force in ((1, (5.0, -3.0, 2.0)), (2, (float('nan'), 0.0, 0.0))):
                t_ns = k * 2_000_000
                js = make_joint_state(desc.joint_names)
                pub_js.publish(fill_joint_state(js, t_ns, q, dq, np.zeros(7)))
                c.spin_for(0.3)
                assert len(cmds) == k - 1, 'answered before its wrench came'
                pub_w.publish(fill_wrench(WrenchStamped(), t_ns, 'world', force, (0.0, 0.0, 0.0)))
                assert c.spin_until(lambda: len(cmds) == k, 10)
                _, _, tau = index.read(cmds[-1], effort=True)
                dyn.update(q, dq)
                want = law.compute(LawInput(t_ns * 1e-9, q, dq, wrench=np.array([*force, 0.0, 0.0, 0.0])))
                np.testing.assert_allclose(tau, want, atol=1e-9)
            assert law.fault
            assert c.spin_until(lambda: status and 'not integrated' in status_values(status[-1]).get('law_fault', ''),
                                10)
    finally:
        assert proc.stop() == 0, proc.log_text()


def test_stability_boundary_exists_in_the_worst_case_configuration():
    """The §3.1 shake test finds both sides of a boundary: the seed's α = 1 is
    stable, a virtual mass far below the robot's own inertia at high damping is
    not (the detector's verdict, on the simulated arm)."""
    wc = comanip.worst_case_configuration(samples=600)
    ev = np.asarray(wc['eigenvalues_kg'])
    assert ev[-1] / ev[0] > 5                      # a really uneven tool inertia
    _, v1 = comanip.run_shake(wc['q'], wc['axis'], wc['Lambda_bar_kg'], 20.0)
    _, v2 = comanip.run_shake(wc['q'], wc['axis'], 0.003 * wc['Lambda_bar_kg'], 60.0)
    assert v1['stable'], v1
    assert not v2['stable'], v2


def test_comanip_readings_reach_every_run():
    assert comanip.DEFAULT_READING == 'paper'          # the studies' default: the paper's reading
    try:
        comanip.set_reading('paper')
        p = comanip.controller_params(damping=20.0)
        assert (p['dci_objective'], p['damping_argument'], p['damping']) == ('decoupling', 'speed', 20.0)
        assert comanip.controller_params(dci_objective='isotropy')['dci_objective'] == 'isotropy'  # a combo wins
        comanip.set_reading('present')
        p = comanip.controller_params()
        assert (p['dci_objective'], p['damping_argument']) == ('isotropy', 'axis')
    finally:
        comanip.set_reading(comanip.DEFAULT_READING)

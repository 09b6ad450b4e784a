"""`compose`: the simulator, controller, observer, supervisor and head publisher in
one process. The nodes keep their names, topics and parameter services; the process
stops cleanly soon after a signal (rosutil.exit_limit), ends with the simulator's run, and refuses
what it cannot run. (That a composed lockstep run gives the same trajectory as
separate processes: test_scenario.py.)"""
from __future__ import annotations

import json
import signal
import time

import pytest
from diagnostic_msgs.msg import DiagnosticStatus

from robot_impedance.nodes.procs import NodeProcess, write_params_file
from rosutil import LATCHED_QOS, client, exit_limit, status_values

pytestmark = pytest.mark.timeout(180)

NODES = {
    'sim_bridge': {'scene': 'lwr4_gravity', 'duration': 0.0, 'on_timeout': 'exit',
                   'require_subscribers': ['joint_states:2']},
    'impedance_controller': {'robot': 'lwr4', 'K_d': 7.0},
    'torque_observer': {'robot': 'lwr4'},
    'scbf_supervisor': {'robot': 'panda'},
    'head_pose_publisher': {},
}


def _composed(tmp_path, nodes: dict) -> NodeProcess:
    files = [write_params_file(tmp_path / f'{n}.yaml', n, p) for n, p in nodes.items()]
    return NodeProcess('compose', params_file=files, extra_args=list(nodes), log_path=tmp_path / 'compose.log')


def _exit_code(p: NodeProcess, timeout: float = 120.0) -> int:
    """Start ``p`` and wait for it to end by itself."""
    p.start()
    try:
        return p.wait(timeout=timeout)
    finally:
        p.stop()


@pytest.mark.parametrize('sig', [signal.SIGINT, signal.SIGTERM], ids=['SIGINT', 'SIGTERM'])
def test_five_nodes_in_one_process_run_and_stop_within_a_second(tmp_path, sig):
    p = _composed(tmp_path, NODES)
    with client() as c:
        sim = {}
        c.node.create_subscription(DiagnosticStatus, 'sim/status', lambda m: sim.update(status_values(m)),
                                   LATCHED_QOS)
        try:
            p.start()
            assert c.spin_until(lambda: int(sim.get('periods', 0)) > 300, 90), (sim, p.log_text())
            # lockstep: every period answered by the composed controller, none on the safe torque
            assert sim['safe_periods'] == '0' and sim['fault'] == '', sim
            assert c.spin_until(lambda: set(NODES) <= set(c.node.get_node_names()), 30), c.node.get_node_names()
            # Each node answers its own parameter service, with its own file's values.
            assert c.get_params('impedance_controller', ['K_d', 'robot']) == {'K_d': 7.0, 'robot': 'lwr4'}
            assert c.get_params('scbf_supervisor', ['robot']) == {'robot': 'panda'}
            assert p.poll() is None, p.log_text()
            t = time.monotonic()
            p.signal(sig)
            code = p.wait(timeout=10)
            took = time.monotonic() - t
        finally:
            p.stop()
    assert code == 0, p.log_text()
    assert took < exit_limit(), f'{took:.2f} s after {sig.name} (limit {exit_limit():.2f} s)'


def test_the_process_ends_with_the_simulators_run(tmp_path):
    nodes = {'sim_bridge': {'scene': 'lwr4_gravity', 'duration': 0.3, 'mode': 'lockstep',
                            'require_subscribers': ['joint_states:1'],
                            'summary_file': str(tmp_path / 'sim.json')},
             'impedance_controller': {'robot': 'lwr4'}}
    p = _composed(tmp_path, nodes)
    code = _exit_code(p)
    assert code == 0, p.log_text()
    done = json.loads((tmp_path / 'sim.json').read_text())
    # Every period answered by the controller (lockstep, none on the safe torque).
    assert done['sim_time'] == '0.300000' and done['fault'] == '', done
    assert int(done['periods']) > 0 and done['safe_periods'] == '0' and done['stale_commands'] == '0', done


def test_a_node_that_cannot_start_ends_the_process_with_an_error(tmp_path):
    nodes = {'sim_bridge': {'scene': 'lwr4_gravity', 'duration': 0.0}, 'impedance_controller': {'robot': 'nosuchrobot'}}
    p = _composed(tmp_path, nodes)
    code = _exit_code(p)
    assert code == 1, p.log_text()
    assert 'nosuchrobot' in p.log_text()


@pytest.mark.parametrize('nodes', [['recorder'], ['sim_bridge', 'sim_bridge'], ['no_such_node']])
def test_what_cannot_be_composed_is_refused(tmp_path, nodes):
    p = NodeProcess('compose', extra_args=nodes, log_path=tmp_path / 'compose.log')
    code = _exit_code(p)
    assert code == 2, p.log_text()
    assert 'compose:' in p.log_text()


def test_composed_controller_and_observer_answer_a_separate_simulator(tmp_path):
    """Without the simulator in the process, the hub runs a loop of its own: the
    composed controller and observer answer every state of a simulator process."""
    ctl = _composed(tmp_path, {'torque_observer': {'robot': 'lwr4'},
                               'impedance_controller': {'robot': 'lwr4', 'law': 'momentum_observer'}}).start()
    sim = NodeProcess('sim_bridge', params={'scene': 'lwr4_gravity', 'duration': 0.3, 'mode': 'lockstep',
                                            'require_subscribers': ['joint_states:2'],
                                            'require_publishers': ['joint_torque_command:1', 'external_torque:1'],
                                            'summary_file': str(tmp_path / 'sim.json')},
                      log_path=tmp_path / 'sim.log').start()
    try:
        code = sim.wait(timeout=120)
        assert ctl.poll() is None, ctl.log_text()
    finally:
        sim.stop()
        ctl_code = ctl.stop()
    assert code == 0, sim.log_text()
    assert ctl_code == 0, ctl.log_text()
    done = json.loads((tmp_path / 'sim.json').read_text())
    assert done['fault'] == '' and done['safe_periods'] == '0' and int(done['periods']) > 0, done
    assert 'observer silent' not in ctl.log_text()


def test_a_node_without_control_rate_inputs_runs_alone(tmp_path):
    """Only the head publisher (no hot subscriptions: the hub's loop just idles): it
    publishes head_pose and stops cleanly."""
    from geometry_msgs.msg import PoseStamped

    from rosutil import CONTROL_QOS
    p = _composed(tmp_path, {'head_pose_publisher': {}})
    got = []
    with client() as c:
        c.node.create_subscription(PoseStamped, 'head_pose', got.append, CONTROL_QOS)
        try:
            p.start()
            assert c.spin_until(lambda: len(got) > 10, 90), p.log_text()
            assert p.poll() is None, p.log_text()
            p.signal(signal.SIGINT)
            code = p.wait(timeout=10)
        finally:
            p.stop()
    assert code == 0, p.log_text()

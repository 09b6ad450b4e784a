"""What ROS 2 tools see of the nodes: each node's own subscriptions (``ros2 node info``)
include its control-rate inputs; every status is on /diagnostics; /robot_description
is the simulated URDF; double parameters take integers (service and params file)."""
from __future__ import annotations

import pytest
from diagnostic_msgs.msg import DiagnosticArray
from std_msgs.msg import String

from robot_impedance.nodes.node_util import DIAGNOSTICS_QOS, LATCHED_QOS
from robot_impedance.nodes.procs import NodeProcess, write_params_file
from robot_impedance.model.robots import load_robot
from rosutil import client

# Each node's control-rate inputs (node_util.HotInputs), as the README's topic table has them.
HOT_INPUTS = {
    'sim_bridge': {'/joint_torque_command', '/head_pose', '/sim/tool_wrench'},
    'impedance_controller': {'/joint_states', '/external_torque', '/ee_target', '/scbf/nullspace_delta',
                             '/ee_wrench'},
    'torque_observer': {'/joint_states'},
    'scbf_supervisor': {'/joint_states', '/head_pose'},
}
NODES = [*HOT_INPUTS, 'head_pose_publisher']


@pytest.fixture(scope='module')
def graph(tmp_path_factory):
    tmp = tmp_path_factory.mktemp('graph')
    # An integer for a double in a params file (K_p: 100), as users write it.
    ctl_file = write_params_file(tmp / 'ctl.yaml', 'impedance_controller', {'robot': 'lwr4', 'K_p': 100, 'K_v': 20})
    procs = [
        NodeProcess('sim_bridge', params={'scene': 'lwr4_gravity', 'duration': 0.0, 'start_timeout': 0.0},
                    log_path=tmp / 'sim.log'),
        NodeProcess('impedance_controller', params_file=ctl_file, log_path=tmp / 'ctl.log'),
        NodeProcess('torque_observer', params={'robot': 'lwr4'}, log_path=tmp / 'obs.log'),
        NodeProcess('scbf_supervisor', params={'robot': 'panda'}, log_path=tmp / 'sup.log'),
        NodeProcess('head_pose_publisher', params={'trajectory': 'seed2_elbow'}, log_path=tmp / 'head.log'),
    ]
    with client('graph_probe') as c:
        diagnostics = {}
        c.node.create_subscription(DiagnosticArray, '/diagnostics', lambda m: diagnostics.update(
            {s.hardware_id: (s.name, m.header.stamp) for s in m.status}), DIAGNOSTICS_QOS)
        for p in procs:
            p.start()
        try:
            up = c.spin_until(lambda: set(NODES) <= set(c.node.get_node_names()), 90)
            assert up, 'nodes missing: ' + str(set(NODES) - set(c.node.get_node_names())) + ''.join(
                p.log_text()[-1500:] for p in procs)
            yield c, diagnostics, procs
        finally:
            for p in reversed(procs):
                p.stop()


def test_each_node_lists_its_control_rate_inputs(graph):
    c, _, _ = graph

    def subs(name):
        return {t for t, _ in c.node.get_subscriber_names_and_types_by_node(name, '/')}

    assert c.spin_until(lambda: all(HOT_INPUTS[n] <= subs(n) for n in HOT_INPUTS), 30), \
        {n: sorted(HOT_INPUTS[n] - subs(n)) for n in HOT_INPUTS}
    # No helper node holds them instead.
    assert not [n for n in c.node.get_node_names() if n.endswith('_io')]


def test_diagnostics_carries_every_node_status(graph):
    c, diagnostics, _ = graph
    assert c.spin_until(lambda: set(NODES) <= set(diagnostics), 30), sorted(diagnostics)
    assert all(diagnostics[n][0] == n for n in NODES)


def test_robot_description_is_the_simulated_urdf(graph):
    c, _, _ = graph
    got = []
    c.node.create_subscription(String, '/robot_description', lambda m: got.append(m.data), LATCHED_QOS)
    assert c.spin_until(lambda: got, 30), 'no /robot_description (transient local) for a late joiner'
    assert got[0] == load_robot('lwr4').urdf


def test_double_parameters_take_integers(graph):
    c, _, _ = graph
    got = c.get_params('impedance_controller', ['K_p', 'K_v'], timeout=30)
    assert got == {'K_p': 100.0, 'K_v': 20.0} and all(isinstance(v, float) for v in got.values())
    res = c.set_params('impedance_controller', {'K_p': 150, 'x_d': [0, 0, 1]})
    assert all(r.successful for r in res), [r.reason for r in res]
    got = c.get_params('impedance_controller', ['K_p', 'x_d'])
    assert got['K_p'] == 150.0 and isinstance(got['K_p'], float)
    assert list(got['x_d']) == [0.0, 0.0, 1.0]
    # Still checked like any value: out of range, and an integer parameter keeps its type.
    res = c.set_params('impedance_controller', {'K_p': -1})
    assert not res[0].successful and 'out of range' in res[0].reason
    res = c.set_params('sim_bridge', {'max_late_periods': 2.5})
    assert not res[0].successful

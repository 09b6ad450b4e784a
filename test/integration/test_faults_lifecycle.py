"""Lifecycle: every node, mid-run in one graph (sim_bridge in lockstep with the
controller, the observer, the supervisor, the head publisher and the recorder),
exits cleanly (code 0) soon after SIGINT or SIGTERM (rosutil.exit_limit: 3 s, for a
shared machine; 0.5-0.8 s unloaded); the recorder's bag is
closed and readable with what it recorded. (Restarting a node rejoins the graph:
test_faults_kill.py; the recorder's exact contents after SIGINT/SIGTERM/SIGKILL:
test_recorder.py.)"""
from __future__ import annotations

import json
import signal
import time

import pytest
from diagnostic_msgs.msg import DiagnosticStatus
from std_msgs.msg import String

from robot_impedance.io.bag import topic_counts
from robot_impedance.nodes.procs import NodeProcess
from rosutil import LATCHED_QOS, client, exit_limit, status_values

pytestmark = pytest.mark.timeout(240)

# Signalled in this order (the simulator last, so the others are stopped mid-run).
ORDER = ('recorder', 'head_pose_publisher', 'scbf_supervisor', 'torque_observer', 'impedance_controller',
         'sim_bridge')


@pytest.mark.parametrize('sig', [signal.SIGINT, signal.SIGTERM], ids=['SIGINT', 'SIGTERM'])
def test_every_node_exits_cleanly_within_its_exit_limit(tmp_path, sig):
    bag = tmp_path / 'bag'
    procs = {
        'sim_bridge': NodeProcess('sim_bridge', params={'scene': 'lwr4_gravity', 'duration': 0.0,
                                                        'on_timeout': 'hold'}, log_path=tmp_path / 'sim.log'),
        'impedance_controller': NodeProcess('impedance_controller', params={'robot': 'lwr4'},
                                            log_path=tmp_path / 'ctl.log'),
        'torque_observer': NodeProcess('torque_observer', params={'robot': 'lwr4'}, log_path=tmp_path / 'obs.log'),
        'scbf_supervisor': NodeProcess('scbf_supervisor', params={'robot': 'panda'}, log_path=tmp_path / 'sup.log'),
        'head_pose_publisher': NodeProcess('head_pose_publisher', log_path=tmp_path / 'head.log'),
        'recorder': NodeProcess('recorder', params={'topics': ['joint_states:sensor_msgs/msg/JointState',
                                                               'joint_torque_command:sensor_msgs/msg/JointState'],
                                                    'output': str(bag)}, log_path=tmp_path / 'rec.log'),
    }
    took = {}
    with client() as c:
        sim, rec = {}, {}
        c.node.create_subscription(DiagnosticStatus, 'sim/status', lambda m: sim.update(status_values(m)),
                                   LATCHED_QOS)
        c.node.create_subscription(String, 'recorder/status', lambda m: rec.update(json.loads(m.data)), 10)
        try:
            for name in ('recorder', 'torque_observer', 'scbf_supervisor', 'head_pose_publisher',
                         'impedance_controller', 'sim_bridge'):
                procs[name].start()
            # Mid-run: the simulator has stepped for a while with every node up.
            assert c.spin_until(lambda: int(sim.get('periods', 0)) > 300, 90), sim
            # ... and the recorder has recorded both topics (a late-matching endpoint
            # pair can take a few seconds to connect when all start at once).
            recorded = lambda: rec.get('counts', {})  # noqa: E731
            assert c.spin_until(lambda: min(recorded().get(t, 0) for t in ('/joint_states', '/joint_torque_command'))
                                > 0, 60), rec
            before = dict(recorded())
            want = set(ORDER)
            assert c.spin_until(lambda: want <= set(c.node.get_node_names()), 30), c.node.get_node_names()
            for name in ORDER:
                p = procs[name]
                assert p.poll() is None, f'{name} ended early:\n{p.log_text()}'
                t = time.monotonic()
                p.signal(sig)
                code = p.wait(timeout=10)
                took[name] = time.monotonic() - t
                assert code == 0, f'{name} exited with {code}:\n{p.log_text()}'
        finally:
            for p in procs.values():
                p.stop()
    print({k: round(v, 3) for k, v in took.items()})
    limit = exit_limit()
    slow = {k: v for k, v in took.items() if v >= limit}
    assert not slow, f'slower than {limit:.2f} s after {sig.name}: {slow}'
    counts = topic_counts(str(bag))
    assert all(counts.get(t, 0) >= n > 0 for t, n in before.items()), (counts, before)


@pytest.mark.parametrize('name', ['sim_bridge', 'impedance_controller', 'torque_observer', 'scbf_supervisor'])
def test_a_signal_during_the_imports_ends_the_node_quietly(tmp_path, name):
    """SIGINT while the node's modules are still being imported (the interpreter's
    import-time log shows quiet_start done, the node's own module not yet): exit code
    0, no traceback. (Before quiet_start these four ended with a KeyboardInterrupt
    traceback.)"""
    from robot_impedance.nodes.procs import ros_isolation_env
    env = dict(ros_isolation_env(), PYTHONPROFILEIMPORTTIME='1')
    log = tmp_path / f'{name}.log'
    p = NodeProcess(name, log_path=log, env=env).start()
    try:
        t0 = time.monotonic()
        while 'robot_impedance.nodes.quiet_start' not in p.log_text():
            assert p.poll() is None and time.monotonic() - t0 < 60, p.log_text()[-2000:]
            time.sleep(0.002)
        p.signal(signal.SIGINT)
        seen = p.log_text()
        code = p.wait(timeout=10)
    finally:
        p.stop()
    import re
    assert not re.search(r'\|\s*rclpy$', seen, re.M), 'rclpy was imported before the signal: not the case tested'
    text = p.log_text()
    assert code == 0, (code, text[-2000:])
    assert 'Traceback' not in text and 'KeyboardInterrupt' not in text, text[-2000:]

"""Nothing lost: the full graph (sim_bridge in real time at 1 kHz, the controller
with the supervisor's gains, the observer, the supervisor, the head publisher, the
recorder) runs for 30 s (30 000 periods); the recorder's bag then holds exactly as many messages on
every recorded topic as the publishers report having published (their final status
counters, the simulator's summary file). Long (about 60 s): marked ``long``; it is
part of the README's test command (``-m "not long"`` leaves it out).
The bag cut short by SIGKILL: test_recorder.py::test_sigkill_loses_at_most_the_last_flush_period."""
from __future__ import annotations

import json
import time

import pytest
import yaml
from diagnostic_msgs.msg import DiagnosticStatus

from robot_impedance.io.bag import topic_counts
from robot_impedance.nodes.procs import NodeProcess, ros_isolation_env, write_params_file
from robot_impedance.model.resources import find_config
from robot_impedance.experiments.scenario import START_ORDER, _node_params, _Watcher, load_scenario
from rosutil import LATCHED_QOS, status_values

pytestmark = [pytest.mark.timeout(900), pytest.mark.long]

DURATION = 30.0
# topic -> (status topic of its publisher, counter key); None: the simulator's summary file.
PUBLISHERS = {
    'joint_states': None, 'sim/external_torque': None, 'ee_wrench': None,
    'joint_torque_command': ('controller/status', 'published:joint_torque_command'),
    'ee_pose': ('controller/status', 'published:ee_pose'),
    'external_torque': ('torque_observer/status', 'published:external_torque'),
    'external_wrench': ('torque_observer/status', 'published:external_wrench'),
    'contact': ('torque_observer/status', 'published:contact'),
    'scbf/nullspace_delta': ('scbf_supervisor/status', 'published:scbf/nullspace_delta'),
    'scbf/state': ('scbf_supervisor/status', 'published:scbf/state'),
    'head_pose': ('head_pose_publisher/status', 'published'),
}
TYPES = {'joint_states': 'sensor_msgs/msg/JointState', 'sim/external_torque': 'sensor_msgs/msg/JointState',
         'ee_wrench': 'geometry_msgs/msg/WrenchStamped', 'joint_torque_command': 'sensor_msgs/msg/JointState',
         'ee_pose': 'geometry_msgs/msg/PoseStamped', 'external_torque': 'sensor_msgs/msg/JointState',
         'external_wrench': 'geometry_msgs/msg/WrenchStamped', 'contact': 'std_msgs/msg/Bool',
         'scbf/nullspace_delta': 'geometry_msgs/msg/Vector3Stamped', 'scbf/state': 'sensor_msgs/msg/JointState',
         'head_pose': 'geometry_msgs/msg/PoseStamped'}


def _scenario(tmp_path):
    with open(find_config('scenarios', 'seed2_ns_qp')) as f:
        sc = yaml.safe_load(f)
    sc['name'] = 'full_graph_realtime'
    sc['mode'] = 'realtime'
    sc['nodes']['torque_observer'] = {'robot': 'panda'}
    sc['nodes']['impedance_controller'].pop('observer_timeout', None)   # the defaults of a real run
    sc['record'] = dict(TYPES)
    sc.pop('report', None)
    path = tmp_path / 'full_graph_realtime.yaml'
    path.write_text(yaml.safe_dump(sc))
    return path


def test_the_bag_holds_every_message_published_under_the_1khz_full_graph(tmp_path):
    sc = load_scenario(str(_scenario(tmp_path)))
    out = tmp_path / 'run'
    params = _node_params(sc, out, 'realtime', DURATION)
    env = ros_isolation_env()
    watcher = _Watcher(env)
    statuses = {}
    for topic in {v[0] for v in PUBLISHERS.values() if v}:
        watcher.node.create_subscription(DiagnosticStatus, topic,
                                         lambda m, t=topic: statuses.__setitem__(t, status_values(m)), LATCHED_QOS)
    procs = {}
    try:
        for exe in START_ORDER:
            if exe not in params:
                continue
            if exe == 'sim_bridge':
                deadline = time.monotonic() + 60.0
                while not watcher.connected(sc['record'], params):
                    assert time.monotonic() < deadline, 'the nodes did not connect'
                    watcher.spin(0.05)
                watcher.spin(0.5)
            pf = write_params_file(out / 'params' / f'{exe}.yaml', exe, params[exe])
            procs[exe] = NodeProcess(exe, params_file=pf, log_path=out / 'logs' / f'{exe}.log', env=env).start()
        sim = procs['sim_bridge']
        t0 = time.monotonic()
        while sim.poll() is None:
            for name, p in procs.items():
                assert name == 'sim_bridge' or p.poll() is None, f'{name} died:\n{p.log_text()}'
            assert time.monotonic() - t0 < 600, 'the run did not end'
            watcher.spin(0.2)
        assert sim.poll() == 0, sim.log_text()
        summary = json.loads(params['sim_bridge']['summary_file'] and
                             open(params['sim_bridge']['summary_file']).read())
        assert int(summary['periods']) == round(DURATION / 0.001)

        # The simulator has stopped: no more states, so no more answers. Wait until
        # every publisher's counters have stopped moving (two status periods alike).
        def snapshot():
            return {t: statuses.get(s, {}).get(k) for t, v in PUBLISHERS.items() if v for s, k in [v]}
        prev, stable = None, 0
        deadline = time.monotonic() + 60
        while stable < 3:
            assert time.monotonic() < deadline, f'the counters never settled: {snapshot()}'
            watcher.spin(0.6)
            cur = snapshot()
            stable = stable + 1 if cur == prev and None not in cur.values() else 0
            prev = cur
        published = {t: int(n) for t, n in prev.items()}
        published.update({t: int(summary[f'published:{t}']) for t, v in PUBLISHERS.items() if v is None})
    finally:
        codes = {}
        for exe in reversed(START_ORDER):     # the recorder last: it has heard everything
            if exe in procs:
                codes[exe] = procs[exe].stop(timeout=5.0)
        watcher.close()
    assert all(c == 0 for c in codes.values()), codes
    counts = topic_counts(str(out / 'bag'))
    bag = {t.lstrip('/'): n for t, n in counts.items()}
    print('published', published)
    print('late periods', summary.get('late'), 'safe periods', summary.get('safe_periods'))
    assert published['joint_states'] >= DURATION / 0.001
    assert published['joint_torque_command'] > 1000 and published['scbf/state'] > 1000
    missing = {t: (published[t], bag.get(t, 0)) for t in PUBLISHERS if bag.get(t, 0) != published[t]}
    assert not missing, f'published vs recorded: {missing}'

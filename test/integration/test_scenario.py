"""The scenario runner end to end: separate node processes in lockstep, a bag that
holds every published message, deterministic joint trajectories, and the same
numbers as the in-process loop."""
from __future__ import annotations

import json
import time

import numpy as np
import pytest

from robot_impedance.experiments import seed1
from robot_impedance.io.bag import topic_counts, topic_types
from robot_impedance.experiments.closed_loop import run_closed_loop
from robot_impedance.experiments.scenario import run

pytestmark = pytest.mark.timeout(600)

DURATION = 2.5  # s: the ball touches the arm at 1.67 s


@pytest.fixture(scope='module')
def two_runs(tmp_path_factory):
    base = tmp_path_factory.mktemp('scen')
    return [run('seed1_case3', out=base / f'run{i}', duration=DURATION, quiet=True) for i in range(2)]


def _check_complete(s) -> None:
    """The run ended cleanly and its bag holds every state the simulator published
    (one per period plus the first) and one answer of each node per state."""
    assert s['ok'], json.dumps(s, indent=1, default=str)
    assert s['lost_messages'] == {}
    bag = f"{s['out']}/bag"
    types = topic_types(bag)
    counts = topic_counts(bag)
    assert types['/joint_states'] == 'sensor_msgs/msg/JointState'
    assert types['/ee_pose'] == 'geometry_msgs/msg/PoseStamped'
    periods = int(s['sim_status']['periods'])
    assert periods == round(DURATION / 0.002)
    for topic in ('/joint_states', '/sim/external_torque', '/external_torque', '/joint_torque_command',
                  '/ee_pose'):
        assert counts[topic] >= periods + 1, (topic, counts)
    assert counts['/joint_states'] == counts['/sim/external_torque']


def test_runs_end_cleanly_and_record_every_message(two_runs):
    for s in two_runs:
        _check_complete(s)


def test_lockstep_is_deterministic_and_equals_the_inprocess_loop(two_runs):
    names = ('lwr4_a1', 'lwr4_a2', 'lwr4_a3', 'lwr4_a4', 'lwr4_a5', 'lwr4_a6', 'lwr4_a7')
    a, b = (seed1.ros_trace(f"{s['out']}/bag", names) for s in two_runs)
    assert np.array_equal(a['stamp_ns'], b['stamp_ns'])
    assert np.array_equal(a['q'], b['q']), 'two lockstep runs differ'
    sc = seed1._scenario('seed1_case3')
    p = seed1.controller_params(sc)
    tr = run_closed_loop(seed1._scene(sc), p['law'], p, observer_gain=8.0, duration=DURATION)
    cmp = seed1.compare(a, tr)
    assert cmp['states_compared'] == len(tr.t)
    assert cmp['max_joint_difference_rad'] < 1e-9, cmp
    # The run did something: the ball pushed the arm.
    assert np.abs(tr.q[-1] - tr.q[0]).max() > 1e-4
    assert np.linalg.norm(tr.tau_ext, axis=1).max() > 0.1


def test_composed_nodes_give_the_same_trajectory_as_separate_processes(two_runs, tmp_path_factory):
    """run_scenario --compose: simulator, observer and controller in one process (the
    recorder in its own): the same lockstep trajectory, bit for bit, and a full bag."""
    s = run('seed1_case3', out=tmp_path_factory.mktemp('scen') / 'composed', duration=DURATION, quiet=True,
            compose=True)
    assert s['composed'] == ['torque_observer', 'impedance_controller', 'sim_bridge']
    assert set(s['exit_codes']) == {'compose', 'recorder'}
    _check_complete(s)
    names = ('lwr4_a1', 'lwr4_a2', 'lwr4_a3', 'lwr4_a4', 'lwr4_a5', 'lwr4_a6', 'lwr4_a7')
    a, c = (seed1.ros_trace(f"{x['out']}/bag", names) for x in (two_runs[0], s))
    assert np.array_equal(a['stamp_ns'], c['stamp_ns'])
    assert np.array_equal(a['q'], c['q']), 'the composed run differs from separate processes'


def test_the_simulator_waits_until_the_recorder_and_the_publishers_have_matched(tmp_path):
    """The runner starts the simulator only once, on each recorded topic, the
    recorder's subscription has matched every publisher the scenario runs and each
    publisher has matched every subscription it can: a subscription in the graph is
    not yet one that receives (what is sent before the match is lost). Here the
    recorder is subscribed on /external_torque before the observer, its only
    publisher, exists: not connected until the observer runs and both sides match.
    A subscription that can never match (incompatible QoS) is not waited for."""
    from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
    from sensor_msgs.msg import JointState

    from robot_impedance.nodes.procs import NodeProcess, ros_isolation_env
    from robot_impedance.experiments.scenario import _Watcher

    record = {'external_torque': 'sensor_msgs/msg/JointState'}
    params = {'recorder': {}, 'torque_observer': {'robot': 'lwr4'}, 'sim_bridge': {}}
    env = ros_isolation_env()
    watcher = _Watcher(env)
    never = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.TRANSIENT_LOCAL)
    watcher.node.create_subscription(JointState, 'external_torque', lambda m: None, never)
    recorder = NodeProcess('recorder', params={'topics': ['/external_torque:sensor_msgs/msg/JointState'],
                                               'output': str(tmp_path / 'bag'), 'status_period': 0.1},
                           log_path=tmp_path / 'recorder.log', env=env)
    observer = NodeProcess('torque_observer', params={'robot': 'lwr4', 'status_period': 0.1},
                           log_path=tmp_path / 'observer.log', env=env)

    def spin_until(pred, what):
        deadline = time.monotonic() + 60.0
        while not pred():
            assert time.monotonic() < deadline, f'{what}; waiting for {watcher.waiting}'
            watcher.spin(0.05)

    try:
        recorder.start()
        spin_until(lambda: watcher.recorder_status.get('matched') == {'/external_torque': 0}
                   and any(i.node_name == 'recorder' for i in watcher.node.get_subscriptions_info_by_topic(
                       '/external_torque')), 'the recorder did not subscribe')
        # Subscribed (in the graph), reporting, but nothing matched: no start.
        assert not watcher.connected(record, params)
        assert 'matched 0 of 1 publishers' in watcher.waiting
        observer.start()
        spin_until(lambda: watcher.connected(record, params), 'never connected')
        assert watcher.recorder_status['matched'] == {'/external_torque': 1}
        # the recorder's subscription; the one asking transient-local never matches
        assert int(watcher.node_status['torque_observer']['matched:external_torque']) == 1
        assert watcher.node.count_subscribers('external_torque') == 2
    finally:
        observer.stop(timeout=5.0)
        recorder.stop(timeout=5.0)
        watcher.close()


def test_a_bag_that_misses_published_messages_fails_the_run(tmp_path):
    """A recorder that cannot keep up (here made so: a queue of one message, emptied
    every 0.1 s, against 500 states a second) loses messages; the run says which and how
    many, against the simulator's own counts, and is not ok."""
    import yaml
    from robot_impedance.experiments.scenario import scenario_path
    sc = yaml.safe_load(scenario_path('gravity_lwr4').read_text())
    sc['nodes']['recorder'] = {'qos_depth': 1, 'batch_period': 0.1}
    path = tmp_path / 'starved_recorder.yaml'
    path.write_text(yaml.safe_dump(sc))
    s = run(str(path), out=tmp_path / 'run', duration=1.0, quiet=True, report=False)
    assert all(c == 0 for c in s['exit_codes'].values()), s['exit_codes']
    assert not s['ok']
    published = int(s['sim_status']['published:joint_states'])
    recorded = topic_counts(tmp_path / 'run' / 'bag')['/joint_states']
    assert published == 501 and recorded < published
    counts = topic_counts(tmp_path / 'run' / 'bag')
    assert s['lost_messages']['joint_states'] == published - recorded
    # the controller's answers too, against its last status (a lower bound of its count)
    assert 0 < s['lost_messages']['joint_torque_command'] <= published - counts['/joint_torque_command']
    assert set(s['lost_messages']) <= {t.lstrip('/') for t in sc['record']}


def test_a_run_without_recording_has_no_recorder_and_no_bag(tmp_path):
    s = run('gravity_lwr4', out=tmp_path / 'norec', duration=0.2, quiet=True, record=False, compose=True)
    assert s['ok'], json.dumps(s, indent=1, default=str)
    assert set(s['exit_codes']) == {'compose'}
    assert not (tmp_path / 'norec' / 'bag').exists()
    assert int(s['sim_status']['periods']) == 100 and s['sim_status']['safe_periods'] == '0'


def test_composed_seed2_graph_answers_every_state_with_the_supervisors_delta(tmp_path):
    """The five nodes of seed 2 in one process (supervisor, observer, head publisher,
    controller, simulator): the controller waits for the supervisor's delta of each
    state; none is answered on a fallback or the safe torque."""
    s = run('seed2_ns_qp', out=tmp_path / 's2', duration=0.3, quiet=True, compose=True, record=False)
    assert s['ok'], json.dumps(s, indent=1, default=str)
    assert 'scbf_supervisor' in s['composed'] and 'head_pose_publisher' in s['composed']
    st = s['sim_status']
    assert int(st['periods']) == 300 and st['safe_periods'] == '0' and st['stale_commands'] == '0', st
    log = (tmp_path / 's2' / 'logs' / 'compose.log').read_text()
    assert 'supervisor silent' not in log and 'observer silent' not in log, log[-2000:]


def test_report_in_simulated_time_contact_at_the_scenes_time(two_runs):
    """The run's report (kind seed1): its plots' time axis is simulated time, so the
    contact starts where the scene has it (the in-process loop's first τ_ext ≠ 0),
    within one control period; no figure without data (no drift plot of an
    effort-only topic); a headline with the seed-1 metrics and passing checks."""
    from robot_impedance.experiments import report as R
    s = two_runs[0]
    rep = s['report']
    assert rep['kind'] == 'seed1' and rep['ok'], rep
    tr, _ = seed1.run_inprocess('III', duration=DURATION)
    c0, _ = seed1.contact_interval(tr)
    head = rep['headline']
    assert abs(head['contact_interval_s'][0] - c0) <= 0.002
    for key in ('task_error_peak_mm', 'task_error_rms_mm', 'residual_vs_true_tau_ext_max_Nm'):
        assert head[key] is not None and head[key] > 0
    assert head['messages_refused'] == 0
    # the figure as the report draws it: the first non-zero true τ_ext on its x axis
    series = R.load_joint_states(f"{s['out']}/bag", ['/sim/external_torque'], robot='lwr4')['/sim/external_torque']
    fig = R.joint_grid_figure(series)
    assert [a.get_title() for a in fig.axes[:len(fig.axes) // 7]] == ['effort']   # the only field with data
    first = []
    for ax in fig.axes:
        (line,) = ax.get_lines()
        x, y = line.get_xdata(), line.get_ydata()
        nz = np.flatnonzero(np.abs(y) > 0)
        if nz.size:
            first.append(x[nz[0]])
    assert abs(min(first) - c0) <= 0.002
    names = {p.rsplit('/', 1)[-1] for p in rep['figures']}
    assert 'sim_external_torque_joints.png' in names and 'sim_external_torque_drift.png' not in names
    assert 'task_observer_external_torque_joints.png' not in names   # Case III: nothing published there
    from pathlib import Path
    written = sorted(p.name for p in Path(rep['metrics_md']).parent.glob('*.png'))
    assert written == sorted(names)   # no other PNG in the folder
    for p in rep['figures']:
        assert Path(p).stat().st_size > 10_000
    md = open(rep['metrics_md']).read()
    assert 'receive rate [Hz, wall clock]' in md and '| `/joint_states` | sensor_msgs/msg/JointState | ' in md
    m = json.load(open(rep['metrics_json']))
    assert m['topics']['/joint_states']['rate_hz'] == pytest.approx(500.0, rel=1e-6)
    assert m['bag']['duration_s'] == pytest.approx(DURATION, abs=1e-9)


def test_an_unknown_report_kind_is_an_error_naming_the_known_ones(tmp_path):
    import subprocess
    import sys

    from robot_impedance.nodes.procs import ros_isolation_env
    from robot_impedance.experiments.scenario import load_scenario
    bad = tmp_path / 'bad.yaml'
    bad.write_text('nodes:\n  sim_bridge: {scene: panda_gravity}\nreport: nonsense\n')
    with pytest.raises(ValueError, match="unknown report kind 'nonsense'; known: comanip, joint_hold, seed1, seed2"):
        load_scenario(str(bad))
    done = subprocess.run([sys.executable, '-m', 'robot_impedance.experiments.scenario', str(bad),
                           '--out', str(tmp_path / 'o')],
                          capture_output=True, text=True, timeout=120, env=ros_isolation_env())
    assert done.returncode == 2 and 'unknown report kind' in done.stderr and 'seed1' in done.stderr
    assert not (tmp_path / 'o').exists()
    for name in ('seed1_case1', 'seed2_ns_qp', 'gravity_panda', 'comanip_dci_variable'):
        assert load_scenario(name).get('report')   # every scenario's kind is known

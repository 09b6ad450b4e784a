"""Isolated by default: a run claims a free ROS domain, and every reader of a bag
for a metric refuses another robot's joint states, so a foreign graph (another
robot's joint_states on domain 0 and on the domain the environment names) never
turns into a number."""
from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from robot_impedance.io import bag
from robot_impedance.experiments import report
from robot_impedance.nodes.procs import ros_isolation_env

from rosutil import FOREIGN, PANDA, ForeignRobot

pytestmark = pytest.mark.timeout(600)


def _run_cli(out: Path, env_domain: int) -> dict:
    """run_scenario gravity_panda as a user runs it, with ROS_DOMAIN_ID set to the
    domain the old rule (the environment's) would have used."""
    env = ros_isolation_env(env_domain)
    done = subprocess.run([sys.executable, '-m', 'robot_impedance.experiments.scenario', 'gravity_panda',
                           '--duration', '0.4',
                           '--out', str(out)], env=env, capture_output=True, text=True, timeout=400)
    assert done.returncode == 0, done.stdout[-3000:] + done.stderr[-3000:]
    assert 'ROS domain' in done.stdout
    return json.loads((out / 'summary.json').read_text())


@pytest.mark.long
def test_a_foreign_graph_on_domain_0_and_the_environments_domain_changes_no_number(tmp_path):
    old_rule = int(os.environ['ROS_DOMAIN_ID'])     # the test run's: what the runner used to join
    clean = _run_cli(tmp_path / 'clean', old_rule)
    with ForeignRobot(0) as f0, ForeignRobot(old_rule) as f1:
        noisy = _run_cli(tmp_path / 'noisy', old_rule)
        assert f0.sent > 50 and f1.sent > 50
    assert noisy['domain_id'] not in (0, old_rule)
    a, b = (json.loads(Path(s['report']['metrics_json']).read_text()) for s in (clean, noisy))
    assert a['headline'] == b['headline']
    assert a['joint_states'] == b['joint_states']
    assert sum(t['refused'] for t in b['topics'].values()) == 0
    qa = bag.read_joint_states(tmp_path / 'clean' / 'bag', '/joint_states', PANDA)
    qb = bag.read_joint_states(tmp_path / 'noisy' / 'bag', '/joint_states', PANDA)
    np.testing.assert_array_equal(qa.position, qb.position)


def _write(path: Path, foreign_every: int | None) -> None:
    from rclpy.serialization import serialize_message
    from sensor_msgs.msg import JointState
    with bag.BagWriter(path) as w:
        w.add_topic('/joint_states', 'sensor_msgs/msg/JointState')
        w.add_topic('/joint_torque_command', 'sensor_msgs/msg/JointState')
        for k in range(300):
            m = JointState(name=PANDA, position=list(0.01 * k + np.arange(7.0)), velocity=[0.1] * 7,
                           effort=list(np.sin(k / 30) * np.arange(7.0)))
            m.header.stamp.nanosec = k * 1_000_000
            w.write('/joint_states', serialize_message(m), 10 ** 9 + 2 * k * 1_000_000)
            w.write('/joint_torque_command', serialize_message(JointState(header=m.header, name=PANDA,
                                                                          effort=m.effort)), 10 ** 9 + 2 * k * 10 ** 6)
            if foreign_every and k % foreign_every == 0:
                f = JointState(name=FOREIGN, position=[9.0] * 6, velocity=[9.0] * 6, effort=[99.0] * 6)
                f.header.stamp.sec = 77
                for t in ('/joint_states', '/joint_torque_command'):
                    w.write(t, serialize_message(f), 10 ** 9 + 2 * k * 10 ** 6 + 1)


def test_the_report_refuses_another_robots_messages_and_counts_them(tmp_path):
    """A bag holding another robot's joint states beside ours: the report's numbers
    (headline, per-joint metrics, rates, durations) equal the clean bag's; the
    foreign messages are counted per topic and in the headline."""
    _write(tmp_path / 'clean', None)
    _write(tmp_path / 'mixed', 3)
    a = report.write_report(tmp_path / 'clean', tmp_path / 'ra', kind='joint_hold').metrics
    b = report.write_report(tmp_path / 'mixed', tmp_path / 'rb', kind='joint_hold').metrics
    for t in ('/joint_states', '/joint_torque_command'):
        assert b['topics'][t]['refused'] == 100
        assert b['joint_states'][t]['refused'] == 100
        for key in ('duration_s', 'rate_hz'):
            assert b['topics'][t][key] == a['topics'][t][key]
        bj = dict(b['joint_states'][t])
        bj.pop('refused')
        aj = dict(a['joint_states'][t])
        aj.pop('refused')
        assert aj == bj
    assert b['headline']['messages_refused'] == 200
    head_a, head_b = dict(a['headline']), dict(b['headline'])
    head_a.pop('messages_refused'), head_b.pop('messages_refused')
    assert head_a == head_b
    assert b['bag']['duration_s'] == a['bag']['duration_s'] == pytest.approx(0.299)
    assert '| messages refused (not the robot\'s joint names) | 200 |' in (tmp_path / 'rb' / 'metrics.md').read_text()
    # told the robot, the report refuses the same; the lwr4's names would refuse everything
    c = report.write_report(tmp_path / 'mixed', tmp_path / 'rc', robot='panda').metrics
    assert c['joint_states'] == b['joint_states']
    assert report.write_report(tmp_path / 'mixed', tmp_path / 'rd', robot='lwr4').metrics['topics'][
        '/joint_states']['refused'] == 400

"""The main job's pipeline (robot_impedance.experiments.main_job, `bash tools/run_main.sh`):
each paper's headline experiment through ROS, each on a domain it claims, at the
same time, and a summary page with the claims table and the figures beside it.
Shortened runs here, with another robot's graph on domain 0 and on the environment's
domain: the ROS runs must still equal the in-process loop bit for bit."""
from __future__ import annotations

import json
import os
import re
import subprocess
import sys

import pytest

from robot_impedance.experiments import main_job  # noqa: F401  (the module under test, run as a command)
from robot_impedance.nodes.procs import ros_isolation_env

from rosutil import ForeignRobot

pytestmark = pytest.mark.timeout(2400)


@pytest.mark.long
def test_the_main_job_writes_the_claims_table(tmp_path):
    out = tmp_path / 'main'
    # As a user runs it (`bash tools/run_main.sh` runs this module), in a shell whose
    # ROS_DOMAIN_ID is the one a run used to join, beside another robot's graph there
    # and on domain 0.
    old_rule = int(os.environ['ROS_DOMAIN_ID'])
    with ForeignRobot(0) as f0, ForeignRobot(old_rule) as f1:
        done = subprocess.run([sys.executable, '-m', 'robot_impedance.experiments.main_job', '--out', str(out),
                               '--duration', '2.0'], env=ros_isolation_env(old_rule), capture_output=True, text=True,
                              timeout=2400)
        assert f0.sent > 50 and f1.sent > 50
    assert done.returncode == 0, done.stdout[-3000:] + done.stderr[-3000:]
    lines = done.stdout.splitlines()
    s = json.loads((out / 'summary.json').read_text())
    assert sum(line.startswith('ROS domain ') for line in lines) == 2, lines
    assert len(set(s['domains'].values())) == 2 and not set(s['domains'].values()) & {0, old_rule}
    assert any(line.startswith('[1/2] seed1') for line in lines) and any(line.startswith('[2/2] seed2')
                                                                         for line in lines)
    assert [p['experiment'] for p in s['experiments']] == ['seed1', 'seed2']
    assert not any(p['error'] for p in s['experiments']), [p['error'] for p in s['experiments']]
    md = (out / 'summary.md').read_text()
    assert md.count('| paper | claim | in the paper | ours | verdict | reading |') == 2
    # the paper's figures and numbers beside ours
    assert 'Figs. 2, 3' in md and '0.25 m' in md and '0.37 s' in md
    rows = [r for p in s['experiments'] for r in p['claims']]
    assert len(rows) >= 12
    assert {r['verdict'] for r in rows} <= {'reproduced', 'not reproduced', 'not measured', 'compared'}
    # the ROS runs ran and matched the in-process loop
    ros_rows = [r for r in rows if r['paper'] == '(ours)']
    assert ros_rows and all(r['verdict'] == 'reproduced' for r in ros_rows), ros_rows
    # every figure linked is beside the page, and is a PNG
    figs = re.findall(r'!\[[^\]]*\]\(([^)]+\.png)\)', md)
    assert figs and all((out / f).read_bytes()[:4] == b'\x89PNG' for f in figs)
    assert any(f.startswith('seed1_') for f in figs) and any(f.startswith('seed2_') for f in figs)
    assert json.loads((out / 'summary.json').read_text())['domain_id'] == s['domain_id']
    for name in ('seed1', 'seed2'):
        assert 'Claims' in (out / name / 'report.md').read_text()

"""The package as a ROS user gets it: a valid ament_python package.xml, colcon
sees it as ros.ament_python, ``colcon build`` installs every executable into
lib/robot_impedance and each one starts; the parameter files load."""
from __future__ import annotations

import os
import re
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
import yaml

from robot_impedance.procs import EXECUTABLES, REPO_ROOT, NodeProcess

COLCON = shutil.which('colcon') or str(Path(sys.executable).with_name('colcon'))


def test_package_xml_is_valid_format_3():
    from catkin_pkg.package import parse_package
    pkg = parse_package(str(REPO_ROOT / 'package.xml'))
    pkg.validate()
    assert pkg.name == 'robot_impedance' and pkg.package_format == 3
    assert [e.content for e in pkg.exports if e.tagname == 'build_type'] == ['ament_python']


def test_console_scripts_match_the_executables_table():
    text = (REPO_ROOT / 'setup.py').read_text()
    scripts = dict(re.findall(r"'(\w+) = ([\w.]+):main'", text))
    assert scripts == EXECUTABLES


@pytest.fixture(scope='module')
def colcon_ws(tmp_path_factory):
    ws = tmp_path_factory.mktemp('ws')
    (ws / 'src').mkdir()
    # A copy of the package as a user's checkout would be (no venv, no outputs).
    shutil.copytree(REPO_ROOT, ws / 'src' / 'robot_impedance',
                    ignore=shutil.ignore_patterns('.venv', '.git', 'out', 'build', 'install', 'log', '__pycache__'))
    res = subprocess.run([COLCON, 'build', '--event-handlers', 'console_direct-'], cwd=ws,
                         capture_output=True, text=True)
    assert res.returncode == 0, res.stdout + res.stderr
    return ws


@pytest.mark.timeout(300)
def test_colcon_lists_and_builds_the_package(colcon_ws):
    out = subprocess.run([COLCON, 'list'], cwd=colcon_ws, capture_output=True, text=True, check=True).stdout
    assert re.search(r'^robot_impedance\s+\S+\s+\(ros\.ament_python\)$', out, re.M), out
    lib = colcon_ws / 'install' / 'robot_impedance' / 'lib' / 'robot_impedance'
    for exe in EXECUTABLES:
        assert os.access(lib / exe, os.X_OK), f'{exe} not installed in {lib}'
    share = colcon_ws / 'install' / 'robot_impedance' / 'share'
    assert (share / 'ament_index' / 'resource_index' / 'packages' / 'robot_impedance').exists()
    assert (share / 'robot_impedance' / 'package.xml').exists()
    assert list((share / 'robot_impedance' / 'config' / 'scenes').glob('*.yaml'))


@pytest.mark.timeout(300)
def test_installed_nodes_start(colcon_ws, tmp_path):
    """Each installed node starts from the install space (outside the checkout), as
    after ``source install/setup.bash``, and stops cleanly on SIGINT."""
    install = colcon_ws / 'install'
    env = dict(os.environ)
    site = next(install.glob('robot_impedance/lib/python3*/site-packages'))
    env['PYTHONPATH'] = str(site)  # not the checkout: the installed copy
    env['AMENT_PREFIX_PATH'] = str(install / 'robot_impedance')
    lib = install / 'robot_impedance' / 'lib' / 'robot_impedance'
    nodes = {'sim_bridge': ['-p', 'scene:=lwr4_gravity'], 'impedance_controller': ['-p', 'robot:=lwr4'],
             'torque_observer': ['-p', 'robot:=lwr4'],
             'scbf_supervisor': ['-p', 'robot:=panda'],
             'head_pose_publisher': ['-p', 'trajectory:=seed2_elbow'],
             'recorder': ['-p', 'topics:=[joint_states:sensor_msgs/msg/JointState]',
                          '-p', f'output:={tmp_path / "bag"}']}
    from rosutil import client
    with client('package_probe') as c:
        for exe, args in nodes.items():
            p = subprocess.Popen([str(lib / exe), '--ros-args', *args], env=env, cwd=tmp_path,
                                 stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
            # Started = its node is in the graph (imports can take seconds on a busy machine).
            up = c.spin_until(lambda: exe in c.node.get_node_names() or p.poll() is not None, 60)
            assert up and p.poll() is None, f'{exe} did not start: {p.stdout.read() if p.poll() is not None else ""}'
            p.send_signal(signal.SIGINT)
            out, _ = p.communicate(timeout=30)
            assert p.returncode == 0, f'{exe} exit code {p.returncode}: {out}'
    for exe in ('report', 'run_scenario', 'benchmark', 'comanip'):
        res = subprocess.run([str(lib / exe), '--help'], env=env, capture_output=True, text=True, timeout=60)
        assert res.returncode == 0 and 'usage' in res.stdout.lower(), res.stdout + res.stderr


@pytest.mark.timeout(60)
@pytest.mark.parametrize('stem', sorted(p.stem for p in (REPO_ROOT / 'config' / 'nodes').glob('*.yaml')))
def test_parameter_files_load(stem, tmp_path):
    """Each config/nodes/*.yaml loads with --params-file and its values are in force."""
    from rosutil import client
    path = REPO_ROOT / 'config' / 'nodes' / f'{stem}.yaml'
    data = yaml.safe_load(path.read_text())
    (node,) = data
    values = data[node]['ros__parameters']
    overrides = {'sim_bridge': {'scene': 'lwr4_gravity'}, 'head_pose_publisher': {}}.get(node, {'robot': 'lwr4'})
    p = NodeProcess(node, params_file=path, params=overrides, log_path=tmp_path / 'log')
    with client() as c:
        p.start()
        try:
            names = [k for k in values if k not in overrides]
            got = c.get_params(node, names, timeout=30)
            for k in names:
                want = values[k]
                assert (list(got[k]) if isinstance(want, list) else got[k]) == want, k
        finally:
            p.stop()

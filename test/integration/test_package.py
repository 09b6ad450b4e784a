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

from robot_impedance.nodes.procs import EXECUTABLES, REPO_ROOT, NodeProcess, wait_for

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
    # As the README says, once per build: the installed copy's kernels compiled (1-3 min),
    # so that no node's start below waits for it.
    install = ws / 'install'
    env = dict(os.environ, PYTHONPATH=str(next(install.glob('robot_impedance/lib/python3*/site-packages'))),
               AMENT_PREFIX_PATH=str(install / 'robot_impedance'))
    res = subprocess.run([str(install / 'robot_impedance' / 'lib' / 'robot_impedance' / 'compile_kernels'), '-q'],
                         cwd=ws, env=env, capture_output=True, text=True, timeout=900)
    assert res.returncode == 0, res.stdout + res.stderr
    return ws


@pytest.mark.timeout(1200)   # with the fixture: colcon build and the kernels' compilation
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
    # The controller's file with robot:=panda, as sim.launch.py loads it by default: the
    # Panda's per-robot values (config/robots/panda.yaml) are in force, none of the LWR4's.
    robot = 'panda' if stem == 'impedance_controller' else 'lwr4'
    overrides = {'sim_bridge': {'scene': 'lwr4_gravity'}, 'head_pose_publisher': {}}.get(node, {'robot': robot})
    per_robot = dict(yaml.safe_load((REPO_ROOT / 'config' / 'robots' / f'{robot}.yaml').read_text()).get(node) or {})
    p = NodeProcess(node, params_file=path, params=overrides, log_path=tmp_path / 'log')
    with client() as c:
        p.start()
        try:
            names = [k for k in values if k not in overrides]
            want_all = {**per_robot, **{k: values[k] for k in names}}
            got = c.get_params(node, list(want_all), timeout=30)
            for k, want in want_all.items():
                assert (list(got[k]) if isinstance(want, list) else got[k]) == want, k
        finally:
            p.stop()


@pytest.mark.long
@pytest.mark.timeout(1200)   # alone, with the fixture (see above)
def test_the_readme_hand_session(colcon_ws, tmp_path):
    """The README's session by hand, from the install space: ``sim_bridge`` with
    config/nodes/sim_bridge.yaml and ``impedance_controller -p robot:=panda`` as two
    processes, 15 s of simulated time with a change of ``x_d`` and a switch of ``law``
    through the parameter services (the pose held from 3 s to 10 s) and both services
    called (then 5 s more); SIGINT ends each with 0 within 1 s and neither logged an ERROR."""
    import numpy as np
    from geometry_msgs.msg import PoseStamped
    from rosgraph_msgs.msg import Clock
    from sensor_msgs.msg import JointState
    from std_srvs.srv import Trigger

    from rclpy.qos import QoSProfile, ReliabilityPolicy

    from rosutil import client
    install = colcon_ws / 'install'
    env = dict(os.environ)
    env['PYTHONPATH'] = str(next(install.glob('robot_impedance/lib/python3*/site-packages')))
    env['AMENT_PREFIX_PATH'] = str(install / 'robot_impedance')
    env['PYTHONUNBUFFERED'] = '1'
    lib = install / 'robot_impedance' / 'lib' / 'robot_impedance'
    share = install / 'robot_impedance' / 'share' / 'robot_impedance'
    cmds = {'sim_bridge': [str(lib / 'sim_bridge'), '--ros-args', '--params-file',
                           str(share / 'config' / 'nodes' / 'sim_bridge.yaml')],
            'impedance_controller': [str(lib / 'impedance_controller'), '--ros-args', '-p', 'robot:=panda']}
    logs = {exe: open(tmp_path / f'{exe}.log', 'w') for exe in cmds}
    procs = {}
    sim_t = [0.0]
    last = {}

    def text():
        return {exe: (tmp_path / f'{exe}.log').read_text() for exe in cmds}

    with client('hand_session') as c:
        c.node.create_subscription(Clock, '/clock', lambda m: sim_t.__setitem__(
            0, m.clock.sec + 1e-9 * m.clock.nanosec), 10)
        # Depth 1: the newest pose and state, never a backlog of the 1 kHz topics.
        newest = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE)
        c.node.create_subscription(PoseStamped, 'ee_pose', lambda m: last.__setitem__('pose', m), newest)
        c.node.create_subscription(JointState, 'joint_states', lambda m: last.__setitem__('state', m), newest)
        try:
            for exe, cmd in cmds.items():
                procs[exe] = subprocess.Popen(cmd, env=env, cwd=tmp_path, stdout=logs[exe], stderr=subprocess.STDOUT)
                if exe == 'sim_bridge':   # alone, it says what it waits for
                    assert wait_for(lambda: 'waiting for a controller on joint_torque_command' in text()[exe]
                                    or procs[exe].poll() is not None, 120), text()
            assert c.spin_until(lambda: sim_t[0] > 3.0 or any(p.poll() is not None for p in procs.values()), 180), \
                text()
            assert all(p.poll() is None for p in procs.values()), text()
            # x_d changed (through the parameter service, read back), then the law switched
            # to the Panda's seed-2 law, which holds the tool pose of its first state.
            c.spin_for(0.2)
            p = last['pose'].pose.position
            x_d = [p.x, p.y, p.z - 0.03]
            res = c.set_params('impedance_controller', {'x_d': x_d})
            assert all(r.successful for r in res), [r.reason for r in res]
            assert list(c.get_params('impedance_controller', ['x_d'])['x_d']) == x_d
            res = c.set_params('impedance_controller', {'law': 'cartesian_nullspace_compliance'})
            assert all(r.successful for r in res), [r.reason for r in res]
            assert c.spin_until(lambda: sim_t[0] > 10.0, 120), text()
            c.spin_for(0.2)
            held = last['pose'].pose.position
            np.testing.assert_allclose([held.x, held.y, held.z], [p.x, p.y, p.z], atol=5e-3)
            assert c.call(Trigger, '/impedance_controller/clear_faults', Trigger.Request()).success
            assert c.call(Trigger, '/sim_bridge/reset', Trigger.Request()).success
            # The graph runs on after the reset (its state stamped on, never back): 5 s more.
            assert c.spin_until(lambda: sim_t[0] >= 15.0 or any(p.poll() is not None for p in procs.values()), 240)
            assert all(p.poll() is None for p in procs.values()), text()
            for proc in procs.values():
                proc.send_signal(signal.SIGINT)
            t0 = time.monotonic()
            codes = {exe: proc.wait(timeout=5) for exe, proc in procs.items()}
            elapsed = time.monotonic() - t0
        finally:
            for proc in procs.values():
                if proc.poll() is None:
                    proc.kill()
                    proc.wait()
            for f in logs.values():
                f.close()
    assert codes == {'sim_bridge': 0, 'impedance_controller': 0}, text()
    from rosutil import exit_limit
    assert elapsed < exit_limit(), f'{elapsed:.2f} s to stop (limit {exit_limit():.2f} s)'
    for exe, log in text().items():
        assert '[ERROR]' not in log and '[FATAL]' not in log, f'{exe}:\n{log}'


def test_env_sh_puts_the_venv_where_ros2_looks():
    """``source tools/env.sh``: the venv's python first on PATH and the venv on
    AMENT_PREFIX_PATH, where ros2cli (``ros2 interface show``) finds the interfaces of
    the pip-installed ROS packages through the ament index."""
    venv = Path(sys.executable).parent.parent
    script = ('unset AMENT_PREFIX_PATH; source tools/env.sh; command -v python; '
              'python -c "from ament_index_python.packages import get_package_share_directory as g, '
              "get_resource as r; print(g('sensor_msgs')); print(r('rosidl_interfaces', 'sensor_msgs')[0])\"")
    env = dict(os.environ, ROBOT_IMPEDANCE_VENV=str(venv))
    res = subprocess.run(['bash', '-c', script], cwd=REPO_ROOT, env=env, capture_output=True, text=True, timeout=60)
    assert res.returncode == 0, res.stdout + res.stderr
    lines = res.stdout.splitlines()
    assert Path(lines[0]).parent == venv / 'bin'
    share = Path(lines[1])
    assert 'msg/JointState.msg' in res.stdout and (share / 'msg' / 'JointState.msg').exists()

"""The launch files (launch/*.launch.py): each declares robot, mode and use_sim_time and
starts the nodes it names with the package's parameter files. Where ``launch_ros``
does not import (it is not on the package registries; a ROS 2 install has it) the
LaunchDescription tests are skipped with the reason; what the files read from the
package (robot_impedance.nodes.launch_util) is tested everywhere."""
from __future__ import annotations

import importlib.util

import pytest
import yaml

from robot_impedance.nodes.launch_util import node_params_files, scenario_node_params
from robot_impedance.nodes.procs import REPO_ROOT

LAUNCH = {
    'sim.launch.py': ['sim_bridge', 'impedance_controller'],
    'seed1.launch.py': ['sim_bridge', 'impedance_controller', 'torque_observer'],
    'seed2.launch.py': ['sim_bridge', 'impedance_controller', 'head_pose_publisher', 'scbf_supervisor'],
}


def test_launch_files_are_installed_by_setup_py():
    assert sorted(p.name for p in (REPO_ROOT / 'launch').glob('*.launch.py')) == sorted(LAUNCH)
    assert "('share/' + PACKAGE + '/launch', glob('launch/*.launch.py'))" in (REPO_ROOT / 'setup.py').read_text()


def test_the_parameters_the_launch_files_read():
    for exe in {e for nodes in LAUNCH.values() for e in nodes}:
        for f in node_params_files(exe):
            assert list(yaml.safe_load(open(f))) == [exe]
    assert node_params_files('sim_bridge') and node_params_files('impedance_controller')
    p = scenario_node_params('seed2_ns_qp', 'sim_bridge')
    assert p['scene'] == 'panda_seed2' and 'duration' not in p   # a session by hand runs until stopped
    assert scenario_node_params('seed2_ns_qp', 'impedance_controller')['nullspace'] == 'scbf'
    assert scenario_node_params('seed1_case3', 'impedance_controller')['law'] == 'momentum_observer'


def test_no_parameter_file_sets_a_per_robot_value():
    """config/nodes/*.yaml (loaded by every launch file whatever robot:= says) sets none of
    the values config/robots/<robot>.yaml gives per robot: a Panda launched with them gets
    the Panda's q_d, gains and workspace, never another robot's."""
    per_robot = {}
    for f in (REPO_ROOT / 'config' / 'robots').glob('*.yaml'):
        for node, values in yaml.safe_load(f.read_text()).items():
            per_robot.setdefault(node, set()).update(values or {})
    assert per_robot.get('impedance_controller')
    for f in (REPO_ROOT / 'config' / 'nodes').glob('*.yaml'):
        for node, body in yaml.safe_load(f.read_text()).items():
            clash = set(body.get('ros__parameters') or {}) & per_robot.get(node, set())
            assert not clash, f'{f.name} sets per-robot values {sorted(clash)}'


def _launch_ros_missing() -> str:
    for mod in ('launch', 'launch_ros'):
        if importlib.util.find_spec(mod) is None:
            return f'{mod} does not import here (not on the package registries; part of a ROS 2 install)'
    return ''


@pytest.mark.skipif(bool(_launch_ros_missing()), reason=_launch_ros_missing() or 'n/a')
@pytest.mark.parametrize('name', sorted(LAUNCH))
def test_launch_description(name):
    from launch.actions import DeclareLaunchArgument
    from launch.launch_description_sources import get_launch_description_from_python_launch_file
    from launch_ros.actions import Node

    ld = get_launch_description_from_python_launch_file(str(REPO_ROOT / 'launch' / name))
    args = {a.name: a for a in ld.entities if isinstance(a, DeclareLaunchArgument)}
    assert {'robot', 'mode', 'use_sim_time'} <= set(args)
    nodes = [e for e in ld.entities if isinstance(e, Node)]
    assert [n.node_executable for n in nodes] == LAUNCH[name]
    assert all(n.node_package == 'robot_impedance' for n in nodes)

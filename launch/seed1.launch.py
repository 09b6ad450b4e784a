"""Seed 1's elastic-ball scene on the LWR4 with the impedance controller and the
torque observer (Case III, law momentum_observer, unless ``law:=...``):

    ros2 launch robot_impedance seed1.launch.py [law:=nullspace_impedance|task_observer] [mode:=realtime]

The nodes' parameters are config/nodes/*.yaml with scenario seed1_case3's on top."""
from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument
from launch.substitutions import LaunchConfiguration
from launch_ros.actions import Node

from robot_impedance.nodes.launch_util import node_params_files, scenario_node_params

SCENARIO = 'seed1_case3'


def _node(exe, robot, sim_time, **extra):
    return Node(package='robot_impedance', executable=exe, name=exe, output='screen',
                parameters=[*node_params_files(exe), scenario_node_params(SCENARIO, exe),
                            {'robot': robot, 'use_sim_time': sim_time, **extra}])


def generate_launch_description():
    robot, mode, sim_time = (LaunchConfiguration(n) for n in ('robot', 'mode', 'use_sim_time'))
    return LaunchDescription([
        DeclareLaunchArgument('robot', default_value='lwr4', choices=['lwr4'],
                              description='the ball scene is the LWR4'),
        DeclareLaunchArgument('mode', default_value='lockstep', choices=['lockstep', 'realtime']),
        DeclareLaunchArgument('use_sim_time', default_value='true', description='nodes on /clock'),
        DeclareLaunchArgument('law', default_value='momentum_observer',
                              choices=['nullspace_impedance', 'task_observer', 'momentum_observer']),
        _node('sim_bridge', robot, sim_time, mode=mode, require_subscribers=['joint_states:2']),
        _node('impedance_controller', robot, sim_time, law=LaunchConfiguration('law')),
        _node('torque_observer', robot, sim_time),
    ])

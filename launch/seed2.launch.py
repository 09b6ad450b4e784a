"""Seed 2's scene on the Panda: the impedance controller (cartesian_nullspace_compliance,
nullspace scbf), the head-pose publisher (the head beside the elbow) and the SCBF
supervisor:

    ros2 launch robot_impedance seed2.launch.py [nullspace:=compliance] [mode:=realtime]

The nodes' parameters are config/nodes/*.yaml with scenario seed2_ns_qp's on top."""
from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument
from launch.substitutions import LaunchConfiguration
from launch_ros.actions import Node

from robot_impedance.nodes.launch_util import node_params_files, scenario_node_params

SCENARIO = 'seed2_ns_qp'


def _node(exe, sim_time, **extra):
    return Node(package='robot_impedance', executable=exe, name=exe, output='screen',
                parameters=[*node_params_files(exe), scenario_node_params(SCENARIO, exe),
                            {'use_sim_time': sim_time, **extra}])


def generate_launch_description():
    robot, mode, sim_time = (LaunchConfiguration(n) for n in ('robot', 'mode', 'use_sim_time'))
    return LaunchDescription([
        DeclareLaunchArgument('robot', default_value='panda', choices=['panda'],
                              description='the seed-2 scene is the Panda'),
        DeclareLaunchArgument('mode', default_value='lockstep', choices=['lockstep', 'realtime']),
        DeclareLaunchArgument('use_sim_time', default_value='true', description='nodes on /clock'),
        DeclareLaunchArgument('nullspace', default_value='scbf', choices=['none', 'compliance', 'scbf']),
        _node('sim_bridge', sim_time, robot=robot, mode=mode, require_subscribers=['joint_states:2'],
              require_publishers=['joint_torque_command:1', 'head_pose:1']),
        _node('impedance_controller', sim_time, robot=robot, nullspace=LaunchConfiguration('nullspace')),
        _node('head_pose_publisher', sim_time),
        _node('scbf_supervisor', sim_time, robot=robot),
    ])

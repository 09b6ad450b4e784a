"""The simulator and the impedance controller for a chosen robot:

    ros2 launch robot_impedance sim.launch.py robot:=panda mode:=lockstep use_sim_time:=true

Scene ``<robot>_gravity`` unless ``scene:=...``; law ``gravity_compensation`` unless
``law:=...``. Parameters from config/nodes/sim_bridge.yaml and impedance_controller.yaml."""
from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument
from launch.substitutions import LaunchConfiguration
from launch_ros.actions import Node

from robot_impedance.nodes.launch_util import node_params_files


def generate_launch_description():
    robot, mode, sim_time = (LaunchConfiguration(n) for n in ('robot', 'mode', 'use_sim_time'))
    return LaunchDescription([
        DeclareLaunchArgument('robot', default_value='panda', choices=['panda', 'lwr4']),
        DeclareLaunchArgument('mode', default_value='lockstep', choices=['lockstep', 'realtime']),
        DeclareLaunchArgument('use_sim_time', default_value='true', description='nodes on /clock'),
        DeclareLaunchArgument('scene', default_value=[robot, '_gravity']),
        DeclareLaunchArgument('law', default_value='gravity_compensation'),
        Node(package='robot_impedance', executable='sim_bridge', name='sim_bridge', output='screen',
             parameters=[*node_params_files('sim_bridge'),
                         {'scene': LaunchConfiguration('scene'), 'robot': robot, 'mode': mode,
                          'use_sim_time': sim_time}]),
        Node(package='robot_impedance', executable='impedance_controller', name='impedance_controller',
             output='screen',
             parameters=[*node_params_files('impedance_controller'),
                         {'robot': robot, 'law': LaunchConfiguration('law'), 'use_sim_time': sim_time}]),
    ])

"""ament_python build of robot_impedance (colcon build / ros2 run)."""
from glob import glob

from setuptools import setup

PACKAGE = 'robot_impedance'
# The layers, lowest first (README, Architecture; test/integration/test_architecture.py checks the direction).
SUBPACKAGES = ['kernels', 'model', 'io', 'sim', 'control', 'safety', 'nodes', 'experiments', 'bench']

setup(
    name=PACKAGE,
    version='0.1.0',
    packages=[PACKAGE] + [PACKAGE + '.' + sub for sub in SUBPACKAGES],
    package_data={PACKAGE: ['models/*.urdf']},
    data_files=[
        ('share/ament_index/resource_index/packages', ['resource/' + PACKAGE]),
        ('share/' + PACKAGE, ['package.xml', 'README.md']),
        ('share/' + PACKAGE + '/config/scenes', glob('config/scenes/*.yaml')),
        ('share/' + PACKAGE + '/config/scenarios', glob('config/scenarios/*.yaml')),
        ('share/' + PACKAGE + '/config/nodes', glob('config/nodes/*.yaml')),
        ('share/' + PACKAGE + '/config/robots', glob('config/robots/*.yaml')),
        ('share/' + PACKAGE + '/config/heads', glob('config/heads/*')),
        ('share/' + PACKAGE + '/config/paths', glob('config/paths/*.yaml')),
        ('share/' + PACKAGE + '/config/operators', glob('config/operators/*.yaml')),
        ('share/' + PACKAGE + '/models', glob(PACKAGE + '/models/*.urdf')),
        ('share/' + PACKAGE + '/launch', glob('launch/*.launch.py')),
    ],
    install_requires=['setuptools'],
    zip_safe=False,  # numba caches compiled kernels next to their modules
    maintainer='robot_impedance maintainers',
    maintainer_email='maintainers@robot-impedance.org',
    description='Null-space impedance control, torque observers and an SCBF supervisor '
                'for redundant 7-DOF arms, with a MuJoCo simulation bridge.',
    license='Apache-2.0',
    tests_require=['pytest'],
    entry_points={
        'console_scripts': [
            'sim_bridge = robot_impedance.nodes.sim_bridge_node:main',
            'impedance_controller = robot_impedance.nodes.controller_node:main',
            'torque_observer = robot_impedance.nodes.observer_node:main',
            'scbf_supervisor = robot_impedance.nodes.supervisor_node:main',
            'head_pose_publisher = robot_impedance.nodes.head_pose_node:main',
            'recorder = robot_impedance.nodes.recorder:main',
            'report = robot_impedance.experiments.report:main',
            'run_scenario = robot_impedance.experiments.scenario:main',
            'benchmark = robot_impedance.benchmark:main',
            'comanip = robot_impedance.experiments.comanip:main',
            'compile_kernels = robot_impedance.kernels:main',
            'compose = robot_impedance.nodes.compose:main',
        ],
    },
)

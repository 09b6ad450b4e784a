"""Test-wide set-up: the shared helpers importable, and every run gets its own ROS graph
on this machine only.

The tests live in test/unit/ (pure: no processes, no ROS nodes), test/integration/
(nodes, processes, the ROS graph, bags, scenarios) and test/reference/ (the numpy
references the kernels are compared with); this folder holds what they share
(rosutil, probes, numeric, fuzz_surface, sweep_tasks), on sys.path from here.

The domain id is claimed for the run (procs.claim_domain_id: a lock file per id,
held until the run ends, and no id another process has in its environment), so two
test runs on one machine (or a test run beside a user's graph in domain 0) never
discover each other; discovery is limited to localhost. It is set before any test
imports rclpy. ROBOT_IMPEDANCE_TEST_DOMAIN overrides it.
"""
import os
import sys
from pathlib import Path

TEST = Path(__file__).resolve().parent
REPO = TEST.parent
# The helpers here (the node tests' probes are in probes.py), and the test modules by
# name: test_observer_node reads test_observers' ball push, also when one file runs alone. (File names are
# unique across the folders: pytest imports each test module by its name.)
for _p in (REPO, TEST, TEST / 'unit', TEST / 'integration'):
    if str(_p) not in sys.path:
        sys.path.insert(0, str(_p))

from robot_impedance.nodes.procs import claim_domain_id  # noqa: E402 - after the path, before rclpy

os.environ['ROS_DOMAIN_ID'] = os.environ.get('ROBOT_IMPEDANCE_TEST_DOMAIN') or str(claim_domain_id())
os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
os.environ.pop('ROS_LOCALHOST_ONLY', None)
os.environ.setdefault('PYTHONUNBUFFERED', '1')

# Property-based tests are seeded (derandomize: the same examples on every run and
# machine) and keep no example database in the work tree; a test may ask for more
# examples, never for randomness.
from hypothesis import settings  # noqa: E402

settings.register_profile('robot_impedance', derandomize=True, database=None, deadline=None,
                          print_blob=True)
settings.load_profile('robot_impedance')

# Under pytest-xdist (tools/run_tests.sh: a module per worker at a time) the longest
# modules start first, so that no long module starts last and runs alone while the
# other worker idles. Order only: no test depends on it. By measured module times
# (2 workers, --durations=60 of a whole run); a module not listed runs after these, in
# file order.
LONG_MODULES = ('test_package', 'test_scenario', 'test_bounded_nodes', 'test_seed2', 'test_ssm',
                'test_faults_nothing_lost', 'test_fuzz_surface', 'test_faults_lifecycle', 'test_observer_node',
                'test_isolation', 'test_benchmark', 'test_faults_limits', 'test_sim_bridge', 'test_prediction',
                'test_main_job', 'test_faults_kill', 'test_controller_node', 'test_ros_graph', 'test_lint')


def pytest_collection_modifyitems(session, config, items):
    if not os.environ.get('PYTEST_XDIST_WORKER'):
        return
    rank = {name: i for i, name in enumerate(LONG_MODULES)}
    items.sort(key=lambda it: rank.get(Path(str(it.fspath)).stem, len(rank)))   # stable: file order kept within

"""Test-wide set-up: every run gets its own ROS graph on this machine only.

The domain id is drawn from the process id, so two test runs on one machine (or a
test run beside a user's graph in domain 0) never discover each other; discovery is
limited to localhost. It is set before any test imports rclpy.
"""
import os
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent
if str(REPO) not in sys.path:
    sys.path.insert(0, str(REPO))

os.environ['ROS_DOMAIN_ID'] = os.environ.get('ROBOT_IMPEDANCE_TEST_DOMAIN', str(1 + os.getpid() % 100))
os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
os.environ.pop('ROS_LOCALHOST_ONLY', None)
os.environ.setdefault('PYTHONUNBUFFERED', '1')

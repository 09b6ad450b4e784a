"""Imported first by every node executable: a SIGINT or SIGTERM that comes while the
node's modules are still being imported (seconds of rclpy, MuJoCo, numba) ends the
process quietly with exit code 0, not with a KeyboardInterrupt traceback. The
package's ``__init__`` imports it, so the handlers are in place from the first import of
the package on (a signal during the interpreter's own start-up, before that, still
ends it the default way). The executable installs its own handlers afterwards (rclpy.init in
robot_impedance.nodes.node_util.run_node; the recorder's). Imported as a library (tests,
compose's imports of the node modules into a process that is not a node
executable) it changes nothing."""
from __future__ import annotations

import os
import signal
import sys

__all__ = ['install']

# the executables (console_scripts names and `python -m` modules) this applies to
EXECUTABLES = {'sim_bridge': 'robot_impedance.nodes.sim_bridge_node',
               'impedance_controller': 'robot_impedance.nodes.controller_node',
               'torque_observer': 'robot_impedance.nodes.observer_node',
               'scbf_supervisor': 'robot_impedance.nodes.supervisor_node',
               'head_pose_publisher': 'robot_impedance.nodes.head_pose_node',
               'recorder': 'robot_impedance.nodes.recorder',
               'compose': 'robot_impedance.nodes.compose'}


def _quiet(signum, frame):
    raise SystemExit(0)


def install() -> None:
    for sig in (signal.SIGINT, signal.SIGTERM):
        try:
            signal.signal(sig, _quiet)
        except ValueError:       # not the main thread
            return


def _started_as_executable() -> bool:
    argv = getattr(sys, 'orig_argv', sys.argv)   # (as given: sys.argv[0] is '-m' while runpy looks)
    for i, a in enumerate(argv[:-1]):
        if a == '-m':
            return argv[i + 1] in EXECUTABLES.values()
    return bool(sys.argv) and os.path.basename(sys.argv[0]) in EXECUTABLES


if _started_as_executable():
    install()

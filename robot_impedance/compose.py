"""Several of the project's nodes in one process (manual composition).

    ros2 run robot_impedance compose sim_bridge impedance_controller torque_observer \\
        --ros-args --params-file sim.yaml --params-file controller.yaml ...

Each node is the same class its own executable runs, with the same parameters,
topics and services; they still talk only through ROS topics. What changes is the
cost of a hop: a message between two nodes of one process is delivered by Fast DDS
inside the process (no shared-memory transport, no other process to wake), which
measured here ~110 µs per round trip against ~160–190 µs (p99 ~140–230 against
600–870 µs) between processes (docs/BENCHMARK.md). It is the rclpy counterpart of
a C++ component container, for the control path (the recorder stays a process of
its own: its writes would hold the interpreter for milliseconds).

Each node's control loop (``run``) gets a thread of its own, as if it were its own
process; the ROS arguments (``--params-file``, ``-p``, remappings) go to every node,
and each takes its own section of a parameter file by node name. The process ends
when any node's loop returns (the simulator at the end of its run, a node failing
at start-up), as a launch file's ``on_exit=Shutdown`` would, or on SIGINT/SIGTERM;
every node is then closed. Exit code: the first non-zero code in the order given,
else 0.
"""
from __future__ import annotations

import argparse
import faulthandler
import importlib
import sys
import threading

import rclpy
from rclpy.executors import ExternalShutdownException
from rclpy.utilities import remove_ros_args

from .node_util import _shutting_down
from .procs import COMPOSABLE

__all__ = ['COMPOSABLE', 'run_composed', 'main']



class _Member:
    """One node of the process and the thread that runs its loop."""

    def __init__(self, exe: str, node, done: threading.Event):
        self.exe, self.node, self._done = exe, node, done
        self.code: int | None = None
        self.thread = threading.Thread(target=self._run, name=exe, daemon=True)

    def _run(self) -> None:
        node = self.node
        try:
            self.code = node.run() or 0
        except (KeyboardInterrupt, ExternalShutdownException):
            self.code = 0
        except Exception as e:  # noqa: BLE001 - report, then end the process non-zero
            if not node.context.ok() or _shutting_down(node.context):
                self.code = 0   # an rcl error raised by the shutdown itself: the clean end
            else:
                node.get_logger().fatal(f'{type(e).__name__}: {e}')
                self.code = 1
        finally:
            self._done.set()


def run_composed(executables, args=None) -> int:
    """Create the nodes ``executables`` (COMPOSABLE names) in this process, run each
    node's loop in its own thread until one returns or a signal arrives, then close
    them all. Returns the process exit code."""
    unknown = [e for e in executables if e not in COMPOSABLE]
    if unknown or not executables:
        print(f'compose: unknown or no nodes {unknown}; composable: {sorted(COMPOSABLE)}', file=sys.stderr)
        return 2
    if len(set(executables)) != len(executables):
        print(f'compose: a node is named twice in {list(executables)}', file=sys.stderr)
        return 2
    faulthandler.enable()
    classes = [getattr(importlib.import_module(m), c) for m, c in (COMPOSABLE[e] for e in executables)]
    rclpy.init(args=args if args is not None else sys.argv)
    done = threading.Event()
    members: list[_Member] = []
    code = 0
    try:
        for exe, cls in zip(executables, classes):
            members.append(_Member(exe, cls(), done))
        for m in members:
            m.thread.start()
        while not done.wait(0.1) and rclpy.ok():
            pass
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    except Exception as e:  # noqa: BLE001 - a node failed to build: report, exit non-zero
        if rclpy.ok() and not _shutting_down(rclpy.get_default_context()):
            print(f'compose: fatal: {type(e).__name__}: {e}', file=sys.stderr)
            code = 1
    finally:
        rclpy.try_shutdown()          # ends every other loop (each checks rclpy.ok)
        for m in members:
            if m.thread.is_alive():
                m.thread.join(timeout=2.0)
        for m in members:
            close = getattr(m.node, 'close', None)
            if close is not None:
                close()
            m.node.destroy_node()
    if code == 0:
        code = next((m.code for m in members if m.code), 0)
    return code


def main(argv=None) -> int:
    argv = list(sys.argv if argv is None else argv)
    ap = argparse.ArgumentParser(prog='compose', description=__doc__.split('\n')[0])
    ap.add_argument('nodes', nargs='+', metavar='node', help=f'executables to run, of {sorted(COMPOSABLE)}')
    a = ap.parse_args(remove_ros_args(argv)[1:])
    return run_composed(a.nodes, args=argv)


if __name__ == '__main__':
    sys.exit(main())

r"""Several of the project's nodes in one process (manual composition).

    ros2 run robot_impedance compose sim_bridge impedance_controller torque_observer \
        --ros-args --params-file sim.yaml --params-file controller.yaml ...

Each node is the same class its own executable runs, with the same parameters,
topics and services; they still talk only through ROS topics. The ROS arguments
(``--params-file``, ``-p``, remappings) go to every node, and each takes its own
section of a parameter file by node name. The ROS domain: ``--domain-id N``, else
the environment's ROS_DOMAIN_ID when set (the runner passes its claimed one), else a
free one claimed for the run (procs.run_domain); printed at start.

What changes is the cost of a hop. The control-rate subscriptions of every node
join one wait set (node_util.WaitHub) dispatched in the main thread: the simulator
publishes a state and, inside its wait for the command, the controller's (and
observer's, supervisor's) callbacks run, publish, and the command is taken, with
Fast DDS delivering inside the process and no thread or process to wake.
It is the rclpy counterpart of a C++ component container for the control path.
The recorder is not composable: it stays a process of its own (it has signal
handling of its own, to drain every queued message before it closes the bag). The price: the nodes' per-tick work
runs one after the other on one core.

The process ends when the simulator's run ends, when a node fails (a callback
that raises, a loop that ends), as with a launch file's ``on_exit=Shutdown``, or on
SIGINT/SIGTERM; every node is then closed. Exit code: 1 for a failed node, else the
simulator's (or another loop's) non-zero code, else 0.
"""
from __future__ import annotations

from robot_impedance.nodes import quiet_start  # noqa: F401,I001 - first: a signal during the imports ends quietly

import argparse
import faulthandler
import importlib
import os
import sys
import threading
import time

import rclpy
from rclpy.duration import Duration
from rclpy.executors import ExternalShutdownException
from rclpy.utilities import remove_ros_args

from robot_impedance.nodes.node_util import (
    HotInputs, HotLoop, WaitHub, _flush, _shutting_down, close_nodes, quiet_signals)
from robot_impedance.nodes.procs import COMPOSABLE

__all__ = ['COMPOSABLE', 'run_composed', 'main']


class _Member:
    """One node of the process and the thread that runs its loop (the nodes whose
    loop is not the hub's: the head publisher, spun by its own executor)."""

    def __init__(self, exe: str, node, loop=None):
        self.exe, self.node, self._loop = exe, node, loop or node.run
        self.code: int | None = None
        self.thread = threading.Thread(target=self.run, name=exe, daemon=True)

    def run(self) -> None:
        node = self.node
        try:
            self.code = self._loop() or 0
        except (KeyboardInterrupt, ExternalShutdownException):
            self.code = 0
        except Exception as e:  # noqa: BLE001 - report, then end the process non-zero
            if not node.context.ok() or _shutting_down(node.context):
                self.code = 0   # an rcl error raised by the shutdown itself: the clean end
            else:
                node.get_logger().fatal(f'{type(e).__name__}: {e}')
                self.code = 1
        finally:
            if threading.current_thread() is self.thread:
                rclpy.try_shutdown()   # one node's loop ended: the process ends (launch's on_exit=Shutdown)


def _wait_all_acked(nodes, deadline: float) -> None:
    """Until ``deadline`` (time.monotonic): every reliable publisher of ``nodes``
    acknowledged by all its readers (Fast DDS does not resend once a writer is gone)."""
    for node in nodes:
        for pub in list(node.publishers):
            left = deadline - time.monotonic()
            if left <= 0 or not rclpy.ok():
                return
            try:
                pub.wait_for_all_acked(Duration(nanoseconds=int(left * 1e9)))
            except Exception:  # noqa: BLE001 - best effort publishers, a context going down
                pass


def _hub_loop(hub: WaitHub):
    def loop() -> int:
        while rclpy.ok():
            hub.wait(0.05)
        return 0
    return loop


def run_composed(executables, args=None) -> int:
    """Create the nodes ``executables`` (COMPOSABLE names) in this process and run
    them until the simulator's run ends, a node fails, or a signal arrives; then
    close them all. Returns the process exit code.

    The hot inputs of every node join one WaitHub (node_util), dispatched in this
    thread: by the simulator's own loop when it is one of the nodes (it waits for
    the command between its steps; the controller's, observer's and supervisor's
    callbacks run inside that wait), else by a plain hub loop. Each node keeps its
    background thread for parameters, services and timers; the head publisher,
    which runs on timers, keeps a thread of its own."""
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
    context = rclpy.get_default_context()
    hub = WaitHub(context)
    nodes, threads = [], []
    driver = None
    code = 0
    try:
        HotInputs.shared_hub = hub
        try:
            for cls in classes:
                nodes.append(cls())
        finally:
            HotInputs.shared_hub = None
        for exe, node in zip(executables, nodes):
            if exe == 'sim_bridge':       # its own loop drives the hub
                driver = _Member(exe, node)
            elif isinstance(node, HotLoop):
                node.start()
                hub.add_idle(node, node.idle_step, node._wait_timeout)
            else:
                threads.append(_Member(exe, node))
        for m in threads:
            m.thread.start()
        if driver is None:   # no simulator here: the hub gets a loop of its own
            driver = _Member('hub', nodes[0], loop=_hub_loop(hub))
        driver.run()
        if driver.exe == 'sim_bridge':
            # The simulator's last state: answered by the others, as separate processes
            # would answer it while the simulator exits (until a wait finds nothing);
            # then what every node published acknowledged by its readers (the recorder),
            # as a node process that goes on running would get it acknowledged.
            deadline = time.monotonic() + 0.5
            while rclpy.ok() and time.monotonic() < deadline and hub.wait(0.02) > 0:
                pass
            _wait_all_acked(nodes, deadline=time.monotonic() + 0.5)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    except Exception as e:  # noqa: BLE001 - a node failed to build: report, exit non-zero
        if rclpy.ok() and not _shutting_down(rclpy.get_default_context()):
            print(f'compose: fatal: {type(e).__name__}: {e}', file=sys.stderr)
            code = 1
    finally:
        quiet_signals()               # rclpy's signal thread joined before anything is torn down
        rclpy.try_shutdown()          # ends every other loop (each checks rclpy.ok)
        for m in threads:
            m.thread.join(timeout=0.5)
        if code == 0:
            code = 1 if hub.errors else next((m.code for m in [driver, *threads] if m is not None and m.code), 0)
        stuck = [m.exe for m in threads if m.thread.is_alive()]
        if stuck:   # nothing destroyed under a running loop (as run_node)
            print(f'compose: {stuck} did not stop; leaving without destroying the nodes', file=sys.stderr)
            _flush()
            os._exit(code)
        hub.clear()
        close_nodes(nodes, context, code, half_built=len(nodes) < len(classes))
    return code


def main(argv=None) -> int:
    argv = list(sys.argv if argv is None else argv)
    ap = argparse.ArgumentParser(prog='compose', description=__doc__.split('\n')[0])
    ap.add_argument('nodes', nargs='+', metavar='node', help=f'executables to run, of {sorted(COMPOSABLE)}')
    ap.add_argument('--domain-id', type=int, help='ROS_DOMAIN_ID to join (default: the environment\'s '
                    'ROS_DOMAIN_ID when set, else a free one, claimed for the run and printed)')
    a = ap.parse_args(remove_ros_args(argv)[1:])
    from robot_impedance.nodes.procs import run_domain
    if a.domain_id is None and os.environ.get('ROS_DOMAIN_ID'):
        a.domain_id = int(os.environ['ROS_DOMAIN_ID'])
    os.environ['ROS_DOMAIN_ID'] = str(run_domain(a.domain_id))
    os.environ.setdefault('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')
    return run_composed(a.nodes, args=argv)


if __name__ == '__main__':
    sys.exit(main())

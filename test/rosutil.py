"""Helpers for node-level tests: an in-test rclpy node in its own Context, spinning
until a condition or a deadline, parameter services, and node processes."""
from __future__ import annotations

import threading
import time
from contextlib import contextmanager

import rclpy
from rcl_interfaces.msg import Parameter as ParameterMsg
from rcl_interfaces.srv import GetParameters, SetParameters
from rclpy.context import Context
from rclpy.executors import SingleThreadedExecutor
from rclpy.parameter import Parameter

from robot_impedance.nodes.node_util import CONTROL_QOS, LATCHED_QOS  # noqa: F401 - re-exported for tests


# How long a test waits for a freshly started node's service to appear.
SERVICE_WAIT_S = 90.0

# [s] a node's exit after SIGINT/SIGTERM: 0.5-0.8 s measured on an unloaded machine
# (interpreter and rclpy teardown; README: within 1 s there).
EXIT_S = 1.0


def exit_limit(base: float = EXIT_S) -> float:
    """The exit-time bound of the tests: 3 ``base`` (3 s), whatever the load. A hang, or a
    shutdown that waits on a timeout of seconds, still fails; another job sharing the cores
    does not. (A bound scaled by the 1-minute load average lagged the load of the moment:
    the supervisor took 2.45 s at a load average of 3.9 on 2 cores, against 1.94 s.)"""
    return 3.0 * base


class Client:
    """A test's own node and executor (its own Context, as rclpy's tests do)."""

    def __init__(self, name: str = 'test_client'):
        self.context = Context()
        rclpy.init(context=self.context, args=[])
        self.node = rclpy.create_node(name, context=self.context)
        self.executor = SingleThreadedExecutor(context=self.context)
        self.executor.add_node(self.node)

    def spin_until(self, pred, timeout: float) -> bool:
        deadline = time.monotonic() + timeout
        while not pred():
            left = deadline - time.monotonic()
            if left <= 0:
                return bool(pred())
            self.executor.spin_once(timeout_sec=min(left, 0.02))
        return True

    def spin_for(self, seconds: float) -> None:
        self.spin_until(lambda: False, seconds)

    def _call(self, srv_type, name: str, request, timeout: float):
        """Call a service and wait for its answer. The first answer of a fresh
        client can be lost in Fast DDS while the response writer is still matching
        (the request side is already matched when wait_for_service returns), so the
        call is retried; every call used here is idempotent."""
        cli = self.node.create_client(srv_type, name)
        try:
            # A node just started may still be importing (seconds on a loaded machine):
            # its services get a generous wait of their own before the call's timeout.
            assert cli.wait_for_service(timeout_sec=max(timeout, SERVICE_WAIT_S)), f'no service {name}'
            self.spin_for(0.1)
            for _ in range(3):
                fut = cli.call_async(request)
                if self.spin_until(fut.done, timeout / 3):
                    return fut.result()
                cli.remove_pending_request(fut)
            raise AssertionError(f'{name} did not answer within {timeout} s')
        finally:
            self.node.destroy_client(cli)

    def set_params(self, node_name: str, values: dict, timeout: float = 15.0):
        """Set parameters through the node's real parameter service; returns the
        list of SetParametersResult."""
        req = SetParameters.Request()
        req.parameters = [Parameter(k, value=v).to_parameter_msg() for k, v in values.items()]
        return self._call(SetParameters, f'/{node_name}/set_parameters', req, timeout).results

    def get_params(self, node_name: str, names, timeout: float = 15.0) -> dict:
        res = self._call(GetParameters, f'/{node_name}/get_parameters', GetParameters.Request(names=list(names)),
                         timeout)
        return {name: Parameter.from_parameter_msg(ParameterMsg(name=name, value=pv)).value
                for name, pv in zip(names, res.values)}

    def call(self, srv_type, name: str, request, timeout: float = 15.0):
        return self._call(srv_type, name, request, timeout)

    def close(self) -> None:
        self.executor.shutdown()
        self.node.destroy_node()
        rclpy.shutdown(context=self.context)


@contextmanager
def client(name: str = 'test_client'):
    c = Client(name)
    try:
        yield c
    finally:
        c.close()


@contextmanager
def running(*procs):
    """Start node processes, stop them all at the end (even on failure)."""
    try:
        for p in procs:
            p.start()
        yield procs
    finally:
        for p in reversed(procs):
            p.stop(timeout=5.0)


@contextmanager
def cpu_hogs(n: int = 2):
    """``n`` busy processes beside the block (load for the "under CPU load" tests), killed at its end."""
    import subprocess
    import sys
    hogs = [subprocess.Popen([sys.executable, '-c', 'while True: pass']) for _ in range(n)]
    try:
        yield hogs
    finally:
        for h in hogs:
            h.kill()
            h.wait()


def status_values(msg) -> dict:
    return {kv.key: kv.value for kv in msg.values}


FOREIGN = [f'ur_joint{i}' for i in range(1, 7)]   # another robot's joint names
PANDA = [f'panda_joint{i}' for i in range(1, 8)]


class ForeignRobot:
    """Another robot's graph: sensor_msgs/JointState with its own joint names on
    /joint_states (and /joint_torque_command), 500 Hz, on the given domain."""

    def __init__(self, domain_id: int):
        import rclpy
        from rclpy.context import Context
        from sensor_msgs.msg import JointState
        self.rclpy, self.JointState = rclpy, JointState
        self.context = Context()
        rclpy.init(context=self.context, domain_id=domain_id, args=[])
        self.node = rclpy.create_node('foreign_robot', context=self.context)
        self.pubs = [self.node.create_publisher(JointState, t, 10) for t in ('joint_states', 'joint_torque_command')]
        self.sent = 0
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._loop, daemon=True)

    def _loop(self):
        msg = self.JointState(name=FOREIGN, position=[0.3] * 6, velocity=[0.0] * 6, effort=[5.0] * 6)
        while not self._stop.wait(0.002):
            msg.header.stamp.nanosec = (self.sent * 2_000_000) % 1_000_000_000
            for p in self.pubs:
                p.publish(msg)
            self.sent += 1

    def __enter__(self):
        self._thread.start()
        return self

    def __exit__(self, *exc):
        self._stop.set()
        self._thread.join()
        self.node.destroy_node()
        self.rclpy.shutdown(context=self.context)

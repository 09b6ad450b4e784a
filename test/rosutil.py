"""Helpers for node-level tests: an in-test rclpy node in its own Context, spinning
until a condition or a deadline, parameter services, and node processes."""
from __future__ import annotations

import time
from contextlib import contextmanager

import rclpy
from rcl_interfaces.msg import Parameter as ParameterMsg
from rcl_interfaces.srv import GetParameters, SetParameters
from rclpy.context import Context
from rclpy.executors import SingleThreadedExecutor
from rclpy.parameter import Parameter

from robot_impedance.node_util import CONTROL_QOS, LATCHED_QOS  # noqa: F401 - re-exported for tests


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

    def set_params(self, node_name: str, values: dict, timeout: float = 10.0):
        """Set parameters through the node's real parameter service; returns the
        list of SetParametersResult."""
        cli = self.node.create_client(SetParameters, f'/{node_name}/set_parameters')
        assert cli.wait_for_service(timeout_sec=timeout), f'no parameter service on {node_name}'
        req = SetParameters.Request()
        req.parameters = [Parameter(k, value=v).to_parameter_msg() for k, v in values.items()]
        fut = cli.call_async(req)
        assert self.spin_until(fut.done, timeout), 'set_parameters timed out'
        self.node.destroy_client(cli)
        return fut.result().results

    def get_params(self, node_name: str, names, timeout: float = 10.0) -> dict:
        cli = self.node.create_client(GetParameters, f'/{node_name}/get_parameters')
        assert cli.wait_for_service(timeout_sec=timeout), f'no parameter service on {node_name}'
        fut = cli.call_async(GetParameters.Request(names=list(names)))
        assert self.spin_until(fut.done, timeout), 'get_parameters timed out'
        self.node.destroy_client(cli)
        out = {}
        for name, pv in zip(names, fut.result().values):
            out[name] = Parameter.from_parameter_msg(ParameterMsg(name=name, value=pv)).value
        return out

    def call(self, srv_type, name: str, request, timeout: float = 10.0):
        cli = self.node.create_client(srv_type, name)
        assert cli.wait_for_service(timeout_sec=timeout), f'no service {name}'
        fut = cli.call_async(request)
        assert self.spin_until(fut.done, timeout), f'{name} timed out'
        self.node.destroy_client(cli)
        return fut.result()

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


def status_values(msg) -> dict:
    return {kv.key: kv.value for kv in msg.values}

"""Small shared pieces of the project's nodes: QoS profiles, the main() wrapper with
clean SIGINT/SIGTERM handling, throttled fault counting and the status message."""
from __future__ import annotations

import sys
import time

import rclpy
from diagnostic_msgs.msg import DiagnosticStatus, KeyValue
from rclpy.executors import ExternalShutdownException
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

__all__ = ['CONTROL_QOS', 'LATCHED_QOS', 'FaultCounter', 'make_status', 'run_node']

# Control traffic: reliable so lockstep never loses a state or a command; a depth
# that covers bursts without unbounded queues.
CONTROL_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=100,
                         reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.VOLATILE)
# Status and other latched facts: a late joiner gets the last one.
LATCHED_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1,
                         reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.TRANSIENT_LOCAL)


class FaultCounter:
    """Counts a kind of bad input and logs it once per burst (the first of a burst,
    then at most every ``period`` seconds with the count since), never per message."""

    def __init__(self, logger, what: str, period: float = 1.0):
        self._logger, self.what, self._period = logger, what, period
        self.count = 0
        self._since = 0
        self._last = -1e18

    def __call__(self, reason: str) -> None:
        self.count += 1
        self._since += 1
        now = time.monotonic()
        if now - self._last >= self._period:
            extra = f' ({self._since} since last report)' if self._since > 1 else ''
            self._logger.error(f'{self.what}: {reason}{extra}')
            self._last, self._since = now, 0


def make_status(name: str, level_ok: bool, message: str, values: dict) -> DiagnosticStatus:
    st = DiagnosticStatus()
    st.name = name
    st.level = DiagnosticStatus.OK if level_ok else DiagnosticStatus.ERROR
    st.message = message
    st.values = [KeyValue(key=str(k), value=str(v)) for k, v in values.items()]
    return st


def run_node(factory, args=None, spin=True) -> int:
    """Create the node with ``factory()`` and spin it (or call its ``run()`` when
    ``spin`` is False). Returns a process exit code; SIGINT and SIGTERM end it cleanly."""
    rclpy.init(args=args if args is not None else sys.argv)
    node = None
    code = 0
    try:
        node = factory()
        if spin:
            rclpy.spin(node)
        else:
            code = node.run() or 0
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    except Exception as e:  # noqa: BLE001 - report, then exit non-zero
        if node is not None:
            node.get_logger().fatal(f'{type(e).__name__}: {e}')
        else:
            print(f'fatal: {type(e).__name__}: {e}', file=sys.stderr)
        code = 1
    finally:
        if node is not None:
            close = getattr(node, 'close', None)
            if close is not None:
                close()
            node.destroy_node()
        if rclpy.ok():
            rclpy.try_shutdown()
    return code

"""Small shared pieces of the project's nodes: QoS profiles, the main() wrapper with
clean SIGINT/SIGTERM handling, throttled fault counting and the status message."""
from __future__ import annotations

import faulthandler
import gc
import os
import signal
import sys
import threading
import time

import rclpy
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from rclpy.callback_groups import CallbackGroup
from rclpy.clock import Clock, ClockType
from rclpy.event_handler import SubscriptionEventCallbacks
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
from rclpy.impl.implementation_singleton import rclpy_implementation as _rclpy
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from rclpy.signals import uninstall_signal_handlers

from robot_impedance.control.guards import Refusals

__all__ = ['CONTROL_QOS', 'LATCHED_QOS', 'DIAGNOSTICS_QOS', 'FaultCounter', 'HotInputs', 'WaitHub', 'BackgroundSpin',
           'HotLoop', 'make_status', 'StatusPublisher', 'status_timer', 'quiet_signals', 'close_nodes', 'run_node']

# Control traffic: reliable so lockstep never loses a state or a command; a depth
# that covers bursts without unbounded queues: a reliable reader (the recorder) may
# stall for up to 1 s at 1 kHz before the writer's history overwrites a sample it has
# not acknowledged (test_faults_nothing_lost.py).
CONTROL_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1000,
                         reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.VOLATILE)
# Status and other latched facts: a late joiner gets the last one.
LATCHED_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1,
                         reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.TRANSIENT_LOCAL)


class FaultCounter(Refusals):
    """guards.Refusals with a node logger: counts a kind of bad input (``count``,
    ``last_reason``) and logs it as an error once per burst (the first of a burst, then
    at most every ``period`` seconds with the count since), never per message."""

    def __init__(self, logger, what: str, period: float = 1.0):
        super().__init__(logger.error if logger is not None else None, what, period)


class _NotSpun(CallbackGroup):
    """The callback group of a node's hot subscriptions: no executor may run them, so
    an executor spinning the node (BackgroundSpin) leaves them out of its wait set
    (``Executor.can_execute`` filters every entity through its group) and never takes
    their messages; :class:`HotInputs` waits on them itself."""

    def can_execute(self, entity) -> bool:
        return False

    def beginning_execution(self, entity) -> bool:
        return False

    def ending_execution(self, entity) -> None:
        pass


class HotInputs:
    """The control-path subscriptions of a node, waited on directly.

    rclpy's executor rebuilds a wait set over every entity of a node on each spin
    (parameter services, timers, QoS event handlers): about 0.4 ms per wake-up here,
    more than the whole control computation. The hot subscriptions are the node's
    own (``ros2 node info`` lists them) but in a callback group that no executor runs
    (:class:`_NotSpun`): the background executor of the node (:class:`BackgroundSpin`:
    parameters, services, timers, slow topics) leaves them out of its wait set, and
    :meth:`wait` blocks on a wait set holding only them and runs their callbacks in
    the calling thread.
    """

    # The WaitHub every new HotInputs joins (robot_impedance.nodes.compose sets it while it
    # builds its nodes); None: each waits on its own.
    shared_hub: 'WaitHub | None' = None

    def __init__(self, owner: Node):
        self.node = owner
        self.owner = owner
        self.group = _NotSpun()
        self._subs = []
        self._ws = None
        self.hub = HotInputs.shared_hub

    def subscribe(self, msg_type, topic: str, callback, qos=None, *, newest_only: bool = False, raw: bool = False):
        """``newest_only``: of the messages queued at a wake-up only the newest is
        dispatched (a consumer that falls behind answers the latest state, never a
        backlog; a burst costs one callback). ``raw``: the callback gets the
        serialized message (bytes; see robot_impedance.nodes.cdr), not a message object."""
        sub = self.node.create_subscription(msg_type, topic, callback, qos or CONTROL_QOS, raw=raw,
                                            callback_group=self.group,
                                            event_callbacks=SubscriptionEventCallbacks(use_default_callbacks=False))
        self._subs.append((sub, newest_only))
        self._ws = None
        if self.hub is not None:
            self.hub.add(self, sub, newest_only)
        return sub

    def wait(self, timeout_s: float) -> int:
        """Wait up to ``timeout_s`` for any hot message; dispatch every queued one
        (oldest first) to its callback. Returns how many were dispatched. In a hub
        (composition) the wait is the hub's: every node's hot messages are dispatched."""
        if self.hub is not None:
            return self.hub.wait(timeout_s)
        if self._ws is None:
            self._ws = _rclpy.WaitSet(len(self._subs), 0, 0, 0, 0, 0, self.node.context.handle)
        return _wait_and_dispatch(self._ws, self._subs, timeout_s)

    def destroy(self) -> None:
        """Destroy the hot subscriptions (the node itself is its owner's to destroy)."""
        for sub, _ in self._subs:
            self.node.destroy_subscription(sub)
        self._subs.clear()
        self._ws = None


def _wait_and_dispatch(ws, subs, timeout_s: float, guard=None) -> int:
    """Wait on the wait set ``ws`` for the subscriptions ``subs`` ((subscription,
    newest_only[, owner]) rows); dispatch what is queued on the ready ones. ``guard``
    (owner, callback, message) calls a callback on the hub's behalf."""
    ws.clear_entities()
    for row in subs:
        ws.add_subscription(row[0].handle)
    ws.wait(max(0, int(timeout_s * 1e9)))
    ready = ws.get_ready_entities('subscription')   # an empty take costs ~2.5 µs: only these
    n = 0
    for row in subs:
        sub, newest_only = row[0], row[1]
        if sub.handle.pointer not in ready:
            continue
        last = None
        with sub.handle:
            while True:
                taken = sub.handle.take_message(sub.msg_type, sub.raw)
                if taken is None:
                    break
                if newest_only:
                    last = taken
                    continue
                if guard is None:
                    sub.callback(taken[0])
                else:
                    guard(row[2], sub.callback, taken[0])
                n += 1
        if last is not None:
            if guard is None:
                sub.callback(last[0])
            else:
                guard(row[2], sub.callback, last[0])
            n += 1
    return n


class WaitHub:
    """One wait set over the hot subscriptions of several nodes in one process
    (robot_impedance.nodes.compose), waited on and dispatched in one thread.

    Whichever node waits (the simulator between its steps, or the process's main
    loop) runs every node's hot callbacks: a state published by the simulator is
    answered by the controller in the same thread, with no thread or process to
    wake. After each wait the registered ``idle`` steps run (a node's timeout
    checks). A callback or idle step that raises is that node's failure: it is
    logged on the node, kept in ``errors``, and the context is shut down, which
    ends the process as a failed node process would (the other callbacks are not
    affected)."""

    def __init__(self, context):
        self._subs = []        # (subscription, newest_only, owner node)
        self._idle = []        # (owner node, step)
        self._ws = None
        self._context = context
        self.max_wait = 0.05   # s: no idle step waits longer than its node asks
        self.errors: list[tuple[str, BaseException]] = []

    def add(self, hot: 'HotInputs', sub, newest_only: bool) -> None:
        self._subs.append((sub, newest_only, hot.owner))
        self._ws = None

    def add_idle(self, owner: Node, step, period: float) -> None:
        self._idle.append((owner, step))
        self.max_wait = min(self.max_wait, period)

    def clear(self) -> None:
        """Forget every node (before they are destroyed: a node half built when a signal
        came must not be kept alive by its subscriptions here)."""
        self._subs.clear()
        self._idle.clear()
        self._ws = None

    def wait(self, timeout_s: float) -> int:
        timeout_s = min(timeout_s, self.max_wait)
        if not self._subs:      # (rcl refuses an empty wait set)
            time.sleep(max(0.0, timeout_s))
            n = 0
        else:
            if self._ws is None:
                self._ws = _rclpy.WaitSet(len(self._subs), 0, 0, 0, 0, 0, self._context.handle)
            n = _wait_and_dispatch(self._ws, self._subs, timeout_s, self._guard)
        for owner, step in self._idle:
            self._guard(owner, step)
        return n

    def _guard(self, owner: Node, fn, *args) -> None:
        try:
            fn(*args)
        except Exception as e:  # noqa: BLE001 - one node's failure, not the hub's
            if not owner.context.ok() or _shutting_down(owner.context):
                return   # an rcl error raised by the shutdown itself
            owner.get_logger().fatal(f'{type(e).__name__}: {e}')
            self.errors.append((owner.get_name(), e))
            rclpy.try_shutdown(context=owner.context)


class BackgroundSpin:
    """Spins a node's slow side (parameters, services, timers) in a daemon thread.

    :meth:`stop` returns only once the thread has left ``executor.spin`` (or says it
    has not): nothing of the node may be destroyed while it is still waiting on or
    calling into the node's entities."""

    STOP_TIMEOUT_S = 0.7  # a callback of the slow side is far shorter; within the 1 s exit budget

    def __init__(self, node: Node):
        self.executor = SingleThreadedExecutor(context=node.context)
        self.executor.add_node(node)
        self._thread = threading.Thread(target=self._spin, name=f'{node.get_name()}_spin', daemon=True)
        self._thread.start()

    error: BaseException | None = None

    def _spin(self) -> None:
        try:
            self.executor.spin()
        except (ExternalShutdownException, KeyboardInterrupt):
            pass
        except Exception as e:  # noqa: BLE001 - handed to the control thread
            self.error = e

    def check(self) -> None:
        """Re-raise, in the control thread, an error that ended the spin thread
        (a dead parameter service must not go unnoticed)."""
        if self.error is not None and self.executor.context.ok():
            raise RuntimeError(f'the node\'s service thread failed: {type(self.error).__name__}: {self.error}') \
                from self.error

    def stop(self) -> bool:
        """Shut the executor down (wakes its wait) and join the thread. True if the
        thread has ended; False if a callback still runs after STOP_TIMEOUT_S."""
        deadline = time.monotonic() + self.STOP_TIMEOUT_S
        self.executor.shutdown(timeout_sec=self.STOP_TIMEOUT_S)
        self._thread.join(timeout=max(0.0, deadline - time.monotonic()))
        return not self._thread.is_alive()


class HotLoop:
    """Mixin for a node whose control-rate inputs are ``self.hot`` (HotInputs): its
    ``run`` spins the slow side in the background and dispatches hot messages in
    the calling thread until shutdown; ``close`` undoes both. ``_idle`` runs after
    each wait (e.g. a timeout check); ``_wait_timeout`` bounds each wait [s]."""

    _spinner = None
    _wait_timeout = 0.05

    def _idle(self) -> None:
        pass

    def start(self) -> None:
        """The slow side: parameters, services and timers spun in the background."""
        self._spinner = BackgroundSpin(self)

    def idle_step(self) -> None:
        """What follows each wait: a failed service thread re-raised, then `_idle`."""
        self._spinner.check()
        self._idle()

    def run(self) -> int:
        self.start()
        while rclpy.ok(context=self.context):
            self.hot.wait(self._wait_timeout)
            self.idle_step()
        return 0

    def close(self) -> bool:
        """Stop the spin thread, then destroy the hot subscriptions. False (and nothing
        destroyed) if the spin thread would not end: see run_node."""
        if self._spinner is not None and not self._spinner.stop():
            return False
        self.hot.destroy()
        return True


def status_timer(node: Node, period: float, callback):
    """A timer for a node's status on the steady clock: under use_sim_time the node
    clock stands still until /clock comes, which the simulator publishes only once it
    has started, and the scenario runner waits for the statuses before that."""
    return node.create_timer(period, callback, clock=Clock(clock_type=ClockType.STEADY_TIME))


def make_status(name: str, level_ok: bool, message: str, values: dict) -> DiagnosticStatus:
    """A node's status: ``name`` and ``hardware_id`` are the node's name."""
    st = DiagnosticStatus()
    st.name = name
    st.hardware_id = name
    st.level = DiagnosticStatus.OK if level_ok else DiagnosticStatus.ERROR
    st.message = message
    st.values = [KeyValue(key=str(k), value=str(v)) for k, v in values.items()]
    return st


# /diagnostics as diagnostic_updater publishes it (depth 10, reliable, volatile).
DIAGNOSTICS_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=10,
                             reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.VOLATILE)


class StatusPublisher:
    """A node's status publisher: each status goes to the node's own latched topic
    (``topic``, diagnostic_msgs/DiagnosticStatus) and, as a one-status
    diagnostic_msgs/DiagnosticArray stamped with the node clock, to ``/diagnostics``
    (what rqt_robot_monitor and diagnostic_aggregator read). ``topic_name`` and
    ``get_subscription_count`` are the node topic's."""

    def __init__(self, node: Node, topic: str):
        self._node = node
        self.pub = node.create_publisher(DiagnosticStatus, topic, LATCHED_QOS)
        self.pub_diagnostics = node.create_publisher(DiagnosticArray, '/diagnostics', DIAGNOSTICS_QOS)
        self._array = DiagnosticArray()

    @property
    def topic_name(self) -> str:
        return self.pub.topic_name

    def get_subscription_count(self) -> int:
        return self.pub.get_subscription_count()

    def publish(self, status: DiagnosticStatus) -> None:
        self.pub.publish(status)
        self._array.header.stamp = self._node.get_clock().now().to_msg()
        self._array.status = [status]
        self.pub_diagnostics.publish(self._array)


def _shutting_down(context, wait_s: float = 0.5) -> bool:
    """True if the context goes down within ``wait_s``: an error raised by rcl while a
    signal is shutting the context down (e.g. a take or a wait on an entity being
    invalidated) can be caught before ``context.ok()`` turns False."""
    deadline = time.monotonic() + wait_s
    try:
        while context.ok():
            if time.monotonic() >= deadline:
                return False
            time.sleep(0.01)
    except KeyboardInterrupt:   # a second signal meanwhile: shutting down all the more
        pass
    return True


def quiet_signals() -> None:
    """The process is going down: ignore further SIGINT/SIGTERM and join rclpy's
    signal thread. run_node calls it before destroying any executor or node; it is
    meant for the end of a node process (rclpy's handlers are not reinstalled by a
    later rclpy.init in the same process).

    On SIGINT/SIGTERM rclpy's handler wakes a native thread that triggers every
    executor's SIGINT guard condition (walking a global array, without a lock or the
    GIL) and then shuts the contexts down. The main thread meanwhile gets
    KeyboardInterrupt (or, woken by that very trigger, sees the context down) and
    starts shutting executors down, which unregisters (frees the array) and destroys
    that guard condition: if the native thread is still walking it, it calls
    rcl_trigger_guard_condition on freed memory, the rare SIGSEGV at a stop. Once this
    returns no other thread touches rcl under the cleanup; the context may still be up
    (the thread had not got to the signal yet), which the caller then shuts down
    itself. Idempotent."""
    for _ in range(3):
        try:
            for sig in (signal.SIGINT, signal.SIGTERM):
                # SIG_IGN before the uninstall: it takes rclpy's handler off the
                # signals (no new wake-up of the thread) and a second signal during
                # the cleanup neither interrupts it nor kills the process.
                signal.signal(sig, signal.SIG_IGN)
            break
        except KeyboardInterrupt:   # a second SIGINT was pending: it is this one
            continue
        except ValueError:          # not the main thread: leave the handlers
            break
    uninstall_signal_handlers()     # joins the signal thread (which never takes the GIL)


def _flush() -> None:
    for f in (sys.stdout, sys.stderr):
        try:
            f.flush()
        except Exception:  # noqa: BLE001 - a closed pipe must not change the exit code
            pass


def close_nodes(nodes, context, code: int, *, half_built: bool = False) -> None:
    """The end of a node process, after :func:`quiet_signals`: each node's own threads
    stopped (its ``close()``), the nodes destroyed, then the context shut down and
    destroyed, all before interpreter finalization (nothing of rcl or the middleware
    is left to the garbage collector at exit). If a node thread would not stop,
    nothing is destroyed under it: the process flushes its output and leaves with
    ``os._exit(code)``. ``half_built``: a node's construction was cut short (by a
    signal or an error); its remains are collected before the context goes."""
    stopped = True
    for node in nodes:
        close = getattr(node, 'close', None)
        if close is not None and close() is False:
            stopped = False
            msg = 'a node thread did not stop within its timeout; leaving without destroying the nodes'
            try:
                node.get_logger().error(msg)
            except Exception:  # noqa: BLE001
                print(msg, file=sys.stderr)
    if not stopped:
        _flush()
        os._exit(code)
    for node in nodes:
        node.destroy_node()
    if half_built:
        gc.collect()   # a node half built when a signal came: freed now, not at interpreter exit
    rclpy.try_shutdown(context=context)
    context.destroy()
    _flush()


def run_node(factory, args=None, spin=True) -> int:
    """Create the node with ``factory()`` and spin it (or call its ``run()`` when
    ``spin`` is False). Returns a process exit code; SIGINT and SIGTERM end it cleanly,
    also while the node is still being built.

    The end is deterministic: further signals ignored and rclpy's signal thread joined
    (:func:`quiet_signals`), the node's own threads stopped (``close()``), the nodes
    destroyed, then the context shut down and destroyed, all before interpreter
    finalization (so nothing of rcl or the middleware is left to the garbage collector
    at exit). If a node thread would not stop, nothing is destroyed under it: the
    process flushes its output and leaves with ``os._exit``.

    A crash in native code (rcl, the middleware, numba) prints every thread's Python
    stack to stderr (faulthandler), so a -11 exit says where it happened."""
    faulthandler.enable()
    rclpy.init(args=args if args is not None else sys.argv)
    context = rclpy.get_default_context()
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
        if not context.ok() or _shutting_down(context):
            # A signal shut the context down under a running call (rcl raises "wait
            # set"/"context is invalid" then, also from a node still being built, or
            # a moment before the context says so): the clean exit it asked for.
            code = 0
        elif node is not None:
            node.get_logger().fatal(f'{type(e).__name__}: {e}')
            code = 1
        else:
            print(f'fatal: {type(e).__name__}: {e}', file=sys.stderr)
            code = 1
        del e
    finally:
        quiet_signals()
        close_nodes([node] if node is not None else [], context, code, half_built=node is None)
        node = None
    return code

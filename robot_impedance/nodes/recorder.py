r"""``recorder`` node: record topics, as received (raw CDR), into a rosbag2 MCAP bag.

Run::

    python -m robot_impedance.nodes.recorder --ros-args \
        -p topics:="[/joint_states, /wrench:geometry_msgs/msg/WrenchStamped]" \
        -p output:=bags/run1

(``main`` quotes the list items for rcl's YAML parser, which rejects an unquoted
``a:b`` in a flow sequence; in a --params-file write them quoted or as a block list.)

Parameters (all read-only: they fix the structure of the recording):

- ``topics`` (string[], required): ``name`` or ``name:pkg/msg/Type``. A topic without
  a type is looked up in the ROS graph for up to ``discovery_timeout`` s.
- ``output`` (string): bag directory, never overwritten; default ``bags/<local time>``.
- ``qos_depth`` (int, 1000): history depth of the subscriptions (keep-last). The
  subscriptions are reliable and volatile unless the publishers present at start
  need best-effort (a reliable subscription would not match them) or are all
  transient-local (then the latched samples are recorded too).
- ``discovery_timeout`` (double, 5 s).
- ``compression`` (``zstd``|``lz4``|``none``), ``chunk_size`` (bytes, 1 MiB):
  MCAP chunking, see :mod:`robot_impedance.io.bag`.
- ``flush_period`` (double, 1 s): a chunk is closed and metadata.yaml rewritten at
  least this often, so SIGKILL loses at most that much (0: only when a chunk is full).
- ``executor`` (``batch``|``events``|``single``): how messages are taken.
  ``batch`` (default): no executor; one wait set over the subscriptions, every
  queued message taken at each wake-up, then a pause of ``batch_period`` so that a
  1 kHz graph costs ~1/``batch_period`` wake-ups per second, not one per message
  (an executor's wake-up costs ~0.4 ms here: at 5 messages per ms the recorder took
  most of a core from the nodes it records). Each message keeps its exact times:
  the log time is the middleware's receive time (``received_timestamp``, the system
  clock, which is the node clock without sim time), the publish time the sender's
  (``source_timestamp``); a batch is written in log-time order (a message the
  middleware stamped just as a batch was taken goes into the next one). Under
  ``use_sim_time`` the log time must come from /clock, which an executor
  processes: there ``batch`` falls back to ``events``.
  ``events``: rclpy's C++ EventsExecutor (about a third of the CPU of the Python
  one at 5 kHz; the MCAP publish time equals the log time); ``single``:
  SingleThreadedExecutor, which also gives the publishers' send time.
- ``batch_period`` (double, 0.005 s): the pause between batches (``batch`` only);
  the subscriptions' depth (``qos_depth``) must cover a batch.
- ``status_period`` (double, 1 s): period of the JSON status on ``~/status``
  (std_msgs/String): ``output``, ``recording``, ``counts`` (messages written per
  topic) and ``matched`` (per topic, the publishers the subscription has matched:
  what a publisher sends before it is matched is not received); 0 disables it.

Log time is the receive time on the node clock (sim time under use_sim_time).
SIGINT or SIGTERM stops the recording: messages already received are taken and
written (for at most 0.3 s), the bag is closed with its summary and metadata, and
the per-topic counts are logged; the process exits within 1 s.
"""

from __future__ import annotations

from robot_impedance.nodes import quiet_start  # noqa: F401,I001 - first: a signal during the imports ends quietly

import importlib
import json
import signal
import sys
import threading
import time
from collections.abc import Mapping, Sequence
from datetime import datetime
from pathlib import Path
from typing import Any, NamedTuple

import rclpy
from rcl_interfaces.msg import FloatingPointRange, IntegerRange, ParameterDescriptor, ParameterType
from rclpy.context import Context
from rclpy.exceptions import ParameterUninitializedException
from rclpy.executors import SingleThreadedExecutor
from rclpy.experimental import EventsExecutor
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from rclpy.signals import SignalHandlerOptions
from std_msgs.msg import String

from robot_impedance.io import bag

__all__ = ['Recorder', 'RecorderError', 'TopicSpec', 'default_output', 'main',
           'parse_topic_spec', 'quote_topics_argument', 'subscription_qos']

DRAIN_BUDGET_S = 0.3
DRAIN_QUIET_S = 0.03
SPIN_PERIOD_S = 0.05  # bounds the delay between a signal and the start of shutdown


class RecorderError(RuntimeError):
    """The recording cannot be set up as asked."""


# --------------------------------------------------------------------------------------
# Pure helpers (no ROS calls)
# --------------------------------------------------------------------------------------

class TopicSpec(NamedTuple):
    """A topic to record; ``msgtype`` (``pkg/msg/Type``) is None until discovered."""

    name: str
    msgtype: str | None


def parse_topic_spec(spec: str) -> TopicSpec:
    """Parse ``/name`` or ``/name:pkg/msg/Type`` (``pkg/Type`` accepted) into a TopicSpec."""
    name, sep, msgtype = spec.strip().partition(':')
    name = name.strip()
    if not name:
        raise RecorderError(f'topic spec {spec!r} has no topic name')
    if not sep:
        return TopicSpec(name, None)
    parts = [p for p in msgtype.strip().split('/') if p]
    if len(parts) == 2:
        parts = [parts[0], 'msg', parts[1]]
    if len(parts) != 3 or parts[1] != 'msg':
        raise RecorderError(f'topic spec {spec!r}: type must be pkg/msg/Type')
    return TopicSpec(name, '/'.join(parts))


def subscription_qos(offered: Sequence[Mapping[str, Any]], depth: int) -> dict[str, Any]:
    """Reliability and durability to request, given the publishers' offered profiles.

    Reliable unless some publisher is best-effort (reliable requests do not match
    best-effort offers); transient-local only if every publisher offers it.
    """
    reliability = 'reliable'
    if any(q.get('reliability') == 'best_effort' for q in offered):
        reliability = 'best_effort'
    durability = 'volatile'
    if offered and all(q.get('durability') == 'transient_local' for q in offered):
        durability = 'transient_local'
    return {'history': 'keep_last', 'depth': int(depth), 'reliability': reliability,
            'durability': durability}


def quote_topics_argument(argv: Sequence[str]) -> list[str]:
    """Quote the items of ``-p topics:=[...]`` so that rcl's YAML parser accepts them.

    rcl parses a ``-p`` value as YAML, where an unquoted ``name:pkg/msg/Type`` inside a
    flow sequence is an error (rclpy.init fails). ``[/a, /b:pkg/msg/T]`` becomes
    ``['/a', '/b:pkg/msg/T']``, and a single unbracketed item becomes a one-item
    list. Values that already contain quotes are left alone.
    """
    out = list(argv)
    for i in range(len(out) - 1):
        if out[i] not in ('-p', '--param') or not out[i + 1].startswith('topics:='):
            continue
        value = out[i + 1][len('topics:='):].strip()
        if not value or '"' in value or "'" in value:
            continue
        if value.startswith('[') and value.endswith(']'):
            items = [x.strip() for x in value[1:-1].split(',') if x.strip()]
        else:
            items = [value]
        if items:
            out[i + 1] = 'topics:=[' + ', '.join(f"'{x}'" for x in items) + ']'
    return out


def default_output(now: datetime | None = None) -> str:
    """``bags/<YYYY-mm-dd_HH-MM-SS>`` in local time."""
    return str(Path('bags') / (now or datetime.now()).strftime('%Y-%m-%d_%H-%M-%S'))


# --------------------------------------------------------------------------------------
# Node
# --------------------------------------------------------------------------------------

def _message_class(msgtype: str) -> type:
    pkg, _, name = msgtype.split('/')
    try:
        return getattr(importlib.import_module(f'{pkg}.msg'), name)
    except (ImportError, AttributeError) as exc:
        raise RecorderError(f'message type {msgtype} is not installed: {exc}') from None


def _qos_dict(profile: Any) -> dict[str, Any]:
    """rclpy QoSProfile -> rosbag2 v9 offered profile."""
    def ns(duration: Any) -> int | None:
        value = duration.nanoseconds
        # rmw reports "infinite" either as INT64_MAX ns or as {INT32_MAX s, 999999999 ns}
        return None if value >= 2**31 * 1_000_000_000 - 1 else value

    return bag.qos_profile_dict(
        history=profile.history.name,
        depth=profile.depth,
        reliability=profile.reliability.name,
        durability=profile.durability.name,
        deadline_ns=ns(profile.deadline),
        lifespan_ns=ns(profile.lifespan),
        liveliness=profile.liveliness.name,
        liveliness_lease_duration_ns=ns(profile.liveliness_lease_duration),
        avoid_ros_namespace_conventions=profile.avoid_ros_namespace_conventions,
    )


def _descriptor(kind: int, text: str, **kw: Any) -> ParameterDescriptor:
    return ParameterDescriptor(type=kind, description=text, read_only=True, **kw)


def _frange(lo: float, hi: float) -> list[FloatingPointRange]:
    return [FloatingPointRange(from_value=lo, to_value=hi, step=0.0)]


def _irange(lo: int, hi: int) -> list[IntegerRange]:
    return [IntegerRange(from_value=lo, to_value=hi, step=1)]


class Recorder(Node):
    """Subscribes raw to each topic and writes every message into a :class:`bag.BagWriter`.

    Args:
        stop_event: set by a signal handler; aborts the type discovery early.
        **kwargs: passed to rclpy Node (context, parameter_overrides, ...).

    One class over 200 lines, on purpose: type discovery, QoS matching, the raw
    subscriptions, batching and the status all act on the one writer and its per-topic
    counts; the bag format itself lives in io/bag_writer.py.
    """

    def __init__(self, *, stop_event: threading.Event | None = None, **kwargs: Any) -> None:
        super().__init__('recorder', **kwargs)
        self._stop = stop_event or threading.Event()
        self._writer: bag.BagWriter | None = None
        self._declare_parameters()
        p = self._params
        specs = [parse_topic_spec(s) for s in p['topics']]
        if not specs:
            raise RecorderError('parameter topics is empty: nothing to record')
        specs = [TopicSpec(self.resolve_topic_name(s.name), s.msgtype) for s in specs]
        if len({s.name for s in specs}) != len(specs):
            raise RecorderError(f'a topic is listed twice in {list(p["topics"])}')
        specs = self._discover_types(specs, p['discovery_timeout'])
        if self._stop.is_set():
            return
        classes = {s.name: _message_class(s.msgtype) for s in specs}

        self._writer = bag.BagWriter(
            p['output'], chunk_size=p['chunk_size'], compression=p['compression'])
        try:
            self._subscribe(specs, classes)
        except BaseException:
            self._writer.close()  # a readable (empty) bag rather than a torn one
            raise
        self.get_logger().info(
            f'recording {len(specs)} topics to {self._writer.path}: '
            + ', '.join(f'{s.name} [{s.msgtype}]' for s in specs))

    # -- setup ----------------------------------------------------------------------

    def _subscribe(self, specs: list[TopicSpec], classes: Mapping[str, type]) -> None:
        p = self._params
        self.with_message_info = p['executor'] == 'single'
        self._offered: dict[str, list[dict[str, Any]]] = {}
        self._subs: list[tuple[str, Any]] = []
        for spec in specs:
            offered = self._offered[spec.name] = self._publishers_qos(spec.name)
            want = subscription_qos(offered, p['qos_depth'])
            self._writer.add_topic(spec.name, spec.msgtype, offered_qos_profiles=offered)
            qos = QoSProfile(
                history=HistoryPolicy.KEEP_LAST,
                depth=want['depth'],
                reliability=ReliabilityPolicy[want['reliability'].upper()],
                durability=DurabilityPolicy[want['durability'].upper()],
            )
            sub = self.create_subscription(classes[spec.name], spec.name,
                                           self._make_callback(spec.name), qos, raw=True)
            self._subs.append((spec.name, sub))
        if p['executor'] == 'batch':
            # No executor: the loop (`run_batches`) keeps these periods itself.
            self._status = self.create_publisher(String, '~/status', 10) if p['status_period'] > 0 else None
            return
        if p['flush_period'] > 0:
            self.create_timer(p['flush_period'], self._writer.flush)
        # Publishers found after the start (or later ones) still get their QoS recorded.
        self.create_timer(1.0, self._refresh_offered_qos)
        self._status = None
        if p['status_period'] > 0:
            self._status = self.create_publisher(String, '~/status', 10)
            self.create_timer(p['status_period'], self._publish_status)

    def _declare_parameters(self) -> None:
        self.declare_parameter('topics', Parameter.Type.STRING_ARRAY, _descriptor(
            ParameterType.PARAMETER_STRING_ARRAY,
            'Topics to record, each "name" or "name:pkg/msg/Type".'))
        defaults: dict[str, tuple[Any, ParameterDescriptor]] = {
            'output': ('', _descriptor(
                ParameterType.PARAMETER_STRING,
                'Bag directory (must not exist); empty: bags/<local time>.')),
            'qos_depth': (1000, _descriptor(
                ParameterType.PARAMETER_INTEGER, 'Subscription history depth.',
                integer_range=_irange(1, 1_000_000))),
            'discovery_timeout': (5.0, _descriptor(
                ParameterType.PARAMETER_DOUBLE,
                'Seconds to wait for the types of topics given without one.',
                floating_point_range=_frange(0.0, 3600.0))),
            'compression': ('zstd', _descriptor(
                ParameterType.PARAMETER_STRING, 'MCAP chunk compression.',
                additional_constraints='one of ' + ', '.join(bag.COMPRESSIONS))),
            'chunk_size': (bag.DEFAULT_CHUNK_SIZE, _descriptor(
                ParameterType.PARAMETER_INTEGER, 'Uncompressed bytes per MCAP chunk.',
                integer_range=_irange(4096, 1 << 30))),
            'flush_period': (1.0, _descriptor(
                ParameterType.PARAMETER_DOUBLE,
                'Seconds between forced chunk flushes (bounds the loss on SIGKILL); 0: off.',
                floating_point_range=_frange(0.0, 3600.0))),
            'executor': ('batch', _descriptor(
                ParameterType.PARAMETER_STRING,
                'batch (no executor: every queued message taken per wake-up, receive and '
                'publish times kept; events under use_sim_time), events (C++ EventsExecutor) '
                'or single (Python SingleThreadedExecutor, also records the publish time).',
                additional_constraints='one of batch, events, single')),
            'batch_period': (0.005, _descriptor(
                ParameterType.PARAMETER_DOUBLE,
                'executor batch: seconds between batches (the wake-up rate is at most its inverse).',
                floating_point_range=_frange(0.0, 0.1))),
            'status_period': (1.0, _descriptor(
                ParameterType.PARAMETER_DOUBLE,
                'Seconds between JSON counts on ~/status; 0: off.',
                floating_point_range=_frange(0.0, 3600.0))),
        }
        for name, (value, desc) in defaults.items():
            self.declare_parameter(name, value, desc)
        try:
            topics = list(self.get_parameter('topics').value)
        except ParameterUninitializedException:
            raise RecorderError(
                'parameter topics is required, e.g. -p topics:="[/joint_states]"') from None
        params = {name: self.get_parameter(name).value for name in defaults}
        params['topics'] = topics
        params['output'] = params['output'] or default_output()
        if params['compression'] not in bag.COMPRESSIONS:
            raise RecorderError(
                f'compression must be one of {bag.COMPRESSIONS}, got {params["compression"]!r}')
        if params['executor'] not in ('batch', 'events', 'single'):
            raise RecorderError(f'executor must be batch, events or single, got {params["executor"]!r}')
        if params['executor'] == 'batch' and self.get_parameter('use_sim_time').value:
            params['executor'] = 'events'   # the log time must follow /clock, which an executor takes
        self._params = params

    def _discover_types(self, specs: list[TopicSpec], timeout: float) -> list[TopicSpec]:
        pending = [s.name for s in specs if s.msgtype is None]
        found: dict[str, str] = {}
        deadline = time.monotonic() + timeout
        while pending and not self._stop.is_set():
            graph = dict(self.get_topic_names_and_types())
            for name in list(pending):
                types = graph.get(name, [])
                if types:
                    if len(types) > 1:
                        self.get_logger().warning(
                            f'{name} is published with several types {types}; '
                            f'recording {types[0]}')
                    found[name] = types[0]
                    pending.remove(name)
            if not pending or time.monotonic() >= deadline:
                break
            self._stop.wait(0.05)
        if pending and not self._stop.is_set():
            raise RecorderError(
                f'no publisher of {pending} appeared within {timeout} s to tell the type; '
                f'give it as name:pkg/msg/Type')
        return [TopicSpec(s.name, s.msgtype or found.get(s.name)) for s in specs]

    def _publishers_qos(self, topic: str) -> list[dict[str, Any]]:
        profiles: list[dict[str, Any]] = []
        for info in self.get_publishers_info_by_topic(topic):
            q = _qos_dict(info.qos_profile)
            if q not in profiles:
                profiles.append(q)
        return profiles

    def _refresh_offered_qos(self, topics: Sequence[str] | None = None) -> None:
        """Add the QoS of publishers not seen before to the bag's offered profiles."""
        if not self.recording:
            return
        for name in topics or list(self._offered):
            known = self._offered[name]
            new = [q for q in self._publishers_qos(name) if q not in known]
            if new:
                known += new
                self._writer.set_offered_qos(name, known)

    def _make_callback(self, topic: str) -> Any:
        write = self._writer.write
        now = self.get_clock().now
        first = [True]

        def on_first() -> None:
            # the sender is discovered by now: its QoS goes into the channel record
            first[0] = False
            self._refresh_offered_qos([topic])

        if self.with_message_info:
            def on_message(data: bytes, info: Mapping[str, Any]) -> None:
                if first[0]:
                    on_first()
                write(topic, data, now().nanoseconds, info.get('source_timestamp') or None)
        else:
            # EventsExecutor (rclpy 7.1.6) fails on two-argument callbacks.
            def on_message(data: bytes) -> None:
                if first[0]:
                    on_first()
                write(topic, data, now().nanoseconds)
        return on_message

    def _publish_status(self) -> None:
        self._status.publish(String(data=json.dumps(self.status())))

    # -- the batch loop -------------------------------------------------------------

    def _take_batch(self, ws: Any, timeout_s: float) -> int:
        """Wait up to ``timeout_s`` for a message; take every queued one of every
        topic and write them in log-time order. Returns how many were written."""
        ws.clear_entities()
        for _, sub in self._subs:
            ws.add_subscription(sub.handle)
        ws.wait(max(0, int(timeout_s * 1e9)))
        batch = []
        for topic, sub in self._subs:
            with sub.handle:
                while True:
                    taken = sub.handle.take_message(sub.msg_type, True)
                    if taken is None:
                        break
                    data, info = taken
                    batch.append((info.get('received_timestamp') or time.time_ns(), topic, data,
                                  info.get('source_timestamp') or None))
        if not batch:
            return 0
        batch.sort(key=lambda m: m[0])
        write = self._writer.write
        for log_ns, topic, data, pub_ns in batch:
            if topic not in self._seen:
                self._seen.add(topic)
                self._refresh_offered_qos([topic])   # the sender is discovered by now
            write(topic, data, log_ns, pub_ns)
        return len(batch)

    def run_batches(self, stop: threading.Event) -> None:
        """The ``batch`` executor: batches until ``stop``, then what is still queued."""
        from rclpy.impl.implementation_singleton import rclpy_implementation as _rclpy
        p = self._params
        ws = _rclpy.WaitSet(len(self._subs), 0, 0, 0, 0, 0, self.context.handle)
        self._seen: set[str] = set()
        now = time.monotonic()
        due = {'flush': now + p['flush_period'], 'qos': now + 1.0, 'status': now + p['status_period']}
        while not stop.is_set():
            woke = time.monotonic()
            self._take_batch(ws, SPIN_PERIOD_S)
            now = time.monotonic()
            if p['flush_period'] > 0 and now >= due['flush']:
                self._writer.flush()
                due['flush'] = now + p['flush_period']
            if now >= due['qos']:
                self._refresh_offered_qos()
                due['qos'] = now + 1.0
            if self._status is not None and now >= due['status']:
                self._publish_status()
                due['status'] = now + p['status_period']
            rest = p['batch_period'] - (time.monotonic() - woke)
            if rest > 0:
                stop.wait(rest)
        # Drain: take what is queued (and what is still arriving) until quiet.
        start = last = time.monotonic()
        while time.monotonic() - start < DRAIN_BUDGET_S:
            if self._take_batch(ws, 0.005):
                last = time.monotonic()
            elif time.monotonic() - last >= DRAIN_QUIET_S:
                break

    # -- state and shutdown ---------------------------------------------------------

    @property
    def executor_kind(self) -> str:
        return self._params['executor']

    @property
    def recording(self) -> bool:
        return self._writer is not None and not self._writer.closed

    @property
    def counts(self) -> dict[str, int]:
        return self._writer.counts if self._writer else {}

    @property
    def bag_path(self) -> Path | None:
        return self._writer.path if self._writer else None

    @property
    def matched(self) -> dict[str, int]:
        """Per topic, the publishers its subscription has matched: not the graph's
        count: a publisher is in the graph before the middleware has matched it, and
        what it sends before then is not received."""
        return {name: sub.get_publisher_count() for name, sub in getattr(self, '_subs', ())}

    def status(self) -> dict[str, Any]:
        return {'output': str(self.bag_path), 'recording': self.recording,
                'counts': self.counts, 'matched': self.matched}

    def drain(self, executor: Any, budget_s: float = DRAIN_BUDGET_S,
              quiet_s: float = DRAIN_QUIET_S) -> None:
        """Take what the subscriptions hold already, until quiet or ``budget_s``."""
        if not self._writer:
            return
        start = last_change = time.monotonic()
        last = self._writer.message_count
        while time.monotonic() - start < budget_s:
            executor.spin_once(timeout_sec=0.005)
            now = time.monotonic()
            if self._writer.message_count != last:
                last, last_change = self._writer.message_count, now
            elif now - last_change >= quiet_s:
                break

    def close(self) -> dict[str, int]:
        """Close the bag (summary, footer, metadata.yaml); log and return the counts."""
        if not self._writer or self._writer.closed:
            return self.counts
        self._refresh_offered_qos()
        self._writer.close()
        counts = self._writer.counts
        self.get_logger().info(
            f'recorded {sum(counts.values())} messages to {self._writer.path}: '
            + ', '.join(f'{t}={n}' for t, n in counts.items()))
        return counts


def _make_executor(kind: str, context: Context) -> Any:
    if kind == 'events':
        return EventsExecutor(context=context)
    return SingleThreadedExecutor(context=context)


def main(args: Sequence[str] | None = None) -> int:
    """Entry point of the ``recorder`` executable; returns the exit code.

    Args:
        args: the command line as rclpy.init takes it (program name first);
            default ``sys.argv``.
    """
    stop = threading.Event()

    def on_signal(signum: int, frame: Any) -> None:
        stop.set()

    # Our own handlers, not rclpy's: rclpy's shut the context down at once, before the
    # messages waiting in the subscriptions could be taken.
    previous = {s: signal.signal(s, on_signal) for s in (signal.SIGINT, signal.SIGTERM)}
    try:
        return _run(quote_topics_argument(sys.argv if args is None else args), stop)
    finally:
        for sig, handler in previous.items():
            signal.signal(sig, handler)


def _run(argv: list[str], stop: threading.Event) -> int:
    context = Context()
    try:
        rclpy.init(args=argv, context=context, signal_handler_options=SignalHandlerOptions.NO)
    except Exception as exc:  # rclpy raises RCLError for bad --ros-args
        print(f'recorder: {exc}', file=sys.stderr)
        return 2
    node = None
    try:
        node = Recorder(context=context, stop_event=stop)
        if node.recording and node.executor_kind == 'batch':
            node.run_batches(stop)
        elif node.recording:
            executor = _make_executor(node.executor_kind, context)
            executor.add_node(node)
            while not stop.is_set():
                executor.spin_once(timeout_sec=SPIN_PERIOD_S)
            node.drain(executor)
            executor.remove_node(node)
            executor.shutdown(timeout_sec=0.1)
        return 0
    except (RecorderError, bag.BagError) as exc:
        print(f'recorder: {exc}', file=sys.stderr)
        return 2
    finally:
        if node is not None:
            node.close()
            node.destroy_node()
        rclpy.try_shutdown(context=context)


if __name__ == '__main__':
    sys.exit(main())

"""Writing rosbag2-compatible MCAP bags from raw CDR, and recovering killed ones.

Pure module (no rclpy); the layout and crash-safety rules are in
:mod:`robot_impedance.io.bag`.
"""

from __future__ import annotations

import os
import threading
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import yaml

from robot_impedance.io.bag_format import (
    _MCAP_MAGIC, COMPRESSIONS, DEFAULT_CHUNK_SIZE, METADATA_VERSION, ROS_DISTRO, BagError, BagExistsError,
    _complete_records, _mcap_files, _normalize, bag_is_complete, message_definition, qos_profile_dict, type_hash)
from robot_impedance.io.bag_reader import topic_counts


# --------------------------------------------------------------------------------------
# Writer
# --------------------------------------------------------------------------------------

class _UnbufferedFile:
    """Binary sink writing straight to the file descriptor (no user-space buffer).

    The MCAP writer calls write() a few times per chunk only, so this costs nothing
    and makes every completed chunk survive SIGKILL. Deliberately not an io.RawIOBase:
    the mcap Writer would wrap one in a BufferedWriter.
    """

    def __init__(self, path: Path) -> None:
        self._fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o644)
        self._pos = 0

    def write(self, data: bytes | bytearray | memoryview) -> int:
        view = memoryview(data).cast('B')
        while view:
            n = os.write(self._fd, view)
            view = view[n:]
            self._pos += n
        return len(data)

    def tell(self) -> int:
        return self._pos

    def flush(self) -> None:
        pass

    def close(self) -> None:
        if self._fd >= 0:
            os.close(self._fd)
            self._fd = -1


@dataclass
class _Topic:
    name: str
    msgtype: str
    definition: str
    qos: list[dict[str, Any]]
    type_hash: str
    channel_id: int | None = None  # MCAP channel, registered with the first message
    count: int = 0


class BagWriter:
    """Write a rosbag2 bag (MCAP storage) from serialized CDR messages.

    Usage::

        with BagWriter('bags/run1') as bag:
            bag.add_topic('/joint_states', 'sensor_msgs/msg/JointState')
            bag.write('/joint_states', cdr_bytes, log_time_ns)

    metadata.yaml is written at open, after each :meth:`add_topic` and :meth:`flush`,
    and at :meth:`close`. A topic's MCAP schema and channel records are written with
    its first message (or at close), so that QoS learnt meanwhile through
    :meth:`set_offered_qos` reaches the channel metadata too. Thread-safe (one lock
    around each call).

    Args:
        path: bag directory; must not exist (its parents are created).
        chunk_size: uncompressed bytes per MCAP chunk.
        compression: chunk compression, one of :data:`COMPRESSIONS`.
        file_name: name of the MCAP file in the directory; default ``<dir name>_0.mcap``.

    Raises:
        BagExistsError: ``path`` exists.

    One class over 200 lines, on purpose: open, add_topic, write, flush and close keep
    the MCAP stream and metadata.yaml consistent under one lock.
    """

    def __init__(
        self,
        path: str | os.PathLike[str],
        *,
        chunk_size: int = DEFAULT_CHUNK_SIZE,
        compression: str = 'zstd',
        file_name: str | None = None,
    ) -> None:
        from mcap.writer import CompressionType, Writer

        if compression not in COMPRESSIONS:
            raise BagError(f'compression must be one of {COMPRESSIONS}, got {compression!r}')
        if chunk_size <= 0:
            raise BagError(f'chunk_size must be positive, got {chunk_size}')
        self.path = Path(path)
        try:
            self.path.parent.mkdir(parents=True, exist_ok=True)
            self.path.mkdir()  # atomic: two writers cannot both get the directory
        except FileExistsError:
            raise BagExistsError(
                f'bag directory {str(self.path)!r} exists; refusing to overwrite it') from None
        self._lock = threading.Lock()
        self._relative_file = file_name or f'{self.path.name}_0.mcap'
        self._file = _UnbufferedFile(self.path / self._relative_file)
        kinds = {'none': CompressionType.NONE, 'lz4': CompressionType.LZ4,
                 'zstd': CompressionType.ZSTD}
        self._mcap = Writer(self._file, chunk_size=chunk_size, compression=kinds[compression])
        self._mcap.start(profile='ros2', library=f'robot_impedance.io.bag ({_mcap_version()})')
        self._topics: dict[str, _Topic] = {}
        self._schemas: dict[str, int] = {}
        self._start_ns: int | None = None
        self._end_ns: int | None = None
        self._count = 0
        self._closed = False
        self._write_metadata()

    # -- topics and messages ------------------------------------------------------------

    def add_topic(
        self,
        name: str,
        msgtype: str,
        *,
        offered_qos_profiles: Sequence[Mapping[str, Any]] | None = None,
        definition: str | None = None,
    ) -> None:
        """Declare a topic before writing to it.

        Args:
            name: topic name, e.g. ``/joint_states``.
            msgtype: ``pkg/msg/Name``.
            offered_qos_profiles: the publishers' QoS as :func:`qos_profile_dict` makes
                them (``[]``: none known yet); default one reliable keep-last profile.
            definition: full ros2msg text; default :func:`message_definition`.
        """
        msgtype = _normalize(msgtype)
        text = definition if definition is not None else message_definition(msgtype)
        digest = type_hash(msgtype, text)
        if offered_qos_profiles is None:
            offered_qos_profiles = [qos_profile_dict()]
        qos = [dict(q) for q in offered_qos_profiles]
        with self._lock:
            self._check_open()
            if name in self._topics:
                raise BagError(f'topic {name} was added already')
            self._topics[name] = _Topic(name, msgtype, text, qos, digest)
            self._write_metadata()

    def set_offered_qos(
        self, name: str, offered_qos_profiles: Sequence[Mapping[str, Any]],
    ) -> None:
        """Replace the offered QoS profiles of a topic (publishers discovered late).

        They go to metadata.yaml, and to the MCAP channel if no message was written yet.
        """
        with self._lock:
            self._check_open()
            self._entry(name).qos = [dict(q) for q in offered_qos_profiles]

    def _entry(self, name: str) -> _Topic:
        try:
            return self._topics[name]
        except KeyError:
            raise BagError(f'topic {name} was not added to the bag') from None

    def _register(self, entry: _Topic) -> int:
        if entry.msgtype not in self._schemas:
            self._schemas[entry.msgtype] = self._mcap.register_schema(
                name=entry.msgtype, encoding='ros2msg', data=entry.definition.encode())
        entry.channel_id = self._mcap.register_channel(
            topic=entry.name,
            message_encoding='cdr',
            schema_id=self._schemas[entry.msgtype],
            metadata={
                'offered_qos_profiles': yaml.safe_dump(entry.qos, sort_keys=False),
                'topic_type_hash': entry.type_hash,
            },
        )
        return entry.channel_id

    def write(
        self,
        topic: str,
        data: bytes | bytearray | memoryview,
        log_time_ns: int,
        publish_time_ns: int | None = None,
    ) -> None:
        """Append one serialized (CDR) message of a declared topic.

        Args:
            topic: a topic passed to :meth:`add_topic`.
            data: the CDR bytes (encapsulation header included), as rclpy raw takes them.
            log_time_ns: receive time, ns.
            publish_time_ns: publisher's send time, ns; default ``log_time_ns``.
        """
        with self._lock:
            self._check_open()
            entry = self._entry(topic)
            channel_id = entry.channel_id
            if channel_id is None:
                channel_id = self._register(entry)
            entry.count += 1
            self._mcap.add_message(
                channel_id=channel_id,
                log_time=log_time_ns,
                data=data if isinstance(data, bytes) else bytes(data),
                publish_time=log_time_ns if publish_time_ns is None else publish_time_ns,
                sequence=entry.count & 0xFFFFFFFF,
            )
            self._count += 1
            if self._start_ns is None or log_time_ns < self._start_ns:
                self._start_ns = log_time_ns
            if self._end_ns is None or log_time_ns > self._end_ns:
                self._end_ns = log_time_ns

    def flush(self) -> None:
        """Close the chunk in progress, hand it to the OS, and rewrite metadata.yaml."""
        with self._lock:
            self._check_open()
            self._mcap.flush()
            self._write_metadata()

    def close(self) -> None:
        """Write the last chunk, the MCAP summary and footer, and the final metadata.yaml.

        Idempotent.
        """
        with self._lock:
            if self._closed:
                return
            self._closed = True
            try:
                for entry in self._topics.values():
                    if entry.channel_id is None:
                        self._register(entry)  # listed in the summary, without messages
                self._mcap.add_metadata('rosbag2', {'ROS_DISTRO': ROS_DISTRO})
                self._mcap.finish()
            finally:
                self._file.close()
            self._write_metadata()

    # -- state ------------------------------------------------------------------------

    @property
    def counts(self) -> dict[str, int]:
        """Messages written per topic so far."""
        with self._lock:
            return {t.name: t.count for t in self._topics.values()}

    @property
    def message_count(self) -> int:
        return self._count

    @property
    def closed(self) -> bool:
        return self._closed

    def __enter__(self) -> BagWriter:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def _check_open(self) -> None:
        if self._closed:
            raise BagError(f'bag {self.path} is closed')

    def _write_metadata(self) -> None:
        start = self._start_ns or 0
        duration = (self._end_ns - self._start_ns) if self._start_ns is not None else 0
        _write_metadata_yaml(
            self.path,
            topics=[
                (t.name, t.msgtype, t.qos, t.type_hash, t.count) for t in self._topics.values()],
            relative_file=self._relative_file,
            start_ns=start,
            duration_ns=duration,
            message_count=self._count,
        )


def _mcap_version() -> str:
    from mcap.writer import LIBRARY_IDENTIFIER
    return LIBRARY_IDENTIFIER


def _write_metadata_yaml(
    path: Path,
    *,
    topics: Iterable[tuple[str, str, list[dict[str, Any]], str, int]],
    relative_file: str,
    start_ns: int,
    duration_ns: int,
    message_count: int,
) -> None:
    """Write ``metadata.yaml`` atomically (temp file + rename: a reader never sees half)."""
    info = {
        'version': METADATA_VERSION,
        'storage_identifier': 'mcap',
        'duration': {'nanoseconds': int(duration_ns)},
        'starting_time': {'nanoseconds_since_epoch': int(start_ns)},
        'message_count': int(message_count),
        'topics_with_message_count': [
            {
                'topic_metadata': {
                    'name': name,
                    'type': msgtype,
                    'serialization_format': 'cdr',
                    'offered_qos_profiles': qos,
                    'type_description_hash': digest,
                },
                'message_count': int(count),
            }
            for name, msgtype, qos, digest, count in topics
        ],
        'compression_format': '',
        'compression_mode': '',
        'relative_file_paths': [relative_file],
        'files': [{
            'path': relative_file,
            'starting_time': {'nanoseconds_since_epoch': int(start_ns)},
            'duration': {'nanoseconds': int(duration_ns)},
            'message_count': int(message_count),
        }],
        'custom_data': {},
        'ros_distro': ROS_DISTRO,
    }
    tmp = path / '.metadata.yaml.tmp'
    # The C emitter when PyYAML has it: the recorder rewrites this file every
    # flush_period, and the pure-Python one took ~87 ms of its time each time.
    dumper = getattr(yaml, 'CSafeDumper', yaml.SafeDumper)
    tmp.write_text(yaml.dump({'rosbag2_bagfile_information': info}, Dumper=dumper, sort_keys=False))
    os.replace(tmp, path / 'metadata.yaml')


# --------------------------------------------------------------------------------------
# Recovery
# --------------------------------------------------------------------------------------

def recover_bag(path: str | os.PathLike[str]) -> dict[str, int]:
    """Make a bag whose writer died readable again, in place; return the per-topic counts.

    Reads the MCAP file record by record up to the first incomplete record (the
    chunk being written when the writer died) and rewrites a complete MCAP file
    and metadata.yaml holding every message read. Topics declared in the old
    metadata.yaml but without a surviving channel record are kept with 0 messages.
    The damaged file is kept beside it as ``<name>.truncated``. A complete bag is
    left alone.

    Raises:
        BagError: not exactly one MCAP file, or it lacks the MCAP magic.
    """
    from mcap.records import Channel, Message, Schema

    path = Path(path)
    if bag_is_complete(path):
        return topic_counts(path)
    files = _mcap_files(path)
    if len(files) != 1 or not files[0].is_file():
        raise BagError(f'{path}: expected exactly one MCAP file, found {files}')
    damaged = files[0]
    with open(damaged, 'rb') as f:
        if f.read(8) != _MCAP_MAGIC:
            raise BagError(f'{damaged} does not start like an MCAP file: nothing to recover')

    declared: dict[str, tuple[str, list[dict[str, Any]]]] = {}
    meta = path / 'metadata.yaml'
    if meta.is_file():
        info = yaml.safe_load(meta.read_text())['rosbag2_bagfile_information']
        for entry in info.get('topics_with_message_count', []):
            tm = entry['topic_metadata']
            declared[tm['name']] = (tm['type'], tm.get('offered_qos_profiles') or [])

    tmp_dir = path.with_name(path.name + '.recovering')
    if tmp_dir.exists():
        raise BagExistsError(f'{tmp_dir} exists: a previous recovery was interrupted')
    schemas: dict[int, Schema] = {}
    channels: dict[int, str] = {}
    writer = BagWriter(tmp_dir, file_name=damaged.name)
    try:
        with open(damaged, 'rb') as stream:
            for record in _complete_records(stream):
                if isinstance(record, Schema):
                    schemas[record.id] = record
                elif isinstance(record, Channel):
                    if record.topic not in writer.counts:
                        schema = schemas[record.schema_id]
                        qos_text = record.metadata.get('offered_qos_profiles', '')
                        writer.add_topic(
                            record.topic, schema.name,
                            offered_qos_profiles=yaml.safe_load(qos_text) if qos_text else [],
                            definition=schema.data.decode())
                    channels[record.id] = record.topic
                elif isinstance(record, Message) and record.channel_id in channels:
                    writer.write(channels[record.channel_id], record.data,
                                 record.log_time, record.publish_time)
        for name, (msgtype, qos) in declared.items():
            if name not in writer.counts:
                writer.add_topic(name, msgtype, offered_qos_profiles=qos)
        writer.close()
        counts = writer.counts
        os.replace(damaged, damaged.with_name(damaged.name + '.truncated'))
        os.replace(tmp_dir / damaged.name, damaged)
        os.replace(tmp_dir / 'metadata.yaml', meta)
    finally:
        writer.close()
        for leftover in tmp_dir.glob('*'):
            leftover.unlink()
        tmp_dir.rmdir()
    return counts

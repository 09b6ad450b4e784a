"""rosbag2-compatible MCAP bags: a writer for raw CDR messages and reading helpers.

Pure module (no rclpy): the recorder node hands it serialized bytes, the report
tool and the tests read bags back through rosbags.

A bag is a directory, exactly as rosbag2 (Jazzy) lays it out::

    <dir>/metadata.yaml        rosbag2 metadata, version 9, storage_identifier mcap
    <dir>/<dir name>_0.mcap    chunked MCAP, profile ros2, ros2msg schemas, cdr messages

The schemas are full message definitions: the ``.msg`` text of the type followed by
the text of every type it depends on, each behind a separator line of 80 ``=`` and a
``MSG: pkg/Type`` line, the concatenation rosbag2 and Foxglove expect.

Crash safety: the MCAP file is written without a user-space buffer, so every chunk
that the writer has completed is in the operating system's hands and survives
SIGKILL of the writing process. Such a bag lacks the MCAP summary and footer; the
readers here refuse it with a hint, and :func:`recover_bag` rewrites it, keeping
every message of every complete chunk.

Times are integer nanoseconds. Log time is the receive time (the recorder's node
clock, so sim time when use_sim_time is set); publish time is the publisher's
source timestamp when known, else the log time.
"""

from __future__ import annotations

import functools
import os
import re
import sys
import threading
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import yaml

__all__ = [
    'BagError',
    'BagExistsError',
    'BagIncompleteError',
    'BagWriter',
    'COMPRESSIONS',
    'DEFAULT_CHUNK_SIZE',
    'JointStateSeries',
    'bag_is_complete',
    'joint_state_series',
    'message_definition',
    'qos_profile_dict',
    'read_bag',
    'read_joint_states',
    'recover_bag',
    'topic_counts',
    'topic_stamps',
    'topic_types',
    'type_hash',
]

DEFAULT_CHUNK_SIZE = 1024 * 1024
"""Bytes of uncompressed messages after which a chunk is closed and written."""

COMPRESSIONS = ('none', 'lz4', 'zstd')

ROS_DISTRO = 'jazzy'
METADATA_VERSION = 9
_MCAP_MAGIC = b'\x89MCAP0\r\n'
_SEPARATOR = '=' * 80
# rmw's RMW_DURATION_INFINITE as rosbag2 writes it: {sec: INT64_MAX // 1e9, nsec: rest}.
_INFINITE = {'sec': 9223372036, 'nsec': 854775807}
_PRIMITIVES = frozenset({
    'bool', 'byte', 'char', 'float32', 'float64', 'int8', 'uint8', 'int16', 'uint16',
    'int32', 'uint32', 'int64', 'uint64', 'string', 'wstring',
})


class BagError(Exception):
    """A bag cannot be written or read as asked."""


class BagExistsError(BagError, FileExistsError):
    """The bag directory exists already; bags are never overwritten."""


class BagIncompleteError(BagError):
    """An MCAP file lacks its footer (writer killed); see :func:`recover_bag`."""


# --------------------------------------------------------------------------------------
# Message definitions
# --------------------------------------------------------------------------------------

def _split_type(msgtype: str) -> tuple[str, str]:
    """``pkg/msg/Name`` or ``pkg/Name`` -> ``(pkg, Name)``."""
    parts = msgtype.strip().split('/')
    if len(parts) == 3 and parts[1] == 'msg':
        return parts[0], parts[2]
    if len(parts) == 2:
        return parts[0], parts[1]
    raise BagError(f'message type {msgtype!r} is not of the form pkg/msg/Name')


def _share_dirs() -> list[Path]:
    """Install prefixes' share/ folders: AMENT_PREFIX_PATH first, then this Python's.

    The PyPI ROS wheels install the interface packages' ``.msg`` files under
    ``sys.prefix/share/<pkg>/msg`` without setting AMENT_PREFIX_PATH.
    """
    prefixes = [p for p in os.environ.get('AMENT_PREFIX_PATH', '').split(os.pathsep) if p]
    prefixes += [sys.prefix, sys.base_prefix]
    seen: list[Path] = []
    for prefix in prefixes:
        share = Path(prefix, 'share')
        if share.is_dir() and share not in seen:
            seen.append(share)
    return seen


def _find_msg_file(pkg: str, name: str) -> Path | None:
    for share in _share_dirs():
        candidate = share / pkg / 'msg' / f'{name}.msg'
        if candidate.is_file():
            return candidate
    return None


_ARRAY_SUFFIX = re.compile(r'\[[^\]]*\]$')


def _msg_dependencies(text: str, pkg: str) -> list[str]:
    """Complex field types of a ``.msg`` text, as ``pkg/Name``, in order of appearance."""
    deps: list[str] = []
    for raw_line in text.splitlines():
        line = raw_line.split('#', 1)[0].strip()
        if not line:
            continue
        fieldtype = line.split()[0]
        if '=' in line.split(None, 1)[-1] and fieldtype.split('<=')[0] in _PRIMITIVES:
            continue  # a constant: always of a primitive type
        fieldtype = _ARRAY_SUFFIX.sub('', fieldtype).split('<=')[0]
        if fieldtype in _PRIMITIVES:
            continue
        if '/' in fieldtype:
            dep_pkg, dep_name = _split_type(fieldtype)
        elif fieldtype == 'Header' and _find_msg_file(pkg, 'Header') is None:
            dep_pkg, dep_name = 'std_msgs', 'Header'  # ROS 1 shorthand
        else:
            dep_pkg, dep_name = pkg, fieldtype
        dep = f'{dep_pkg}/{dep_name}'
        if dep not in deps:
            deps.append(dep)
    return deps


def _definition_from_msg_files(msgtype: str) -> str | None:
    """The ``.msg`` texts of the type and its dependencies, joined; None if one is missing."""
    pkg, name = _split_type(msgtype)
    root = _find_msg_file(pkg, name)
    if root is None:
        return None
    root_text = root.read_text()
    sections: list[str] = [root_text]
    done = {f'{pkg}/{name}'}
    todo = _msg_dependencies(root_text, pkg)
    while todo:
        dep = todo.pop(0)
        if dep in done:
            continue
        done.add(dep)
        dep_pkg, dep_name = _split_type(dep)
        path = _find_msg_file(dep_pkg, dep_name)
        if path is None:
            return None
        text = path.read_text()
        sections.append(f'{_SEPARATOR}\nMSG: {dep}\n{text}')
        todo += [d for d in _msg_dependencies(text, dep_pkg) if d not in done]
    return ''.join(s if s.endswith('\n') else s + '\n' for s in sections)


def _definition_from_typestore(msgtype: str) -> str | None:
    from rosbags.typesys import Stores, get_typestore

    store = get_typestore(Stores.ROS2_JAZZY)
    normalized = _normalize(msgtype)
    if normalized not in store.fielddefs:
        return None
    return store.generate_msgdef(normalized, ros_version=2)[0]


def _parse_definition(msgtype: str, text: str) -> Any:
    """A rosbags typestore holding the types of ``text``; raises BagError if it does not parse."""
    from rosbags.typesys import Stores, get_types_from_msg, get_typestore

    store = get_typestore(Stores.EMPTY)
    try:
        store.register(get_types_from_msg(text, _normalize(msgtype)))
    except Exception as exc:  # rosbags raises several error types from its parser
        raise BagError(f'message definition of {msgtype} does not parse: {exc}') from exc
    return store


def _normalize(msgtype: str) -> str:
    pkg, name = _split_type(msgtype)
    return f'{pkg}/msg/{name}'


@functools.lru_cache(maxsize=None)
def message_definition(msgtype: str) -> str:
    """Full ros2msg definition of ``msgtype`` (``pkg/msg/Name``), as rosbag2 embeds it.

    Read from the installed ``.msg`` files (comments and defaults kept); falls back to
    rosbags' Jazzy typestore (normalized text) for types without ``.msg`` files.
    The result is checked to parse with rosbags.

    Raises:
        BagError: the type is unknown or its definition does not parse.
    """
    text = _definition_from_msg_files(msgtype) or _definition_from_typestore(msgtype)
    if text is None:
        raise BagError(
            f'no message definition for {msgtype}: no .msg file under '
            f'{[str(s) for s in _share_dirs()]} and not in the rosbags Jazzy typestore')
    _parse_definition(msgtype, text)
    return text


@functools.lru_cache(maxsize=None)
def type_hash(msgtype: str, definition: str | None = None) -> str:
    """RIHS01 type hash (as in Jazzy's ``type_description_hash``) computed from the definition."""
    text = definition if definition is not None else message_definition(msgtype)
    return _parse_definition(msgtype, text).hash_rihs01(_normalize(msgtype))


# --------------------------------------------------------------------------------------
# QoS
# --------------------------------------------------------------------------------------

def _duration(ns: int | None) -> dict[str, int]:
    if ns is None or ns <= 0 or ns >= 2**63 - 1:
        return dict(_INFINITE)
    return {'sec': ns // 1_000_000_000, 'nsec': ns % 1_000_000_000}


def qos_profile_dict(
    *,
    history: str = 'keep_last',
    depth: int = 1000,
    reliability: str = 'reliable',
    durability: str = 'volatile',
    deadline_ns: int | None = None,
    lifespan_ns: int | None = None,
    liveliness: str = 'automatic',
    liveliness_lease_duration_ns: int | None = None,
    avoid_ros_namespace_conventions: bool = False,
) -> dict[str, Any]:
    """One offered QoS profile in rosbag2 metadata version 9 form (enum names in lower case).

    Durations in ns; ``None``, 0 or INT64_MAX mean infinite (rmw's default).
    """
    return {
        'history': history.lower(),
        'depth': int(depth),
        'reliability': reliability.lower(),
        'durability': durability.lower(),
        'deadline': _duration(deadline_ns),
        'lifespan': _duration(lifespan_ns),
        'liveliness': liveliness.lower(),
        'liveliness_lease_duration': _duration(liveliness_lease_duration_ns),
        'avoid_ros_namespace_conventions': bool(avoid_ros_namespace_conventions),
    }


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
# Completeness and recovery
# --------------------------------------------------------------------------------------

def _mcap_files(path: Path) -> list[Path]:
    meta = path / 'metadata.yaml'
    if meta.is_file():
        info = yaml.safe_load(meta.read_text())['rosbag2_bagfile_information']
        return [path / Path(p).name for p in info['relative_file_paths']]
    return sorted(path.glob('*.mcap'))


def _file_complete(file: Path) -> bool:
    try:
        with open(file, 'rb') as f:
            if f.read(8) != _MCAP_MAGIC:
                return False
            f.seek(0, os.SEEK_END)
            if f.tell() < 16 + 37:
                return False
            f.seek(-8, os.SEEK_END)
            return f.read(8) == _MCAP_MAGIC
    except OSError:
        return False


def bag_is_complete(path: str | os.PathLike[str]) -> bool:
    """True if the bag has metadata.yaml and every MCAP file ends with its footer."""
    path = Path(path)
    files = _mcap_files(path)
    return (path / 'metadata.yaml').is_file() and bool(files) and all(
        _file_complete(f) for f in files)


def _complete_records(stream: Any) -> Iterable[Any]:
    """MCAP records of a stream, chunks opened, up to the first one that cannot be read."""
    from mcap.stream_reader import StreamReader

    records = iter(StreamReader(stream, skip_magic=False).records)
    while True:
        try:
            record = next(records)
        except StopIteration:
            return
        except Exception:  # noqa: BLE001  the torn tail: EndOfFile, a bad length, bad data
            return
        yield record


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


# --------------------------------------------------------------------------------------
# Reading
# --------------------------------------------------------------------------------------

def _check_readable(path: Path) -> None:
    if not (path / 'metadata.yaml').is_file():
        raise BagError(f'{path} is not a rosbag2 directory (no metadata.yaml)')
    if not bag_is_complete(path):
        raise BagIncompleteError(
            f'{path}: MCAP file has no footer (its writer was killed); '
            f'robot_impedance.io.bag.recover_bag({str(path)!r}) makes it readable')


def read_bag(
    path: str | os.PathLike[str],
    topics: Iterable[str] | None = None,
) -> dict[str, list[tuple[int, Any]]]:
    """Decode a bag with rosbags' AnyReader, using the definitions embedded in it.

    Returns:
        ``{topic: [(log_time_ns, message), ...]}`` in log-time order, every topic of the
        bag (or of ``topics``) listed, including those without messages. Messages are
        rosbags dataclasses with the fields of the ROS message (arrays as numpy).
    """
    from rosbags.highlevel import AnyReader

    path = Path(path)
    _check_readable(path)
    wanted = None if topics is None else set(topics)
    out: dict[str, list[tuple[int, Any]]] = {}
    with AnyReader([path]) as reader:
        conns = [c for c in reader.connections if wanted is None or c.topic in wanted]
        for c in conns:
            out.setdefault(c.topic, [])
        if wanted is not None and (missing := wanted - out.keys()):
            have = sorted({c.topic for c in reader.connections})
            raise BagError(f'{path}: no topic {sorted(missing)} (has {have})')
        if not conns:
            return out  # an empty connection list would mean "all" to rosbags
        store = reader.typestore
        for conn, t_ns, raw in reader.messages(connections=conns):
            out[conn.topic].append((t_ns, _deserialize(store, raw, conn.msgtype)))
    return out


def _deserialize(store: Any, raw: bytes, msgtype: str) -> Any:
    """CDR bytes -> rosbags message, tolerating trailing bytes.

    rosbags refuses more than 3 bytes after the message. Bytes taken from the wire
    have none, but rclpy.serialization.serialize_message of a message with an empty
    float64 sequence returns its size estimate, i.e. up to 8 bytes of trailing
    garbage; such bytes written to a bag are still one valid message.
    """
    from rosbags.serde import SerdeError

    try:
        return store.deserialize_cdr(raw, msgtype)
    except SerdeError as exc:
        if 'size mismatch' not in str(exc) or raw[1] != 1:  # only little-endian CDR here
            raise
        msgdef = store.get_msgdef(msgtype)
        return msgdef.deserialize_cdr_le(raw[4:], 0, msgdef.cls, store)[0]


def topic_counts(path: str | os.PathLike[str]) -> dict[str, int]:
    """``{topic: message count}`` as rosbags' Reader reports them."""
    from rosbags.rosbag2 import Reader

    path = Path(path)
    _check_readable(path)
    with Reader(path) as reader:
        return {name: info.msgcount for name, info in reader.topics.items()}


def _stamp_offset(store: Any, msgtype: str) -> bool:
    """Whether a message of ``msgtype`` begins with a builtin_interfaces/Time (a
    std_msgs/Header, or rosgraph_msgs/Clock's clock): its CDR then holds the stamp
    at bytes 4..12 (after the 4-byte encapsulation header), sec int32, nanosec uint32."""
    fields = store.fielddefs.get(msgtype)
    if not fields or not fields[1]:
        return False
    first = fields[1][0][1]
    name = first[1] if isinstance(first, tuple) and len(first) > 1 else None
    name = name[0] if isinstance(name, tuple) else name
    if name == 'std_msgs/msg/Header':
        return True
    return name == 'builtin_interfaces/msg/Time'


def topic_stamps(path: str | os.PathLike[str]) -> dict[str, tuple[np.ndarray, np.ndarray | None]]:
    """``{topic: (log times ns, header stamps ns or None)}`` of every topic, in log
    order, read from the raw CDR without decoding the messages. The stamp is the
    message's own time (the simulated time the publisher stamped), None for a type
    without a header."""
    from rosbags.highlevel import AnyReader

    path = Path(path)
    _check_readable(path)
    log: dict[str, list[int]] = {}
    stamps: dict[str, list[int] | None] = {}
    with AnyReader([path]) as reader:
        store = reader.typestore
        for c in reader.connections:
            log.setdefault(c.topic, [])
            stamps.setdefault(c.topic, [] if _stamp_offset(store, c.msgtype) else None)
        if reader.connections:
            for conn, t_ns, raw in reader.messages():
                log[conn.topic].append(t_ns)
                st = stamps[conn.topic]
                if st is not None:
                    little = raw[1] == 1
                    sec = int.from_bytes(raw[4:8], 'little' if little else 'big', signed=True)
                    nsec = int.from_bytes(raw[8:12], 'little' if little else 'big')
                    st.append(sec * 1_000_000_000 + nsec)
    return {t: (np.asarray(log[t], dtype=np.int64),
                None if stamps[t] is None else np.asarray(stamps[t], dtype=np.int64)) for t in log}


def topic_types(path: str | os.PathLike[str]) -> dict[str, str]:
    """``{topic: 'pkg/msg/Type'}``."""
    from rosbags.rosbag2 import Reader

    path = Path(path)
    _check_readable(path)
    with Reader(path) as reader:
        return {name: info.msgtype for name, info in reader.topics.items()}


# --------------------------------------------------------------------------------------
# JointState series
# --------------------------------------------------------------------------------------

@dataclass(frozen=True)
class JointStateSeries:
    """JointState messages of one topic as arrays, joints in the order of ``names``.

    Attributes:
        names: joint names, the columns of the arrays.
        t_ns: (N,) int64 log (receive) time, ns.
        stamp_ns: (N,) int64 header stamp, ns.
        position: (N, J) rad or m; NaN where a message lacks the joint or the field.
        velocity: (N, J) rad/s or m/s; NaN likewise.
        effort: (N, J) N m or N; NaN likewise.
        refused: messages left out because their joint names were not ``names``
            (another robot's graph on the topic): counted, never a row.
    """

    names: tuple[str, ...]
    t_ns: np.ndarray
    stamp_ns: np.ndarray
    position: np.ndarray
    velocity: np.ndarray
    effort: np.ndarray
    refused: int = 0

    def __len__(self) -> int:
        return int(self.t_ns.shape[0])

    def seconds(self, t0_ns: int | None = None) -> np.ndarray:
        """Log time in s relative to ``t0_ns`` (default: the first sample)."""
        if t0_ns is None:
            t0_ns = int(self.t_ns[0]) if len(self) else 0
        return (self.t_ns - t0_ns).astype(np.float64) * 1e-9

    def sim_seconds(self) -> np.ndarray:
        """Header stamps in s: the simulated time of each sample (stamps count from
        the simulation's start, 0)."""
        return self.stamp_ns.astype(np.float64) * 1e-9

    def column(self, joint: str) -> int:
        """Index of ``joint`` in the arrays."""
        try:
            return self.names.index(joint)
        except ValueError:
            raise KeyError(f'no joint {joint!r} in {self.names}') from None


def joint_state_series(
    samples: Sequence[tuple[int, Any]],
    names: Sequence[str] | None = None,
    *,
    expect: Sequence[str] | None = None,
    strict: bool = True,
) -> JointStateSeries:
    """Turn ``[(t_ns, JointState), ...]`` into arrays, matching joints by name.

    Args:
        samples: as :func:`read_bag` returns for one topic; messages need ``header``,
            ``name``, ``position``, ``velocity``, ``effort``.
        names: columns wanted; default every joint in order of first appearance.
        expect: the joint names a message must carry, exactly (as a set): the
            robot's. Default ``names`` when ``strict``. A message with other names
            (another robot's joint_states: a foreign graph on the topic) is refused:
            no row, counted in ``refused``; a foreign graph can then never turn
            into a number.
        strict: False and no ``expect``: every message gives a row, NaN in the
            joints it lacks.
    """
    refused = 0
    if expect is None and strict and names is not None:
        expect = names
    if expect is not None:
        want = frozenset(str(n) for n in expect)
        kept = [(t, m) for t, m in samples
                if len(m.name) == len(want) and frozenset(str(n) for n in m.name) == want]
        refused = len(samples) - len(kept)
        samples = kept
    if names is None:
        seen: dict[str, None] = {}
        for _, msg in samples:
            for n in msg.name:
                seen.setdefault(str(n), None)
        names = list(seen)
    names = tuple(str(n) for n in names)
    n_rows, n_cols = len(samples), len(names)
    arrays = {f: np.full((n_rows, n_cols), np.nan) for f in ('position', 'velocity', 'effort')}
    t_ns = np.empty(n_rows, dtype=np.int64)
    stamp_ns = np.empty(n_rows, dtype=np.int64)
    for row, (t, msg) in enumerate(samples):
        t_ns[row] = t
        stamp_ns[row] = int(msg.header.stamp.sec) * 1_000_000_000 + int(msg.header.stamp.nanosec)
        index = {str(n): i for i, n in enumerate(msg.name)}
        cols = [(c, index[n]) for c, n in enumerate(names) if n in index]
        if not cols:
            continue
        dst = np.array([c for c, _ in cols])
        src = np.array([i for _, i in cols])
        for field, arr in arrays.items():
            values = np.asarray(getattr(msg, field), dtype=np.float64)
            ok = src < values.shape[0]  # an empty or short field stays NaN
            arr[row, dst[ok]] = values[src[ok]]
    return JointStateSeries(names, t_ns, stamp_ns, arrays['position'], arrays['velocity'],
                            arrays['effort'], refused)


def read_joint_states(
    path: str | os.PathLike[str],
    topic: str,
    names: Sequence[str] | None = None,
    *,
    expect: Sequence[str] | None = None,
) -> JointStateSeries:
    """:func:`joint_state_series` of one JointState topic of a bag (messages whose
    joint names are not ``expect``, default ``names``, refused and counted)."""
    return joint_state_series(read_bag(path, [topic])[topic], names, expect=expect)

"""The rosbag2 (Jazzy) MCAP bag format: constants, errors, message definitions, QoS.

Pure module. :mod:`robot_impedance.io.bag` describes the layout and re-exports the
public names; :mod:`~robot_impedance.io.bag_writer` writes bags and
:mod:`~robot_impedance.io.bag_reader` reads them.
"""

from __future__ import annotations

import functools
import os
import re
import sys
from collections.abc import Iterable
from pathlib import Path
from typing import Any

import yaml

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
# Completeness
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

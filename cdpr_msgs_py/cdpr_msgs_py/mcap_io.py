"""
Write ROS 2 MCAP recordings the way rosbag2 (Jazzy, ``-s mcap``) does, with exact CDR.

Writing (``McapWriter``, on the ``rosbags`` library's rosbag2 writer): header
profile ``ros2``; one schema per message type, encoding ``ros2msg``, name
``pkg/msg/Type``, text = the installed ``.msg`` file followed by every
dependency definition after a line of 80 ``=`` and ``MSG: pkg/Type``
(rosbag2's ``LocalMessageDefinitionSource`` layout; a type with no ``.msg``
falls back to ``ros2idl`` with ``IDL: pkg/msg/Type`` sections); message
encoding ``cdr``; channel metadata ``offered_qos_profiles`` in rosbag2's YAML
form (metadata version 9: policy names as strings, durations as
``{sec, nsec}``); zstd-compressed chunks; rosbag2's ``rosbag2`` metadata
record.

Every message is exactly its CDR serialization (``canonical_cdr``): rclpy
7.1.6's ``serialize_message`` returns 8 bytes of uninitialized memory after
a JointState and leaves the alignment padding inside messages uninitialized
too, so its bytes are decoded with ``rosbags`` (against the definition written
in the file) and serialized again by ``rosbags``: exact length, zero padding,
the same bytes for the same message, accepted by the strict decoder.

Reading bags of every form is :mod:`cdpr_msgs_py.bags`. The QoS and type
helpers here are shared by both.
"""
from __future__ import annotations

import importlib
import os
from pathlib import Path
import re
import shutil
import sys
from typing import Sequence

import yaml

MCAP_MAGIC = b'\x89MCAP0\r\n'
SEPARATOR = '=' * 80
PROFILE = 'ros2'
SCHEMA_ENCODING_MSG = 'ros2msg'
SCHEMA_ENCODING_IDL = 'ros2idl'
MESSAGE_ENCODING = 'cdr'
QOS_METADATA_KEY = 'offered_qos_profiles'

#: What Fast DDS reports for an unset deadline / lifespan / lease (RMW_DURATION_INFINITE).
INFINITE_DURATION = {'sec': 9223372036, 'nsec': 854775807}

_PRIMITIVES = {'bool', 'byte', 'char', 'float32', 'float64', 'int8', 'uint8', 'int16',
               'uint16', 'int32', 'uint32', 'int64', 'uint64', 'string', 'wstring',
               'time', 'duration'}
_TYPE_RE = re.compile(r'^([A-Za-z0-9_]+)/(?:msg/)?([A-Za-z0-9_]+)$')
_IDL_INCLUDE_RE = re.compile(r'(?:^|\n)#include\s+(?:"|<)([a-zA-Z0-9_/]+)\.idl(?:"|>)')


# ---------------------------------------------------------------------------
# errors
class McapIOError(Exception):
    """Any problem reading or writing a recording; the message names the file."""


class McapFileError(McapIOError):
    """The file is missing, not MCAP, truncated or corrupt."""


class MessageTypeError(McapIOError):
    """A message type cannot be imported (or its definition cannot be found)."""


# ---------------------------------------------------------------------------
# type names, classes and definitions
def split_type_name(type_name: str) -> tuple[str, str]:
    """``'pkg/msg/Type'`` or ``'pkg/Type'`` -> ``('pkg', 'Type')``."""
    m = _TYPE_RE.match(type_name.strip())
    if not m:
        raise MessageTypeError(
            f"message type name {type_name!r} is not of the form 'pkg/msg/Type'")
    return m.group(1), m.group(2)


def normalize_type_name(type_name: str) -> str:
    """``'pkg/Type'`` or ``'pkg/msg/Type'`` -> ``'pkg/msg/Type'``."""
    pkg, name = split_type_name(type_name)
    return f'{pkg}/msg/{name}'


def type_name_of(msg_or_class) -> str:
    """``'pkg/msg/Type'`` of a generated ROS 2 message instance or class."""
    cls = msg_or_class if isinstance(msg_or_class, type) else type(msg_or_class)
    pkg = cls.__module__.split('.')[0]
    return f'{pkg}/msg/{cls.__name__}'


def get_message_class(type_name: str):
    """Import the Python class of ``pkg/msg/Type`` (no rosidl_runtime_py needed)."""
    pkg, name = split_type_name(type_name)
    try:
        module = importlib.import_module(f'{pkg}.msg')
    except Exception as exc:  # ImportError, or a broken typesupport library
        raise MessageTypeError(
            f"message type '{type_name}' cannot be loaded: no importable Python package "
            f"'{pkg}.msg' ({exc.__class__.__name__}: {exc})") from None
    cls = getattr(module, name, None)
    if cls is None or not isinstance(cls, type):
        raise MessageTypeError(f"message type '{type_name}' cannot be loaded: "
                               f"package '{pkg}' has no message '{name}'")
    return cls


def _share_dirs() -> list[Path]:
    """Candidate ``share/`` directories: AMENT_PREFIX_PATH entries, then sys.prefix."""
    dirs: list[Path] = []
    for prefix in os.environ.get('AMENT_PREFIX_PATH', '').split(os.pathsep):
        if prefix:
            dirs.append(Path(prefix) / 'share')
    for prefix in (sys.prefix, sys.base_prefix):
        dirs.append(Path(prefix) / 'share')
    seen, out = set(), []
    for d in dirs:
        if d not in seen:
            seen.add(d)
            out.append(d)
    return out


def find_interface_file(pkg: str, name: str, ext: str = 'msg') -> Path | None:
    """Path of ``<share>/<pkg>/msg/<name>.<ext>`` or None."""
    try:  # ament index first, when it is set up (a sourced ROS install)
        from ament_index_python.packages import get_package_share_directory
        if os.environ.get('AMENT_PREFIX_PATH'):
            p = Path(get_package_share_directory(pkg)) / 'msg' / f'{name}.{ext}'
            if p.is_file():
                return p
    except Exception:
        pass
    for share in _share_dirs():
        p = share / pkg / 'msg' / f'{name}.{ext}'
        if p.is_file():
            return p
    # last resort: next to the imported Python package (<prefix>/lib/pythonX/site-packages/pkg)
    try:
        module = importlib.import_module(pkg)
        for base in getattr(module, '__path__', []):
            prefix = Path(base).resolve().parents[3]
            p = prefix / 'share' / pkg / 'msg' / f'{name}.{ext}'
            if p.is_file():
                return p
    except Exception:
        pass
    return None


def _msg_dependencies(text: str, package: str) -> list[str]:
    """Non-primitive field types of a .msg text, as ``pkg/Type``, sorted (rosbag2 order)."""
    deps = set()
    for raw in text.splitlines():
        line = raw.split('#', 1)[0].strip()
        if not line:
            continue
        parts = line.split()
        if len(parts) < 2:
            continue
        # constants ('uint8 FOO=1') always have primitive types, like bounded strings
        ftype = parts[0].split('[', 1)[0].split('<=', 1)[0]
        if ftype in _PRIMITIVES:
            continue
        if '/' in ftype:
            pkg, name = split_type_name(ftype)
            deps.add(f'{pkg}/{name}')
        elif ftype == 'Header':
            deps.add('std_msgs/Header')
        else:
            deps.add(f'{package}/{ftype}')
    return sorted(deps)


def message_definition(type_name: str) -> tuple[str, str]:
    """
    Return (schema encoding, full definition text) of ``pkg/msg/Type``, as rosbag2 writes it.

    Dependencies are resolved recursively, each one appended once (depth
    first) after ``'=' * 80`` and ``MSG: pkg/Type``. When the type has no
    ``.msg`` file, falls back to its ``.idl`` (encoding ``ros2idl``).
    """
    pkg, name = split_type_name(type_name)
    if find_interface_file(pkg, name, 'msg') is not None:
        seen: set[str] = set()

        def append(dep_pkg: str, dep_name: str, depth: int) -> str:
            if depth <= 0:
                raise MessageTypeError(f"definition of '{type_name}' nests too deeply")
            path = find_interface_file(dep_pkg, dep_name, 'msg')
            if path is None:
                raise MessageTypeError(
                    f"definition of '{type_name}': no .msg file for dependency "
                    f"'{dep_pkg}/{dep_name}' (looked in {', '.join(map(str, _share_dirs()))})")
            text = path.read_text(encoding='utf-8')
            out = text
            for dep in _msg_dependencies(text, dep_pkg):
                if dep in seen:
                    continue
                seen.add(dep)
                dpkg, dname = split_type_name(dep)
                out += f'\n{SEPARATOR}\nMSG: {dep}\n' + append(dpkg, dname, depth - 1)
            return out

        return SCHEMA_ENCODING_MSG, append(pkg, name, 50)

    if find_interface_file(pkg, name, 'idl') is not None:
        seen_idl: set[str] = set()

        def append_idl(full: str, depth: int) -> str:
            if depth <= 0:
                raise MessageTypeError(f"definition of '{type_name}' nests too deeply")
            p, n = split_type_name(full)
            path = find_interface_file(p, n, 'idl')
            if path is None:
                raise MessageTypeError(f"definition of '{type_name}': no .idl file for '{full}'")
            text = path.read_text(encoding='utf-8')
            out = text
            for dep in sorted(set(_IDL_INCLUDE_RE.findall(text))):
                if dep in seen_idl:
                    continue
                seen_idl.add(dep)
                out += f'\n{SEPARATOR}\nIDL: {dep}\n' + append_idl(dep, depth - 1)
            return out

        root = f'{pkg}/msg/{name}'
        seen_idl.add(root)
        return SCHEMA_ENCODING_IDL, f'{SEPARATOR}\nIDL: {root}\n' + append_idl(root, 50)

    raise MessageTypeError(
        f"no definition (.msg or .idl) found for message type '{type_name}' "
        f"(looked in {', '.join(str(d / pkg / 'msg') for d in _share_dirs())})")


# ---------------------------------------------------------------------------
# QoS <-> rosbag2 YAML
def _duration_dict(d) -> dict:
    ns = int(d.nanoseconds) if d is not None else 0
    if ns <= 0 or ns >= 9223372036854775807:
        return dict(INFINITE_DURATION)
    return {'sec': ns // 1_000_000_000, 'nsec': ns % 1_000_000_000}


def qos_profile_to_dict(qos) -> dict:
    """Convert an rclpy QoSProfile to the mapping rosbag2 stores for one offered profile."""
    def key(policy) -> str:
        return policy.name.lower()
    return {
        'history': key(qos.history),
        'depth': int(qos.depth),
        'reliability': key(qos.reliability),
        'durability': key(qos.durability),
        'deadline': _duration_dict(qos.deadline),
        'lifespan': _duration_dict(qos.lifespan),
        'liveliness': key(qos.liveliness),
        'liveliness_lease_duration': _duration_dict(qos.liveliness_lease_duration),
        'avoid_ros_namespace_conventions': bool(qos.avoid_ros_namespace_conventions),
    }


def qos_profiles_to_yaml(profiles: Sequence) -> str:
    """List of rclpy QoSProfile (or dicts) -> ``offered_qos_profiles`` YAML text."""
    items = [p if isinstance(p, dict) else qos_profile_to_dict(p) for p in profiles]
    return yaml.safe_dump(items, sort_keys=False, default_flow_style=False)


def _policy(enum_cls, value, field: str):
    if isinstance(value, bool):
        raise ValueError(f'{field}: {value!r}')
    if isinstance(value, int):
        return enum_cls(value)
    text = str(value).strip().lower()
    if text in ('unknown', ''):
        return enum_cls.SYSTEM_DEFAULT
    try:
        return enum_cls[text.upper()]
    except KeyError:
        raise ValueError(f'{field}: unknown policy {value!r}') from None


def _duration(value):
    from rclpy.duration import Duration
    if not isinstance(value, dict):
        return None
    sec, nsec = int(value.get('sec', 0)), int(value.get('nsec', 0))
    infinite = ((sec, nsec) in ((9223372036, 854775807), (2147483647, 4294967295),
                                (2147483647, 2147483647))
                or sec * 1_000_000_000 + nsec >= 9223372036854775807)
    if infinite or (sec == 0 and nsec == 0):
        return None  # leave the rclpy default (unspecified)
    return Duration(seconds=sec, nanoseconds=nsec)


def qos_profiles_from_yaml(text: str) -> list:
    """
    ``offered_qos_profiles`` YAML (integer or string policies) -> list of rclpy QoSProfile.

    Raises ValueError on text that is not such a list.
    """
    if text is None or not str(text).strip():
        return []
    data = yaml.safe_load(text)
    if data is None:
        return []
    if not isinstance(data, list):
        raise ValueError('offered_qos_profiles is not a YAML list')
    return qos_profiles_from_dicts(data)


def qos_profiles_from_dicts(items: Sequence[dict]) -> list:
    """
    rosbag2 offered QoS mappings (integer or string policies) -> list of rclpy QoSProfile.

    Raises ValueError on an entry that is not such a mapping.
    """
    from rclpy.qos import (DurabilityPolicy, HistoryPolicy, LivelinessPolicy, QoSProfile,
                           ReliabilityPolicy)
    out = []
    for item in items:
        if not isinstance(item, dict):
            raise ValueError('offered_qos_profiles entry is not a mapping')
        history = _policy(HistoryPolicy, item.get('history', 'keep_last'), 'history')
        depth = int(item.get('depth', 0) or 0)
        kwargs = {
            'history': history,
            'depth': depth if depth > 0 else 10,
            'reliability': _policy(ReliabilityPolicy, item.get('reliability', 'reliable'),
                                   'reliability'),
            'durability': _policy(DurabilityPolicy, item.get('durability', 'volatile'),
                                  'durability'),
            'liveliness': _policy(LivelinessPolicy, item.get('liveliness', 'system_default'),
                                  'liveliness'),
            'avoid_ros_namespace_conventions': bool(item.get('avoid_ros_namespace_conventions',
                                                             False)),
        }
        for name in ('deadline', 'lifespan', 'liveliness_lease_duration'):
            d = _duration(item.get(name))
            if d is not None:
                kwargs[name] = d
        out.append(QoSProfile(**kwargs))
    return out


def default_offered_qos(depth: int = 1000):
    """Reliable / volatile / keep_last(depth): what our recordings claim was offered."""
    from rclpy.qos import (DurabilityPolicy, HistoryPolicy, LivelinessPolicy, QoSProfile,
                           ReliabilityPolicy)
    return QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=depth,
                      reliability=ReliabilityPolicy.RELIABLE,
                      durability=DurabilityPolicy.VOLATILE,
                      liveliness=LivelinessPolicy.AUTOMATIC)


# ---------------------------------------------------------------------------
# exact CDR
def register_definition(typestore, type_name: str, encoding: str, text: str) -> None:
    """
    Register ``type_name`` and its dependencies from a rosbag2 definition text.

    ``encoding`` is ``ros2msg`` or ``ros2idl``; ``typestore`` is a
    ``rosbags.typesys`` store. Raises MessageTypeError when the text does not parse.
    """
    from rosbags.typesys import get_types_from_idl, get_types_from_msg
    try:
        if encoding == SCHEMA_ENCODING_MSG:
            types = get_types_from_msg(text, normalize_type_name(type_name))
        else:
            types = {}
            for part in text.split(SEPARATOR + '\n')[1:]:
                _, idl = part.split('\n', 1)
                types.update(get_types_from_idl(idl))
        typestore.register(types)
    except Exception as exc:
        raise MessageTypeError(f"definition of '{type_name}' does not parse "
                               f'({exc.__class__.__name__}: {exc})') from None


def canonical_cdr(data: bytes, type_name: str, typestore) -> bytes:
    """
    Return the exact CDR serialization of the message that ``data`` encodes.

    ``data``: CDR bytes (4-byte encapsulation header, then the message) that may
    carry uninitialized padding and trailing bytes, as rclpy 7.1.6's
    ``serialize_message`` returns them. The message is decoded with ``rosbags``
    and serialized again: the result has the same byte order, no bytes after
    the message and zeros in every alignment gap. Raises MessageTypeError when
    ``data`` is not a ``type_name`` message (too short, bad encapsulation).
    """
    name = normalize_type_name(type_name)
    view = memoryview(bytes(data))
    if len(view) < 4 or bytes(view[:2]) not in (b'\x00\x00', b'\x00\x01'):
        raise MessageTypeError(f"'{name}' message: not CDR (bad encapsulation header)")
    little_endian = bool(view[1])
    try:
        msgdef = typestore.get_msgdef(name)
        decode = msgdef.deserialize_cdr_le if little_endian else msgdef.deserialize_cdr_be
        message, size = decode(view[4:], 0, msgdef.cls, typestore)
    except Exception as exc:
        raise MessageTypeError(f"'{name}' message does not decode "
                               f'({exc.__class__.__name__}: {exc})') from None
    if 4 + size > len(view):
        raise MessageTypeError(f"'{name}' message is truncated")
    return bytes(typestore.serialize_cdr(message, name, little_endian=little_endian))


def _rosbags_qos(profiles: Sequence) -> list:
    from rosbags.rosbag2.metadata import parse_qos
    items = [p if isinstance(p, dict) else qos_profile_to_dict(p) for p in profiles]
    return parse_qos(items)


# ---------------------------------------------------------------------------
# writing
class McapWriter:
    """
    Write a single-file ROS 2 MCAP recording as rosbag2 does (see the module doc).

    ``add(topic, msg, log_time_ns)`` registers the schema and channel of a
    topic on first use. ``rosbags`` writes a bag directory; it is built in
    ``.<name>.part/`` beside ``path`` and its MCAP file (complete on its own:
    summary, indexes and rosbag2 metadata record) is renamed to ``path`` on
    ``close()``, so an interrupted run never leaves a half file under the final
    name. The same messages give the same bytes. Use as a context manager.
    """

    def __init__(self, path: str | os.PathLike, compression: str = 'zstd'):
        """Start writing ``path``; ``compression``: ``'zstd'`` chunks or ``'none'``."""
        from rosbags.rosbag2 import CompressionFormat, CompressionMode, StoragePlugin, Writer
        from rosbags.typesys import Stores, get_typestore
        if compression not in ('zstd', 'none'):
            raise ValueError(f"compression must be 'zstd' or 'none', not {compression!r}")
        self.path = Path(path)
        stem = self.path.stem if self.path.suffix == '.mcap' else self.path.name
        self._tmp = self.path.with_name(f'.{self.path.name}.part')
        try:
            if self._tmp.exists():  # left over by a killed run
                shutil.rmtree(self._tmp)
            self._tmp.mkdir(parents=True)
            self._writer = Writer(self._tmp / stem, version=9, storage_plugin=StoragePlugin.MCAP)
            if compression == 'zstd':
                self._writer.set_compression(CompressionMode.STORAGE, CompressionFormat.ZSTD)
            self._writer.open()
        except OSError as exc:
            shutil.rmtree(self._tmp, ignore_errors=True)
            raise McapFileError(f'{self.path}: cannot write recording ({exc.strerror or exc})') \
                from None
        self._typestore = get_typestore(Stores.EMPTY)
        self._channels: dict[str, tuple[object, str]] = {}
        self._definitions: dict[str, str] = {}
        self._closed = False
        self.message_count = 0

    def add_channel(self, topic: str, type_name: str, qos_profiles: Sequence | None = None):
        """
        Register ``topic`` with type ``pkg/msg/Type`` (idempotent); returns its connection.

        ``qos_profiles``: offered QoS (rclpy QoSProfile or rosbag2 mappings),
        default one reliable / volatile / keep_last(1000) profile.
        """
        type_name = normalize_type_name(type_name)
        if topic in self._channels:
            conn, tname = self._channels[topic]
            if tname != type_name:
                raise McapIOError(f'{self.path}: topic {topic} already has type {tname}, '
                                  f'not {type_name}')
            return conn
        text = self._definitions.get(type_name)
        if text is None:
            encoding, text = message_definition(type_name)
            register_definition(self._typestore, type_name, encoding, text)
            self._definitions[type_name] = text
        profiles = qos_profiles if qos_profiles is not None else [default_offered_qos()]
        conn = self._writer.add_connection(
            topic, type_name, msgdef=text, rihs01=self._typestore.hash_rihs01(type_name),
            serialization_format=MESSAGE_ENCODING,
            offered_qos_profiles=_rosbags_qos(profiles))
        self._channels[topic] = (conn, type_name)
        return conn

    def add(self, topic: str, msg, log_time_ns: int, type_name: str | None = None) -> None:
        """
        Append one message: a ROS message, or CDR bytes together with ``type_name``.

        The message is written as its exact CDR serialization (``canonical_cdr``).
        """
        if isinstance(msg, (bytes, bytearray, memoryview)):
            if type_name is None and topic not in self._channels:
                raise McapIOError(f'{self.path}: raw bytes for new topic {topic} need type_name')
            raw = bytes(msg)
        else:
            from rclpy.serialization import serialize_message
            type_name = type_name or type_name_of(msg)
            raw = serialize_message(msg)
        conn = self.add_channel(topic, type_name or self._channels[topic][1])
        tname = self._channels[topic][1]
        try:
            data = canonical_cdr(raw, tname, self._typestore)
        except MessageTypeError as exc:
            raise MessageTypeError(f'{self.path}: topic {topic}: {exc}') from None
        self._writer.write(conn, int(log_time_ns), data)
        self.message_count += 1

    def close(self) -> Path:
        """Finish the file and move it to ``path``; returns ``path``."""
        if not self._closed:
            self._closed = True
            try:
                self._writer.close()
                (mcap_file,) = self._tmp.glob('*/*.mcap')
                os.replace(mcap_file, self.path)
            finally:
                shutil.rmtree(self._tmp, ignore_errors=True)
        return self.path

    def abort(self) -> None:
        """Stop and delete the partial recording."""
        if not self._closed:
            self._closed = True
            try:
                self._writer.abort()
            finally:
                shutil.rmtree(self._tmp, ignore_errors=True)

    def __enter__(self) -> 'McapWriter':
        return self

    def __exit__(self, exc_type, exc, tb) -> None:
        if exc_type is None:
            self.close()
        else:
            self.abort()

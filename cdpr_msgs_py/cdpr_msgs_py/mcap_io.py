"""Read and write ROS 2 MCAP files the way rosbag2 (Jazzy, ``-s mcap``) does.

Writing (``McapWriter``): header profile ``ros2``; one schema per message type,
encoding ``ros2msg``, name ``pkg/msg/Type``, text = the installed ``.msg``
file followed by every dependency definition after a line of 80 ``=`` and
``MSG: pkg/Type`` (rosbag2's ``LocalMessageDefinitionSource`` layout; a type
with no ``.msg`` falls back to ``ros2idl`` with ``IDL: pkg/msg/Type``
sections); message encoding ``cdr`` with the bytes of
``rclpy.serialization.serialize_message``; channel metadata
``offered_qos_profiles`` in rosbag2's YAML form (metadata version 9: policy
names as strings, durations as ``{sec, nsec}``).

Reading (``McapReader`` / ``read_messages``): any single-file ROS 2 MCAP with
``cdr`` messages. Problems with the file (missing, not MCAP, truncated,
corrupt) raise ``McapFileError``; a message type that cannot be imported
raises ``MessageTypeError``; both are ``McapIOError`` and their message names
the file (and the type).
"""
from __future__ import annotations

import importlib
import os
import re
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import Iterable, Iterator, NamedTuple, Sequence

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
        raise MessageTypeError(f"message type name {type_name!r} is not of the form 'pkg/msg/Type'")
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
        raise MessageTypeError(
            f"message type '{type_name}' cannot be loaded: package '{pkg}' has no message '{name}'")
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
    """(schema encoding, full definition text) of ``pkg/msg/Type`` as rosbag2 writes it.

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
    """rclpy QoSProfile -> the mapping rosbag2 stores for one offered profile."""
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
    """``offered_qos_profiles`` YAML (integer or string policies) -> list of rclpy QoSProfile.

    Raises ValueError on text that is not such a list.
    """
    from rclpy.qos import (DurabilityPolicy, HistoryPolicy, LivelinessPolicy, QoSProfile,
                           ReliabilityPolicy)
    if text is None or not str(text).strip():
        return []
    data = yaml.safe_load(text)
    if data is None:
        return []
    if not isinstance(data, list):
        raise ValueError('offered_qos_profiles is not a YAML list')
    out = []
    for item in data:
        if not isinstance(item, dict):
            raise ValueError('offered_qos_profiles entry is not a mapping')
        history = _policy(HistoryPolicy, item.get('history', 'keep_last'), 'history')
        depth = int(item.get('depth', 0) or 0)
        kwargs = dict(
            history=history,
            depth=depth if depth > 0 else 10,
            reliability=_policy(ReliabilityPolicy, item.get('reliability', 'reliable'),
                                'reliability'),
            durability=_policy(DurabilityPolicy, item.get('durability', 'volatile'),
                               'durability'),
            liveliness=_policy(LivelinessPolicy, item.get('liveliness', 'system_default'),
                               'liveliness'),
            avoid_ros_namespace_conventions=bool(item.get('avoid_ros_namespace_conventions',
                                                          False)),
        )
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
# writing
class McapWriter:
    """Write a rosbag2-style ROS 2 MCAP file.

    ``add(topic, msg, log_time_ns)`` registers the schema and channel of a
    topic on first use. The file is written to ``<path>.part`` and renamed on
    ``close()``, so an interrupted run never leaves a half file under the
    final name. Use as a context manager.
    """

    def __init__(self, path: str | os.PathLike, chunk_size: int = 1024 * 1024,
                 compression: str = 'zstd', library: str = 'cdpr_msgs_py.mcap_io'):
        from mcap.writer import CompressionType, Writer
        self.path = Path(path)
        self._tmp = self.path.with_name(self.path.name + '.part')
        try:
            self.path.parent.mkdir(parents=True, exist_ok=True)
            self._stream = open(self._tmp, 'wb')
        except OSError as exc:
            raise McapFileError(f'{self.path}: cannot write recording ({exc.strerror or exc})') \
                from None
        comp = {'zstd': CompressionType.ZSTD, 'lz4': CompressionType.LZ4,
                'none': CompressionType.NONE}[compression]
        self._writer = Writer(self._stream, chunk_size=chunk_size, compression=comp)
        self._writer.start(profile=PROFILE, library=library)
        self._schemas: dict[str, int] = {}
        self._channels: dict[str, tuple[int, str]] = {}
        self._sequence: dict[int, int] = {}
        self._closed = False
        self.message_count = 0

    def add_channel(self, topic: str, type_name: str, qos_profiles: Sequence | None = None,
                    qos_yaml: str | None = None) -> int:
        """Register ``topic`` with type ``pkg/msg/Type`` (idempotent); returns the channel id."""
        type_name = normalize_type_name(type_name)
        if topic in self._channels:
            cid, tname = self._channels[topic]
            if tname != type_name:
                raise McapIOError(f'{self.path}: topic {topic} already has type {tname}, '
                                  f'not {type_name}')
            return cid
        if type_name not in self._schemas:
            encoding, text = message_definition(type_name)
            self._schemas[type_name] = self._writer.register_schema(
                name=type_name, encoding=encoding, data=text.encode('utf-8'))
        if qos_yaml is None:
            qos_yaml = qos_profiles_to_yaml(qos_profiles if qos_profiles is not None
                                            else [default_offered_qos()])
        cid = self._writer.register_channel(
            topic=topic, message_encoding=MESSAGE_ENCODING,
            schema_id=self._schemas[type_name], metadata={QOS_METADATA_KEY: qos_yaml})
        self._channels[topic] = (cid, type_name)
        self._sequence[cid] = 0
        return cid

    def add(self, topic: str, msg, log_time_ns: int, publish_time_ns: int | None = None,
            type_name: str | None = None) -> None:
        """Append one message (a ROS message, or CDR bytes together with ``type_name``)."""
        if isinstance(msg, (bytes, bytearray, memoryview)):
            if type_name is None and topic not in self._channels:
                raise McapIOError(f'{self.path}: raw bytes for new topic {topic} need type_name')
            data = bytes(msg)
        else:
            from rclpy.serialization import serialize_message
            type_name = type_name or type_name_of(msg)
            data = serialize_message(msg)
        cid = self.add_channel(topic, type_name or self._channels[topic][1])
        seq = self._sequence[cid]
        self._sequence[cid] = seq + 1
        log_time_ns = int(log_time_ns)
        self._writer.add_message(
            channel_id=cid, log_time=log_time_ns, data=data,
            publish_time=int(publish_time_ns) if publish_time_ns is not None else log_time_ns,
            sequence=seq)
        self.message_count += 1

    def close(self) -> Path:
        if not self._closed:
            self._closed = True
            self._writer.finish()
            self._stream.close()
            os.replace(self._tmp, self.path)
        return self.path

    def abort(self) -> None:
        """Close and delete the partial file."""
        if not self._closed:
            self._closed = True
            try:
                self._stream.close()
            finally:
                self._tmp.unlink(missing_ok=True)

    def __enter__(self) -> 'McapWriter':
        return self

    def __exit__(self, exc_type, exc, tb) -> None:
        if exc_type is None:
            self.close()
        else:
            self.abort()


# ---------------------------------------------------------------------------
# reading
class RecordedMessage(NamedTuple):
    """One message as stored: unpacks as (topic, type_name, data, log_time, publish_time)."""

    topic: str
    type_name: str
    data: bytes
    log_time: int      #: ns
    publish_time: int  #: ns


@dataclass(frozen=True)
class ChannelInfo:
    id: int
    topic: str
    type_name: str            #: schema name ('' when the channel has no schema)
    message_encoding: str
    schema_encoding: str
    qos_yaml: str | None      #: offered_qos_profiles metadata, None when absent
    message_count: int | None  #: from the summary statistics, None when absent


class McapReader:
    """Open and validate a ROS 2 MCAP file; iterate its messages in log-time order."""

    def __init__(self, path: str | os.PathLike):
        from mcap.reader import SeekingReader
        self.path = Path(path)
        p = self.path
        if not p.exists():
            raise McapFileError(f'{p}: recording not found')
        if p.is_dir():
            raise McapFileError(f'{p}: is a directory, expected a single .mcap file')
        try:
            size = p.stat().st_size
            with open(p, 'rb') as f:
                head = f.read(len(MCAP_MAGIC))
                if size >= 2 * len(MCAP_MAGIC):
                    f.seek(-len(MCAP_MAGIC), os.SEEK_END)
                    tail = f.read(len(MCAP_MAGIC))
                else:
                    tail = b''
        except OSError as exc:
            raise McapFileError(f'{p}: cannot read ({exc.strerror or exc})') from None
        if head != MCAP_MAGIC:
            raise McapFileError(f'{p}: not an MCAP file (bad magic bytes)')
        if tail != MCAP_MAGIC:
            raise McapFileError(f'{p}: truncated MCAP file (no end magic: the recording was '
                                'not closed properly or was cut short)')
        self._stream = open(p, 'rb')
        try:
            self._reader = SeekingReader(self._stream)
            self.header = self._reader.get_header()
            self.summary = self._reader.get_summary()
        except Exception as exc:
            self._stream.close()
            raise McapFileError(f'{p}: corrupt or truncated MCAP file ({_describe(exc)})') \
                from None
        self._channels: dict[int, ChannelInfo] | None = None

    @property
    def profile(self) -> str:
        return self.header.profile

    def channels(self) -> list[ChannelInfo]:
        """Channels (from the summary, or a linear scan when the file has none)."""
        if self._channels is None:
            chans: dict[int, ChannelInfo] = {}
            if self.summary is not None and self.summary.channels:
                schemas = self.summary.schemas
                counts = (self.summary.statistics.channel_message_counts
                          if self.summary.statistics is not None else None)
                for cid, ch in self.summary.channels.items():
                    chans[cid] = self._channel_info(ch, schemas.get(ch.schema_id), counts)
            else:
                counts: dict[int, int] = {}
                schemas_seen: dict[int, object] = {}
                channels_seen: dict[int, object] = {}
                for schema, channel, _ in self._iter_raw(None):
                    channels_seen[channel.id] = channel
                    schemas_seen[channel.id] = schema
                    counts[channel.id] = counts.get(channel.id, 0) + 1
                for cid, ch in channels_seen.items():
                    info = self._channel_info(ch, schemas_seen[cid], counts)
                    chans[cid] = info
            self._channels = chans
        return list(self._channels.values())

    @staticmethod
    def _channel_info(ch, schema, counts) -> ChannelInfo:
        return ChannelInfo(
            id=ch.id, topic=ch.topic,
            type_name=schema.name if schema is not None else '',
            message_encoding=ch.message_encoding,
            schema_encoding=schema.encoding if schema is not None else '',
            qos_yaml=ch.metadata.get(QOS_METADATA_KEY),
            message_count=(counts.get(ch.id, 0) if counts is not None else None))

    def topics(self) -> dict[str, str]:
        """{topic: type name}."""
        return {c.topic: c.type_name for c in self.channels()}

    def message_count(self, topics: Iterable[str] | None = None) -> int | None:
        wanted = set(topics) if topics is not None else None
        total = 0
        for c in self.channels():
            if wanted is not None and c.topic not in wanted:
                continue
            if c.message_count is None:
                return None
            total += c.message_count
        return total

    def time_range(self) -> tuple[int, int] | None:
        """(first, last) log time in ns from the statistics, or None."""
        st = self.summary.statistics if self.summary is not None else None
        if st is None or st.message_count == 0:
            return None
        return st.message_start_time, st.message_end_time

    def _iter_raw(self, topics):
        try:
            yield from self._reader.iter_messages(topics=topics, log_time_order=True)
        except McapIOError:
            raise
        except Exception as exc:
            raise McapFileError(f'{self.path}: corrupt or truncated MCAP data '
                                f'({_describe(exc)})') from None

    def messages(self, topics: Iterable[str] | None = None) -> Iterator[RecordedMessage]:
        """Messages (optionally only ``topics``) in log-time order."""
        t = list(topics) if topics is not None else None
        for schema, channel, message in self._iter_raw(t):
            yield RecordedMessage(channel.topic, schema.name if schema is not None else '',
                                  message.data, message.log_time, message.publish_time)

    def close(self) -> None:
        self._stream.close()

    def __enter__(self) -> 'McapReader':
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def _describe(exc: BaseException) -> str:
    text = str(exc).strip()
    return f'{exc.__class__.__name__}: {text}' if text else exc.__class__.__name__


def read_messages(path: str | os.PathLike, topics: Iterable[str] | None = None
                  ) -> Iterator[RecordedMessage]:
    """Iterate (topic, type_name, cdr bytes, log_time ns, publish_time ns) of a file."""
    with McapReader(path) as reader:
        yield from reader.messages(topics)


def load_message_classes(reader: McapReader, topics: Iterable[str] | None = None) -> dict:
    """{topic: message class} for the (selected) channels; MessageTypeError names file and type."""
    wanted = set(topics) if topics is not None else None
    out = {}
    for c in reader.channels():
        if wanted is not None and c.topic not in wanted:
            continue
        if not c.type_name:
            raise MessageTypeError(f'{reader.path}: topic {c.topic} has no schema, '
                                   'so its message type is unknown')
        try:
            out[c.topic] = get_message_class(c.type_name)
        except MessageTypeError as exc:
            raise MessageTypeError(f'{reader.path}: topic {c.topic}: {exc}') from None
    return out


def deserialize(record: RecordedMessage, cls=None):
    """Deserialize one RecordedMessage with rclpy (class looked up from its type name)."""
    from rclpy.serialization import deserialize_message
    cls = cls or get_message_class(record.type_name)
    return deserialize_message(record.data, cls)

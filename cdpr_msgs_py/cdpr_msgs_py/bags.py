"""
Read every rosbag2 bag form that ``ros2 bag play`` takes, with the ``rosbags`` library.

Forms (see ``docs/bags.md``):

* a bag directory with ``metadata.yaml`` (metadata versions 1 to 9, so Foxy,
  Galactic, Humble, Iron and Jazzy bags), storage ``mcap`` or ``sqlite3``,
  possibly split into several files, with or without rosbag2 compression
  (``file`` or ``message``, zstd);
* a single ``.mcap`` file, chunks uncompressed or compressed with zstd or lz4;
* a single ``.db3`` (sqlite3) file;
* a directory without ``metadata.yaml`` that holds ``.mcap`` or ``.db3`` files
  (a recording whose ``metadata.yaml`` was lost): its files in name order.

Messages come out as recorded (raw CDR bytes, no re-encoding), in log-time
order across all files of a bag (stable: messages with the same log time keep
their file order). The offered QoS profiles of a topic are returned in
rosbag2's version 9 form whether the bag stores integer policies (metadata
version < 9, as a YAML string) or string policies.

Anything unreadable (missing path, not a bag, unknown storage, corrupt or
truncated file, bad metadata) raises :class:`BagError`, whose one-line
message starts with the file or directory it is about.

Usage::

    from cdpr_msgs_py import bags
    with bags.open_bag('recordings/run.mcap') as bag:
        print(bag.topics['/cdpr/joint_states'].message_count)
        for msg in bag.messages(['/cdpr/joint_states']):
            joint_state = bags.deserialize(msg)  # rclpy message
"""
from __future__ import annotations

from dataclasses import dataclass
import heapq
import os
from pathlib import Path
import re
import sys
from typing import Iterable, Iterator, NamedTuple

MCAP_MAGIC = b'\x89MCAP0\r\n'
SQLITE_MAGIC = b'SQLite format 3\x00'
#: Storage file suffixes and the rosbag2 storage identifier they hold.
STORAGE_SUFFIXES = {'.mcap': 'mcap', '.db3': 'sqlite3'}
METADATA_FILE = 'metadata.yaml'


class BagError(Exception):
    """
    A bag cannot be read.

    The message is one line and starts with the path of the file (or bag
    directory) concerned.
    """


@dataclass(frozen=True)
class TopicInfo:
    """
    One recorded topic.

    ``offered_qos`` holds the offered QoS profiles in rosbag2's metadata
    version 9 form: dicts with string policies (``'reliable'``, ...), depth
    and durations as ``{'sec': int, 'nsec': int}``.
    """

    name: str
    type_name: str              #: 'pkg/msg/Type'
    message_count: int
    serialization_format: str   #: 'cdr' for every ROS 2 bag
    offered_qos: tuple = ()
    #: (encoding 'ros2msg' or 'ros2idl', text) of the definition stored in the bag, or
    #: ('', '') when the bag stores none (older sqlite3 bags)
    definition: tuple = ('', '')


class BagMessage(NamedTuple):
    """One recorded message: (topic, type name, log time in ns, raw CDR bytes)."""

    topic: str
    type_name: str
    log_time: int  #: ns since the epoch (rosbag2's receive time stamp)
    data: bytes


def _describe(exc: BaseException) -> str:
    text = ' '.join(str(exc).split())
    return f'{exc.__class__.__name__}: {text}' if text else exc.__class__.__name__


def _natural_key(path: Path) -> list:
    return [int(tok) if tok.isdigit() else tok for tok in re.split(r'(\d+)', path.name)]


def _zstd_decompress(data: bytes) -> bytes:
    if sys.version_info >= (3, 14):  # pragma: no cover
        from compression import zstd
    else:
        from backports import zstd
    return zstd.decompress(data)


def _definition(connections) -> tuple:
    from rosbags.interfaces import MessageDefinitionFormat
    encodings = {MessageDefinitionFormat.MSG: 'ros2msg', MessageDefinitionFormat.IDL: 'ros2idl'}
    for conn in connections:
        msgdef = getattr(conn, 'msgdef', None)
        if msgdef is not None and msgdef.data and msgdef.format in encodings:
            return encodings[msgdef.format], msgdef.data
    return '', ''


def _qos_dicts(connections) -> tuple:
    from rosbags.rosbag2.metadata import dump_qos_v9
    out = []
    for conn in connections:
        for item in dump_qos_v9(list(getattr(conn.ext, 'offered_qos_profiles', []) or [])):
            if item not in out:
                out.append(item)
    return tuple(out)


class _Storage(NamedTuple):
    file: Path            # the file as the user knows it (for error messages)
    reader: object        # a rosbags storage reader (McapReader / Sqlite3Reader)


class Bag:
    """
    An open bag (use :func:`open_bag`); a context manager.

    Attributes: ``path`` (what was opened), ``storage_id`` (``'mcap'`` or
    ``'sqlite3'``), ``files`` (the storage files, in play order), ``topics``
    ({name: :class:`TopicInfo`}), ``message_count`` and ``time_range``
    ((first, last) log time in ns, None for an empty bag).
    """

    def __init__(self, path: str | os.PathLike):
        p = Path(path)
        if p.name == METADATA_FILE and p.is_file():
            p = p.parent
        self.path = p
        self._dir_reader = None
        self._compressed_messages = False
        self._storages: list[_Storage] = []
        try:
            self._open()
        except BagError:
            self.close()
            raise
        except Exception as exc:  # anything rosbags or the OS raises: one clear line
            self.close()
            raise BagError(f'{self._where}: cannot read bag ({_describe(exc)})') from None

    # -- opening ----------------------------------------------------------------
    def _open(self) -> None:
        p = self.path
        self._where = p
        if not p.exists():
            raise BagError(f'{p}: bag not found (no such file or directory)')
        if p.is_dir():
            if (p / METADATA_FILE).is_file():
                self._open_directory(p)
            else:
                files = sorted((f for f in p.iterdir()
                                if f.is_file() and f.suffix in STORAGE_SUFFIXES),
                               key=_natural_key)
                if not files:
                    raise BagError(f'{p}: not a bag directory: no {METADATA_FILE} and no '
                                   '.mcap or .db3 storage file in it')
                kinds = {STORAGE_SUFFIXES[f.suffix] for f in files}
                if len(kinds) > 1:
                    raise BagError(f'{p}: no {METADATA_FILE} and both .mcap and .db3 files '
                                   'in it; give one file')
                for f in files:
                    self._open_file(f)
                self._collect_from_storages()
        else:
            self._open_file(p)
            self._collect_from_storages()

    def _open_file(self, f: Path) -> None:
        from rosbags.rosbag2.storage_mcap import McapReader
        from rosbags.rosbag2.storage_sqlite3 import Sqlite3Reader
        self._where = f
        try:
            size = f.stat().st_size
            with open(f, 'rb') as stream:
                head = stream.read(16)
                tail = b''
                if size >= 2 * len(MCAP_MAGIC):
                    stream.seek(-len(MCAP_MAGIC), os.SEEK_END)
                    tail = stream.read(len(MCAP_MAGIC))
        except OSError as exc:
            raise BagError(f'{f}: cannot read ({exc.strerror or exc})') from None
        if head.startswith(MCAP_MAGIC):
            if tail != MCAP_MAGIC:
                raise BagError(f'{f}: truncated MCAP file (no end magic: the recording was '
                               'not closed properly or was cut short)')
            kind, cls = 'mcap', McapReader
        elif head.startswith(SQLITE_MAGIC):
            kind, cls = 'sqlite3', Sqlite3Reader
        elif f.suffix == '.mcap':
            raise BagError(f'{f}: not an MCAP file (bad magic bytes)')
        elif f.suffix == '.db3':
            raise BagError(f'{f}: not an SQLite3 (.db3) file (bad header)')
        else:
            raise BagError(f'{f}: unknown storage: not a bag directory, an MCAP file or an '
                           'SQLite3 (.db3) file')
        reader = cls(f)
        try:
            reader.open()
        except Exception as exc:
            what = 'MCAP' if kind == 'mcap' else 'SQLite3 bag'
            raise BagError(f'{f}: corrupt or unreadable {what} file ({_describe(exc)})') \
                from None
        self._storages.append(_Storage(f, reader))
        self.storage_id = kind
        self._where = self.path

    def _open_directory(self, d: Path) -> None:
        import yaml
        from rosbags.rosbag2 import Reader
        meta = d / METADATA_FILE
        self._where = meta
        try:
            info = yaml.safe_load(meta.read_text(encoding='utf-8'))
            info = info['rosbag2_bagfile_information']
            names = [Path(x).name for x in info['relative_file_paths']]
            storage_id = str(info.get('storage_identifier', ''))
        except (OSError, UnicodeDecodeError) as exc:
            raise BagError(f'{meta}: cannot read ({_describe(exc)})') from None
        except Exception as exc:
            raise BagError(f'{meta}: not rosbag2 metadata ({_describe(exc)})') from None
        if storage_id not in STORAGE_SUFFIXES.values():
            raise BagError(f'{meta}: unknown storage {storage_id!r} (readable: '
                           f'{", ".join(sorted(STORAGE_SUFFIXES.values()))})')
        for name in names:
            if not (d / name).is_file():
                raise BagError(f'{d / name}: storage file listed in {meta} not found')
        reader = Reader(d)
        try:
            reader.open()
        except Exception as exc:
            raise BagError(f'{meta}: cannot open bag ({_describe(exc)})') from None
        self._dir_reader = reader
        directory = reader.storage
        self.storage_id = storage_id
        self._compressed_messages = directory.metadata.compression_mode == 'message'
        files = [d / n for n in names]
        self._storages = [_Storage(f, s) for f, s in zip(files, directory.storages)]
        self._make_topics(reader.connections)
        meta_data = directory.metadata
        self.message_count = int(meta_data.message_count)
        self.time_range = ((int(meta_data.start_time), int(meta_data.end_time) - 1)
                           if meta_data.message_count else None)
        self._where = self.path

    def _collect_from_storages(self) -> None:
        self._make_topics([c for s in self._storages for c in s.reader.connections])
        counts = [int(s.reader.metadata.message_count) for s in self._storages]
        self.message_count = sum(counts)
        spans = [(int(s.reader.metadata.start_time), int(s.reader.metadata.end_time) - 1)
                 for s, n in zip(self._storages, counts) if n]
        self.time_range = ((min(a for a, _ in spans), max(b for _, b in spans))
                           if spans else None)

    def _make_topics(self, connections) -> None:
        by_topic: dict[str, list] = {}
        for conn in connections:
            by_topic.setdefault(conn.topic, []).append(conn)
        topics = {}
        for name, conns in by_topic.items():
            types = sorted({c.msgtype for c in conns})
            if len(types) > 1:
                raise BagError(f'{self.path}: topic {name} is recorded with several types '
                               f'({", ".join(types)})')
            formats = sorted({getattr(c.ext, 'serialization_format', 'cdr') for c in conns})
            topics[name] = TopicInfo(
                name=name, type_name=types[0], message_count=sum(int(c.msgcount) for c in conns),
                serialization_format=','.join(formats), offered_qos=_qos_dicts(conns),
                definition=_definition(conns))
        self.topics = topics
        self.files = tuple(s.file for s in self._storages)

    # -- reading ----------------------------------------------------------------
    def _file_messages(self, storage: _Storage, wanted) -> Iterator[BagMessage]:
        conns = [c for c in storage.reader.connections
                 if wanted is None or c.topic in wanted]
        if not conns:
            return
        types = {c.id: c.msgtype for c in conns}
        compressed = self._compressed_messages
        try:
            for conn, log_time, data in storage.reader.messages(conns):
                if compressed:
                    data = _zstd_decompress(data)
                yield BagMessage(conn.topic, types.get(conn.id, conn.msgtype), int(log_time),
                                 bytes(data))
        except BagError:
            raise
        except Exception as exc:
            raise BagError(f'{storage.file}: corrupt or truncated data ({_describe(exc)})') \
                from None

    def messages(self, topics: Iterable[str] | None = None) -> Iterator[BagMessage]:
        """
        Iterate the messages in log-time order (of ``topics`` only, when given).

        Raises :class:`BagError` (naming the storage file) on corrupt data.
        """
        wanted = set(topics) if topics is not None else None
        streams = [self._file_messages(s, wanted) for s in self._storages]
        if len(streams) == 1:
            yield from streams[0]
        else:
            yield from heapq.merge(*streams, key=lambda m: m.log_time)

    def close(self) -> None:
        """Close every storage file (idempotent)."""
        if self._dir_reader is not None:
            reader, self._dir_reader = self._dir_reader, None
            try:
                reader.close()
            except Exception:
                pass
        else:
            for s in self._storages:
                try:
                    s.reader.close()
                except Exception:
                    pass
        self._storages = []

    def __enter__(self) -> 'Bag':
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def open_bag(path: str | os.PathLike) -> Bag:
    """Open a bag directory, a ``metadata.yaml``, or a ``.mcap`` / ``.db3`` file."""
    return Bag(path)


def read_messages(path: str | os.PathLike, topics: Iterable[str] | None = None
                  ) -> Iterator[BagMessage]:
    """Iterate the :class:`BagMessage` of a bag in log-time order (optionally some topics)."""
    with Bag(path) as bag:
        yield from bag.messages(topics)


def message_class(type_name: str):
    """Import the rclpy message class of ``'pkg/msg/Type'`` (``MessageTypeError`` if absent)."""
    from cdpr_msgs_py.mcap_io import get_message_class
    return get_message_class(type_name)


def deserialize(message: BagMessage, cls=None):
    """Deserialize one :class:`BagMessage` into an rclpy message (class from its type name)."""
    from rclpy.serialization import deserialize_message
    return deserialize_message(message.data, cls or message_class(message.type_name))


def qos_profiles(topic: TopicInfo) -> list:
    """Offered QoS profiles of a topic as rclpy ``QoSProfile`` objects."""
    from cdpr_msgs_py.mcap_io import qos_profiles_from_dicts
    return qos_profiles_from_dicts(list(topic.offered_qos))

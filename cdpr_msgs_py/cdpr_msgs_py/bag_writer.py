"""
Write a rosbag2 bag directory (``metadata.yaml`` + one MCAP file) with ``rosbags``, atomically.

:class:`BagWriter` is ``rosbags.rosbag2.Writer`` (rosbag2 metadata version 9,
storage ``mcap``, zstd-compressed chunks) with two per-message costs taken
out, the file bytes unchanged (a test compares them with the stock writer's):

* the storage's ``write`` packs a message record with one ``struct`` call
  instead of a ``BytesIO`` and six small writes, and ``close_chunk`` packs a
  chunk's message index in one call instead of two writes per message;
* messages go to the storage directly, not through the writer's ``write``
  (which checks that the connection is one of its own by a linear search
  comparing dataclasses: ~1 us per message with eight topics, and keeps the
  counts the storage keeps too); connections come from
  :meth:`BagWriter.add_topic` only.

The bag is built in a staging directory beside ``path``
(``.<name>.<random>.part``) and renamed to ``path`` by :meth:`BagWriter.close`,
so an interrupted or failed run never leaves a bag (or half of one) under
the final name; :meth:`BagWriter.abort` deletes it. ``overwrite`` replaces an
existing bag directory (one with ``metadata.yaml``) or an empty directory,
never anything else. Messages are written as given (CDR bytes).
"""
from __future__ import annotations

from array import array
from io import BytesIO
from itertools import chain
import os
from pathlib import Path
import shutil
import struct
import sys
import tempfile
from typing import Sequence

from rosbags.rosbag2 import CompressionFormat, CompressionMode, StoragePlugin, Writer
from rosbags.rosbag2.storage_mcap import (McapWriter as _RosbagsMcapStorage, PendingChunk,
                                          write_record, write_string, write_uint16, write_uint32,
                                          write_uint64)

#: MCAP message record up to the data: opcode, record length, channel id, sequence,
#: log time, publish time (rosbags writes sequence 0 and publish time = log time).
_MESSAGE_RECORD = struct.Struct('<BQHIQQ')
_MESSAGE_FIELDS = 22
#: rosbags closes a chunk once its uncompressed size passes this (bytes).
_CHUNK_SIZE = 2 ** 20


class BagWriteError(Exception):
    """The bag cannot be written (one line, names the path)."""


class _FastMcapStorage(_RosbagsMcapStorage):
    """rosbags' MCAP storage writer with the per-message work packed (same bytes)."""

    def write(self, connection, timestamp: int, data) -> None:
        """Append one message record to the open chunk (rosbags' record layout)."""
        cid = connection.id
        chunk = self.chunk
        if timestamp < chunk.message_start_time:
            chunk.message_start_time = timestamp
        if timestamp > chunk.message_end_time:
            chunk.message_end_time = timestamp
        self.channel_stats[cid] += 1
        bio = chunk.bio
        chunk.msgs[cid].append((timestamp, bio.tell()))
        bio.write(_MESSAGE_RECORD.pack(0x05, _MESSAGE_FIELDS + len(data), cid, 0, timestamp,
                                       timestamp))
        bio.write(data)
        if bio.tell() > _CHUNK_SIZE:
            self.close_chunk()

    def close_chunk(self) -> None:
        """Write the chunk, its message indexes and remember its chunk index (rosbags')."""
        chunk = self.chunk
        size = chunk.bio.tell()
        # the file's time range, kept per chunk by write() (rosbags keeps it per message)
        self.message_start_time = min(self.message_start_time, chunk.message_start_time)
        self.message_end_time = max(self.message_end_time, chunk.message_end_time)
        rec = BytesIO()
        write_uint64(rec, chunk.message_start_time)
        write_uint64(rec, chunk.message_end_time)
        write_uint64(rec, size)
        write_uint32(rec, 0)
        compressed = self.compressor(chunk.bio.getvalue())
        write_string(rec, self.compression)
        write_uint64(rec, len(compressed))
        rec.write(compressed)
        chunk_start = self.bio.tell()
        write_record(self.bio, 0x06, rec)
        chunk_end = self.bio.tell()

        offsets = []
        for cid, msgs in chunk.msgs.items():
            offsets.append((cid, self.bio.tell()))
            index = array('Q', chain.from_iterable(msgs))
            if sys.byteorder != 'little':   # pragma: no cover
                index.byteswap()
            rec = BytesIO()
            write_uint16(rec, cid)
            write_uint32(rec, len(msgs) * 16)
            rec.write(index.tobytes())
            write_record(self.bio, 0x07, rec)

        rec = BytesIO()
        write_uint64(rec, chunk.message_start_time)
        write_uint64(rec, chunk.message_end_time)
        write_uint64(rec, chunk_start)
        write_uint64(rec, chunk_end - chunk_start)
        write_uint32(rec, len(offsets) * 10)
        for cid, offset in offsets:
            write_uint16(rec, cid)
            write_uint64(rec, offset)
        write_uint64(rec, self.bio.tell() - chunk_end)
        write_string(rec, self.compression)
        write_uint64(rec, len(compressed))
        write_uint64(rec, size)
        self.chunks.append(rec)
        self.chunk = PendingChunk(2**63 - 1, 0, BytesIO(), type(chunk.msgs)(list))


class _Writer(Writer):
    """
    rosbags' Writer on the fast MCAP storage; messages go to the storage directly.

    The writer's message counts and time range (for metadata.yaml) are taken
    from the storage's at :meth:`close` instead of being kept per message.
    """

    STORAGE_PLUGINS = {**Writer.STORAGE_PLUGINS, StoragePlugin.MCAP: _FastMcapStorage}

    def close(self) -> None:
        """Close the storage and write metadata.yaml (counts and times from the storage)."""
        storage = self.storage
        if storage is not None:
            self.counts.update(storage.channel_stats)
            if any(storage.channel_stats.values()):
                chunk = storage.chunk       # not closed yet: its times are not in the file's
                self.min_timestamp = min(storage.message_start_time, chunk.message_start_time)
                self.max_timestamp = max(storage.message_end_time, chunk.message_end_time)
        super().close()


def _is_replaceable(path: Path) -> bool:
    """Tell whether ``overwrite`` may replace ``path`` (a bag directory or an empty one)."""
    return path.is_dir() and ((path / 'metadata.yaml').is_file() or not any(path.iterdir()))


class BagWriter:
    """
    A rosbag2 bag directory being written (see the module doc); a context manager.

    ``BagWriter(path, overwrite=False, compression='zstd')`` raises
    :class:`BagWriteError` if ``path`` exists (and may not be replaced) or
    its parent cannot be written. ``add_topic(...)`` returns the connection
    that ``write(connection, log_time_ns, data)`` takes.
    """

    def __init__(self, path: str | os.PathLike, overwrite: bool = False,
                 compression: str = 'zstd'):
        from rosbags.typesys import get_typestore, Stores
        if compression not in ('zstd', 'none'):
            raise ValueError(f"compression must be 'zstd' or 'none', not {compression!r}")
        self.path = Path(path)
        if self.path.exists() or self.path.is_symlink():
            if not overwrite:
                raise BagWriteError(f'{self.path}: exists already (give another --out, or '
                                    '--overwrite to replace a bag directory)')
            if not _is_replaceable(self.path):
                raise BagWriteError(f'{self.path}: exists and is not a bag directory (no '
                                    'metadata.yaml) nor empty: not replaced')
        self._overwrite = overwrite
        try:
            self.path.parent.mkdir(parents=True, exist_ok=True)
            self._stage = Path(tempfile.mkdtemp(prefix=f'.{self.path.name}.', suffix='.part',
                                                dir=self.path.parent))
        except OSError as exc:
            raise BagWriteError(f'{self.path}: cannot write here ({exc.strerror or exc})') \
                from None
        self._writer = _Writer(self._stage / self.path.name, version=9,
                               storage_plugin=StoragePlugin.MCAP)
        if compression == 'zstd':
            self._writer.set_compression(CompressionMode.STORAGE, CompressionFormat.ZSTD)
        try:
            self._writer.open()
        except OSError as exc:
            self.abort()
            raise BagWriteError(f'{self.path}: cannot write ({exc.strerror or exc})') from None
        self._typestore = get_typestore(Stores.EMPTY)
        self._types: dict[str, tuple[str, str]] = {}    # type name -> (definition, rihs01)
        self._closed = False
        #: ``write(connection, log_time_ns, data)``: the storage's own bound method (no wrapper)
        self.write = self._writer.storage.write

    def _definition(self, type_name: str, definition: Sequence[str] = ()) -> tuple[str, str]:
        """Return (definition text, RIHS01 hash) of a type: the one given, else the installed."""
        from cdpr_msgs_py import mcap_io
        known = self._types.get(type_name)
        if known is not None:
            return known
        encoding, text = definition if len(definition) == 2 and definition[1] else ('', '')
        if not text:
            encoding, text = mcap_io.message_definition(type_name)   # MessageTypeError if none
        mcap_io.register_definition(self._typestore, type_name, encoding, text)
        known = self._types[type_name] = (text, self._typestore.hash_rihs01(type_name))
        return known

    def add_topic(self, topic: str, type_name: str, offered_qos: Sequence | None = None,
                  definition: Sequence[str] = ()):
        """
        Register ``topic`` of ``pkg/msg/Type``; return its connection.

        ``offered_qos``: rclpy QoSProfiles or rosbag2 version-9 mappings
        (default: one reliable / volatile / keep_last(1000) profile);
        ``definition``: (encoding, text) as recorded (default: the installed
        ``.msg``). Raises ``mcap_io.MessageTypeError`` when neither exists.
        """
        from cdpr_msgs_py import mcap_io
        type_name = mcap_io.normalize_type_name(type_name)
        text, rihs01 = self._definition(type_name, definition)
        profiles = list(offered_qos) if offered_qos else [mcap_io.default_offered_qos()]
        return self._writer.add_connection(
            topic, type_name, msgdef=text, rihs01=rihs01, serialization_format='cdr',
            offered_qos_profiles=mcap_io._rosbags_qos(profiles))

    @property
    def message_count(self) -> int:
        """Return the number of messages written so far."""
        storage = self._writer.storage
        return sum(storage.channel_stats.values()) if storage is not None else sum(
            self._writer.counts.values())

    def close(self) -> Path:
        """Finish the bag and move it to ``path`` (replacing the old one with ``overwrite``)."""
        if self._closed:
            return self.path
        self._closed = True
        try:
            self._writer.close()
            built = self._stage / self.path.name
            if self._overwrite and (self.path.exists() or self.path.is_symlink()):
                old = self._stage / '.replaced'
                os.replace(self.path, old)
            os.replace(built, self.path)
        except OSError as exc:
            raise BagWriteError(f'{self.path}: cannot write ({exc.strerror or exc})') from None
        finally:
            shutil.rmtree(self._stage, ignore_errors=True)
        return self.path

    def abort(self) -> None:
        """Stop and delete the partial bag (``path`` is left as it was)."""
        if not getattr(self, '_closed', False):
            self._closed = True
            try:
                self._writer.abort()
            except Exception:   # already broken: the staging directory goes anyway
                pass
            shutil.rmtree(self._stage, ignore_errors=True)

    def __enter__(self) -> 'BagWriter':
        return self

    def __exit__(self, exc_type, exc, tb) -> None:
        # complete: moved under its name; an exception on the way: nothing left
        (self.close if exc_type is None else self.abort)()

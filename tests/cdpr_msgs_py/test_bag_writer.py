"""
cdpr_msgs_py.bag_writer: rosbags' bag directory, the same bytes, read back by readers not ours.

The packed record and index writing must leave the file exactly as the stock
``rosbags.rosbag2.Writer`` writes it (several chunks, several topics); the bag
reads back with rosbags' Reader and the ``mcap`` library; it appears under its
name only when complete.
"""
import filecmp
from pathlib import Path

import pytest
from mcap.reader import make_reader
from rosbags.rosbag2 import CompressionFormat, CompressionMode, Reader, StoragePlugin, Writer
from rosbags.typesys import get_typestore, Stores

from cdpr_msgs_py import mcap_io
from cdpr_msgs_py.bag_writer import BagWriteError, BagWriter

STORE = get_typestore(Stores.ROS2_JAZZY)
JS = 'sensor_msgs/msg/JointState'
STRING = 'std_msgs/msg/String'


def _messages(n=9000):
    """(topic index, log time, CDR): ~1.5 MB, so more than one 1 MB chunk; times not sorted."""
    out = []
    for k in range(n):
        text = STORE.types[STRING](data='x' * (k % 300))
        out.append((k % 3, 1_700_000_000 * 10**9 + k * 10**6 - (k % 7) * 10**5,
                    bytes(STORE.serialize_cdr(text, STRING))))
    return out


TOPICS = [('/a', STRING), ('/b', JS), ('/c', STRING)]


def _stock(path: Path, messages):
    """The same bag written by rosbags' own Writer (same definitions, hashes and QoS)."""
    w = Writer(path, version=9, storage_plugin=StoragePlugin.MCAP)
    w.set_compression(CompressionMode.STORAGE, CompressionFormat.ZSTD)
    w.open()
    store = get_typestore(Stores.EMPTY)
    conns = []
    for topic, type_name in TOPICS:
        enc, text = mcap_io.message_definition(type_name)
        mcap_io.register_definition(store, type_name, enc, text)
        conns.append(w.add_connection(
            topic, type_name, msgdef=text, rihs01=store.hash_rihs01(type_name),
            offered_qos_profiles=mcap_io._rosbags_qos([mcap_io.default_offered_qos()])))
    for i, t, data in messages:
        w.write(conns[i], t, data)
    w.close()
    return path


def _ours(path: Path, messages):
    with BagWriter(path) as w:
        conns = [w.add_topic(topic, type_name) for topic, type_name in TOPICS]
        for i, t, data in messages:
            w.write(conns[i], t, data)
        assert w.message_count == len(messages)
    return path


def test_same_bytes_as_rosbags_writer(tmp_path):
    # Seen to fail with the index entries written as (offset, time) instead of
    # (time, offset) in close_chunk, and with publish time != log time in write.
    messages = _messages()
    ours = _ours(tmp_path / 'bag', messages)
    stock = _stock(tmp_path / 'stock' / 'bag', messages)
    assert filecmp.cmp(ours / 'bag.mcap', stock / 'bag.mcap', shallow=False)
    assert (ours / 'metadata.yaml').read_text() == (stock / 'metadata.yaml').read_text()
    assert sorted(p.name for p in tmp_path.iterdir()) == ['bag', 'stock']   # no staging left


def test_read_back_by_rosbags_and_the_mcap_library(tmp_path):
    messages = _messages(3000)
    path = _ours(tmp_path / 'out', messages)
    want = sorted(((TOPICS[i][0], t, data) for i, t, data in messages), key=lambda m: m[1])
    with Reader(path) as r:
        assert r.message_count == len(messages)
        got = [(c.topic, t, bytes(d)) for c, t, d in r.messages()]
        assert {c.topic: c.msgtype for c in r.connections} == dict(TOPICS)
    assert sorted(got, key=lambda m: m[1]) == want
    with open(path / 'out.mcap', 'rb') as f:
        got = [(ch.topic, m.log_time, m.data) for _, ch, m in make_reader(f).iter_messages(
            log_time_order=True)]
    assert got == sorted(want, key=lambda m: m[1])


def test_nothing_under_the_name_until_complete(tmp_path):
    out = tmp_path / 'out'
    with pytest.raises(RuntimeError):
        with BagWriter(out) as w:
            conn = w.add_topic('/a', STRING)
            w.write(conn, 1, _messages(1)[0][2])
            assert not out.exists()
            raise RuntimeError('interrupted')
    assert list(tmp_path.iterdir()) == []


def test_existing_path_and_overwrite(tmp_path):
    out = _ours(tmp_path / 'out', _messages(10))
    with pytest.raises(BagWriteError, match='exists already'):
        BagWriter(out)
    _ours_fresh = _messages(20)
    with BagWriter(out, overwrite=True) as w:
        conn = w.add_topic('/a', STRING)
        for _, t, data in _ours_fresh:
            w.write(conn, t, data)
    with Reader(out) as r:
        assert r.message_count == 20
    other = tmp_path / 'notes'
    other.mkdir()
    (other / 'keep.txt').write_text('not a bag')
    with pytest.raises(BagWriteError, match='not a bag directory'):
        BagWriter(other, overwrite=True)
    assert (other / 'keep.txt').read_text() == 'not a bag'
    assert sorted(p.name for p in tmp_path.iterdir()) == ['notes', 'out']


def test_recorded_definition_of_a_type_that_is_not_installed(tmp_path):
    definition = ('ros2msg', 'float64 x\nstring label\n')
    with BagWriter(tmp_path / 'out') as w:
        conn = w.add_topic('/probe', 'alien_msgs/msg/Probe', definition=definition)
        w.write(conn, 5, b'\x00\x01\x00\x00' + bytes(8) + b'\x01\x00\x00\x00\x00')
    with Reader(tmp_path / 'out') as r:
        (c,) = r.connections
        assert c.msgtype == 'alien_msgs/msg/Probe' and c.msgdef.data == definition[1]
    with pytest.raises(mcap_io.MessageTypeError):
        with BagWriter(tmp_path / 'out2') as w:
            w.add_topic('/probe', 'alien_msgs/msg/Probe')

"""
cdpr_msgs_py.bags reads every rosbag2 bag form, written by writers that are not ours.

Writers: the ``rosbags`` library's rosbag2 ``Writer`` (mcap and sqlite3 storage,
rosbag2 ``file`` / ``message`` zstd compression, MCAP chunk compression) and the
``mcap`` library's ``Writer`` (zstd, lz4 and uncompressed chunks). Split bags
and the ``metadata.yaml`` of older rosbag2 versions are written here by hand
from rosbag2's formats (``rosbag2_storage/include/rosbag2_storage/yaml.hpp``
and ``qos.cpp``, rosbag2 branches foxy/galactic: version 4 with QoS as a YAML
string of integer policies, no ``files``; humble: version 5, adds ``files``;
iron: 7 adds ``type_description_hash``; 8 adds ``ros_distro``; jazzy: 9,
QoS as a YAML list with string policies).
"""
import shutil
from pathlib import Path

import pytest
import yaml
from mcap.writer import CompressionType
from mcap.writer import Writer as McapLibWriter
from rosbags.interfaces import Qos, QosDurability, QosHistory, QosLiveliness, QosReliability
from rosbags.interfaces import QosTime
from rosbags.rosbag2 import CompressionFormat, CompressionMode, StoragePlugin, Writer
from rosbags.typesys import Stores, get_typestore

from cdpr_msgs_py import bags, mcap_io

STORE = get_typestore(Stores.ROS2_JAZZY)
T0 = 1_700_000_000 * 10**9
JS, POSE, CHATTER = '/cdpr/joint_states', '/laser_tracker/pose', '/chatter'
TYPES = {JS: 'sensor_msgs/msg/JointState', POSE: 'geometry_msgs/msg/PoseStamped',
         CHATTER: 'std_msgs/msg/String'}
INFINITE = QosTime(9223372036, 854775807)
#: Offered QoS of /laser_tracker/pose: non-default everything, to see it come back.
POSE_QOS = Qos(QosHistory.KEEP_LAST, 7, QosReliability.BEST_EFFORT,
               QosDurability.TRANSIENT_LOCAL, QosTime(1, 500), INFINITE,
               QosLiveliness.AUTOMATIC, INFINITE, False)
POSE_QOS_V9 = {'history': 'keep_last', 'depth': 7, 'reliability': 'best_effort',
               'durability': 'transient_local', 'deadline': {'sec': 1, 'nsec': 500},
               'lifespan': {'sec': 9223372036, 'nsec': 854775807}, 'liveliness': 'automatic',
               'liveliness_lease_duration': {'sec': 9223372036, 'nsec': 854775807},
               'avoid_ros_namespace_conventions': False}
#: The same profile as rosbag2 < 9 stores it: a YAML string with integer policies (rmw enums).
POSE_QOS_V8_TEXT = ('- history: 1\n  depth: 7\n  reliability: 2\n  durability: 1\n'
                    '  deadline:\n    sec: 1\n    nsec: 500\n'
                    '  lifespan:\n    sec: 9223372036\n    nsec: 854775807\n'
                    '  liveliness: 1\n'
                    '  liveliness_lease_duration:\n    sec: 9223372036\n    nsec: 854775807\n'
                    '  avoid_ros_namespace_conventions: false')


def _cdr(topic, k):
    cls = STORE.types
    stamp = cls['builtin_interfaces/msg/Time'](sec=1_700_000_000 + k // 10, nanosec=k)
    header = cls['std_msgs/msg/Header'](stamp=stamp, frame_id='cdpr_base')
    if topic == JS:
        import numpy as np
        msg = cls[TYPES[JS]](header=header, name=['winch_1', 'winch_2'],
                             position=np.array([0.5 * k, -1.0]), velocity=np.array([]),
                             effort=np.array([]))
    elif topic == POSE:
        geo = 'geometry_msgs/msg/'
        msg = cls[TYPES[POSE]](header=header, pose=cls[geo + 'Pose'](
            position=cls[geo + 'Point'](x=0.1 * k, y=0.2, z=1.0),
            orientation=cls[geo + 'Quaternion'](x=0.0, y=0.0, z=0.0, w=1.0)))
    else:
        msg = cls[TYPES[CHATTER]](data=f'hello {k}')
    return bytes(STORE.serialize_cdr(msg, TYPES[topic]))


def _messages(n=30):
    """(topic, type, log time, bytes) in log-time order; two topics share each time stamp."""
    out = []
    for k in range(n):
        t = T0 + k * 10_000_000
        out.append((JS, TYPES[JS], t, _cdr(JS, k)))
        out.append((POSE, TYPES[POSE], t, _cdr(POSE, k)))
        if k % 3 == 0:
            out.append((CHATTER, TYPES[CHATTER], t + 5_000_000, _cdr(CHATTER, k)))
    return out


def _rosbags_bag(path, messages, storage='mcap', compression=None, version=9):
    """Write a bag directory with rosbags' Writer; returns its path."""
    plugin = StoragePlugin.MCAP if storage == 'mcap' else StoragePlugin.SQLITE3
    w = Writer(path, version=version, storage_plugin=plugin)
    if compression is not None:
        w.set_compression(compression, CompressionFormat.ZSTD)
    w.open()
    conns = {}
    for topic, type_name, t, data in messages:
        if topic not in conns:
            conns[topic] = w.add_connection(
                topic, type_name, typestore=STORE,
                offered_qos_profiles=[POSE_QOS] if topic == POSE else [])
        w.write(conns[topic], t, data)
    w.close()
    return path


def _check(bag, messages, topics=None):
    wanted = [m for m in messages if topics is None or m[0] in topics]
    got = [tuple(m) for m in bag.messages(topics)]
    assert got == wanted  # topics, types, log times, bytes and order
    counts = {}
    for topic, *_ in messages:
        counts[topic] = counts.get(topic, 0) + 1
    assert {n: (t.type_name, t.message_count) for n, t in bag.topics.items()} == {
        n: (TYPES[n], c) for n, c in counts.items()}
    assert bag.message_count == len(messages)
    assert bag.time_range == (messages[0][2], max(m[2] for m in messages))
    assert bag.topics[POSE].offered_qos == (POSE_QOS_V9,)
    assert bag.topics[JS].serialization_format == 'cdr'


@pytest.mark.parametrize('storage,compression', [
    ('mcap', None), ('mcap', CompressionMode.STORAGE), ('mcap', CompressionMode.FILE),
    ('mcap', CompressionMode.MESSAGE), ('sqlite3', None), ('sqlite3', CompressionMode.FILE),
    ('sqlite3', CompressionMode.MESSAGE)])
def test_rosbags_written_bag_directory(tmp_path, storage, compression):
    messages = _messages()
    path = _rosbags_bag(tmp_path / 'bag', messages, storage, compression)
    with bags.open_bag(path) as bag:
        assert bag.storage_id == storage
        _check(bag, messages)
        _check(bag, messages, topics=[POSE, CHATTER])
    # metadata.yaml itself is accepted as the bag's name
    with bags.open_bag(path / 'metadata.yaml') as bag:
        assert [tuple(m) for m in bag.messages()] == messages


@pytest.mark.parametrize('storage,suffix', [('mcap', '.mcap'), ('sqlite3', '.db3')])
def test_single_storage_file(tmp_path, storage, suffix):
    messages = _messages()
    path = _rosbags_bag(tmp_path / 'bag', messages, storage,
                        CompressionMode.STORAGE if storage == 'mcap' else None)
    (single,) = path.glob('*' + suffix)
    moved = tmp_path / ('alone' + suffix)
    single.rename(moved)
    shutil.rmtree(path)
    with bags.open_bag(moved) as bag:
        assert bag.files == (moved,)
        _check(bag, messages)


def _metadata(version, storage, files, messages):
    """metadata.yaml text of a split bag in rosbag2 format ``version`` (4, 5, 8 or 9)."""
    topics = []
    for name in dict.fromkeys(m[0] for m in messages):
        qos_text = POSE_QOS_V8_TEXT if name == POSE else ''
        entry = {'name': name, 'type': TYPES[name], 'serialization_format': 'cdr',
                 'offered_qos_profiles': (qos_text if version < 9 else
                                          ([POSE_QOS_V9] if name == POSE else []))}
        if version >= 7:
            entry['type_description_hash'] = STORE.hash_rihs01(TYPES[name])
        topics.append({'topic_metadata': entry,
                       'message_count': sum(1 for m in messages if m[0] == name)})
    start = min(m[2] for m in messages)
    info = {'version': version, 'storage_identifier': storage,
            'relative_file_paths': [f for f, _ in files],
            'duration': {'nanoseconds': max(m[2] for m in messages) - start},
            'starting_time': {'nanoseconds_since_epoch': start},
            'message_count': len(messages), 'topics_with_message_count': topics,
            'compression_format': '', 'compression_mode': ''}
    if version >= 5:
        info['files'] = [{'path': f, 'starting_time': {'nanoseconds_since_epoch': part[0][2]},
                          'duration': {'nanoseconds': part[-1][2] - part[0][2]},
                          'message_count': len(part)} for f, part in files]
    if version >= 6:
        info['custom_data'] = {}
    if version >= 8:
        info['ros_distro'] = 'jazzy' if version == 9 else 'iron'
    return yaml.safe_dump({'rosbag2_bagfile_information': info}, sort_keys=False)


def _split_bag(tmp_path, storage, version, messages, n_files=3, interleaved=False):
    """A bag split into n_files storage files written by rosbags, metadata by hand.

    ``interleaved``: message j goes to file j % n_files (files overlap in time).
    """
    suffix = '.mcap' if storage == 'mcap' else '.db3'
    bag = tmp_path / 'split'
    bag.mkdir()
    size = -(-len(messages) // n_files)
    files = []
    for i in range(n_files):
        part = (messages[i::n_files] if interleaved else messages[i * size:(i + 1) * size])
        one = _rosbags_bag(tmp_path / f'part{i}', part, storage)
        name = f'split_{i}{suffix}'
        next(one.glob('*' + suffix)).rename(bag / name)
        files.append((name, part))
    (bag / 'metadata.yaml').write_text(_metadata(version, storage, files, messages))
    return bag


@pytest.mark.parametrize('version', [4, 5, 8, 9])
@pytest.mark.parametrize('storage', ['mcap', 'sqlite3'])
def test_split_bag_every_metadata_version(tmp_path, storage, version):
    messages = _messages(40)
    path = _split_bag(tmp_path, storage, version, messages)
    with bags.open_bag(path) as bag:
        suffix = 'mcap' if storage == 'mcap' else 'db3'
        assert [f.name for f in bag.files] == [f'split_{i}.{suffix}' for i in range(3)]
        _check(bag, messages)
        _check(bag, messages, topics=[JS])


def test_split_files_that_overlap_in_time_are_merged(tmp_path):
    messages = _messages(40)
    path = _split_bag(tmp_path, 'sqlite3', 9, messages, interleaved=True)
    # log-time order; the same log time: file order, then the order within the file
    expected = [m for _, m in sorted(enumerate(messages),
                                     key=lambda im: (im[1][2], im[0] % 3, im[0]))]
    assert expected != messages
    with bags.open_bag(path) as bag:
        _check(bag, expected)


def test_directory_without_metadata_reads_its_files_in_name_order(tmp_path):
    messages = _messages(40)
    path = _split_bag(tmp_path, 'mcap', 9, messages, n_files=3)
    (path / 'metadata.yaml').unlink()
    # natural order: split_2 before split_10
    (path / 'split_2.mcap').rename(path / 'split_10.mcap')
    (path / 'split_1.mcap').rename(path / 'split_2.mcap')
    with bags.open_bag(path) as bag:
        assert [f.name for f in bag.files] == ['split_0.mcap', 'split_2.mcap', 'split_10.mcap']
        _check(bag, messages)


def _arrival_order(messages):
    """The messages in a write order that is not log-time order (10..19 reversed)."""
    order = list(messages)
    order[10:20] = order[10:20][::-1]
    return order


def _mcap_lib_file(path, messages, compression, qos_text):
    """A ROS 2 MCAP written with the mcap library (small chunks), in ``_arrival_order``."""
    with open(path, 'wb') as f:
        w = McapLibWriter(f, chunk_size=600, compression=compression)
        w.start(profile='ros2', library='mcap test')
        channels = {}
        for topic, type_name, t, data in messages:
            if topic not in channels:
                enc, text = mcap_io.message_definition(type_name)
                sid = w.register_schema(type_name, enc, text.encode())
                meta = {'offered_qos_profiles': qos_text if topic == POSE else ''}
                channels[topic] = w.register_channel(topic, 'cdr', sid, metadata=meta)
        # rosbag2 writes in arrival order, which need not be log-time order
        for seq, (topic, _, t, data) in enumerate(_arrival_order(messages)):
            w.add_message(channels[topic], log_time=t, data=data, publish_time=t, sequence=seq)
        w.finish()
    return path


@pytest.mark.parametrize('compression', [CompressionType.ZSTD, CompressionType.LZ4,
                                         CompressionType.NONE])
@pytest.mark.parametrize('qos_text', [POSE_QOS_V8_TEXT, yaml.safe_dump([POSE_QOS_V9])])
def test_mcap_library_file_chunk_compression(tmp_path, compression, qos_text):
    messages = _messages()
    path = _mcap_lib_file(tmp_path / 'lib.mcap', messages, compression, qos_text)
    with bags.open_bag(path) as bag:
        # log-time order; the same log time keeps the file's order
        _check(bag, sorted(_arrival_order(messages), key=lambda m: m[2]))
        (profile,) = bags.qos_profiles(bag.topics[POSE])
    from rclpy.qos import DurabilityPolicy, ReliabilityPolicy
    assert profile.depth == 7 and profile.reliability == ReliabilityPolicy.BEST_EFFORT
    assert profile.durability == DurabilityPolicy.TRANSIENT_LOCAL
    assert profile.deadline.nanoseconds == 1_000_000_500


def test_read_messages_and_deserialize(tmp_path):
    messages = _messages(5)
    path = _rosbags_bag(tmp_path / 'bag', messages, 'sqlite3')
    got = list(bags.read_messages(path, topics=[JS]))
    assert [m.log_time for m in got] == [m[2] for m in messages if m[0] == JS]
    js = bags.deserialize(got[3])
    assert list(js.name) == ['winch_1', 'winch_2'] and list(js.position) == [1.5, -1.0]
    assert js.header.frame_id == 'cdpr_base' and js.header.stamp.nanosec == 3


# -- errors -------------------------------------------------------------------------
def _error(path):
    with pytest.raises(bags.BagError) as e:
        with bags.open_bag(path) as bag:
            list(bag.messages())
    text = str(e.value)
    assert '\n' not in text
    return text


def test_errors_name_the_file(tmp_path):
    good = _rosbags_bag(tmp_path / 'good', _messages(200), 'mcap')
    good_mcap = next(good.glob('*.mcap'))
    good_db3 = next(_rosbags_bag(tmp_path / 'gooddb', _messages(20), 'sqlite3').glob('*.db3'))
    cases = []

    missing = tmp_path / 'missing'
    cases.append((missing, missing, 'not found'))
    empty_dir = tmp_path / 'empty_dir'
    empty_dir.mkdir()
    (empty_dir / 'notes.txt').write_text('no bag here\n')
    cases.append((empty_dir, empty_dir, 'no metadata.yaml and no .mcap or .db3'))
    text = tmp_path / 'text.mcap'
    text.write_text('not a recording\n' * 10)
    cases.append((text, text, 'not an MCAP file'))
    truncated = tmp_path / 'truncated.mcap'
    truncated.write_bytes(good_mcap.read_bytes()[:1500])
    cases.append((truncated, truncated, 'truncated'))
    not_db3 = tmp_path / 'x.db3'
    not_db3.write_bytes(b'\x00' * 4096)
    cases.append((not_db3, not_db3, 'not an SQLite3'))
    cut_db3 = tmp_path / 'cut.db3'
    cut_db3.write_bytes(good_db3.read_bytes()[:600])
    cases.append((cut_db3, cut_db3, 'cut.db3'))
    other = tmp_path / 'run.bag'
    other.write_bytes(b'#ROSBAG V2.0\n' + bytes(100))
    cases.append((other, other, 'unknown storage'))

    bad_yaml = shutil.copytree(good, tmp_path / 'bad_yaml')
    (bad_yaml / 'metadata.yaml').write_text('rosbag2_bagfile_information: [unclosed\n')
    cases.append((bad_yaml, bad_yaml / 'metadata.yaml', 'metadata'))
    lost_file = shutil.copytree(good, tmp_path / 'lost_file')
    next(lost_file.glob('*.mcap')).unlink()
    cases.append((lost_file, lost_file / 'good.mcap', 'not found'))
    unknown = shutil.copytree(good, tmp_path / 'unknown_storage')
    meta = unknown / 'metadata.yaml'
    meta.write_text(meta.read_text().replace('storage_identifier: mcap',
                                             'storage_identifier: rosbag_v1'))
    cases.append((unknown, meta, "unknown storage 'rosbag_v1'"))

    # a corrupt chunk in an otherwise intact file: found while reading, names the file
    corrupt = tmp_path / 'corrupt.mcap'
    _mcap_lib_file(corrupt, _messages(), CompressionType.ZSTD, '')
    data = bytearray(corrupt.read_bytes())
    for i in range(200, 260):
        data[i] ^= 0x5A
    corrupt.write_bytes(bytes(data))
    cases.append((corrupt, corrupt, 'corrupt'))

    for path, named, what in cases:
        message = _error(path)
        assert message.startswith(f'{named}:'), (path, message)
        assert what in message, (path, message)


def test_topic_with_two_types_is_refused(tmp_path):
    path = tmp_path / 'two.mcap'
    with open(path, 'wb') as f:
        w = McapLibWriter(f)
        w.start(profile='ros2', library='test')
        for type_name in ('std_msgs/msg/String', 'geometry_msgs/msg/PoseStamped'):
            enc, text = mcap_io.message_definition(type_name)
            sid = w.register_schema(type_name, enc, text.encode())
            cid = w.register_channel('/same', 'cdr', sid)
            w.add_message(cid, log_time=1, data=_cdr(CHATTER, 0), publish_time=1)
        w.finish()
    message = _error(path)
    assert message.startswith(f'{path}:') and '/same' in message and 'several types' in message


def test_bundled_recordings_are_read(tmp_path):
    recordings = Path(__file__).resolve().parents[2] / 'recordings'
    files = sorted(recordings.glob('*.mcap'))
    assert len(files) >= 5   # the spiral pair, hardware-like, calibration pair
    for f in files:
        side = yaml.safe_load(f.with_suffix('.yaml').read_text())
        with bags.open_bag(f) as bag:
            assert bag.message_count == side['messages']
            assert {n: t.type_name for n, t in bag.topics.items()} == side['topics']
            times = [m.log_time for m in bag.messages()]
        assert times == sorted(times) and len(times) == side['messages']

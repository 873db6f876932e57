"""mcap_io: rosbag2-style MCAP writing, reading back with the plain mcap reader, errors."""
import yaml
import pytest
from geometry_msgs.msg import PoseStamped, WrenchStamped
from mcap.reader import make_reader
from mcap.writer import Writer
from rclpy.serialization import deserialize_message, serialize_message
from sensor_msgs.msg import JointState
from std_msgs.msg import String

from cdpr_msgs_py import mcap_io
from harness import write_unknown_type_mcap


def _pose(k):
    m = PoseStamped()
    m.header.stamp.sec, m.header.stamp.nanosec = 100 + k, 250_000_000
    m.header.frame_id = 'cdpr_base'
    m.pose.position.x, m.pose.position.y, m.pose.position.z = 0.1 * k, -0.2, 1.5
    m.pose.orientation.z, m.pose.orientation.w = 0.6, 0.8
    return m


def _joints(k):
    m = JointState()
    m.header.stamp.sec = 100 + k
    m.name = ['winch_1', 'winch_2']
    m.position = [1.0 + k, 2.5]
    m.effort = [30.0, 40.0 + k]
    return m


def test_round_trip_read_back_with_plain_mcap_reader(tmp_path):
    path = tmp_path / 'rt.mcap'
    with mcap_io.McapWriter(path) as w:
        for k in range(5):
            t = (100 + k) * 1_000_000_000
            w.add('/laser_tracker/pose', _pose(k), t)
            w.add('/cdpr/joint_states', _joints(k), t, publish_time_ns=t + 7)
        w.add('/cdpr/gravity_wrench', WrenchStamped(), 200 * 10**9)
    assert not (tmp_path / 'rt.mcap.part').exists()

    with open(path, 'rb') as f:
        reader = make_reader(f)
        assert reader.get_header().profile == 'ros2'
        got = list(reader.iter_messages())
        summary = reader.get_summary()
    assert len(got) == 11
    for schema, channel, _ in got:
        assert schema.encoding == 'ros2msg'
        assert channel.message_encoding == 'cdr'
        qos = yaml.safe_load(channel.metadata['offered_qos_profiles'])
        assert isinstance(qos, list) and len(qos) == 1
        assert set(qos[0]) == {'history', 'depth', 'reliability', 'durability', 'deadline',
                               'lifespan', 'liveliness', 'liveliness_lease_duration',
                               'avoid_ros_namespace_conventions'}
        assert qos[0]['reliability'] == 'reliable' and qos[0]['durability'] == 'volatile'
        assert set(qos[0]['deadline']) == {'sec', 'nsec'}
    names = {s.name for s in summary.schemas.values()}
    assert names == {'geometry_msgs/msg/PoseStamped', 'sensor_msgs/msg/JointState',
                     'geometry_msgs/msg/WrenchStamped'}

    poses = [(m, deserialize_message(m.data, PoseStamped)) for s, c, m in got
             if c.topic == '/laser_tracker/pose']
    for k, (raw, msg) in enumerate(poses):
        assert raw.log_time == (100 + k) * 10**9
        assert msg.header.frame_id == 'cdpr_base'
        assert msg.header.stamp.sec == 100 + k and msg.header.stamp.nanosec == 250_000_000
        assert msg.pose.position.x == pytest.approx(0.1 * k)
        assert (msg.pose.orientation.z, msg.pose.orientation.w) == (0.6, 0.8)
    joints = [(m, deserialize_message(m.data, JointState)) for s, c, m in got
              if c.topic == '/cdpr/joint_states']
    for k, (raw, msg) in enumerate(joints):
        assert raw.publish_time == raw.log_time + 7 and raw.sequence == k
        assert list(msg.name) == ['winch_1', 'winch_2']
        assert list(msg.position) == [1.0 + k, 2.5] and list(msg.effort) == [30.0, 40.0 + k]

    # and through our own reader: (topic, type, bytes, log_time, publish_time)
    recs = list(mcap_io.read_messages(path, topics=['/cdpr/joint_states']))
    topic, type_name, data, log_time, publish_time = recs[2]
    assert (topic, type_name, log_time) == ('/cdpr/joint_states', 'sensor_msgs/msg/JointState',
                                            102 * 10**9)
    # (not byte-compared: CDR alignment padding bytes are not initialized by the serializer)
    assert deserialize_message(data, JointState) == _joints(2)
    assert list(mcap_io.deserialize(recs[2]).position) == [3.0, 2.5]


def test_schema_text_has_dependency_sections():
    enc, text = mcap_io.message_definition('geometry_msgs/msg/PoseStamped')
    assert enc == 'ros2msg'
    assert text.startswith('# A Pose with reference coordinate frame and timestamp')
    sections = [ln for ln in text.splitlines() if ln.startswith('MSG: ')]
    assert sections == ['MSG: geometry_msgs/Pose', 'MSG: geometry_msgs/Point',
                        'MSG: geometry_msgs/Quaternion', 'MSG: std_msgs/Header',
                        'MSG: builtin_interfaces/Time']
    lines = text.splitlines()
    for i, ln in enumerate(lines):
        if ln.startswith('MSG: '):
            assert lines[i - 1] == '=' * 80
    # each dependency once, recursively (Marker pulls in a deep tree)
    _, marker = mcap_io.message_definition('visualization_msgs/msg/MarkerArray')
    deps = [ln for ln in marker.splitlines() if ln.startswith('MSG: ')]
    assert len(deps) == len(set(deps)) and 'MSG: builtin_interfaces/Duration' in deps
    assert mcap_io.message_definition('rosgraph_msgs/msg/Clock')[1].count('MSG: ') == 1


def test_third_party_file_without_qos_metadata_is_readable(tmp_path):
    path = tmp_path / 'minimal.mcap'
    with open(path, 'wb') as f:
        w = Writer(f)
        w.start()  # no profile
        sid = w.register_schema('std_msgs/String', 'ros2msg', b'string data')
        cid = w.register_channel('/chatter', 'cdr', sid)
        for k in range(3):
            msg = String(data=f'hello {k}')
            w.add_message(cid, log_time=k * 1000, data=serialize_message(msg), publish_time=0)
        w.finish()
    with mcap_io.McapReader(path) as r:
        (ch,) = r.channels()
        assert ch.qos_yaml is None and ch.type_name == 'std_msgs/String'
        classes = mcap_io.load_message_classes(r)
        recs = list(r.messages())
    assert classes['/chatter'] is String
    assert [mcap_io.deserialize(x).data for x in recs] == ['hello 0', 'hello 1', 'hello 2']


def test_file_errors_name_the_file(tmp_path):
    good = tmp_path / 'good.mcap'
    with mcap_io.McapWriter(good) as w:
        for k in range(200):
            w.add('/p', _pose(k), k * 10**7)
    missing = tmp_path / 'missing.mcap'
    truncated = tmp_path / 'truncated.mcap'
    truncated.write_bytes(good.read_bytes()[: good.stat().st_size // 2])
    text = tmp_path / 'text.mcap'
    text.write_text('not a recording\n' * 10)
    empty = tmp_path / 'empty.mcap'
    empty.write_bytes(b'')
    for bad, what in ((missing, 'not found'), (truncated, 'truncated'),
                      (text, 'not an MCAP file'), (empty, 'not an MCAP file'),
                      (tmp_path, 'directory')):
        with pytest.raises(mcap_io.McapFileError) as e:
            list(mcap_io.read_messages(bad))
        assert str(bad) in str(e.value) and what in str(e.value)


def test_unloadable_type_names_file_and_type(tmp_path):
    path = write_unknown_type_mcap(tmp_path / 'alien.mcap')
    with mcap_io.McapReader(path) as r:
        with pytest.raises(mcap_io.MessageTypeError) as e:
            mcap_io.load_message_classes(r)
    assert str(path) in str(e.value) and 'alien_msgs/msg/Probe' in str(e.value)
    with pytest.raises(mcap_io.MessageTypeError):
        mcap_io.get_message_class('geometry_msgs/msg/NoSuchType')
    with pytest.raises(mcap_io.MessageTypeError):
        mcap_io.message_definition('alien_msgs/msg/Probe')


def test_qos_yaml_both_rosbag2_forms():
    from rclpy.qos import DurabilityPolicy, ReliabilityPolicy
    new = mcap_io.qos_profiles_to_yaml([mcap_io.default_offered_qos(50)])
    (p,) = mcap_io.qos_profiles_from_yaml(new)
    assert p.depth == 50 and p.reliability == ReliabilityPolicy.RELIABLE
    # Humble/Iron style: integer policies, Foxy-era infinite durations
    old = ('- history: 3\n  depth: 0\n  reliability: 2\n  durability: 1\n'
           '  deadline:\n    sec: 2147483647\n    nsec: 4294967295\n'
           '  lifespan:\n    sec: 0\n    nsec: 0\n  liveliness: 1\n'
           '  liveliness_lease_duration:\n    sec: 0\n    nsec: 0\n'
           '  avoid_ros_namespace_conventions: false\n')
    (q,) = mcap_io.qos_profiles_from_yaml(old)
    assert q.reliability == ReliabilityPolicy.BEST_EFFORT
    assert q.durability == DurabilityPolicy.TRANSIENT_LOCAL
    assert mcap_io.qos_profiles_from_yaml('') == []

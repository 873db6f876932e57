"""mcap_io: rosbag2-style MCAP writing with exact CDR, read back with readers that are not ours."""
import hashlib
from pathlib import Path

import pytest
import yaml
from geometry_msgs.msg import PoseStamped, WrenchStamped
from mcap.reader import make_reader
from rclpy.serialization import deserialize_message, serialize_message
from rosbags.highlevel import AnyReader
from rosbags.typesys import Stores, get_typestore
from sensor_msgs.msg import JointState

from cdpr_msgs_py import bags, mcap_io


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
            w.add('/cdpr/joint_states', _joints(k), t)
        w.add('/cdpr/gravity_wrench', WrenchStamped(), 200 * 10**9)
    assert sorted(p.name for p in tmp_path.iterdir()) == ['rt.mcap']  # no temp left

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
        assert raw.publish_time == raw.log_time == (100 + k) * 10**9
        assert list(msg.name) == ['winch_1', 'winch_2']
        assert list(msg.position) == [1.0 + k, 2.5] and list(msg.effort) == [30.0, 40.0 + k]

    # and through our own reader: (topic, type, log_time, bytes), exact bytes
    recs = list(bags.read_messages(path, topics=['/cdpr/joint_states']))
    topic, type_name, log_time, data = recs[2]
    assert (topic, type_name, log_time) == ('/cdpr/joint_states', 'sensor_msgs/msg/JointState',
                                            102 * 10**9)
    assert data == joints[2][0].data
    assert deserialize_message(data, JointState) == _joints(2)
    assert list(bags.deserialize(recs[2]).position) == [3.0, 2.5]


def _reference_cdr(msg, type_name):
    """CDR of an rclpy message serialized field by field by rosbags (independent of ours)."""
    store = get_typestore(Stores.ROS2_JAZZY)

    def convert(value, name):
        cls = store.types[name]
        fields = {}
        for field, desc in store.fielddefs[name][1]:
            v = getattr(value, field)
            node, arg = desc
            if node == 2:  # NAME: nested message
                v = convert(v, arg)
            elif node in (3, 4):  # ARRAY / SEQUENCE
                (sub_node, sub_arg), _ = arg
                if sub_node == 2:
                    v = [convert(x, sub_arg) for x in v]
                elif sub_arg[0] == 'string':
                    v = list(v)
                else:
                    import numpy as np
                    v = np.asarray(v, dtype={'float64': np.float64, 'float32': np.float32,
                                             'uint8': np.uint8}[sub_arg[0]])
            fields[field] = v
        return cls(**fields)

    return bytes(store.serialize_cdr(convert(msg, type_name), type_name))


def test_every_message_is_its_exact_cdr(tmp_path):
    # rclpy 7.1.6 pads a JointState with 8 uninitialized bytes and leaves alignment gaps
    # uninitialized: the writer must not copy that.
    js = _joints(3)
    js.header.frame_id = 'base'
    wrench = WrenchStamped()
    wrench.wrench.force.z = -73.7
    raw_js = serialize_message(js)
    assert len(raw_js) > len(_reference_cdr(js, 'sensor_msgs/msg/JointState'))  # the defect
    path = tmp_path / 'exact.mcap'
    with mcap_io.McapWriter(path) as w:
        w.add('/cdpr/joint_states', js, 10)
        w.add('/cdpr/gravity_wrench', wrench, 10)
        w.add('/cdpr/joint_states', raw_js, 20)  # raw bytes are made exact too
    got = {(m.topic, m.log_time): m.data for m in bags.read_messages(path)}
    expected_js = _reference_cdr(js, 'sensor_msgs/msg/JointState')
    assert got[('/cdpr/joint_states', 10)] == expected_js
    assert got[('/cdpr/joint_states', 20)] == expected_js
    assert got[('/cdpr/gravity_wrench', 10)] == _reference_cdr(
        wrench, 'geometry_msgs/msg/WrenchStamped')
    # the strict decoder of rosbags finds no bytes left over, with the file's own definitions
    with AnyReader([path]) as reader:
        decoded = [reader.deserialize(raw, c.msgtype) for c, _, raw in reader.messages()]
    assert [list(d.position) for d in decoded if hasattr(d, 'position')] == [[4.0, 2.5]] * 2
    with pytest.raises(mcap_io.MessageTypeError, match='/cdpr/joint_states'):
        with mcap_io.McapWriter(tmp_path / 'bad.mcap') as w:
            w.add('/cdpr/joint_states', b'\x00\x01\x00\x00\x01', 0,
                  type_name='sensor_msgs/msg/JointState')
    assert not (tmp_path / 'bad.mcap').exists()
    assert sorted(p.name for p in tmp_path.iterdir()) == ['exact.mcap']


def test_same_messages_give_the_same_bytes(tmp_path):
    def write(directory):
        directory.mkdir()
        path = directory / 'run.mcap'
        with mcap_io.McapWriter(path) as w:
            for k in range(50):
                w.add('/cdpr/gravity_wrench', WrenchStamped(), k)
                w.add('/cdpr/joint_states', _joints(k), k)
                w.add('/laser_tracker/pose', _pose(k), k)
        return hashlib.sha256(path.read_bytes()).hexdigest()

    assert write(tmp_path / 'a') == write(tmp_path / 'b')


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


def test_unloadable_type_is_named():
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

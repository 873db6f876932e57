"""
cdpr_msgs_py.fast_cdr against serializers that are not ours: rclpy (C) and rosbags.

Decoders: the fields of every message equal rclpy's ``deserialize_message`` of
the same bytes (rclpy's and rosbags' serializations, both byte orders),
through a stream whose layout changes (the cached layout must notice). Encoders:
the bytes equal ``rosbags``' serialization of the same message, which its
strict decoder reads back.
"""
import array

import numpy as np
import pytest
from geometry_msgs.msg import WrenchStamped
from rclpy.serialization import deserialize_message, serialize_message
from rosbags.typesys import get_typestore, Stores
from sensor_msgs.msg import Imu, JointState

from cdpr_msgs_py import fast_cdr

STORE = get_typestore(Stores.ROS2_JAZZY)
T = STORE.types
JS = 'sensor_msgs/msg/JointState'


def _rosbags_js(stamp, frame, names, position=(), velocity=(), effort=()):
    return T[JS](header=T['std_msgs/msg/Header'](
        stamp=T['builtin_interfaces/msg/Time'](sec=stamp[0], nanosec=stamp[1]), frame_id=frame),
        name=list(names), position=np.array(position, dtype=float),
        velocity=np.array(velocity, dtype=float), effort=np.array(effort, dtype=float))


#: (stamp, frame_id, names, position, velocity, effort)
CASES = [
    ((1_700_000_000, 5), 'cdpr_base', ['winch_1', 'winch_2', 'winch_3', 'winch_4'],
     [0.1, -2.5, 3.25e-9, 1e300], [], []),
    ((0, 0), '', [], [], [], []),
    ((-3, 999_999_999), 'a', ['x'], [], [], []),
    ((7, 1), 'frame', ['w1', 'w22', 'w333'], [1.0, 2.0, 3.0], [4.0, 5.0, 6.0], [7.0, 8.0, 9.0]),
    ((7, 1), 'frame', ['w1', 'w22', 'w333'], [1.0, 2.0, 3.0], [], [7.0, 8.0, 9.0]),
    ((7, 1), 'frame', ['w1', 'w22', 'w333'], [1.0, 2.0, 3.0], [7.0, 8.0, 9.0], []),
    ((2, 3), 'bâse', ['Seil_ü', 'câble'], [float('nan'), float('inf')], [], [-0.0, 5e-324]),
]


def _same(js, ref):
    assert (js.header.stamp.sec, js.header.stamp.nanosec) == (ref.header.stamp.sec,
                                                               ref.header.stamp.nanosec)
    assert js.header.frame_id == ref.header.frame_id and list(js.name) == list(ref.name)
    for field in ('position', 'velocity', 'effort'):
        got = np.asarray(getattr(js, field), dtype=float)
        want = np.asarray(getattr(ref, field), dtype=float)
        assert got.tobytes() == want.tobytes(), field      # bit for bit, NaN included


def _serializations(stamp, frame, names, pos, vel, eff):
    """CDR of one message by rclpy and by rosbags (little- and big-endian)."""
    msg = JointState()
    msg.header.stamp.sec, msg.header.stamp.nanosec = stamp
    msg.header.frame_id = frame
    msg.name, msg.position, msg.velocity, msg.effort = names, pos, vel, eff
    rb = _rosbags_js(stamp, frame, names, pos, vel, eff)
    return (serialize_message(msg), bytes(STORE.serialize_cdr(rb, JS)),
            bytes(STORE.serialize_cdr(rb, JS, little_endian=False)))


def _stream():
    """CDR of CASES, each twice, per serializer (consecutive cases of one serializer)."""
    per_case = [_serializations(*case) for case in CASES]
    return [data for k in range(3) for forms in per_case for data in (forms[k], forms[k])]


def test_joint_state_decoder_equals_rclpy_through_a_changing_stream():
    # One decoder over the whole stream: its cached layout (names, offsets) must
    # notice every change of frame, names, array counts and byte order. Seen to fail
    # with the velocity/effort count check removed from _Layout.matches (cases 5 and 6
    # have the same size and names, and swap velocity and effort).
    decoder = fast_cdr.JointStateDecoder()
    for data in _stream():
        _same(decoder.decode(data), deserialize_message(data, JointState))


def test_trailing_bytes_do_not_pass_for_an_effort():
    # rclpy's CDR of a JointState carries 8 bytes after the message: with no effort it
    # has the size of the exact CDR of the same message with one effort. Seen to fail
    # (the effort read from the trailing bytes) with the effort count check removed.
    for frame in ('f', 'fr', 'fra', 'fram'):
        rclpy_cdr = _serializations((1, 2), frame, ['w1', 'w2'], [1.0, 2.0], [], [])[0]
        exact = _serializations((1, 2), frame, ['w1', 'w2'], [1.0, 2.0], [], [3.0])[1]
        if len(exact) == len(rclpy_cdr):
            break
    assert len(exact) == len(rclpy_cdr)
    decoder = fast_cdr.JointStateDecoder()
    for data in (exact, rclpy_cdr, exact):
        _same(decoder.decode(data), deserialize_message(data, JointState))


def test_names_list_is_reused_while_the_name_block_is_the_same():
    decoder = fast_cdr.JointStateDecoder()
    a, b = (bytes(STORE.serialize_cdr(_rosbags_js((k, 0), 'f', ['w1', 'w2'], [k, 2.0]), JS))
            for k in (1, 2))
    first = decoder.decode(a).name
    second = decoder.decode(b)
    assert second.name is first and list(second.position) == [2.0, 2.0]
    assert second.header.stamp.sec == 2


@pytest.mark.parametrize('data', [
    b'', b'\x00\x01\x00', b'\x01\x00\x00\x00' + bytes(40),    # no / bad encapsulation
    bytes(STORE.serialize_cdr(_rosbags_js((1, 2), 'f', ['w1'], [1.0]), JS))[:-4],  # truncated
    b'\x00\x01\x00\x00' + bytes(8) + b'\xff\xff\xff\x7f' + bytes(8),    # frame_id too long
    b'\x00\x01\x00\x00' + bytes(8) + b'\x01\x00\x00\x00\x00\x00\x00\x00'
    + b'\xff\xff\xff\x00' + bytes(12),                                   # name count too large
])
def test_bad_bytes_raise_cdr_error(data):
    with pytest.raises(fast_cdr.CdrError) as exc:
        fast_cdr.JointStateDecoder().decode(data)
    assert 'JointState' in str(exc.value) and '\n' not in str(exc.value)


def test_wrench_and_imu_decoders_equal_rclpy():
    w = WrenchStamped()
    w.header.stamp.sec, w.header.frame_id = 12, 'cdpr_base'
    w.wrench.force.x, w.wrench.force.z, w.wrench.torque.y = 0.5, -73.72, 1e-3
    imu = Imu()
    imu.header.stamp.nanosec, imu.header.frame_id = 77, 'imu_link'
    imu.orientation.x, imu.orientation.w = 0.1, 0.99
    imu.orientation_covariance[0] = -1.0
    imu.angular_velocity.z, imu.linear_acceleration.z = 0.25, 9.81
    imu.linear_acceleration_covariance[:] = np.arange(9.0)
    got = fast_cdr.decode_wrench_stamped(serialize_message(w))
    assert got.header.stamp.sec == 12 and got.header.frame_id == 'cdpr_base'
    for part in ('force', 'torque'):
        for ax in 'xyz':
            assert getattr(getattr(got.wrench, part), ax) == getattr(getattr(w.wrench, part), ax)
    ref = deserialize_message(serialize_message(imu), Imu)
    got = fast_cdr.decode_imu(serialize_message(imu))
    assert got.header.stamp.nanosec == 77 and got.header.frame_id == 'imu_link'
    for name in ('orientation_covariance', 'angular_velocity_covariance',
                 'linear_acceleration_covariance'):
        assert list(getattr(got, name)) == list(getattr(ref, name))
    assert (got.orientation.x, got.orientation.w) == (ref.orientation.x, ref.orientation.w)
    assert (got.angular_velocity.z, got.linear_acceleration.z) == (0.25, 9.81)
    with pytest.raises(fast_cdr.CdrError):
        fast_cdr.decode_imu(serialize_message(imu)[:60])


def _time(sec, nanosec):
    return T['builtin_interfaces/msg/Time'](sec=sec, nanosec=nanosec)


def _pose_ref(pose):
    g = 'geometry_msgs/msg/'
    return T[g + 'Pose'](position=T[g + 'Point'](x=pose[0], y=pose[1], z=pose[2]),
                         orientation=T[g + 'Quaternion'](x=pose[3], y=pose[4], z=pose[5],
                                                         w=pose[6]))


def _fill_pose(msg, stamp, pose):
    msg.header.stamp = fast_cdr.Time(*stamp)
    p, o = msg.pose.position, msg.pose.orientation
    p.x, p.y, p.z, o.x, o.y, o.z, o.w = pose


@pytest.mark.parametrize('frame', ['cdpr_base', '', 'abc', 'abcd'])   # every padding length
def test_encoders_equal_rosbags_serialization(frame):
    g = 'geometry_msgs/msg/'
    stamp, pose = (1_700_000_001, 999), (0.1, -0.2, 1.25, 0.0, 0.1, -0.05, 0.99)
    header = T['std_msgs/msg/Header'](stamp=_time(*stamp), frame_id=frame)
    enc = fast_cdr.PoseStampedEncoder(frame)
    _fill_pose(enc.msg, stamp, pose)
    pose_cdr = enc.encode()
    ref = T[g + 'PoseStamped'](header=header, pose=_pose_ref(pose))
    assert pose_cdr == bytes(STORE.serialize_cdr(ref, g + 'PoseStamped'))

    cov = fast_cdr.PoseWithCovarianceStampedEncoder(enc.msg)
    assert cov.msg.header is enc.msg.header and cov.msg.pose.pose is enc.msg.pose
    cov.msg.pose.covariance[:] = np.arange(36.0) * 1e-6      # in place, as the processor does
    ref = T[g + 'PoseWithCovarianceStamped'](header=header, pose=T[g + 'PoseWithCovariance'](
        pose=_pose_ref(pose), covariance=np.arange(36.0) * 1e-6))
    want = bytes(STORE.serialize_cdr(ref, g + 'PoseWithCovarianceStamped'))
    assert cov.encode() == want and cov.encode(pose_cdr) == want
    STORE.deserialize_cdr(want, g + 'PoseWithCovarianceStamped')

    odo = fast_cdr.OdometryEncoder(enc.msg, 'cdpr_platform')
    odo.msg.pose.covariance[:] = np.arange(36.0)
    odo.msg.twist.covariance[:] = -np.arange(36.0)
    t = odo.msg.twist.twist
    t.linear.x, t.linear.y, t.linear.z, t.angular.x, t.angular.y, t.angular.z = 1, 2, 3, 4, 5, 6
    twist = T[g + 'Twist'](linear=T[g + 'Vector3'](x=1.0, y=2.0, z=3.0),
                           angular=T[g + 'Vector3'](x=4.0, y=5.0, z=6.0))
    ref = T['nav_msgs/msg/Odometry'](
        header=header, child_frame_id='cdpr_platform',
        pose=T[g + 'PoseWithCovariance'](pose=_pose_ref(pose), covariance=np.arange(36.0)),
        twist=T[g + 'TwistWithCovariance'](twist=twist, covariance=-np.arange(36.0)))
    assert odo.encode() == bytes(STORE.serialize_cdr(ref, 'nav_msgs/msg/Odometry'))

    names = ['cable_1', 'c2', 'cable_three'][:len(frame) % 3 + 1]
    js = fast_cdr.JointStateEncoder(names, frame)
    js.msg.header.stamp = fast_cdr.Time(*stamp)
    m = len(names)
    for fill in (array.array('d', range(m)), list(range(m))):      # fast path and struct path
        js.msg.position, js.msg.effort = fill, array.array('d', [10.0 + k for k in range(m)])
        ref = _rosbags_js(stamp, frame, names, list(range(m)), [], [10.0 + k for k in range(m)])
        assert js.encode() == bytes(STORE.serialize_cdr(ref, JS))
    js.msg.effort = array.array('d', range(m + 1))
    with pytest.raises(ValueError):
        js.encode()
    for fields in (('position',), ('velocity',), ('position', 'velocity', 'effort')):
        enc = fast_cdr.JointStateEncoder(names, frame, fields)
        enc.msg.header.stamp = fast_cdr.Time(*stamp)
        values = {f: [0.5 * k for k in range(m)] if f in fields else [] for f in
                  ('position', 'velocity', 'effort')}
        for f in fields:
            setattr(enc.msg, f, values[f])
        ref = _rosbags_js(stamp, frame, names, values['position'], values['velocity'],
                          values['effort'])
        assert enc.encode() == bytes(STORE.serialize_cdr(ref, JS)), fields

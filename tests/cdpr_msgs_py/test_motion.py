"""Imu and TwistStamped conversions (cdpr_msgs_py.motion): round trips through CDR."""
import numpy as np
import pytest
from rclpy.serialization import deserialize_message, serialize_message

from cdpr_msgs_py import conversions as cv
from cdpr_msgs_py import motion


def _cdr_round_trip(msg):
    return deserialize_message(serialize_message(msg), type(msg))


def test_imu_round_trip_with_covariances_and_no_orientation():
    msg = motion.make_imu_message('imu_link', specific_force_variance=0.02**2,
                                  angular_velocity_variance=[1e-6, 2e-6, 3e-6])
    motion.fill_imu_message(msg, [0.1, -0.2, 9.81], [0.01, 0.02, -0.03], cv.ns_to_stamp(12345))
    back = _cdr_round_trip(msg)
    assert back.header.frame_id == 'imu_link' and cv.stamp_to_ns(back.header.stamp) == 12345
    assert [back.linear_acceleration.x, back.linear_acceleration.y,
            back.linear_acceleration.z] == [0.1, -0.2, 9.81]
    assert [back.angular_velocity.x, back.angular_velocity.y,
            back.angular_velocity.z] == [0.01, 0.02, -0.03]
    np.testing.assert_array_equal(np.reshape(back.linear_acceleration_covariance, (3, 3)),
                                  np.eye(3) * 0.02**2)
    np.testing.assert_array_equal(np.diag(np.reshape(back.angular_velocity_covariance, (3, 3))),
                                  [1e-6, 2e-6, 3e-6])
    assert back.orientation_covariance[0] == motion.NOT_PROVIDED     # REP 145: not provided


def test_imu_with_orientation():
    msg = motion.make_imu_message('imu', orientation_variance=1e-6)
    q = cv.rpy_to_quaternion(0.1, -0.2, 0.3)
    motion.fill_imu_message(msg, np.zeros(3), np.zeros(3), orientation_xyzw=q)
    back = _cdr_round_trip(msg)
    assert back.orientation_covariance[0] == 1e-6
    assert cv.quaternion_to_rpy(back.orientation.x, back.orientation.y, back.orientation.z,
                                back.orientation.w) == pytest.approx((0.1, -0.2, 0.3))


def test_bad_covariance_size_is_an_error():
    with pytest.raises(ValueError, match='takes 1, 3 or 9 values'):
        motion.make_imu_message('imu', specific_force_variance=[1.0, 2.0])


def test_twist_round_trip():
    twist = np.array([0.1, -0.2, 0.3, 0.01, -0.02, 0.03])
    msg = motion.twist_to_twist_stamped(twist, cv.ns_to_stamp(7), frame_id='cdpr_base')
    back = _cdr_round_trip(msg)
    assert back.header.frame_id == 'cdpr_base'
    np.testing.assert_array_equal(motion.twist_stamped_to_array(back), twist)
    out = motion.make_twist_stamped('b')
    assert motion.twist_to_twist_stamped(2 * twist, out=out) is out
    np.testing.assert_array_equal(motion.twist_stamped_to_array(out.twist), 2 * twist)

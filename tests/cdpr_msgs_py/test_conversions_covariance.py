"""cdpr_msgs_py.conversions for PoseWithCovarianceStamped: layout, sharing, round trip."""
import numpy as np
from geometry_msgs.msg import PoseStamped, PoseWithCovarianceStamped
from rclpy.serialization import deserialize_message, serialize_message

from cdpr_msgs_py import conversions as cv


def test_covariance_is_row_major_and_survives_serialization():
    cov = np.arange(36, dtype=float).reshape(6, 6)     # not symmetric: row-major is visible
    pose = np.array([0.1, -0.2, 1.3, 0.01, -0.02, 2.5])
    pose_msg = cv.pose_to_pose_stamped(pose, stamp=cv.ns_to_stamp(123_456_789_012),
                                       frame_id='cdpr_base')
    msg = cv.make_pose_with_covariance_template(pose_msg)
    cv.covariance_to_message(cov, msg)
    assert msg.pose.covariance[1] == 1.0 and msg.pose.covariance[6] == 6.0   # [0, 1], [1, 0]
    back = deserialize_message(serialize_message(msg), PoseWithCovarianceStamped)
    p, c = cv.pose_with_covariance_to_arrays(back)
    np.testing.assert_array_equal(c, cov)
    np.testing.assert_allclose(p, pose, atol=1e-12)
    assert back.header.frame_id == 'cdpr_base'
    assert cv.stamp_to_ns(back.header.stamp) == 123_456_789_012


def test_template_shares_pose_and_header_with_the_pose_message():
    pose_msg = PoseStamped()
    pose_msg.header.frame_id = 'base'
    msg = cv.make_pose_with_covariance_template(pose_msg)
    cv.pose_to_pose_stamped([1.0, 2.0, 3.0, 0.0, 0.0, 0.5], stamp=cv.ns_to_stamp(7),
                            out=pose_msg)
    assert msg.header.stamp == pose_msg.header.stamp and msg.header.frame_id == 'base'
    assert msg.pose.pose.position.x == 1.0
    assert msg.pose.pose.orientation == pose_msg.pose.orientation
    alone = cv.make_pose_with_covariance_template(frame_id='other')
    assert alone.header.frame_id == 'other' and not np.any(alone.pose.covariance)

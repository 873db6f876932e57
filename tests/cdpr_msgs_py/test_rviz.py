"""
cdpr_msgs_py.rviz: cable markers and the platform transform (and initialpose reading).

Geometry is checked against the model's inverse kinematics and scipy's
rotations (not our quaternion code); messages against rclpy's serializer.
"""
import math

from geometry_msgs.msg import PoseWithCovarianceStamped
import numpy as np
import pytest
from rclpy.serialization import deserialize_message, serialize_message
from scipy.spatial.transform import Rotation
from visualization_msgs.msg import Marker, MarkerArray

from cdpr_fk.kinetostatics import KinetostaticModel
from cdpr_fk.robot import load_robot, packaged_robot_path
from cdpr_msgs_py import conversions as cv
from cdpr_msgs_py import rviz


@pytest.fixture(scope='module')
def model():
    return KinetostaticModel(load_robot(packaged_robot_path('craft_8c')))


def _scipy_rotation(pose):
    # R = Rz(yaw) Ry(pitch) Rx(roll): intrinsic Z-Y'-X'' with the angles in that order
    return Rotation.from_euler('ZYX', [pose[5], pose[4], pose[3]])


def test_tension_colors_limits_and_out_of_range():
    colors = rviz.tension_colors([1.0, 43.5, 86.0, 0.5, 90.0, math.nan], 1.0, 86.0)
    np.testing.assert_allclose(colors[0], [0.0, 1.0, 0.0, 1.0])      # tension_min: green
    np.testing.assert_allclose(colors[1], [1.0, 1.0, 0.0, 1.0])      # midway: yellow
    np.testing.assert_allclose(colors[2], [1.0, 0.0, 0.0, 1.0])      # tension_max: red
    np.testing.assert_allclose(colors[3], rviz.COLOR_BELOW_MIN)
    np.testing.assert_allclose(colors[4], rviz.COLOR_ABOVE_MAX)
    np.testing.assert_allclose(colors[5], rviz.COLOR_UNKNOWN)
    # per-cable limits: the same tension is low for one cable and high for another
    per_cable = rviz.tension_colors([10.0, 10.0], [0.0, 9.0], [100.0, 11.0])
    assert per_cable[0, 1] == 1.0 and per_cable[0, 0] == pytest.approx(0.2)
    np.testing.assert_allclose(per_cable[1], [1.0, 1.0, 0.0, 1.0])
    assert ((colors >= 0) & (colors <= 1)).all()


def test_platform_box_of_coplanar_and_spatial_anchors(model):
    centre, size = rviz.platform_box([[0.1, 0.1, 0.1], [-0.1, 0.1, 0.1], [-0.1, -0.1, 0.1]])
    np.testing.assert_allclose(centre, [0.0, 0.0, 0.1])
    np.testing.assert_allclose(size, [0.2, 0.2, rviz.PLATFORM_MIN_SIZE])
    centre, size = rviz.platform_box(model.anchor_points)
    b = model.anchor_points
    assert (np.abs(b - centre) <= 0.5 * size + 1e-12).all(), 'every anchor inside the box'
    np.testing.assert_allclose(size, b.max(axis=0) - b.min(axis=0))


def test_cable_markers_points_colors_platform_and_serialization(model):
    robot = model.robot
    pose = np.array([0.2, -0.3, 1.1, 0.05, -0.08, 0.7])
    _, rb, _, lengths = model.cable_geometry(pose)
    anchors = pose[:3] + rb
    tensions = np.linspace(0.0, 120.0, robot.num_cables)
    centre, size = rviz.platform_box(model.anchor_points)
    stamp = cv.ns_to_stamp(1_234_567_890_123)
    msg = rviz.cable_markers(model.exit_points, anchors, tensions, robot.tension_min,
                             robot.tension_max, pose, centre, size, stamp, robot.base_frame)
    cables, platform = msg.markers
    assert (cables.ns, cables.id, cables.type) == ('cables', 0, Marker.LINE_LIST)
    assert cables.header.frame_id == robot.base_frame == platform.header.frame_id
    assert cv.stamp_to_ns(cables.header.stamp) == 1_234_567_890_123
    pts = np.array([[p.x, p.y, p.z] for p in cables.points])
    assert pts.shape == (2 * robot.num_cables, 3)
    np.testing.assert_allclose(pts[0::2], robot.exit_points)            # C_i (no pulleys)
    np.testing.assert_allclose(pts[1::2], anchors)                      # B_i
    # each segment has the inverse-kinematics length of its cable
    np.testing.assert_allclose(np.linalg.norm(pts[1::2] - pts[0::2], axis=1), lengths)
    cols = np.array([[c.r, c.g, c.b, c.a] for c in cables.colors])
    assert cols.shape == (2 * robot.num_cables, 4)
    np.testing.assert_allclose(cols[0::2], cols[1::2])
    np.testing.assert_allclose(cols[0::2], rviz.tension_colors(tensions, robot.tension_min,
                                                               robot.tension_max), atol=1e-6)
    assert (platform.ns, platform.type) == ('platform', Marker.CUBE)
    rot = _scipy_rotation(pose)
    q = platform.pose.orientation
    assert (Rotation.from_quat([q.x, q.y, q.z, q.w]) * rot.inv()).magnitude() < 1e-9
    c = platform.pose.position
    np.testing.assert_allclose([c.x, c.y, c.z], pose[:3] + rot.apply(centre), atol=1e-12)
    np.testing.assert_allclose([platform.scale.x, platform.scale.y, platform.scale.z], size)
    back = deserialize_message(serialize_message(msg), MarkerArray)
    assert len(back.markers[0].points) == 2 * robot.num_cables


def test_cable_markers_reject_mismatched_arrays(model):
    robot = model.robot
    with pytest.raises(ValueError, match='tensions'):
        rviz.cable_markers(model.exit_points, model.exit_points, [1.0], 1.0, 2.0, np.zeros(6),
                           np.zeros(3), np.ones(3), cv.ns_to_stamp(0), robot.base_frame)
    with pytest.raises(ValueError, match='shape'):
        rviz.cable_markers(model.exit_points, model.exit_points[:2], [1.0], 1.0, 2.0, np.zeros(6),
                           np.zeros(3), np.ones(3), cv.ns_to_stamp(0), robot.base_frame)


def test_pose_to_transform_maps_platform_points_to_the_base_frame(model):
    pose = np.array([-0.4, 0.25, 1.3, -0.2, 0.1, -2.5])
    tf = rviz.pose_to_transform(pose, cv.ns_to_stamp(5), 'cdpr_base', 'cdpr_platform')
    assert (tf.header.frame_id, tf.child_frame_id) == ('cdpr_base', 'cdpr_platform')
    t, r = tf.transform.translation, tf.transform.rotation
    mapped = Rotation.from_quat([r.x, r.y, r.z, r.w]).apply(model.anchor_points) + [t.x, t.y, t.z]
    _, rb, _, _ = model.cable_geometry(pose)
    np.testing.assert_allclose(mapped, pose[:3] + rb, atol=1e-12)
    out = rviz.pose_to_transform(np.zeros(6), cv.ns_to_stamp(7), 'a', 'b', out=tf)
    assert out is tf and tf.transform.rotation.w == 1.0 and cv.stamp_to_ns(tf.header.stamp) == 7


def test_initialpose_reads_through_conversions_round_trip_and_bad_quaternion():
    """RViz's initialpose is read by conversions.pose_with_covariance_to_arrays (the one
    reader); a zero quaternion or a non-finite position gives a non-finite pose."""
    pose = np.array([0.1, -0.2, 2.3, 0.3, -0.4, 3.0])
    msg = PoseWithCovarianceStamped()
    q = _scipy_rotation(pose).as_quat()
    msg.pose.pose.position.x, msg.pose.pose.position.y, msg.pose.pose.position.z = pose[:3]
    o = msg.pose.pose.orientation
    o.x, o.y, o.z, o.w = (2.0 * v for v in q)     # not normalized: RViz's are, others may not be
    np.testing.assert_allclose(cv.pose_with_covariance_to_arrays(msg)[0], pose, atol=1e-12)
    o.x = o.y = o.z = o.w = 0.0
    assert np.isnan(cv.pose_with_covariance_to_arrays(msg)[0][3:]).all()
    o.w = 1.0
    msg.pose.pose.position.z = math.inf
    assert not np.isfinite(cv.pose_with_covariance_to_arrays(msg)[0]).all()

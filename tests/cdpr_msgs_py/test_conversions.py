"""cdpr_msgs_py.conversions: rotations, name matching, rejections, round trips."""
import math
import random

import numpy as np
import pytest
from geometry_msgs.msg import PoseStamped, WrenchStamped
from sensor_msgs.msg import JointState

from cdpr_msgs_py import conversions as cv


def Rx(a):
    c, s = math.cos(a), math.sin(a)
    return np.array([[1, 0, 0], [0, c, -s], [0, s, c]])


def Ry(a):
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]])


def Rz(a):
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])


RNG = np.random.default_rng(1)
ANGLES = [(0, 0, 0), (0.3, 0, 0), (0, 0.3, 0), (0, 0, 0.3), (0.1, -0.2, 0.3),
          (-2.5, 1.2, 3.0), (1.0, math.pi / 2 - 1e-4, -1.0)] + \
    [tuple(RNG.uniform([-math.pi, -1.5, -math.pi], [math.pi, 1.5, math.pi])) for _ in range(50)]


@pytest.mark.parametrize('rpy', ANGLES)
def test_rpy_matrix_and_quaternion_match_closed_form(rpy):
    r, p, y = rpy
    R = Rz(y) @ Ry(p) @ Rx(r)
    np.testing.assert_allclose(cv.rpy_to_matrix(r, p, y), R, atol=1e-12)
    q = cv.rpy_to_quaternion(r, p, y)
    assert abs(np.linalg.norm(q) - 1) < 1e-12
    np.testing.assert_allclose(cv.quaternion_to_matrix(*q), R, atol=1e-12)
    back = cv.quaternion_to_rpy(*q)
    np.testing.assert_allclose(cv.rpy_to_matrix(*back), R, atol=1e-9)
    if abs(p) < math.pi / 2 - 1e-3:
        np.testing.assert_allclose(back, rpy, atol=1e-9)


def test_quaternion_to_rpy_normalises_and_handles_zero():
    q = np.array(cv.rpy_to_quaternion(0.1, 0.2, 0.3)) * 3.0
    np.testing.assert_allclose(cv.quaternion_to_rpy(*q), (0.1, 0.2, 0.3), atol=1e-12)
    assert all(math.isnan(v) for v in cv.quaternion_to_rpy(0, 0, 0, 0))


def test_pose_stamped_round_trip():
    pose = np.array([0.1, -0.2, 1.3, 0.05, -0.1, 0.7])
    msg = cv.pose_to_pose_stamped(pose, frame_id='cdpr_base')
    assert isinstance(msg, PoseStamped) and msg.header.frame_id == 'cdpr_base'
    np.testing.assert_allclose(cv.pose_stamped_to_array(msg), pose, atol=1e-12)
    out = PoseStamped()
    assert cv.pose_to_pose_stamped(pose * 0.5, out=out) is out
    np.testing.assert_allclose(cv.pose_stamped_to_array(out), pose * 0.5, atol=1e-12)


def test_stamp_helpers():
    st = cv.sec_to_stamp(12.345678901)
    assert (st.sec, st.nanosec) == (12, 345678901)
    assert cv.stamp_to_ns(st) == 12_345_678_901
    assert abs(cv.stamp_to_sec(st) - 12.345678901) < 1e-9
    assert cv.ns_to_stamp(5).nanosec == 5


JOINTS = ['winch_1', 'winch_2', 'winch_3', 'winch_4']
CABLES = ['cable_1', 'cable_2', 'cable_3', 'cable_4']


def js(names, positions, velocity=(), effort=()):
    m = JointState()
    m.name = list(names)
    m.position = [float(v) for v in positions]
    m.velocity = [float(v) for v in velocity]
    m.effort = [float(v) for v in effort]
    return m


def test_matching_in_order_shuffled_and_extra_names():
    matcher = cv.JointNameMatcher(JOINTS, CABLES)
    pos, rej = cv.joint_state_to_positions(js(JOINTS, [1, 2, 3, 4]), matcher)
    assert rej is None
    np.testing.assert_array_equal(pos, [1, 2, 3, 4])
    rnd = random.Random(3)
    for _ in range(20):
        names = JOINTS + ['gripper', 'extra_%d' % rnd.randint(0, 9)]
        vals = {n: float(i + 1) for i, n in enumerate(names)}
        vals['gripper'] = math.nan  # non-finite but ignored: not a cable
        rnd.shuffle(names)
        pos, rej = matcher.match(js(names, [vals[n] for n in names]))
        assert rej is None, rej
        np.testing.assert_array_equal(pos, [1, 2, 3, 4])
    # cached index must follow a changed order
    pos, rej = matcher.match(js(JOINTS[::-1], [4, 3, 2, 1]))
    np.testing.assert_array_equal(pos, [1, 2, 3, 4])


@pytest.mark.parametrize('msg,reason,needle', [
    (js([], []), cv.EMPTY, 'empty'),
    (js(JOINTS, [1, 2, 3]), cv.LENGTH_MISMATCH, 'position'),
    (js(JOINTS, [1, 2, 3, 4], velocity=[0, 0]), cv.LENGTH_MISMATCH, 'velocity'),
    (js(JOINTS, [1, 2, 3, 4], effort=[0]), cv.LENGTH_MISMATCH, 'effort'),
    (js(JOINTS[:3], [1, 2, 3]), cv.MISSING_CABLE, 'cable_4'),
    (js(JOINTS[:3] + ['winch_1'], [1, 2, 3, 4]), cv.DUPLICATE_JOINT, 'winch_1'),
    (js(JOINTS, [1, math.nan, 3, 4]), cv.NON_FINITE_POSITION, 'cable_2'),
    (js(JOINTS, [1, 2, math.inf, 4]), cv.NON_FINITE_POSITION, 'cable_3'),
    (js(JOINTS, [1, 2, 3, -math.inf]), cv.NON_FINITE_POSITION, 'cable_4'),
])
def test_rejections_name_reason_and_cable(msg, reason, needle):
    matcher = cv.JointNameMatcher(JOINTS, CABLES)
    pos, rej = matcher.match(msg)
    assert pos is None
    assert rej.reason == reason
    assert needle in rej.detail
    assert reason in str(rej)


def test_full_velocity_and_effort_accepted():
    matcher = cv.JointNameMatcher(JOINTS, CABLES)
    pos, rej = matcher.match(js(JOINTS, [1, 2, 3, 4], velocity=[0] * 4, effort=[0] * 4))
    assert rej is None


def test_check_undeformed_lengths():
    assert cv.check_undeformed_lengths(np.array([1.0, 2.0]), ['a', 'b']) is None
    rej = cv.check_undeformed_lengths(np.array([1.0, 0.0]), ['a', 'b'])
    assert rej.reason == cv.NON_POSITIVE_LENGTH and "'b'" in rej.detail
    rej = cv.check_undeformed_lengths(np.array([-1.0, 1.0]), ['a', 'b'])
    assert rej.reason == cv.NON_POSITIVE_LENGTH and "'a'" in rej.detail


def test_duplicate_matcher_names_refused():
    with pytest.raises(ValueError):
        cv.JointNameMatcher(['a', 'a'])


def test_wrench_round_trip_and_rejection():
    w = np.array([1.0, -2.0, -73.7, 0.1, 0.2, -0.3])
    msg = cv.array_to_wrench_stamped(w, frame_id='cdpr_base')
    assert isinstance(msg, WrenchStamped)
    arr, rej = cv.wrench_stamped_to_array(msg)
    assert rej is None
    np.testing.assert_array_equal(arr, w)
    for i, field in enumerate(['force.x', 'force.y', 'force.z', 'torque.x', 'torque.y', 'torque.z']):
        bad = w.copy()
        bad[i] = math.nan if i % 2 else math.inf
        arr, rej = cv.wrench_stamped_to_array(cv.array_to_wrench_stamped(bad))
        assert arr is None and rej.reason == cv.NON_FINITE_WRENCH and field in rej.detail


def test_tensions_joint_state_and_template_reuse():
    tmpl = cv.make_tension_template(CABLES)
    stamp = cv.sec_to_stamp(3.5)
    out = cv.tensions_to_joint_state(CABLES, [10, 20, 30, 40], [1.1, 1.2, 1.3, 1.4], stamp, out=tmpl)
    assert out is tmpl
    assert list(out.name) == CABLES
    assert list(out.effort) == [10, 20, 30, 40]
    assert list(out.position) == [1.1, 1.2, 1.3, 1.4]
    assert out.header.stamp.sec == 3 and out.header.stamp.nanosec == 500_000_000
    fresh = cv.tensions_to_joint_state(CABLES, np.ones(4), np.ones(4))
    assert list(fresh.name) == CABLES


def test_positions_to_joint_state_and_efforts_by_name():
    msg = cv.positions_to_joint_state(JOINTS, np.array([1.0, 2.0, 3.0, 4.0]))
    pos, rej = cv.JointNameMatcher(JOINTS).match(msg)
    np.testing.assert_array_equal(pos, [1, 2, 3, 4])
    lc = js(CABLES, [], effort=[1, 2, 3, 4])
    lc.position = []
    assert cv.joint_state_efforts_by_name(lc) == {'cable_1': 1.0, 'cable_2': 2.0,
                                                  'cable_3': 3.0, 'cable_4': 4.0}

"""
FkProcessor's optional inputs (imu, measured_tensions): every rejection reason, stale dropping.

In process, no ROS spinning. The estimator is a recording stand-in
(``estimator=``), which also shows that a new estimator plugs in through the
interface of cdpr_fk.estimator (its twist reaches an Odometry). Truth for the
tilt: rotation matrices of cdpr_msgs_py.conversions (not cdpr_fk.rotation),
the reading built as R_mount^T R^T g e_z.
"""
from collections import Counter
import math

import numpy as np
import pytest
import yaml
from sensor_msgs.msg import Imu, JointState

from cdpr_fk.estimator import Estimator
from cdpr_fk.nodes.fk_config import FkConfig
from cdpr_fk.nodes.fk_processor import FkProcessor
from cdpr_fk.robot import load_robot, packaged_robot_path, robot_from_dict
from cdpr_msgs_py import conversions as cv
from cdpr_msgs_py import motion

MOUNT_RPY = [0.3, -0.2, 1.0]
G = 9.81


class RecordingEstimator:
    """A minimal Estimator: records what it is given, 'solves' to a fixed pose and twist."""

    name = 'recording'
    provides_twist = True
    model = None

    def __init__(self, m):
        self.want_covariance = False
        self.failed = Counter()
        self.last_error = ''
        self.pose = np.array([0.1, 0.2, 1.0, 0.0, 0.0, 0.0])
        self.tensions = np.full(m, 20.0)
        self.elongated = np.full(m, 2.0)
        self.pose_covariance = None
        self.twist = np.array([0.01, 0.02, 0.03, 0.1, 0.2, 0.3])
        self.twist_covariance = np.eye(6) * 1e-4
        self.calls, self.imus, self.tension_samples = [], [], []

    def add_lengths(self, stamp_ns, lengths, wrench, imu=None, tensions=None):
        self.calls.append((stamp_ns, imu is not None and imu.stamp_ns,
                           tensions is not None and tensions.stamp_ns))
        return 'ok'

    def add_imu(self, stamp_ns, sample):
        self.imus.append((stamp_ns, sample.specific_force.copy(), sample.platform_tilt.copy(),
                          sample.specific_force_covariance.copy()))

    def add_tensions(self, stamp_ns, tensions, variances):
        self.tension_samples.append((stamp_ns, tensions.copy(), variances.copy()))

    def request_cold_start(self):
        pass

    def request_initial_pose(self, pose):
        pass

    def configure(self, config):
        pass

    def warm_up(self):
        return 0.0

    def diagnostics(self):
        return [('dynamics model', self.name), ('last status', 'ok'), ('stable', 'unknown')]


@pytest.fixture(scope='module')
def robot():
    data = yaml.safe_load(packaged_robot_path().read_text())
    data['imu'] = {'frame_id': 'imu_link', 'position': [0.0, 0.0, 0.05],
                   'orientation': MOUNT_RPY}
    data['cable_properties']['load_cell_gain'] = 2.0
    data['cable_properties']['load_cell_offset'] = 1.0
    return robot_from_dict(data)


def make(robot, **fields):
    est = RecordingEstimator(robot.num_cables)
    assert isinstance(est, Estimator)
    return FkProcessor(robot, estimator=est, **fields), est


def imu_msg(stamp_ns, force=(0.0, 0.0, G), frame='imu_link', orientation=None):
    msg = motion.make_imu_message(frame, specific_force_variance=None,
                                  angular_velocity_variance=1e-6,
                                  orientation_variance=None if orientation is None else 1e-4)
    motion.fill_imu_message(msg, force, (0.0, 0.0, 0.0), cv.ns_to_stamp(stamp_ns),
                            orientation_xyzw=orientation)
    return msg


def reading_of(platform_rpy):
    """The specific force an IMU on MOUNT_RPY reads at rest for the platform at rpy."""
    R = cv.rpy_to_matrix(*platform_rpy)
    R_mount = cv.rpy_to_matrix(*MOUNT_RPY)
    return R_mount.T @ R.T @ np.array([0.0, 0.0, G])


def js(names, values, stamp_ns, field='position'):
    msg = JointState(name=list(names))
    setattr(msg, field, [float(v) for v in values])
    cv.ns_to_stamp(stamp_ns, msg.header.stamp)
    return msg


def status(proc):
    return {kv.key: kv.value for kv in proc.diagnostic_status().values}


def test_imu_accepted_gives_the_platform_tilt_through_the_mount(robot):
    proc, est = make(robot, fusion_accel_std=0.1)
    rpy = (math.radians(80.0), math.radians(-30.0), 0.7)
    assert proc.handle_imu(imu_msg(1000, reading_of(rpy)))
    stamp, force, tilt, cov = est.imus[-1]
    np.testing.assert_allclose(tilt, rpy[:2], atol=1e-12)
    np.testing.assert_allclose(force, reading_of(rpy), atol=0)
    # covariance all zeros in the message ("unknown"): fusion.accel_std^2 I
    np.testing.assert_allclose(cov, 0.01 * np.eye(3))
    assert status(proc)['imu received'] == '1' and status(proc)['imu state'] == 'active'


@pytest.mark.parametrize('case, reason', [
    ('nan_force', 'non_finite'), ('inf_covariance', 'non_finite'),
    ('negative_variance', 'bad_covariance'), ('nothing_provided', 'no_data'),
    ('wrong_frame', 'wrong_frame'), ('past', 'stamp_from_the_past'),
    ('tilt_101deg', 'tilt_beyond_90deg'), ('orientation_upside_down', 'tilt_beyond_90deg'),
    ('zero_force', 'tilt_beyond_90deg')])
def test_each_imu_rejection_is_counted_by_reason_and_gives_nothing(robot, case, reason):
    proc, est = make(robot)
    assert proc.handle_imu(imu_msg(5000))
    msg = imu_msg(6000)
    if case == 'nan_force':
        msg.linear_acceleration.y = math.nan
    elif case == 'inf_covariance':
        msg.angular_velocity_covariance[4] = math.inf
    elif case == 'negative_variance':
        msg.linear_acceleration_covariance[8] = -0.5
    elif case == 'nothing_provided':
        msg.linear_acceleration_covariance[0] = msg.angular_velocity_covariance[0] = -1.0
    elif case == 'wrong_frame':
        msg.header.frame_id = 'base_link'
    elif case == 'past':
        msg.header.stamp = cv.ns_to_stamp(4999)
    elif case == 'tilt_101deg':
        f = reading_of((math.radians(101.0), 0.0, 0.0))
        msg.linear_acceleration.x, msg.linear_acceleration.y, msg.linear_acceleration.z = f
    elif case == 'orientation_upside_down':
        msg = imu_msg(6000, orientation=cv.rpy_to_quaternion(math.pi, 0.0, 0.0))
        msg.linear_acceleration_covariance[0] = -1.0          # inclinometer: orientation only
        # IMU axes = platform axes turned by the mount: undo it so the platform is upside down
        q = _quaternion_of(cv.rpy_to_matrix(math.pi, 0.0, 0.0) @ cv.rpy_to_matrix(*MOUNT_RPY))
        msg.orientation.x, msg.orientation.y, msg.orientation.z, msg.orientation.w = q
    elif case == 'zero_force':
        msg.linear_acceleration.x = msg.linear_acceleration.y = msg.linear_acceleration.z = 0.0
    assert not proc.handle_imu(msg)
    st = status(proc)
    assert st[f'imu rejected {reason}'] == '1' and st['imu rejected'] == '1'
    assert len(est.imus) == 1, 'a rejected sample reached the estimator'
    assert reason in proc.last_error


def _quaternion_of(R):
    """Unit quaternion (x, y, z, w) of a rotation matrix (Shepperd, w > 0 branch or not)."""
    from scipy.spatial.transform import Rotation
    return Rotation.from_matrix(R).as_quat()


def test_unused_fields_may_hold_nan_and_orientation_tilt_is_checked(robot):
    """REP 145: a field marked not provided (-1) is not read, NaN or not."""
    proc, est = make(robot)
    msg = imu_msg(10)
    msg.orientation.x = math.nan                    # orientation_covariance[0] = -1
    assert proc.handle_imu(msg)
    # an inclinometer giving an orientation only: tilt from it, platform level here
    q = _quaternion_of(cv.rpy_to_matrix(0.2, 0.1, 0.0) @ cv.rpy_to_matrix(*MOUNT_RPY))
    msg = imu_msg(20, orientation=tuple(q))
    msg.linear_acceleration_covariance[0] = -1.0
    msg.linear_acceleration.x = math.nan
    assert proc.handle_imu(msg)
    np.testing.assert_allclose(est.imus[-1][2], [0.2, 0.1], atol=1e-9)


def test_imu_without_a_mount_in_the_robot_file_is_rejected():
    robot = load_robot(packaged_robot_path())
    assert robot.imu is None
    proc, est = make(robot)
    assert not proc.handle_imu(imu_msg(1))
    assert status(proc)['imu rejected no_imu_in_robot_file'] == '1' and not est.imus


def test_load_cells_through_gain_and_offset_and_each_rejection(robot):
    proc, est = make(robot, fusion_tension_std=0.5)
    names = list(robot.cable_names)
    readings = [41.0, 21.0, 31.0, 11.0]
    assert proc.handle_tensions(js(names[::-1], readings[::-1], 100, 'effort'))   # by name
    stamp, tensions, variances = est.tension_samples[-1]
    np.testing.assert_allclose(tensions, [20.0, 10.0, 15.0, 5.0])                # (r - 1) / 2
    np.testing.assert_allclose(variances, (0.5 / 2.0) ** 2)
    bad = {'missing_cable': js(names[:3], readings[:3], 200, 'effort'),
           'length_mismatch': js(names, readings[:3], 200, 'effort'),
           'duplicate_joint': js(names + names[:1], readings + readings[:1], 200, 'effort'),
           'non_finite_effort': js(names, [41.0, math.nan, 31.0, 11.0], 200, 'effort'),
           'negative_tension': js(names, [41.0, 21.0, 0.5, 11.0], 200, 'effort'),  # t = -0.25
           'empty': js([], [], 200, 'effort'),
           'stamp_from_the_past': js(names, readings, 99, 'effort')}
    for reason, msg in bad.items():
        assert not proc.handle_tensions(msg), reason
        assert status(proc)[f'measured_tensions rejected {reason}'] == '1', reason
    assert "cable_3" in proc.last_error or 'stamp' in proc.last_error
    assert len(est.tension_samples) == 1
    assert status(proc)['measured_tensions rejected'] == str(len(bad))


def test_samples_older_than_max_age_are_not_used_and_counted_stale(robot):
    proc, est = make(robot, fusion_max_age=0.1)
    positions = robot.positions_from_undeformed_lengths(np.full(robot.num_cables, 2.0))
    names = list(robot.joint_names)
    s = 1_000_000_000
    assert proc.handle_imu(imu_msg(s))
    assert proc.handle_tensions(js(robot.cable_names, [41.0] * 4, s + 50_000_000, 'effort'))
    assert status(proc)['imu state'] == 'active'
    for dt_ms in (50, 100, 120, 200):
        assert proc.handle_joint_state(js(names, positions, s + dt_ms * 1_000_000)) is not None
    # imu at s: fresh at +50, +100 ms, stale at +120, +200; load cells at s + 50 ms: stale at +200
    assert [c[1] for c in est.calls] == [s, s, False, False]
    assert [c[2] for c in est.calls] == [s + 50_000_000] * 3 + [False]
    st = status(proc)
    assert (st['imu used'], st['imu stale']) == ('2', '2')
    assert (st['measured_tensions used'], st['measured_tensions stale']) == ('3', '1')
    assert st['imu state'] == 'stale: last 0.2 s ago'
    # a live change of fusion.max_age takes effect at the next message
    proc.apply_config(proc.config.with_values({'fusion.max_age': 0.5}))
    proc.handle_joint_state(js(names, positions, s + 300_000_000))
    assert est.calls[-1][1] == s and status(proc)['imu state'] == 'active'
    # a replay restarting (joint_states stamp backwards) restarts the inputs' stamps too
    proc.handle_joint_state(js(names, positions, 5))
    assert proc.handle_imu(imu_msg(6))


def test_a_twist_estimator_fills_odometry_in_the_platform_frame(robot):
    proc, est = make(robot)
    positions = robot.positions_from_undeformed_lengths(np.full(robot.num_cables, 2.0))
    out = proc.handle_joint_state(js(robot.joint_names, positions, 77))
    assert out is not None and proc.odometry_ok and not proc.covariance_ok
    odo = proc.odometry_msg
    assert odo.child_frame_id == robot.platform_frame and odo.header.frame_id == robot.base_frame
    assert cv.stamp_to_ns(odo.header.stamp) == 77
    assert odo.pose.pose.position.z == pytest.approx(1.0)
    assert odo.twist.twist.angular.z == pytest.approx(0.3)
    assert odo.twist.covariance[0] == pytest.approx(1e-4)
    assert status(proc)['dynamics model'] == 'recording'


def test_inactive_processor_counts_and_does_not_solve(robot):
    proc, est = make(robot)
    proc.solving = False
    positions = robot.positions_from_undeformed_lengths(np.full(robot.num_cables, 2.0))
    assert proc.handle_joint_state(js(robot.joint_names, positions, 1)) is None
    assert not est.calls
    st = status(proc)
    assert st['messages in'] == '1' and st['messages while inactive'] == '1'
    assert FkConfig().fusion_max_age == 0.2

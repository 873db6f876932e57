"""cdpr_msgs_py.sensor_inputs: Imu (REP 145 covariance semantics) and load-cell parsing."""
import math

import numpy as np
from sensor_msgs.msg import Imu, JointState

from cdpr_msgs_py import sensor_inputs as si


def _imu(stamp=(3, 5)):
    msg = Imu()
    msg.header.stamp.sec, msg.header.stamp.nanosec = stamp
    msg.linear_acceleration.z = 9.81
    msg.angular_velocity.x = 0.1
    msg.orientation.w = 2.0                      # not unit: normalised when used
    return msg


def test_rep145_not_provided_unknown_and_given_covariances():
    reader = si.ImuReader(default_variances=(4.0, 9.0, 16.0))
    msg = _imu()
    msg.angular_velocity_covariance[:] = np.diag([1.0, 2.0, 3.0]).reshape(9)
    msg.orientation_covariance[0] = -1.0         # not provided: its NaN is never read
    msg.orientation.x = math.nan
    sample, rej = reader.read(msg)
    assert rej is None and sample.stamp_ns == 3_000_000_005
    assert sample.has_specific_force and sample.has_angular_velocity and not sample.has_orientation
    np.testing.assert_array_equal(sample.specific_force_covariance, 4.0 * np.eye(3))  # unknown
    np.testing.assert_array_equal(sample.angular_velocity_covariance, np.diag([1.0, 2.0, 3.0]))
    assert sample.covariance_given.tolist() == [False, True, False]
    msg.orientation_covariance[0] = 0.0          # now provided: the NaN is a rejection
    assert reader.read(msg)[1].reason == si.IMU_NON_FINITE
    msg.orientation.x = 0.0
    sample, rej = reader.read(msg)
    assert sample.has_orientation and sample.orientation.tolist() == [0.0, 0.0, 0.0, 1.0]
    kept = si.ImuSample().copy_from(sample)
    msg.linear_acceleration.z = 1.0
    reader.read(msg)
    assert kept.specific_force[2] == 9.81 and kept.has_orientation


def test_imu_rejections_name_the_field():
    reader = si.ImuReader()
    msg = _imu()
    msg.linear_acceleration_covariance[4] = -1.0
    rej = reader.read(msg)[1]
    assert rej.reason == si.IMU_BAD_COVARIANCE and 'linear_acceleration_covariance' in rej.detail
    msg = _imu()
    msg.angular_velocity.y = math.inf
    rej = reader.read(msg)[1]
    assert rej.reason == si.IMU_NON_FINITE and 'angular_velocity' in rej.detail
    msg = _imu()
    msg.orientation_covariance[0] = 0.0
    msg.orientation.w = 0.0
    assert 'zero quaternion' in reader.read(msg)[1].detail
    for c in (msg.linear_acceleration_covariance, msg.angular_velocity_covariance,
              msg.orientation_covariance):
        c[0] = -1.0
    assert reader.read(msg)[1].reason == si.IMU_NO_DATA


def test_load_cells_by_cable_name():
    reader = si.TensionReader(['c1', 'c2'])
    sample, rej = reader.read(JointState(name=['c2', 'x', 'c1'], effort=[2.0, 7.0, 1.0]))
    assert rej is None and sample.readings.tolist() == [1.0, 2.0]
    assert reader.read(JointState(name=['c2'], effort=[2.0]))[1].reason == si.TENSIONS_MISSING_CABLE
    assert reader.read(JointState(name=['c1', 'c2'], effort=[1.0]))[1].reason == \
        si.TENSIONS_LENGTH_MISMATCH
    assert reader.read(JointState(name=['c1', 'c2'], effort=[1.0, math.nan]))[1].reason == \
        si.TENSIONS_NON_FINITE

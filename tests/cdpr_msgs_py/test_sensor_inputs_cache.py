"""ImuReader's reuse of a repeated covariance: every read gives what a fresh reader gives."""
import math

import numpy as np
from sensor_msgs.msg import Imu

from cdpr_msgs_py import sensor_inputs as si

FIELDS = ('specific_force_covariance', 'angular_velocity_covariance', 'orientation_covariance')


def _snapshot(sample):
    return ([getattr(sample, f).copy() for f in FIELDS], sample.covariance_given.tolist(),
            sample.has_specific_force, sample.has_angular_velocity, sample.has_orientation)


def _same(a, b):
    return all(np.array_equal(x, y) for x, y in zip(a[0], b[0])) and a[1:] == b[1:]


def test_cached_reads_equal_fresh_reads_through_changes():
    msg = Imu()
    msg.linear_acceleration.z = 9.81
    msg.orientation.w = 1.0
    msg.linear_acceleration_covariance[:] = np.diag([1e-4, 2e-4, 3e-4]).reshape(9)
    msg.orientation_covariance[0] = -1.0
    reader = si.ImuReader(default_variances=(4.0, 9.0, 16.0))
    for step in range(6):
        if step == 2:                 # a new covariance is parsed again
            msg.linear_acceleration_covariance[4] = 5e-4
        if step == 3:                 # the fusion.* default of an "unknown" one changes live
            reader.default_variances = (4.0, 7.0, 16.0)
        if step == 4:                 # orientation now provided
            msg.orientation_covariance[0] = 0.01
        # the processor swaps the reader's sample with its own every accepted message
        reader.sample = si.ImuSample()
        sample, rej = reader.read(msg)
        fresh, rej_fresh = si.ImuReader(reader.default_variances).read(msg)
        assert rej is None and rej_fresh is None
        assert _same(_snapshot(sample), _snapshot(fresh)), step
    # a bad covariance after cached good ones is still refused, naming the field
    msg.angular_velocity_covariance[0] = math.nan
    sample, rej = reader.read(msg)
    assert sample is None and rej.reason == si.IMU_NON_FINITE
    assert 'angular_velocity_covariance' in rej.detail

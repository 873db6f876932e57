"""Sensor models (cdpr_fk.sensors) against closed forms and finite differences."""
import math

import numpy as np
import pytest

from cdpr_fk import sensors
from cdpr_fk.rotation import rotation_matrix


def test_level_platform_and_level_imu_read_up_along_z():
    np.testing.assert_allclose(sensors.up_in_imu(np.zeros(3), np.eye(3)), [0.0, 0.0, 1.0])


def test_up_vector_is_gravity_seen_from_the_imu():
    """Independent form: the base up vector rotated into the IMU frame by (R R_mount)^T."""
    rng = np.random.default_rng(1)
    for _ in range(20):
        angles, mount = rng.uniform(-1.2, 1.2, 3), rng.uniform(-3, 3, 3)
        R_mount = sensors.mount_rotation(mount)
        expected = np.linalg.inv(rotation_matrix(angles) @ R_mount) @ np.array([0.0, 0.0, 1.0])
        np.testing.assert_allclose(sensors.up_in_imu(angles, R_mount), expected, atol=1e-14)


def test_up_vector_jacobian_against_finite_differences():
    rng = np.random.default_rng(2)
    h = 1e-6
    for _ in range(10):
        angles, R_mount = rng.uniform(-1.2, 1.2, 3), sensors.mount_rotation(rng.uniform(-3, 3, 3))
        J = sensors.up_in_imu_jacobian(angles, R_mount)
        for k in range(3):
            d = np.zeros(3)
            d[k] = h
            fd = (sensors.up_in_imu(angles + d, R_mount)
                  - sensors.up_in_imu(angles - d, R_mount)) / (2 * h)
            np.testing.assert_allclose(J[:, k], fd, atol=1e-9)


@pytest.mark.parametrize('roll,pitch', [(0.0, 0.0), (0.3, -0.2), (-1.0, 1.2), (2.5, 0.4)])
def test_tilt_angles_invert_the_reading_for_any_yaw(roll, pitch):
    for yaw in (0.0, 1.0, -2.5):
        f = 9.81 * sensors.up_in_imu([roll, pitch, yaw], np.eye(3))
        assert sensors.tilt_angles(f) == pytest.approx((roll, pitch), abs=1e-12)


def test_load_cell_model_round_trip():
    t = np.array([10.0, 20.0, 0.0])
    reading = sensors.load_cell_reading(t, [1.1, 0.9, 1.0], [0.5, -1.0, 0.0])
    np.testing.assert_allclose(reading, [11.5, 17.0, 0.0])
    np.testing.assert_allclose(sensors.tensions_from_load_cells(reading, [1.1, 0.9, 1.0],
                                                                [0.5, -1.0, 0.0]), t)
    assert math.isclose(sensors.tilt_angles(np.array([0.0, 0.0, 9.81]))[0], 0.0)

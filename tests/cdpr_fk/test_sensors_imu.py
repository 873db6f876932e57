"""
The moving IMU (cdpr_fk.sensors.imu_reading) against finite differences of a motion.

Independent truth: a prescribed smooth motion p(t), angles(t); the mount
point's position differentiated twice and the rotation once (omega from
dR/dt R^T) by central differences give what an IMU there reads. The static
reading (sensors.up_in_imu) is its rest limit; the Jacobian is checked
against central differences.
"""
import numpy as np
import pytest

from cdpr_fk import sensors
from cdpr_fk.robot import ImuMount
from cdpr_fk.rotation import rotation_matrix

G = 9.81
MOUNT = ImuMount('imu', np.array([0.05, -0.04, -0.08]), np.array([0.3, -0.2, 1.5708]))


def motion(t):
    """Pose (6,) of a smooth test motion at time t."""
    w = np.array([1.3, 0.7, 2.1, 1.7, 2.9, 0.9])
    amp = np.array([0.2, 0.1, 0.05, 0.3, 0.25, 0.6])
    return amp * np.sin(w * t + np.arange(6)) + np.array([0.0, 0.0, 1.0, 0.0, 0.0, 0.0])


def omega_at(t, h=1e-5):
    """Angular velocity (base frame) from dR/dt R^T by central differences."""
    R = rotation_matrix(motion(t)[3:])
    dR = (rotation_matrix(motion(t + h)[3:]) - rotation_matrix(motion(t - h)[3:])) / (2 * h)
    S = dR @ R.T
    return np.array([S[2, 1], S[0, 2], S[1, 0]])


def test_reading_against_finite_differences_of_the_motion():
    h = 1e-4
    Rm = sensors.mount_rotation(MOUNT.orientation)
    for t in (0.0, 0.37, 1.9):
        pose = motion(t)
        mount_point = [motion(s)[:3] + rotation_matrix(motion(s)[3:]) @ MOUNT.position
                       for s in (t - h, t, t + h)]
        a_mount = (mount_point[0] - 2 * mount_point[1] + mount_point[2]) / h**2
        omega = omega_at(t)
        p_dot = (motion(t + h)[:3] - motion(t - h)[:3]) / (2 * h)
        a_p = (motion(t + h)[:3] - 2 * pose[:3] + motion(t - h)[:3]) / h**2
        alpha = (omega_at(t + h) - omega_at(t - h)) / (2 * h)
        reading = sensors.imu_reading(pose, np.concatenate([p_dot, omega]),
                                      np.concatenate([a_p, alpha]), MOUNT, G)
        to_imu = (rotation_matrix(pose[3:]) @ Rm).T
        np.testing.assert_allclose(reading[:3], to_imu @ (a_mount + [0.0, 0.0, G]), atol=1e-5)
        np.testing.assert_allclose(reading[3:], to_imu @ omega, atol=1e-8)


def test_rest_reading_is_the_static_model():
    rng = np.random.default_rng(2)
    for _ in range(5):
        pose = np.concatenate([rng.normal(size=3), rng.uniform(-1.0, 1.0, 3)])
        reading = sensors.imu_reading(pose, np.zeros(6), np.zeros(6), MOUNT, G)
        up = sensors.up_in_imu(pose[3:], sensors.mount_rotation(MOUNT.orientation))
        np.testing.assert_allclose(reading[:3], G * up, atol=1e-14)
        np.testing.assert_array_equal(reading[3:], 0.0)
        assert sensors.tilt_angles(reading[:3]) == pytest.approx(
            sensors.tilt_angles(G * up), abs=1e-14)


def test_jacobian_against_finite_differences():
    rng = np.random.default_rng(3)
    h = 1e-6
    for _ in range(5):
        z = np.concatenate([rng.normal(size=3), rng.uniform(-1.0, 1.0, 3), rng.normal(size=12)])
        _, J = sensors.imu_reading(z[:6], z[6:12], z[12:], MOUNT, G, jacobian=True)
        fd = np.empty((6, 18))
        for k in range(18):
            d = np.zeros(18)
            d[k] = h
            fd[:, k] = (sensors.imu_reading((z + d)[:6], (z + d)[6:12], (z + d)[12:], MOUNT, G)
                        - sensors.imu_reading((z - d)[:6], (z - d)[6:12], (z - d)[12:], MOUNT,
                                              G)) / (2 * h)
        np.testing.assert_allclose(J, fd, atol=1e-7)
        assert np.all(J[:, :3] == 0.0)          # nothing depends on where P is

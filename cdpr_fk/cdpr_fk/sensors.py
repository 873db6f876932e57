"""
Measurement models of the robot's extra sensors: platform IMU / inclinometer, load cells.

The one place where what these sensors read is written down; the fusion in
the per-message solve, the rigid-body estimator, the self-calibration and the
simulator all call it.

Frames and conventions (INTERFACE.md, REP 103 / REP 145):

* ``R`` (3, 3) maps platform-frame vectors to the base frame
  (:mod:`cdpr_fk.rotation`); ``R_mount`` (3, 3) maps IMU-frame vectors to the
  platform frame (robot file ``imu.orientation``, :func:`mount_rotation`).
* Gravity is ``-g e_z`` in the base frame. An accelerometer reads the
  specific force ``f = a - g_vec``: at rest ``+g`` along the base ``e_z``
  ("up"), i.e. ``f = g R_mount^T R^T e_z`` in the IMU frame.
* An inclinometer (or an IMU at rest) observes only that direction: roll and
  pitch of the platform, never its yaw.
* A load cell reads ``gain * t + offset`` (N) for the cable tension ``t``.
"""
from __future__ import annotations

import math

from numba import njit
import numpy as np

from .rotation import rotation_derivatives_into, rotation_into, rotation_matrix


def mount_rotation(orientation) -> np.ndarray:
    """R_mount (3, 3) of an IMU mounted with ``orientation = [roll, pitch, yaw]`` (rad)."""
    return rotation_matrix(orientation)


@njit(cache=True)
def up_in_imu_into(R, R_mount, out):
    """
    Write the base frame's unit up vector e_z, expressed in the IMU frame, into ``out`` (3,).

    ``R_mount^T R^T e_z``: what an accelerometer at rest reads, divided by g.
    """
    for k in range(3):
        out[k] = (R[2, 0] * R_mount[0, k] + R[2, 1] * R_mount[1, k]
                  + R[2, 2] * R_mount[2, k])


@njit(cache=True)
def up_in_imu_jacobian_into(angles, R_mount, dR, out):
    """
    Write d(R_mount^T R^T e_z) / d[phi, theta, psi] into ``out`` (3, 3), column k = d/d angle k.

    ``dR`` is a (3, 3, 3) work array (overwritten with dR / d angles).
    """
    rotation_derivatives_into(angles, dR)
    for c in range(3):
        for k in range(3):
            out[k, c] = (dR[c, 2, 0] * R_mount[0, k] + dR[c, 2, 1] * R_mount[1, k]
                         + dR[c, 2, 2] * R_mount[2, k])


def up_in_imu(angles, R_mount) -> np.ndarray:
    """Return the unit up vector in the IMU frame (3,) for platform angles [phi, theta, psi]."""
    R = np.empty((3, 3))
    rotation_into(np.asarray(angles, dtype=np.float64)[:3], R)
    out = np.empty(3)
    up_in_imu_into(R, np.ascontiguousarray(R_mount, dtype=np.float64), out)
    return out


def up_in_imu_jacobian(angles, R_mount) -> np.ndarray:
    """Return d(up in IMU frame) / d[phi, theta, psi], shape (3, 3)."""
    out = np.empty((3, 3))
    up_in_imu_jacobian_into(np.asarray(angles, dtype=np.float64)[:3],
                            np.ascontiguousarray(R_mount, dtype=np.float64),
                            np.empty((3, 3, 3)), out)
    return out


@njit(cache=True)
def tilt_angles(f):
    """
    Return (roll, pitch) (rad) of a sensor frame from the specific force ``f`` (3,) read at rest.

    For a frame whose orientation is Rz(yaw) Ry(pitch) Rx(roll) relative to a
    level frame, ``f / g = [-sin pitch, sin roll cos pitch, cos roll cos pitch]``:
    roll = atan2(f_y, f_z), pitch = atan2(-f_x, sqrt(f_y^2 + f_z^2)); yaw is
    not observable.
    """
    return math.atan2(f[1], f[2]), math.atan2(-f[0], math.sqrt(f[1] * f[1] + f[2] * f[2]))


def load_cell_reading(tensions, gain, offset) -> np.ndarray:
    """Return what load cells read for cable tensions ``t`` (m,): gain * t + offset, N."""
    return np.asarray(gain) * np.asarray(tensions) + np.asarray(offset)


def tensions_from_load_cells(readings, gain, offset) -> np.ndarray:
    """Invert :func:`load_cell_reading`: t = (reading - offset) / gain, N, shape (m,)."""
    return (np.asarray(readings) - np.asarray(offset)) / np.asarray(gain)

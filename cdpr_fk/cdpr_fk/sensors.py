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
* A moving platform's IMU (:func:`imu_reading_into`) reads at its mount
  point r = R p_mount (base frame, from P) the specific force
  ``f = R_mount^T R^T (a_mount - g_vec)``, ``a_mount = a_P + alpha x r +
  omega x (omega x r)``, and the angular rate ``R_mount^T R^T omega``
  (twist and accelerations in the base frame, :mod:`cdpr_fk.dynamics`). At
  rest it is ``g`` times :func:`up_in_imu_into`, the static reading.
* A load cell reads ``gain * t + offset`` (N) for the cable tension ``t``.
"""
from __future__ import annotations

import math

from numba import njit
import numpy as np

from .rigid_body_kernel import _block, _cross, _mm, _skew
from .rotation import (angular_velocity_map_into, rotation_derivatives_into, rotation_into,
                       rotation_matrix)

#: Length of the ``work`` array of :func:`imu_reading_into`.
IMU_WORK = 120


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


def imu_mount_parameters(imu) -> np.ndarray:
    """
    Return the ``mount`` array of :func:`imu_reading_into` (12,) for an ImuMount.

    [position p_mount (3, platform frame, m), R_mount (9, row-major)].
    """
    mount = np.empty(12)
    mount[0:3] = imu.position
    mount[3:12] = mount_rotation(imu.orientation).reshape(9)
    mount.setflags(write=False)
    return mount


@njit(cache=True)
def imu_reading_into(pose, twist, acc, mount, gravity, want_jacobian, reading, J, work):
    """
    Write what the platform IMU reads, [specific force (3); angular rate (3)], into ``reading``.

    ``pose`` (6,); ``twist`` (6,) [v_P; omega] and ``acc`` (6,) [a_P; alpha],
    base frame (:mod:`cdpr_fk.dynamics`); ``mount`` from
    :func:`imu_mount_parameters`; ``gravity`` g, m/s^2. Both readings are in
    the IMU frame (m/s^2, rad/s; REP 145: +g upward at rest). If
    ``want_jacobian``, ``J`` (6, 18) = d reading / d[pose (p, Euler angles),
    twist, acc] (a (1, 1) dummy otherwise). ``work`` (:data:`IMU_WORK`,).
    No allocation.
    """
    R, Rm, E, Q, A, S_r = (_block(work, 0), _block(work, 1), _block(work, 2), _block(work, 3),
                           _block(work, 4), _block(work, 5))
    S_a, S_w, T, U = _block(work, 6), _block(work, 7), _block(work, 8), _block(work, 9)
    r, q, y, up, tmp = work[90:93], work[93:96], work[96:99], work[99:102], work[102:105]
    for k in range(9):
        Rm[k // 3, k % 3] = mount[3 + k]
    rotation_into(pose[3:6], R)
    om, alpha = twist[3:6], acc[3:6]
    for k in range(3):
        r[k] = R[k, 0] * mount[0] + R[k, 1] * mount[1] + R[k, 2] * mount[2]
    _cross(om, r, q)                      # omega x r
    _cross(om, q, y)                      # omega x (omega x r)
    _cross(alpha, r, tmp)
    for k in range(3):
        y[k] += acc[k] + tmp[k]           # a_mount
    for i in range(3):                    # Q = R_mount^T R^T
        for j in range(3):
            Q[i, j] = Rm[0, i] * R[j, 0] + Rm[1, i] * R[j, 1] + Rm[2, i] * R[j, 2]
    up_in_imu_into(R, Rm, up)             # the static part: -g_vec / g seen from the IMU
    for k in range(3):
        reading[k] = (Q[k, 0] * y[0] + Q[k, 1] * y[1] + Q[k, 2] * y[2]) + gravity * up[k]
        reading[3 + k] = Q[k, 0] * om[0] + Q[k, 1] * om[1] + Q[k, 2] * om[2]
    if not want_jacobian:
        return
    angular_velocity_map_into(pose[3:6], E)
    y[2] += gravity                       # y = a_mount - g_vec
    _skew(r, S_r)
    _skew(alpha, S_a)
    _skew(om, S_w)
    _skew(y, A)
    # small rotation d theta: d(Q y) = Q [y]x d theta + Q dy, dr = -[r]x d theta
    _mm(S_a, S_r, T)                      # [alpha]x [r]x
    _mm(S_w, S_r, U)                      # [omega]x [r]x
    _mm(S_w, U, S_a)                      # [omega]x [omega]x [r]x (S_a free again)
    for i in range(3):
        for j in range(3):
            A[i, j] -= T[i, j] + S_a[i, j]    # [y]x - [alpha]x [r]x - [w]x [w]x [r]x
    _skew(q, T)
    for i in range(3):
        for j in range(3):
            T[i, j] = -T[i, j] - U[i, j]      # d(w x (w x r))/dw = -[q]x - [w]x [r]x
    J[:, :] = 0.0
    for i in range(3):
        for j in range(3):
            qa = qt = qw = qr = 0.0
            for k in range(3):
                qa += Q[i, k] * A[k, j]
                qt += Q[i, k] * T[k, j]
                qw += Q[i, k] * S_w[k, j]
                qr += Q[i, k] * S_r[k, j]
            U[i, j] = qa
            S_a[i, j] = qw
            J[i, 9 + j] = qt
            J[i, 12 + j] = Q[i, j]
            J[i, 15 + j] = -qr
            J[3 + i, 9 + j] = Q[i, j]
    for i in range(3):
        for j in range(3):
            J[i, 3 + j] = U[i, 0] * E[0, j] + U[i, 1] * E[1, j] + U[i, 2] * E[2, j]
            J[3 + i, 3 + j] = S_a[i, 0] * E[0, j] + S_a[i, 1] * E[1, j] + S_a[i, 2] * E[2, j]


def imu_reading(pose, twist, acc, imu, gravity: float, jacobian: bool = False):
    """
    Return the IMU reading (6,) [specific force; angular rate] (and J (6, 18) if ``jacobian``).

    ``imu`` is the robot's :class:`cdpr_fk.robot.ImuMount`; see :func:`imu_reading_into`.
    """
    reading, J = np.empty(6), np.empty((6, 18)) if jacobian else np.empty((1, 1))
    imu_reading_into(np.ascontiguousarray(pose, dtype=np.float64),
                     np.ascontiguousarray(twist, dtype=np.float64),
                     np.ascontiguousarray(acc, dtype=np.float64), imu_mount_parameters(imu),
                     float(gravity), jacobian, reading, J, np.empty(IMU_WORK))
    return (reading, J) if jacobian else reading


def load_cell_reading(tensions, gain, offset) -> np.ndarray:
    """Return what load cells read for cable tensions ``t`` (m,): gain * t + offset, N."""
    return np.asarray(gain) * np.asarray(tensions) + np.asarray(offset)


def tensions_from_load_cells(readings, gain, offset, out=None) -> np.ndarray:
    """
    Invert :func:`load_cell_reading`: t = (reading - offset) / gain, N, shape (m,).

    ``out`` (m,): written in place and returned (no allocation: fk_node's per-message use).
    """
    if out is None:
        return (np.asarray(readings) - np.asarray(offset)) / np.asarray(gain)
    np.subtract(readings, offset, out=out)
    np.divide(out, gain, out=out)
    return out

"""
Messages of a moving platform: sensor_msgs/Imu and geometry_msgs/TwistStamped, arrays both ways.

Conventions (REP 103, REP 145, INTERFACE.md):

* Imu: ``linear_acceleration`` is the specific force (m/s^2; +9.81 upward at
  rest), ``angular_velocity`` rad/s, both in the message's ``frame_id``
  (the robot file's ``imu.frame_id``). A covariance whose element 0 is -1
  says the field is not provided; all zeros says "unknown".
* A twist array is ``[vx, vy, vz, wx, wy, wz]`` (m/s, rad/s).

Writers fill an ``out`` message in place when one is given (preallocated
per stream); readers return numpy arrays. The input validation of the
``imu`` topic (rejections counted by fk_node) lives with fk_node's inputs,
not here.
"""
from __future__ import annotations

from typing import Sequence

from builtin_interfaces.msg import Time
import numpy as np

from .conversions import covariance_to_message

#: Element 0 of an Imu covariance that says "this field is not provided" (REP 145 / Imu.msg).
NOT_PROVIDED = -1.0


def _covariance9(value) -> np.ndarray:
    """Return a row-major 3x3 covariance as 9 floats from a scalar variance, 3 or 9 values."""
    if value is None:
        return np.zeros(9)
    v = np.asarray(value, dtype=np.float64).reshape(-1)
    if v.size == 1:
        return (np.eye(3) * v[0]).reshape(9)
    if v.size == 3:
        return np.diag(v).reshape(9)
    if v.size == 9:
        return v.copy()
    raise ValueError(f'a 3x3 covariance takes 1, 3 or 9 values, got {v.size}')


def make_imu_message(frame_id: str, specific_force_variance=None, angular_velocity_variance=None,
                     orientation_variance=None):
    """
    Return a sensor_msgs/Imu template with its covariances set once.

    ``*_variance``: a variance (one value, or 3 diagonal values, or 9
    row-major values); ``None`` leaves the covariance zero ("unknown").
    ``orientation_variance=None`` marks the orientation as not provided
    (element 0 = -1), as an IMU without an orientation filter does.
    """
    from sensor_msgs.msg import Imu
    msg = Imu()
    msg.header.frame_id = frame_id
    msg.linear_acceleration_covariance[:] = _covariance9(specific_force_variance)
    msg.angular_velocity_covariance[:] = _covariance9(angular_velocity_variance)
    if orientation_variance is None:
        msg.orientation_covariance[:] = np.zeros(9)
        msg.orientation_covariance[0] = NOT_PROVIDED
    else:
        msg.orientation_covariance[:] = _covariance9(orientation_variance)
    msg.orientation.x = msg.orientation.y = msg.orientation.z = 0.0
    msg.orientation.w = 1.0
    return msg


def fill_imu_message(out, specific_force, angular_velocity, stamp: Time | None = None,
                     orientation_xyzw: Sequence[float] | None = None):
    """
    Write a reading into an Imu message from :func:`make_imu_message`, in place; return it.

    ``specific_force`` (3,) m/s^2 and ``angular_velocity`` (3,) rad/s in the
    IMU frame; ``orientation_xyzw`` (4,) where the sensor reports one.
    """
    a, w = out.linear_acceleration, out.angular_velocity
    a.x, a.y, a.z = (float(v) for v in specific_force[:3])
    w.x, w.y, w.z = (float(v) for v in angular_velocity[:3])
    if orientation_xyzw is not None:
        o = out.orientation
        o.x, o.y, o.z, o.w = (float(v) for v in orientation_xyzw[:4])
    if stamp is not None:
        out.header.stamp = stamp
    return out


def make_twist_stamped(frame_id: str):
    """Return a geometry_msgs/TwistStamped template in ``frame_id``."""
    from geometry_msgs.msg import TwistStamped
    msg = TwistStamped()
    msg.header.frame_id = frame_id
    return msg


def twist_to_twist_stamped(twist, stamp: Time | None = None, out=None, frame_id: str = ''):
    """Write ``[vx, vy, vz, wx, wy, wz]`` (m/s, rad/s) into a TwistStamped (in place: ``out``)."""
    msg = out if out is not None else make_twist_stamped(frame_id)
    lin, ang = msg.twist.linear, msg.twist.angular
    lin.x, lin.y, lin.z = (float(v) for v in twist[:3])
    ang.x, ang.y, ang.z = (float(v) for v in twist[3:6])
    if stamp is not None:
        msg.header.stamp = stamp
    return msg


def twist_stamped_to_array(msg, out: np.ndarray | None = None) -> np.ndarray:
    """Return ``[vx, vy, vz, wx, wy, wz]`` (6,) of a TwistStamped (or a Twist)."""
    twist = msg.twist if hasattr(msg, 'twist') else msg
    s = out if out is not None else np.empty(6)
    lin, ang = twist.linear, twist.angular
    s[0], s[1], s[2] = lin.x, lin.y, lin.z
    s[3], s[4], s[5] = ang.x, ang.y, ang.z
    return s


#: (6, 6) zeros: the covariance of an Odometry field nobody estimated (REP 145: unknown)
_UNKNOWN_COVARIANCE = np.zeros((6, 6))
_UNKNOWN_COVARIANCE.flags.writeable = False


def make_odometry_template(pose_msg, child_frame_id: str):
    """
    Return a nav_msgs/Odometry sharing ``pose_msg``'s header and pose (no copy per message).

    The covariances and the twist (child frame) are written by :func:`fill_odometry`.
    """
    from nav_msgs.msg import Odometry
    msg = Odometry()
    msg.header = pose_msg.header
    msg.child_frame_id = child_frame_id
    msg.pose.pose = pose_msg.pose
    return msg


def fill_odometry(msg, pose_covariance, twist, twist_covariance) -> None:
    """
    Write covariances and twist into an Odometry of :func:`make_odometry_template`.

    ``pose_covariance`` (6, 6) or None (zeros: unknown), ``twist`` (6,)
    [v; omega] in the child (platform) frame (m/s, rad/s), ``twist_covariance``
    (6, 6) or None.
    """
    covariance_to_message(_UNKNOWN_COVARIANCE if pose_covariance is None else pose_covariance,
                          msg.pose)
    twist_to_twist_stamped(twist, out=msg.twist)     # TwistWithCovariance has .twist too
    covariance_to_message(_UNKNOWN_COVARIANCE if twist_covariance is None else twist_covariance,
                          msg.twist)

"""
Convert between numpy arrays and ROS messages for cdpr_fk (the only place that does it).

Conventions (INTERFACE.md, REP 103): SI units; a pose is the (6,) array
``[x, y, z, roll, pitch, yaw]`` with ``R = Rz(yaw) Ry(pitch) Rx(roll)``;
a wrench is ``[fx, fy, fz, tx, ty, tz]``.

Input conversions never raise on bad message *contents*: they return
``(array, None)`` or ``(None, Rejection)`` where the rejection carries a short
``reason`` key (for counting in diagnostics) and a ``detail`` sentence that
names the offending field or cable. Output conversions accept an ``out``
message to fill in place, so a node can preallocate its messages once.
"""
from __future__ import annotations

import array
import math
from typing import Iterable, NamedTuple, Sequence

from builtin_interfaces.msg import Time
from geometry_msgs.msg import PoseStamped, WrenchStamped
import numpy as np
from sensor_msgs.msg import JointState

# ---------------------------------------------------------------------------
# rejection reasons (keys counted in diagnostics)
EMPTY = 'empty'
LENGTH_MISMATCH = 'length_mismatch'
MISSING_CABLE = 'missing_cable'
DUPLICATE_JOINT = 'duplicate_joint'
NON_FINITE_POSITION = 'non_finite_position'
NON_POSITIVE_LENGTH = 'non_positive_length'
NON_FINITE_WRENCH = 'non_finite_wrench'
NON_FINITE_POSE = 'non_finite_pose'

#: All input rejection reasons, in a stable order for diagnostics.
REJECTION_REASONS = (EMPTY, LENGTH_MISMATCH, MISSING_CABLE, DUPLICATE_JOINT,
                     NON_FINITE_POSITION, NON_POSITIVE_LENGTH, NON_FINITE_WRENCH)


class Rejection(NamedTuple):
    """Why an input message was rejected."""

    reason: str  #: short key, one of REJECTION_REASONS
    detail: str  #: human-readable sentence naming the field / cable

    def __str__(self) -> str:
        return f'{self.reason}: {self.detail}'


# ---------------------------------------------------------------------------
# time stamps
def stamp_to_sec(stamp: Time) -> float:
    """builtin_interfaces/Time -> seconds (float)."""
    return stamp.sec + stamp.nanosec * 1e-9


def stamp_to_ns(stamp: Time) -> int:
    """builtin_interfaces/Time -> integer nanoseconds."""
    return stamp.sec * 1_000_000_000 + stamp.nanosec


def sec_to_stamp(t: float, out: Time | None = None) -> Time:
    """Seconds -> builtin_interfaces/Time (nanosecond rounding)."""
    return ns_to_stamp(int(round(t * 1e9)), out)


def ns_to_stamp(ns: int, out: Time | None = None) -> Time:
    """Integer nanoseconds -> builtin_interfaces/Time."""
    msg = out if out is not None else Time()
    sec, nsec = divmod(int(ns), 1_000_000_000)
    msg.sec = sec
    msg.nanosec = nsec
    return msg


def _to_double_array(values) -> array.array:
    """Fast assignment form for float64[] message fields."""
    a = np.ascontiguousarray(values, dtype=np.float64).ravel()
    return array.array('d', a.tobytes())


# ---------------------------------------------------------------------------
# rotations
def rpy_to_matrix(roll: float, pitch: float, yaw: float) -> np.ndarray:
    """R = Rz(yaw) Ry(pitch) Rx(roll)."""
    cr, sr = math.cos(roll), math.sin(roll)
    cp, sp = math.cos(pitch), math.sin(pitch)
    cy, sy = math.cos(yaw), math.sin(yaw)
    return np.array([
        [cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr],
        [sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr],
        [-sp, cp * sr, cp * cr],
    ])


def rpy_to_quaternion(roll: float, pitch: float, yaw: float) -> tuple[float, float, float, float]:
    """(roll, pitch, yaw) -> unit quaternion (x, y, z, w) of Rz(yaw) Ry(pitch) Rx(roll)."""
    cr, sr = math.cos(0.5 * roll), math.sin(0.5 * roll)
    cp, sp = math.cos(0.5 * pitch), math.sin(0.5 * pitch)
    cy, sy = math.cos(0.5 * yaw), math.sin(0.5 * yaw)
    return (sr * cp * cy - cr * sp * sy,
            cr * sp * cy + sr * cp * sy,
            cr * cp * sy - sr * sp * cy,
            cr * cp * cy + sr * sp * sy)


def quaternion_to_rpy(x: float, y: float, z: float, w: float) -> tuple[float, float, float]:
    """Quaternion (x, y, z, w), any norm > 0 -> (roll, pitch, yaw), pitch in [-pi/2, pi/2]."""
    n = math.sqrt(x * x + y * y + z * z + w * w)
    if not n > 0.0 or not math.isfinite(n):
        return (math.nan, math.nan, math.nan)
    x, y, z, w = x / n, y / n, z / n, w / n
    roll = math.atan2(2.0 * (w * x + y * z), 1.0 - 2.0 * (x * x + y * y))
    sinp = 2.0 * (w * y - z * x)
    pitch = math.asin(max(-1.0, min(1.0, sinp)))
    yaw = math.atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))
    return (roll, pitch, yaw)


def quaternion_to_matrix(x: float, y: float, z: float, w: float) -> np.ndarray:
    """Rotation matrix of a quaternion (x, y, z, w) (normalised first)."""
    n = math.sqrt(x * x + y * y + z * z + w * w)
    x, y, z, w = x / n, y / n, z / n, w / n
    return np.array([
        [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
        [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
        [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
    ])


# ---------------------------------------------------------------------------
# JointState (input) -> arrays matched by name
class JointNameMatcher:
    """
    Match the entries of JointState messages to a fixed list of names.

    The name -> index map is built once; the index array of the last seen
    ``msg.name`` list is cached, so a stream with a constant name order costs
    one list comparison per message.
    """

    def __init__(self, names: Sequence[str], labels: Sequence[str] | None = None):
        """
        Map message entries to ``names``.

        ``names``: joint names to look for (in output order); ``labels``:
        what to call entry i in rejection messages (default: the names).
        """
        self.names = tuple(names)
        if len(set(self.names)) != len(self.names):
            raise ValueError(f'duplicate names in {self.names}')
        self.labels = tuple(labels) if labels is not None else self.names
        self._wanted = {n: i for i, n in enumerate(self.names)}
        self._cache_names: list[str] | None = None
        self._cache_index: np.ndarray | None = None

    def _index(self, msg_names) -> tuple[np.ndarray | None, Rejection | None]:
        if self._cache_names is not None and msg_names == self._cache_names:
            return self._cache_index, None
        idx = np.full(len(self.names), -1, dtype=np.intp)
        wanted = self._wanted
        for j, n in enumerate(msg_names):
            i = wanted.get(n)
            if i is not None:
                if idx[i] >= 0:
                    return None, Rejection(
                        DUPLICATE_JOINT,
                        f"joint '{n}' (cable '{self.labels[i]}') appears more than once in name[]")
                idx[i] = j
        missing = [self.labels[i] + f" (joint '{self.names[i]}')" for i in np.flatnonzero(idx < 0)]
        if missing:
            return None, Rejection(MISSING_CABLE,
                                   'no entry in name[] for cable ' + ', '.join(missing))
        self._cache_names = list(msg_names)
        self._cache_index = idx
        return idx, None

    def match(self, msg: JointState, field: str = 'position'
              ) -> tuple[np.ndarray | None, Rejection | None]:
        """
        Values of ``field`` ('position', 'velocity' or 'effort') in ``names`` order.

        Rejects: empty message, a non-empty array whose length differs from
        ``name``, a missing or duplicated name, a NaN/inf matched value.
        """
        names = msg.name
        n = len(names)
        values = getattr(msg, field)
        if n == 0 and len(values) == 0:
            return None, Rejection(EMPTY, f'JointState has empty name[] and {field}[]')
        if len(values) != n:
            return None, Rejection(
                LENGTH_MISMATCH,
                f'JointState has {n} name[] entries but {len(values)} {field}[] entries')
        for other in ('position', 'velocity', 'effort'):
            if other != field:
                k = len(getattr(msg, other))
                if k not in (0, n):
                    return None, Rejection(
                        LENGTH_MISMATCH,
                        f'JointState has {n} name[] entries but {k} {other}[] entries')
        idx, rej = self._index(names)
        if rej is not None:
            return None, rej
        vals = np.asarray(values, dtype=np.float64)[idx]
        finite = np.isfinite(vals)
        if not finite.all():
            i = int(np.flatnonzero(~finite)[0])
            return None, Rejection(
                NON_FINITE_POSITION if field == 'position' else 'non_finite_' + field,
                f"{field} of cable '{self.labels[i]}' (joint '{self.names[i]}') is {vals[i]}")
        return vals, None


def joint_state_to_positions(msg: JointState, matcher: JointNameMatcher
                             ) -> tuple[np.ndarray | None, Rejection | None]:
    """
    Return encoder positions (m,) in cable order, or a rejection (JointNameMatcher.match).

    Converting positions to undeformed lengths (length_offset +
    length_per_unit * position) and rejecting non-positive lengths is the
    caller's job; use ``check_undeformed_lengths``.
    """
    return matcher.match(msg, 'position')


def check_undeformed_lengths(lengths: np.ndarray, labels: Sequence[str]) -> Rejection | None:
    """Reject non-finite or non-positive undeformed lengths (naming the cable)."""
    bad = ~(lengths > 0.0) | ~np.isfinite(lengths)
    if bad.any():
        i = int(np.flatnonzero(bad)[0])
        reason = NON_POSITIVE_LENGTH if np.isfinite(lengths[i]) else NON_FINITE_POSITION
        return Rejection(reason, f"undeformed length of cable '{labels[i]}' is {lengths[i]} m")
    return None


def positions_to_joint_state(names: Sequence[str], positions, stamp: Time | None = None,
                             out: JointState | None = None) -> JointState:
    """Convert encoder positions to a JointState (name, position), as a driver publishes it."""
    msg = out if out is not None else JointState()
    if out is None or list(msg.name) != list(names):
        msg.name = list(names)
    msg.position = _to_double_array(positions)
    if stamp is not None:
        msg.header.stamp = stamp
    return msg


def joint_state_efforts_by_name(msg: JointState) -> dict[str, float]:
    """{name: effort} of a JointState (e.g. ground-truth load cells); empty if inconsistent."""
    if len(msg.effort) != len(msg.name):
        return {}
    return dict(zip(msg.name, (float(v) for v in msg.effort)))


# ---------------------------------------------------------------------------
# tensions -> JointState (output)
def tensions_to_joint_state(cable_names: Sequence[str], tensions, elongated_lengths,
                            stamp: Time | None = None, frame_id: str | None = None,
                            out: JointState | None = None) -> JointState:
    """
    Fill a JointState: name = cable names, effort = tensions (N).

    position = elongated lengths (m).
    """
    msg = out if out is not None else JointState()
    if out is None or len(msg.name) != len(cable_names):
        msg.name = list(cable_names)
    msg.effort = _to_double_array(tensions)
    msg.position = _to_double_array(elongated_lengths)
    if stamp is not None:
        msg.header.stamp = stamp
    if frame_id is not None:
        msg.header.frame_id = frame_id
    return msg


def make_tension_template(cable_names: Sequence[str], frame_id: str = '') -> JointState:
    """Preallocated cable_tensions message (names set once)."""
    msg = JointState()
    msg.name = list(cable_names)
    msg.header.frame_id = frame_id
    return msg


# ---------------------------------------------------------------------------
# WrenchStamped <-> (6,)
def wrench_stamped_to_array(msg: WrenchStamped, out: np.ndarray | None = None
                            ) -> tuple[np.ndarray | None, Rejection | None]:
    """Convert a WrenchStamped to [fx, fy, fz, tx, ty, tz]; reject NaN/inf, naming the field."""
    f, t = msg.wrench.force, msg.wrench.torque
    vals = (f.x, f.y, f.z, t.x, t.y, t.z)
    w = out if out is not None else np.empty(6)
    w[:] = vals
    if not np.isfinite(w).all():
        names = ('force.x', 'force.y', 'force.z', 'torque.x', 'torque.y', 'torque.z')
        i = int(np.flatnonzero(~np.isfinite(w))[0])
        return None, Rejection(NON_FINITE_WRENCH, f'WrenchStamped wrench.{names[i]} is {vals[i]}')
    return w, None


def array_to_wrench_stamped(wrench, stamp: Time | None = None, frame_id: str | None = None,
                            out: WrenchStamped | None = None) -> WrenchStamped:
    """[fx, fy, fz, tx, ty, tz] -> WrenchStamped."""
    msg = out if out is not None else WrenchStamped()
    f, t = msg.wrench.force, msg.wrench.torque
    f.x, f.y, f.z, t.x, t.y, t.z = (float(v) for v in wrench[:6])
    if stamp is not None:
        msg.header.stamp = stamp
    if frame_id is not None:
        msg.header.frame_id = frame_id
    return msg


# ---------------------------------------------------------------------------
# PoseStamped <-> (6,) rpy
def pose_to_pose_stamped(pose, stamp: Time | None = None, frame_id: str | None = None,
                         out: PoseStamped | None = None) -> PoseStamped:
    """[x, y, z, roll, pitch, yaw] -> PoseStamped (orientation as a unit quaternion)."""
    msg = out if out is not None else PoseStamped()
    p, o = msg.pose.position, msg.pose.orientation
    p.x, p.y, p.z = float(pose[0]), float(pose[1]), float(pose[2])
    o.x, o.y, o.z, o.w = rpy_to_quaternion(float(pose[3]), float(pose[4]), float(pose[5]))
    if stamp is not None:
        msg.header.stamp = stamp
    if frame_id is not None:
        msg.header.frame_id = frame_id
    return msg


def pose_stamped_to_array(msg: PoseStamped, out: np.ndarray | None = None) -> np.ndarray:
    """
    Convert a PoseStamped to [x, y, z, roll, pitch, yaw].

    NaN entries if the quaternion is zero or not finite.
    """
    p, o = msg.pose.position, msg.pose.orientation
    s = out if out is not None else np.empty(6)
    s[0], s[1], s[2] = p.x, p.y, p.z
    s[3:6] = quaternion_to_rpy(o.x, o.y, o.z, o.w)
    return s


def pose_is_finite(pose: Iterable[float]) -> bool:
    """Tell whether every entry of the pose is finite."""
    return bool(np.isfinite(np.asarray(pose, dtype=np.float64)).all())


# ---------------------------------------------------------------------------
# PoseWithCovarianceStamped (platform_pose_with_covariance)
def make_pose_with_covariance_template(pose_msg: PoseStamped | None = None, frame_id: str = ''):
    """
    Return a PoseWithCovarianceStamped to refill per message.

    With ``pose_msg``, the new message shares its header and pose objects: a
    pose written into ``pose_msg`` in place (:func:`pose_to_pose_stamped`
    with ``out=``) is then also this message's pose and stamp, with no copy.
    """
    from geometry_msgs.msg import PoseWithCovarianceStamped
    msg = PoseWithCovarianceStamped()
    if pose_msg is not None:
        msg.header = pose_msg.header
        msg.pose.pose = pose_msg.pose
    else:
        msg.header.frame_id = frame_id
    return msg


def covariance_to_message(covariance: np.ndarray, out) -> None:
    """
    Write a (6, 6) covariance into ``out.pose.covariance`` (row-major, 36 floats), in place.

    ``out`` is a PoseWithCovarianceStamped (or PoseWithCovariance, whose
    ``covariance`` is then used directly). Coordinates as INTERFACE.md:
    x, y, z, rotation about the fixed X, Y, Z axes (m^2, rad^2).
    """
    target = out.pose.covariance if hasattr(out, 'pose') and hasattr(out.pose, 'covariance') \
        else out.covariance
    target[:] = np.asarray(covariance, dtype=np.float64).reshape(36)


def pose_with_covariance_to_arrays(msg, pose_out: np.ndarray | None = None
                                   ) -> tuple[np.ndarray, np.ndarray]:
    """
    Convert a PoseWithCovarianceStamped to (pose, covariance).

    pose [x, y, z, roll, pitch, yaw] (6,), covariance (6, 6).
    """
    p, o = msg.pose.pose.position, msg.pose.pose.orientation
    s = pose_out if pose_out is not None else np.empty(6)
    s[0], s[1], s[2] = p.x, p.y, p.z
    s[3:6] = quaternion_to_rpy(o.x, o.y, o.z, o.w)
    cov = np.array(msg.pose.covariance, dtype=np.float64).reshape(6, 6)
    return s, cov

"""
The optional sensor inputs of fk_node: ``imu`` (sensor_msgs/Imu) and ``measured_tensions``.

Parsing and validation of the message *contents* only (what can be said
without a robot model); fk_node's processor adds the robot-aware checks (the
IMU mount, the tilt through it, the load-cell gains). Like
:mod:`cdpr_msgs_py.conversions`, readers never raise on bad contents: they
return ``(sample, None)`` or ``(None, Rejection)`` with a reason key counted
in diagnostics and a sentence naming the field or cable.

REP 145 / sensor_msgs/Imu: a covariance whose element 0 is -1 says the field
is not provided (it is then not used); a covariance of all zeros says
"unknown" (the reader then fills in its default variance, fk_node's
``fusion.*`` parameters); ``orientation`` is used only where
``orientation_covariance[0] >= 0``.

Readers reuse one preallocated sample per stream (1 kHz, no allocation): a
sample is valid until the next ``read``; copy it (:meth:`ImuSample.copy_from`)
to keep it.
"""
from __future__ import annotations

import math
from typing import Sequence

import numpy as np

from .conversions import JointNameMatcher, Rejection, stamp_to_ns

# rejection reasons of the imu topic (keys counted in diagnostics, "imu rejected <reason>")
IMU_NON_FINITE = 'non_finite'
IMU_BAD_COVARIANCE = 'bad_covariance'
IMU_NO_DATA = 'no_data'
IMU_NOT_CONFIGURED = 'no_imu_in_robot_file'
IMU_WRONG_FRAME = 'wrong_frame'
IMU_STAMP_BACKWARDS = 'stamp_from_the_past'
IMU_TILT = 'tilt_beyond_90deg'
#: Every imu rejection reason, in a stable order for diagnostics.
IMU_REJECTION_REASONS = (IMU_NON_FINITE, IMU_BAD_COVARIANCE, IMU_NO_DATA, IMU_NOT_CONFIGURED,
                         IMU_WRONG_FRAME, IMU_STAMP_BACKWARDS, IMU_TILT)

# rejection reasons of measured_tensions (those of JointNameMatcher.match on 'effort', and more)
TENSIONS_EMPTY = 'empty'
TENSIONS_LENGTH_MISMATCH = 'length_mismatch'
TENSIONS_MISSING_CABLE = 'missing_cable'
TENSIONS_DUPLICATE = 'duplicate_joint'
TENSIONS_NON_FINITE = 'non_finite_effort'
TENSIONS_NEGATIVE = 'negative_tension'
TENSIONS_STAMP_BACKWARDS = 'stamp_from_the_past'
#: Every measured_tensions rejection reason, in a stable order for diagnostics.
TENSIONS_REJECTION_REASONS = (TENSIONS_EMPTY, TENSIONS_LENGTH_MISMATCH, TENSIONS_MISSING_CABLE,
                              TENSIONS_DUPLICATE, TENSIONS_NON_FINITE, TENSIONS_NEGATIVE,
                              TENSIONS_STAMP_BACKWARDS)

#: Element 0 of an Imu covariance that says "this field is not provided".
NOT_PROVIDED = -1.0


class ImuSample:
    """
    One validated Imu reading, arrays in the IMU frame (``frame_id``).

    Attributes
    ----------
    stamp_ns : int
        ``header.stamp`` in ns.
    has_specific_force, has_angular_velocity, has_orientation : bool
        Whether the field is provided (REP 145) and so may be used.
    specific_force : array, shape (3,)
        ``linear_acceleration``, m/s^2 (+9.81 upward at rest).
    specific_force_covariance : array, shape (3, 3)
        m^2/s^4: the message's, or the default variance times I if "unknown".
    angular_velocity : array, shape (3,), rad/s; ``angular_velocity_covariance`` (3, 3), rad^2/s^2.
    orientation : array, shape (4,)
        Unit quaternion (x, y, z, w) of the IMU frame in a gravity-aligned frame.
    orientation_covariance : array, shape (3, 3)
        rad^2 (rotation about the fixed X, Y, Z axes).
    covariance_given : array of bool, shape (3,)
        Whether each covariance (specific force, angular velocity,
        orientation) came from the message (True) or is the default.
    platform_tilt : array, shape (2,)
        Roll and pitch of the *platform* (rad) implied by the reading
        through the robot's IMU mount; filled in by fk_node's processor.

    """

    __slots__ = ('stamp_ns', 'frame_id', 'has_specific_force', 'has_angular_velocity',
                 'has_orientation', 'specific_force', 'specific_force_covariance',
                 'angular_velocity', 'angular_velocity_covariance', 'orientation',
                 'orientation_covariance', 'covariance_given', 'platform_tilt')

    def __init__(self):
        self.stamp_ns = 0
        self.frame_id = ''
        self.has_specific_force = self.has_angular_velocity = self.has_orientation = False
        self.specific_force = np.zeros(3)
        self.specific_force_covariance = np.zeros((3, 3))
        self.angular_velocity = np.zeros(3)
        self.angular_velocity_covariance = np.zeros((3, 3))
        self.orientation = np.array([0.0, 0.0, 0.0, 1.0])
        self.orientation_covariance = np.zeros((3, 3))
        self.covariance_given = np.zeros(3, dtype=bool)
        self.platform_tilt = np.zeros(2)

    def copy_from(self, other: 'ImuSample') -> 'ImuSample':
        """Copy ``other`` into this sample's buffers (no allocation); return self."""
        for name in self.__slots__:
            value = getattr(other, name)
            if isinstance(value, np.ndarray):
                np.copyto(getattr(self, name), value)
            else:
                setattr(self, name, value)
        return self


def _covariance(field, name: str, default_variance: float, out: np.ndarray):
    """
    Read a 9-element covariance into ``out`` (3, 3).

    Returns ``(provided, given, rejection)``: element 0 == -1 -> not provided;
    all zeros -> unknown (``default_variance * I``); NaN/inf or a negative
    diagonal -> a rejection naming the field.
    """
    c = np.asarray(field, dtype=np.float64)
    if c[0] == NOT_PROVIDED:
        return False, False, None
    if not np.isfinite(c).all():
        return False, False, Rejection(IMU_NON_FINITE, f'Imu {name} has a NaN/inf entry')
    out.reshape(9)[:] = c
    if not out.any():
        out[:] = 0.0
        out[0, 0] = out[1, 1] = out[2, 2] = default_variance
        return True, False, None
    if (np.diagonal(out) < 0.0).any():
        return False, False, Rejection(IMU_BAD_COVARIANCE,
                                       f'Imu {name} has a negative diagonal entry: '
                                       f'{np.diagonal(out).tolist()}')
    return True, True, None


def _vector3(v, name: str, out: np.ndarray):
    x, y, z = v.x, v.y, v.z
    out[0], out[1], out[2] = x, y, z
    # three math calls: a numpy reduction over 3 elements costs ~1 us a field at 1 kHz
    if not (math.isfinite(x) and math.isfinite(y) and math.isfinite(z)):
        return Rejection(IMU_NON_FINITE, f'Imu {name} is not finite: {out.tolist()}')
    return None


#: (message field, ImuSample array, ImuSample flag) of each Imu field, covariance index order.
_IMU_FIELDS = (('linear_acceleration', 'specific_force', 'has_specific_force'),
               ('angular_velocity', 'angular_velocity', 'has_angular_velocity'),
               ('orientation', 'orientation', 'has_orientation'))


class ImuReader:
    """
    Read sensor_msgs/Imu messages into one reused :class:`ImuSample`.

    ``default_variances``: (specific force m^2/s^4, angular rate rad^2/s^2,
    orientation rad^2) used where a covariance is all zeros ("unknown").
    """

    def __init__(self, default_variances: Sequence[float] = (0.0025, 2.5e-5, 1e-6)):
        self.sample = ImuSample()
        self.default_variances = tuple(float(v) for v in default_variances)
        # a driver sends the same covariances in every message: the last accepted parse of
        # each field (raw bytes and default variance, result) is reused while they repeat
        self._covariance_cache = [None, None, None]

    def read(self, msg) -> tuple[ImuSample | None, Rejection | None]:
        """Validate ``msg``; the reused sample, or a rejection naming the field."""
        s = self.sample
        s.stamp_ns = stamp_to_ns(msg.header.stamp)
        s.frame_id = msg.header.frame_id
        cache = self._covariance_cache
        for k, (field, value, has) in enumerate(_IMU_FIELDS):
            raw = getattr(msg, field + '_covariance')
            key = (bytes(memoryview(raw)), self.default_variances[k])
            out = getattr(s, value + '_covariance')
            hit = cache[k]
            if hit is not None and hit[0] == key:
                provided, s.covariance_given[k], rej = hit[1], hit[2], None
                np.copyto(out, hit[3])
            else:
                provided, s.covariance_given[k], rej = _covariance(
                    raw, field + '_covariance', self.default_variances[k], out)
                if rej is None:
                    cache[k] = (key, provided, bool(s.covariance_given[k]), out.copy())
            setattr(s, has, provided)
            if rej is None and provided:
                rej = (self._orientation(msg.orientation, s.orientation) if k == 2 else
                       _vector3(getattr(msg, field), field, getattr(s, value)))
            if rej is not None:
                return None, rej
        if not (s.has_specific_force or s.has_angular_velocity or s.has_orientation):
            return None, Rejection(IMU_NO_DATA, 'Imu provides no field (every covariance '
                                                'element 0 is -1)')
        return s, None

    @staticmethod
    def _orientation(q, out: np.ndarray):
        out[0], out[1], out[2], out[3] = q.x, q.y, q.z, q.w
        norm = float(np.sqrt(out @ out))
        if not np.isfinite(out).all():
            return Rejection(IMU_NON_FINITE, f'Imu orientation is not finite: {out.tolist()}')
        if not norm > 1e-9:
            return Rejection(IMU_NON_FINITE, 'Imu orientation is a zero quaternion')
        out /= norm
        return None


class TensionSample:
    """
    One validated load-cell message, in cable order (robot file), arrays (m,).

    ``readings`` N as the load cells read them; ``tensions`` N (through the
    robot's gains and offsets) and their ``variances`` N^2, filled in by
    fk_node's processor; ``stamp_ns`` the header stamp.
    """

    __slots__ = ('stamp_ns', 'readings', 'tensions', 'variances')

    def __init__(self, num_cables: int):
        self.stamp_ns = 0
        self.readings = np.zeros(num_cables)
        self.tensions = np.zeros(num_cables)
        self.variances = np.zeros(num_cables)

    def copy_from(self, other: 'TensionSample') -> 'TensionSample':
        """Copy ``other`` into this sample's buffers; return self."""
        self.stamp_ns = other.stamp_ns
        np.copyto(self.readings, other.readings)
        np.copyto(self.tensions, other.tensions)
        np.copyto(self.variances, other.variances)
        return self


class TensionReader:
    """Read measured_tensions JointStates (``effort`` by cable name) into one reused sample."""

    def __init__(self, cable_names: Sequence[str]):
        self.matcher = JointNameMatcher(cable_names)
        self.sample = TensionSample(len(self.matcher.names))

    def read(self, msg) -> tuple[TensionSample | None, Rejection | None]:
        """
        Match ``effort`` to the cables by name; the reused sample or a rejection.

        Rejects (reason keys of :data:`TENSIONS_REJECTION_REASONS`): an empty
        message, arrays whose lengths differ from ``name``, a missing or
        repeated cable, a NaN/inf effort.
        """
        values, rej = self.matcher.match(msg, 'effort')
        if rej is not None:
            return None, rej
        s = self.sample
        s.stamp_ns = stamp_to_ns(msg.header.stamp)
        s.readings[:] = values
        return s, None

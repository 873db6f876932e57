"""
Registration of a lab's tracker: its frame, its target on the platform, its clock (no rclpy).

A laser tracker or motion-capture system measures a target on the platform,
in its own frame, at its own rate and on its own clock. This module is the
measurement model of such a tracker; :mod:`cdpr_fk.registration_interpolation`
brings its samples to the estimates' stamps and :mod:`cdpr_fk.registration_fit`
estimates the registration. compare_node scores with them; the calibration
(``cdpr_calibrate``) fits robot and registration jointly with the same
prediction and Jacobians.

Conventions (INTERFACE.md, compare_node "Lab ground truth"):

* ``base_from_tracker`` g = [x, y, z, roll, pitch, yaw] (m, rad): the pose of
  the tracker frame in the base frame, with the rotation convention of the
  platform poses, ``R_bt = Rz(yaw) Ry(pitch) Rx(roll)``. A point with tracker
  coordinates y is ``R_bt y + t_bt`` in the base frame.
* ``target_offset`` d: [x, y, z] (m, platform frame) for a reflector at
  ``P + R d``; or [x, y, z, roll, pitch, yaw] for a 6-DOF marker body whose
  axes are ``R R_d`` in the base frame. With a 6-DOF tracker and a 3-value
  offset the marker axes are the platform axes (``R_d = I``).
* clock: truth stamp = estimate stamp + ``clock_offset`` + ``clock_drift_ppm``
  1e-6 (estimate stamp - ``clock_reference``), all in s (``clock_reference``
  is the first estimate stamp, in the same time base as the stamps given).
* quaternions are [x, y, z, w] (ROS order); a quaternion of zeros means "no
  orientation" (a position-only tracker).

The predicted reading of a platform pose s = [p, roll, pitch, yaw]:
``y = R_bt^T (p + R d - t_bt)`` and ``Q = R_bt^T R R_d``.

Jacobians (:func:`tracker_jacobians`) have 3 position rows (m) and, with
``orientation=True``, 3 rotation rows: the small rotation (rad, tracker
axes) ``dtheta`` with ``Q(x + dx) = exp([dtheta]x) Q(x)``, ``dtheta = J dx``.
The matching residuals are ``y_measured - y`` and ``log(Q_measured Q^T)``
(:func:`rotation_residuals`), so ``d residual / dx = -J``.

Registration parameters, in this order (:func:`parameter_names`):
``base_from_tracker.{x,y,z,roll,pitch,yaw}`` (m, rad),
``target_offset.{x,y,z}`` (m) and, for a marker body,
``target_offset.{roll,pitch,yaw}`` (rad); then the clock ``clock_offset``
(s) and ``clock_drift`` (ppm), whose Jacobian needs the truth's velocity
(:func:`cdpr_fk.registration_interpolation.clock_jacobian`).

Gauge (what fixes the frames; docs/lab_recordings.md):

* robot fixed (compare_node): the base frame is the robot file's; all six
  DOF of ``base_from_tracker`` are identifiable from 3-D positions, the
  target offset only as far as the platform turns (with a constant
  orientation it is indistinguishable from ``base_from_tracker``'s
  translation; :func:`cdpr_fk.registration_fit.fit_registration` says so).
* exit points free too (a joint calibration): moving the base frame by a
  translation and a rotation about the vertical (4 DOF) moves every exit
  point and ``base_from_tracker`` together and changes no residual (roll and
  pitch of the base frame are held, weakly, by the direction of gravity in
  the statics). The choice: **the exit points' priors fix the base frame**
  (prior = nominal exit point, std = its tolerance); ``base_from_tracker``
  has no prior. Likewise anchor points, centre of mass and target offset
  move together under a change of the platform frame: **the anchor-point and
  centre-of-mass priors fix the platform frame**; ``target_offset`` has no
  prior.
"""
from __future__ import annotations

from dataclasses import dataclass, field
import math
from typing import Sequence

import numpy as np

from .rotation import angular_velocity_map, rotation_and_derivatives, rotation_into

#: Parameter groups that ``registration.estimate`` may list, in vector order.
GROUPS = ('base_from_tracker', 'target_offset', 'clock_offset', 'clock_drift')
POSE_AXES = ('x', 'y', 'z', 'roll', 'pitch', 'yaw')
#: A quaternion whose norm is below this is "no orientation" (a position-only tracker).
ZERO_QUATERNION_NORM = 1e-6
#: An orientation that never changes while the estimate turns by more than this (rad)
#: is taken as a placeholder of a position-only tracker (0.01 deg).
CONSTANT_ORIENTATION_MOTION = math.radians(0.01)


class RegistrationError(ValueError):
    """A bad registration value or an impossible estimation request; the message names it."""


@dataclass
class Registration:
    """
    Frames and clock of a tracker relative to the base frame and the estimates' clock.

    Attributes
    ----------
    base_from_tracker : array (6,)
        [x, y, z, roll, pitch, yaw] (m, rad), pose of the tracker frame in the base frame.
    target_offset : array (3,) or (6,)
        Target in the platform frame: [x, y, z] (m), or [x, y, z, roll, pitch, yaw] for a
        6-DOF marker body.
    clock_offset : float
        s, truth stamp minus estimate stamp at ``clock_reference``.
    clock_drift_ppm : float
        Rate error of the truth clock, ppm (1e-6 s per s).
    clock_reference : float
        s, the estimate stamp where the offset is ``clock_offset`` (the first estimate).

    """

    base_from_tracker: np.ndarray = field(default_factory=lambda: np.zeros(6))
    target_offset: np.ndarray = field(default_factory=lambda: np.zeros(3))
    clock_offset: float = 0.0
    clock_drift_ppm: float = 0.0
    clock_reference: float = 0.0

    def __post_init__(self):
        g = np.asarray(self.base_from_tracker, dtype=np.float64).reshape(-1)
        d = np.asarray(self.target_offset, dtype=np.float64).reshape(-1)
        if g.shape != (6,) or not np.isfinite(g).all():
            raise RegistrationError(
                f'base_from_tracker must be 6 finite numbers [x, y, z, roll, pitch, yaw] '
                f'(m, rad), got {g.tolist()}')
        if d.shape not in ((3,), (6,)) or not np.isfinite(d).all():
            raise RegistrationError(
                f'target_offset must be 3 finite numbers [x, y, z] (m) or 6 for a marker body '
                f'[x, y, z, roll, pitch, yaw], got {d.tolist()}')
        for name in ('clock_offset', 'clock_drift_ppm', 'clock_reference'):
            v = float(getattr(self, name))
            if not math.isfinite(v):
                raise RegistrationError(f'{name} must be finite, got {v}')
            setattr(self, name, v)
        self.base_from_tracker, self.target_offset = g.copy(), d.copy()

    @property
    def marker_body(self) -> bool:
        """Tell whether the target is a 6-DOF marker body (6-value target offset)."""
        return self.target_offset.shape[0] == 6

    @property
    def rotation(self) -> np.ndarray:
        """R_bt (3, 3): tracker axes in the base frame."""
        R = np.empty((3, 3))
        rotation_into(self.base_from_tracker[3:], R)
        return R

    @property
    def target_rotation(self) -> np.ndarray:
        """R_d (3, 3): marker-body axes in the platform frame (identity for a reflector)."""
        if not self.marker_body:
            return np.eye(3)
        R = np.empty((3, 3))
        rotation_into(self.target_offset[3:], R)
        return R

    @property
    def has_clock_model(self) -> bool:
        """Tell whether the clock differs from the estimates' (non-zero offset or drift)."""
        return self.clock_offset != 0.0 or self.clock_drift_ppm != 0.0

    def truth_stamps(self, estimate_stamps) -> np.ndarray:
        """Stamps (N,) s on the truth clock of the estimate stamps (N,) s."""
        t = np.asarray(estimate_stamps, dtype=np.float64)
        return t + self.clock_offset + 1e-6 * self.clock_drift_ppm * (t - self.clock_reference)

    def vector(self, names: Sequence[str]) -> np.ndarray:
        """Values (P,) of the parameters ``names`` (from :func:`parameter_names`)."""
        return np.array([self._get(n) for n in names])

    def with_vector(self, names: Sequence[str], values) -> 'Registration':
        """Return a copy with the parameters ``names`` set to ``values`` (P,)."""
        g, d = self.base_from_tracker.copy(), self.target_offset.copy()
        clock = {'clock_offset': self.clock_offset, 'clock_drift': self.clock_drift_ppm}
        for name, v in zip(names, np.asarray(values, dtype=np.float64)):
            group, _, axis = name.partition('.')
            if group == 'base_from_tracker':
                g[POSE_AXES.index(axis)] = v
            elif group == 'target_offset':
                d[POSE_AXES.index(axis)] = v
            else:
                clock[group] = float(v)
        return Registration(g, d, clock['clock_offset'], clock['clock_drift'],
                            self.clock_reference)

    def _get(self, name: str) -> float:
        group, _, axis = name.partition('.')
        if group == 'base_from_tracker':
            return float(self.base_from_tracker[POSE_AXES.index(axis)])
        if group == 'target_offset':
            return float(self.target_offset[POSE_AXES.index(axis)])
        if group == 'clock_offset':
            return self.clock_offset
        if group == 'clock_drift':
            return self.clock_drift_ppm
        raise RegistrationError(f'unknown registration parameter {name!r}')


def parameter_names(groups: Sequence[str] = GROUPS, marker_body: bool = False) -> list[str]:
    """
    Names of the registration parameters of ``groups``, in the vector order of this module.

    ``groups`` from :data:`GROUPS`; an unknown group is an error naming it.
    Units: m and rad for the frames, s for ``clock_offset``, ppm for ``clock_drift``.
    """
    unknown = [g for g in groups if g not in GROUPS]
    if unknown:
        raise RegistrationError(f'unknown registration group(s) {unknown} '
                                f'(known: {", ".join(GROUPS)})')
    names = []
    if 'base_from_tracker' in groups:
        names += [f'base_from_tracker.{a}' for a in POSE_AXES]
    if 'target_offset' in groups:
        names += [f'target_offset.{a}' for a in POSE_AXES[:6 if marker_body else 3]]
    names += [g for g in ('clock_offset', 'clock_drift') if g in groups]
    return names


GEOMETRY_GROUPS = ('base_from_tracker', 'target_offset')


# ---------------------------------------------------------------------------
# rotations of many poses (the one helper of cdpr_fk.rotation, per pose)
def platform_rotations(angles) -> np.ndarray:
    """R (N, 3, 3) of the angles (N, 3) [roll, pitch, yaw], R = Rz Ry Rx."""
    a = np.ascontiguousarray(np.asarray(angles, dtype=np.float64).reshape(-1, 3))
    out = np.empty((a.shape[0], 3, 3))
    for k in range(a.shape[0]):
        rotation_into(a[k], out[k])
    return out


def matrices_to_quaternions(R) -> np.ndarray:
    """Return the unit quaternions (N, 4) [x, y, z, w] of rotation matrices (N, 3, 3)."""
    from scipy.spatial.transform import Rotation
    return Rotation.from_matrix(np.asarray(R, dtype=np.float64).reshape(-1, 3, 3)).as_quat()


def quaternions_to_matrices(q) -> np.ndarray:
    """Rotation matrices (N, 3, 3) of quaternions (N, 4) [x, y, z, w] (normalised; non-zero)."""
    from scipy.spatial.transform import Rotation
    return Rotation.from_quat(np.asarray(q, dtype=np.float64).reshape(-1, 4)).as_matrix()


def matrices_to_angles(R) -> np.ndarray:
    """[roll, pitch, yaw] (N, 3) of matrices (N, 3, 3), R = Rz Ry Rx, pitch in [-pi/2, pi/2]."""
    from scipy.spatial.transform import Rotation
    # scipy's extrinsic 'xyz' is Rz(yaw) Ry(pitch) Rx(roll), the pose convention
    return Rotation.from_matrix(np.asarray(R, dtype=np.float64).reshape(-1, 3, 3)).as_euler('xyz')


def quaternion_norms(q) -> np.ndarray:
    """Norms (N,) of quaternions (N, 4); NaN rows give NaN."""
    return np.linalg.norm(np.asarray(q, dtype=np.float64).reshape(-1, 4), axis=1)


# ---------------------------------------------------------------------------
# the measurement model
def predict_tracker_frames(positions, rotations, registration: Registration,
                           with_rotations: bool = True) -> tuple[np.ndarray, np.ndarray | None]:
    """
    Tracker readings (N, 3) m and target axes (N, 3, 3) in the tracker frame.

    ``positions`` (N, 3) of P and ``rotations`` (N, 3, 3) of the platform, base frame.
    ``with_rotations=False`` returns None for the axes (position-only: not computed).
    """
    Rbt = registration.rotation
    d = registration.target_offset[:3]
    target_in_base = positions + rotations @ d - registration.base_from_tracker[:3]
    y = target_in_base @ Rbt                          # rows: R_bt^T (.)
    if not with_rotations:
        return y, None
    Q = np.einsum('ji,njk->nik', Rbt, rotations) @ registration.target_rotation
    return y, Q


def predict_tracker(poses, registration: Registration) -> tuple[np.ndarray, np.ndarray]:
    """
    Predict what the tracker reads for platform poses.

    Parameters
    ----------
    poses : array (N, 6)
        Platform poses [x, y, z, roll, pitch, yaw] (m, rad), base frame.
    registration : Registration
        Tracker frame and target offset (the clock plays no part here).

    Returns
    -------
    positions : array (N, 3)
        Target position in the tracker frame, m.
    quaternions : array (N, 4)
        Target (marker-body or platform) axes in the tracker frame, [x, y, z, w].

    """
    s = np.asarray(poses, dtype=np.float64).reshape(-1, 6)
    y, Q = predict_tracker_frames(s[:, :3], platform_rotations(s[:, 3:]), registration)
    return y, matrices_to_quaternions(Q)


def registration_jacobian(positions, rotations, registration: Registration,
                          orientation: bool = False) -> np.ndarray:
    """
    Return d prediction / d geometric registration parameters, (N, k, G); k = 3 or 6.

    k = 6 with ``orientation``.

    Columns in the order of ``parameter_names(('base_from_tracker', 'target_offset'),
    registration.marker_body)``: G = 9 (reflector) or 12 (marker body). Inputs as
    :func:`predict_tracker_frames`.
    """
    n = positions.shape[0]
    Rbt, dRbt = rotation_and_derivatives(registration.base_from_tracker[3:])
    Ebt = angular_velocity_map(registration.base_from_tracker[3:])
    d = registration.target_offset[:3]
    target_in_base = positions + rotations @ d - registration.base_from_tracker[:3]
    G = 12 if registration.marker_body else 9
    k = 6 if orientation else 3
    J = np.zeros((n, k, G))
    J[:, :3, 0:3] = -Rbt.T
    for a in range(3):
        J[:, :3, 3 + a] = target_in_base @ dRbt[a]          # (dR_bt^T v)^T = v^T dR_bt
    J[:, :3, 6:9] = np.einsum('ji,njk->nik', Rbt, rotations)  # R_bt^T R
    if orientation:
        J[:, 3:, 3:6] = -(Rbt.T @ Ebt)
        if registration.marker_body:
            Ed = angular_velocity_map(registration.target_offset[3:])
            J[:, 3:, 9:12] = np.einsum('ji,njk->nik', Rbt, rotations) @ Ed
    return J


def pose_jacobian(poses, registration: Registration, orientation: bool = False) -> np.ndarray:
    """
    Return d prediction / d platform pose [x, y, z, roll, pitch, yaw], (N, k, 6); k = 3 or 6.

    Rotation rows as in the module docstring (tracker axes).
    """
    s = np.asarray(poses, dtype=np.float64).reshape(-1, 6)
    Rbt = registration.rotation
    d = registration.target_offset[:3]
    k = 6 if orientation else 3
    J = np.zeros((s.shape[0], k, 6))
    J[:, :3, :3] = Rbt.T
    for i in range(s.shape[0]):
        _, dR = rotation_and_derivatives(s[i, 3:])
        J[i, :3, 3:] = Rbt.T @ np.stack([dR[a] @ d for a in range(3)], axis=1)
        if orientation:
            J[i, 3:, 3:] = Rbt.T @ angular_velocity_map(s[i, 3:])
    return J


def tracker_jacobians(poses, registration: Registration, orientation: bool = False
                      ) -> tuple[np.ndarray, np.ndarray]:
    """
    Jacobians of :func:`predict_tracker` w.r.t. the platform pose and the registration.

    Parameters
    ----------
    poses : array (N, 6)
        Platform poses [x, y, z, roll, pitch, yaw] (m, rad), base frame.
    registration : Registration
        Tracker frame and target offset.
    orientation : bool
        Add the 3 rotation rows (6-DOF tracker).

    Returns
    -------
    J_pose : array (N, k, 6)
        w.r.t. [x, y, z, roll, pitch, yaw] of the platform; k = 3 or 6.
    J_registration : array (N, k, G)
        w.r.t. the geometric registration parameters, order of :func:`parameter_names`
        for ``('base_from_tracker', 'target_offset')`` (G = 9, or 12 for a marker body).

    """
    s = np.asarray(poses, dtype=np.float64).reshape(-1, 6)
    J_reg = registration_jacobian(s[:, :3], platform_rotations(s[:, 3:]), registration,
                                  orientation)
    return pose_jacobian(s, registration, orientation), J_reg


def rotation_residuals(measured_quaternions, predicted_rotations) -> np.ndarray:
    """log(Q_measured Q_predicted^T) (N, 3) as rotation vectors (rad, tracker axes)."""
    from scipy.spatial.transform import Rotation
    Qm = quaternions_to_matrices(measured_quaternions)
    D = Qm @ np.transpose(np.asarray(predicted_rotations), (0, 2, 1))
    return Rotation.from_matrix(D).as_rotvec()


def platform_truth(positions, quaternions, registration: Registration, estimated_poses,
                   has_orientation=None) -> np.ndarray:
    """
    Truth poses (N, 6) of P in the base frame from tracker readings in the tracker frame.

    ``positions`` (N, 3) m and ``quaternions`` (N, 4) [x, y, z, w] as the tracker reads
    them; ``has_orientation`` (N,) bool says which readings carry an orientation (default:
    non-zero quaternions). Where one is carried, the platform axes are
    ``R_bt Q R_d^T`` and P = target - R d; where not (position-only), P uses the
    estimated orientation of ``estimated_poses`` (N, 6) and the angles are NaN.
    """
    y = np.asarray(positions, dtype=np.float64).reshape(-1, 3)
    q = np.asarray(quaternions, dtype=np.float64).reshape(-1, 4)
    est = np.asarray(estimated_poses, dtype=np.float64).reshape(-1, 6)
    if has_orientation is None:
        has_orientation = quaternion_norms(q) > ZERO_QUATERNION_NORM
    has = np.asarray(has_orientation, dtype=bool) & np.isfinite(q).all(axis=1)
    Rbt = registration.rotation
    target = y @ Rbt.T + registration.base_from_tracker[:3]
    out = np.full((y.shape[0], 6), np.nan)
    R = np.empty((y.shape[0], 3, 3))
    finite = np.isfinite(est[:, 3:]).all(axis=1)
    R[:] = np.nan
    if finite.any():
        R[finite] = platform_rotations(est[finite, 3:])
    if has.any():
        R[has] = Rbt @ quaternions_to_matrices(q[has]) @ registration.target_rotation.T
        out[has, 3:] = matrices_to_angles(R[has])
    out[:, :3] = target - R @ registration.target_offset[:3]
    return out


# ---------------------------------------------------------------------------
# position-only trackers
@dataclass
class OrientationStatus:
    """
    What the tracker's quaternions carry.

    ``has_orientation`` (M,) per reading; ``position_only`` when none is used,
    ``reason`` says why (None for a 6-DOF tracker).
    """

    has_orientation: np.ndarray
    position_only: bool
    reason: str | None = None


def orientation_status(quaternions, estimated_angles=None) -> OrientationStatus:
    """
    Detect a position-only tracker from its quaternions (M, 4) [x, y, z, w].

    * quaternions of zeros (norm < :data:`ZERO_QUATERNION_NORM`) or non-finite: no
      orientation in that reading;
    * every non-zero quaternion the same (to 1e-12, e.g. the identity a driver
      fills in) while the estimated orientation ``estimated_angles`` (N, 3) turns by
      more than :data:`CONSTANT_ORIENTATION_MOTION`: a placeholder, the tracker is
      position-only (the reason says so, to be warned about).
    """
    q = np.asarray(quaternions, dtype=np.float64).reshape(-1, 4)
    has = np.isfinite(q).all(axis=1) & (np.nan_to_num(quaternion_norms(q)) > ZERO_QUATERNION_NORM)
    if not has.any():
        return OrientationStatus(has, True, 'every quaternion is zero (a position-only '
                                 'tracker): scored on position only' if len(q) else
                                 'no tracker reading')
    first = q[has][0]
    constant = np.abs(q[has] - first).max() <= 1e-12
    if constant and estimated_angles is not None:
        a = np.asarray(estimated_angles, dtype=np.float64).reshape(-1, 3)
        a = a[np.isfinite(a).all(axis=1)]
        if len(a) > 1:
            R = platform_rotations(a)
            cos = np.clip(0.5 * (np.einsum('ij,nij->n', R[0], R) - 1.0), -1.0, 1.0)
            motion = float(np.arccos(cos).max())
            if motion > CONSTANT_ORIENTATION_MOTION:
                return OrientationStatus(
                    np.zeros_like(has), True,
                    f'every quaternion is {np.round(first, 12).tolist()} while the estimated '
                    f'orientation turns by {math.degrees(motion):.3g} deg: taken as a '
                    'position-only tracker (scored on position only)')
    return OrientationStatus(has, False, None)

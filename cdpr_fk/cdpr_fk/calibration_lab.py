"""
A lab's tracker in the calibration: its frame, its target and its clock, fitted with the robot.

The tracker measures a target (a reflector at ``P + R d``) in its own frame, at
its own rate and on its own clock (:mod:`cdpr_fk.registration`, the
measurement model and its Jacobians; :mod:`cdpr_fk.registration_interpolation`,
the truth at a stamp). :class:`LabTrackerResiduals` is the calibration's
residual block of such a tracker: for every raw encoder stamp a sample was
averaged from (:meth:`cdpr_fk.calibration_data.Measurements.members`) the
tracker is interpolated at that stamp on the tracker clock (dropouts: no
reading within ``max_gap``, skipped), compared with the prediction of the
sample's state through the registration, and the members' residuals are
averaged with their robust weights (Huber; beyond ``outlier_threshold``
standard deviations and 0.1 mm a reading is an outlier: weight 0, counted).
The registration parameters (:func:`cdpr_fk.registration.parameter_names`)
are unknowns of the same least squares as the robot's.

Gauge: with the exit points free, moving the base frame (a translation, and a
rotation about the vertical: roll and pitch are held by gravity in the
statics) moves every exit point and ``base_from_tracker`` together and
changes no residual; moving the platform frame moves the anchor points, the
centre of mass, the target offset and the per-sample poses together. The
exit-point priors fix the base frame and the anchor-point and centre-of-mass
priors fix the platform frame (the registration has practically no prior):
:func:`cdpr_fk.calibration_report.gauge_report` gives each of these
directions' information from the data and from the priors.
"""
from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from typing import Sequence

from numba import njit
import numpy as np

from .calibration_data import Measurements
from .registration import (GEOMETRY_GROUPS, orientation_status, parameter_names,
                           platform_rotations, predict_tracker_frames, Registration,
                           registration_jacobian, rotation_residuals)
from .registration_fit import fit_registration, OUTLIER_FLOOR_M, outlier_limit, robust_scale
from .registration_interpolation import clock_jacobian, interpolate_truth, TrackerSamples
from .rotation import angular_velocity_map_into, rotation_derivatives_into, rotation_into

#: Prior std of the registration parameters: none to speak of (the gauge is fixed by the
#: robot's priors); the clock's keep an unobservable clock (static data) bounded.
REGISTRATION_PRIOR_STD = {'base_from_tracker': (10.0, 10.0), 'target_offset': (1.0, 10.0),
                          'clock_offset': 1.0, 'clock_drift': 1000.0}


@dataclass
class LabTracker:
    """
    A tracker stream in its own frame and clock, and what to estimate of its registration.

    Attributes
    ----------
    samples : TrackerSamples
        The readings (tracker frame, tracker clock), stamps relative to the
        same origin as the measurements' stamps.
    registration : Registration
        Given values, and the start of the estimated ones.
    estimate : tuple of str
        Groups of :data:`cdpr_fk.registration.GROUPS` to estimate.
    max_gap, snap_tolerance : float
        s, as :func:`cdpr_fk.registration_interpolation.interpolate_truth`.
    outlier_threshold : float
        Standard deviations (of the noise model) beyond which a reading is an outlier.
    position_only : bool
        Use the positions only (set by the calibration when the quaternions are
        zeros or a constant placeholder).

    """

    samples: TrackerSamples
    registration: Registration = field(default_factory=Registration)
    estimate: tuple = ()
    max_gap: float = 0.05
    snap_tolerance: float = 0.0
    outlier_threshold: float = 10.0
    position_only: bool = False

    @property
    def names(self) -> list[str]:
        """Estimated registration parameters, in their vector order."""
        return parameter_names(self.estimate, self.registration.marker_body)

    def prior_std(self) -> np.ndarray:
        """Prior std of each estimated parameter (units of each: m, rad, s, ppm)."""
        out = []
        for name in self.names:
            group, _, axis = name.partition('.')
            prior = REGISTRATION_PRIOR_STD[group]
            out.append(prior[axis in ('roll', 'pitch', 'yaw')] if isinstance(prior, tuple)
                       else prior)
        return np.array(out, dtype=float)


# Compiled at its first call in each process, not cached on disk: the install-time warm-up
# (cdpr_fk.warmup) compiles the per-message kernels, and an uncompiled disk-cached kernel
# here would make fk_node report a missing cache. Calibration only: ~1 s once per run.
@njit
def _pose_terms_into(angles, d, R, D, E):
    """
    Per pose (N): R (3, 3), D (3, 3) with column a = dR/d angle_a d, E the angular-velocity map.

    The compiled helpers of :mod:`cdpr_fk.rotation`, for all poses in one call
    (:func:`cdpr_fk.registration.pose_jacobian` is the same per pose).
    """
    dR = np.empty((3, 3, 3))
    for k in range(angles.shape[0]):
        rotation_into(angles[k], R[k])
        rotation_derivatives_into(angles[k], dR)
        angular_velocity_map_into(angles[k], E[k])
        for a in range(3):
            for i in range(3):
                D[k, i, a] = dR[a, i, 0] * d[0] + dR[a, i, 1] * d[1] + dR[a, i, 2] * d[2]


def pose_terms(angles: np.ndarray, target: np.ndarray):
    """Return R (N, 3, 3), d(R d)/d angles (N, 3, 3), E (N, 3, 3) of poses' angles (N, 3)."""
    n = len(angles)
    R, D, E = np.empty((n, 3, 3)), np.empty((n, 3, 3)), np.empty((n, 3, 3))
    _pose_terms_into(np.ascontiguousarray(angles, dtype=np.float64),
                     np.ascontiguousarray(target[:3], dtype=np.float64), R, D, E)
    return R, D, E


class LabTrackerResiduals:
    """
    The tracker's readings against the states through the registration (rows 3, or 6).

    Columns of theta ``first .. first + len(lab.names)`` are the registration's.
    Std per reading: ``tracker_std + tracker_std_per_m * distance from the
    tracker`` (m; the tracker is the origin of its frame) and
    ``tracker_angle_std`` (rad).
    """

    name = 'tracker'

    def __init__(self, lab: LabTracker, meas: Measurements, noise, first: int, total: int):
        self.lab, self.noise, self.first, self.total = lab, noise, first, total
        self.names = lab.names
        self.n = len(meas)
        self.dof = 3 if lab.position_only else 6
        self.rows = self.dof
        self.member_stamps, self.member_of = meas.members()
        self.weights = np.ones(len(self.member_stamps))
        geometry = parameter_names(GEOMETRY_GROUPS, lab.registration.marker_body)
        self.geometry_columns = [(j, geometry.index(n)) for j, n in enumerate(self.names)
                                 if n in geometry]
        self.clock_columns = [(j, ('clock_offset', 'clock_drift').index(n))
                              for j, n in enumerate(self.names) if n.startswith('clock')]

    def registration(self, theta) -> Registration:
        """Return the registration at the parameter vector ``theta`` (full, P,)."""
        if theta is None or not self.names:
            return self.lab.registration
        return self.lab.registration.with_vector(
            self.names, theta[self.first:self.first + len(self.names)])

    def _members(self, reg: Registration, X):
        """Residual of every member reading (K, dof), its std, validity and the truth."""
        truth = interpolate_truth(self.lab.samples, reg.truth_stamps(self.member_stamps),
                                  self.lab.max_gap, self.lab.snap_tolerance,
                                  orientation=self.dof == 6)
        R, D, E = pose_terms(X[:, 3:6], reg.target_offset)
        self._pose_terms = (R, D, E)
        y, Q = predict_tracker_frames(X[:, :3], R, reg, with_rotations=self.dof == 6)
        k = self.member_of
        valid = np.repeat(truth.valid[:, None], self.dof, axis=1)
        res = np.zeros((len(k), self.dof))
        meas_pos = np.where(truth.valid[:, None], truth.positions, 0.0)
        res[:, :3] = np.where(valid[:, :3], y[k] - meas_pos, 0.0)
        std = np.empty_like(res)
        std[:, :3] = (self.noise.tracker_std + self.noise.tracker_std_per_m
                      * np.linalg.norm(meas_pos, axis=1))[:, None]
        if self.dof == 6:
            has = truth.has_orientation
            valid[:, 3:] = has[:, None]
            if has.any():
                # log(Q_pred Q_meas^T) = -log(Q_meas Q_pred^T): d/d state = +J
                res[has, 3:] = -rotation_residuals(truth.quaternions[has], Q[k[has]])
            std[:, 3:] = self.noise.tracker_angle_std
        return truth, res, std, valid

    def evaluate(self, theta, robot, X, jacobian: bool, parameters: bool):
        """Return (r (N, dof), A (N, dof, 6+m) or None, B (N, dof, P) or None)."""
        reg = self.registration(theta)
        truth, res, std, valid = self._members(reg, X)
        w = self.weights[:, None] * valid / std**2                       # (K, dof)
        W = np.zeros((self.n, self.dof))
        np.add.at(W, self.member_of, w)
        sums = np.zeros((self.n, self.dof))
        np.add.at(sums, self.member_of, w * res)
        root = np.sqrt(W)
        self._used = int((W > 0).sum())
        with np.errstate(invalid='ignore', divide='ignore'):
            r = np.where(W > 0, sums / np.where(W > 0, root, 1.0), 0.0)  # sqrt(W) * mean
        if not jacobian:
            return r, None, None
        orientation = self.dof == 6
        R, D, E = self._pose_terms
        Rbt_T = reg.rotation.T
        A = np.zeros((self.n, self.dof, X.shape[1]))
        # d y / d pose: R_bt^T [I, dR/d angles d]; rotation rows R_bt^T E (tracker axes), the
        # same as cdpr_fk.registration.pose_jacobian
        A[:, :3, :3] = Rbt_T
        A[:, :3, 3:6] = Rbt_T @ D
        if orientation:
            A[:, 3:, 3:6] = Rbt_T @ E
        A *= root[:, :, None]
        B = None
        if parameters and self.names:
            B = np.zeros((self.n, self.dof, self.total))
            if self.geometry_columns:
                J = registration_jacobian(X[:, :3], R, reg, orientation)
                for j, g in self.geometry_columns:
                    B[:, :, self.first + j] = root * J[:, :, g]
            if self.clock_columns:
                Jc = clock_jacobian(truth, self.member_stamps, reg, orientation)   # (K, dof, 2)
                for j, c in self.clock_columns:
                    acc = np.zeros((self.n, self.dof))
                    np.add.at(acc, self.member_of, w * Jc[:, :, c])
                    with np.errstate(invalid='ignore', divide='ignore'):
                        # the measurement moves with the clock: d residual = -d truth
                        B[:, :, self.first + j] = np.where(W > 0, -acc / np.where(
                            W > 0, root, 1.0), 0.0)
        return r, A, B

    def used_rows(self) -> int:
        """Rows (samples x axes) with a reading of weight > 0 at the last evaluation."""
        return getattr(self, '_used', self.n * self.dof)

    def huber_weights(self, X, threshold: float, theta=None) -> np.ndarray:
        """
        Robust weights (K,) of the member readings at the state X (and theta).

        With z a reading's RMS normalized residual over its rows, divided by the
        factor k >= 1 by which the residuals' median exceeds the noise model's
        (:func:`cdpr_fk.registration_fit.robust_scale`: far from the solution the
        residuals are the model's error, not the tracker's noise): 1 within
        ``threshold``, threshold / z beyond, 0 for an outlier (z beyond
        ``outlier_threshold`` and the position residual beyond 0.1 mm).
        """
        reg = self.registration(theta)
        truth, res, std, valid = self._members(reg, X)
        z2 = (res / std) ** 2 * valid
        rows = np.maximum(valid.sum(axis=1), 1)
        norm = np.sqrt(z2.sum(axis=1))
        ok = valid.all(axis=1)
        # the median norm of pure noise over 3 rows is CHI3_MEDIAN (1 robust sigma per axis)
        k = max(1.0, robust_scale(norm[ok], 1e-12)) if ok.any() else 1.0
        z = norm / np.sqrt(rows) / k
        w = np.where(z <= threshold, 1.0, threshold / np.maximum(z, 1e-300))
        outlier = (z > self.lab.outlier_threshold) & (np.linalg.norm(res[:, :3], axis=1)
                                                      > OUTLIER_FLOOR_M)
        w[outlier] = 0.0
        self.outliers = int((outlier & truth.valid).sum())
        self.dropouts = int((~truth.valid).sum())
        self.scale = k
        return w


def start_registration(lab: LabTracker, stamps: np.ndarray, poses: np.ndarray):
    """
    Registration to start the joint fit from: fitted to FK poses of the nominal robot.

    ``stamps`` (N,) and ``poses`` (N, 6) (NaN rows skipped);
    :func:`cdpr_fk.registration_fit.fit_registration` (a closed-form alignment,
    a clock scan, robust least squares). Returns the Registration.
    """
    if not lab.estimate:
        return lab.registration
    ok = np.isfinite(poses).all(axis=1)
    fit = fit_registration(stamps[ok], poses[ok], lab.samples, lab.registration, lab.estimate,
                           lab.max_gap, lab.snap_tolerance,
                           use_orientation=not lab.position_only,
                           outlier_threshold=lab.outlier_threshold)
    return fit.registration


def base_frame_poses(lab: LabTracker, reg: Registration, stamps: np.ndarray,
                     estimated_poses: np.ndarray) -> np.ndarray:
    """
    P in the base frame (N, 6) from the tracker at ``stamps`` (N,) through ``reg``.

    Where the tracker has no orientation the estimated one is used (angles
    NaN are not returned: the estimate's angles fill them); NaN rows where no
    reading is within ``max_gap``.
    """
    from .registration import platform_truth
    truth = interpolate_truth(lab.samples, reg.truth_stamps(stamps), lab.max_gap,
                              lab.snap_tolerance, orientation=not lab.position_only)
    out = platform_truth(truth.positions, truth.quaternions, reg, estimated_poses,
                         truth.has_orientation)
    out[:, 3:] = np.where(np.isfinite(out[:, 3:]), out[:, 3:], estimated_poses[:, 3:])
    out[~truth.valid] = np.nan
    return out


def _fk_poses(robot, meas: Measurements) -> np.ndarray:
    """FK poses (N, 6) of the samples with ``robot`` from the encoders (NaN where none)."""
    from .calibration_report import fk_errors
    return fk_errors(robot, dataclasses.replace(meas, tracker_poses=None),
                     start_from_tracker=False).poses


def detect_position_only(nominal, meas: Measurements, lab: LabTracker, notes: list
                         ) -> LabTracker:
    """
    Return ``lab`` marked position-only when its quaternions carry no orientation.

    Zeros, or one constant quaternion while the platform turns (FK with the
    nominal robot): :func:`cdpr_fk.registration.orientation_status`.
    """
    if lab.position_only:
        return lab
    q = lab.samples.quaternions
    carried = lab.samples.carries_orientation
    constant = carried.any() and np.abs(q[carried] - q[carried][0]).max() <= 1e-12
    angles = _fk_poses(nominal, meas)[:, 3:] if constant else None
    status = orientation_status(q, angles)
    if status.position_only:
        notes.append(f'tracker: {status.reason}')
        return dataclasses.replace(lab, position_only=True)
    return lab


def _nearest_finite_rows(poses: np.ndarray, stamps: np.ndarray, notes: list) -> np.ndarray:
    """
    Return ``poses`` (N, 6), each non-finite row replaced by the nearest finite one in time.

    ``stamps`` (N,) in s. All rows non-finite: returned as they are.
    """
    bad = ~np.isfinite(poses).all(axis=1)
    if not bad.any() or bad.all():
        return poses
    good = np.flatnonzero(~bad)
    t = np.asarray(stamps, dtype=float)
    nearest = good[np.abs(t[bad][:, None] - t[good][None, :]).argmin(axis=1)]
    poses = poses.copy()
    poses[bad] = poses[nearest]
    notes.append(f'start: {int(bad.sum())} samples with neither a tracker reading nor a stable '
                 'nominal FK pose start from the nearest sample in time')
    return poses


def lab_start(nominal, meas: Measurements, lab: LabTracker, noise, notes: list, theta0):
    """
    Start of a joint fit with a lab tracker: (lab with the start registration, X, theta0).

    The registration is fitted to FK poses of the nominal robot
    (:func:`start_registration`), the states start from the tracker brought
    into the base frame through it (FK where a reading is missing), and theta0
    gains the registration's start values.
    """
    from .calibration import initial_states
    fk = _fk_poses(nominal, meas)
    reg = start_registration(lab, meas.stamps, fk)
    lab = dataclasses.replace(lab, registration=reg)
    poses = base_frame_poses(lab, reg, meas.stamps, fk)
    missing = ~np.isfinite(poses).all(axis=1)
    poses[missing] = fk[missing]
    # A tracker dropout where the nominal robot has no stable equilibrium
    # either (the gate refuses it): start from the nearest sample in time.
    poses = _nearest_finite_rows(poses, meas.stamps, notes)
    if lab.position_only:
        poses[:, 3:] = np.nan            # orientations from FK at the tracker position
    X = initial_states(nominal, dataclasses.replace(meas, tracker_poses=poses))
    return lab, X, np.concatenate([theta0, reg.vector(lab.names)])


def lab_result(problem, lab: LabTracker, theta, X, covariance, P: int) -> dict:
    """
    Return what the report says of the registration: values, std, outliers, dropouts.

    ``covariance`` (P + R, P + R) of robot and registration, ``P`` the robot parameters.
    """
    block = problem.tracker
    block.huber_weights(X, problem.noise.huber, theta)       # counts outliers and dropouts
    reg = block.registration(theta)
    std = np.sqrt(np.clip(np.diag(covariance)[P:], 0.0, None))
    return {
        'names': list(lab.names),
        'values': [float(v) for v in theta[P:]],
        'std': [float(v) for v in std],
        'base_from_tracker': reg.base_from_tracker.tolist(),
        'target_offset': reg.target_offset.tolist(),
        'clock_offset_s': reg.clock_offset, 'clock_drift_ppm': reg.clock_drift_ppm,
        'clock_reference_s': reg.clock_reference,
        'estimated': list(lab.estimate),
        'position_only': bool(lab.position_only),
        'readings': int(len(lab.samples)), 'member_stamps': int(len(block.member_stamps)),
        'outliers': int(block.outliers), 'dropouts': int(block.dropouts),
        'registration': reg,
    }


def tracker_prediction_errors(lab: LabTracker, reg: Registration, stamps, poses) -> dict:
    """
    Tracker readings predicted from poses against the readings: what a lab can check itself.

    ``poses`` (N, 6) at the encoder ``stamps`` (N,) (FK of a robot; NaN rows
    are failures); the readings are interpolated at ``reg.truth_stamps(stamps)``.
    A reading further than ``outlier_threshold`` robust std (the median error
    / 1.5382, :func:`cdpr_fk.registration_fit.robust_scale`) and 0.1 mm from
    its prediction is an outlier, counted and left out. Returns
    {'position_error_mm': mean, rms, max, 'samples', 'outliers', 'dropouts',
    'fk_failures'}.
    """
    truth = interpolate_truth(lab.samples, reg.truth_stamps(stamps), lab.max_gap,
                              lab.snap_tolerance, orientation=False)
    ok = truth.valid & np.isfinite(poses).all(axis=1)
    y = predict_tracker_frames(poses[ok, :3], platform_rotations(poses[ok, 3:6]), reg,
                               with_rotations=False)[0]
    error = np.linalg.norm(y - truth.positions[ok], axis=1)
    outlier = error > outlier_limit(robust_scale(error, 1e-9), lab.outlier_threshold,
                                    OUTLIER_FLOOR_M)
    e = 1e3 * error[~outlier]
    return {'position_error_mm': ({'mean': float(e.mean()), 'rms': float(np.sqrt(np.mean(e * e))),
                                   'max': float(e.max())} if len(e) else None),
            'samples': int(len(e)), 'outliers': int(outlier.sum()),
            'dropouts': int((~truth.valid).sum()),
            'fk_failures': int((~np.isfinite(poses).all(axis=1)).sum())}


def validate_lab(nominal, calibrated, registration: Registration, estimated: Sequence[str],
                 meas: Measurements, lab: LabTracker) -> dict:
    """
    Check a lab's way: the tracker readings of another recording predicted by FK.

    FK (:func:`cdpr_fk.calibration_report.fk_errors`' warm-started Newton,
    cold-started) with ``calibrated`` and the calibrated frame and target; the
    clock is the other recording's own, so where it was estimated it is fitted
    again there (offset and drift only). The nominal robot gets the whole
    estimated registration fitted on these data (its best case). Returns
    {'nominal': ..., 'calibrated': ..., 'clock': {...}} of
    :func:`tracker_prediction_errors`.
    """
    clock = [g for g in estimated if g.startswith('clock')]
    lab = detect_position_only(nominal, meas, lab, [])
    out = {}
    for label, robot, groups in (('nominal', nominal, tuple(estimated)),
                                 ('calibrated', calibrated, tuple(clock))):
        poses = _fk_poses(robot, meas)
        start = lab.registration if label == 'nominal' else dataclasses.replace(
            registration, clock_offset=lab.registration.clock_offset,
            clock_drift_ppm=lab.registration.clock_drift_ppm,
            clock_reference=lab.registration.clock_reference)
        reg = start_registration(dataclasses.replace(lab, registration=start, estimate=groups),
                                 meas.stamps, poses)
        out[label] = tracker_prediction_errors(lab, reg, meas.stamps, poses)
        if label == 'calibrated':
            out['clock'] = {'refitted': bool(clock), 'clock_offset_s': reg.clock_offset,
                            'clock_drift_ppm': reg.clock_drift_ppm}
    return out

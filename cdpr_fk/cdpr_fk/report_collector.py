"""
compare_node's scoring without ROS: collect estimates and ground truth, pair, register, score.

Streams (stamps in integer ns, as the messages carry them): FK poses, the
tracker's readings (position and quaternion, tracker frame, tracker clock),
load-cell tensions, published pose covariances, odometry twists with a truth
twist, and the dynamics model fk_node reports. At the end :meth:`Collector.summary`
pairs and scores them (:mod:`cdpr_fk.report` does the statistics and files):

* **pairing** (:mod:`cdpr_fk.registration_interpolation`): each FK pose is
  compared with the truth at ``tau = registration.truth_stamps(t)``,
  interpolated (linear position, slerp orientation) between tracker readings
  at most ``max_gap`` apart. Without a clock model (offset and drift zero and
  not estimated) a tracker reading within ``stamp_tolerance`` of the FK stamp
  is taken as it is: the exact-stamp pairing of recordings whose truth shares
  the encoder stamps, which gives the numbers it always gave.
* **registration** (:mod:`cdpr_fk.registration_fit`): the groups listed in
  ``estimate`` are fitted on the first half (in time) of the matched FK poses
  and the errors are reported on the second half; the others are as given.
* **truth in the base frame**: P from the reading through ``base_from_tracker``
  and ``target_offset`` (:func:`cdpr_fk.registration.platform_truth`); a
  position-only tracker (zero quaternions, or a constant placeholder) is
  scored on position only.
* **outliers**: a scored sample whose error norm exceeds
  ``outlier_threshold`` robust sigmas (median-based) and the floor
  (:data:`cdpr_fk.registration_fit.OUTLIER_FLOOR_M`, ``..._RAD``), in a run of
  at most :data:`MAX_OUTLIER_RUN` such samples (a bad tracker reading spoils
  one or two estimates; a longer run is an error of the estimate and stays),
  is left out of the error statistics and counted; the statistics with it
  are reported too.
"""
from __future__ import annotations

import bisect
from dataclasses import dataclass, field
import math

import numpy as np

from . import report
from .registration import (matrices_to_quaternions, orientation_status, platform_rotations,
                           platform_truth, Registration)
from .registration_fit import (
    fit_registration,
    OUTLIER_FLOOR_M,
    OUTLIER_FLOOR_RAD,
    outlier_limit,
    OUTLIER_THRESHOLD,
    robust_scale,
    SCALE_FLOOR,
)
from .registration_interpolation import interpolate_truth, interpolation_brackets, TrackerSamples
from .report_lab import registration_summary, tracker_summary, write_extra_figures  # noqa: F401


@dataclass
class LabSettings:
    """
    The ``registration.*``, ``max_gap`` and ``outlier_threshold`` parameters of compare_node.

    ``registration.clock_reference`` is ignored: it is always the first FK stamp.
    """

    registration: Registration = field(default_factory=Registration)
    estimate: tuple = ()
    max_gap: float = 0.05                      # s
    outlier_threshold: float = OUTLIER_THRESHOLD   # robust sigmas (0 = keep every sample)

    @property
    def clock_model(self) -> bool:
        """Tell whether the truth runs on a clock of its own (given or estimated)."""
        return (self.registration.has_clock_model
                or bool({'clock_offset', 'clock_drift'} & set(self.estimate)))


@dataclass
class _Paired:
    """The pairing of the FK poses against the tracker with one registration."""

    order: np.ndarray        # FK indices in stamp order
    t: np.ndarray            # (N,) s relative to the first FK stamp, stamp order
    truth: object            # InterpolatedTruth over t
    registration: Registration


#: A bad tracker reading spoils one or two estimates: longer runs above the limit are
#: errors of the estimate (or of something not estimated), kept in the statistics.
MAX_OUTLIER_RUN = 2


def isolated(above, rows, max_run: int = MAX_OUTLIER_RUN) -> np.ndarray:
    """
    Mask of the ``above`` entries in runs of at most ``max_run`` consecutive ``rows``.

    ``above`` and ``rows`` (N,) bool; runs are counted over the True ``rows`` in order.
    """
    idx = np.flatnonzero(rows)
    flags = np.asarray(above, dtype=bool)[idx]
    out = np.zeros(len(above), dtype=bool)
    if not flags.any():
        return out
    padded = np.concatenate([[False], flags, [False]]).astype(np.int8)
    starts = np.flatnonzero(np.diff(padded) == 1)
    ends = np.flatnonzero(np.diff(padded) == -1)
    for a, b in zip(starts, ends):
        if b - a <= max_run:
            out[idx[a:b]] = True
    return out


class Collector:
    """Pairs and stores samples (no ROS types beyond plain numbers)."""

    def __init__(self, stamp_tolerance_s: float, cable_names=None, model=None,
                 lab: LabSettings | None = None):
        tol = int(round(max(0.0, float(stamp_tolerance_s)) * 1e9))
        self.tol_ns = tol
        self.lab = lab or LabSettings()
        self.tensions = report.StampMatcher(tol)   # a = FK, b = load cells
        self.fk_stamps: list[int] = []
        self.fk_poses: list[np.ndarray] = []
        self.gt_stamps: list[int] = []
        self.gt_positions: list[np.ndarray] = []
        self.gt_quaternions: list[np.ndarray] = []
        self.tension_pairs: dict[int, tuple[dict, dict]] = {}
        self.cable_names = tuple(cable_names) if cable_names else None
        self.model = model
        self.counts = {'fk_pose': 0, 'fk_tensions': 0, 'gt_pose': 0, 'gt_tensions': 0}
        self.covariances: dict[int, np.ndarray] = {}   # FK stamp -> (6, 6) published covariance
        self.odometry: list[tuple[int, np.ndarray, np.ndarray]] = []
        self.gt_twists: list[tuple[int, np.ndarray]] = []
        self.dynamics_models: list[str] = []
        self._matched_cache = (None, 0)
        self._result = None

    # ---- input streams
    def _names(self, names) -> None:
        if self.cable_names is None and names:
            self.cable_names = tuple(names)

    def fk_pose(self, stamp_ns: int, pose: np.ndarray) -> None:
        """Store an FK pose [x, y, z, roll, pitch, yaw] (base frame)."""
        self.counts['fk_pose'] += 1
        self.fk_stamps.append(int(stamp_ns))
        self.fk_poses.append(np.array(pose, dtype=np.float64).reshape(6))

    def gt_tracker(self, stamp_ns: int, position, quaternion) -> None:
        """Store a tracker reading: position (3,) m, quaternion (4,) xyzw, tracker frame."""
        self.counts['gt_pose'] += 1
        self.gt_stamps.append(int(stamp_ns))
        self.gt_positions.append(np.array(position, dtype=np.float64).reshape(3))
        self.gt_quaternions.append(np.array(quaternion, dtype=np.float64).reshape(4))

    def gt_pose(self, stamp_ns: int, pose: np.ndarray) -> None:
        """Store a truth pose [x, y, z, roll, pitch, yaw] (NaN angles: position only)."""
        pose = np.asarray(pose, dtype=np.float64).reshape(6)
        q = np.zeros(4)
        if np.isfinite(pose[3:]).all():
            q = matrices_to_quaternions(platform_rotations(pose[3:]))[0]
        self.gt_tracker(stamp_ns, pose[:3], q)

    def _tensions(self, side: str, stamp_ns: int, names, efforts) -> None:
        self.counts[side] += 1
        self._names(names)
        add = self.tensions.add_a if side == 'fk_tensions' else self.tensions.add_b
        pair = add(stamp_ns, (stamp_ns, dict(zip(names, efforts))))
        if pair is not None:
            self.tension_pairs[pair[0][0]] = (pair[0][1], pair[1][1])

    def fk_tensions(self, stamp_ns: int, names, efforts) -> None:
        """Store fk_node's cable tensions (effort by cable name)."""
        self._tensions('fk_tensions', stamp_ns, names, efforts)

    def gt_tensions(self, stamp_ns: int, names, efforts) -> None:
        """Store load-cell tensions (effort by cable name)."""
        self._tensions('gt_tensions', stamp_ns, names, efforts)

    def fk_pose_covariance(self, stamp_ns: int, covariance: np.ndarray) -> None:
        """Store a published covariance (6, 6); it is paired with the FK pose of its stamp."""
        self.counts['fk_pose_covariance'] = self.counts.get('fk_pose_covariance', 0) + 1
        self.covariances[int(stamp_ns)] = np.asarray(covariance, dtype=float).reshape(6, 6)

    def fk_odometry(self, stamp_ns: int, pose, twist_child) -> None:
        """Store platform_odometry: pose (6,) and twist (6,) [v, w] in the platform frame."""
        self.counts['fk_odometry'] = self.counts.get('fk_odometry', 0) + 1
        self.odometry.append((int(stamp_ns), np.array(pose, dtype=np.float64).reshape(6),
                              np.array(twist_child, dtype=np.float64).reshape(6)))

    def gt_twist(self, stamp_ns: int, twist) -> None:
        """Store a truth twist (6,) [linear velocity of P, angular velocity], base frame."""
        self.counts['gt_twist'] = self.counts.get('gt_twist', 0) + 1
        self.gt_twists.append((int(stamp_ns), np.array(twist, dtype=np.float64).reshape(6)))

    def dynamics_model(self, name: str) -> None:
        """Record the ``dynamics model`` fk_node's diagnostics report."""
        if not self.dynamics_models or self.dynamics_models[-1] != name:
            self.dynamics_models.append(str(name))

    # ---- pairing
    @property
    def reference_ns(self) -> int:
        """Return the first FK stamp (ns): time origin of the pairing and the clock model."""
        return min(self.fk_stamps) if self.fk_stamps else 0

    def _tracker(self) -> TrackerSamples:
        ref = self.reference_ns
        t = (np.array(self.gt_stamps, dtype=np.int64) - ref) * 1e-9
        return TrackerSamples.from_readings(t, np.array(self.gt_positions).reshape(-1, 3),
                                            np.array(self.gt_quaternions).reshape(-1, 4))

    @property
    def snap_tolerance(self) -> float:
        """s: exact-stamp pairing within stamp_tolerance, unless the truth has its own clock."""
        return 0.0 if self.lab.clock_model else self.tol_ns * 1e-9

    def _pair(self, registration: Registration, tracker: TrackerSamples) -> _Paired:
        stamps = np.array(self.fk_stamps, dtype=np.int64)
        order = np.argsort(stamps, kind='stable')
        t = (stamps[order] - self.reference_ns) * 1e-9
        truth = interpolate_truth(tracker, registration.truth_stamps(t), self.lab.max_gap,
                                  self.snap_tolerance)
        return _Paired(order, t, truth, registration)

    @property
    def samples_matched(self) -> int:
        """FK poses that have a truth (with the given registration; stamps only)."""
        key = (len(self.fk_stamps), len(self.gt_stamps))
        if self._matched_cache[0] != key:
            n = 0
            if key[0] and key[1]:
                ref = self.reference_ns
                tt = np.unique((np.array(self.gt_stamps, dtype=np.int64) - ref) * 1e-9)
                t = (np.array(self.fk_stamps, dtype=np.int64) - ref) * 1e-9
                valid = interpolation_brackets(tt, self._given_registration().truth_stamps(t),
                                               self.lab.max_gap, self.snap_tolerance)[3]
                n = int(valid.sum())
            self._matched_cache = (key, n)
        return self._matched_cache[1]

    def _given_registration(self) -> Registration:
        r = self.lab.registration
        return Registration(r.base_from_tracker, r.target_offset, r.clock_offset,
                            r.clock_drift_ppm, 0.0)

    def _unmatched_ground_truth(self, paired: _Paired, tracker: TrackerSamples) -> int:
        """Truth readings no pair used (see docs/lab_recordings.md)."""
        tr = paired.truth
        used = np.zeros(len(tracker), dtype=bool)
        used[tr.lower[tr.valid]] = True
        used[tr.upper[tr.valid]] = True
        if self.lab.clock_model:
            # a tracker at its own rate: readings between two matched estimates are matched
            tau = paired.registration.truth_stamps(paired.t[tr.valid])
            k = np.searchsorted(tau, tracker.stamps)
            used |= (k > 0) & (k < len(tau))
        return int((~used).sum()) + sum(tracker.dropped.values())

    # ---- scoring
    def result(self) -> dict:
        """Pair, fit (if asked), convert and split; cached until new messages arrive."""
        key = (len(self.fk_stamps), len(self.gt_stamps), len(self.odometry), len(self.gt_twists))
        if self._result is not None and self._result['key'] == key:
            return self._result
        tracker = self._tracker()
        given = self._given_registration()
        paired = self._pair(given, tracker)
        est_sorted = np.array(self.fk_poses).reshape(-1, 6)[paired.order]
        valid = paired.truth.valid
        status = orientation_status(np.array(self.gt_quaternions).reshape(-1, 4),
                                    est_sorted[valid, 3:] if valid.any() else None)
        fit, fit_rows, error = None, np.zeros(len(valid), dtype=bool), None
        if self.lab.estimate and valid.sum() >= 2:
            matched = np.flatnonzero(valid)
            fit_rows[matched[:len(matched) // 2]] = True
            try:
                fit = fit_registration(paired.t[fit_rows], est_sorted[fit_rows], tracker, given,
                                       self.lab.estimate, self.lab.max_gap, self.snap_tolerance,
                                       use_orientation=not status.position_only,
                                       outlier_threshold=self.lab.outlier_threshold)
                paired = self._pair(fit.registration, tracker)
            except ValueError as exc:
                error = str(exc)
        elif self.lab.estimate:
            error = f'{int(valid.sum())} matched samples: nothing to fit the registration on'
        split = paired.t[fit_rows].max() if fit_rows.any() else -math.inf
        scored = paired.truth.valid & (paired.t > split)
        self._result = {'key': key, 'tracker': tracker, 'paired': paired, 'status': status,
                        'fit': fit, 'fit_error': error, 'fit_rows': fit_rows, 'scored': scored,
                        'split': split, 'estimates': est_sorted}
        self._result.update(self._truth_and_outliers(self._result))
        return self._result

    def _truth_and_outliers(self, res) -> dict:
        paired, scored = res['paired'], res['scored']
        tr = paired.truth
        has = tr.has_orientation.copy()
        if res['status'].position_only:
            has[:] = False
        truth = platform_truth(tr.positions, tr.quaternions, paired.registration,
                               res['estimates'], has)
        est = res['estimates']
        pos_err = np.linalg.norm(est[:, :3] - truth[:, :3], axis=1)
        out = np.zeros(len(est), dtype=bool)
        limits = {'position_mm': None, 'orientation_deg': None}
        threshold = self.lab.outlier_threshold
        if scored.any():
            sp = robust_scale(pos_err[scored], SCALE_FLOOR[0])
            lim = outlier_limit(sp, threshold, OUTLIER_FLOOR_M)
            out |= scored & (pos_err > lim)
            limits['position_mm'] = lim * 1e3 if math.isfinite(lim) else None
            rot = scored & has
            if rot.any():
                from .uncertainty import rotation_error_vector
                ang = np.full(len(est), np.nan)
                ang[rot] = np.linalg.norm(rotation_error_vector(est[rot, 3:], truth[rot, 3:]),
                                          axis=1)
                sr = robust_scale(ang[rot], SCALE_FLOOR[1])
                lim_r = outlier_limit(sr, threshold, OUTLIER_FLOOR_RAD)
                out |= rot & (ang > lim_r)
                limits['orientation_deg'] = math.degrees(lim_r) if math.isfinite(lim_r) \
                    else None
        return {'truth': truth, 'outliers': isolated(out, scored), 'outlier_limits': limits,
                'above_limit': out}

    def _samples(self, rows) -> report.Samples:
        res = self.result()
        rows = np.flatnonzero(rows)
        names = self.cable_names or ()
        stamps_ns = np.array(self.fk_stamps, dtype=np.int64)[res['paired'].order][rows]
        est, tru = res['estimates'][rows], res['truth'][rows]
        n, m = len(rows), len(names)
        est_t, tru_t = np.full((n, m), np.nan), np.full((n, m), np.nan)
        keys = sorted(self.tension_pairs)
        for i, stamp in enumerate(stamps_ns):
            k = self._find(keys, int(stamp))
            if k is not None:
                fk_t, gt_t = self.tension_pairs[k]
                est_t[i] = [fk_t.get(c, np.nan) for c in names]
                tru_t[i] = [gt_t.get(c, np.nan) for c in names]
        est_l = tru_l = None
        if self.model is not None and n:
            est_l = np.array([self.model.elongated_lengths(p) for p in est])
            tru_l = np.full((n, m), np.nan)
            full = np.isfinite(tru).all(axis=1)
            if full.any():
                tru_l[full] = [self.model.elongated_lengths(p) for p in tru[full]]
        return report.Samples(stamps=stamps_ns * 1e-9, est_poses=est, true_poses=tru,
                              cable_names=names, est_tensions=est_t, true_tensions=tru_t,
                              est_lengths=est_l, true_lengths=tru_l)

    def samples(self) -> report.Samples:
        """Return the scored samples without outliers (those the error statistics are over)."""
        res = self.result()
        return self._samples(res['scored'] & ~res['outliers'])

    def _find(self, keys, stamp):
        i = bisect.bisect_left(keys, stamp - self.tol_ns)
        best = None
        while i < len(keys) and keys[i] <= stamp + self.tol_ns:
            if best is None or abs(keys[i] - stamp) < abs(best - stamp):
                best = keys[i]
            i += 1
        return best

    # ---- covariance (platform_pose_with_covariance): NEES against the ground truth
    def covariance_samples(self):
        """
        (stamps s (K,), estimates (K, 6), truths (K, 6), covariances (K, 6, 6)) of the pairs.

        Only the scored samples whose FK stamp has a published covariance. With a
        position-only truth the truth angles are the estimate's (no orientation error).
        """
        s = self.samples()
        keys = sorted(self.covariances)
        rows, covs = [], []
        for i, stamp in enumerate(np.round(s.stamps * 1e9).astype(np.int64)):
            k = self._find(keys, int(stamp)) if keys else None
            if k is not None:
                rows.append(i)
                covs.append(self.covariances[k])
        tru = s.true_poses[rows].copy()
        est = s.est_poses[rows]
        no_angles = ~np.isfinite(tru[:, 3:]).all(axis=1)
        tru[no_angles, 3:] = est[no_angles, 3:]
        return (s.stamps[rows], est.reshape(-1, 6), tru.reshape(-1, 6),
                np.array(covs).reshape(-1, 6, 6))

    def covariance_summary(self) -> dict | None:
        """NEES and sigma-ellipsoid scores (cdpr_fk.uncertainty), None without covariances."""
        if not self.covariances:
            return None
        from cdpr_fk.uncertainty import covariance_summary
        _, est, tru, covs = self.covariance_samples()
        out = covariance_summary(est, tru, covs)
        out['covariances_received'] = len(self.covariances)
        if self.result()['status'].position_only:
            out['nees_6dof'] = None
            out['note'] = 'position-only tracker: position NEES only'
        return out

    def write_covariance_figure(self, report_dir):
        """Write covariance_nees.png if covariances arrived; its file name or None."""
        if not self.covariances:
            return None
        stamps, est, tru, covs = self.covariance_samples()
        p = report.write_covariance_figure(report_dir, stamps, est, tru, covs)
        return None if p is None else p.name

    # ---- twist (platform_odometry against /laser_tracker/twist)
    def twist_samples(self):
        """
        (stamps s, estimated (K, 6), true (K, 6)) twists [v of P, w], base frame, scored range.

        The odometry's twist is in the platform frame (nav_msgs/Odometry child frame):
        turned into the base frame by its own pose. The truth twist is interpolated
        linearly to the odometry stamps on the truth clock (the fitted one).
        """
        empty = (np.zeros(0), np.zeros((0, 6)), np.zeros((0, 6)))
        if not self.odometry or not self.gt_twists:
            return empty
        res = self.result()
        ref = self.reference_ns if self.fk_stamps else min(s for s, _, _ in self.odometry)
        odo = sorted(self.odometry, key=lambda r: r[0])
        t = (np.array([r[0] for r in odo], dtype=np.int64) - ref) * 1e-9
        truth = sorted(self.gt_twists, key=lambda r: r[0])
        tt = (np.array([r[0] for r in truth], dtype=np.int64) - ref) * 1e-9
        tw = np.array([r[1] for r in truth])
        tt, first = np.unique(tt, return_index=True)
        tw = tw[first]
        reg = res['paired'].registration if self.fk_stamps else self._given_registration()
        lower, upper, u, valid, _ = interpolation_brackets(
            tt, reg.truth_stamps(t), self.lab.max_gap, self.snap_tolerance)
        valid &= np.isfinite(tw[lower]).all(axis=1) & np.isfinite(tw[upper]).all(axis=1)
        keep = valid & (t > res['split'])
        if not keep.any():
            return empty
        poses = np.array([r[1] for r in odo])[keep]
        child = np.array([r[2] for r in odo])[keep]
        R = platform_rotations(poses[:, 3:])
        est = np.concatenate([R @ child[:, :3, None], R @ child[:, 3:, None]], axis=1)[..., 0]
        uu = u[keep, None]
        true = (1.0 - uu) * tw[lower[keep]] + uu * tw[upper[keep]]
        return (t[keep] + ref * 1e-9, est, true)

    def twist_summary(self) -> dict | None:
        """twist_error of summary.json; None without odometry or truth twist."""
        t, est, true = self.twist_samples()
        if len(t) == 0:
            if self.odometry and self.gt_twists:
                return {'samples': 0, 'linear_mm_s': None, 'angular_rad_s': None}
            return None
        d = est - true
        return {'samples': int(len(t)),
                'linear_mm_s': report.summary_stat(np.linalg.norm(d[:, :3], axis=1) * 1e3,
                                                   rms=True),
                'angular_rad_s': report.summary_stat(np.linalg.norm(d[:, 3:], axis=1),
                                                     rms=True),
                'frame': 'base frame: linear velocity of P (mm/s), angular velocity (rad/s); '
                         'odometry twist turned from the platform frame by its own pose',
                'odometry_received': len(self.odometry), 'truth_received': len(self.gt_twists)}

    # ---- summary.json
    def summary(self, extra: dict | None = None) -> dict:
        """Compute summary.json (INTERFACE keys first, then the lab and other sections)."""
        res = self.result()
        s = self.samples()
        paired = res['paired']
        matched = paired.truth.valid
        scored = res['scored']
        pos_all = np.linalg.norm(res['estimates'][:, :3] - res['truth'][:, :3], axis=1)
        info = {
            'unmatched_fk_tensions': self.tensions.unmatched_a,
            'unmatched_ground_truth_tensions': self.tensions.unmatched_b,
            'messages_received': dict(self.counts),
            'stamp_tolerance_s': self.tol_ns * 1e-9,
            'samples_matched': int(matched.sum()),
            'tracker': tracker_summary(self, res),
            'registration': registration_summary(self, res),
            'outliers': {
                'count': int(res['outliers'].sum()),
                'position_limit_mm': res['outlier_limits']['position_mm'],
                'orientation_limit_deg': res['outlier_limits']['orientation_deg'],
                'rule': (f'error norm above {self.lab.outlier_threshold:g} robust sigmas '
                         '(median |e| / 1.5382) and above 0.1 mm / 0.029 deg, in a run of at '
                         f'most {MAX_OUTLIER_RUN} samples: left out of the errors above, '
                         'counted here'),
                'above_limit_in_longer_runs': int((res['above_limit'] & ~res['outliers']).sum()),
            },
            'position_error_all_samples_mm': report.summary_stat(pos_all[scored] * 1e3,
                                                                 rms=True),
            'twist_error': self.twist_summary(),
            'dynamics_model': self.dynamics_models[-1] if self.dynamics_models else None,
        }
        if len(self.dynamics_models) > 1:
            info['dynamics_models_seen'] = list(self.dynamics_models)
        info['covariance'] = self.covariance_summary()
        if extra:
            info.update(extra)
        return report.compute_summary(
            s, unmatched_fk=int(len(self.fk_stamps) - matched.sum()),
            unmatched_ground_truth=self._unmatched_ground_truth(paired, res['tracker']),
            load_cells_seen=self.counts['gt_tensions'] > 0, extra=info)

"""
Estimate a tracker's registration from estimates and tracker readings: robust least squares.

Given platform poses at their stamps (the estimates, e.g. fk_node's output)
and a tracker's readings (:class:`~cdpr_fk.registration_interpolation.TrackerSamples`),
:func:`fit_registration` estimates any of ``base_from_tracker``,
``target_offset``, ``clock_offset``, ``clock_drift``
(:class:`~cdpr_fk.registration.Registration`) and keeps the others as given.

Residuals per matched estimate k: ``y(tau_k) - predict(s_k)`` (3, m) and, with a
6-DOF tracker, ``log(Q(tau_k) Q_pred^T)`` (3, rad), the truth interpolated to
``tau_k = truth_stamps(t_k)``; each block divided by its robust scale
(``median |r| / 1.5382``, the median of a 3-D unit Gaussian's norm, re-estimated
every iteration). Loss: Huber on the normalised norm of each block with the
threshold :data:`HUBER_THRESHOLD` (3 robust sigmas); a block above
``outlier_threshold`` robust sigmas (default :data:`OUTLIER_THRESHOLD` = 10) and
above the floors :data:`OUTLIER_FLOOR_M` / :data:`OUTLIER_FLOOR_RAD` is an
outlier: weight 0, counted. Levenberg-Marquardt on the analytic Jacobians
(:func:`cdpr_fk.registration.registration_jacobian`,
:func:`cdpr_fk.registration_interpolation.clock_jacobian`), columns scaled to
unit norm. The covariance is ``(J^T W J)^-1`` of the normalised residuals scaled
by their chi-square per degree of freedom (``sum w r^2 / (n - P)``); the
standard deviations are its diagonal. Estimation errors of the poses that are
correlated in time (model error, slow drifts) make these standard deviations
optimistic: they are the spread from the residuals' size, not a bound.

Start values: the given registration; with ``base_from_tracker`` estimated, a
closed-form rigid alignment (Kabsch) of the tracker points to the predicted
target points first; with ``clock_offset`` estimated, a scan of offsets within
+-:data:`CLOCK_SCAN_S` around the given one (so the given offset need only be
within a quarter second).
"""
from __future__ import annotations

from dataclasses import dataclass, field
import math
from typing import Sequence

import numpy as np

from .registration import (GROUPS, matrices_to_angles, parameter_names, platform_rotations,
                           predict_tracker_frames, Registration, registration_jacobian,
                           RegistrationError, rotation_residuals)
from .registration_interpolation import clock_jacobian, interpolate_truth, TrackerSamples

HUBER_THRESHOLD = 3.0      # robust sigmas of a residual block's norm
OUTLIER_THRESHOLD = 10.0   # robust sigmas: above (and above the floor) = outlier, rejected
OUTLIER_FLOOR_M = 1e-4     # m: a position residual below this is never an outlier
OUTLIER_FLOOR_RAD = 5e-4   # rad (0.029 deg): the same for a rotation residual
#: Median of the norm of a 3-D standard Gaussian vector (sqrt of chi2(3)'s median 2.366).
CHI3_MEDIAN = 1.5382
CLOCK_SCAN_S = 0.25        # s, half-width of the initial clock-offset scan
CLOCK_SCAN_STEP_S = 0.002  # s
SCAN_SAMPLES = 1000        # estimates (evenly spread) the scan evaluates
SCALE_FLOOR = (1e-9, 1e-9)  # m, rad: robust scales never below (noise-free data)


@dataclass
class RegistrationFit:
    """
    Result of :func:`fit_registration`.

    ``names`` are the estimated parameters (:func:`cdpr_fk.registration.parameter_names`
    order), ``covariance`` (P, P) and ``std`` (P,) in their units (m, rad, s, ppm);
    ``std`` entries are NaN for a parameter the data cannot identify (listed in
    ``unidentifiable``). ``samples`` matched estimates used (``matched`` (N,) over the
    input), ``outliers`` of them rejected (``outlier_mask`` over the matched ones),
    ``scale`` the robust residual scales (position m, rotation rad or None),
    ``chi2_per_dof`` of the normalised inlier residuals.
    """

    registration: Registration
    names: list
    covariance: np.ndarray
    std: np.ndarray
    samples: int
    outliers: int
    outlier_mask: np.ndarray
    scale: tuple
    chi2_per_dof: float
    iterations: int
    converged: bool
    orientation_used: bool
    matched: np.ndarray = None
    unidentifiable: list = field(default_factory=list)
    message: str = ''

    def std_of(self, name: str) -> float | None:
        """Return the standard deviation of one estimated parameter (None if not estimated)."""
        return float(self.std[self.names.index(name)]) if name in self.names else None


def robust_scale(norms, floor: float) -> float:
    """Per-axis sigma of 3-D residuals from the median of their norms (N,), at least ``floor``."""
    v = np.asarray(norms, dtype=np.float64)
    v = v[np.isfinite(v)]
    if v.size == 0:
        return floor
    return max(float(np.median(v)) / CHI3_MEDIAN, floor)


def outlier_limit(scale: float, threshold: float, floor: float) -> float:
    """Residual norm above which a sample is an outlier: max(threshold * scale, floor)."""
    return max(threshold * scale, floor) if threshold > 0 else math.inf


def huber_weights(z, threshold: float) -> np.ndarray:
    """IRLS weights of the Huber loss for normalised residual norms z (N,)."""
    z = np.asarray(z, dtype=np.float64)
    return np.where(z <= threshold, 1.0, threshold / np.maximum(z, 1e-300))


def _huber_cost(z, threshold: float) -> float:
    z = np.abs(z)
    return float(np.sum(np.where(z <= threshold, 0.5 * z * z, threshold * (z - 0.5 * threshold))))


def kabsch(tracker_points, base_points) -> tuple[np.ndarray, np.ndarray]:
    """
    Rigid (R, t) minimising sum |R y + t - b|^2 (R proper), points (N, 3); None if degenerate.

    Degenerate: fewer than 3 points or all on a line.
    """
    y = np.asarray(tracker_points, dtype=np.float64)
    b = np.asarray(base_points, dtype=np.float64)
    if len(y) < 3:
        return None
    cy, cb = y.mean(axis=0), b.mean(axis=0)
    H = (y - cy).T @ (b - cb)
    U, S, Vt = np.linalg.svd(H)
    if S[1] <= 1e-9 * max(S[0], 1e-300):
        return None
    D = np.diag([1.0, 1.0, np.sign(np.linalg.det(Vt.T @ U.T)) or 1.0])
    R = Vt.T @ D @ U.T
    return R, cb - R @ cy


class _Problem:
    """The residuals of a fixed set of estimates against a tracker, for one registration."""

    def __init__(self, stamps, poses, tracker: TrackerSamples, names, max_gap, snap_tolerance,
                 use_orientation, rotations=None):
        self.t = np.asarray(stamps, dtype=np.float64).reshape(-1)
        s = np.asarray(poses, dtype=np.float64).reshape(-1, 6)
        self.p = s[:, :3]
        self.R = platform_rotations(s[:, 3:]) if rotations is None else rotations
        self.tracker = tracker
        self.names = list(names)
        self.max_gap, self.snap = max_gap, snap_tolerance
        self.use_orientation = use_orientation
        self.geometry_columns = [i for i, n in enumerate(self.names) if '.' in n]
        self.clock_columns = [i for i, n in enumerate(self.names) if '.' not in n]

    def subset(self, index) -> '_Problem':
        """Return the same problem on the estimates ``index``."""
        s = np.zeros((len(self.t), 6))
        s[:, :3] = self.p
        return _Problem(self.t[index], s[index], self.tracker, self.names, self.max_gap,
                        self.snap, self.use_orientation, self.R[index])

    def evaluate(self, reg: Registration, jacobian: bool = True, positions_only: bool = False):
        """
        Return valid (N,), residuals r_pos (N, 3), r_rot (N, 3) or None, J (N, k, P).

        ``positions_only``: no rotation residuals (r_rot None), whatever the tracker.
        """
        rotations = self.use_orientation and not positions_only
        truth = interpolate_truth(self.tracker, reg.truth_stamps(self.t), self.max_gap,
                                  self.snap, orientation=rotations)
        valid = truth.valid
        y, Q = predict_tracker_frames(self.p, self.R, reg, rotations)
        r_pos = truth.positions - y
        r_rot = None
        if rotations:
            valid = valid & truth.has_orientation
            r_rot = np.full((len(self.t), 3), np.nan)
            if valid.any():
                r_rot[valid] = rotation_residuals(truth.quaternions[valid], Q[valid])
        if not jacobian:
            return valid, r_pos, r_rot, None
        k = 6 if self.use_orientation else 3
        J = np.zeros((len(self.t), k, len(self.names)))
        if self.geometry_columns:
            G = registration_jacobian(self.p, self.R, reg, self.use_orientation)
            all_geo = parameter_names(('base_from_tracker', 'target_offset'), reg.marker_body)
            for i in self.geometry_columns:
                J[:, :, i] = -G[:, :, all_geo.index(self.names[i])]
        if self.clock_columns:
            C = clock_jacobian(truth, self.t, reg, self.use_orientation)
            for i in self.clock_columns:
                J[:, :, i] = C[:, :, 0 if self.names[i] == 'clock_offset' else 1]
        return valid, r_pos, r_rot, J


def _blocks(valid, r_pos, r_rot, scales, huber, outlier_threshold):
    """Normalised block norms, IRLS weights (0 for outliers) and the outlier mask."""
    zp = np.linalg.norm(r_pos, axis=1) / scales[0]
    limit_p = outlier_limit(scales[0], outlier_threshold, OUTLIER_FLOOR_M) / scales[0]
    out = valid & (zp > limit_p)
    wp = huber_weights(zp, huber)
    zr = wr = None
    if r_rot is not None:
        zr = np.linalg.norm(r_rot, axis=1) / scales[1]
        limit_r = outlier_limit(scales[1], outlier_threshold, OUTLIER_FLOOR_RAD) / scales[1]
        out |= valid & (zr > limit_r)
        wr = huber_weights(zr, huber)
    keep = valid & ~out
    return zp, zr, np.where(keep, wp, 0.0), None if wr is None else np.where(keep, wr, 0.0), out


def _scales(valid, r_pos, r_rot):
    sp = robust_scale(np.linalg.norm(r_pos[valid], axis=1), SCALE_FLOOR[0])
    sr = None if r_rot is None else robust_scale(np.linalg.norm(r_rot[valid], axis=1),
                                                 SCALE_FLOOR[1])
    return sp, sr


def _normal_equations(valid, r_pos, r_rot, J, scales, wp, wr):
    """H (P, P), g (P,) of the weighted normalised residuals (inliers), chi-square, count."""
    P = J.shape[2]
    H, g, chi2, count = np.zeros((P, P)), np.zeros(P), 0.0, 0
    blocks = [(slice(0, 3), r_pos, wp, scales[0])]
    if r_rot is not None:
        blocks.append((slice(3, 6), r_rot, wr, scales[1]))
    for rows, r, w, scale in blocks:
        sel = valid & (w > 0)
        sw = np.sqrt(w[sel])[:, None] / scale
        Jw = (J[sel, rows, :] * sw[:, :, None]).reshape(-1, P)
        ew = (r[sel] * sw).reshape(-1)
        H += Jw.T @ Jw
        g += Jw.T @ ew
        chi2 += float(ew @ ew)
        count += ew.size
    return H, g, chi2, count


def _robust_cost(valid, r_pos, r_rot, scales, huber, mask):
    zp = np.linalg.norm(r_pos[mask], axis=1) / scales[0]
    c = _huber_cost(zp, huber)
    if r_rot is not None:
        c += _huber_cost(np.linalg.norm(r_rot[mask], axis=1) / scales[1], huber)
    return c


def _initial_alignment(problem: _Problem, reg: Registration, estimate) -> Registration:
    """Kabsch for base_from_tracker, then a scan of the clock offset (when estimated)."""
    def aligned(r):
        if 'base_from_tracker' not in estimate:
            return r
        truth = interpolate_truth(problem.tracker, r.truth_stamps(problem.t), problem.max_gap,
                                  problem.snap, orientation=False)
        v = truth.valid
        fit = kabsch(truth.positions[v], problem.p[v] + problem.R[v] @ r.target_offset[:3])
        if fit is None:
            return r
        R, t = fit
        g = np.concatenate([t, matrices_to_angles(R[None])[0]])
        return Registration(g, r.target_offset, r.clock_offset, r.clock_drift_ppm,
                            r.clock_reference)

    def median_residual(r):
        valid, r_pos, _, _ = problem.evaluate(r, jacobian=False, positions_only=True)
        if valid.sum() < max(10, 0.5 * len(problem.t)):
            return math.inf
        return float(np.median(np.linalg.norm(r_pos[valid], axis=1)))

    reg = aligned(reg)
    if 'clock_offset' in estimate:
        # the scan needs the shape of the motion, not every sample
        step = max(1, len(problem.t) // SCAN_SAMPLES)
        problem = problem.subset(slice(None, None, step))
        offsets = reg.clock_offset + np.arange(-CLOCK_SCAN_S, CLOCK_SCAN_S + 1e-12,
                                               CLOCK_SCAN_STEP_S)
        trials = [aligned(reg.with_vector(['clock_offset'], [o])) for o in offsets]
        costs = [median_residual(r) for r in trials]
        best = int(np.argmin(costs))
        if math.isfinite(costs[best]) and costs[best] < median_residual(reg):
            reg = trials[best]
    return reg


def fit_registration(stamps, poses, tracker: TrackerSamples, initial: Registration,
                     estimate: Sequence[str] = (), max_gap: float = 0.05,
                     snap_tolerance: float = 0.0, use_orientation: bool | None = None,
                     huber: float = HUBER_THRESHOLD, outlier_threshold: float = OUTLIER_THRESHOLD,
                     max_iterations: int = 100) -> RegistrationFit:
    """
    Estimate the registration groups ``estimate`` (of :data:`cdpr_fk.registration.GROUPS`).

    Parameters
    ----------
    stamps : array (N,)
        Estimate stamps, s (the estimates' clock; relative to a nearby reference).
    poses : array (N, 6)
        Platform pose estimates [x, y, z, roll, pitch, yaw], base frame.
    tracker : TrackerSamples
        Readings on the tracker clock, same time base as ``stamps``.
    initial : Registration
        Given values (kept for the groups not estimated; start values of the others).
    estimate : sequence of str
        Groups to estimate; empty: evaluate the residuals of ``initial`` only.
    max_gap, snap_tolerance : float
        s, as :func:`cdpr_fk.registration_interpolation.interpolate_truth`.
    use_orientation : bool or None
        Fit the rotation residuals too; None: where the readings carry orientations.
    huber, outlier_threshold : float
        Robust sigmas (module docstring).
    max_iterations : int
        Levenberg-Marquardt iterations at most.

    Raises
    ------
    RegistrationError
        An unknown group, or too few matched samples for the parameters.

    """
    estimate = list(dict.fromkeys(estimate))
    unknown = [g for g in estimate if g not in GROUPS]
    if unknown:
        raise RegistrationError(f'registration.estimate: unknown {unknown} '
                                f'(known: {", ".join(GROUPS)})')
    names = parameter_names(estimate, initial.marker_body)
    if use_orientation is None:
        probe = interpolate_truth(tracker, initial.truth_stamps(stamps), max_gap, snap_tolerance)
        use_orientation = bool(probe.has_orientation.any())
    problem = _Problem(stamps, poses, tracker, names, max_gap, snap_tolerance, use_orientation)
    reg = _initial_alignment(problem, initial, estimate) if names else initial
    valid, r_pos, r_rot, J = problem.evaluate(reg)
    n_res_per = 6 if use_orientation else 3
    if names and valid.sum() * n_res_per <= len(names):
        raise RegistrationError(f'registration: {int(valid.sum())} matched samples cannot '
                                f'estimate {len(names)} parameters ({", ".join(estimate)})')
    lam, iterations, converged = 1e-3, 0, not names
    scales = _scales(valid, r_pos, r_rot) if valid.any() else SCALE_FLOOR
    for iterations in range(1, max_iterations + 1):
        if not names:
            break
        scales = _scales(valid, r_pos, r_rot)
        _, _, wp, wr, _ = _blocks(valid, r_pos, r_rot, scales, huber, outlier_threshold)
        H, g, _, _ = _normal_equations(valid, r_pos, r_rot, J, scales, wp, wr)
        col = np.sqrt(np.maximum(np.diag(H), 1e-300))
        Hs = H / np.outer(col, col)
        keep = valid & ((wp > 0) | (wr > 0 if wr is not None else False))
        cost = _robust_cost(valid, r_pos, r_rot, scales, huber, keep)
        accepted = False
        for _ in range(30):
            step = -np.linalg.solve(Hs + lam * np.eye(len(names)), g / col) / col
            trial = reg.with_vector(names, reg.vector(names) + step)
            v2, rp2, rr2, _ = problem.evaluate(trial, jacobian=False)
            both = keep & v2
            if both.sum() >= 0.5 * keep.sum() and _robust_cost(
                    v2, rp2, rr2, scales, huber, both) <= _robust_cost(
                    valid, r_pos, r_rot, scales, huber, both):
                accepted = True
                break
            lam *= 10.0
        if not accepted:
            converged = True        # no decrease along any damped step: at the minimum
            break
        small = np.all(np.abs(step * col) < 1e-8)
        reg, lam = trial, max(lam / 10.0, 1e-9)
        valid, r_pos, r_rot, J = problem.evaluate(reg)
        if small or abs(cost) < 1e-30:
            converged = True
            break
    return _result(problem, reg, names, valid, r_pos, r_rot, J, huber, outlier_threshold,
                   iterations, converged, use_orientation)


def _result(problem, reg, names, valid, r_pos, r_rot, J, huber, outlier_threshold, iterations,
            converged, use_orientation) -> RegistrationFit:
    scales = _scales(valid, r_pos, r_rot) if valid.any() else SCALE_FLOOR
    _, _, wp, wr, out = _blocks(valid, r_pos, r_rot, scales, huber, outlier_threshold)
    H, _, chi2, count = _normal_equations(valid, r_pos, r_rot, J, scales, wp, wr)
    P = len(names)
    dof = max(count - P, 1)
    chi2_dof = chi2 / dof if count else math.nan
    cov = np.full((P, P), np.nan)
    unidentifiable = []
    if P:
        col = np.sqrt(np.maximum(np.diag(H), 1e-300))
        Hs = H / np.outer(col, col)
        w, V = np.linalg.eigh(Hs)
        ok = w > 1e-10 * max(w[-1], 1e-300)
        inv = (V[:, ok] / w[ok]) @ V[:, ok].T
        cov = inv / np.outer(col, col) * chi2_dof
        weak = np.abs(V[:, ~ok]).max(axis=1) > 0.1 if (~ok).any() else np.zeros(P, bool)
        unidentifiable = [names[i] for i in np.flatnonzero(weak)]
        for i in np.flatnonzero(weak):
            cov[i, :] = cov[:, i] = np.nan
    std = np.sqrt(np.clip(np.diag(cov), 0.0, None)) if P else np.zeros(0)
    matched = np.flatnonzero(valid)
    message = ('' if not unidentifiable else
               'not identifiable from these data: ' + ', '.join(unidentifiable))
    return RegistrationFit(
        registration=reg, names=names, covariance=cov, std=std, samples=int(valid.sum()),
        outliers=int(out.sum()), outlier_mask=out[matched], scale=scales,
        chi2_per_dof=float(chi2_dof), iterations=iterations, converged=bool(converged),
        orientation_used=bool(use_orientation), matched=valid.copy(),
        unidentifiable=unidentifiable, message=message)

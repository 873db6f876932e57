"""
Scoring published covariances against ground truth: pose errors, NEES, ellipsoids.

The errors are in the coordinates of the pose covariance of
:mod:`cdpr_fk.uncertainty` (x, y, z in m; rotations about the fixed base
X, Y, Z axes in rad, the rotation vector of R_est R_true^T); what
compare_node writes under ``covariance`` in summary.json is
:func:`covariance_summary`.
"""
from __future__ import annotations

import numpy as np


def rotation_error_vector(est_rpy, true_rpy) -> np.ndarray:
    """
    Return the rotation vectors (N, 3) of R_est R_true^T (fixed base axes), rad.

    The orientation error in the coordinates of the pose covariance.
    """
    from scipy.spatial.transform import Rotation
    est = Rotation.from_euler('xyz', np.atleast_2d(est_rpy))     # extrinsic xyz = Rz Ry Rx
    true = Rotation.from_euler('xyz', np.atleast_2d(true_rpy))
    return (est * true.inv()).as_rotvec()


def pose_errors(est_poses, true_poses) -> np.ndarray:
    """Return errors (N, 6) [dx, dy, dz, rot X, rot Y, rot Z] (m, rad), estimate vs truth."""
    est = np.atleast_2d(np.asarray(est_poses, dtype=float))
    true = np.atleast_2d(np.asarray(true_poses, dtype=float))
    out = np.empty((est.shape[0], 6))
    out[:, :3] = est[:, :3] - true[:, :3]
    out[:, 3:] = rotation_error_vector(est[:, 3:], true[:, 3:]) if len(est) else 0.0
    return out


#: Probability that a chi-square(3) variable is below 1, 4, 9 (1, 2, 3 sigma ellipsoids).
CHI2_3_INSIDE = {1: 0.198748, 2: 0.738536, 3: 0.970709}


def nees_scores(errors, covariances, rank_tolerance: float = 1e-9,
                confidence: float = 0.95, out_of_range_ratio: float = 0.1) -> dict:
    """
    Score covariances against observed errors: NEES and ellipsoid fractions.

    Parameters
    ----------
    errors : array (N, 6)
        [dx, dy, dz, rot X, rot Y, rot Z] (m, rad), e.g. :func:`pose_errors`.
    covariances : array (N, 6, 6)
        The published covariances in the same coordinates.
    rank_tolerance : float
        Relative eigenvalue threshold of the pseudo-inverse (see below).
    confidence : float
        Probability of the two-sided interval of the mean NEES (see below).
    out_of_range_ratio : float
        Largest RMS error outside the range of C, relative to the RMS error
        inside it, of a consistent 6-DOF score (see below).

    The 6-DOF NEES of a sample is e^T C^+ e with the pseudo-inverse C^+
    (eigenvalues below ``rank_tolerance`` times the largest count as zero);
    its expected value is the rank of C (6 where C is full rank; m for an
    m < 6 cable robot without wrench noise), so the per-sample rank is the
    expected value. The error component outside the range of C, which the
    NEES cannot see, is reported as ``out_of_range_rms`` (beside
    ``in_range_rms``): a rank-deficient covariance claims those directions
    are exact, so the 6-DOF score is ``consistent`` only if the mean NEES
    lies in its interval (``mean_consistent``) and ``out_of_range_rms`` is at
    most ``out_of_range_ratio`` times ``in_range_rms``. The position NEES uses
    the 3x3 position block (3 DOF, expected 3) and gives the fractions of
    samples inside the 1, 2, 3 sigma ellipsoids (chi-square(3):
    19.9 %, 73.9 %, 97.1 %).

    The mean NEES of N independent samples with ranks k_i is
    chi-square(sum k_i) / N; the two-sided ``confidence`` interval of that
    mean is reported and ``consistent`` says whether the mean lies in it.
    Samples with a non-finite error or covariance are skipped (counted).

    """
    from scipy.stats import chi2

    e = np.asarray(errors, dtype=float).reshape(-1, 6)
    c = np.asarray(covariances, dtype=float).reshape(-1, 6, 6)
    if e.shape[0] != c.shape[0]:
        raise ValueError(f'errors ({e.shape[0]}) and covariances ({c.shape[0]}) differ in count')
    good = np.isfinite(e).all(axis=1) & np.isfinite(c).all(axis=(1, 2))
    e, c = e[good], c[good]
    n = e.shape[0]
    out = {'samples': int(n), 'skipped_non_finite': int((~good).sum())}
    if n == 0:
        out.update({'nees_6dof': None, 'nees_position': None, 'position_inside_sigma': None})
        return out
    c = 0.5 * (c + np.transpose(c, (0, 2, 1)))
    w, v = np.linalg.eigh(c)
    wmax = np.maximum(w[:, -1:], 1e-300)
    keep = w > rank_tolerance * wmax
    ranks = keep.sum(axis=1)
    proj = np.einsum('nij,ni->nj', v, e)                      # error in the eigenbasis
    inv_w = np.where(keep, 1.0 / np.where(keep, w, 1.0), 0.0)
    nees6 = np.sum(proj * proj * inv_w, axis=1)
    outside = np.sqrt(np.sum(np.where(keep, 0.0, proj * proj), axis=1))
    inside_norm = np.sqrt(np.sum(np.where(keep, proj * proj, 0.0), axis=1))
    wp, vp = np.linalg.eigh(c[:, :3, :3])
    keep_p = wp > rank_tolerance * np.maximum(wp[:, -1:], 1e-300)
    proj_p = np.einsum('nij,ni->nj', vp, e[:, :3])
    nees3 = np.sum(proj_p * proj_p * np.where(keep_p, 1.0 / np.where(keep_p, wp, 1.0), 0.0),
                   axis=1)
    ranks_p = keep_p.sum(axis=1)

    def mean_stats(values, dofs):
        total = int(dofs.sum())
        mean = float(values.mean())
        lo, hi = ((chi2.ppf(0.5 * (1 - confidence), total) / n,
                   chi2.ppf(0.5 * (1 + confidence), total) / n) if total > 0 else (0.0, 0.0))
        return {'mean': mean, 'expected': float(dofs.mean()),
                'interval': [float(lo), float(hi)], 'confidence': confidence,
                'consistent': bool(lo <= mean <= hi),
                'median': float(np.median(values)), 'max': float(values.max())}

    out['nees_6dof'] = mean_stats(nees6, ranks)
    out['nees_6dof']['rank_min'] = int(ranks.min())
    out['nees_6dof']['rank_max'] = int(ranks.max())
    six = out['nees_6dof']
    six['out_of_range_rms'] = float(np.sqrt(np.mean(outside ** 2)))
    six['in_range_rms'] = float(np.sqrt(np.mean(inside_norm ** 2)))
    six['out_of_range_ratio'] = out_of_range_ratio
    six['mean_consistent'] = six['consistent']
    six['consistent'] = bool(six['mean_consistent'] and six['out_of_range_rms']
                             <= out_of_range_ratio * six['in_range_rms'])
    out['nees_position'] = mean_stats(nees3, ranks_p)
    full3 = ranks_p == 3
    inside = {}
    for k, p in CHI2_3_INSIDE.items():
        frac = float(np.mean(nees3[full3] <= k * k)) if full3.any() else None
        inside[f'{k}_sigma'] = {'fraction': frac, 'expected': p}
    out['position_inside_sigma'] = inside
    out['per_sample'] = {'nees_6dof': nees6, 'nees_position': nees3, 'rank': ranks}
    return out


def covariance_summary(est_poses, true_poses, covariances, confidence: float = 0.95) -> dict:
    """
    Return the JSON-ready covariance score of estimates against ground truth.

    ``est_poses``, ``true_poses`` (N, 6) [x, y, z, roll, pitch, yaw] (m, rad),
    ``covariances`` (N, 6, 6) as published (x, y, z, rotations about the
    fixed axes). The keys of :func:`nees_scores` without the per-sample
    arrays, plus the mean published standard deviations (mm, deg) and the
    RMS errors in the same coordinates.
    """
    errors = pose_errors(est_poses, true_poses)
    scores = nees_scores(errors, covariances, confidence=confidence)
    scores.pop('per_sample', None)
    c = np.asarray(covariances, dtype=float).reshape(-1, 6, 6)
    if len(c):
        std = np.sqrt(np.clip(np.diagonal(c, axis1=1, axis2=2), 0.0, None))
        scale = np.array([1e3, 1e3, 1e3, 180 / np.pi, 180 / np.pi, 180 / np.pi])
        scores['std_mean'] = dict(zip(
            ('x_mm', 'y_mm', 'z_mm', 'rot_x_deg', 'rot_y_deg', 'rot_z_deg'),
            (std.mean(axis=0) * scale).tolist()))
        good = np.isfinite(errors).all(axis=1)
        scores['error_rms'] = dict(zip(
            ('x_mm', 'y_mm', 'z_mm', 'rot_x_deg', 'rot_y_deg', 'rot_z_deg'),
            (np.sqrt(np.mean(errors[good] ** 2, axis=0)) * scale).tolist()
            if good.any() else [None] * 6))
    scores['coordinates'] = ('x, y, z (m); rotation about the fixed base X, Y, Z axes (rad) '
                             'of R_est R_true^T')
    scores['method'] = ('6-DOF NEES e^T C^+ e with the pseudo-inverse; expected value = rank '
                        'of C per sample; position NEES from the 3x3 block (expected 3)')
    return scores

"""
A tracker's samples brought to the estimates' stamps: linear position, slerp orientation.

No rclpy.

The tracker samples at its own rate on its own clock; an estimate at stamp t
is compared with the truth at ``tau = registration.truth_stamps(t)``
(:class:`cdpr_fk.registration.Registration`), interpolated between the two
tracker samples around ``tau``: position linearly, orientation by slerp
(the geodesic ``Q(u) = exp(u log(Q1 Q0^T)) Q0``). Two samples further apart
than ``max_gap`` (s) bracket nothing: an estimate in a dropout is unmatched.
With ``snap_tolerance`` > 0 an estimate within that of a tracker stamp takes
that sample as it is (the exact-stamp pairing of recordings whose truth shares
the encoders' stamps). Nothing is extrapolated.

Stamps are float seconds; pass them relative to a reference near the data
(compare_node uses the first estimate) so that float64 keeps sub-microsecond
resolution.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from .registration import quaternion_norms, Registration, ZERO_QUATERNION_NORM


@dataclass
class TrackerSamples:
    """
    A tracker's readings in stamp order (the interpolation's input).

    Attributes
    ----------
    stamps : array (M,)
        s, strictly increasing.
    positions : array (M, 3)
        m, tracker frame.
    quaternions : array (M, 4)
        [x, y, z, w], tracker frame; zeros = no orientation in that reading.
    dropped : dict
        Readings left out by :meth:`from_readings`, by reason (``non_finite``,
        ``duplicate_stamp``).

    """

    stamps: np.ndarray
    positions: np.ndarray
    quaternions: np.ndarray
    dropped: dict = field(default_factory=dict)

    def __post_init__(self):
        self.stamps = np.asarray(self.stamps, dtype=np.float64).reshape(-1)
        self.positions = np.asarray(self.positions, dtype=np.float64).reshape(-1, 3)
        self.quaternions = np.asarray(self.quaternions, dtype=np.float64).reshape(-1, 4)
        #: (M,) bool: the reading carries an orientation (non-zero quaternion)
        self.carries_orientation = np.nan_to_num(
            quaternion_norms(self.quaternions)) > ZERO_QUATERNION_NORM
        self._angular_rates = None

    def segment_angular_velocity(self) -> np.ndarray:
        """Return the angular velocity (M-1, 3), rad/s, of each segment [i, i+1] (0: none)."""
        if self._angular_rates is None:
            m = len(self)
            w = np.zeros((max(m - 1, 0), 3))
            both = self.carries_orientation[:-1] & self.carries_orientation[1:]
            if both.any():
                i = np.flatnonzero(both)
                w[i] = _relative_rotation_vectors(self.quaternions[i], self.quaternions[i + 1]) \
                    / (self.stamps[i + 1] - self.stamps[i])[:, None]
            self._angular_rates = w
        return self._angular_rates

    @classmethod
    def from_readings(cls, stamps, positions, quaternions=None) -> 'TrackerSamples':
        """
        Sort readings by stamp; drop non-finite positions and repeated stamps (counted).

        A non-finite quaternion is kept as "no orientation" (zeros).
        """
        t = np.asarray(stamps, dtype=np.float64).reshape(-1)
        p = np.asarray(positions, dtype=np.float64).reshape(-1, 3)
        q = (np.zeros((len(t), 4)) if quaternions is None
             else np.array(quaternions, dtype=np.float64).reshape(-1, 4))
        q[~np.isfinite(q).all(axis=1)] = 0.0
        finite = np.isfinite(t) & np.isfinite(p).all(axis=1)
        order = np.argsort(t[finite], kind='stable')
        t, p, q = t[finite][order], p[finite][order], q[finite][order]
        first = np.ones(len(t), dtype=bool)
        first[1:] = np.diff(t) > 0.0
        return cls(t[first], p[first], q[first],
                   {'non_finite': int((~finite).sum()), 'duplicate_stamp': int((~first).sum())})

    def __len__(self) -> int:
        return int(self.stamps.shape[0])


@dataclass
class InterpolatedTruth:
    """
    The truth at N query stamps (arrays of length N; rows where ``valid`` is False are NaN).

    ``lower``/``upper`` are the bracketing tracker samples (equal when the query is on a
    sample), ``fraction`` u in [0, 1); ``linear_velocity`` (m/s) and ``angular_velocity``
    (rad/s, tracker axes, Q' Q^T) are the slopes of the segment holding the query (zero
    where there is no segment within ``max_gap``); ``has_orientation`` where both
    bracketing readings carry one.
    """

    valid: np.ndarray
    positions: np.ndarray
    quaternions: np.ndarray
    has_orientation: np.ndarray
    linear_velocity: np.ndarray
    angular_velocity: np.ndarray
    lower: np.ndarray
    upper: np.ndarray
    fraction: np.ndarray


def slerp(q0, q1, u) -> np.ndarray:
    """
    Spherical linear interpolation of unit quaternions (N, 4) [x, y, z, w] at fractions u (N,).

    The shorter arc (q1 sign-flipped when q0 . q1 < 0); inputs are normalised first.
    Below 1e-8 rad apart, normalised linear interpolation (the same to rounding).
    """
    a = np.asarray(q0, dtype=np.float64).reshape(-1, 4)
    b = np.asarray(q1, dtype=np.float64).reshape(-1, 4)
    a = a / np.linalg.norm(a, axis=1, keepdims=True)
    b = b / np.linalg.norm(b, axis=1, keepdims=True)
    u = np.asarray(u, dtype=np.float64).reshape(-1, 1)
    dot = np.sum(a * b, axis=1, keepdims=True)
    b = np.where(dot < 0.0, -b, b)
    dot = np.abs(dot)
    half = np.arccos(np.clip(dot, -1.0, 1.0))             # half the rotation angle
    small = half < 1e-8
    s = np.sin(np.where(small, 1.0, half))
    w0 = np.where(small, 1.0 - u, np.sin((1.0 - u) * half) / s)
    w1 = np.where(small, u, np.sin(u * half) / s)
    q = w0 * a + w1 * b
    return q / np.linalg.norm(q, axis=1, keepdims=True)


def _relative_rotation_vectors(q0, q1) -> np.ndarray:
    """log(Q1 Q0^T) (N, 3), rad: the rotation from q0 to q1 in the parent frame's axes."""
    from scipy.spatial.transform import Rotation
    return (Rotation.from_quat(q1) * Rotation.from_quat(q0).inv()).as_rotvec()


def interpolation_brackets(stamps, query, max_gap: float, snap_tolerance: float = 0.0):
    """
    Bracketing samples of each query stamp.

    Returns ``(lower, upper, fraction, valid, segment)``, arrays (N,): the query is
    ``(1 - fraction) stamps[lower] + fraction stamps[upper]``; ``valid`` where it is on a
    sample (within ``snap_tolerance``) or between two within ``max_gap``; ``segment`` the
    index i of the segment [i, i+1] holding the query (-1 where none within ``max_gap``),
    for the slopes.
    """
    t = np.asarray(stamps, dtype=np.float64)
    q = np.asarray(query, dtype=np.float64).reshape(-1)
    m = t.shape[0]
    n = q.shape[0]
    lower = np.zeros(n, dtype=np.intp)
    upper = np.zeros(n, dtype=np.intp)
    fraction = np.zeros(n)
    valid = np.zeros(n, dtype=bool)
    segment = np.full(n, -1, dtype=np.intp)
    if m == 0 or n == 0:
        return lower, upper, fraction, valid, segment
    j = np.searchsorted(t, q, side='right')               # t[j-1] <= q < t[j]
    i0, i1 = j - 1, j
    inside = (i0 >= 0) & (i1 < m)
    c0, c1 = np.clip(i0, 0, m - 1), np.clip(i1, 0, m - 1)
    gap = t[c1] - t[c0]
    seg_ok = inside & (gap <= max_gap) & (gap > 0.0)
    segment[seg_ok] = c0[seg_ok]
    lower[:], upper[:] = c0, c1
    with np.errstate(invalid='ignore', divide='ignore'):
        fraction[seg_ok] = (q[seg_ok] - t[c0[seg_ok]]) / gap[seg_ok]
    valid |= seg_ok
    on_sample = (i0 >= 0) & (t[c0] == q)                   # exactly on a sample
    # snapping: the nearest sample within the tolerance is taken as it is
    near = c0.copy()
    closer_up = inside & (np.abs(t[c1] - q) < np.abs(t[c0] - q))
    near[closer_up] = c1[closer_up]
    near[i0 < 0] = 0
    snapped = on_sample | (np.abs(t[near] - q) <= snap_tolerance) if snap_tolerance > 0 \
        else on_sample
    near[on_sample] = c0[on_sample]
    lower[snapped], upper[snapped] = near[snapped], near[snapped]
    fraction[snapped] = 0.0
    valid |= snapped
    return lower, upper, fraction, valid, segment


def interpolate_truth(samples: TrackerSamples, query, max_gap: float = 0.05,
                      snap_tolerance: float = 0.0, orientation: bool = True) -> InterpolatedTruth:
    """
    Truth at the query stamps (N,) s on the truth clock (see the module docstring).

    ``max_gap`` (s): tracker samples further apart bracket nothing (a dropout).
    ``orientation=False`` skips the orientations (quaternions zero, ``has_orientation``
    False, angular velocity zero): faster where only positions are needed.
    """
    lower, upper, u, valid, segment = interpolation_brackets(
        samples.stamps, query, max_gap, snap_tolerance)
    n = lower.shape[0]
    pos = np.full((n, 3), np.nan)
    quat = np.zeros((n, 4))
    has = np.zeros(n, dtype=bool)
    v = np.zeros((n, 3))
    w = np.zeros((n, 3))
    if len(samples) == 0 or n == 0:
        return InterpolatedTruth(valid, pos, quat, has, v, w, lower, upper, u)
    P, Q = samples.positions, samples.quaternions
    uu = u[valid, None]
    pos[valid] = (1.0 - uu) * P[lower[valid]] + uu * P[upper[valid]]
    carries = samples.carries_orientation
    if orientation:
        has = valid & carries[lower] & carries[upper]
        if has.any():
            quat[has] = slerp(Q[lower[has]], Q[upper[has]], u[has])
    seg = segment >= 0
    if seg.any():
        i = segment[seg]
        dt = (samples.stamps[i + 1] - samples.stamps[i])[:, None]
        v[seg] = (P[i + 1] - P[i]) / dt
        if orientation:
            w[seg] = samples.segment_angular_velocity()[i]
    return InterpolatedTruth(valid, pos, quat, has, v, w, lower, upper, u)


def clock_jacobian(truth: InterpolatedTruth, estimate_stamps, registration: Registration,
                   orientation: bool = False) -> np.ndarray:
    """
    Return d (interpolated truth) / d [clock_offset (s), clock_drift (ppm)], (N, k, 2).

    k = 3, or 6 with ``orientation``.

    The truth at ``tau = t + offset + 1e-6 drift (t - reference)`` moves with the
    tracker's velocity: d/d offset = velocity, d/d drift = 1e-6 (t - reference) velocity
    (rotation rows: the angular velocity, tracker axes). For the residual
    ``truth - prediction`` this is d residual / d clock as it stands.
    """
    t = np.asarray(estimate_stamps, dtype=np.float64).reshape(-1)
    k = 6 if orientation else 3
    J = np.zeros((t.shape[0], k, 2))
    J[:, :3, 0] = truth.linear_velocity
    if orientation:
        J[:, 3:, 0] = truth.angular_velocity
    J[:, :, 1] = J[:, :, 0] * (1e-6 * (t - registration.clock_reference))[:, None]
    return J

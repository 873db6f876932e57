"""
Calibration data: paired samples, their cleaning, pairing of streams in time, static holds.

A :class:`Measurements` holds one row per encoder reading (or per averaged
static hold) with whatever else was measured then: tracker pose, load cells,
external wrench, IMU. NaN marks a value that is missing (not measured, not
paired, or dropped because it was not finite); :func:`drop_non_finite` says
which and how many, per kind, and nothing non-finite is ever fitted.

Streams are paired to the encoder stamps by :func:`pair_series`: linear
interpolation between the two messages around a stamp when they are at most
``max_gap`` apart, else the nearest message within ``tolerance``.

Static holds (:func:`find_holds`, :func:`average_holds`): runs of encoder
readings that stay put are averaged into one sample each, after trimming the
first part of the hold where the platform still settles
(:func:`settled_start`). Nothing here imports ROS.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

#: Kinds of measured values, as counted in :attr:`Measurements.dropped`.
KINDS = ('encoder', 'tracker_position', 'tracker_orientation', 'load_cells', 'wrench', 'imu')


def wrap_angle(a):
    """Wrap angles (any shape) into [-pi, pi)."""
    return (a + np.pi) % (2 * np.pi) - np.pi


@dataclass
class Measurements:
    """
    Paired calibration samples (one per encoder reading or per averaged static hold).

    Attributes
    ----------
    positions : array (N, m)
        Encoder positions, units of ``length_per_unit``, robot cable order.
    tracker_poses : array (N, 6) or None
        Tracker pose [x, y, z, roll, pitch, yaw] (m, rad), base frame; NaN
        angles for a position-only tracker or where the orientation is
        missing; None: no tracker (self-calibration).
    tensions : array (N, m) or None
        Load-cell readings, N (through ``load_cell_gain``/``load_cell_offset``),
        NaN where missing.
    wrenches : array (N, 6) or None
        Recorded external wrench [N, N m], base frame; None: the robot's weight.
    counts : array (N,)
        Raw samples averaged into each sample (1 without hold averaging).
    stamps : array (N,)
        s.
    imu : array (N, 3) or None
        Unit "up" vector measured by the IMU / inclinometer at rest (its
        specific force divided by its norm), IMU frame; NaN where missing.
    value_counts : dict
        Per stream name (``tracker_poses``, ``tensions``, ``imu``), the number
        of finite raw values averaged into each value, same shape as the
        stream; a stream not listed uses ``counts``.
    dropped : dict
        Kind (:data:`KINDS`) -> number of values dropped as non-finite
        (filled by :func:`drop_non_finite` and the readers).
    member_stamps, member_of : arrays (K,) or None
        The raw encoder stamps averaged into the samples and the sample each
        belongs to (a lab tracker's readings are interpolated at each of them,
        :mod:`cdpr_fk.calibration_lab`); None: one member per sample, its stamp.

    """

    positions: np.ndarray
    tracker_poses: np.ndarray | None
    tensions: np.ndarray | None = None
    wrenches: np.ndarray | None = None
    counts: np.ndarray | None = None
    stamps: np.ndarray | None = None
    imu: np.ndarray | None = None
    value_counts: dict = field(default_factory=dict)
    dropped: dict = field(default_factory=dict)
    member_stamps: np.ndarray | None = None
    member_of: np.ndarray | None = None

    def __post_init__(self):
        self.positions = np.asarray(self.positions, dtype=float)
        n = len(self.positions)
        for name in ('tracker_poses', 'tensions', 'wrenches', 'imu'):
            value = getattr(self, name)
            if value is not None:
                setattr(self, name, np.array(value, dtype=float))
        self.counts = np.ones(n) if self.counts is None else np.asarray(self.counts, float)
        if self.stamps is None:
            self.stamps = np.arange(n, dtype=float)
        self.stamps = np.asarray(self.stamps, dtype=float)

    def __len__(self) -> int:
        return len(self.positions)

    @property
    def has_tracker(self) -> bool:
        """Tell whether there is a tracker stream (False: self-calibration)."""
        return self.tracker_poses is not None

    @property
    def six_dof(self) -> bool:
        """Tell whether the tracker gives orientations (at any sample)."""
        return self.has_tracker and bool(np.isfinite(self.tracker_poses[:, 3:]).all(1).any())

    def counts_of(self, name: str) -> np.ndarray:
        """Raw values averaged into each value of stream ``name`` (its shape)."""
        value = getattr(self, name)
        if name in self.value_counts:
            return self.value_counts[name]
        return np.broadcast_to(self.counts.reshape((-1,) + (1,) * (value.ndim - 1)),
                               value.shape)

    def members(self) -> tuple[np.ndarray, np.ndarray]:
        """Return (member stamps (K,), sample index of each (K,))."""
        if self.member_stamps is None:
            return self.stamps, np.arange(len(self))
        return self.member_stamps, self.member_of

    def subset(self, index) -> 'Measurements':
        """Return the samples ``index`` (array of indices or mask); ``dropped`` is kept."""
        def pick(a):
            return None if a is None else np.asarray(a)[index]
        kept = np.arange(len(self))[index]
        stamps, of = None, None
        if self.member_stamps is not None:
            new_index = np.full(len(self), -1)
            new_index[kept] = np.arange(len(kept))
            keep = new_index[self.member_of] >= 0
            stamps, of = self.member_stamps[keep], new_index[self.member_of[keep]]
        return Measurements(self.positions[index], pick(self.tracker_poses), pick(self.tensions),
                            pick(self.wrenches), pick(self.counts), pick(self.stamps),
                            pick(self.imu), {k: v[index] for k, v in self.value_counts.items()},
                            dict(self.dropped), stamps, of)


def drop_non_finite(meas: Measurements, require_tracker: bool = True) -> Measurements:
    """
    Return ``meas`` without any non-finite value, each counted in ``dropped`` by kind.

    A sample whose encoder positions or wrench are not all finite cannot be
    modelled and is removed (kinds ``encoder``, ``wrench``), so is one without
    a finite tracker position when there is a tracker (``tracker_position``)
    and ``require_tracker`` (a lab tracker's readings are its own stream: a
    missing one here is a dropout, handled by :mod:`cdpr_fk.calibration_lab`).
    A non-finite orientation angle (``tracker_orientation``), load-cell value
    (``load_cells``, per value) or IMU vector (``imu``) stays NaN: that value
    is left out of the fit, the rest of the sample is used. A tracker without
    any finite orientation is a position-only tracker (nothing counted).
    """
    dropped = dict(meas.dropped)

    def add(kind, count):
        if count:
            dropped[kind] = dropped.get(kind, 0) + int(count)

    keep = np.ones(len(meas), dtype=bool)
    bad = ~np.isfinite(meas.positions).all(axis=1)
    add('encoder', bad.sum())
    keep &= ~bad
    if meas.wrenches is not None:
        bad = keep & ~np.isfinite(meas.wrenches).all(axis=1)
        add('wrench', bad.sum())
        keep &= ~bad
    if meas.has_tracker and require_tracker:
        bad = keep & ~np.isfinite(meas.tracker_poses[:, :3]).all(axis=1)
        add('tracker_position', bad.sum())
        keep &= ~bad
    out = meas.subset(np.flatnonzero(keep))
    if out.has_tracker:
        angles = out.tracker_poses[:, 3:]
        bad = ~np.isfinite(angles).all(axis=1)
        if not bad.all():
            add('tracker_orientation', bad.sum())
        angles[bad] = np.nan
    if out.tensions is not None:
        add('load_cells', (~np.isfinite(out.tensions)).sum())
    if out.imu is not None:
        bad = ~np.isfinite(out.imu).all(axis=1)
        add('imu', bad.sum())
        out.imu[bad] = np.nan
    out.dropped = dropped
    return out


def pair_series(stamps: np.ndarray, keys: np.ndarray, values: np.ndarray, tolerance: float,
                max_gap: float, angles: slice | None = None) -> np.ndarray:
    """
    Values of a time series at ``stamps``: interpolated, else nearest, else NaN.

    Parameters
    ----------
    stamps : array (N,)
        Where the values are wanted, s.
    keys, values : arrays (K,), (K, d)
        The series, sorted by ``keys`` (s); rows of ``values`` must be finite.
    tolerance : float
        A stamp with no pair of messages around it takes the nearest message
        within this, s.
    max_gap : float
        Largest gap between the two messages a value is interpolated between, s.
    angles : slice or None
        Columns that are angles (interpolated along the shorter way).

    Returns
    -------
    array (N, d), NaN where no message pairs.

    """
    stamps = np.asarray(stamps, dtype=float)
    values = np.asarray(values, dtype=float).reshape(len(keys), -1)
    out = np.full((len(stamps), values.shape[1]), np.nan)
    if len(keys) == 0:
        return out
    right = np.searchsorted(keys, stamps, side='left')
    left = right - 1
    inside = (left >= 0) & (right < len(keys))
    li, ri = np.clip(left, 0, len(keys) - 1), np.clip(right, 0, len(keys) - 1)
    exact = (right < len(keys)) & (keys[ri] == stamps)
    gap = keys[ri] - keys[li]
    interp = inside & ~exact & (gap <= max_gap) & (gap > 0)
    frac = np.where(interp, (stamps - keys[li]) / np.where(gap > 0, gap, 1.0), 0.0)[:, None]
    step = values[ri] - values[li]
    if angles is not None:
        step[:, angles] = wrap_angle(step[:, angles])
    out[interp] = (values[li] + frac * step)[interp]
    out[exact] = values[ri][exact]
    near_left = np.abs(stamps - keys[li]) <= np.abs(keys[ri] - stamps)
    nearest = np.where(near_left, li, ri)
    rest = ~interp & ~exact & (np.abs(keys[nearest] - stamps) <= tolerance)
    out[rest] = values[nearest][rest]
    return out


def latest_at_or_before(stamps: np.ndarray, keys: np.ndarray, values: np.ndarray) -> np.ndarray:
    """
    Value of the latest message at or before each stamp, (N, d); NaN rows before the first.

    A sample before any message has no value (a later one is not its value):
    the NaN rows are dropped and counted by the non-finite check.
    """
    idx = np.searchsorted(keys, np.asarray(stamps) + 1e-9, side='right') - 1
    out = np.asarray(values, dtype=float)[np.clip(idx, 0, None)]
    out[idx < 0] = np.nan
    return out


def find_holds(positions: np.ndarray, tolerance: np.ndarray, min_samples: int = 5) -> list:
    """
    Find runs of consecutive samples whose positions stay within ``tolerance`` of the run's first.

    positions (N, m), tolerance (m,) in encoder units. Returns a list of index
    arrays, one per run of at least ``min_samples``.
    """
    holds, start = [], 0
    n = len(positions)
    for k in range(1, n + 1):
        if k == n or np.any(np.abs(positions[k] - positions[start]) > tolerance):
            if k - start >= min_samples:
                holds.append(np.arange(start, k))
            start = k
    return holds


def settled_start(deviation: np.ndarray, threshold: float = 3.0, window: int = 5) -> int:
    """
    Index of the first sample of a hold from which the platform has settled.

    ``deviation`` (n,) is each sample's distance from the hold's final value
    (the median of its last third), in standard deviations of the sensor's
    noise. The platform counts as settled from the first sample where the
    running median of ``window`` samples of the deviation, and every later
    one, stays below ``threshold``: a single noise spike neither starts nor
    ends the settling. Returns ``len(deviation)`` if it never settles.
    """
    n = len(deviation)
    w = min(window, n)
    running = np.array([np.median(deviation[k:k + w]) for k in range(n - w + 1)])
    above = np.flatnonzero(running >= threshold)
    if len(above) == 0:
        return 0
    start = int(above[-1]) + 1
    return start if start < len(running) else n


def _settling_deviation(meas: Measurements, hold: np.ndarray, tracker_std: float,
                        load_cell_std: float, imu_std: float) -> np.ndarray | None:
    """Largest normalized deviation of each hold sample from the hold's final value."""
    tail = hold[len(hold) - max(1, len(hold) // 3):]
    parts = []
    streams = ((meas.tracker_poses[:, :3] if meas.has_tracker else None, tracker_std),
               (meas.tensions, load_cell_std), (meas.imu, imu_std))
    for values, std in streams:
        if values is None or std <= 0:
            continue
        ref = np.nanmedian(values[tail], axis=0)
        dev = np.abs(values[hold] - ref) / std
        if np.isfinite(dev).any():
            parts.append(np.nanmax(np.where(np.isfinite(dev), dev, 0.0), axis=1))
    return np.max(parts, axis=0) if parts else None


def average_holds(meas: Measurements, tolerance: np.ndarray, min_samples: int = 5,
                  settle_std: tuple | None = None, moving: int = 0
                  ) -> tuple[Measurements | None, dict]:
    """
    One averaged sample per static hold (see :func:`find_holds`); (None, info) if none.

    ``settle_std`` = (tracker position std m, load-cell std N, IMU std rad), the
    sensors' noise: with it the first part of each hold, where the platform
    still settles (:func:`settled_start` on the sensors' deviation from the
    hold's final value), is left out; a hold that has fewer than
    ``min_samples`` settled samples is dropped. Each value is the mean of the
    finite raw values (angles unwrapped about the first), and
    ``value_counts`` says how many went in. ``moving`` > 0 keeps, beside the
    holds, up to that many of the samples between them (evenly spread, one
    sample each): a tracker's clock is seen only in motion. ``info``: holds
    found, used, samples trimmed, holds dropped as unsettled, moving samples kept.
    """
    holds = find_holds(meas.positions, tolerance, min_samples)
    info = {'holds_found': len(holds), 'settling_samples_trimmed': 0, 'holds_unsettled': 0}
    in_hold = np.zeros(len(meas), dtype=bool)
    for h in holds:
        in_hold[h] = True
    if settle_std is not None:
        kept = []
        for h in holds:
            dev = _settling_deviation(meas, h, *settle_std)
            start = 0 if dev is None else settled_start(dev)
            if len(h) - start < min_samples:
                info['holds_unsettled'] += 1
                continue
            info['settling_samples_trimmed'] += start
            kept.append(h[start:])
        holds = kept
    info['holds_used'] = len(holds)
    if not holds:
        return None, info
    if moving > 0:
        between = np.flatnonzero(~in_hold)
        between = between[::max(1, -(-len(between) // moving))]
        holds = sorted(holds + [np.array([k]) for k in between], key=lambda h: h[0])
        info['moving_samples'] = int(len(between))

    def mean(a, angle_columns=None):
        if a is None:
            return None, None
        values, counts = [], []
        for h in holds:
            block = np.array(a[h], dtype=float)
            if angle_columns is not None:  # angles near each other: unwrap about the first
                ang = block[:, angle_columns]
                first = ang[np.isfinite(ang).all(axis=1)][:1]
                if len(first):
                    block[:, angle_columns] = first + wrap_angle(ang - first)
            finite = np.isfinite(block)
            counts.append(finite.sum(axis=0))
            with np.errstate(invalid='ignore'):
                values.append(np.where(finite, block, 0.0).sum(axis=0)
                              / np.where(counts[-1] > 0, counts[-1], np.nan))
        return np.array(values), np.array(counts, dtype=float)

    tracker, tracker_counts = mean(meas.tracker_poses, slice(3, 6))
    tensions, tension_counts = mean(meas.tensions)
    imu, imu_counts = mean(meas.imu)
    if imu is not None:
        imu /= np.linalg.norm(imu, axis=1, keepdims=True)
    value_counts = {name: c for name, c in (('tracker_poses', tracker_counts),
                                            ('tensions', tension_counts), ('imu', imu_counts))
                    if c is not None}
    out = Measurements(mean(meas.positions)[0], tracker, tensions, mean(meas.wrenches)[0],
                       np.array([len(h) for h in holds], dtype=float),
                       np.array([meas.stamps[h].mean() for h in holds]), imu, value_counts,
                       dict(meas.dropped), np.concatenate([meas.stamps[h] for h in holds]),
                       np.concatenate([np.full(len(h), k) for k, h in enumerate(holds)]))
    return out, info


def count_distinct_poses(positions: np.ndarray, radius: float = 0.01,
                         stop_at: int | None = None) -> int:
    """
    Greedy count of positions (N, d) at least ``radius`` from each other.

    Stops counting at ``stop_at`` (enough to know there are that many).
    """
    centres = np.empty((0, positions.shape[1]))
    for p in positions:
        if len(centres) == 0 or np.min(np.sum((centres - p) ** 2, axis=1)) >= radius**2:
            centres = np.vstack([centres, p])
            if stop_at is not None and len(centres) >= stop_at:
                break
    return len(centres)

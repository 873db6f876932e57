"""
cdpr_calibrate's input: a recording's streams read, cleaned and paired with the encoder stamps.

Every stream is read message by message; a message with a non-finite value
is dropped (a load-cell or IMU value: that value only) and counted per kind
(:data:`cdpr_fk.calibration_data.KINDS`). The tracker, load cells and IMU
are paired with each encoder stamp by :func:`cdpr_fk.calibration_data.pair_series`
(linear interpolation between the messages around it within ``--max-gap``,
else the nearest within ``--stamp-tolerance``); the wrench is the latest at
or before the stamp (as fk_node uses it). A stream that has messages but pairs
with no encoder stamp is an error naming that stream.
"""
from __future__ import annotations

import math

from cdpr_fk.calibration_data import latest_at_or_before, Measurements, pair_series
import numpy as np


def read_bag(path: str, topics: list) -> dict:
    """
    Every message of ``topics`` in the recording ``path``, decoded: {topic: [msg, ...]}.

    The one place that opens recordings: every bag form ``replay_node`` reads
    (:mod:`cdpr_msgs_py.bags`); messages in log-time order per topic.
    """
    from cdpr_msgs_py import bags
    out = {t: [] for t in topics}
    with bags.open_bag(path) as bag:
        present = [t for t in topics if t in bag.topics]
        classes = {t: bags.message_class(bag.topics[t].type_name) for t in present}
        for record in bag.messages(present):
            out[record.topic].append(bags.deserialize(record, classes[record.topic]))
    return out


class _Stream:
    """Stamps and values of one topic, sorted by stamp, and what was dropped from it."""

    def __init__(self):
        self.keys, self.values = [], []

    def add(self, stamp: float, value):
        self.keys.append(stamp)
        self.values.append(value)

    def arrays(self, width: int):
        order = np.argsort(self.keys, kind='stable')
        keys = np.asarray(self.keys, dtype=float)[order]
        values = np.asarray(self.values, dtype=float).reshape(-1, width)[order]
        return keys, values

    def __len__(self):
        return len(self.keys)


def tracker_reading(msg) -> tuple[np.ndarray, str | None]:
    """
    [x, y, z, roll, pitch, yaw] of a tracker PoseStamped, and what is wrong with it.

    A quaternion of zeros is a position-only tracker (angles NaN, no fault);
    a non-finite position -> ``'tracker_position'``; a non-finite quaternion
    component -> angles NaN, ``'tracker_orientation'``.
    """
    from cdpr_msgs_py.conversions import quaternion_to_rpy
    p, o = msg.pose.position, msg.pose.orientation
    out = np.full(6, np.nan)
    out[:3] = p.x, p.y, p.z
    if not np.isfinite(out[:3]).all():
        return out, 'tracker_position'
    q = (o.x, o.y, o.z, o.w)
    if not all(math.isfinite(v) for v in q):
        return out, 'tracker_orientation'
    if any(v != 0.0 for v in q):
        out[3:] = quaternion_to_rpy(*q)
    return out, None


def _efforts_by_cable(msg, cable_names) -> np.ndarray | None:
    """Load-cell efforts (m,) in cable order (NaN kept), None if a cable or value is missing."""
    names = list(msg.name)
    if len(msg.effort) != len(names) or any(c not in names for c in cable_names):
        return None
    return np.array([msg.effort[names.index(c)] for c in cable_names], dtype=float)


def imu_up_vector(msg) -> np.ndarray | None:
    """
    Return the unit up vector in the IMU frame of a sensor_msgs/Imu at rest (None: not finite).

    The specific force divided by its norm (REP 145: it reads +g upward), or,
    where the message says its acceleration is not provided (covariance[0] =
    -1) but gives an orientation, the base up vector seen in that orientation.
    """
    from cdpr_msgs_py.conversions import quaternion_to_matrix
    a = msg.linear_acceleration
    f = np.array([a.x, a.y, a.z], dtype=float)
    if msg.linear_acceleration_covariance[0] == -1.0 and msg.orientation_covariance[0] >= 0:
        o = msg.orientation
        q = np.array([o.x, o.y, o.z, o.w], dtype=float)
        if not (np.isfinite(q).all() and np.any(q != 0)):
            return None
        f = quaternion_to_matrix(*q)[2, :]
    norm = float(np.linalg.norm(f))
    if not (np.isfinite(f).all() and norm > 0):
        return None
    return f / norm


def _span(keys: np.ndarray) -> str:
    return f'{keys[0]:.3f}..{keys[-1]:.3f} s' if len(keys) else 'none'


def _pair_columns(stamps, keys, values, tolerance, max_gap, angles=None):
    """pair_series on each column's finite messages (values may hold NaN)."""
    if np.isfinite(values).all():
        return pair_series(stamps, keys, values, tolerance, max_gap, angles)
    out = np.full((len(stamps), values.shape[1]), np.nan)
    for c in range(values.shape[1]):
        ok = np.isfinite(values[:, c])
        out[:, c] = pair_series(stamps, keys[ok], values[ok, c:c + 1], tolerance, max_gap)[:, 0]
    return out


def measurements_from_bag(path: str, robot, args, calibration_data: bool = True):
    """
    Paired :class:`cdpr_fk.calibration.Measurements` from a recording (raw, not averaged).

    Returns (measurements, info): ``info`` has per stream the messages read,
    dropped and paired. ``--position-only``, ``--no-load-cells`` and
    ``--no-tracker`` apply to the calibration data only.
    """
    from cdpr_fk.calibration import CalibrationError
    from cdpr_msgs_py import conversions as conv
    topics = [args.joint_states_topic, args.tracker_topic, args.load_cells_topic,
              args.wrench_topic, args.imu_topic]
    try:
        msgs = read_bag(path, topics)
    except Exception as exc:  # the reader's own errors name the file
        raise CalibrationError(f'{path}: cannot read recording ({exc})') from None
    dropped = {}

    def drop(kind, count=1):
        if count:
            dropped[kind] = dropped.get(kind, 0) + int(count)

    js = msgs[args.joint_states_topic]
    if not js:
        raise CalibrationError(f'{path}: no encoder messages on {args.joint_states_topic}')
    matcher = conv.JointNameMatcher(robot.joint_names, robot.cable_names)
    stamps, positions, rejection = [], [], None
    for msg in js:
        values, rejection_ = matcher.match(msg, 'position')
        if values is not None:
            stamps.append(conv.stamp_to_sec(msg.header.stamp))
            positions.append(values)
        elif rejection_.reason == conv.NON_FINITE_POSITION:
            drop('encoder')
        else:
            rejection = rejection_
    if not positions:
        raise CalibrationError(f'{path}: no usable encoder message on {args.joint_states_topic} '
                               f'({rejection or "every position non-finite"})')
    stamps = np.array(stamps)
    positions = np.array(positions)
    info = {'encoder_messages': len(js), 'encoder_samples': len(stamps)}
    no_tracker = calibration_data and getattr(args, 'no_tracker', False)

    poses = lab = None
    if not no_tracker:
        if not msgs[args.tracker_topic]:
            raise CalibrationError(f'{path}: no laser-tracker poses on {args.tracker_topic} '
                                   '(calibration needs the tracker, or --no-tracker)')
        tracker = _Stream()
        for msg in msgs[args.tracker_topic]:
            value, fault = tracker_reading(msg)
            if fault:
                drop(fault)
            if fault != 'tracker_position':
                o = msg.pose.orientation
                quaternion = [0.0] * 4 if fault else [o.x, o.y, o.z, o.w]
                tracker.add(conv.stamp_to_sec(msg.header.stamp), np.r_[value, quaternion])
        tk, tq = tracker.arrays(10)
        tv = tq[:, :6]
        # a lab's tracker (own frame and clock): its readings as they are, and paired at the
        # encoder stamps on its clock (tracker frame) for the data checks and the holds
        lab = lab_tracker(args, stamps[0], tk, tq[:, :3], tq[:, 6:])
        pair_at = stamps if lab is None else lab.registration.truth_stamps(stamps)
        if np.isnan(tv[:, 3:]).all(axis=1).all():       # position-only tracker
            poses = np.full((len(stamps), 6), np.nan)
            poses[:, :3] = pair_series(pair_at, tk, tv[:, :3], args.stamp_tolerance,
                                       args.max_gap)
        else:
            poses = _pair_columns(pair_at, tk, tv, args.stamp_tolerance, args.max_gap,
                                  slice(3, 6))
        paired = int(np.isfinite(poses[:, :3]).all(axis=1).sum())
        info['tracker'] = {'messages': len(msgs[args.tracker_topic]), 'paired': paired}
        if paired == 0:
            raise CalibrationError(
                f'{path}: no laser-tracker pose on {args.tracker_topic} pairs with an encoder '
                f'stamp (within {args.max_gap} s gaps or {args.stamp_tolerance} s; tracker '
                f'stamps {_span(tk)}, encoders {_span(stamps)})')
        if args.position_only and calibration_data:
            poses[:, 3:] = np.nan

    tensions = None
    if msgs[args.load_cells_topic] and not (args.no_load_cells and calibration_data):
        cells = _Stream()
        for msg in msgs[args.load_cells_topic]:
            value = _efforts_by_cable(msg, robot.cable_names)
            if value is None:
                drop('load_cells_unmatched')
                continue
            drop('load_cells', int((~np.isfinite(value)).sum()))
            cells.add(conv.stamp_to_sec(msg.header.stamp), value)
        if len(cells):
            ck, cv = cells.arrays(robot.num_cables)
            tensions = _pair_columns(stamps, ck, cv, args.stamp_tolerance, args.max_gap)
            paired = int(np.isfinite(tensions).any(axis=1).sum())
            info['load_cells'] = {'messages': len(msgs[args.load_cells_topic]),
                                  'paired': paired}
            if paired == 0:
                raise CalibrationError(
                    f'{path}: no load-cell message on {args.load_cells_topic} pairs with an '
                    f'encoder stamp (within {args.max_gap} s gaps or {args.stamp_tolerance} s; '
                    f'load-cell stamps {_span(ck)}, encoders {_span(stamps)}); '
                    '--no-load-cells ignores them')

    wrenches = None
    if msgs[args.wrench_topic]:
        wrench = _Stream()
        for msg in msgs[args.wrench_topic]:
            value, rejection_ = conv.wrench_stamped_to_array(msg)
            if rejection_ is None:
                wrench.add(conv.stamp_to_sec(msg.header.stamp), value)
            else:
                drop('wrench')
        if len(wrench):
            wk, wv = wrench.arrays(6)
            wrenches = latest_at_or_before(stamps, wk, wv)

    imu = None
    use_imu = not (getattr(args, 'no_imu', False) and calibration_data)
    if msgs[args.imu_topic] and use_imu:
        stream = _Stream()
        for msg in msgs[args.imu_topic]:
            up = imu_up_vector(msg)
            if up is None:
                drop('imu')
            else:
                stream.add(conv.stamp_to_sec(msg.header.stamp), up)
        if len(stream):
            ik, iv = stream.arrays(3)
            imu = pair_series(stamps, ik, iv, args.stamp_tolerance, args.max_gap)
            imu /= np.linalg.norm(imu, axis=1, keepdims=True)
            info['imu'] = {'messages': len(msgs[args.imu_topic]),
                           'paired': int(np.isfinite(imu).all(axis=1).sum())}
    meas = Measurements(positions, poses, tensions, wrenches, stamps=stamps, imu=imu,
                        dropped=dropped)
    info['non_finite_dropped'] = dict(dropped)
    return meas, info, lab


def _numbers(option: str, value: str, count) -> np.ndarray:
    from cdpr_fk.calibration import CalibrationError
    try:
        numbers = np.array([float(v) for v in value.split(',')])
    except ValueError:
        numbers = np.array([])
    if len(numbers) not in count or not np.isfinite(numbers).all():
        raise CalibrationError(f'{option} {value}: expected "estimate" or '
                               f'{" or ".join(map(str, count))} comma-separated numbers')
    return numbers


def lab_options(args, reference: float):
    """
    (Registration, groups to estimate) from the lab options, or None without any.

    ``--tracker-registration estimate|identity|X,Y,Z,ROLL,PITCH,YAW`` (m, rad),
    ``--target-offset estimate|X,Y,Z`` (m, platform frame; 6 values: a marker
    body), ``--clock-offset estimate|SECONDS`` (estimate: offset and drift;
    a value: fixed, with ``--clock-drift`` ppm). ``reference`` (s): the first
    encoder stamp, where the clock offset applies.
    """
    from cdpr_fk.registration import Registration
    given = [args.tracker_registration, args.target_offset, args.clock_offset]
    if all(v is None for v in given):
        return None
    estimate, frame, target, offset = [], np.zeros(6), np.zeros(3), 0.0
    if args.tracker_registration == 'estimate':
        estimate.append('base_from_tracker')
    elif args.tracker_registration not in (None, 'identity'):
        frame = _numbers('--tracker-registration', args.tracker_registration, (6,))
    if args.target_offset == 'estimate':
        estimate.append('target_offset')
    elif args.target_offset is not None:
        target = _numbers('--target-offset', args.target_offset, (3, 6))
    if args.clock_offset == 'estimate':
        estimate += ['clock_offset', 'clock_drift']
    elif args.clock_offset is not None:
        offset = float(_numbers('--clock-offset', args.clock_offset, (1,))[0])
    return Registration(frame, target, offset, args.clock_drift, reference), tuple(estimate)


def lab_tracker(args, reference, stamps, positions, quaternions):
    """Return the :class:`cdpr_fk.calibration.LabTracker` of the options (None: base frame)."""
    from cdpr_fk.calibration import LabTracker
    from cdpr_fk.registration_interpolation import TrackerSamples
    options = lab_options(args, reference)
    if options is None:
        return None
    registration, estimate = options
    quaternions = np.where(np.isfinite(quaternions), quaternions, 0.0)
    return LabTracker(TrackerSamples.from_readings(stamps, positions, quaternions), registration,
                      estimate, max_gap=args.max_gap,
                      position_only=bool(args.position_only))

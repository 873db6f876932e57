"""
``cdpr_sim --lab``: a SIMULATED lab recording, with a tracker as a lab's comes.

The robot moves through random static poses (holds, smooth quintic
transitions: the clock offset is observable while it moves), quasi-statically
(each instant a gravity equilibrium of the "true" robot, as the other
recordings). The encoders and load cells sample at ``--rate`` on the robot's
clock; the tracker (``/laser_tracker/pose``) samples at its own rate on its
own clock and in its own frame, measuring a reflector off the platform
origin, and loses line of sight. Every imperfection (defaults in
:class:`LabImperfections`, all stated in the sidecar):

* tracker frame: ``base_from_tracker`` a few cm and degrees off identity;
* own rate: 250 Hz against the encoders' 100 Hz (not a multiple);
* own clock: truth stamp = robot time + offset + drift x (robot time -
  session start), 3.7 ms and 20 ppm; the tracker starts before and stops
  after the encoders;
* target off P: a reflector at a few cm in the platform frame (3 DOF);
* position-only: quaternions of zeros (``--lab-quaternion identity`` sends an
  identity placeholder, ``measured`` the true orientation with noise);
* line-of-sight dropouts: gaps of 0.2..0.8 s;
* outliers: 3 per mille of the readings moved by 5..30 mm;
* model error: the data come from a perturbed "true" robot
  (``--perturb-seed`` / ``--true-robot``, as for the other recordings);
* noise: encoders quantized, load cells 1 N, tracker 2 sigma = 10 um +
  5 um/m x distance from the tracker (the ``--noise`` models).

Message stamps: encoders and load cells the robot clock (MCAP log time = the
stamp); tracker readings their own clock, logged at the robot time they were
taken. Nothing here imports ROS beyond the message types and the writer.
"""
from __future__ import annotations

import dataclasses
from dataclasses import asdict, dataclass
import math
from pathlib import Path
import sys

import numpy as np
import yaml

QUATERNION_MODES = ('zero', 'identity', 'measured')


@dataclass
class LabImperfections:
    """The tracker's imperfections of a lab recording (units in the names)."""

    tracker_rate_hz: float = 250.0
    base_from_tracker: tuple = (0.042, -0.027, 0.035, math.radians(0.9), math.radians(-1.4),
                                math.radians(3.2))      # m, rad: tracker frame in the base
    target_offset: tuple = (0.021, -0.034, 0.052)       # m, platform frame (a reflector)
    clock_offset_s: float = 0.0037                      # at the session start
    clock_drift_ppm: float = 20.0
    session_start_s: float = 1_700_000_000.0            # the clock model's reference
    tracker_lead_s: float = 0.3                         # tracker runs before/after the encoders
    quaternion: str = 'zero'
    dropouts: int = 3
    dropout_s: tuple = (0.2, 0.8)
    outlier_per_mille: float = 3.0
    outlier_size_m: tuple = (0.005, 0.03)

    def clock_offset_at(self, stamp_s: float) -> float:
        """Return the clock offset (s, compare_node's convention) of a recording from stamp_s."""
        return self.clock_offset_s + 1e-6 * self.clock_drift_ppm * (stamp_s - self.session_start_s)


def add_arguments(ap) -> None:
    """Add the ``--lab`` options to cdpr_sim's argument parser."""
    ap.add_argument('--lab', action='store_true',
                    help='a lab recording: tracker in its own frame, rate and clock, target off '
                         'P, position-only, dropouts, outliers (see cdpr_fk.nodes.sim_lab); '
                         'uses --path calibration-poses motion (--poses, --hold, --transition)')
    ap.add_argument('--lab-quaternion', choices=QUATERNION_MODES, default='zero',
                    help='tracker orientation: zero (position-only, default), identity '
                         '(a placeholder), measured (6-DOF)')
    ap.add_argument('--tracker-rate', type=float, default=LabImperfections.tracker_rate_hz,
                    help='lab tracker rate, Hz (default 250)')


def smooth_pose_path(poses, hold_s: float, transition_s: float, times) -> np.ndarray:
    """
    Waypoints (N, 6) at ``times`` (N,) s: each pose held ``hold_s``, quintic transitions.

    The transition from pose k to k+1 follows 10u^3 - 15u^4 + 6u^5 (zero velocity and
    acceleration at both ends); before 0 and after the end the first/last pose.
    """
    poses = np.asarray(poses, dtype=float)
    t = np.asarray(times, dtype=float)
    period = hold_s + transition_s
    k = np.clip(np.floor(t / period).astype(int), 0, len(poses) - 1)
    local = t - k * period
    u = np.clip((local - hold_s) / transition_s, 0.0, 1.0) if transition_s > 0 else \
        np.zeros_like(t)
    u[(k >= len(poses) - 1) | (t < 0)] = 0.0
    s = u ** 3 * (10.0 - 15.0 * u + 6.0 * u * u)
    nxt = np.minimum(k + 1, len(poses) - 1)
    return poses[k] + s[:, None] * (poses[nxt] - poses[k])


def _equilibria(model, waypoints, check_stability: bool):
    """simulate_path on the distinct waypoints only (holds repeat them), back in order."""
    from cdpr_fk import simulation as sim
    uniq, first, inverse = np.unique(waypoints, axis=0, return_index=True, return_inverse=True)
    order = np.argsort(first)                       # time order of first appearance
    truth = sim.simulate_path(model, uniq[order], check_stability=check_stability)
    if not truth.valid.all():
        raise RuntimeError(f'{int((~truth.valid).sum())} lab waypoints are not valid equilibria')
    rank = np.empty(len(order), dtype=int)
    rank[order] = np.arange(len(order))
    idx = rank[inverse.reshape(-1)]
    return truth.poses[idx], truth.tensions[idx], truth.undeformed_lengths[idx]


def _true_robot(nominal, out_path: Path, robot_path, true_robot_path, perturb_seed, tolerances):
    """(robot the data come from, its file name for the sidecar or None)."""
    from cdpr_fk.nodes import sim_recording
    from cdpr_fk.robot import load_robot, save_robot
    if true_robot_path is not None:
        return load_robot(true_robot_path), str(true_robot_path)
    if perturb_seed is None:
        return nominal, None
    tol = {**sim_recording.DEFAULT_TOLERANCES, **(tolerances or {})}
    robot = sim_recording.perturbed_robot(nominal, tol, perturb_seed)
    true_file = out_path.with_name(out_path.stem + '_true_robot.yaml')
    save_robot(robot, true_file, header=(
        f'SIMULATED "true" robot of {out_path.name}: the nominal {Path(robot_path).name}\n'
        f'perturbed with seed {perturb_seed} and 1-sigma tolerances {tol}.\nNot a measured '
        'robot.'))
    return robot, true_file.name


def _tracker_readings(lab: LabImperfections, model, poses_at, rel0, duration, noise, rng):
    """Tracker stamps (ns), log times (ns), positions (M, 3), quaternions (M, 4), events."""
    from cdpr_fk.registration import platform_rotations, predict_tracker, Registration
    ref_ns = int(round(lab.session_start_s * 1e9))
    c0, d = lab.clock_offset_s, 1e-6 * lab.clock_drift_ppm
    first = (rel0 - lab.tracker_lead_s) * (1.0 + d) + c0        # tracker clock, rel. session
    count = int((duration + 2 * lab.tracker_lead_s) * lab.tracker_rate_hz) + 1
    stamps_ns = ref_ns + int(round(first * 1e9)) + np.round(
        np.arange(count) * 1e9 / lab.tracker_rate_hz).astype(np.int64)
    tau = ((stamps_ns - ref_ns) * 1e-9 - c0) / (1.0 + d)       # robot time, rel. session
    poses = poses_at(tau - rel0)
    reg = Registration(lab.base_from_tracker, lab.target_offset)
    y, q = predict_tracker(poses, reg)
    target = poses[:, :3] + platform_rotations(poses[:, 3:]) @ np.asarray(lab.target_offset)
    dist = np.linalg.norm(target - np.asarray(lab.base_from_tracker[:3]), axis=1)
    sigma = 0.5 * (noise.tracker_base_mpe + noise.tracker_distance_mpe * dist)
    y = y + rng.normal(size=y.shape) * sigma[:, None]
    if lab.quaternion == 'measured':
        from scipy.spatial.transform import Rotation
        tilt = rng.normal(size=y.shape) * math.radians(0.5 * noise.tracker_angle_mpe_deg)
        q = (Rotation.from_rotvec(tilt) * Rotation.from_quat(q)).as_quat()
    else:
        q = np.tile([0.0, 0.0, 0.0, 1.0 if lab.quaternion == 'identity' else 0.0], (count, 1))
    keep = np.ones(count, dtype=bool)
    gaps = []
    # one gap in each of ``dropouts`` equal parts of the recording (1 s kept at both ends)
    edges = np.linspace(1.0, max(duration - 1.0, 1.5), lab.dropouts + 1)
    for a, b in zip(edges[:-1], edges[1:]):
        length = rng.uniform(*lab.dropout_s)
        start = rel0 + rng.uniform(a, max(a, b - length))
        keep &= ~((tau >= start) & (tau < start + length))
        gaps.append([round(float(start - rel0), 4), round(float(length), 4)])
    idx = np.flatnonzero(keep)
    n_out = int(round(lab.outlier_per_mille * 1e-3 * len(idx)))
    bad = np.sort(rng.choice(idx, n_out, replace=False))
    direction = rng.normal(size=(n_out, 3))
    size = rng.uniform(*lab.outlier_size_m, n_out)
    y[bad] += direction / np.linalg.norm(direction, axis=1)[:, None] * size[:, None]
    log_ns = ref_ns + np.round(tau * 1e9).astype(np.int64)
    events = {'dropouts_s_from_start_and_length': gaps, 'outlier_readings': len(bad),
              'outlier_sizes_m': [round(float(v), 5) for v in size],
              'readings': int(keep.sum())}
    return stamps_ns[keep], log_ns[keep], y[keep], q[keep], events


def generate_lab(robot_path: str, out, lab: LabImperfections, noise, seed: int = 0,
                 poses: int = 30, hold: float = 0.5, transition: float = 1.0,
                 rate: float = 100.0, start_time: float | None = None, command: str = '',
                 true_robot_path=None, perturb_seed=None, tolerances=None,
                 wrench_topic: bool = False) -> dict:
    """
    Simulate a lab recording and write ``out`` (.mcap) and its sidecar; returns the sidecar.

    ``noise`` is cdpr_sim's :class:`~cdpr_fk.nodes.sim_recording.NoiseSettings` (its
    encoder, tracker and load-cell models apply whether or not ``enabled``).
    """
    from builtin_interfaces.msg import Time
    from geometry_msgs.msg import PoseStamped, WrenchStamped
    from sensor_msgs.msg import JointState

    from cdpr_fk.kinetostatics import KinetostaticModel
    from cdpr_fk.nodes import sim_recording
    from cdpr_fk.robot import load_robot
    from cdpr_msgs_py import conversions as conv
    from cdpr_msgs_py import mcap_io, topics

    if lab.quaternion not in QUATERNION_MODES:
        raise ValueError(f'lab quaternion {lab.quaternion!r} not one of {QUATERNION_MODES}')
    out = Path(out)
    start_time = lab.session_start_s if start_time is None else float(start_time)
    nominal = load_robot(robot_path)
    robot, true_ref = _true_robot(nominal, out, robot_path, true_robot_path, perturb_seed,
                                  tolerances)
    model = KinetostaticModel(robot)
    rng = np.random.default_rng(seed)
    drawn, _ = sim_recording.calibration_pose_waypoints(model, poses, seed, 1.0, 1.0, 0.0)
    duration = len(drawn) * (hold + transition) - transition
    n = int(round(duration * rate)) + 1
    t_enc = np.arange(n) / rate

    def poses_at(t):
        return smooth_pose_path(drawn, hold, transition, t)

    enc_poses, tensions, la = _equilibria(model, poses_at(t_enc), check_stability=True)
    q = noise.encoder_quantum
    positions = np.round((la - robot.length_offset) / q) * q / robot.length_per_unit
    ten_meas = tensions + rng.normal(0.0, 0.5 * noise.load_cell_mpe, tensions.shape)
    rel0 = start_time - lab.session_start_s

    def true_poses(t):
        return _equilibria(model, poses_at(t), check_stability=False)[0]

    stamps_ns, log_ns, y, quat, events = _tracker_readings(lab, model, true_poses, rel0,
                                                           duration, noise, rng)
    t0_ns = int(round(start_time * 1e9))
    enc_ns = t0_ns + np.round(t_enc * 1e9).astype(np.int64)
    base = robot.base_frame
    js, lc, pose_msg, wrench_msg = JointState(), JointState(), PoseStamped(), WrenchStamped()
    js.name, lc.name = list(robot.joint_names), list(robot.cable_names)
    lc.header.frame_id = base
    pose_msg.header.frame_id = 'laser_tracker'
    # (log time, 0 = robot sample k / 1 = tracker reading j, index), in log-time order
    queue = sorted([(int(v), 0, k) for k, v in enumerate(enc_ns)]
                   + [(int(v), 1, j) for j, v in enumerate(log_ns)])
    with mcap_io.McapWriter(out) as w:
        for when, kind, i in queue:
            if kind == 0:
                stamp = conv.ns_to_stamp(when, Time())
                if wrench_topic:
                    conv.array_to_wrench_stamped(model.gravity_wrench(enc_poses[i]), stamp,
                                                 base, wrench_msg)
                    w.add(topics.RECORDED_GRAVITY_WRENCH, wrench_msg, when)
                js.header.stamp = stamp
                js.position = [float(v) for v in positions[i]]
                w.add(topics.RECORDED_JOINT_STATES, js, when)
                lc.header.stamp = stamp
                lc.effort = [float(v) for v in ten_meas[i]]
                w.add(topics.LOAD_CELLS_TENSIONS, lc, when)
            else:
                pose_msg.header.stamp = conv.ns_to_stamp(int(stamps_ns[i]), Time())
                p, o = pose_msg.pose.position, pose_msg.pose.orientation
                p.x, p.y, p.z = (float(v) for v in y[i])
                o.x, o.y, o.z, o.w = (float(v) for v in quat[i])
                w.add(topics.LASER_TRACKER_POSE, pose_msg, when)
        count = w.message_count
    sidecar = _sidecar(out, nominal, robot, true_ref, lab, noise, events, command, seed, poses,
                       hold, transition, rate, n, count, start_time, wrench_topic)
    out.with_suffix('.yaml').write_text(
        '# Sidecar of a SIMULATED cdpr_fk lab recording (no hardware data).\n'
        + yaml.safe_dump(sidecar, sort_keys=False, default_flow_style=None, width=100))
    return sidecar


def _sidecar(out, nominal, robot, true_ref, lab, noise, events, command, seed, poses, hold,
             transition, rate, n, count, start_time, wrench_topic) -> dict:
    from cdpr_msgs_py import topics
    repo = Path(__file__).resolve().parents[3]
    rp = Path(nominal.source).resolve()
    robot_ref = str(rp.relative_to(repo)) if rp.is_relative_to(repo) else str(rp)
    imperfections = {k: (list(v) if isinstance(v, tuple) else v) for k, v in asdict(lab).items()}
    tracker_noise = {**noise.as_dict()['laser_tracker'],
                     'position_m': 'the tracker frame origin (base_from_tracker x, y, z)'}
    names = [topics.RECORDED_JOINT_STATES, topics.LASER_TRACKER_POSE, topics.LOAD_CELLS_TENSIONS]
    if wrench_topic:
        names.insert(0, topics.RECORDED_GRAVITY_WRENCH)
    return {
        'simulated': True,
        'note': 'Generated by cdpr_sim --lab from the robot model; NOT hardware data.',
        'recording': out.name, 'robot_file': robot_ref, 'robot_name': robot.name,
        'true_robot_file': true_ref,
        'true_robot': ('the data come from this robot file, which differs from robot_file '
                       '(model error as on hardware)' if true_ref else
                       'none: the data come from robot_file itself'),
        'gravity_wrench_topic': bool(wrench_topic),
        'generator': {'command': command, 'module': 'cdpr_fk.nodes.sim_lab'},
        'path': 'lab: random static poses, quintic transitions',
        'path_settings': {'poses': poses, 'hold_s': hold, 'transition_s': transition,
                          'draw': 'as calibration-poses (uniform box +-0.4 x +-0.3 m, z '
                                  '0.75..1.45 m, yaw +-0.04 rad)'},
        'protocol': 'gravity', 'rate_hz': float(rate), 'seed': int(seed),
        'noise': {**noise.as_dict(), 'laser_tracker': tracker_noise},
        'lab': {
            'imperfections': imperfections,
            'truth_registration': {
                'base_from_tracker': [float(v) for v in lab.base_from_tracker],
                'target_offset': [float(v) for v in lab.target_offset],
                'clock_offset_s': lab.clock_offset_at(start_time),
                'clock_drift_ppm': lab.clock_drift_ppm,
                'clock_reference': 'the first encoder stamp of this recording',
            },
            'events': events,
            'tracker_frame_id': 'laser_tracker',
        },
        'samples': int(n), 'tracker_readings': events['readings'], 'messages': int(count),
        'duration_s': float((n - 1) / rate), 'start_time_s': float(start_time),
        'topics': {t: (topics.RECORDED_TYPES[t]) for t in names},
        'stamps': 'encoders, load cells (and wrench): the robot clock = MCAP log time; '
                  '/laser_tracker/pose: the tracker clock, logged at the robot time it was taken',
    }


def run(args, robot_path: str, noise, tolerances: dict, command: str) -> int:
    """cdpr_sim's dispatch for ``--lab``: generate, print one line; the exit code."""
    lab = LabImperfections(tracker_rate_hz=args.tracker_rate, quaternion=args.lab_quaternion)
    noise = dataclasses.replace(noise, enabled=True)   # a lab's sensors are never perfect
    try:
        side = generate_lab(robot_path, args.out, lab, noise, seed=args.seed, poses=args.poses,
                            hold=args.hold, transition=args.transition, rate=args.rate or 100.0,
                            start_time=args.start_time, command=command,
                            true_robot_path=args.true_robot, perturb_seed=args.perturb_seed,
                            tolerances=tolerances, wrench_topic=args.wrench_topic)
    except Exception as exc:
        print(f'cdpr_sim: error: {exc.__class__.__name__}: {exc}', file=sys.stderr)
        return 1
    print(f"wrote {args.out}: {side['samples']} encoder samples, {side['tracker_readings']} "
          f"tracker readings, {side['duration_s']:.1f} s (simulated lab recording; sidecar "
          f"{Path(args.out).with_suffix('.yaml')})")
    return 0

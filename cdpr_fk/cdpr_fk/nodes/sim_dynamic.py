"""
cdpr_sim --dynamics: a SIMULATED recording of the moving platform (MCAP + sidecar YAML).

The platform is a rigid body on elastic, damped cables (:mod:`cdpr_fk.dynamics`),
driven by winch lengths: the static inverse model of a path (``--start``,
``--move``, ``--circle``: what a simple controller commands) or a given
length history (``--lengths FILE``, CSV or NPZ). It is integrated by
:mod:`cdpr_fk.dynamic_simulation` (RK4, ``--sim-step``, default 0.1 ms) and
sampled at ``--rate`` (default 1 kHz). Per sample, all with the same
``header.stamp`` (= MCAP log time), in this order:

* ``/cdpr/gravity_wrench`` (unless ``--no-wrench-topic``): the weight, base frame;
* ``/cdpr/imu`` (sensor_msgs/Imu, the robot file's ``imu`` frame; only with a
  mount): specific force and angular rate (REP 145), covariances = the noise
  variances (0: unknown), orientation not provided; before the encoders, so
  that a node has it when the encoder message of the same stamp arrives;
* ``/cdpr/joint_states``: encoder positions from the undeformed lengths;
* ``/laser_tracker/pose`` (base frame) and ``/laser_tracker/twist``
  (geometry_msgs/TwistStamped, base frame: velocity of P and omega, exact);
* ``/load_cells/tensions`` (effort by cable name): the Kelvin-Voigt tensions
  through the load-cell gain and offset.

Sensor models: ``--noise`` as for the static recordings (encoder quantization,
length-offset errors, tracker pose noise, load-cell noise); the IMU's white
noise and bias by ``--imu-accel-noise``/``--imu-gyro-noise`` (standard
deviations) and ``--imu-accel-bias``/``--imu-gyro-bias``, whatever ``--noise``
says. ``--mismatch inertia=0.1 --mismatch damping=0.5`` also writes
``<name>_mismatched_robot.yaml``: the robot file with those relative errors,
for an estimator given a wrong model (the data come from ``--robot``).
"""
from __future__ import annotations

from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np
import yaml

DEFAULT_RATE = 1000.0                 # Hz
DEFAULT_START = (0.0, 0.0, 1.0, 0.0)  # x, y (from the exit points' centre), z (m), yaw (rad)
MISMATCH_KINDS = ('inertia', 'damping', 'mass')


@dataclass
class ImuNoise:
    """White noise (standard deviations) and constant bias of the platform IMU."""

    accel_std: float = 0.0                 # m/s^2
    gyro_std: float = 0.0                  # rad/s
    accel_bias: tuple = (0.0, 0.0, 0.0)    # m/s^2, IMU frame
    gyro_bias: tuple = (0.0, 0.0, 0.0)     # rad/s, IMU frame

    def as_dict(self) -> dict:
        return {'model': 'white Gaussian per axis + constant bias, IMU frame; '
                         'message covariance = std^2 (0 = unknown)',
                'accel_std_m_s2': self.accel_std, 'gyro_std_rad_s': self.gyro_std,
                'accel_bias_m_s2': [float(v) for v in self.accel_bias],
                'gyro_bias_rad_s': [float(v) for v in self.gyro_bias]}


@dataclass
class Scenario:
    """What drives the platform and how it starts (see :func:`add_arguments`)."""

    duration: float = 5.0
    start: tuple = DEFAULT_START
    moves: list = field(default_factory=list)
    circles: list = field(default_factory=list)
    lengths_file: str | None = None
    initial_offset: tuple = (0.0,) * 6
    initial_twist: tuple = (0.0,) * 6
    step: float = 1e-4

    def as_dict(self) -> dict:
        out = {'duration_s': self.duration, 'integrator': 'RK4, fixed step',
               'step_s': self.step, 'initial_offset': [float(v) for v in self.initial_offset],
               'initial_twist': [float(v) for v in self.initial_twist]}
        if self.lengths_file is not None:
            out['commands'] = f'length history {self.lengths_file}, natural cubic spline'
            return out
        from cdpr_fk.dynamic_simulation import COMMAND_RESOLUTION
        out.update({
            'commands': 'static inverse model of the path (gravity; roll and pitch solved), '
                        f'rounded to {COMMAND_RESOLUTION} m, natural cubic spline between them',
            'start_xyz_yaw_relative_to_centre': [float(v) for v in self.start],
            'moves': [{'displacement_m': list(map(float, m.displacement)),
                       'duration_s': m.duration, 'start_s': m.start} for m in self.moves],
            'circles': [{'radius_m': c.radius, 'frequency_hz': c.frequency, 'start_s': c.start,
                         'ramp_s': c.ramp, 'duration_s': c.duration} for c in self.circles]})
        return out


def add_arguments(ap) -> None:
    """Add the ``--dynamics`` options to cdpr_sim's argument parser."""
    g = ap.add_argument_group('moving platform (--dynamics; rate default 1000 Hz)')
    g.add_argument('--dynamics', action='store_true',
                   help='simulate the rigid platform driven by winch lengths '
                        '(the robot file needs platform.inertia)')
    g.add_argument('--duration', type=float, default=5.0, help='s (default 5)')
    g.add_argument('--start', type=float, nargs=4, default=DEFAULT_START,
                   metavar=('X', 'Y', 'Z', 'YAW'),
                   help='start pose: x, y from the centre of the exit points, z (m), yaw (rad)')
    g.add_argument('--move', type=float, nargs=5, action='append', default=[],
                   metavar=('DX', 'DY', 'DZ', 'DURATION', 'START'),
                   help='minimum-jerk move of P (m) over DURATION s from START s (repeatable)')
    g.add_argument('--circle', type=float, nargs=5, action='append', default=[],
                   metavar=('RADIUS', 'FREQUENCY', 'START', 'RAMP', 'DURATION'),
                   help='horizontal circle (m, Hz) from START s, amplitude ramped over RAMP s, '
                        'ramped down at the end of DURATION s (0: to the end; repeatable)')
    g.add_argument('--lengths', default=None, metavar='FILE',
                   help='drive by a length history instead of a path: CSV (time, one column '
                        'per cable name) or NPZ (time, lengths), s and m')
    g.add_argument('--initial-offset', type=float, nargs=6, default=(0.0,) * 6,
                   metavar=('X', 'Y', 'Z', 'ROLL', 'PITCH', 'YAW'),
                   help='start this far (m, rad) from the static equilibrium')
    g.add_argument('--initial-twist', type=float, nargs=6, default=(0.0,) * 6,
                   metavar=('VX', 'VY', 'VZ', 'WX', 'WY', 'WZ'),
                   help='initial twist [v_P; omega], base frame (m/s, rad/s): start mid-swing')
    g.add_argument('--sim-step', type=float, default=1e-4, help='RK4 step, s (default 1e-4)')
    g.add_argument('--imu-accel-noise', type=float, default=0.0, help='m/s^2 std (default 0)')
    g.add_argument('--imu-gyro-noise', type=float, default=0.0, help='rad/s std (default 0)')
    g.add_argument('--imu-accel-bias', type=float, nargs=3, default=(0.0, 0.0, 0.0),
                   metavar=('X', 'Y', 'Z'), help='m/s^2, IMU frame')
    g.add_argument('--imu-gyro-bias', type=float, nargs=3, default=(0.0, 0.0, 0.0),
                   metavar=('X', 'Y', 'Z'), help='rad/s, IMU frame')
    g.add_argument('--mismatch', action='append', default=[], metavar='KIND=FRACTION',
                   help='also write <name>_mismatched_robot.yaml with KIND (inertia, damping, '
                        'mass) scaled by 1 + FRACTION (repeatable)')


def run(args, robot_path: str, noise, command: str) -> int:
    """Run ``cdpr_sim --dynamics`` from parsed arguments; returns the exit code."""
    import sys
    from cdpr_fk.dynamic_simulation import Circle, Move
    try:
        mismatch = _parse_mismatch(args.mismatch)
        _refuse_static_options(args)
        if args.lengths and (args.move or args.circle):
            raise ValueError('--lengths drives the platform by itself: no --move or --circle')
        scenario = Scenario(duration=args.duration, start=tuple(args.start),
                            moves=[Move(tuple(m[:3]), m[3], m[4]) for m in args.move],
                            circles=[Circle(*c[:4], duration=c[4]) for c in args.circle],
                            lengths_file=args.lengths, initial_offset=tuple(args.initial_offset),
                            initial_twist=tuple(args.initial_twist), step=args.sim_step)
        imu_noise = ImuNoise(args.imu_accel_noise, args.imu_gyro_noise,
                             tuple(args.imu_accel_bias), tuple(args.imu_gyro_bias))
        side = generate(robot_path, scenario, out=args.out, rate=args.rate or DEFAULT_RATE,
                        seed=args.seed, noise=noise, imu_noise=imu_noise,
                        wrench_topic=args.wrench_topic, start_time=args.start_time,
                        command=command, mismatch=mismatch)
    except Exception as exc:
        print(f'cdpr_sim: error: {exc.__class__.__name__}: {exc}', file=sys.stderr)
        return 1
    print(f"wrote {args.out}: {side['samples']} samples, {side['messages']} messages, "
          f"{side['duration_s']:.1f} s, {side['slack']['samples']} samples with a slack cable "
          f"(simulated; sidecar {Path(args.out).with_suffix('.yaml')})")
    return 0


def _refuse_static_options(args) -> None:
    """Raise ValueError for options of the static recordings that --dynamics would ignore."""
    from cdpr_fk.nodes import sim_sensors
    given = [name for name, value in (('--true-robot', args.true_robot),
                                      ('--perturb-seed', args.perturb_seed),
                                      ('--tolerance', args.tolerance))
             if value not in (None, [], '')]       # --perturb-seed 0 is given too
    if sim_sensors.requested(args):
        given.append('the static sensor options (--imu, --pose-box, load-cell perturbations)')
    if given:
        raise ValueError(f'--dynamics does not take {", ".join(given)} (model error: --mismatch)')


def _parse_mismatch(items) -> dict:
    out = {}
    for item in items:
        kind, _, value = item.partition('=')
        if kind not in MISMATCH_KINDS:
            raise ValueError(f'--mismatch {item}: unknown kind {kind!r} '
                             f'(known: {", ".join(MISMATCH_KINDS)})')
        try:
            out[kind] = float(value)
        except ValueError:
            raise ValueError(f'--mismatch {item}: {value!r} is not a number') from None
    return out


def _truth(robot, scenario: Scenario, rate: float):
    """Simulate; return (model, trajectory, static poses or None, modes (Hz), rounding margin)."""
    from cdpr_fk import dynamic_simulation as ds
    from cdpr_fk.dynamics import RigidBodyModel
    model = RigidBodyModel(robot)
    static = margin = None
    if scenario.lengths_file is not None:
        times, lengths = ds.load_length_history(scenario.lengths_file, robot.cable_names)
        t0 = float(times[0])
        x0 = ds.rest_state(model, lengths[0])
    else:
        t0 = 0.0
        times = np.arange(int(round(scenario.duration * rate)) + 1) / rate
        centre = model.kinetostatics.exit_points[:, :2].mean(axis=0)
        x, y, z, yaw = scenario.start
        start = np.array([centre[0] + x, centre[1] + y, z, 0.0, 0.0, yaw])
        waypoints = ds.path_waypoints(times, start, scenario.moves, scenario.circles)
        lengths, path = ds.static_commands(model, waypoints)
        static = path.poses
        margin = ds.rounding_margin(path.undeformed_lengths)
        x0 = ds.rest_state(model, lengths[0], path.poses[0])
    modes = _linear_modes(model, x0, lengths[0])
    x0 = x0 + np.concatenate([scenario.initial_offset, scenario.initial_twist])
    traj = ds.simulate(model, ds.LengthInput.from_samples(times, lengths), x0,
                       scenario.duration, rate=rate, step=scenario.step, t0=t0)
    if traj.degenerate_cable >= 0:
        raise ValueError(f'cable {robot.cable_names[traj.degenerate_cable]}: the pulley '
                         'geometry went degenerate during the motion')
    return model, traj, static, modes, margin


def _linear_modes(model, state, lengths) -> list:
    """Return the frequencies (Hz) of the linearized motion about the rest state, ascending."""
    _, A, _ = model.state_derivative(state, lengths, jacobian=True)
    ev = np.linalg.eigvals(A[:, :12])
    return sorted({round(float(abs(e.imag)) / (2 * np.pi), 3) for e in ev if e.imag > 0})


def _slack_episodes(times, tensions, names) -> list:
    """Return [[start s, duration s, cable names]] of the runs of samples with a slack cable."""
    slack = tensions <= 0.0
    any_slack = np.concatenate([[False], slack.any(axis=1), [False]])
    edges = np.flatnonzero(np.diff(any_slack.astype(int)))
    out = []
    for a, b in zip(edges[::2], edges[1::2]):
        cables = [names[i] for i in np.flatnonzero(slack[a:b].any(axis=0))]
        out.append([round(float(times[a]), 6), round(float(times[b - 1] - times[a]) + 0.0, 6),
                    cables])
    return out


def _write_mismatched(robot, mismatch: dict, out: Path) -> str | None:
    if not mismatch:
        return None
    from cdpr_fk.robot import save_robot
    scale = {k: 1.0 + v for k, v in mismatch.items()}
    wrong = replace(robot, inertia=robot.inertia * scale.get('inertia', 1.0),
                    damping=robot.damping * scale.get('damping', 1.0),
                    mass=robot.mass * scale.get('mass', 1.0))
    path = out.with_name(out.stem + '_mismatched_robot.yaml')
    save_robot(wrong, path, header=(
        f'SIMULATED model error for {out.name}: {Path(robot.source).name} with relative '
        f'errors {mismatch}\n(value x (1 + error)). The recording comes from the exact robot; '
        'give this file to the estimator.'))
    return path.name


def generate(robot_path: str, scenario: Scenario, out, rate: float = DEFAULT_RATE,
             seed: int = 0, noise=None, imu_noise: ImuNoise | None = None,
             wrench_topic: bool = True, start_time: float = 1_700_000_000.0,
             command: str | None = None, mismatch: dict | None = None) -> dict:
    """Simulate and write ``out`` (.mcap) plus its sidecar ``.yaml``; returns the sidecar dict."""
    from cdpr_fk.nodes.sim_recording import NoiseSettings
    from cdpr_fk.robot import load_robot
    noise = noise or NoiseSettings()
    imu_noise = imu_noise or ImuNoise()
    robot = load_robot(robot_path)
    out = Path(out)
    model, traj, static, modes, margin = _truth(robot, scenario, rate)
    measured = _sensors(robot, traj, noise, imu_noise, np.random.default_rng(seed))
    count, topics_written = _write(out, robot, traj, measured, model, noise, imu_noise,
                                   wrench_topic, start_time)
    mismatched = _write_mismatched(robot, mismatch or {}, out)
    episodes = _slack_episodes(traj.times, traj.tensions, robot.cable_names)
    sidecar = {
        'simulated': True,
        'note': 'Generated by cdpr_sim --dynamics from the rigid-body model; NOT hardware data.',
        'recording': out.name,
        'robot_file': _repo_relative(robot.source),
        'robot_name': robot.name,
        'true_robot_file': None,
        'true_robot': 'none: the data come from robot_file itself',
        'estimator_robot_file': mismatched,
        'model_error': ({k: f'{v:+.0%}' for k, v in mismatch.items()} if mismatch else None),
        'gravity_wrench_topic': bool(wrench_topic),
        'generator': {'command': command or '', 'module': 'cdpr_fk.nodes.sim_dynamic'},
        'path': 'dynamic',
        'dynamics': {**scenario.as_dict(), 'command_rounding_margin_m': margin},
        'linear_modes_at_start_hz': modes,
        'rate_hz': float(rate),
        'seed': int(seed),
        'noise': {**noise.as_dict(), 'imu': imu_noise.as_dict()},
        'length_offset_errors_m': measured['offset_errors'].tolist(),
        'samples': int(len(traj.times)),
        'messages': int(count),
        'duration_s': float(traj.times[-1] - traj.times[0]),
        'start_time_s': float(start_time),
        'slack': {'samples': int(traj.slack_samples().sum()), 'episodes': episodes},
        'max_static_pose_deviation': (_deviation(traj.poses, static) if static is not None
                                      else None),
        'topics': topics_written,
        'stamps': 'the messages of a sample share header.stamp = MCAP log time; in order '
                  'gravity_wrench, imu, joint_states, tracker pose, tracker twist, load cells',
    }
    out.with_suffix('.yaml').write_text(
        '# Sidecar of a SIMULATED cdpr_fk recording (no hardware data).\n'
        + yaml.safe_dump(sidecar, sort_keys=False, default_flow_style=None, width=100))
    return sidecar


def _deviation(poses, static) -> dict:
    """Return the largest distance (mm) and angle (deg) between the true and commanded poses."""
    d = poses - static
    return {'position_mm': round(float(1e3 * np.sqrt((d[:, :3] ** 2).sum(axis=1)).max()), 3),
            'angle_deg': round(float(np.degrees(np.abs(d[:, 3:]).max())), 3)}


def _repo_relative(source: str) -> str:
    repo = Path(__file__).resolve().parents[3]
    path = Path(source).resolve()
    try:
        return str(path.relative_to(repo))
    except ValueError:
        return str(path)


def _sensors(robot, traj, noise, imu_noise: ImuNoise, rng) -> dict:
    """Return the measured values per sample (encoders, tracker pose, load cells, IMU)."""
    from cdpr_fk.sensors import load_cell_reading
    n, m = len(traj.times), robot.num_cables
    enc_len = traj.lengths - robot.length_offset
    offset_errors = np.zeros(m)
    poses = traj.poses.copy()
    tensions = load_cell_reading(traj.tensions, robot.load_cell_gain, robot.load_cell_offset)
    if noise.enabled:
        if noise.length_offset_sigma > 0:
            offset_errors = rng.normal(0.0, noise.length_offset_sigma, m)
        q = noise.encoder_quantum
        enc_len = np.round((enc_len + offset_errors) / q) * q
        d = traj.poses[:, :3] - np.asarray(noise.tracker_position, dtype=float)
        dist = np.sqrt(d[:, 0] * d[:, 0] + d[:, 1] * d[:, 1] + d[:, 2] * d[:, 2])
        sigma = 0.5 * (noise.tracker_base_mpe + noise.tracker_distance_mpe * dist)
        poses[:, :3] += rng.normal(size=(n, 3)) * sigma[:, None]
        poses[:, 3:] += rng.normal(size=(n, 3)) * (0.5 * noise.tracker_angle_mpe_deg
                                                   * np.pi / 180.0)
        tensions = tensions + rng.normal(0.0, 0.5 * noise.load_cell_mpe, tensions.shape)
    imu = None
    if traj.imu is not None:
        imu = traj.imu.copy()
        imu[:, :3] += np.asarray(imu_noise.accel_bias, dtype=float)
        imu[:, 3:] += np.asarray(imu_noise.gyro_bias, dtype=float)
        if imu_noise.accel_std > 0:
            imu[:, :3] += rng.normal(0.0, imu_noise.accel_std, (n, 3))
        if imu_noise.gyro_std > 0:
            imu[:, 3:] += rng.normal(0.0, imu_noise.gyro_std, (n, 3))
    return {'positions': enc_len / robot.length_per_unit, 'poses': poses, 'tensions': tensions,
            'imu': imu, 'offset_errors': offset_errors}


def _write(out: Path, robot, traj, measured, model, noise, imu_noise, wrench_topic,
           start_time) -> tuple[int, dict]:
    """Write the MCAP; return (message count, {topic: type})."""
    from builtin_interfaces.msg import Time
    from geometry_msgs.msg import PoseStamped, WrenchStamped
    from sensor_msgs.msg import JointState

    from cdpr_msgs_py import conversions as conv
    from cdpr_msgs_py import mcap_io, motion, topics
    base = robot.base_frame
    weight = model.kinetostatics.gravity_wrench(None)
    wrench_msg, js, pose_msg, lc = WrenchStamped(), JointState(), PoseStamped(), JointState()
    js.name = list(robot.joint_names)
    lc.name = list(robot.cable_names)
    lc.header.frame_id = base
    twist_msg = motion.make_twist_stamped(base)
    imu_msg = None
    if measured['imu'] is not None:
        imu_msg = motion.make_imu_message(
            robot.imu.frame_id, imu_noise.accel_std ** 2 if imu_noise.accel_std > 0 else None,
            imu_noise.gyro_std ** 2 if imu_noise.gyro_std > 0 else None)
    t0_ns = int(round(start_time * 1e9))
    start = traj.times[0]
    written = {}
    with mcap_io.McapWriter(out) as w:
        def add(topic, msg):
            w.add(topic, msg, t_ns)
            written.setdefault(topic, mcap_io.type_name_of(msg))
        for k in range(len(traj.times)):
            t_ns = t0_ns + int(round((traj.times[k] - start) * 1e9))
            stamp = conv.ns_to_stamp(t_ns, Time())
            if wrench_topic:
                conv.array_to_wrench_stamped(weight, stamp=stamp, frame_id=base, out=wrench_msg)
                add(topics.RECORDED_GRAVITY_WRENCH, wrench_msg)
            if imu_msg is not None:
                motion.fill_imu_message(imu_msg, measured['imu'][k, :3], measured['imu'][k, 3:],
                                        stamp=stamp)
                add(topics.RECORDED_IMU, imu_msg)
            js.header.stamp = stamp
            js.position = [float(v) for v in measured['positions'][k]]
            add(topics.RECORDED_JOINT_STATES, js)
            conv.pose_to_pose_stamped(measured['poses'][k], stamp=stamp, frame_id=base,
                                      out=pose_msg)
            add(topics.LASER_TRACKER_POSE, pose_msg)
            motion.twist_to_twist_stamped(traj.twists[k], stamp=stamp, out=twist_msg)
            add(topics.LASER_TRACKER_TWIST, twist_msg)
            lc.header.stamp = stamp
            lc.effort = [float(v) for v in measured['tensions'][k]]
            add(topics.LOAD_CELLS_TENSIONS, lc)
        count = w.message_count
    return count, written

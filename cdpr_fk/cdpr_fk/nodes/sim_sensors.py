"""
cdpr_sim's robot sensors at rest: an inclinometer on ``/cdpr/imu`` and load cells with errors.

A real under-actuated robot (UNIBO's kind) has no laser tracker but redundant
sensors of its own; this module simulates them on static holds, from the same
ground truth as the rest of ``cdpr_sim`` (:mod:`cdpr_fk.simulation`). It runs
when any of its options is given (:func:`requested`); ``cdpr_sim``
(:mod:`cdpr_fk.nodes.sim_recording`) dispatches to :func:`main`.

Per sample, all with one ``header.stamp`` (= MCAP log time), in this order:

* ``/cdpr/gravity_wrench`` unless ``--no-wrench-topic`` (the true robot's weight);
* ``/cdpr/joint_states``: winch encoders (quantized as ``cdpr_sim --noise`` does);
* ``/cdpr/imu`` (``--imu``, sensor_msgs/Imu, the robot file's ``imu.frame_id``): a
  dual-axis **inclinometer** at the TRUE robot's mount. It measures the IMU
  frame's roll and pitch against gravity, ``tilt_angles(g up_in_imu(...))``
  (:mod:`cdpr_fk.sensors`), plus Gaussian noise per angle (``--imu-tilt-std``).
  Published as REP 145 asks: ``linear_acceleration`` = the specific force
  ``g [-sin p, sin r cos p, cos r cos p]`` of the *measured* angles (the same
  reading, not a second one: fuse one of the two), covariance ``(g sigma)^2`` on
  the diagonal; ``orientation`` = ``Rz(0) Ry(p) Rx(r)`` (roll and pitch of the
  IMU frame against the level frame that shares its heading), covariance
  ``diag(sigma^2, sigma^2, YAW_UNKNOWN_VARIANCE)``: **yaw is unknown** (an
  inclinometer cannot see it; the quaternion's yaw is 0 with variance 1e6 rad^2);
  ``angular_velocity`` zero, covariance element 0 = -1: **not provided**;
* ``/laser_tracker/pose``: the TRUE pose without noise. The robot has no
  tracker: this is simulation truth, recorded only to score estimates (the
  sidecar says so);
* ``/load_cells/tensions`` (JointState, effort by cable name): what the load
  cells read, ``gain t + offset`` with the TRUE robot's ``load_cell_gain`` /
  ``load_cell_offset`` plus Gaussian noise (sigma = ``--load-cell-mpe`` / 2), not the
  tensions themselves.

Model error (with ``--perturb-seed``): the geometry, mass and centre of mass
of the true robot are the nominal perturbed as ``cdpr_sim`` does
(:func:`cdpr_fk.nodes.sim_recording.perturbed_robot`, ``--tolerance``); this
module then draws, from its own generator seeded by the same seed, the load
cells' gains ``1 + bias + N(0, sigma)`` and offsets ``N(0, sigma)`` and the IMU
mount error (roll, pitch, yaw each ``N(0, sigma)``), and writes that robot
beside the recording (``<name>_true_robot.yaml``). Swivel encoders are not
modelled.
"""
from __future__ import annotations

import argparse
import dataclasses
import math
from pathlib import Path
import sys

import numpy as np
import yaml

#: Variance (rad^2) of the orientation's yaw in an inclinometer's Imu: "not observed".
YAW_UNKNOWN_VARIANCE = 1.0e6
#: An Imu covariance whose element 0 is this says the field is not provided (REP 145).
NOT_PROVIDED = -1.0
#: Largest tilt (deg) of a simulated working pose: beyond it the truth is on a wrong branch.
MAX_TRUE_TILT_DEG = 45.0
#: Paths this module simulates (static holds).
SENSOR_PATHS = ('calibration-poses', 'static-poses')


@dataclasses.dataclass(frozen=True)
class SensorSettings:
    """The options of this module (units in the names; angles in deg as on the command line)."""

    imu: bool = False
    imu_tilt_std_deg: float = 0.02
    imu_mount_sigma_deg: float = 0.0
    load_cell_gain_bias: float = 0.0
    load_cell_gain_sigma: float = 0.0
    load_cell_offset_sigma_n: float = 0.0
    pose_box: tuple | None = None   # (half x m, half y m, z min m, z max m, yaw max rad)

    @classmethod
    def from_args(cls, args) -> 'SensorSettings':
        return cls(imu=args.imu, imu_tilt_std_deg=args.imu_tilt_std,
                   imu_mount_sigma_deg=args.imu_mount_sigma,
                   load_cell_gain_bias=args.load_cell_gain_bias,
                   load_cell_gain_sigma=args.load_cell_gain_sigma,
                   load_cell_offset_sigma_n=args.load_cell_offset_sigma,
                   pose_box=None if args.pose_box is None else tuple(args.pose_box))

    @property
    def perturbs_sensors(self) -> bool:
        return bool(self.imu_mount_sigma_deg or self.load_cell_gain_bias
                    or self.load_cell_gain_sigma or self.load_cell_offset_sigma_n)


def add_arguments(ap: argparse.ArgumentParser) -> None:
    """Add this module's options to cdpr_sim's parser (any of them selects this module)."""
    g = ap.add_argument_group('robot sensors at rest (inclinometer, load cells with errors)')
    g.add_argument('--imu', action='store_true',
                   help="record /cdpr/imu: an inclinometer at the robot file's imu mount")
    g.add_argument('--imu-tilt-std', type=float, default=0.02, metavar='DEG',
                   help='inclinometer noise per angle, 1 sigma, deg (default 0.02; with --noise)')
    g.add_argument('--imu-mount-sigma', type=float, default=0.0, metavar='DEG',
                   help='with --perturb-seed: true IMU mount error, roll/pitch/yaw 1 sigma, deg')
    g.add_argument('--load-cell-gain-bias', type=float, default=0.0,
                   help='with --perturb-seed: mean true load-cell gain minus 1 (default 0)')
    g.add_argument('--load-cell-gain-sigma', type=float, default=0.0,
                   help='with --perturb-seed: true load-cell gain spread, 1 sigma (default 0)')
    g.add_argument('--load-cell-offset-sigma', type=float, default=0.0, metavar='N',
                   help='with --perturb-seed: true load-cell offset, 1 sigma, N (default 0)')
    g.add_argument('--pose-box', type=float, nargs=5, default=None,
                   metavar=('HALF_X', 'HALF_Y', 'Z_MIN', 'Z_MAX', 'YAW_MAX'),
                   help='calibration-poses: draw box around the centre of the exit points '
                        '(m, m, m, m, rad; default the CRAFT-like box)')


def requested(args) -> bool:
    """Tell whether cdpr_sim's arguments ask for this module."""
    s = SensorSettings.from_args(args)
    return s.imu or s.perturbs_sensors or s.pose_box is not None


def perturb_sensors(robot, settings: SensorSettings, seed: int):
    """
    Return ``robot`` with its load cells' gains/offsets and IMU mount drawn around nominal.

    From a generator of its own (seeded by ``seed``), so the geometric
    perturbation of the same seed is unchanged by these options.
    """
    from cdpr_fk.robot import ImuMount
    rng = np.random.default_rng((int(seed), 16))
    m = robot.num_cables
    gain = (robot.load_cell_gain + settings.load_cell_gain_bias
            + settings.load_cell_gain_sigma * rng.standard_normal(m))
    offset = robot.load_cell_offset + settings.load_cell_offset_sigma_n * rng.standard_normal(m)
    mount_error = np.radians(settings.imu_mount_sigma_deg) * rng.standard_normal(3)
    imu = robot.imu
    if imu is not None:
        imu = ImuMount(frame_id=imu.frame_id, position=np.array(imu.position),
                       orientation=np.asarray(imu.orientation) + mount_error)
    return dataclasses.replace(robot, load_cell_gain=gain, load_cell_offset=offset, imu=imu)


def inclinometer_readings(poses, mount_orientation, tilt_std: float, rng, gravity: float):
    """
    Return what the inclinometer reads at true platform poses (N, 6) through its true mount.

    Returns (roll_pitch (N, 2) rad, specific_force (N, 3) m/s^2), IMU frame;
    ``tilt_std`` (rad) is the noise per angle (0: exact).
    """
    from cdpr_fk.sensors import mount_rotation, tilt_angles, up_in_imu
    r_mount = mount_rotation(mount_orientation)
    angles = np.array([tilt_angles(up_in_imu(p[3:6], r_mount)) for p in poses])
    if tilt_std > 0.0:
        angles = angles + tilt_std * rng.standard_normal(angles.shape)
    roll, pitch = angles[:, 0], angles[:, 1]
    force = gravity * np.stack([-np.sin(pitch), np.sin(roll) * np.cos(pitch),
                                np.cos(roll) * np.cos(pitch)], axis=1)
    return angles, force


def inclinometer_template(frame_id: str, tilt_std: float, gravity: float):
    """Imu message with the inclinometer's covariances (see the module doc)."""
    from cdpr_msgs_py.motion import make_imu_message
    var = tilt_std ** 2
    msg = make_imu_message(frame_id, specific_force_variance=(gravity * tilt_std) ** 2,
                           orientation_variance=[var, var, YAW_UNKNOWN_VARIANCE])
    msg.angular_velocity_covariance[0] = NOT_PROVIDED
    return msg


def load_cell_readings(tensions, robot, sigma: float, rng):
    """Load-cell readings (N, m) of tensions (N, m) through ``robot``'s gains and offsets."""
    from cdpr_fk.sensors import load_cell_reading
    readings = load_cell_reading(tensions, robot.load_cell_gain, robot.load_cell_offset)
    if sigma > 0.0:
        readings = readings + rng.normal(0.0, sigma, readings.shape)
    return readings


def implied_mass(model, poses, readings) -> np.ndarray:
    """Mass (kg) that load-cell readings (N, m) imply at poses (N, 6): sum t_i u_i,z / g."""
    up = np.array([model.cable_geometry(p)[2][:, 2] for p in poses])   # u_i points C_i -> B_i
    return -np.sum(np.asarray(readings) * up, axis=1) / model.robot.gravity


def _waypoints(model, path: str, settings: SensorSettings, count: int, seed: int, rate: float,
               hold: float, transition: float):
    from cdpr_fk.nodes import sim_recording as rec
    if path == 'static-poses':
        return rec.static_pose_waypoints(model, rate, hold, transition)
    if path != 'calibration-poses':
        raise ValueError(f'the sensor options simulate static holds: --path '
                         f'{" or ".join(SENSOR_PATHS)}, not {path!r}')
    box = {}
    if settings.pose_box is not None:
        hx, hy, z0, z1, yaw = settings.pose_box
        box = {'half_size': (hx, hy), 'z_range': (z0, z1), 'yaw_max': yaw}
    return rec.calibration_pose_waypoints(model, count, seed, rate, hold, transition, **box)


def _check_truth(truth) -> None:
    if not truth.valid.all():
        bad = np.flatnonzero(~truth.valid)
        raise RuntimeError(f'{len(bad)} of {len(truth)} samples are not valid equilibria '
                           f'(unstable or tensions out of limits), first at sample {bad[0]}')
    tilt = np.degrees(np.arccos(np.clip(np.cos(truth.poses[:, 3]) * np.cos(truth.poses[:, 4]),
                                        -1.0, 1.0)))
    if tilt.max() > MAX_TRUE_TILT_DEG:
        k = int(np.argmax(tilt))
        raise RuntimeError(f'sample {k}: the true equilibrium is tilted by {tilt[k]:.1f} deg '
                           f'(> {MAX_TRUE_TILT_DEG}): a flipped branch, not a working pose')


def _true_robot(nominal, settings, true_robot_path, perturb_seed, tolerances, out: Path,
                robot_path: str):
    """Return (true robot, its file name for the sidecar or None)."""
    from cdpr_fk.nodes import sim_recording as rec
    from cdpr_fk.robot import load_robot, save_robot
    if true_robot_path is not None:
        return load_robot(true_robot_path), str(true_robot_path)
    if perturb_seed is None:
        if settings.perturbs_sensors:
            raise ValueError('the load-cell and IMU mount error options need --perturb-seed')
        return nominal, None
    tolerances = {**rec.DEFAULT_TOLERANCES, **(tolerances or {})}
    robot = perturb_sensors(rec.perturbed_robot(nominal, tolerances, perturb_seed), settings,
                            perturb_seed)
    true_file = out.with_name(out.stem + '_true_robot.yaml')
    save_robot(robot, true_file, header=(
        f'SIMULATED "true" robot of {out.name}: the nominal {Path(robot_path).name}\n'
        f'perturbed with seed {perturb_seed} and 1-sigma tolerances {tolerances};\n'
        f'load cells: gain bias {settings.load_cell_gain_bias}, gain sigma '
        f'{settings.load_cell_gain_sigma}, offset sigma {settings.load_cell_offset_sigma_n} N;\n'
        f'IMU mount sigma {settings.imu_mount_sigma_deg} deg. Not a measured robot.'))
    return robot, true_file.name


def model_errors(nominal, robot) -> dict:
    """Return how the true robot differs from the nominal (for the sidecar), in stated units."""
    def mm(a, b):
        return np.round(1e3 * (np.asarray(a) - np.asarray(b)), 3).tolist()
    errors = {
        'mass_kg': [float(nominal.mass), float(robot.mass)],
        'center_of_mass_mm': mm(robot.center_of_mass, nominal.center_of_mass),
        'length_offset_mm': mm(robot.length_offset, nominal.length_offset),
        'exit_point_mm': mm(robot.exit_points, nominal.exit_points),
        'anchor_point_mm': mm(robot.anchor_points, nominal.anchor_points),
        'stiffness_factor': float(robot.elastic_modulus[0] / nominal.elastic_modulus[0]),
        'load_cell_gain': np.round(robot.load_cell_gain, 6).tolist(),
        'load_cell_offset_N': np.round(robot.load_cell_offset, 4).tolist(),
    }
    if robot.imu is not None and nominal.imu is not None:
        errors['imu_orientation_deg'] = np.round(
            np.degrees(robot.imu.orientation - nominal.imu.orientation), 4).tolist()
    return errors


def _relative(path: Path) -> str:
    repo = Path(__file__).resolve().parents[3]
    path = path.resolve()
    return str(path.relative_to(repo)) if path.is_relative_to(repo) else str(path)


def generate(robot_path: str, settings: SensorSettings, noise, out,
             path: str = 'calibration-poses', rate: float | None = None, seed: int = 0,
             hold: float = 1.0, transition: float = 0.5, poses: int = 40,
             true_robot_path: str | None = None, perturb_seed: int | None = None,
             tolerances: dict | None = None,
             wrench_topic: bool = True, start_time: float = 1_700_000_000.0,
             command: str = '') -> dict:
    """
    Simulate static holds with the robot's sensors; write ``out`` (.mcap) and its sidecar.

    ``noise`` is cdpr_sim's :class:`~cdpr_fk.nodes.sim_recording.NoiseSettings`
    (encoder quantization, load-cell noise; the tracker is written as truth);
    returns the sidecar dict.
    """
    from cdpr_fk import simulation as sim
    from cdpr_fk.kinetostatics import KinetostaticModel
    from cdpr_fk.robot import load_robot

    out = Path(out)
    nominal = load_robot(robot_path)
    if settings.imu and nominal.imu is None:
        raise ValueError(f'{robot_path}: --imu needs the robot file key imu (the mount)')
    robot, true_ref = _true_robot(nominal, settings, true_robot_path, perturb_seed, tolerances,
                                  out, robot_path)
    model = KinetostaticModel(robot)
    rate = rate or 10.0
    waypoints, pose_index = _waypoints(model, path, settings, poses, seed, rate, hold, transition)
    truth = sim.simulate_path(model, waypoints, protocol='gravity', rate_hz=rate)
    _check_truth(truth)

    rng = np.random.default_rng(seed)
    lengths = truth.undeformed_lengths - robot.length_offset   # measured from the offset
    if noise.enabled:
        lengths = np.round(lengths / noise.encoder_quantum) * noise.encoder_quantum
    streams = {'positions': lengths / robot.length_per_unit}
    tilt_std = math.radians(settings.imu_tilt_std_deg)
    if settings.imu:
        streams['tilt'], streams['force'] = inclinometer_readings(
            truth.poses, robot.imu.orientation, tilt_std if noise.enabled else 0.0, rng,
            robot.gravity)
    cell_sigma = 0.5 * noise.load_cell_mpe if noise.enabled else 0.0
    streams['load_cells'] = load_cell_readings(truth.tensions, robot, cell_sigma, rng)
    count = _write(out, robot, truth, streams, rate, start_time, wrench_topic,
                   inclinometer_template(robot.imu.frame_id, tilt_std, robot.gravity)
                   if settings.imu else None)

    from cdpr_msgs_py import topics
    sidecar = _sidecar(out, nominal, robot, true_ref, truth, streams, settings, noise, {
        'command': command, 'path': path, 'rate': rate, 'seed': seed, 'hold': hold,
        'transition': transition, 'poses': poses, 'start_time': start_time,
        'wrench_topic': wrench_topic, 'messages': count}, pose_index, model)
    sidecar['topics'] = {t: ty for t, ty in
                         {**topics.RECORDED_TYPES, **topics.OPTIONAL_RECORDED_TYPES}.items()
                         if t in _topic_names(wrench_topic, settings.imu)}
    out.with_suffix('.yaml').write_text(
        '# Sidecar of a SIMULATED cdpr_fk recording (no hardware data).\n'
        + yaml.safe_dump(sidecar, sort_keys=False, default_flow_style=None, width=100))
    return sidecar


def _topic_names(wrench_topic: bool, imu: bool) -> list[str]:
    """Return the recorded topics in the order of each sample's messages."""
    from cdpr_msgs_py import topics
    names = [topics.RECORDED_GRAVITY_WRENCH] if wrench_topic else []
    names.append(topics.RECORDED_JOINT_STATES)
    if imu:
        names.append(topics.RECORDED_IMU)
    return names + [topics.LASER_TRACKER_POSE, topics.LOAD_CELLS_TENSIONS]


def _write(out: Path, robot, truth, streams, rate, start_time, wrench_topic, imu_msg) -> int:
    """Write the MCAP; return the message count."""
    from builtin_interfaces.msg import Time
    from geometry_msgs.msg import PoseStamped, WrenchStamped
    from cdpr_msgs_py import conversions as conv
    from cdpr_msgs_py import mcap_io, topics
    from cdpr_msgs_py.motion import fill_imu_message

    base = robot.base_frame
    encoders = conv.positions_to_joint_state(robot.joint_names, np.zeros(robot.num_cables))
    cells = conv.make_tension_template(robot.cable_names, base)
    pose_msg, wrench_msg = PoseStamped(), WrenchStamped()
    t0_ns = int(round(start_time * 1e9))
    zero = np.zeros(3)
    with mcap_io.McapWriter(out) as writer:
        for k in range(len(truth)):
            t_ns = t0_ns + int(round(k * 1e9 / rate))
            stamp = conv.ns_to_stamp(t_ns, Time())
            if wrench_topic:
                conv.array_to_wrench_stamped(truth.wrenches[k], stamp=stamp, frame_id=base,
                                             out=wrench_msg)
                writer.add(topics.RECORDED_GRAVITY_WRENCH, wrench_msg, t_ns)
            encoders.header.stamp = stamp
            encoders.position = streams['positions'][k].tolist()
            writer.add(topics.RECORDED_JOINT_STATES, encoders, t_ns)
            if imu_msg is not None:
                roll, pitch = streams['tilt'][k]
                fill_imu_message(imu_msg, streams['force'][k], zero, stamp,
                                 conv.rpy_to_quaternion(roll, pitch, 0.0))
                writer.add(topics.RECORDED_IMU, imu_msg, t_ns)
            conv.pose_to_pose_stamped(truth.poses[k], stamp=stamp, frame_id=base, out=pose_msg)
            writer.add(topics.LASER_TRACKER_POSE, pose_msg, t_ns)
            cells.header.stamp = stamp
            cells.effort = streams['load_cells'][k].tolist()
            writer.add(topics.LOAD_CELLS_TENSIONS, cells, t_ns)
        return writer.message_count


def _sidecar(out, nominal, robot, true_ref, truth, streams, settings, noise, run, pose_index,
             model) -> dict:
    encoders = noise.as_dict().get('encoders', 'exact (no --noise)')
    implied = implied_mass(model, truth.poses, streams['load_cells'])
    held = pose_index >= 0
    side = {
        'simulated': True,
        'note': 'Generated by cdpr_sim from the robot model; NOT hardware data.',
        'recording': out.name,
        'robot_file': _relative(Path(nominal.source)),
        'robot_name': robot.name,
        'true_robot_file': true_ref,
        'true_robot': ('the data come from this robot file, which differs from robot_file '
                       '(model error as on hardware)' if true_ref else
                       'none: the data come from robot_file itself'),
        'model_errors': model_errors(nominal, robot),
        'gravity_wrench_topic': bool(run['wrench_topic']),
        'generator': {'command': run['command'], 'module': 'cdpr_fk.nodes.sim_sensors'},
        'path': run['path'],
        'path_settings': {'poses': int(pose_index.max()) + 1, 'hold_s': run['hold'],
                          'transition_s': run['transition'],
                          'pose_box_half_x_half_y_zmin_zmax_yawmax': (
                              list(settings.pose_box) if settings.pose_box else 'default'),
                          'transitions': 'quasi-static (gravity equilibria along a smooth path)'},
        'protocol': 'gravity',
        'rate_hz': float(run['rate']),
        'seed': int(run['seed']),
        'sensors': {
            'encoders': encoders,
            'load_cells': {'topic': '/load_cells/tensions',
                           'model': 'true gain * tension + true offset + Gaussian noise',
                           'noise_sigma_N': 0.5 * noise.load_cell_mpe if noise.enabled else 0.0},
            'inclinometer': ({'topic': '/cdpr/imu', 'frame_id': robot.imu.frame_id,
                              'model': 'roll, pitch of the true mount against gravity + '
                                       'Gaussian noise per angle; linear_acceleration = g x the '
                                       'same measured direction; yaw unknown (variance '
                                       f'{YAW_UNKNOWN_VARIANCE:g} rad^2); angular_velocity '
                                       'not provided (covariance[0] = -1)',
                              'tilt_noise_sigma_deg': (settings.imu_tilt_std_deg
                                                       if noise.enabled else 0.0)}
                             if settings.imu else 'none'),
            'laser_tracker': 'NONE on this robot: /laser_tracker/pose is the noise-free '
                             'SIMULATION TRUTH, recorded only to score estimates',
            'swivel_encoders': 'not modelled',
        },
        'truth_topics': ['/laser_tracker/pose'],
        'load_cells_imply_mass_kg': {'held_mean': float(np.mean(implied[held])),
                                     'held_min': float(np.min(implied[held])),
                                     'held_max': float(np.max(implied[held])),
                                     'note': 'sum of readings times u_z / g at the true poses'},
        'true_tensions_N': {'min': float(truth.tensions.min()),
                            'max': float(truth.tensions.max())},
        'samples': int(len(truth)),
        'messages': int(run['messages']),
        'duration_s': float((len(truth) - 1) / run['rate']),
        'start_time_s': float(run['start_time']),
        'stamps': 'the messages of a sample share header.stamp = MCAP log time',
    }
    side['static_pose_sample_ranges'] = [
        [int(np.flatnonzero(pose_index == k)[0]), int(np.flatnonzero(pose_index == k)[-1])]
        for k in range(int(pose_index.max()) + 1)]
    return side


def main(args, robot_path: str, noise, tolerances: dict, command: str) -> int:
    """Run this module for cdpr_sim's parsed ``args``; exit code (errors: one line, 1)."""
    settings = SensorSettings.from_args(args)
    try:
        side = generate(robot_path, settings, noise, args.out, path=args.path, rate=args.rate,
                        seed=args.seed, hold=args.hold, transition=args.transition,
                        poses=args.poses, true_robot_path=args.true_robot,
                        perturb_seed=args.perturb_seed, tolerances=tolerances,
                        wrench_topic=args.wrench_topic, start_time=args.start_time,
                        command=command)
    except Exception as exc:
        print(f'cdpr_sim: error: {exc.__class__.__name__}: {exc}', file=sys.stderr)
        return 1
    print(f"wrote {args.out}: {side['samples']} samples, {side['messages']} messages, "
          f"{side['duration_s']:.1f} s (simulated, with the robot's sensors; sidecar "
          f"{Path(args.out).with_suffix('.yaml')})")
    return 0

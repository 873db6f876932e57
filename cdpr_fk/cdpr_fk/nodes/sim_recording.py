"""
cdpr_sim: write a SIMULATED recording (MCAP) from a robot file and a path.

Ground truth comes from :mod:`cdpr_fk.simulation` (inverse geometrico-static
problem: the pose is partly prescribed, the rest and the tensions solved
under gravity, or the paper's fixed-tension protocol). Per sample, all with
the same ``header.stamp`` (= MCAP log time), in this order:

* ``/cdpr/gravity_wrench`` (WrenchStamped, base frame): the external wrench;
* ``/cdpr/joint_states`` (JointState): name = the robot file's joints,
  position = (undeformed length - length_offset) / length_per_unit;
* ``/laser_tracker/pose`` (PoseStamped, base frame): the true pose;
* ``/load_cells/tensions`` (JointState): name = cable names, effort = tensions.

Sensor models (``--noise``, seeded numpy Generator):

* encoders: the undeformed length measured from its offset is quantized to
  ``2 pi drum_radius / counts_per_revolution`` (default 0.04 m, 16384 counts:
  15.3 um); optional constant per-cable length-offset errors (Gaussian,
  ``--length-offset-sigma``, default 0);
* laser tracker: Gaussian position noise per axis with 2 sigma = 10 um +
  5 um/m x distance from the tracker (``--tracker-position``); orientation
  noise Gaussian, 2 sigma = ``--tracker-angle-mpe`` (default 0.01 deg);
* load cells: Gaussian, 2 sigma = 2 N (i.e. sigma = 1 N).

Beside ``<name>.mcap`` it writes ``<name>.yaml``: robot file, command, seed,
protocol, noise settings and ``simulated: true``. These are not hardware data.
The same command gives the same decoded values within 1e-12 on any machine and
the same bytes where the numerics match (``docs/recordings.md``; every message
is its exact CDR, see :mod:`cdpr_msgs_py.mcap_io`). ``cdpr_sim --regenerate
SIDECAR.yaml ...`` (what ``make recordings`` runs from the repository root)
re-runs the command stored in each sidecar.
"""
from __future__ import annotations

import argparse
from dataclasses import dataclass
from pathlib import Path
import shlex
import sys

import numpy as np
import yaml

from . import sim_dynamic, sim_lab, sim_sensors

PATHS = ('spiral', 'spiral-dense', 'static-poses', 'calibration-poses')
PROTOCOLS = ('gravity', 'fixed_tension')
DEFAULT_START_TIME = 1_700_000_000.0  # s, fixed so that files are reproducible

#: The 10 static poses [x, y, z, yaw] (m, rad) of the hardware-like recording, relative
#: to the centre of the exit points' footprint. The paper (section 7) does not publish its
#: poses; these are ours, spread over the wrench-feasible workspace of the CRAFT-like robot.
STATIC_POSES = np.array([
    [0.00, 0.00, 1.00, 0.00],
    [0.30, 0.20, 0.90, 0.02],
    [-0.30, 0.20, 0.90, -0.02],
    [-0.30, -0.20, 1.20, 0.02],
    [0.30, -0.20, 1.20, -0.02],
    [0.20, 0.00, 1.40, 0.00],
    [-0.15, 0.15, 0.80, 0.02],
    [0.00, -0.30, 1.05, -0.02],
    [0.35, 0.10, 1.10, 0.01],
    [0.00, 0.00, 1.25, 0.00],
])


@dataclass
class NoiseSettings:
    enabled: bool = False
    counts_per_revolution: int = 16384
    drum_radius: float = 0.04                 # m
    length_offset_sigma: float = 0.0          # m
    tracker_position: tuple = (1.5, -1.5, 0.0)  # m, base frame
    tracker_base_mpe: float = 10e-6           # m (2 sigma)
    tracker_distance_mpe: float = 5e-6        # m per m of distance (2 sigma)
    tracker_angle_mpe_deg: float = 0.01       # deg (2 sigma)
    load_cell_mpe: float = 2.0                # N (2 sigma)

    @property
    def encoder_quantum(self) -> float:
        return 2.0 * np.pi * self.drum_radius / self.counts_per_revolution

    def as_dict(self) -> dict:
        if not self.enabled:
            return {'enabled': False}
        return {
            'enabled': True,
            'encoders': {'model': 'quantization of the length from its offset',
                         'counts_per_revolution': self.counts_per_revolution,
                         'drum_radius_m': self.drum_radius,
                         'quantum_m': float(self.encoder_quantum),
                         'length_offset_error_sigma_m': self.length_offset_sigma},
            'laser_tracker': {'model': 'Gaussian per axis, 2 sigma = base + per_m * distance',
                              'position_m': list(map(float, self.tracker_position)),
                              'base_mpe_m': self.tracker_base_mpe,
                              'distance_mpe_m_per_m': self.tracker_distance_mpe,
                              'angle_mpe_deg': self.tracker_angle_mpe_deg},
            'load_cells': {'model': 'Gaussian, 2 sigma = mpe', 'mpe_N': self.load_cell_mpe},
        }


#: Default tolerances of a "true" robot around the nominal (``--perturb-seed``): 1 sigma per
#: parameter kind; length_per_unit and mass relative. Realistic for a lab-built robot.
DEFAULT_TOLERANCES = {'exit_point': 5e-3, 'anchor_point': 2e-3, 'length_offset': 5e-3,
                      'length_per_unit': 0.005, 'center_of_mass': 5e-3, 'mass': 0.01,
                      'stiffness_factor': 0.10}


def perturbed_robot(nominal, tolerances: dict, seed: int):
    """
    Return the nominal robot with every parameter kind moved by Gaussian errors.

    1 sigma = tol (``tolerances``, per parameter kind).
    """
    from cdpr_fk.parameters import ALL_KINDS, parameter_names, ParameterSet
    pset = ParameterSet(nominal, parameter_names(nominal, ALL_KINDS))
    rng = np.random.default_rng(seed)
    theta = pset.vector(nominal)
    for j, kind in enumerate(pset.kinds):
        scale = abs(theta[j]) if kind in ('length_per_unit', 'mass') else 1.0
        theta[j] += rng.normal() * tolerances.get(kind, 0.0) * scale
    return pset.robot(theta)


def calibration_pose_waypoints(model, count: int, seed: int, rate_hz: float, hold_s: float,
                               transition_s: float, half_size=(0.4, 0.3), z_range=(0.75, 1.45),
                               yaw_max: float = 0.04):
    """
    ``count`` random feasible static poses (gravity equilibria in limits, stable), with holds.

    Positions uniform in a box centred under the exit points (half sizes in m), heights in
    ``z_range``, yaw uniform in +-``yaw_max`` rad; infeasible draws are skipped.
    """
    from cdpr_fk import simulation as sim
    rng = np.random.default_rng(seed + 1000)
    centre = model.exit_points[:, :2].mean(axis=0)
    poses = []
    for _ in range(50 * count):
        if len(poses) == count:
            break
        p = np.array([rng.uniform(-half_size[0], half_size[0]),
                      rng.uniform(-half_size[1], half_size[1]),
                      rng.uniform(*z_range), rng.uniform(-yaw_max, yaw_max)])
        wp = np.zeros(6)
        wp[:2], wp[2], wp[5] = centre + p[:2], p[2], p[3]
        try:
            if sim.simulate_path(model, wp[None]).valid.all():
                poses.append(p)
        except sim.InfeasiblePose:
            continue
    if len(poses) < count:
        raise RuntimeError(f'only {len(poses)} of {count} random calibration poses are feasible')
    return static_pose_waypoints(model, rate_hz, hold_s, transition_s, np.array(poses))


def _smoothstep(u):
    return u * u * (3.0 - 2.0 * u)


def static_pose_waypoints(model, rate_hz: float, hold_s: float, transition_s: float,
                          poses=STATIC_POSES) -> tuple[np.ndarray, np.ndarray]:
    """
    Waypoints (N, 6) holding each static pose ``hold_s`` with smooth transitions.

    Returns (waypoints, pose index per sample: k while holding pose k, -1 in transit).
    """
    centre = model.exit_points[:, :2].mean(axis=0)
    full = np.zeros((len(poses), 6))
    full[:, 0] = centre[0] + poses[:, 0]
    full[:, 1] = centre[1] + poses[:, 1]
    full[:, 2] = poses[:, 2]
    full[:, 5] = poses[:, 3]
    n_hold = max(1, int(round(hold_s * rate_hz)))
    n_tr = max(0, int(round(transition_s * rate_hz)))
    out, idx = [], []
    for k, p in enumerate(full):
        if k > 0 and n_tr > 0:
            u = _smoothstep(np.arange(1, n_tr + 1) / (n_tr + 1))[:, None]
            out.append(full[k - 1] + u * (p - full[k - 1]))
            idx.extend([-1] * n_tr)
        out.append(np.repeat(p[None, :], n_hold, axis=0))
        idx.extend([k] * n_hold)
    return np.vstack(out), np.array(idx)


def generate(robot_path: str, path: str = 'spiral', protocol: str = 'gravity',
             rate: float | None = None, seed: int = 0, noise: NoiseSettings | None = None,
             out: str | Path = 'recordings/sim.mcap', n: int = 50, speed: float = 0.1,
             hold: float = 1.0, transition: float = 0.5, start_time: float = DEFAULT_START_TIME,
             command: str | None = None, true_robot_path: str | None = None,
             perturb_seed: int | None = None, tolerances: dict | None = None,
             wrench_topic: bool = True, poses: int = 40) -> dict:
    """
    Simulate and write ``out`` (.mcap) plus its sidecar ``.yaml``; returns the sidecar dict.

    With ``true_robot_path`` or ``perturb_seed`` the data come from a "true" robot that
    differs from ``robot_path`` (the nominal file): that robot file, or the nominal
    perturbed by ``tolerances`` (default :data:`DEFAULT_TOLERANCES`) with that seed, written
    beside the recording as ``<name>_true_robot.yaml``. ``wrench_topic=False`` leaves out
    ``/cdpr/gravity_wrench`` (then FK uses the robot file's weight, as on hardware without a
    wrench estimate).
    """
    from builtin_interfaces.msg import Time
    from geometry_msgs.msg import PoseStamped, WrenchStamped
    from sensor_msgs.msg import JointState

    from cdpr_fk import simulation as sim
    from cdpr_fk.kinetostatics import KinetostaticModel
    from cdpr_fk.robot import load_robot
    from cdpr_msgs_py import conversions as conv
    from cdpr_msgs_py import mcap_io, topics

    from cdpr_fk.robot import save_robot
    noise = noise or NoiseSettings()
    nominal = load_robot(robot_path)
    robot = nominal
    true_ref = None
    out_path = Path(out)
    if true_robot_path is not None:
        robot = load_robot(true_robot_path)
        true_ref = str(true_robot_path)
    elif perturb_seed is not None:
        tolerances = {**DEFAULT_TOLERANCES, **(tolerances or {})}
        robot = perturbed_robot(nominal, tolerances, perturb_seed)
        true_file = out_path.with_name(out_path.stem + '_true_robot.yaml')
        save_robot(robot, true_file, header=(
            f'SIMULATED "true" robot of {out_path.name}: the nominal {Path(robot_path).name}\n'
            f'perturbed with seed {perturb_seed} and 1-sigma tolerances {tolerances}.\n'
            'Not a measured robot.'))
        true_ref = true_file.name
    model = KinetostaticModel(robot)
    rng = np.random.default_rng(seed)
    if path == 'spiral':
        rate = rate or 10.0
        waypoints = sim.spiral_path(model, n=n)
        pose_index = np.arange(len(waypoints))
    elif path == 'spiral-dense':
        rate = rate or 100.0
        waypoints = sim.densify(sim.spiral_path(model, n=n), rate, speed)
        pose_index = np.full(len(waypoints), -1)
    elif path == 'static-poses':
        rate = rate or 100.0
        waypoints, pose_index = static_pose_waypoints(model, rate, hold, transition)
    elif path == 'calibration-poses':
        rate = rate or 100.0
        waypoints, pose_index = calibration_pose_waypoints(model, poses, seed, rate, hold,
                                                           transition)
    else:
        raise ValueError(f'unknown path {path!r} (expected one of {", ".join(PATHS)})')
    truth = sim.simulate_path(model, waypoints, protocol=protocol, rate_hz=rate)
    if not truth.valid.all():
        bad = np.flatnonzero(~truth.valid)
        raise RuntimeError(f'{len(bad)} of {len(truth)} samples are not valid equilibria '
                           f'(unstable or tensions out of limits), first at sample {bad[0]}')

    m = robot.num_cables
    la = truth.undeformed_lengths.copy()
    enc_len = la - robot.length_offset  # length measured from the offset
    offset_errors = np.zeros(m)
    if noise.enabled:
        if noise.length_offset_sigma > 0:
            offset_errors = rng.normal(0.0, noise.length_offset_sigma, m)
        q = noise.encoder_quantum
        enc_len = np.round((enc_len + offset_errors) / q) * q
    positions = enc_len / robot.length_per_unit

    poses_meas = truth.poses.copy()
    ten_meas = truth.tensions.copy()
    if noise.enabled:
        tracker = np.asarray(noise.tracker_position, dtype=float)
        dist = np.linalg.norm(truth.poses[:, :3] - tracker, axis=1)
        sigma = 0.5 * (noise.tracker_base_mpe + noise.tracker_distance_mpe * dist)
        poses_meas[:, :3] += rng.normal(size=(len(dist), 3)) * sigma[:, None]
        poses_meas[:, 3:] += rng.normal(size=(len(dist), 3)) * np.radians(
            0.5 * noise.tracker_angle_mpe_deg)
        ten_meas += rng.normal(0.0, 0.5 * noise.load_cell_mpe, ten_meas.shape)

    out = Path(out)
    base = robot.base_frame
    t0_ns = int(round(start_time * 1e9))
    wrench_msg, js, pose_msg, lc = WrenchStamped(), JointState(), PoseStamped(), JointState()
    js.name = list(robot.joint_names)
    lc.name = list(robot.cable_names)
    with mcap_io.McapWriter(out) as w:
        for k in range(len(truth)):
            t_ns = t0_ns + int(round(k * 1e9 / rate))
            stamp = conv.ns_to_stamp(t_ns, Time())
            conv.array_to_wrench_stamped(truth.wrenches[k], stamp=stamp, frame_id=base,
                                         out=wrench_msg)
            if wrench_topic:
                w.add(topics.RECORDED_GRAVITY_WRENCH, wrench_msg, t_ns)
            js.header.stamp = stamp
            js.position = [float(v) for v in positions[k]]
            w.add(topics.RECORDED_JOINT_STATES, js, t_ns)
            conv.pose_to_pose_stamped(poses_meas[k], stamp=stamp, frame_id=base, out=pose_msg)
            w.add(topics.LASER_TRACKER_POSE, pose_msg, t_ns)
            lc.header.stamp = stamp
            lc.header.frame_id = base
            lc.effort = [float(v) for v in ten_meas[k]]
            w.add(topics.LOAD_CELLS_TENSIONS, lc, t_ns)
        count = w.message_count

    repo = Path(__file__).resolve().parents[3]
    rp = Path(nominal.source).resolve()
    try:
        robot_ref = str(rp.relative_to(repo))
    except ValueError:
        robot_ref = str(rp)
    sidecar = {
        'simulated': True,
        'note': 'Generated by cdpr_sim from the robot model; NOT hardware data.',
        'recording': out.name,
        'robot_file': robot_ref,
        'robot_name': robot.name,
        'true_robot_file': true_ref,
        'true_robot': ('the data come from this robot file, which differs from robot_file '
                       '(model error as on hardware)' if true_ref else
                       'none: the data come from robot_file itself'),
        'gravity_wrench_topic': bool(wrench_topic),
        'generator': {'command': command or '', 'module': 'cdpr_fk.nodes.sim_recording'},
        'path': path,
        'path_settings': ({'n': n} if path == 'spiral' else
                          {'n': n, 'speed_m_s': speed} if path == 'spiral-dense' else
                          {'poses_xyz_yaw_relative_to_centre': STATIC_POSES.tolist(),
                           'hold_s': hold, 'transition_s': transition}
                          if path == 'static-poses' else
                          {'poses': poses, 'hold_s': hold, 'transition_s': transition,
                           'draw': 'uniform box +-0.4 x +-0.3 m, z 0.75..1.45 m, yaw +-0.04 rad, '
                                   'infeasible draws skipped'}),
        'protocol': protocol,
        'rate_hz': float(rate),
        'seed': int(seed),
        'noise': noise.as_dict(),
        'length_offset_errors_m': offset_errors.tolist(),
        'samples': int(len(truth)),
        'messages': int(count),
        'duration_s': float((len(truth) - 1) / rate),
        'start_time_s': float(start_time),
        'topics': {t: topics.RECORDED_TYPES[t] for t in topics.RECORDED_TOPICS
                   if wrench_topic or t != topics.RECORDED_GRAVITY_WRENCH},
        'stamps': 'the four messages of a sample share header.stamp = MCAP log time; '
                  'gravity_wrench is written first',
    }
    if path in ('static-poses', 'calibration-poses'):
        sidecar['static_pose_sample_ranges'] = [
            [int(np.flatnonzero(pose_index == k)[0]), int(np.flatnonzero(pose_index == k)[-1])]
            for k in range(int(pose_index.max()) + 1)]
    out.with_suffix('.yaml').write_text(
        '# Sidecar of a SIMULATED cdpr_fk recording (no hardware data).\n'
        + yaml.safe_dump(sidecar, sort_keys=False, default_flow_style=None, width=100))
    return sidecar


def parse_args(argv=None):
    ap = argparse.ArgumentParser(
        prog='cdpr_sim', description='Write a simulated cdpr_fk recording (ROS 2 MCAP) '
        'and its sidecar YAML. Simulated data only.')
    ap.add_argument('--robot', default='craft_like_4c',
                    help='robot YAML path or packaged robot name (default craft_like_4c)')
    ap.add_argument('--path', choices=PATHS, default='spiral')
    ap.add_argument('--protocol', choices=PROTOCOLS, default='gravity')
    ap.add_argument('--rate', type=float, default=None,
                    help='samples per second (default: spiral 10, others 100)')
    ap.add_argument('--seed', type=int, default=0)
    ap.add_argument('--noise', dest='noise', action='store_true', help='apply sensor models')
    ap.add_argument('--no-noise', dest='noise', action='store_false', help='(default)')
    ap.set_defaults(noise=False)
    ap.add_argument('--n', type=int, default=50, help='spiral poses (default 50)')
    ap.add_argument('--speed', type=float, default=0.1, help='spiral-dense speed, m/s')
    ap.add_argument('--hold', type=float, default=1.0, help='static-poses hold time, s')
    ap.add_argument('--transition', type=float, default=0.5, help='static-poses transition, s')
    ap.add_argument('--counts-per-revolution', type=int, default=16384)
    ap.add_argument('--drum-radius', type=float, default=0.04, help='m')
    ap.add_argument('--length-offset-sigma', type=float, default=0.0,
                    help='per-cable constant length-offset error sigma, m (default 0)')
    ap.add_argument('--tracker-position', type=float, nargs=3, default=(1.5, -1.5, 0.0),
                    metavar=('X', 'Y', 'Z'))
    ap.add_argument('--tracker-angle-mpe', type=float, default=0.01, help='deg (2 sigma)')
    ap.add_argument('--load-cell-mpe', type=float, default=2.0, help='N (2 sigma)')
    ap.add_argument('--start-time', type=float, default=DEFAULT_START_TIME,
                    help='stamp of the first sample, s')
    ap.add_argument('--true-robot', default=None,
                    help='robot file the data come from (model error: differs from --robot)')
    ap.add_argument('--perturb-seed', type=int, default=None,
                    help='data from the nominal robot perturbed by the tolerances with this seed '
                         '(written beside the recording as <name>_true_robot.yaml)')
    ap.add_argument('--tolerance', action='append', default=[], metavar='KIND=SIGMA',
                    help='1-sigma tolerance of a parameter kind for --perturb-seed (defaults: '
                         + ', '.join(f'{k}={v}' for k, v in DEFAULT_TOLERANCES.items())
                         + '; length_per_unit and mass relative)')
    ap.add_argument('--no-wrench-topic', dest='wrench_topic', action='store_false',
                    help='do not record /cdpr/gravity_wrench')
    ap.add_argument('--poses', type=int, default=40,
                    help='calibration-poses: number of random static poses (default 40)')
    ap.add_argument('--out', required=True, help='output .mcap path')
    sim_dynamic.add_arguments(ap)
    sim_sensors.add_arguments(ap)
    sim_lab.add_arguments(ap)
    return ap.parse_args(argv)


def regenerate(sidecars) -> int:
    """
    Re-run the generator command stored in each sidecar YAML; returns the exit code.

    The commands name their ``--out`` relative to the repository root: run
    this from there (``make recordings``).
    """
    for sidecar in sidecars:
        try:
            data = yaml.safe_load(Path(sidecar).read_text())
            command = shlex.split(data['generator']['command'])
        except Exception as exc:
            print(f'cdpr_sim: error: {sidecar}: no generator command '
                  f'({exc.__class__.__name__}: {exc})', file=sys.stderr)
            return 1
        if not command or command[0] != 'cdpr_sim':
            print(f'cdpr_sim: error: {sidecar}: generator command is not a cdpr_sim command',
                  file=sys.stderr)
            return 1
        code = main(command[1:])
        if code != 0:
            return code
    return 0


def main(argv=None) -> int:
    argv_list = sys.argv[1:] if argv is None else list(argv)
    if argv_list[:1] == ['--regenerate']:
        return regenerate(argv_list[1:])
    args = parse_args(argv)
    from cdpr_fk.robot import RobotFileError, packaged_robot_path
    robot = args.robot
    try:
        if not robot.endswith(('.yaml', '.yml')) and not Path(robot).exists():
            robot = str(packaged_robot_path(robot))
    except RobotFileError as exc:
        print(f'cdpr_sim: error: {exc}', file=sys.stderr)
        return 1
    noise = NoiseSettings(enabled=args.noise, counts_per_revolution=args.counts_per_revolution,
                          drum_radius=args.drum_radius,
                          length_offset_sigma=args.length_offset_sigma,
                          tracker_position=tuple(args.tracker_position),
                          tracker_angle_mpe_deg=args.tracker_angle_mpe,
                          load_cell_mpe=args.load_cell_mpe)
    tolerances = {}
    for item in args.tolerance:
        kind, _, value = item.partition('=')
        if kind not in DEFAULT_TOLERANCES:
            print(f'cdpr_sim: error: --tolerance {item}: unknown kind {kind!r} '
                  f'(known: {", ".join(DEFAULT_TOLERANCES)})', file=sys.stderr)
            return 1
        try:
            tolerances[kind] = float(value)
        except ValueError:
            print(f'cdpr_sim: error: --tolerance {item}: {value!r} is not a number',
                  file=sys.stderr)
            return 1
    command = 'cdpr_sim ' + ' '.join(shlex.quote(a) for a in argv_list)
    if args.dynamics:
        return sim_dynamic.run(args, robot, noise, command)
    if sim_sensors.requested(args):
        return sim_sensors.main(args, robot, noise, tolerances, command)
    if args.lab:
        return sim_lab.run(args, robot, noise, tolerances, command)
    try:
        side = generate(robot, path=args.path, protocol=args.protocol, rate=args.rate,
                        seed=args.seed, noise=noise, out=args.out, n=args.n, speed=args.speed,
                        hold=args.hold, transition=args.transition, start_time=args.start_time,
                        command=command, true_robot_path=args.true_robot,
                        perturb_seed=args.perturb_seed, tolerances=tolerances,
                        wrench_topic=args.wrench_topic, poses=args.poses)
    except Exception as exc:
        print(f'cdpr_sim: error: {exc.__class__.__name__}: {exc}', file=sys.stderr)
        return 1
    print(f"wrote {args.out}: {side['samples']} samples, {side['messages']} messages, "
          f"{side['duration_s']:.1f} s (simulated; sidecar {Path(args.out).with_suffix('.yaml')})")
    return 0


if __name__ == '__main__':
    sys.exit(main())

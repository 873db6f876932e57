#!/usr/bin/env python3
"""
Per-message cost of sensor fusion in the static solve, against the unfused solve, same run.

The dense gravity path of ``bench/fk_call_cost.py`` (the spiral at 0.25 m/s,
1 kHz) of a 4-cable and an 8-cable robot (``craft_like_4c``, ``craft_8c``,
each given an IMU mount), with load cells (the true tensions plus 0.5 N noise)
and an IMU at rest (the true up vector through the mount, 0.02 deg noise)
made from the simulation. Entries, interleaved over ``--repeats`` repeats:

* ``estimator unfused <solver>``: ``StaticEstimator.add_lengths`` without
  inputs (the node's solve today; ``ufknn`` is fk_node's default);
* ``estimator fused (...)``: the same call with the load cells and/or the IMU
  (the fused solve replaces the solver's);
* ``..., covariance on``: the same with ``platform_pose_with_covariance``
  subscribed (the unfused first-order covariance, or the fused N^-1);
* ``processor``: ``FkProcessor`` per message: ``handle_joint_state`` alone,
  and with ``handle_tensions`` + ``handle_imu`` of the same sample (message
  conversion and validation included), covariance off (nobody subscribed).

Median us per message of each repeat, and the difference to the unfused
ufknn of the same repeat. Run (repository root):
``.venv/bin/python bench/fusion_cost.py [--repeats 5] [--waypoints 3000] [--out bench/results]``.
"""
import os

for _var in ('OPENBLAS_NUM_THREADS', 'OMP_NUM_THREADS', 'MKL_NUM_THREADS', 'NUMBA_NUM_THREADS'):
    os.environ.setdefault(_var, '1')

import argparse  # noqa: E402
import json  # noqa: E402
from pathlib import Path  # noqa: E402
import platform  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402

import numpy as np  # noqa: E402
import yaml  # noqa: E402

REPO = Path(__file__).resolve().parents[1]
G = 9.81
MOUNT = {'frame_id': 'imu_link', 'position': [0.0, 0.0, 0.05], 'orientation': [0.0, 0.0, 1.5708]}


def robot_with_imu(name: str):
    """A packaged robot with an IMU mount added (craft robots have none)."""
    from cdpr_fk.robot import packaged_robot_path, robot_from_dict
    data = yaml.safe_load(packaged_robot_path(name).read_text())
    data['imu'] = MOUNT
    return robot_from_dict(data)


def make_samples(robot, count: int, seed: int = 1):
    """Encoder, load-cell and IMU messages of the dense spiral (``count`` samples)."""
    from geometry_msgs.msg import Vector3
    from sensor_msgs.msg import Imu, JointState

    from cdpr_fk.kinetostatics import KinetostaticModel
    from cdpr_fk.sensors import mount_rotation, up_in_imu
    from cdpr_fk.simulation import densify, simulate_path, spiral_path
    model = KinetostaticModel(robot)
    truth = simulate_path(model, densify(spiral_path(model, n=50), 1000.0, 0.25)[:count + 1],
                          check_stability=False)
    rng = np.random.default_rng(seed)
    mount = mount_rotation(robot.imu.orientation)
    sigma = np.radians(0.02)
    positions = robot.positions_from_undeformed_lengths(truth.undeformed_lengths)
    samples = []
    for k in range(len(truth)):
        sec, nsec = divmod(2_000_000_000 + 1_000_000 * k, 1_000_000_000)
        js = JointState(name=list(robot.joint_names), position=positions[k].tolist())
        cells = JointState(name=list(robot.cable_names),
                           effort=(truth.tensions[k] + rng.normal(0.0, 0.5, robot.num_cables))
                           .tolist())
        up = up_in_imu(truth.poses[k][3:6], mount) + rng.normal(0.0, sigma, 3)
        imu = Imu()
        imu.linear_acceleration = Vector3(x=G * up[0], y=G * up[1], z=G * up[2])
        imu.linear_acceleration_covariance = (np.eye(3) * (G * sigma) ** 2).reshape(9).tolist()
        imu.angular_velocity_covariance[0] = -1.0
        imu.orientation_covariance[0] = -1.0
        for msg in (js, cells, imu):
            msg.header.stamp.sec, msg.header.stamp.nanosec = sec, nsec
        imu.header.frame_id = MOUNT['frame_id']
        samples.append((js, cells, imu))
    return samples


def _processor(robot, solver='ufknn'):
    from cdpr_fk.nodes.fk_processor import FkProcessor
    proc = FkProcessor(robot, solver=solver)
    proc.want_covariance = False
    return proc


def time_estimator(robot, samples, solver: str, inputs: str) -> float:
    """
    Median seconds of StaticEstimator.add_lengths.

    ``inputs``: '', 'tensions', 'imu' or 'both', with ' cov' for the covariance on.
    """
    proc = _processor(robot, solver)
    est = proc.estimator
    clock = time.perf_counter
    times = np.empty(len(samples) - 1)
    lengths = [proc._offset + proc._per_unit * np.asarray(s[0].position) for s in samples]
    imu_samples, tension_samples = [], []
    for js, cells, imu in samples:        # validated once, as the processor hands them over
        proc.handle_tensions(cells)
        proc.handle_imu(imu)
        tension_samples.append(type(proc._latest_tensions)(robot.num_cables)
                               .copy_from(proc._latest_tensions))
        imu_samples.append(type(proc._latest_imu)().copy_from(proc._latest_imu))
    est.want_covariance = inputs.endswith(' cov')
    inputs = inputs.removesuffix(' cov')
    use_t = inputs in ('tensions', 'both')
    use_i = inputs in ('imu', 'both')
    for k in range(len(samples)):
        t = tension_samples[k] if use_t else None
        i = imu_samples[k] if use_i else None
        t0 = clock()
        status = est.add_lengths(k, lengths[k], None, i, t)
        if k:
            times[k - 1] = clock() - t0
        if status != 'ok':
            raise SystemExit(f'{robot.name} {solver} {inputs}: sample {k}: {est.last_error}')
    return float(np.median(times))


def time_processor(robot, samples, fused: bool) -> float:
    """Median seconds per sample of the processor (encoders; + load cells and IMU if fused)."""
    proc = _processor(robot)
    clock = time.perf_counter
    times = np.empty(len(samples) - 1)
    for k, (js, cells, imu) in enumerate(samples):
        t0 = clock()
        if fused:
            proc.handle_tensions(cells)
            proc.handle_imu(imu)
        out = proc.handle_joint_state(js)
        if k:
            times[k - 1] = clock() - t0
        if out is None:
            raise SystemExit(f'{robot.name} processor fused={fused}: sample {k}: '
                             f'{proc.last_error}')
    return float(np.median(times))


ENTRIES = [('estimator unfused ufknn', 'est', 'ufknn', ''),
           ('estimator unfused newton', 'est', 'newton', ''),
           ('estimator fused load cells', 'est', 'ufknn', 'tensions'),
           ('estimator fused imu', 'est', 'ufknn', 'imu'),
           ('estimator fused load cells + imu', 'est', 'ufknn', 'both'),
           ('estimator unfused ufknn, covariance on', 'est', 'ufknn', ' cov'),
           ('estimator fused load cells + imu, covariance on', 'est', 'ufknn', 'both cov'),
           ('processor encoders only', 'proc', '', False),
           ('processor encoders + load cells + imu', 'proc', '', True)]


def main(argv=None):
    """Time every entry for each robot, interleaved; print and write the table."""
    ap = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    ap.add_argument('--robots', nargs='+', default=['craft_like_4c', 'craft_8c'])
    ap.add_argument('--repeats', type=int, default=5)
    ap.add_argument('--waypoints', type=int, default=3000)
    ap.add_argument('--out', default=str(REPO / 'bench' / 'results'))
    args = ap.parse_args(argv)
    command = 'python bench/fusion_cost.py ' + ' '.join(sys.argv[1:] if argv is None else argv)
    results = {'command': command, 'machine': f'{platform.processor() or platform.machine()}; '
                                              f'{os.cpu_count()} cores', 'robots': {}}
    lines = ['# Per-message cost of fusion in the static solve', '', f'Command: `{command}`  ',
             f"Machine: {results['machine']}", '']
    for name in args.robots:
        robot = robot_with_imu(name)
        samples = make_samples(robot, args.waypoints)
        per_repeat = []
        for _ in range(args.repeats):
            row = {}
            for label, kind, solver, inputs in ENTRIES:
                row[label] = (time_estimator(robot, samples, solver, inputs) if kind == 'est'
                              else time_processor(robot, samples, inputs))
            per_repeat.append(row)
        table = {}
        lines += [f'## {name} ({robot.num_cables} cables, {len(samples) - 1} samples, '
                  f'{args.repeats} repeats)', '',
                  '| entry | median us | minus unfused ufknn (us) | per repeat (us) |',
                  '|---|---|---|---|']
        for label, *_ in ENTRIES:
            us = np.array([r[label] for r in per_repeat]) * 1e6
            base = np.array([r['estimator unfused ufknn'] if label.startswith('estimator')
                             else r['processor encoders only'] for r in per_repeat]) * 1e6
            table[label] = {'median_us': float(np.median(us)),
                            'minus_baseline_us': float(np.median(us - base)),
                            'per_repeat_us': us.tolist()}
            lines.append(f"| {label} | {np.median(us):.1f} | {np.median(us - base):+.1f} | "
                         + ' '.join(f'{u:.1f}' for u in us) + ' |')
        lines.append('')
        results['robots'][name] = table
    lines += ['The difference is per repeat (the same repeat\'s baseline: the unfused ufknn for '
              'the estimator rows, the encoders-only processor for the processor rows), then '
              'the median.', '']
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    (out / 'fusion_cost.json').write_text(json.dumps(results, indent=2) + '\n')
    (out / 'fusion_cost.md').write_text('\n'.join(lines) + '\n')
    print('\n'.join(lines))


if __name__ == '__main__':
    main()

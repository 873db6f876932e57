#!/usr/bin/env python3
"""
Per-message cost of fk_node's processing in rigid_body mode, in process (no DDS).

What fk_node does for one 1 kHz sample of a platform with an IMU, timed
together: ``FkProcessor.handle_imu`` (read, validate, buffer) then
``FkProcessor.handle_joint_state`` (match, convert, filter interval with the
IMU update, fill platform_pose, cable_tensions, the covariance and the
odometry messages). The rclpy publish calls are not in it (bench/node_rate.py
measures the node over DDS).

Cases, each on its own message stream, interleaved over ``--repeats``
repeats in one process (a loaded machine then slows every case alike):

* ``4 cables``: the committed recording craft_like_4c_moving_midswing.mcap
  (IMU noise, encoder quantization) with its mismatched robot file;
* ``8 cables``: craft_8c_dynamic.yaml (the 8-cable CRAFT configuration with
  an assumed inertia and IMU), a 0.1 m move simulated by
  cdpr_fk.dynamic_simulation, IMU readings from it;
* for reference on the same streams: rigid_body with encoders only, and the
  static estimator (``dynamics.model static``, default ufknn solver).

Targets (issue 15): p50 <= 30 us for 4 cables, <= 60 us for 8 cables.
Writes bench/results/estimator_cost.{json,md}. Run:
``.venv/bin/python bench/estimator_cost.py [--repeats 5] [--samples 3000]``.
"""
import os

for _var in ('OPENBLAS_NUM_THREADS', 'OMP_NUM_THREADS', 'MKL_NUM_THREADS', 'NUMBA_NUM_THREADS'):
    os.environ.setdefault(_var, '1')

import argparse  # noqa: E402
import json  # noqa: E402
import platform  # noqa: E402
from pathlib import Path  # noqa: E402
import time  # noqa: E402

import numpy as np  # noqa: E402

REPO = Path(__file__).resolve().parents[1]
RESULTS = REPO / 'bench' / 'results'
RECORDING = REPO / 'recordings' / 'craft_like_4c_moving_midswing.mcap'
MISMATCHED = REPO / 'recordings' / 'craft_like_4c_moving_midswing_mismatched_robot.yaml'
TARGET_US = {4: 30.0, 8: 60.0}


def recorded_stream(count):
    """(robot path, [(imu msg, joint_states msg)]) of the 4-cable recording."""
    from cdpr_msgs_py import bags
    pairs, imu = [], None
    for m in bags.read_messages(RECORDING, ['/cdpr/imu', '/cdpr/joint_states']):
        msg = bags.deserialize(m)
        if m.topic == '/cdpr/imu':
            imu = msg
        else:
            pairs.append((imu, msg))
        if len(pairs) >= count:
            break
    return str(MISMATCHED), pairs


def simulated_stream(count, robot_name='craft_8c_dynamic'):
    """(robot path, [(imu msg, joint_states msg)]) of a simulated move of an 8-cable robot."""
    from sensor_msgs.msg import JointState

    from cdpr_fk import dynamic_simulation as ds
    from cdpr_fk.dynamics import RigidBodyModel
    from cdpr_fk.robot import load_robot, packaged_robot_path
    from cdpr_msgs_py import conversions as cv
    from cdpr_msgs_py import motion
    path = packaged_robot_path(robot_name)
    robot = load_robot(path)
    model = RigidBodyModel(robot)
    duration = count / 1000.0
    times = np.arange(0.0, duration + 0.05, 0.01)
    start = np.concatenate([model.params[:-1, :2].mean(axis=0), [0.9, 0.0, 0.0, 0.0]])
    waypoints = ds.path_waypoints(times, start, [ds.Move((0.1, 0.05, 0.0), 1.0, 0.2)])
    lengths, spath = ds.static_commands(model, waypoints)
    x0 = ds.rest_state(model, lengths[0], spath.poses[0])
    traj = ds.simulate(model, ds.LengthInput.from_samples(times, lengths), x0, duration)
    rng = np.random.default_rng(0)
    pairs = []
    for k in range(count):
        stamp = cv.ns_to_stamp(1_700_000_000 * 10**9 + k * 10**6)
        imu = motion.make_imu_message(robot.imu.frame_id, 0.02 ** 2, 0.002 ** 2)
        motion.fill_imu_message(imu, traj.imu[k, :3] + rng.normal(0, 0.02, 3),
                                traj.imu[k, 3:] + rng.normal(0, 0.002, 3), stamp)
        js = JointState()
        js.name = list(robot.joint_names)
        js.position = robot.positions_from_undeformed_lengths(traj.lengths[k]).tolist()
        js.header.stamp = stamp
        pairs.append((imu, js))
    return str(path), pairs


def time_case(robot_path, pairs, model, use_imu):
    """Per-sample seconds (array) of one pass of the processor over the stream."""
    from cdpr_fk.nodes.fk_processor import FkProcessor
    from cdpr_fk.robot import load_robot
    proc = FkProcessor(load_robot(robot_path), dynamics_model=model)
    proc.estimator.warm_up()
    proc.want_covariance = False          # as in fk_node without a covariance subscriber
    clock = time.perf_counter
    handle_imu, handle_joint_state = proc.handle_imu, proc.handle_joint_state
    imu0, js0 = pairs[0]                  # the seed (a cold start), not timed
    if use_imu:
        handle_imu(imu0)
    handle_joint_state(js0)
    times = np.empty(len(pairs) - 1)
    for k in range(1, len(pairs)):
        imu, js = pairs[k]
        t0 = clock()
        if use_imu:
            handle_imu(imu)
        out = handle_joint_state(js)
        times[k - 1] = clock() - t0
        if out is None:
            raise RuntimeError(f'{model}: sample {k} published nothing: {proc.last_error}')
    return times


def main(argv=None):
    """Run the interleaved timing; write bench/results/estimator_cost.{json,md}."""
    ap = argparse.ArgumentParser(description=__doc__.strip().split('\n')[0])
    ap.add_argument('--repeats', type=int, default=5)
    ap.add_argument('--samples', type=int, default=3000, help='samples per stream (1 kHz)')
    ap.add_argument('--out', default=str(RESULTS))
    args = ap.parse_args(argv)
    command = 'python bench/estimator_cost.py ' + ' '.join(argv if argv is not None else [])
    streams = {4: recorded_stream(args.samples), 8: simulated_stream(args.samples)}
    cases = [(m, model, imu) for m in (4, 8)
             for model, imu in (('rigid_body', True), ('rigid_body', False), ('static', False))]
    per_repeat = {case: [] for case in cases}
    for _ in range(args.repeats):
        for case in cases:
            m, model, imu = case
            t = time_case(*streams[m], model, imu) * 1e6
            per_repeat[case].append({'p50': float(np.percentile(t, 50)),
                                     'p90': float(np.percentile(t, 90)),
                                     'p99': float(np.percentile(t, 99))})
    rows = []
    for (m, model, imu), reps in per_repeat.items():
        p50 = [r['p50'] for r in reps]
        rows.append({'cables': m, 'model': model, 'imu': imu,
                     'p50_us': float(np.median(p50)), 'p50_us_per_repeat': p50,
                     'p90_us': float(np.median([r['p90'] for r in reps])),
                     'p99_us': float(np.median([r['p99'] for r in reps])),
                     'target_p50_us': TARGET_US[m] if model == 'rigid_body' and imu else None})
    load = os.getloadavg()
    result = {'command': command, 'machine': f'{platform.machine()}; {os.cpu_count()} cores',
              'load_average_1min': load[0], 'samples': args.samples, 'repeats': args.repeats,
              'rows': rows}
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    (out / 'estimator_cost.json').write_text(json.dumps(result, indent=2) + '\n')
    lines = ['# Per-message cost of fk_node\'s processing, in process\n',
             f'Command: `{command}`  ', f"Machine: {result['machine']}, 1-min load average "
             f'{load[0]:.1f} when it finished  ',
             f'{args.samples} samples per stream, median over {args.repeats} interleaved repeats; '
             'handle_imu + handle_joint_state per sample (no publish).\n',
             '| cables | dynamics.model | inputs | p50 us | p90 us | p99 us | target p50 |',
             '|---|---|---|---|---|---|---|']
    for r in rows:
        target = f"<= {r['target_p50_us']:.0f} us" if r['target_p50_us'] else '-'
        lines.append(f"| {r['cables']} | {r['model']} | "
                     f"{'encoders + IMU' if r['imu'] else 'encoders'} | {r['p50_us']:.1f} | "
                     f"{r['p90_us']:.1f} | {r['p99_us']:.1f} | {target} |")
    (out / 'estimator_cost.md').write_text('\n'.join(lines) + '\n')
    print('\n'.join(lines))


if __name__ == '__main__':
    main()

#!/usr/bin/env python3
"""
Measure what the covariance adds per message in-process, against the solve itself.

fk_node's message handling (:class:`cdpr_fk.nodes.fk_processor.FkProcessor`,
no ROS spinning) is fed the dense simulated spiral of each packaged robot
(at 1 kHz and 0.25 m/s, warm-started solver). Per message, in the same run:
the solve time (the solver's own ``solve_time``), the covariance step
(``StaticEstimator._update_covariance``: Jacobian at the solution, F_y^-1 F_x,
the 6x6 and m x m products and the fixed-axis mapping; the processor then
copies it into the PoseWithCovarianceStamped), and the whole
``handle_joint_state``. Then the same messages once more with the covariance
switched off (``processor.want_covariance = False``, as fk_node does while
nobody subscribes) for the total without it.

Writes bench/results/covariance.{json,md}. Run:
``.venv/bin/python bench/covariance.py`` (options: ``--messages``,
``--solvers``, ``--robots``, ``--repeats``).
"""
from __future__ import annotations

import argparse
import json
import os
import platform
import sys
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
RESULTS = REPO / 'bench' / 'results'


def _messages(robot, model, count: int):
    from sensor_msgs.msg import JointState

    from cdpr_fk.simulation import densify, simulate_path, spiral_path
    from cdpr_msgs_py import conversions as cv

    wps = densify(spiral_path(model, n=50), 1000.0, 0.25)[:count]
    truth = simulate_path(model, wps, check_stability=False)
    out = []
    for k, la in enumerate(truth.undeformed_lengths):
        msg = JointState()
        msg.name = list(robot.joint_names)
        msg.position = [float(v) for v in (la - robot.length_offset) / robot.length_per_unit]
        cv.ns_to_stamp(k * 1_000_000, msg.header.stamp)
        out.append(msg)
    return out


def _percentiles(values_s) -> dict:
    v = np.asarray(values_s) * 1e6
    return {'p50_us': float(np.percentile(v, 50)), 'p99_us': float(np.percentile(v, 99)),
            'mean_us': float(v.mean())}


def run(robot_name: str, solver: str, count: int) -> dict:
    """Return the per-message timings of one robot and solver."""
    from cdpr_fk.kinetostatics import KinetostaticModel
    from cdpr_fk.nodes.fk_processor import FkProcessor
    from cdpr_fk.robot import load_robot, packaged_robot_path

    robot = load_robot(packaged_robot_path(robot_name))
    model = KinetostaticModel(robot)
    msgs = _messages(robot, model, count)
    proc = FkProcessor(robot, solver=solver)
    est = proc.estimator
    inner = est._update_covariance
    cov_times = []

    def timed(*args):
        t0 = time.perf_counter()
        inner(*args)
        cov_times.append(time.perf_counter() - t0)

    est._update_covariance = timed
    # first message: the cold start (not timed); then the warm-started path
    proc.handle_joint_state(msgs[0])
    solve, total = [], []
    for msg in msgs[1:]:
        t0 = time.perf_counter()
        out = proc.handle_joint_state(msg)
        total.append(time.perf_counter() - t0)
        if out is None:
            raise RuntimeError(f'{robot_name}/{solver}: a message published no pose')
        solve.append(est.last_result.solve_time)
    cov_times = cov_times[1:]
    assert est.covariance_failed == 0 and est.covariances_out == len(msgs)
    # the same messages without the covariance, the solver re-seeded alike
    proc2 = FkProcessor(robot, solver=solver)
    proc2.want_covariance = False
    proc2.handle_joint_state(msgs[0])
    total_off = []
    for msg in msgs[1:]:
        t0 = time.perf_counter()
        proc2.handle_joint_state(msg)
        total_off.append(time.perf_counter() - t0)
    return {'robot': robot_name, 'cables': robot.num_cables, 'solver': solver,
            'messages': len(msgs) - 1,
            'solve': _percentiles(solve), 'covariance': _percentiles(cov_times),
            'handle_with_covariance': _percentiles(total),
            'handle_without_covariance': _percentiles(total_off),
            'covariance_over_solve_p50': float(np.median(cov_times) / np.median(solve))}


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument('--messages', type=int, default=5000)
    parser.add_argument('--solvers', nargs='+', default=['ufknn', 'newton'])
    parser.add_argument('--robots', nargs='+',
                        default=['craft_like_4c', 'asymmetric_3c', 'craft_8c'])
    parser.add_argument('--repeats', type=int, default=3,
                        help='passes per robot and solver; the table shows the pass with the '
                             'lowest whole-message p50 (the least disturbed on a shared machine)')
    parser.add_argument('--out', default=str(RESULTS))
    args = parser.parse_args(argv)
    from cdpr_fk.solvers import warm_up
    warm_up()
    rows, passes = [], []
    for r in args.robots:
        for s in args.solvers:
            runs = [run(r, s, args.messages) for _ in range(max(1, args.repeats))]
            passes.append(runs)
            rows.append(min(runs, key=lambda x: x['handle_with_covariance']['p50_us']))
    results = {
        'machine': f'{platform.processor() or platform.machine()}; {os.cpu_count()} cores',
        'python': sys.version.split()[0],
        'command': 'python bench/covariance.py ' + ' '.join(argv if argv is not None
                                                            else sys.argv[1:]),
        'date_utc': time.strftime('%Y-%m-%d %H:%M:%S', time.gmtime()),
        'load_average_1min': os.getloadavg()[0],
        'rows': rows,
        'all_passes': passes,
    }
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    (out / 'covariance.json').write_text(json.dumps(results, indent=2) + '\n')
    lines = ['# Covariance cost per message (in-process, FkProcessor)', '',
             'Command: `.venv/bin/' + results['command'].strip() + '`  ',
             'Machine: ' + results['machine'] + ', Python ' + results['python'] + ', '
             + results['date_utc'] + ' UTC, load average ' + f"{results['load_average_1min']:.1f}"
             + ' (shared machine). Dense spiral at 1 kHz, 0.25 m/s, warm-started; best of '
             + f'{args.repeats} passes by whole-message p50 (all passes in the JSON).', '',
             '| robot | m | solver | solve p50 / p99 (us) | covariance p50 / p99 (us) | '
             'handle with / without covariance p50 (us) |',
             '|---|---|---|---|---|---|']
    for r in rows:
        lines.append(
            f"| {r['robot']} | {r['cables']} | {r['solver']} | "
            f"{r['solve']['p50_us']:.1f} / {r['solve']['p99_us']:.1f} | "
            f"{r['covariance']['p50_us']:.1f} / {r['covariance']['p99_us']:.1f} | "
            f"{r['handle_with_covariance']['p50_us']:.1f} / "
            f"{r['handle_without_covariance']['p50_us']:.1f} |")
    lines += ['', 'The covariance step is StaticEstimator._update_covariance: the Jacobian at the '
              'solution, F_y^-1 F_x, the products and the fixed-axis mapping (the copy into the '
              'message is in the whole-message figures; publishing is not included; see node_rate.md for the node at 1 kHz).']
    (out / 'covariance.md').write_text('\n'.join(lines) + '\n')
    print('\n'.join(lines))
    return 0


if __name__ == '__main__':
    sys.exit(main())

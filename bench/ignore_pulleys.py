#!/usr/bin/env python3
"""
Measure the cost of ignoring swivel pulleys.

Ground truth from the pulley model (``--pulley-robot``, default
craft_like_4c_pulley) along the dense spiral of bench/paper_spiral.py
(1 kHz at 0.25 m/s, gravity protocol); the undeformed lengths it gives are
solved by a straight-cable FK (``--straight-robot``, default craft_like_4c:
the same robot without the pulley keys), cold start on the first waypoint
and warm-started Newton after. Reports the mean and max position error (mm)
and orientation error (deg, angle of R_est^T R_true) and writes
bench/results/ignore_pulleys.{json,md}.

Run: ``.venv/bin/python bench/ignore_pulleys.py``.
"""
import argparse
import json
import os
from pathlib import Path
import platform
import sys

for _var in ('OPENBLAS_NUM_THREADS', 'OMP_NUM_THREADS', 'MKL_NUM_THREADS', 'NUMBA_NUM_THREADS'):
    os.environ.setdefault(_var, '1')

import numpy as np  # noqa: E402

from cdpr_fk.kinetostatics import KinetostaticModel, rotation_matrix  # noqa: E402
from cdpr_fk.robot import load_robot, packaged_robot_path  # noqa: E402
from cdpr_fk.simulation import densify, simulate_path, spiral_path  # noqa: E402
from cdpr_fk.solvers import cold_start, make_solver  # noqa: E402

RESULTS = Path(__file__).resolve().parent / 'results'


def _robot(name):
    if name.endswith(('.yaml', '.yml')) or Path(name).exists():
        return load_robot(name)
    return load_robot(packaged_robot_path(name))


def main(argv=None):
    """Run the comparison and write the result files."""
    parser = argparse.ArgumentParser(description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument('--pulley-robot', default='craft_like_4c_pulley')
    parser.add_argument('--straight-robot', default='craft_like_4c')
    parser.add_argument('--speed', type=float, default=0.25, help='m/s along the dense path')
    parser.add_argument('--rate', type=float, default=1000.0, help='Hz of the dense path')
    parser.add_argument('--out', default=str(RESULTS))
    args = parser.parse_args(argv)
    truth_model = KinetostaticModel(_robot(args.pulley_robot))
    straight = KinetostaticModel(_robot(args.straight_robot))
    if straight.has_pulleys:
        parser.error(f'{args.straight_robot} has pulleys: give the robot without them')
    waypoints = densify(spiral_path(truth_model, n=50), args.rate, args.speed)
    truth = simulate_path(truth_model, waypoints, check_stability=False)
    solver = make_solver('newton', straight)
    first = cold_start(straight, truth.undeformed_lengths[0])
    if not first.acceptable:
        sys.exit(f'straight model: no equilibrium for the first waypoint ({first.message})')
    solver.initialize(first.pose, first.tensions, truth.undeformed_lengths[0])
    pos_err, ori_err, ten_err = [], [], []
    failed = 0
    for k in range(len(truth)):
        res = solver.solve(truth.undeformed_lengths[k])
        if not res.acceptable:
            failed += 1
            continue
        pos_err.append(np.linalg.norm(res.pose[:3] - truth.poses[k, :3]))
        rel = rotation_matrix(res.pose[3:]).T @ rotation_matrix(truth.poses[k, 3:])
        ori_err.append(np.degrees(np.arccos(np.clip((np.trace(rel) - 1) / 2, -1.0, 1.0))))
        ten_err.append(np.abs(res.tensions - truth.tensions[k]).max())
    pos_mm, ori, ten = np.array(pos_err) * 1e3, np.array(ori_err), np.array(ten_err)
    extra = truth.elongated_lengths - np.stack([straight.elongated_lengths(p)
                                                for p in truth.poses])
    results = {
        'command': 'python bench/ignore_pulleys.py ' + ' '.join(
            argv if argv is not None else sys.argv[1:]),
        'machine': f'{platform.processor() or platform.machine()}; {os.cpu_count()} cores',
        'pulley_robot': args.pulley_robot, 'straight_robot': args.straight_robot,
        'pulley_radius_m': truth_model.pulley_radius.tolist(),
        'waypoints': len(truth), 'solved': len(pos_err), 'failed': failed,
        'position_error_mm': {'mean': float(pos_mm.mean()), 'max': float(pos_mm.max())},
        'orientation_error_deg': {'mean': float(ori.mean()), 'max': float(ori.max())},
        'tension_error_N': {'mean': float(ten.mean()), 'max': float(ten.max())},
        'pulley_minus_straight_length_mm': {
            'min': float(extra.min() * 1e3), 'max': float(extra.max() * 1e3),
            'pose_dependent_range_max': float(np.max(extra.max(0) - extra.min(0)) * 1e3)},
    }
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    text = json.dumps(results, indent=2) + '\n'
    tmp = out / 'ignore_pulleys.json.tmp'
    tmp.write_text(text)
    tmp.replace(out / 'ignore_pulleys.json')
    md = '\n'.join([
        '# Cost of ignoring swivel pulleys\n',
        f"Command: `{results['command']}`  ",
        f"Machine: {results['machine']}\n",
        f"Truth: {args.pulley_robot} (pulley radii {results['pulley_radius_m']} m), dense spiral, "
        f"{len(truth)} waypoints, gravity. FK: {args.straight_robot} (straight cables), Newton, "
        f'warm-started after a cold start.\n',
        '| quantity | mean | max |', '|---|---|---|',
        f"| position error (mm) | {pos_mm.mean():.2f} | {pos_mm.max():.2f} |",
        f"| orientation error (deg) | {ori.mean():.3f} | {ori.max():.3f} |",
        f"| tension error (N) | {ten.mean():.3f} | {ten.max():.3f} |",
        '',
        f"Solved {len(pos_err)}/{len(truth)}. Pulley minus straight elongated length: "
        f"{results['pulley_minus_straight_length_mm']['min']:.1f} to "
        f"{results['pulley_minus_straight_length_mm']['max']:.1f} mm, of which up to "
        f"{results['pulley_minus_straight_length_mm']['pose_dependent_range_max']:.1f} mm "
        'varies along the path on one cable.', ''])
    tmp = out / 'ignore_pulleys.md.tmp'
    tmp.write_text(md)
    tmp.replace(out / 'ignore_pulleys.md')
    print(md)


if __name__ == '__main__':
    main()

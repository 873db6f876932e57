#!/usr/bin/env python3
"""
What the static FK gets wrong on the moving recordings (the "before" figure of docs/dynamics.md).

For each recording (default: the two ``recordings/craft_like_4c_moving*.mcap``)
the existing solvers solve, per sample, the static equilibrium of the
encoder lengths (``/cdpr/joint_states``) with the robot file of the sidecar
(``estimator_robot_file`` where there is one: the kinetostatics are the
same) under the robot's weight, as fk_node does in ``dynamics.model
static``: a cold start on the first sample, then warm-started. The result is
compared with the truth (``/laser_tracker/pose``; ``/load_cells/tensions``)
over the phases of the recording (from the sidecar: before the first move,
each move, the swing after it, each circle, the rest, and the samples with a
slack cable). A last row solves the static FK again with the true inertial
wrench (gravity minus m a_P and I alpha + w x I w, from central differences
of ``/laser_tracker/twist``) instead of the weight: what is left is the
cable damping (and the differences).

Writes bench/results/static_fk_on_moving.{json,md,png}.
Run: ``.venv/bin/python bench/static_fk_on_moving.py`` (about 1 min).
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
import yaml  # noqa: E402

from cdpr_fk.kinetostatics import KinetostaticModel, rotation_matrix  # noqa: E402
from cdpr_fk.robot import load_robot  # noqa: E402
from cdpr_fk.solvers import cold_start, make_solver  # noqa: E402
from cdpr_msgs_py import bags, conversions, motion  # noqa: E402

REPO = Path(__file__).resolve().parents[1]
RESULTS = REPO / 'bench' / 'results'
DEFAULT_BAGS = [REPO / 'recordings' / 'craft_like_4c_moving.mcap',
                REPO / 'recordings' / 'craft_like_4c_moving_midswing.mcap']


def read(path: Path):
    """Return (sidecar, robot, times (N,), lengths (N, m), poses (N, 6), twists, tensions)."""
    side = yaml.safe_load(path.with_suffix('.yaml').read_text())
    robot_file = (path.parent / side['estimator_robot_file'] if side.get('estimator_robot_file')
                  else REPO / side['robot_file'])
    robot = load_robot(robot_file)
    series = {}
    with bags.open_bag(path) as bag:
        for message in bag.messages():
            series.setdefault(message.topic, []).append(bags.deserialize(message))
    times = np.array([conversions.stamp_to_sec(m.header.stamp)
                      for m in series['/cdpr/joint_states']])
    lengths = np.array([robot.undeformed_lengths_from_positions(m.position)
                        for m in series['/cdpr/joint_states']])
    poses = np.array([conversions.pose_stamped_to_array(m) for m in series['/laser_tracker/pose']])
    twists = np.array([motion.twist_stamped_to_array(m) for m in series['/laser_tracker/twist']])
    tensions = np.array([m.effort for m in series['/load_cells/tensions']])
    return side, robot, times - times[0], lengths, poses, twists, tensions


def phases(side, times):
    """Return {name: boolean mask (N,)} of the recording's phases."""
    dyn = side['dynamics']
    events = sorted([(m['start_s'], m['start_s'] + m['duration_s'], f'move {k + 1}')
                     for k, m in enumerate(dyn.get('moves', []))]
                    + [(c['start_s'], c['start_s'] + (c['duration_s'] or times[-1] - c['start_s']),
                        f'circle {k + 1}') for k, c in enumerate(dyn.get('circles', []))])
    out = {'all': np.ones(len(times), bool)}
    if any(dyn['initial_twist']) or any(dyn['initial_offset']):
        out['first 0.5 s (mid-swing start)'] = times < 0.5
        out['after the first 0.5 s'] = times >= 0.5
    cursor = 0.0
    for start, end, name in events:
        if start > cursor + 1e-9:
            out['at rest' if cursor == 0.0 and not any(dyn['initial_twist']) else
                f'swing before {name}'] = (times >= cursor) & (times < start)
        out[name] = (times >= start) & (times <= end)
        cursor = end
    if cursor < times[-1]:
        out['swing after the last move/circle'] = times > cursor
    return out


def inertial_wrenches(robot, poses, twists, times):
    """Gravity minus the inertial wrench at P (N, 6), base frame, from the recorded twist."""
    h = np.gradient(times)
    acc = np.gradient(twists, axis=0) / h[:, None]
    out = np.empty((len(times), 6))
    g = np.array([0.0, 0.0, -robot.gravity])
    for k, (pose, tw, a) in enumerate(zip(poses, twists, acc)):
        R = rotation_matrix(pose[3:])
        c = R @ robot.center_of_mass
        Ic = R @ robot.inertia @ R.T
        w, alpha = tw[3:], a[3:]
        a_c = a[:3] + np.cross(alpha, c) + np.cross(w, np.cross(w, c))
        force = robot.mass * (g - a_c)
        torque = np.cross(c, force) - Ic @ alpha - np.cross(w, Ic @ w)
        out[k] = np.concatenate([force, torque])
    return out


def solve_all(model, solver_name, lengths, wrenches=None):
    """Static FK per sample: (poses (N, 6), tensions (N, m), failures)."""
    solver = make_solver(solver_name, model)
    w0 = None if wrenches is None else wrenches[0]
    first = cold_start(model, lengths[0], w0)
    if not first.acceptable:
        sys.exit(f'no static equilibrium for the first sample: {first.message}')
    solver.initialize(first.pose, first.tensions, lengths[0], w0)
    poses = np.full((len(lengths), 6), np.nan)
    tensions = np.full(lengths.shape, np.nan)
    failed = 0
    for k, la in enumerate(lengths):
        res = solver.solve(la, None if wrenches is None else wrenches[k])
        if res.acceptable:
            poses[k], tensions[k] = res.pose, res.tensions
        else:
            failed += 1
    return poses, tensions, failed


def errors(est, truth):
    """Position error (mm) and rotation angle of R_est^T R_true (deg), per sample."""
    pos = 1e3 * np.linalg.norm(est[:, :3] - truth[:, :3], axis=1)
    ang = np.empty(len(est))
    for k in range(len(est)):
        rel = rotation_matrix(est[k, 3:]).T @ rotation_matrix(truth[k, 3:])
        ang[k] = np.degrees(np.arccos(np.clip((np.trace(rel) - 1) / 2, -1.0, 1.0)))
    return pos, ang


def stats(values, mask):
    v = values[mask & np.isfinite(values)]
    return {'mean': round(float(v.mean()), 4), 'max': round(float(v.max()), 4)} if v.size else None


def main(argv=None):
    """Run the measurement and write the result files."""
    parser = argparse.ArgumentParser(description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument('bags', nargs='*', type=Path, default=DEFAULT_BAGS)
    parser.add_argument('--solvers', nargs='+', default=['newton', 'ufknn'])
    parser.add_argument('--out', type=Path, default=RESULTS)
    args = parser.parse_args(argv)
    results = {'command': 'python bench/static_fk_on_moving.py ' + ' '.join(
        argv if argv is not None else sys.argv[1:]),
        'machine': f'{platform.processor() or platform.machine()}; {os.cpu_count()} cores',
        'recordings': {}}
    curves = {}
    for path in args.bags:
        side, robot, times, lengths, truth, twists, tensions = read(path)
        model = KinetostaticModel(robot)
        masks = phases(side, times)
        slack = np.any(tensions <= 0.0, axis=1) if not side['noise']['enabled'] else None
        if slack is not None and slack.any():
            masks['slack cable'] = slack
        entry = {'robot_file': side.get('estimator_robot_file') or side['robot_file'],
                 'samples': len(times), 'rows': {}}
        for name in args.solvers + ['newton + true inertial wrench']:
            wrenches = (inertial_wrenches(load_robot(REPO / side['robot_file']), truth, twists,
                                          times) if 'inertial' in name else None)
            poses, fk_tensions, failed = solve_all(model, name.split()[0], lengths, wrenches)
            pos, ang = errors(poses, truth)
            ten = np.abs(fk_tensions - tensions).max(axis=1)
            entry['rows'][name] = {'failed': failed, 'phases': {
                phase: {'samples': int(mask.sum()), 'position_mm': stats(pos, mask),
                        'orientation_deg': stats(ang, mask), 'tension_N': stats(ten, mask)}
                for phase, mask in masks.items()}}
            if name == args.solvers[0]:
                curves[path.stem] = (times, pos, ang, slack)
        results['recordings'][path.name] = entry
    write(args.out, results, curves)


def write(out: Path, results: dict, curves: dict):
    out.mkdir(parents=True, exist_ok=True)
    (out / 'static_fk_on_moving.json').write_text(json.dumps(results, indent=2) + '\n')
    lines = ['# Static FK on the moving recordings (the "before" of docs/dynamics.md)\n',
             f"Command: `{results['command']}`  ", f"Machine: {results['machine']}\n",
             'Per sample: static equilibrium of the encoder lengths (cold start, then warm '
             'started) against the tracker truth; orientation = angle of R_est^T R_true; '
             'tension = largest |t_FK - t_true| over the cables.\n']
    for name, entry in results['recordings'].items():
        lines += [f"## {name} (robot file {entry['robot_file']}, {entry['samples']} samples)\n",
                  '| FK | phase | samples | position mm mean / max | orientation deg mean / max '
                  '| tension N mean / max |', '|---|---|---|---|---|---|']
        for row, data in entry['rows'].items():
            for phase, v in data['phases'].items():
                def fmt(s, d):
                    return f"{s['mean']:.{d}f} / {s['max']:.{d}f}" if s else '-'
                lines.append(f"| {row} | {phase} | {v['samples']} | {fmt(v['position_mm'], 2)} "
                             f"| {fmt(v['orientation_deg'], 3)} | {fmt(v['tension_N'], 2)} |")
            lines.append(f"| {row} | failed solves | {data['failed']} | | | |")
        lines.append('')
    (out / 'static_fk_on_moving.md').write_text('\n'.join(lines))
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt
    fig, axes = plt.subplots(2, len(curves), figsize=(5.5 * len(curves), 5), squeeze=False,
                             sharex='col')
    for col, (stem, (t, pos, ang, slack)) in enumerate(curves.items()):
        axes[0, col].plot(t, pos, lw=0.8)
        axes[1, col].plot(t, ang, lw=0.8, color='tab:red')
        axes[0, col].set_title(stem, fontsize=9)
        axes[0, col].set_ylabel('position error (mm)')
        axes[1, col].set_ylabel('orientation error (deg)')
        axes[1, col].set_xlabel('time (s)')
        if slack is not None and slack.any():
            for ax in axes[:, col]:
                ax.fill_between(t, 0, 1, where=slack, transform=ax.get_xaxis_transform(),
                                color='k', alpha=0.2, label='slack cable')
            axes[0, col].legend(fontsize=8)
    fig.suptitle('static FK from the encoder lengths vs truth (moving platform)', fontsize=10)
    fig.tight_layout()
    fig.savefig(out / 'static_fk_on_moving.png', dpi=110)
    print('\n'.join(lines))


if __name__ == '__main__':
    main()

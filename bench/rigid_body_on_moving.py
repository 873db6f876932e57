#!/usr/bin/env python3
"""
The rigid_body estimator on the moving recordings, beside the static FK (docs/dynamics_estimator.md).

Each recording (``recordings/craft_like_4c_moving*.mcap``) is replayed in
log-time order through fk_node's processor (``FkProcessor``: the code
fk_node runs per message, without DDS; tests/test_pipeline_moving.py checks
the same figures through replay_node -> fk_node -> compare_node) with the
robot file its sidecar names for estimators (``estimator_robot_file``, e.g.
inertia +10 % and damping +50 %), in these cases:

* ``static``: ``dynamics.model static`` (the default ufknn solver);
* ``rigid_body, encoders``: the IMU topic not given to the node;
* ``rigid_body, encoders + IMU``;
* ``rigid_body, encoders + IMU + load cells`` (``/load_cells/tensions``
  given as ``measured_tensions``; mid-swing recording only).

Against the truth (``/laser_tracker/pose``; ``/laser_tracker/twist``, base
frame, rotated into the platform frame by the true orientation): position
error, orientation error per axis (roll, pitch, yaw differences as
compare_node reports them), twist error (rms of the norms), and the NEES of
the published pose and twist covariances (6 each: mean 6 if consistent; the
share below the 95 % chi-square bound 12.59 should be 0.95), all samples and
after the first 0.5 s. Writes bench/results/rigid_body_on_moving.{json,md}
and docs/figures/dynamics_estimator_error.png.
Run: ``.venv/bin/python bench/rigid_body_on_moving.py`` (about 1 min).
"""
import argparse
import json
import os
from pathlib import Path
import platform

for _var in ('OPENBLAS_NUM_THREADS', 'OMP_NUM_THREADS', 'MKL_NUM_THREADS', 'NUMBA_NUM_THREADS'):
    os.environ.setdefault(_var, '1')

import numpy as np  # noqa: E402
import yaml  # noqa: E402

REPO = Path(__file__).resolve().parents[1]
RESULTS = REPO / 'bench' / 'results'
FIGURE = REPO / 'docs' / 'figures' / 'dynamics_estimator_error.png'
RECORDINGS = [REPO / 'recordings' / 'craft_like_4c_moving.mcap',
              REPO / 'recordings' / 'craft_like_4c_moving_midswing.mcap']
CHI2_95_6 = 12.5916
CASES = (('static', 'static', False, False), ('rigid_body, encoders', 'rigid_body', False, False),
         ('rigid_body, encoders + IMU', 'rigid_body', True, False),
         ('rigid_body, encoders + IMU + load cells', 'rigid_body', True, True))


def robot_file(bag: Path) -> Path:
    side = yaml.safe_load(bag.with_suffix('.yaml').read_text())
    if side.get('estimator_robot_file'):
        return bag.parent / side['estimator_robot_file']
    return REPO / side['robot_file']


def load(bag: Path):
    """Return the recording's messages in log-time order and its truth by stamp (ns)."""
    from cdpr_msgs_py import bags
    from cdpr_msgs_py import conversions as cv
    messages, poses, twists = [], {}, {}
    for m in bags.read_messages(bag):
        msg = bags.deserialize(m)
        stamp = cv.stamp_to_ns(msg.header.stamp)
        if m.topic == '/laser_tracker/pose':
            poses[stamp] = msg
        elif m.topic == '/laser_tracker/twist':
            t = msg.twist
            twists[stamp] = np.array([t.linear.x, t.linear.y, t.linear.z,
                                      t.angular.x, t.angular.y, t.angular.z])
        else:
            messages.append((m.topic, msg))
    return messages, poses, twists


def replay(robot_path: Path, messages, model: str, imu: bool, load_cells: bool):
    """Drive FkProcessor; {stamp: (pose, twist, pose covariance, twist covariance)}, diagnostics."""
    from cdpr_fk.nodes.fk_processor import FkProcessor
    from cdpr_fk.robot import load_robot
    from cdpr_msgs_py import conversions as cv
    proc = FkProcessor(load_robot(robot_path), dynamics_model=model)
    proc.want_covariance = True
    est = proc.estimator
    out = {}
    for topic, msg in messages:
        if topic == '/cdpr/imu':
            if imu:
                proc.handle_imu(msg)
        elif topic == '/load_cells/tensions':
            if load_cells:
                proc.handle_tensions(msg)
        elif topic == '/cdpr/joint_states' and proc.handle_joint_state(msg) is not None:
            twist = None if est.twist is None else est.twist.copy()
            tcov = None if est.twist_covariance is None else est.twist_covariance.copy()
            out[cv.stamp_to_ns(msg.header.stamp)] = (est.pose.copy(), twist,
                                                     est.pose_covariance.copy(), tcov)
    return out, dict(proc.diagnostic_values())


def errors(out, poses, twists):
    """
    Per matched sample: t (s), position mm, |roll|, |pitch|, |yaw| deg, velocity mm/s and
    angular velocity rad/s error norms, NEES of pose and twist, rotation angle of R_est R_true^T.
    """
    from cdpr_fk.rotation import rotation_matrix
    from cdpr_msgs_py import conversions as cv
    t0 = min(poses)
    rows = []
    for stamp, (pose, twist, pcov, tcov) in sorted(out.items()):
        truth = cv.pose_stamped_to_array(poses[stamp])
        R_true = rotation_matrix(truth[3:])
        d = rotation_matrix(pose[3:]) @ R_true.T
        e_pose = np.concatenate([pose[:3] - truth[:3],
                                 0.5 * np.array([d[2, 1] - d[1, 2], d[0, 2] - d[2, 0],
                                                 d[1, 0] - d[0, 1]])])
        axes = np.degrees(np.abs((pose[3:] - truth[3:] + np.pi) % (2 * np.pi) - np.pi))
        angle = np.degrees(np.arccos(np.clip((np.trace(d) - 1.0) / 2.0, -1.0, 1.0)))
        row = [(stamp - t0) * 1e-9, np.linalg.norm(e_pose[:3]) * 1e3, *axes,
               np.nan, np.nan, np.nan, np.nan, angle]
        if twist is not None and stamp in twists:
            tw = twists[stamp]
            e_tw = twist - np.concatenate([R_true.T @ tw[:3], R_true.T @ tw[3:]])
            row[5:7] = np.linalg.norm(e_tw[:3]) * 1e3, np.linalg.norm(e_tw[3:])
            row[7] = e_pose @ np.linalg.solve(pcov, e_pose)
            row[8] = e_tw @ np.linalg.solve(tcov, e_tw)
        rows.append(row)
    return np.array(rows)


def by_phase(e, side):
    """{phase: (position mean, max mm, rotation angle mean, max deg)}, phases as bench/static_fk_on_moving.py."""
    import sys
    sys.path.insert(0, str(REPO / 'bench'))
    from static_fk_on_moving import phases
    out = {}
    for name, mask in phases(side, e[:, 0]).items():
        if mask.any():
            v = e[mask]
            out[name] = [int(mask.sum()), float(v[:, 1].mean()), float(v[:, 1].max()),
                         float(v[:, 9].mean()), float(v[:, 9].max())]
    return out


def summarize(e, t_skip):
    e = e[e[:, 0] >= t_skip]
    rms = (lambda v: float(np.sqrt(np.nanmean(v ** 2))) if np.isfinite(v).any() else None)
    mean = (lambda v: float(np.nanmean(v)) if np.isfinite(v).any() else None)
    share = (lambda v: float(np.mean(v[np.isfinite(v)] <= CHI2_95_6))
             if np.isfinite(v).any() else None)
    return {'samples': int(len(e)), 'position_mm': {'mean': float(e[:, 1].mean()),
                                                    'max': float(e[:, 1].max())},
            'orientation_deg_max': {'roll': float(e[:, 2].max()), 'pitch': float(e[:, 3].max()),
                                    'yaw': float(e[:, 4].max())},
            'velocity_rms_mm_s': rms(e[:, 5]), 'angular_velocity_rms_rad_s': rms(e[:, 6]),
            'nees_pose_mean': mean(e[:, 7]), 'nees_twist_mean': mean(e[:, 8]),
            'nees_pose_below_chi2_95': share(e[:, 7]),
            'nees_twist_below_chi2_95': share(e[:, 8])}


def figure(series, path: Path) -> None:
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt
    fig, axes = plt.subplots(2, len(series), figsize=(6 * len(series), 6.5), squeeze=False)
    for col, (name, cases) in enumerate(series.items()):
        for label, e in cases.items():
            axes[0, col].semilogy(e[:, 0], np.maximum(e[:, 1], 1e-5), label=label, lw=0.8)  # floor 1e-5
            axes[1, col].semilogy(e[:, 0], np.maximum(e[:, 2:5].max(axis=1), 1e-5), label=label,
                                  lw=0.8)
        axes[0, col].set_title(name, fontsize=9)
        axes[0, col].set_ylabel('position error (mm)')
        axes[1, col].set_ylabel('orientation error, worst axis (deg)')
        axes[1, col].set_xlabel('time (s)')
        for ax in axes[:, col]:
            ax.grid(True, which='both', alpha=0.3)
        axes[0, col].legend(fontsize=7)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)


def main(argv=None):
    """Replay each recording through each case; write the tables and the figure."""
    ap = argparse.ArgumentParser(description=__doc__.strip().split('\n')[0])
    ap.add_argument('--out', default=str(RESULTS))
    ap.add_argument('--figure', default=str(FIGURE))
    args = ap.parse_args(argv)
    command = 'python bench/rigid_body_on_moving.py ' + ' '.join(argv or [])
    result = {'command': command, 'machine': f'{platform.machine()}; {os.cpu_count()} cores',
              'recordings': {}}
    series = {}
    for bag in RECORDINGS:
        robot_path = robot_file(bag)
        messages, poses, twists = load(bag)
        has_cells = any(topic == '/load_cells/tensions' for topic, _ in messages)
        rec, curves = {'robot_file': str(robot_path.relative_to(REPO)), 'cases': {}}, {}
        for label, model, imu, cells in CASES:
            if cells and (not has_cells or 'midswing' not in bag.name):
                continue
            out, diag = replay(robot_path, messages, model, imu, cells)
            e = errors(out, poses, twists)
            side = yaml.safe_load(bag.with_suffix('.yaml').read_text())
            rec['cases'][label] = {'all': summarize(e, 0.0), 'after_0.5_s': summarize(e, 0.5),
                                   'phases': by_phase(e, side),
                                   'published': len(out),
                                   'reseeds': diag.get('re-seeds'),
                                   'imu_fused': diag.get('imu fused')}
            if not cells:
                curves[label] = e
            print(bag.name, label, json.dumps(rec['cases'][label]['after_0.5_s']), flush=True)
        result['recordings'][bag.name] = rec
        series[f'{bag.name}\nrobot file {robot_path.name}'] = curves
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    (out / 'rigid_body_on_moving.json').write_text(json.dumps(result, indent=2) + '\n')
    write_markdown(result, out / 'rigid_body_on_moving.md')
    figure(series, Path(args.figure))


def _fmt(v, digits=3):
    return '-' if v is None else f'{v:.{digits}f}'


def write_markdown(result, path: Path) -> None:
    lines = ['# The rigid_body estimator on the moving recordings, beside the static FK\n',
             f"Command: `{result['command']}`  ", f"Machine: {result['machine']}\n",
             'Through FkProcessor (fk_node without DDS), in log-time order. Orientation: '
             'per-axis roll / pitch / yaw difference (as compare_node). Twist: platform frame, '
             'rms of the error norms. NEES: mean (6 if consistent) and share below the 95 % '
             'bound 12.59 (0.95 if consistent).\n']
    for name, rec in result['recordings'].items():
        lines += [f"## {name} (robot file {rec['robot_file']})\n",
                  '| case | samples | position mm mean / max | roll / pitch / yaw max deg | '
                  'velocity rms mm/s | angular velocity rms rad/s | NEES pose | NEES twist |',
                  '|---|---|---|---|---|---|---|---|']
        for label, c in rec['cases'].items():
            for window in ('all', 'after_0.5_s'):
                s = c[window]
                o = s['orientation_deg_max']
                nees = (lambda m, f: '-' if m is None else f'{m:.2f} ({f:.2f})')
                lines.append(
                    f"| {label}{', after 0.5 s' if window != 'all' else ''} | {s['samples']} | "
                    f"{s['position_mm']['mean']:.4f} / {s['position_mm']['max']:.4f} | "
                    f"{o['roll']:.4f} / {o['pitch']:.4f} / {o['yaw']:.4f} | "
                    f"{_fmt(s['velocity_rms_mm_s'])} | {_fmt(s['angular_velocity_rms_rad_s'], 5)} | "
                    f"{nees(s['nees_pose_mean'], s['nees_pose_below_chi2_95'])} | "
                    f"{nees(s['nees_twist_mean'], s['nees_twist_below_chi2_95'])} |")
        lines += ['', 'By phase (as bench/static_fk_on_moving.py): position mm mean / max, '
                  'rotation angle of R_est R_true^T deg mean / max.\n']
        labels = [label for label in rec['cases'] if 'load cells' not in label]
        lines += ['| phase | samples | ' + ' | '.join(labels) + ' |',
                  '|---|---|' + '---|' * len(labels)]
        for phase, first in rec['cases'][labels[0]]['phases'].items():
            cells = []
            for label in labels:
                n, pm, px, am, ax = rec['cases'][label]['phases'][phase]
                cells.append(f'{pm:.4f} / {px:.4f} mm, {am:.4f} / {ax:.4f} deg')
            lines.append(f'| {phase} | {first[0]} | ' + ' | '.join(cells) + ' |')
        lines.append('')
    path.write_text('\n'.join(lines))
    print('\n'.join(lines))


if __name__ == '__main__':
    main()

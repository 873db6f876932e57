#!/usr/bin/env python3
"""
Draw the first-order uncertainty along the paper's spiral (docs/uncertainty.md).

For the 4-cable CRAFT-like robot and the 8-cable CRAFT, at the gravity
equilibria of the spiral (cdpr_fk.simulation): the 3-sigma position
ellipsoids (magnified) along the path, and the standard deviations along
it, for length noise only and for length plus wrench noise (fk_node's
defaults). Writes docs/figures/uncertainty_ellipsoids.png and
docs/figures/uncertainty_along_spiral.json (the numbers quoted in the doc).

Run: ``.venv/bin/python docs/figures/uncertainty_ellipsoids.py``
"""
from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
LENGTH_STD = 1e-4                    # m, fk_node default
WRENCH_STD = (0.1, 0.01)             # N, N m, fk_node default
MAGNIFY = 300.0                      # ellipsoid axes drawn 300x (3 sigma)


def along_spiral(robot_name: str, n: int = 50):
    """Return (poses (n, 6), {case: (stds (n, 6), covariances (n, 6, 6))})."""
    from cdpr_fk.kinetostatics import KinetostaticModel
    from cdpr_fk.robot import load_robot, packaged_robot_path
    from cdpr_fk.simulation import simulate_path, spiral_path
    from cdpr_fk.uncertainty import CovarianceEstimator

    model = KinetostaticModel(load_robot(packaged_robot_path(robot_name)))
    path = simulate_path(model, spiral_path(model, n=n))
    out = {}
    for case, wstd in (('lengths', (0.0, 0.0)), ('lengths+wrench', WRENCH_STD)):
        est = CovarianceEstimator(model, LENGTH_STD, wstd)
        covs = np.empty((n, 6, 6))
        for k in range(n):
            assert est.compute(path.poses[k], path.tensions[k], path.undeformed_lengths[k], None)
            covs[k] = est.pose_covariance
        out[case] = (np.sqrt(np.diagonal(covs, axis1=1, axis2=2)), covs)
    return path.poses, out


def main() -> int:
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt

    robots = ('craft_like_4c', 'craft_8c')
    data = {r: along_spiral(r) for r in robots}
    fig = plt.figure(figsize=(13, 8.5))
    summary = {'length_std_m': LENGTH_STD, 'wrench_std': list(WRENCH_STD),
               'command': 'python docs/figures/uncertainty_ellipsoids.py'}
    u, v = np.mgrid[0:2 * np.pi:24j, 0:np.pi:12j]
    sphere = np.stack([np.cos(u) * np.sin(v), np.sin(u) * np.sin(v), np.cos(v)])
    for col, robot in enumerate(robots):
        poses, cases = data[robot]
        std, covs = cases['lengths+wrench']
        ax = fig.add_subplot(2, 2, 1 + col, projection='3d')
        ax.plot(poses[:, 0], poses[:, 1], poses[:, 2], 'k-', lw=0.8)
        for k in range(0, len(poses), 5):
            w, vec = np.linalg.eigh(covs[k][:3, :3])
            axes = vec * (3.0 * np.sqrt(np.clip(w, 0, None)) * MAGNIFY)
            pts = np.tensordot(axes, sphere, axes=(1, 0)) + poses[k, :3, None, None]
            ax.plot_surface(pts[0], pts[1], pts[2], color='tab:blue', alpha=0.35, linewidth=0)
        ax.set_title(f'{robot}: 3-sigma position ellipsoids x{MAGNIFY:.0f}\n'
                     f'(lengths {LENGTH_STD * 1e3:.1f} mm, wrench {WRENCH_STD[0]} N / '
                     f'{WRENCH_STD[1]} N m)', fontsize=9)
        ax.set_xlabel('x (m)')
        ax.set_ylabel('y (m)')
        ax.set_zlabel('z (m)')
        ax.set_box_aspect((1, 1, 1.2))
        ax2 = fig.add_subplot(2, 2, 3 + col)
        s = np.arange(len(poses))
        for case, style in (('lengths', '--'), ('lengths+wrench', '-')):
            st = cases[case][0]
            for i, lab in enumerate('xyz'):
                ax2.plot(s, st[:, i] * 1e3, style, color=f'C{i}', lw=1,
                         label=f'{lab} (mm), {case}')
            for i, lab in enumerate(('rot X', 'rot Y', 'rot Z')):
                ax2.plot(s, np.degrees(st[:, 3 + i]) * 10, style, color=f'C{3 + i}', lw=1,
                         label=f'{lab} (deg x10), {case}')
        ax2.set_xlabel('spiral pose index (z rises 0.7 -> 1.5 m)')
        ax2.set_ylabel('standard deviation')
        ax2.set_yscale('log')
        ax2.grid(True, alpha=0.3, which='both')
        if col == 1:
            ax2.legend(fontsize=6, ncol=2, loc='lower right')
        summary[robot] = {
            case: {'position_std_mm_median': (np.median(cases[case][0][:, :3], axis=0)
                                              * 1e3).tolist(),
                   'rotation_std_deg_median': np.degrees(
                       np.median(cases[case][0][:, 3:], axis=0)).tolist(),
                   'rank_median': float(np.median([np.linalg.matrix_rank(
                       c, tol=1e-9 * np.abs(c).max()) for c in cases[case][1]]))}
            for case in cases}
    fig.tight_layout()
    fig.savefig(HERE / 'uncertainty_ellipsoids.png', dpi=100)
    (HERE / 'uncertainty_along_spiral.json').write_text(json.dumps(summary, indent=2) + '\n')
    print(json.dumps(summary, indent=2))
    return 0


if __name__ == '__main__':
    sys.exit(main())

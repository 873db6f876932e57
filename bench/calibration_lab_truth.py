"""
The lab calibration of `make calibrate-demo` against the simulation's truth (issue 17's targets).

Reads reports/calibration_demo/lab/ (calibration.json, the calibrated robot) and the truth
of recordings/craft_like_4c_lab_calibration.{yaml,_true_robot.yaml}; compares the
registration, the target, the clock and P in the base frame on the validation recording (FK
with the calibrated robot against FK with the true one, both fk_node's newton FK in-process),
raw and with the rigid motions that the data cannot see taken out (the gauge: the fitted exit
points moved onto the true ones for the base frame, the anchor points for the platform frame).

Usage: make calibrate-demo && .venv/bin/python bench/calibration_lab_truth.py
Writes bench/results/calibration_lab.md and .json.
"""
import json
from pathlib import Path

import numpy as np
import yaml

REPO = Path(__file__).resolve().parents[1]
REPORT = REPO / 'reports' / 'calibration_demo' / 'lab'


def angle_between(Ra, Rb):
    """Rotation angle (deg) between two rotation matrices."""
    return float(np.degrees(np.arccos(np.clip(0.5 * (np.trace(Ra @ Rb.T) - 1.0), -1, 1))))


def main():
    from cdpr_fk.calibration_report import fk_errors
    from cdpr_fk.registration_fit import kabsch
    from cdpr_fk.robot import load_robot
    from cdpr_fk.rotation import rotation_matrix
    from cdpr_fk.tools.calibrate import parse_args
    from cdpr_fk.tools.calibrate_bag import measurements_from_bag
    report = json.loads((REPORT / 'calibration.json').read_text())
    reg = report['registration']
    std = dict(zip(reg['names'], reg['std']))
    truth = yaml.safe_load((REPO / 'recordings' / 'craft_like_4c_lab_calibration.yaml')
                           .read_text())['lab']['truth_registration']
    true = load_robot(REPO / 'recordings' / 'craft_like_4c_lab_calibration_true_robot.yaml')
    cal = load_robot(report['calibrated_robot'])
    Rb, tb = kabsch(cal.exit_points, true.exit_points)
    Rp, tp = kabsch(cal.anchor_points, true.anchor_points)
    g, gt = np.array(reg['base_from_tracker']), np.array(truth['base_from_tracker'])
    d, dt = np.array(reg['target_offset']), np.array(truth['target_offset'])
    args = parse_args(['--robot', 'x', '--bag', 'x', '--out', 'x'])
    meas = measurements_from_bag(str(REPO / 'recordings' / 'craft_like_4c_lab_validation.mcap'),
                                 true, args, False)[0]
    meas.tracker_poses = None
    fitted = fk_errors(cal, meas, start_from_tracker=False).poses
    exact = fk_errors(true, meas, start_from_tracker=False).poses
    raw_p = np.linalg.norm(fitted[:, :3] - exact[:, :3], axis=1)
    raw_a, al_p, al_a = [], [], []
    for s_fit, s_true in zip(fitted, exact):
        Rt = rotation_matrix(s_true[3:])
        raw_a.append(angle_between(rotation_matrix(s_fit[3:]), Rt))
        R = Rb @ rotation_matrix(s_fit[3:]) @ Rp.T
        al_p.append(np.linalg.norm(Rb @ s_fit[:3] + tb - R @ tp - s_true[:3]))
        al_a.append(angle_between(R, Rt))
    out = {
        'held_out_tracker_mm': report['validation']['calibrated']['position_error_mm'],
        'registration_mm_deg': {
            'raw': [1e3 * float(np.abs(g[:3] - gt[:3]).max()),
                    angle_between(rotation_matrix(g[3:]), rotation_matrix(gt[3:]))],
            'gauge_removed': [1e3 * float(np.abs(Rb @ g[:3] + tb - gt[:3]).max()),
                              angle_between(Rb @ rotation_matrix(g[3:]),
                                            rotation_matrix(gt[3:]))],
            'roll_pitch_error_deg': np.degrees(g[3:5] - gt[3:5]).tolist(),
            'roll_pitch_std_deg': [float(np.degrees(std['base_from_tracker.roll'])),
                                   float(np.degrees(std['base_from_tracker.pitch']))]},
        'target_mm': {'raw': 1e3 * float(np.abs(d - dt).max()),
                      'gauge_removed': 1e3 * float(np.abs(Rp @ d + tp - dt).max())},
        'clock': {'offset_error_ms': 1e3 * (reg['clock_offset_s'] - truth['clock_offset_s']),
                  'offset_std_ms': 1e3 * std['clock_offset'],
                  'drift_ppm': reg['clock_drift_ppm'], 'drift_std_ppm': std['clock_drift'],
                  'drift_truth_ppm': truth['clock_drift_ppm']},
        'P_validation_max': {'raw_mm': 1e3 * float(raw_p.max()), 'raw_deg': max(raw_a),
                             'gauge_removed_mm': 1e3 * max(al_p),
                             'gauge_removed_deg': max(al_a)},
        'gauge': {x['direction']: [x['posterior_std'], x['unit'], x['fixed_by']]
                  for x in report['gauge']},
    }
    print(json.dumps(out, indent=1))
    results = REPO / 'bench' / 'results'
    (results / 'calibration_lab.json').write_text(json.dumps(out, indent=2))
    r, t, c, p = (out['registration_mm_deg'], out['target_mm'], out['clock'],
                  out['P_validation_max'])
    h = out['held_out_tracker_mm']
    lines = [
        '# Lab calibration against the truth (simulated recordings)', '',
        'Command: `make calibrate-demo && .venv/bin/python bench/calibration_lab_truth.py`',
        '(the lab run of calibrate-demo: position-only tracker; registration, target, clock',
        'offset and drift estimated with the robot).', '',
        '| quantity | target | raw | gauge removed |', '|---|---|---|---|',
        f'| held-out tracker readings, mean / max (mm) | 0.05 / 0.15 | '
        f'{h["mean"]:.4f} / {h["max"]:.4f} | - |',
        f'| P in the base frame, max over the validation (mm / deg) | 1 / 0.2 | '
        f'{p["raw_mm"]:.2f} / {p["raw_deg"]:.3f} | {p["gauge_removed_mm"]:.3f} / '
        f'{p["gauge_removed_deg"]:.3f} |',
        f'| registration, max axis (mm) / angle (deg) | 1.5 / 0.03 | {r["raw"][0]:.2f} / '
        f'{r["raw"][1]:.4f} | {r["gauge_removed"][0]:.3f} / {r["gauge_removed"][1]:.4f} |',
        f'| target offset, max axis (mm) | 0.5 | {t["raw"]:.2f} | {t["gauge_removed"]:.3f} |',
        f'| clock offset (ms) | 0.3 | {c["offset_error_ms"]:+.5f} (std {c["offset_std_ms"]:.5f})'
        f' | - |',
        f'| clock drift (ppm) | - | {c["drift_ppm"]:.3f} +- {c["drift_std_ppm"]:.3f} '
        f'(truth {c["drift_truth_ppm"]}) | - |',
        '', 'Gauge (report `gauge`: posterior std of each frame, what fixes it):', '']
    lines += [f'* {k}: {v[0]:.3g} {v[1]}, {v[2]}' for k, v in out['gauge'].items()]
    (results / 'calibration_lab.md').write_text('\n'.join(lines) + '\n')


if __name__ == '__main__':
    main()

"""
cdpr_calibrate on the bundled lab recordings (issue 17's "Done when"), through the CLI.

recordings/craft_like_4c_lab_{calibration,validation}.mcap (simulated by cdpr_sim --lab, see
docs/lab_recordings.md): a position-only tracker in its own frame, at 250 Hz on its own clock
(offset, 20 ppm drift), measuring a reflector off P, with dropouts and outliers, of a perturbed
"true" robot. Registration, target, clock offset and drift are estimated with the robot.

Checked: the held-out tracker readings predicted by FK (the in-process warm-started Newton FK
of fk_node's newton solver) with the calibrated robot and registration; the clock offset; and
the frames. With the tracker's frame estimated, the base frame is fixed only by the
exit points' priors and the platform frame by the anchor points' (the report's gauge): the
registration, target and P are compared with the truth after taking out the rigid motions
that the data cannot see (the exit and the anchor points fitted vs true), and the raw
differences must be what the report's gauge standard deviations allow.
"""
import json

import numpy as np
import pytest
import yaml

from harness import REPO_ROOT

from cdpr_fk.calibration_report import fk_errors
from cdpr_fk.registration_fit import kabsch
from cdpr_fk.robot import load_robot, packaged_robot_path
from cdpr_fk.rotation import rotation_matrix
from cdpr_fk.tools.calibrate import main, parse_args
from cdpr_fk.tools.calibrate_bag import measurements_from_bag

RECORDINGS = REPO_ROOT / 'recordings'
NOMINAL = str(packaged_robot_path('craft_like_4c'))


def _angle(Ra, Rb):
    """Rotation angle (rad) between two rotation matrices."""
    return float(np.arccos(np.clip(0.5 * (np.trace(Ra @ Rb.T) - 1.0), -1.0, 1.0)))


@pytest.fixture(scope='module')
def lab(tmp_path_factory):
    d = tmp_path_factory.mktemp('lab')
    # the recordings' tracker noise: 2 sigma = 10 um + 5 um/m (sidecar)
    code = main(['--robot', NOMINAL, '--bag', str(RECORDINGS / 'craft_like_4c_lab_calibration.mcap'),
                 '--validation-bag', str(RECORDINGS / 'craft_like_4c_lab_validation.mcap'),
                 '--tracker-registration', 'estimate', '--target-offset', 'estimate',
                 '--clock-offset', 'estimate', '--tracker-std', '5e-6', '--tracker-std-per-m',
                 '2.5e-6', '--moving-samples', '300', '--out', str(d / 'calibrated.yaml'),
                 '--report-dir', str(d / 'report'), '--quiet'])
    assert code == 0
    report = json.loads((d / 'report' / 'calibration.json').read_text())
    report['report_dir'] = d / 'report'
    truth = yaml.safe_load((RECORDINGS / 'craft_like_4c_lab_calibration.yaml').read_text())
    return (report, load_robot(d / 'calibrated.yaml'),
            load_robot(RECORDINGS / 'craft_like_4c_lab_calibration_true_robot.yaml'),
            truth['lab']['truth_registration'])


def test_held_out_tracker_readings_and_clock(lab):
    report, calibrated, true, truth = lab
    held = report['validation']['calibrated']
    print(json.dumps({'validation': held, 'registration': report['registration']}))
    assert held['position_error_mm']['mean'] <= 0.05 and held['position_error_mm']['max'] <= 0.15
    assert held['outliers'] > 0 and held['dropouts'] > 0
    params = (report['report_dir'] / 'compare_node_registration.yaml').read_text()
    assert 'registration.base_from_tracker' in yaml.safe_load(params)['cdpr_compare'][
        'ros__parameters']
    reg = report['registration']
    assert reg['position_only'] and reg['outliers'] > 0 and reg['dropouts'] > 0
    std = dict(zip(reg['names'], reg['std']))
    assert abs(reg['clock_offset_s'] - truth['clock_offset_s']) <= 3e-4
    assert abs(reg['clock_offset_s'] - truth['clock_offset_s']) <= 4 * std['clock_offset']
    assert abs(reg['clock_drift_ppm'] - truth['clock_drift_ppm']) <= 4 * std['clock_drift']


def test_frames_target_and_p_up_to_the_gauge(lab):
    report, calibrated, true, truth = lab
    reg = report['registration']
    gauge = {g['direction']: g for g in report['gauge']}
    for name, g in gauge.items():
        assert g['fixed_by'].endswith('priors'), g        # nothing in these data fixes a frame
    # the rigid motions the data cannot see: fitted exit points -> true, anchor points -> true
    Rb, tb = kabsch(calibrated.exit_points, true.exit_points)
    Rp, tp = kabsch(calibrated.anchor_points, true.anchor_points)
    g, g_true = np.array(reg['base_from_tracker']), np.array(truth['base_from_tracker'])
    position = Rb @ g[:3] + tb
    assert np.abs(position - g_true[:3]).max() <= 1.5e-3
    assert np.degrees(_angle(Rb @ rotation_matrix(g[3:]), rotation_matrix(g_true[3:]))) <= 0.03
    target = Rp @ np.array(reg['target_offset']) + tp
    assert np.abs(target - truth['target_offset']).max() <= 0.5e-3
    # raw (in the calibrated robot's own frames): as far off as the gauge's std says
    raw = np.abs(g[:3] - g_true[:3]) / np.array([gauge[f'base frame translation {a}']
                                                 ['posterior_std'] for a in 'xyz'])
    assert raw.max() < 3.0, raw
    # P in the base frame on the held-out recording: FK with the calibrated robot against FK
    # with the true one (the encoders' quantization apart, the truth)
    args = parse_args(['--robot', NOMINAL, '--bag', 'x', '--out', 'x'])
    meas = measurements_from_bag(str(RECORDINGS / 'craft_like_4c_lab_validation.mcap'), true,
                                 args, False)[0]
    meas.tracker_poses = None
    fitted = fk_errors(calibrated, meas, start_from_tracker=False).poses
    exact = fk_errors(true, meas, start_from_tracker=False).poses
    position_error, angle_error = [], []
    for s_fit, s_true in zip(fitted, exact):
        R = Rb @ rotation_matrix(s_fit[3:]) @ Rp.T
        position_error.append(np.linalg.norm(Rb @ s_fit[:3] + tb - R @ tp - s_true[:3]))
        angle_error.append(np.degrees(_angle(R, rotation_matrix(s_true[3:]))))
    print({'P_mm_max': 1e3 * max(position_error), 'P_deg_max': max(angle_error),
           'P_raw_mm_max': 1e3 * np.linalg.norm(fitted[:, :3] - exact[:, :3], axis=1).max()})
    assert max(position_error) <= 1e-3 and max(angle_error) <= 0.2

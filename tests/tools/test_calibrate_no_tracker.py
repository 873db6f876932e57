"""
cdpr_calibrate --no-tracker: self-calibration of the UNIBO-like robot from encoders, load cells
and an inclinometer, validated on a held-out recording (issue 16's "Done when").

The recordings (recordings/uacdpr_like_4c_{calibration,validation}.mcap, simulated, see
docs/uacdpr.md) come from a perturbed "true" robot with load-cell gains ~ +8 %, offsets,
an inclinometer mount error, 0.5 N load-cell and 0.02 deg inclinometer noise. On the held-out
recording, load cells predicted from encoders + inclinometer and the inclinometer predicted
from encoders + load cells must be within 2x the sensors' noise (RMS over the samples).
"""
import json

import numpy as np
import pytest

from harness import REPO_ROOT

from cdpr_fk.calibration import calibrate, CalibrationError, Measurements
from cdpr_fk.robot import load_robot, packaged_robot_path
from cdpr_fk.tools.calibrate import main

RECORDINGS = REPO_ROOT / 'recordings'
NOMINAL = str(packaged_robot_path('uacdpr_like_4c'))
CELL_STD, TILT_STD_DEG = 0.5, 0.02          # the recordings' sensor noise (sidecars)


@pytest.fixture(scope='module')
def report(tmp_path_factory):
    d = tmp_path_factory.mktemp('selfcal')
    code = main(['--robot', NOMINAL, '--bag', str(RECORDINGS / 'uacdpr_like_4c_calibration.mcap'),
                 '--validation-bag', str(RECORDINGS / 'uacdpr_like_4c_validation.mcap'),
                 '--no-tracker', '--load-cell-std', str(CELL_STD), '--imu-std',
                 str(TILT_STD_DEG), '--out', str(d / 'calibrated.yaml'), '--report-dir',
                 str(d / 'report'), '--quiet'])
    assert code == 0
    out = json.loads((d / 'report' / 'calibration.json').read_text())
    out['calibrated_path'] = d / 'calibrated.yaml'
    return out


def test_held_out_sensors_are_predicted_within_twice_their_noise(report):
    held = report['validation']['held_out']
    cells, tilt = held['load_cells_N'], held['imu_tilt_rad']
    print(json.dumps(held))
    assert cells['calibrated']['rms'] <= 2 * CELL_STD, cells
    assert tilt['calibrated']['rms'] <= 2 * TILT_STD_DEG, tilt
    # the nominal robot is far off (the load cells read ~8 % high, the geometry mm off)
    assert cells['nominal']['rms'] > 20 * CELL_STD and tilt['nominal']['rms'] > 1.0
    assert cells['calibrated']['unstable_states'] == 0 == tilt['calibrated']['unstable_states']
    assert report['tracker'] == 'none' and report['fit']['chi_square_per_dof'] < 1.5


def test_what_self_calibration_identifies_and_what_it_cannot(report):
    params = {p['name']: p for p in report['parameters']}
    true = load_robot(RECORDINGS / 'uacdpr_like_4c_calibration_true_robot.yaml')

    def ratio(name):
        return params[name]['std'] / params[name]['prior_std']
    # identified (posterior std well below the prior's): the load cells' offsets, the
    # stiffness, the length offsets, the centre of mass, the inclinometer's roll and pitch
    # (with the exit and anchor points free too, the last three share information with them)
    for i, cable in enumerate(true.cable_names):
        for kind, truth, most in (('length_offset', true.length_offset[i], 0.25),
                                  ('load_cell_offset', true.load_cell_offset[i], 0.1)):
            p = params[f'cables.{cable}.{kind}']
            assert ratio(p['name']) < most and abs(p['fitted'] - truth) < 5 * p['std'], p
    assert ratio('cable_properties.stiffness_factor') < 0.1
    for a in 'xyz':
        assert ratio(f'platform.center_of_mass.{a}') < 0.35
    for a in ('roll', 'pitch'):
        assert ratio(f'imu.orientation.{a}') < 0.4
    # not separable: the mass against the load-cell gains (and the stiffness), and moving the
    # base frame (exit points together): left to the priors, reported
    weak = [set(c['parameter'] for c in u['components']) for u in report['unidentifiable']]
    assert any('platform.mass' in w for w in weak), report['unidentifiable']
    assert ratio('platform.mass') > 0.5
    # the frames: without a tracker nothing in the data fixes the base frame (exit points
    # moved together) or the platform frame (anchor points and centre of mass together):
    # their priors do, stated in the report
    gauge = {g['direction']: g for g in report['gauge']}
    print(json.dumps(gauge))
    assert len(gauge) == 12
    for g in gauge.values():
        # (not exactly 0: the residuals left at the solution turn or shift with the frame)
        assert g['data_over_prior'] < 1.0 and g['fixed_by'].endswith('priors'), g
        assert 0.7 < g['posterior_std_over_prior_std'] < 1.0001, g
    # the calibrated file carries the identified sensors for fk_node
    robot = load_robot(report['calibrated_path'])
    assert np.abs(robot.load_cell_offset - true.load_cell_offset).max() < 1.0
    for j, a in enumerate(('roll', 'pitch')):
        std = params[f'imu.orientation.{a}']['std']
        assert abs(robot.imu.orientation[j] - true.imu.orientation[j]) < 3 * std


def test_without_tracker_other_sensors_are_needed():
    robot = load_robot(NOMINAL)
    meas = Measurements(np.ones((30, 4)), None)
    with pytest.raises(CalibrationError, match='load cells or an IMU are needed'):
        calibrate(robot, meas)

"""cdpr_calibrate end to end on small simulated recordings, and its bad-input contract."""
import json
from pathlib import Path
import subprocess
import sys

import numpy as np
import pytest
import yaml

from cdpr_fk.nodes.sim_recording import generate
from cdpr_fk.robot import load_robot, packaged_robot_path
from cdpr_fk.tools.calibrate import main

NOMINAL = str(packaged_robot_path('craft_like_4c'))


def test_calibrates_and_meets_the_targets_on_held_out_data(pair, tmp_path, capsys):
    out = tmp_path / 'calibrated.yaml'
    code = main(['--robot', NOMINAL, '--bag', str(pair / 'cal.mcap'), '--out', str(out),
                 '--report-dir', str(tmp_path / 'report'), '--validation-bag',
                 str(pair / 'val.mcap'), '--quiet'])
    assert code == 0, capsys.readouterr().err
    robot = load_robot(out)                              # fk_node's loader reads it as it is
    rec = robot.calibration
    assert rec['tool'] == 'cdpr_calibrate'
    size = len(rec['parameter_names'])
    assert size == 37 and np.shape(rec['covariance']) == (size, size)
    np.testing.assert_allclose(np.sqrt(np.diag(rec['covariance'])), rec['standard_deviations'])
    report = json.loads((tmp_path / 'report' / 'calibration.json').read_text())
    assert (tmp_path / 'report' / 'validation_errors.png').stat().st_size > 0
    assert (tmp_path / 'report' / 'parameter_changes.png').stat().st_size > 0
    assert report['samples']['static_holds_averaged'] and report['samples']['fitted'] == 24
    before, after = report['validation']['nominal'], report['validation']['calibrated']
    assert before['position_error_mm']['mean'] > 10.0
    assert max(v['max'] for v in before['orientation_error_deg'].values()) > 1.0
    assert after['position_error_mm']['mean'] <= 0.05
    assert after['position_error_mm']['max'] <= 0.15
    assert max(v['max'] for v in after['orientation_error_deg'].values()) <= 0.05
    assert after['tension_error_N']['mean'] <= 0.2
    # the fitted robot is close to the true one that made the data
    true = load_robot(pair / 'cal_true_robot.yaml')
    assert np.abs(robot.exit_points - true.exit_points).max() < 1e-3
    assert abs(robot.mass - true.mass) < 0.02


def _run_cli(*args):
    done = subprocess.run([sys.executable, '-m', 'cdpr_fk.tools.calibrate', *args, '--quiet'],
                          capture_output=True, text=True, timeout=300)
    return done.returncode, done.stderr.strip()


def test_recording_without_tracker_is_one_error_line(tmp_path):
    generate(NOMINAL, path='spiral', n=12, out=tmp_path / 'rec.mcap')
    # rewrite it without the tracker topic
    from cdpr_msgs_py import bags, mcap_io
    with bags.open_bag(tmp_path / 'rec.mcap') as reader, \
            mcap_io.McapWriter(tmp_path / 'no_tracker.mcap') as writer:
        for r in reader.messages(['/cdpr/joint_states']):
            writer.add(r.topic, bags.deserialize(r), r.log_time)
    out = tmp_path / 'out.yaml'
    code, err = _run_cli('--robot', NOMINAL, '--bag', str(tmp_path / 'no_tracker.mcap'),
                         '--out', str(out))
    assert code == 2 and len(err.splitlines()) == 1 and 'laser-tracker' in err, err
    assert not out.exists()


def test_too_few_poses_says_how_many(tmp_path):
    generate(NOMINAL, path='calibration-poses', poses=4, hold=0.2, transition=0.1, rate=50.0,
             out=tmp_path / 'few.mcap')
    out = tmp_path / 'out.yaml'
    code, err = _run_cli('--robot', NOMINAL, '--bag', str(tmp_path / 'few.mcap'),
                         '--out', str(out))
    assert code == 2 and len(err.splitlines()) == 1 and 'at least 8 are needed' in err, err
    assert not out.exists()


def test_non_convergence_unknown_keys_and_names(pair, tmp_path):
    out = tmp_path / 'out.yaml'
    code, err = _run_cli('--robot', NOMINAL, '--bag', str(pair / 'cal.mcap'), '--out', str(out),
                         '--max-iterations', '2')
    assert code == 2 and 'did not converge' in err and len(err.splitlines()) == 1, err
    assert not out.exists()
    data = yaml.safe_load(Path(NOMINAL).read_text())
    data['calibration'] = {'parameter_names': [], 'colour': 'red'}
    bad = tmp_path / 'bad.yaml'
    bad.write_text(yaml.safe_dump(data))
    code, err = _run_cli('--robot', str(bad), '--bag', str(pair / 'cal.mcap'), '--out', str(out))
    assert code == 2 and 'calibration.colour' in err and len(err.splitlines()) == 1, err
    code, err = _run_cli('--robot', NOMINAL, '--bag', str(pair / 'cal.mcap'), '--out', str(out),
                         '--parameters', 'exit_point', 'cables.cable_9.length_offset')
    assert code == 2 and 'cable_9' in err and len(err.splitlines()) == 1, err
    assert not out.exists()

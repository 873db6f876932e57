"""
compare_node's scoring (Collector) on the bundled lab recordings, without DDS.

The FK is computed in-process with the warm-started Newton solver on the
recording's encoder messages (fk_node's default UFKNN converges to the same
equilibrium; the real pipeline is run in docs/lab_recordings.md), then fed
to the Collector with the tracker readings exactly as compare_node does.
The truth: the generator's settings in the sidecar (registration, clock,
injected outliers and dropouts), and the recording's own stamps and log times.
"""
from pathlib import Path

import numpy as np
import pytest
import yaml

from cdpr_fk.kinetostatics import KinetostaticModel
from cdpr_fk.nodes import sim_recording
from cdpr_fk.nodes.compare_node import lab_settings
from cdpr_fk.registration import GROUPS, matrices_to_angles, platform_rotations, Registration
from cdpr_fk.report_collector import Collector, LabSettings
from cdpr_fk.robot import load_robot
from cdpr_fk.solvers import cold_start, NewtonSolver
from cdpr_msgs_py import bags
from cdpr_msgs_py import conversions as conv

RECORDINGS = Path(__file__).resolve().parents[2] / 'recordings'
VALIDATION = RECORDINGS / 'craft_like_4c_lab_validation.mcap'
TRUE_ROBOT = RECORDINGS / 'craft_like_4c_lab_calibration_true_robot.yaml'


def read_lab(bag):
    """Encoder (stamp ns, names, positions), tracker (stamp ns, log ns, position, quaternion)."""
    enc, tracker = [], []
    with bags.open_bag(bag) as b:
        for m in b.messages(['/cdpr/joint_states', '/laser_tracker/pose']):
            msg = bags.deserialize(m)
            stamp = conv.stamp_to_ns(msg.header.stamp)
            if m.topic == '/cdpr/joint_states':
                enc.append((stamp, list(msg.name), np.array(msg.position)))
            else:
                p, o = msg.pose.position, msg.pose.orientation
                tracker.append((stamp, m.log_time, (p.x, p.y, p.z), (o.x, o.y, o.z, o.w)))
    return enc, tracker


def fk_poses(robot, enc):
    """Warm-started Newton FK of every encoder message: [(stamp ns, pose (6,))]."""
    model = KinetostaticModel(robot)
    solver = NewtonSolver(model)
    out = []
    for stamp, names, pos in enc:
        la = robot.undeformed_lengths_from_positions(pos[[names.index(j)
                                                          for j in robot.joint_names]])
        result = solver.solve(la, None) if solver.initialized else None
        if result is None or not result.acceptable:
            result = cold_start(model, la, None)
            solver.set_state((result.pose, result.tensions))
        pose = result.pose.copy()
        # as fk_node publishes it: roll and pitch in (-pi/2, pi/2] (the cold start may not)
        pose[3:] = matrices_to_angles(platform_rotations(pose[3:]))[0]
        out.append((stamp, pose))
    return out


def collect(poses, tracker, lab):
    col = Collector(1e-4, lab=lab)
    for stamp, pose in poses:
        col.fk_pose(stamp, pose)
    for stamp, _, p, q in tracker:
        col.gt_tracker(stamp, p, q)
    return col


def truth_registration(side):
    t = side['lab']['truth_registration']
    return Registration(t['base_from_tracker'], t['target_offset'], t['clock_offset_s'],
                        t['clock_drift_ppm'])


@pytest.fixture(scope='module')
def validation():
    side = yaml.safe_load(VALIDATION.with_suffix('.yaml').read_text())
    enc, tracker = read_lab(VALIDATION)
    return side, enc, tracker, fk_poses(load_robot(TRUE_ROBOT), enc)


def test_the_recording_is_what_its_sidecar_says(validation):
    side, enc, tracker, _ = validation
    lab = side['lab']['imperfections']
    assert side['simulated'] is True and len(enc) == side['samples'] == 2301
    assert len(tracker) == side['tracker_readings']
    stamps = np.array([r[0] for r in tracker], dtype=np.int64)
    logs = np.array([r[1] for r in tracker], dtype=np.int64)
    enc_t = np.array([r[0] for r in enc], dtype=np.int64)
    # the tracker's own rate: 4 ms steps on its clock, dropouts as the longer steps
    steps = np.diff(stamps)
    assert np.median(steps) == 4_000_000
    assert (steps > 0.1e9).sum() == len(side['lab']['events']['dropouts_s_from_start_and_length'])
    # its own clock: stamp - robot time = offset + drift (robot time - first encoder stamp)
    rel = (logs - enc_t[0]) * 1e-9
    slope, offset = np.polyfit(rel, (stamps - logs) * 1e-9, 1)
    assert offset == pytest.approx(side['lab']['truth_registration']['clock_offset_s'], abs=1e-6)
    assert slope * 1e6 == pytest.approx(lab['clock_drift_ppm'], abs=0.5)
    # it runs before and after the encoders, position-only (zero quaternions)
    assert logs[0] < enc_t[0] and logs[-1] > enc_t[-1]
    assert all(q == (0.0, 0.0, 0.0, 0.0) for *_, q in tracker)


def test_true_robot_with_the_registration_estimated_is_within_0_05_mm(validation):
    """Issue 17: compare_node, true robot file, registration estimated: <= 0.05 mm mean."""
    side, _, tracker, poses = validation
    col = collect(poses, tracker, LabSettings(estimate=tuple(GROUPS)))
    s = col.summary()
    assert s['position_error_mm']['mean'] <= 0.05, s['position_error_mm']
    assert s['position_error_mm']['max'] <= 0.15
    assert s['tracker']['position_only'] and s['orientation_error_deg']['yaw'] is None
    reg, truth = s['registration'], truth_registration(side)
    # (the fitted clock moves a sample or two across the dropouts' edges)
    assert abs(reg['fit_samples'] + s['samples'] + s['outliers']['count']
               - s['samples_matched']) <= 4
    assert np.allclose(reg['base_from_tracker']['value'][:3], truth.base_from_tracker[:3],
                       atol=1e-4)
    assert np.allclose(reg['base_from_tracker']['value'][3:], truth.base_from_tracker[3:],
                       atol=np.radians(0.005))
    assert np.allclose(reg['target_offset']['value'], truth.target_offset, atol=1e-4)
    assert reg['clock_offset_s']['value'] == pytest.approx(truth.clock_offset, abs=2e-5)
    assert reg['clock_drift_ppm']['value'] == pytest.approx(truth.clock_drift_ppm, abs=2.0)
    assert all(v is not None for v in reg['base_from_tracker']['std'])
    assert reg['warnings'] == [] and reg['converged']
    # the injected outliers were rejected and counted (those an estimate was paired with)
    injected = side['lab']['events']['outlier_readings']
    assert 0 < reg['fit_outliers'] + s['outliers']['count'] <= 2 * injected
    assert s['position_error_all_samples_mm']['max'] > 1.0
    # estimates in the line-of-sight dropouts are unmatched, nothing else
    gaps = sum(g[1] for g in side['lab']['events']['dropouts_s_from_start_and_length'])
    assert abs(s['unmatched_fk'] - gaps * side['rate_hz']) < 0.2 * gaps * side['rate_hz'] + 5


def test_without_the_registration_the_errors_are_the_registration(validation):
    # the same data taken as if the tracker measured P in the base frame on the robot clock
    _, _, tracker, poses = validation
    s = collect(poses, tracker, LabSettings()).summary()
    assert s['position_error_mm']['mean'] > 20.0      # a few cm of frames and target offset
    # the registration given (the sidecar's truth), nothing estimated: the same small errors
    side = validation[0]
    given = collect(poses, tracker, LabSettings(truth_registration(side))).summary()
    assert given['position_error_mm']['mean'] < 0.05
    assert given['registration']['base_from_tracker']['std'] is None


def test_an_unestimated_clock_shows_in_the_errors_not_as_outliers(validation):
    # 6 ms of clock offset ignored: errors of millimetres in every transition, long runs of
    # samples above the outlier limit, which stay in the statistics
    _, _, tracker, poses = validation
    s = collect(poses, tracker, LabSettings(estimate=('base_from_tracker', 'target_offset')))
    s = s.summary()
    assert s['position_error_mm']['mean'] > 1.0 and s['position_error_mm']['max'] > 5.0
    assert s['outliers']['count'] < 20 < s['outliers']['above_limit_in_longer_runs']
    assert any('clock' in w for w in s['registration']['warnings'])


def test_isolated_runs():
    from cdpr_fk.report_collector import isolated
    above = np.array([1, 0, 1, 1, 0, 1, 1, 1, 0, 1], dtype=bool)
    rows = np.ones(10, dtype=bool)
    assert np.flatnonzero(isolated(above, rows)).tolist() == [0, 2, 3, 9]
    rows[4] = False                   # not a scored row: the runs 2-3 and 5-7 join
    assert np.flatnonzero(isolated(above, rows)).tolist() == [0, 9]


def test_identity_placeholder_and_six_dof_trackers(tmp_path):
    """An identity quaternion that never moves is position-only; a measured one is scored."""
    outs = {}
    for mode in ('identity', 'measured'):
        out = tmp_path / f'lab_{mode}.mcap'
        assert sim_recording.main(['--robot', 'craft_like_4c', '--lab', '--poses', '4',
                                   '--lab-quaternion', mode, '--seed', '5',
                                   '--out', str(out)]) == 0
        side = yaml.safe_load(out.with_suffix('.yaml').read_text())
        enc, tracker = read_lab(out)
        robot = load_robot(RECORDINGS.parent / side['robot_file'])
        col = collect(fk_poses(robot, enc), tracker, LabSettings(truth_registration(side)))
        outs[mode] = col.summary()
    ident, six = outs['identity'], outs['measured']
    assert ident['tracker']['position_only']
    assert 'position-only' in ident['tracker']['orientation_note']
    assert all(ident['orientation_error_deg'][a] is None for a in ('roll', 'pitch', 'yaw'))
    assert ident['position_error_mm']['mean'] < 0.05
    assert not six['tracker']['position_only'] and six['tracker']['orientation_note'] is None
    for a in ('roll', 'pitch', 'yaw'):        # the tracker's 0.005 deg noise, nothing more
        assert six['orientation_error_deg'][a]['mean'] < 0.01
    assert six['position_error_mm']['mean'] < 0.05


def test_lab_parameters_are_checked_by_name():
    assert lab_settings({'registration.estimate': 'all'}).estimate == tuple(GROUPS)
    got = lab_settings({'registration.estimate': ['clock_offset', 'target_offset'],
                        'registration.target_offset': [0, 0, 1], 'max_gap': 0.1})
    assert got.estimate == ('clock_offset', 'target_offset') and got.max_gap == 0.1
    assert got.clock_model and not lab_settings({}).clock_model
    for bad, word in (({'registration.estimate': 'frames'}, 'registration.estimate'),
                      ({'registration.base_from_tracker': [0.0, 1.0]}, 'base_from_tracker'),
                      ({'registration.target_offset': [0.0] * 4}, 'target_offset'),
                      ({'registration.clock_drift': 'fast'}, 'registration.clock_drift'),
                      ({'max_gap': 0.0}, 'max_gap'), ({'outlier_threshold': -1}, 'outlier')):
        with pytest.raises(ValueError, match=word):
            lab_settings(bad)

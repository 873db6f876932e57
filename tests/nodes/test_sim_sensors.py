"""
cdpr_sim's robot sensors at rest (sim_sensors) and the UNIBO-like recordings made with them.

Truths used: a closed-form inclinometer reading (mount turned 90 deg, platform
rolled), the recorded readings recomputed from the recorded truth pose with
other code (quaternion -> matrix, rpy -> matrix) and the true robot file, the
true tensions from a least-squares statics solve, and a byte-identical
regeneration from the sidecar.
"""
import math
from pathlib import Path
import shlex

from cdpr_fk.kinetostatics import KinetostaticModel
from cdpr_fk.nodes import sim_recording, sim_sensors
from cdpr_fk.robot import load_robot, packaged_robot_path
from cdpr_msgs_py import bags
from cdpr_msgs_py import conversions as conv
import numpy as np
import pytest
import yaml

REPO = Path(__file__).resolve().parents[2]
RECORDINGS = REPO / 'recordings'
EXPECTED = {'uacdpr_like_4c_calibration': 27, 'uacdpr_like_4c_validation': 8}
TOPICS = {'/cdpr/joint_states', '/cdpr/imu', '/laser_tracker/pose', '/load_cells/tensions'}


def test_inclinometer_closed_form():
    # mount turned +90 deg about z: the IMU x axis is the platform's y axis. A platform roll
    # phi tilts the platform y axis up by phi, which the IMU sees as a pitch of -phi.
    phi = 0.2
    poses = np.array([[0.0, 0.0, 1.0, phi, 0.0, 0.7]])
    angles, force = sim_sensors.inclinometer_readings(poses, [0.0, 0.0, math.pi / 2], 0.0,
                                                      None, 9.81)
    np.testing.assert_allclose(angles[0], [0.0, -phi], atol=1e-12)
    np.testing.assert_allclose(force[0], 9.81 * np.array([math.sin(phi), 0.0, math.cos(phi)]),
                               atol=1e-12)


def test_inclinometer_noise_has_the_stated_spread():
    poses = np.tile([0.0, 0.0, 1.0, 0.01, -0.02, 0.0], (4000, 1))
    sigma = math.radians(0.02)
    angles, _ = sim_sensors.inclinometer_readings(poses, [0.0, 0.0, 0.0], sigma,
                                                  np.random.default_rng(1), 9.81)
    np.testing.assert_allclose(angles.std(axis=0), sigma, rtol=0.05)


def test_inclinometer_message_marks_yaw_unknown_and_rate_not_provided():
    msg = sim_sensors.inclinometer_template('inclinometer_link', 1e-3, 9.81)
    assert msg.header.frame_id == 'inclinometer_link'
    assert msg.angular_velocity_covariance[0] == -1.0
    assert list(msg.orientation_covariance) == pytest.approx(
        [1e-6, 0, 0, 0, 1e-6, 0, 0, 0, sim_sensors.YAW_UNKNOWN_VARIANCE])
    assert msg.linear_acceleration_covariance[0] == pytest.approx((9.81e-3) ** 2)


def test_perturbed_sensors_keep_the_geometry():
    nominal = load_robot(packaged_robot_path('uacdpr_like_4c'))
    settings = sim_sensors.SensorSettings(imu_mount_sigma_deg=0.3, load_cell_gain_bias=0.08,
                                          load_cell_gain_sigma=0.03, load_cell_offset_sigma_n=2.0)
    robot = sim_sensors.perturb_sensors(nominal, settings, 3)
    again = sim_sensors.perturb_sensors(nominal, settings, 3)
    np.testing.assert_array_equal(robot.exit_points, nominal.exit_points)
    np.testing.assert_array_equal(robot.load_cell_gain, again.load_cell_gain)
    assert np.all(np.abs(robot.load_cell_gain - 1.08) < 0.15)
    assert not np.allclose(robot.load_cell_offset, 0.0)
    assert 0.0 < np.abs(robot.imu.orientation - nominal.imu.orientation).max() < math.radians(2)


@pytest.mark.parametrize('extra, message', [
    (['--load-cell-gain-sigma', '0.03'], 'need --perturb-seed'),
    (['--robot', 'craft_like_4c', '--imu'], 'needs the robot file key imu'),
    (['--path', 'spiral'], 'static holds'),
])
def test_bad_options_give_one_error_line(tmp_path, capsys, extra, message):
    argv = ['--robot', 'uacdpr_like_4c', '--path', 'calibration-poses', '--poses', '2',
            '--pose-box', '0.1', '0.1', '1.1', '1.2', '0.0', '--imu', '--out',
            str(tmp_path / 'x.mcap')]
    argv += extra
    assert sim_recording.main(argv) == 1
    err = capsys.readouterr().err.strip()
    assert err.count('\n') == 0 and err.startswith('cdpr_sim: error:') and message in err
    assert not (tmp_path / 'x.mcap').exists()


@pytest.fixture(scope='module')
def recordings():
    """{stem: (sidecar, {topic: [messages]})} of the two shipped recordings."""
    out = {}
    for stem in EXPECTED:
        path = RECORDINGS / f'{stem}.mcap'
        messages = {}
        with bags.open_bag(path) as bag:
            for item in bag.messages():
                messages.setdefault(item.topic, []).append(bags.deserialize(item))
        out[stem] = (yaml.safe_load(path.with_suffix('.yaml').read_text()), messages)
    return out


@pytest.mark.parametrize('stem', EXPECTED)
def test_recordings_decode_with_the_expected_topics_and_counts(recordings, stem):
    side, messages = recordings[stem]
    assert side['simulated'] is True and side['truth_topics'] == ['/laser_tracker/pose']
    assert set(messages) == TOPICS == set(side['topics'])
    assert {len(v) for v in messages.values()} == {side['samples']}
    assert len(side['static_pose_sample_ranges']) == EXPECTED[stem]
    assert side['rate_hz'] == 10.0
    imu = messages['/cdpr/imu'][0]
    assert imu.header.frame_id == 'inclinometer_link'
    assert imu.orientation_covariance[8] == sim_sensors.YAW_UNKNOWN_VARIANCE
    assert imu.angular_velocity_covariance[0] == -1.0
    stamps = [[conv.stamp_to_ns(m.header.stamp) for m in v] for v in messages.values()]
    assert all(s == stamps[0] for s in stamps)


@pytest.mark.parametrize('stem', EXPECTED)
def test_recorded_sensors_read_the_true_robot(recordings, stem):
    side, messages = recordings[stem]
    true = load_robot(RECORDINGS / Path(side['true_robot_file']).name)
    model = KinetostaticModel(true)
    r_mount = conv.rpy_to_matrix(*true.imu.orientation)
    tilt_err, cell_err = [], []
    for pose_msg, imu, cells in zip(messages['/laser_tracker/pose'], messages['/cdpr/imu'],
                                    messages['/load_cells/tensions']):
        q = pose_msg.pose.orientation
        R = conv.quaternion_to_matrix(q.x, q.y, q.z, q.w)
        up = r_mount.T @ R.T @ np.array([0.0, 0.0, 1.0])
        a = imu.linear_acceleration
        measured = np.array([a.x, a.y, a.z]) / 9.81
        tilt_err.append(math.degrees(math.acos(min(1.0, float(up @ measured)))))
        # true tensions: the statics W t = w_e at the true pose, by least squares
        pose = conv.pose_stamped_to_array(pose_msg)
        W = model.wrench_matrix(pose)
        t = np.linalg.lstsq(W, model.normalized_wrench(model.gravity_wrench(pose)), rcond=None)[0]
        cell_err.extend((np.asarray(cells.effort) - true.load_cell_offset) / true.load_cell_gain
                        - t)
    sigma_tilt = side['sensors']['inclinometer']['tilt_noise_sigma_deg']
    sigma_cell = side['sensors']['load_cells']['noise_sigma_N']
    assert np.max(tilt_err) < 6 * sigma_tilt and np.mean(tilt_err) > 0.5 * sigma_tilt
    assert np.abs(cell_err).max() < 6 * sigma_cell / 0.9
    assert np.std(cell_err) == pytest.approx(sigma_cell / np.mean(true.load_cell_gain), rel=0.15)


def test_regenerating_the_validation_recording_gives_the_same_values(tmp_path, monkeypatch):
    # values within 1e-12 on any CPU (another CPU's kernels give other last bits; the
    # byte promise of recordings/numerics.yaml is make check-recordings')
    from cdpr_msgs_py.bag_compare import compare_bags, compare_values
    original = RECORDINGS / 'uacdpr_like_4c_validation.mcap'
    side = yaml.safe_load(original.with_suffix('.yaml').read_text())
    argv = shlex.split(side['generator']['command'])[1:]
    argv[argv.index('--out') + 1] = str(tmp_path / original.name)
    monkeypatch.chdir(REPO)           # the command names the true robot file from the root
    assert sim_recording.main(argv) == 0
    values = compare_bags(original, tmp_path / original.name)
    assert values.messages > 0 and not values.differences, values.differences
    regenerated = yaml.safe_load((tmp_path / original.with_suffix('.yaml').name).read_text())
    sidecar = compare_values({**side, 'generator': None}, {**regenerated, 'generator': None})
    assert not sidecar.differences, sidecar.differences

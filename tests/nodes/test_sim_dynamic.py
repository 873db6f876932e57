"""
cdpr_sim --dynamics: the moving recordings, decoded with a reader that is not ours (rosbags).

The decoded messages are checked against the model evaluated again from
the decoded truth (RigidBodyModel.imu_measurement and its tensions: another
path through the code than the simulator's sampling), the noise against its
stated standard deviation, the sidecar against what is in the file; bad
options give one error line and no file.
"""
from pathlib import Path
import shlex

import numpy as np
import pytest
import yaml
from rosbags.highlevel import AnyReader

from cdpr_fk.dynamics import RigidBodyModel
from cdpr_fk.nodes import sim_recording
from cdpr_fk.robot import load_robot, packaged_robot_path
from cdpr_msgs_py.conversions import quaternion_to_rpy

ROBOT = str(packaged_robot_path('craft_like_4c_dynamic'))
SHORT = ['--dynamics', '--robot', ROBOT, '--duration', '0.4', '--rate', '500',
         '--initial-twist', '0.02', 0, 0, '0.3', '-0.2', '0.05', '--move', '0.02', 0, 0, '0.2',
         '0.1', '--no-wrench-topic']


def _argv(out, *extra):
    return [str(a) for a in SHORT] + list(extra) + ['--out', str(out)]


def decode(path):
    """{topic: [(log time ns, message)]} with rosbags' strict CDR decoder."""
    out = {}
    with AnyReader([path]) as reader:
        for connection, t, raw in reader.messages():
            out.setdefault(connection.topic, []).append(
                (t, reader.deserialize(raw, connection.msgtype)))
    return out


def vec(v):
    return np.array([v.x, v.y, v.z])


@pytest.fixture(scope='module')
def exact(tmp_path_factory):
    out = tmp_path_factory.mktemp('dyn') / 'exact.mcap'
    assert sim_recording.main(_argv(out)) == 0
    return out, yaml.safe_load(out.with_suffix('.yaml').read_text()), decode(out)


def test_topics_stamps_and_sidecar(exact):
    out, side, msgs = exact
    assert side['simulated'] is True and side['samples'] == 201 and side['rate_hz'] == 500.0
    assert set(msgs) == set(side['topics']) == {
        '/cdpr/imu', '/cdpr/joint_states', '/laser_tracker/pose', '/laser_tracker/twist',
        '/load_cells/tensions'}
    assert sum(len(v) for v in msgs.values()) == side['messages'] == 5 * 201
    for topic, items in msgs.items():
        stamps = [m.header.stamp.sec * 10**9 + m.header.stamp.nanosec for _, m in items]
        assert stamps == [t for t, _ in items], topic
        assert np.allclose(np.diff(stamps), 2e6)
    imu = msgs['/cdpr/imu'][0][1]
    assert imu.header.frame_id == 'cdpr_imu' and imu.orientation_covariance[0] == -1.0
    assert np.all(imu.linear_acceleration_covariance == 0.0)      # no noise: unknown
    assert side['noise']['enabled'] is False and side['estimator_robot_file'] is None


def test_decoded_values_are_the_model_at_the_decoded_truth(exact):
    _, _, msgs = exact
    robot = load_robot(ROBOT)
    model = RigidBodyModel(robot)
    for k in (0, 57, 200):
        pose_msg = msgs['/laser_tracker/pose'][k][1].pose
        o = pose_msg.orientation
        pose = np.concatenate([vec(pose_msg.position), quaternion_to_rpy(o.x, o.y, o.z, o.w)])
        tw = msgs['/laser_tracker/twist'][k][1].twist
        state = np.concatenate([pose, vec(tw.linear), vec(tw.angular)])
        la = robot.undeformed_lengths_from_positions(msgs['/cdpr/joint_states'][k][1].position)
        imu = msgs['/cdpr/imu'][k][1]
        reading = model.imu_measurement(state, la)
        np.testing.assert_allclose(vec(imu.linear_acceleration), reading[:3], atol=1e-7)
        np.testing.assert_allclose(vec(imu.angular_velocity), reading[3:], atol=1e-9)
        tensions = model.accelerations(pose, state[6:], la).tensions
        np.testing.assert_allclose(msgs['/load_cells/tensions'][k][1].effort, tensions,
                                   rtol=1e-7)


def test_noise_and_model_error_file(tmp_path):
    out = tmp_path / 'noisy.mcap'
    argv = _argv(out, '--noise', '--seed', '3', '--imu-accel-noise', '0.02', '--imu-gyro-noise',
                 '0.002', '--mismatch', 'inertia=0.1', '--mismatch', 'damping=0.5')
    assert sim_recording.main(argv) == 0
    side = yaml.safe_load(out.with_suffix('.yaml').read_text())
    wrong = load_robot(tmp_path / side['estimator_robot_file'])
    robot = load_robot(ROBOT)
    np.testing.assert_allclose(wrong.inertia, 1.1 * robot.inertia, rtol=1e-15)
    np.testing.assert_allclose(wrong.damping, 1.5 * robot.damping, rtol=1e-15)
    assert sim_recording.main(_argv(tmp_path / 'ref.mcap')) == 0
    noisy, ref = decode(out), decode(tmp_path / 'ref.mcap')
    acc = np.array([vec(m.linear_acceleration) for _, m in noisy['/cdpr/imu']])
    acc0 = np.array([vec(m.linear_acceleration) for _, m in ref['/cdpr/imu']])
    gyro = np.array([vec(m.angular_velocity) for _, m in noisy['/cdpr/imu']])
    gyro0 = np.array([vec(m.angular_velocity) for _, m in ref['/cdpr/imu']])
    assert (acc - acc0).std() == pytest.approx(0.02, rel=0.1)
    assert (gyro - gyro0).std() == pytest.approx(0.002, rel=0.1)
    assert noisy['/cdpr/imu'][0][1].linear_acceleration_covariance[0] == pytest.approx(4e-4)
    assert noisy['/cdpr/imu'][0][1].angular_velocity_covariance[8] == pytest.approx(4e-6)
    quantum = 2 * np.pi * 0.04 / 16384
    positions = np.array([m.position for _, m in noisy['/cdpr/joint_states']])
    np.testing.assert_allclose(positions / quantum, np.round(positions / quantum), atol=1e-6)


def test_length_history_drives_the_platform(tmp_path, exact):
    _, _, msgs = exact
    t = np.array([t for t, _ in msgs['/cdpr/joint_states']]) * 1e-9
    la = np.array([m.position for _, m in msgs['/cdpr/joint_states']])
    np.savez(tmp_path / 'hist.npz', time=t - t[0], lengths=la)
    out = tmp_path / 'hist.mcap'
    argv = ['--dynamics', '--robot', ROBOT, '--duration', '0.4', '--rate', '500',
            '--lengths', str(tmp_path / 'hist.npz'), '--out', str(out)]
    assert sim_recording.main(argv) == 0
    again = decode(out)
    np.testing.assert_allclose([m.position for _, m in again['/cdpr/joint_states']], la,
                               atol=1e-12)
    # started at rest (no initial twist here) but driven by the same lengths
    assert abs(again['/laser_tracker/twist'][-1][1].twist.linear.x) > 1e-3


@pytest.mark.parametrize('extra,needle', [
    (['--robot', str(packaged_robot_path('craft_like_4c'))], 'platform.inertia'),
    (['--lengths', 'x.csv'], 'no --move or --circle'),
    (['--mismatch', 'wingspan=0.1'], 'wingspan'),
    (['--perturb-seed', '3'], '--perturb-seed'),
    (['--perturb-seed', '0'], '--perturb-seed'),
    (['--imu'], 'static sensor options'),
])
def test_bad_options_give_one_error_line_and_no_file(tmp_path, capsys, extra, needle):
    out = tmp_path / 'bad.mcap'
    assert sim_recording.main(_argv(out, *extra)) == 1
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and needle in err[0] and err[0].startswith('cdpr_sim: error:')
    assert not out.exists() and not out.with_suffix('.yaml').exists()


def test_regenerating_from_the_sidecar_gives_the_same_values(tmp_path, exact):
    out, side, msgs = exact
    argv = [a if a != str(out) else str(tmp_path / out.name)
            for a in shlex.split(side['generator']['command'])]
    sidecar = tmp_path / 'exact.yaml'
    sidecar.write_text(yaml.safe_dump(dict(side, generator=dict(side['generator'],
                                                                command=shlex.join(argv)))))
    assert sim_recording.main(['--regenerate', str(sidecar)]) == 0
    assert (tmp_path / out.name).read_bytes() == out.read_bytes()


RECORDINGS = sorted((Path(__file__).resolve().parents[2] / 'recordings').glob('*_moving*.mcap'))


@pytest.mark.parametrize('path', RECORDINGS, ids=[p.stem for p in RECORDINGS])
def test_bundled_moving_recordings(path):
    side = yaml.safe_load(path.with_suffix('.yaml').read_text())
    assert side['simulated'] is True and side['generator']['command'].startswith(
        'cdpr_sim --dynamics')
    # an unrounded command 1e-10 m from a rounding boundary: a last-bit change (~1e-15 m) of
    # the static inverse on another CPU does not change the recording
    assert side['dynamics']['command_rounding_margin_m'] > 1e-11
    assert {'/cdpr/imu', '/laser_tracker/twist'} <= set(side['topics'])
    assert 3.0 <= side['duration_s'] <= 6.0 and path.stat().st_size < 2_000_000
    if side['estimator_robot_file']:
        wrong = load_robot(path.parent / side['estimator_robot_file'])
        assert not np.allclose(wrong.inertia, load_robot(ROBOT).inertia)
    else:
        assert side['slack']['episodes'], 'the exact-model recording slackens a cable'

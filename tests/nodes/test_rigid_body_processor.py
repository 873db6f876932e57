"""
fk_node's processor in ``dynamics.model`` rigid_body: selection, odometry, bad IMU input.

In process, no ROS spinning. The messages come from the dynamic simulator
(cdpr_fk.dynamic_simulation: the platform started mid-swing), as a recording
would hold them: the IMU sample before the encoder sample of the same stamp.
"Never a published pose from it": a processor given a bad IMU message must
publish exactly what a twin processor publishes that never saw the message.
"""
import dataclasses

import numpy as np
import pytest
from sensor_msgs.msg import JointState

from cdpr_fk import dynamic_simulation as ds
from cdpr_fk.dynamics import RigidBodyModel
from cdpr_fk.nodes.fk_processor import FkProcessor
from cdpr_fk.robot import load_robot, packaged_robot_path
from cdpr_fk.rotation import rotation_matrix
from cdpr_msgs_py import conversions as cv
from cdpr_msgs_py import motion

ROBOT = load_robot(packaged_robot_path('craft_like_4c_dynamic'))
T0 = 1_700_000_000 * 10**9
N = 300                                    # 0.3 s at 1 kHz


@pytest.fixture(scope='module')
def stream():
    """(times, states, lengths, imu readings) of a platform that starts mid-swing."""
    model = RigidBodyModel(ROBOT)
    times = np.arange(N + 1) * 1e-3
    start = np.concatenate([model.params[:-1, :2].mean(axis=0), [1.0, 0.0, 0.0, 0.0]])
    lengths, path = ds.static_commands(model, ds.path_waypoints(times, start))
    x0 = ds.rest_state(model, lengths[0], path.poses[0])
    x0[6:] = [0.04, -0.02, 0.0, 0.6, -0.4, 0.1]
    traj = ds.simulate(model, ds.LengthInput.from_samples(times, lengths), x0, N * 1e-3)
    return traj


def joint_state(robot, lengths, k):
    msg = JointState()
    msg.name = list(robot.joint_names)
    msg.position = [float(v) for v in robot.positions_from_undeformed_lengths(lengths)]
    msg.header.stamp = cv.ns_to_stamp(T0 + k * 10**6)
    return msg


def imu_message(reading, k, frame='cdpr_imu'):
    msg = motion.make_imu_message(frame, 0.02 ** 2, 0.002 ** 2)
    return motion.fill_imu_message(msg, reading[:3], reading[3:], cv.ns_to_stamp(T0 + k * 10**6))


def feed(proc, traj, bad=None, imu_until=N + 1):
    """Feed the stream; ``bad(k)`` may return an extra (bad) Imu message for sample k."""
    robot = proc.robot
    out = []
    for k in range(N + 1):
        if k < imu_until:
            proc.handle_imu(imu_message(traj.imu[k], k))
        if bad is not None and (msg := bad(k)) is not None:
            assert proc.handle_imu(msg) is False
        res = proc.handle_joint_state(joint_state(robot, traj.lengths[k], k))
        assert res is not None, proc.last_error
        est = proc.estimator
        out.append(np.concatenate([est.pose, est.twist]))
    return np.array(out)


def status(proc):
    return {kv.key: kv.value for kv in proc.diagnostic_status().values}


def test_auto_picks_rigid_body_with_inertia_and_static_without():
    assert FkProcessor(ROBOT).dynamics_model == 'rigid_body'
    plain = load_robot(packaged_robot_path('craft_like_4c'))
    assert FkProcessor(plain, solver='newton').dynamics_model == 'static'
    assert FkProcessor(ROBOT, dynamics_model='static', solver='newton').dynamics_model == \
        'static'


def test_odometry_pose_and_twist_with_covariances(stream):
    proc = FkProcessor(ROBOT)
    proc.want_covariance = False               # nobody subscribes to the covariance topic
    poses = feed(proc, stream)
    est = proc.estimator
    assert proc.odometry_ok and not proc.covariance_ok
    odom = proc.odometry_msg
    assert odom.child_frame_id == ROBOT.platform_frame
    assert odom.header.frame_id == ROBOT.base_frame
    assert cv.stamp_to_ns(odom.header.stamp) == T0 + N * 10**6
    assert odom.header.stamp == proc.pose_msg.header.stamp
    # twist in the child (platform) frame: R^T of the truth's base-frame twist
    x = stream.states[-1]
    R = rotation_matrix(x[3:6])
    lin, ang = odom.twist.twist.linear, odom.twist.twist.angular
    got = np.array([lin.x, lin.y, lin.z, ang.x, ang.y, ang.z])
    # (noise-free IMU: within 2e-6; the base-frame twist differs by up to 5e-3)
    assert np.allclose(got, np.concatenate([R.T @ x[6:9], R.T @ x[9:]]), atol=5e-5)
    assert np.allclose(got, est.twist)
    assert np.allclose(np.reshape(odom.pose.covariance, (6, 6)), est.pose_covariance)
    assert np.allclose(np.reshape(odom.twist.covariance, (6, 6)), est.twist_covariance)
    assert np.all(np.diag(est.twist_covariance) > 0)
    p = odom.pose.pose.position
    assert np.allclose([p.x, p.y, p.z], poses[-1, :3])
    # tensions and elongated lengths of the dynamic estimate in cable_tensions
    assert np.allclose(proc.tension_msg.effort, est.tensions)
    assert np.allclose(proc.tension_msg.position, est.elongated)
    proc.want_covariance = True
    proc.handle_joint_state(joint_state(ROBOT, stream.lengths[-1], N + 1))
    assert proc.covariance_ok
    d = status(proc)
    assert d['dynamics model'] == 'rigid_body' and d['imu fusion'] == 'active'
    assert d['inputs fused'] == 'joint_states, imu' and d['messages out'] == str(N + 2)


def _nan_imu(k):
    if k % 50 == 7:
        msg = imu_message(np.full(6, 1.0), k)
        msg.linear_acceleration.y = float('nan')
        return msg
    return None


def _past_imu(k):
    # stamped 0.5 ms before the IMU sample that came just before it (so within the
    # filter's interval: passed on, it would be fused), with a wild reading
    if k % 40 != 9:
        return None
    msg = imu_message(np.array([5.0, 5.0, 0.0, 3.0, 3.0, 3.0]), k)
    msg.header.stamp = cv.ns_to_stamp(T0 + k * 10**6 - 500_000)
    return msg


@pytest.mark.parametrize('bad, reason', [(_nan_imu, 'non_finite'),
                                         (_past_imu, 'stamp_from_the_past')])
def test_bad_imu_messages_are_rejected_counted_and_never_published(stream, bad, reason):
    clean = feed(FkProcessor(ROBOT), stream)
    proc = FkProcessor(ROBOT)
    logged = []
    proc._log = lambda level, key, text: logged.append((level, key, text))
    dirty = feed(proc, stream, bad=bad)
    assert np.array_equal(dirty, clean)
    n_bad = sum(bad(k) is not None for k in range(N + 1))
    assert proc.imu_input.rejected[reason] == n_bad > 0
    assert status(proc)[f'imu rejected {reason}'] == str(n_bad)
    assert any(key == f'imu_{reason}' for _, key, _ in logged)


def test_imu_without_a_mount_in_the_robot_file_is_rejected(stream):
    no_mount = dataclasses.replace(ROBOT, imu=None)
    blind = FkProcessor(no_mount)
    poses = feed(blind, stream)
    d = status(blind)
    assert d['imu rejected no_imu_in_robot_file'] == str(N + 1)
    assert d['imu fusion'] == 'no imu mount in the robot file: encoders only'
    assert d['inputs fused'] == 'joint_states'
    encoders_only = feed(FkProcessor(no_mount), stream, imu_until=0)
    assert np.array_equal(poses, encoders_only)


def test_imu_that_stops_is_reported_and_the_node_goes_on(stream):
    proc = FkProcessor(ROBOT, fusion_max_age=0.02)
    out = feed(proc, stream, imu_until=150)
    assert np.all(np.isfinite(out))
    d = status(proc)
    assert d['imu fusion'] == 'stopped: encoders only' and d['imu fused'] == '150'
    assert d['imu state'].startswith('stale')

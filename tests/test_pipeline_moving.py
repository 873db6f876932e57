"""replay_node -> fk_node (rigid_body) -> compare_node on the moving recordings (issue 15).

* ``craft_like_4c_moving.mcap``, encoders only (the IMU topic not replayed),
  exact robot file, start at rest; a move, then a 2.4 Hz circle near the
  tilt modes that swings the platform by 13 deg and slackens cable_3 for
  33 ms: max error <= 0.2 mm and <= 0.05 deg per axis (measured in process
  through FkProcessor: 0.0014 mm, 0.0009 deg; the static FK: 14.2 mm, 13.5 deg per axis;
  bench/results/rigid_body_on_moving.md).
* ``craft_like_4c_moving_midswing.mcap``, encoders + IMU (0.02 m/s^2, 0.002
  rad/s), the robot file 10 % off in inertia and 50 % in damping, starting
  mid-swing: after the first 0.5 s max error <= 1 mm and <= 0.3 deg, twist
  within 5 mm/s and 0.01 rad/s rms (measured in process: 0.16 mm, 0.054 deg,
  1.8 mm/s, 0.0028 rad/s; the static FK: 4.2 mm, 3.3 deg).

The errors after 0.5 s come from compare_node's samples.csv; the twist
after 0.5 s is scored here from fk_node's platform_odometry against the
recording's ``/laser_tracker/twist`` (base frame, rotated into the platform
frame by the recorded true orientation): compare_node's ``twist_error``
covers every sample (checked too, with ``dynamics_model``).
"""
import csv
import json

import numpy as np
import pytest

from harness import REPO_ROOT, ros_client, ros_environment, start_node, stop_node, wait_for

from cdpr_fk.robot import packaged_robot_path
from cdpr_msgs_py import bags, qos

pytestmark = pytest.mark.ros

RECORDINGS = REPO_ROOT / 'recordings'
ENCODER_TOPICS = '[/cdpr/joint_states, /laser_tracker/pose]'
IMU_TOPICS = '[/cdpr/imu, /cdpr/joint_states, /laser_tracker/pose, /laser_tracker/twist]'
# Below the recorded speed: at 1 kHz per topic compare_node (7 subscriptions in rclpy) fell
# more than its 1 s queue behind on a loaded 2-core machine and lost truth samples (a quarter
# of them once, with the IMU and twist topics at half speed). The stamps, hence the
# estimates, do not depend on the replay rate.
RATE_ENCODERS, RATE_IMU = 0.5, 0.25
# Share of the samples compare_node must pair. The truth it misses are the first ones (up to
# 98 ms of them seen): replay_node starts when compare_node's subscription is in the graph,
# before its reliable reader has caught up; fk_node published every pose in every run.
MATCHED = 0.95


def _truth_twists(bag):
    """{stamp ns: (platform-frame twist (6,))} from /laser_tracker/twist and /laser_tracker/pose."""
    from scipy.spatial.transform import Rotation
    poses, twists = {}, {}
    for m in bags.read_messages(bag, ['/laser_tracker/pose', '/laser_tracker/twist']):
        msg = bags.deserialize(m)
        stamp = msg.header.stamp.sec * 10**9 + msg.header.stamp.nanosec
        if m.topic == '/laser_tracker/pose':
            q = msg.pose.orientation
            poses[stamp] = Rotation.from_quat([q.x, q.y, q.z, q.w]).as_matrix()
        else:
            t = msg.twist
            twists[stamp] = np.array([t.linear.x, t.linear.y, t.linear.z,
                                      t.angular.x, t.angular.y, t.angular.z])
    return {s: np.concatenate([poses[s].T @ tw[:3], poses[s].T @ tw[3:]])
            for s, tw in twists.items() if s in poses}


def _pipeline(bag, robot, report_dir, topics, rate):
    with bags.open_bag(bag) as b:
        expected = b.topics['/laser_tracker/pose'].message_count
    odometry = {}
    diagnostics = {}
    with ros_environment() as env, ros_client('odometry_listener') as (node, spin):
        from diagnostic_msgs.msg import DiagnosticArray
        from nav_msgs.msg import Odometry

        def on_diagnostics(msg):
            for st in msg.status:
                if st.name == 'cdpr_fk: solver':
                    diagnostics.clear()
                    diagnostics.update({kv.key: kv.value for kv in st.values})
        node.create_subscription(DiagnosticArray, '/diagnostics', on_diagnostics, qos.DIAGNOSTICS)

        def on_odometry(msg):
            t = msg.twist.twist
            odometry[msg.header.stamp.sec * 10**9 + msg.header.stamp.nanosec] = (
                msg.child_frame_id, np.array([t.linear.x, t.linear.y, t.linear.z,
                                              t.angular.x, t.angular.y, t.angular.z]))
        node.create_subscription(Odometry, '/cdpr/platform_odometry', on_odometry, qos.OUTPUT)
        env = dict(env, OPENBLAS_NUM_THREADS='1', OMP_NUM_THREADS='1')
        fk = start_node('fk_node', ['--ros-args', '-r', '__ns:=/cdpr',
                                    '-p', f'robot_description:={robot}'], env=env)
        cmp_ = start_node('compare_node', [
            '--ros-args', '-r', '__ns:=/cdpr', '-p', f'report_dir:={report_dir}',
            '-p', f'expected_samples:={expected}', '-p', 'idle_timeout:=30.0',
            # every sample scored: no outlier is left out of the errors
            '-p', 'outlier_threshold:=0.0'], env=env)
        # replay waits for compare_node's truth subscriptions too: when it started on fk_node's
        # alone, a compare_node slow to come up under load missed 969 of 5001 tracker samples
        replay_args = ['--ros-args', '-p', f'bag:={bag}', '-p', 'wait_for_subscribers:=20.0',
                       '-p', f'rate:={rate}', '-p', f'topics:={topics}',
                       '-p', f'wait_for_topics:={topics}']
        # the listener must be matched before the replay starts
        assert wait_for(lambda: node.count_publishers('/cdpr/platform_odometry') > 0, 60.0, spin)
        rep = start_node('replay_node', replay_args, env=env)
        try:
            assert wait_for(lambda: cmp_.poll() is not None, 120.0, spin)
            wait_for(lambda: len(odometry) >= expected, 5.0, spin)
            # fk_node's status once it has seen every encoder sample
            wait_for(lambda: diagnostics.get('messages in') == str(expected), 10.0, spin)
        finally:
            rc_rep, out_rep = stop_node(rep)
            rc_cmp, out_cmp = stop_node(cmp_, timeout=30)
            rc_fk, out_fk = stop_node(fk)
    assert rc_rep == 0, out_rep
    assert rc_cmp == 0, out_cmp
    assert rc_fk == 0, out_fk
    for out in (out_rep, out_cmp, out_fk):
        assert 'Traceback' not in out, out
    assert 'dynamics.model auto: rigid_body' in out_fk, out_fk
    summary = json.loads((report_dir / 'summary.json').read_text())
    with open(report_dir / 'samples.csv') as f:
        rows = list(csv.DictReader(f))
    print('fk_node diagnostics:', diagnostics)
    return expected, summary, rows, odometry


def _errors_after(rows, t_skip):
    t = np.array([float(r['stamp_s']) for r in rows])
    keep = t - t.min() >= t_skip
    pos = np.array([float(r['err_pos_mm']) for r in rows])[keep]
    ang = np.abs(np.array([[float(r[f'err_{a}_deg']) for a in ('roll', 'pitch', 'yaw')]
                           for r in rows]))[keep]
    return pos, ang


def test_encoders_only_moving_recording(tmp_path):
    robot = packaged_robot_path('craft_like_4c_dynamic')
    n, s, rows, odometry = _pipeline(RECORDINGS / 'craft_like_4c_moving.mcap', robot, tmp_path,
                                     ENCODER_TOPICS, RATE_ENCODERS)
    assert n == 5001 and s['samples'] >= MATCHED * n, s
    assert s['position_error_mm']['max'] <= 0.2
    for ax in ('roll', 'pitch', 'yaw'):
        assert s['orientation_error_deg'][ax]['max'] <= 0.05
    assert len(odometry) >= MATCHED * n
    assert s['dynamics_model'] == 'rigid_body'


def test_imu_mid_swing_with_a_wrong_robot_file(tmp_path):
    bag = RECORDINGS / 'craft_like_4c_moving_midswing.mcap'
    robot = RECORDINGS / 'craft_like_4c_moving_midswing_mismatched_robot.yaml'
    n, s, rows, odometry = _pipeline(bag, robot, tmp_path, IMU_TOPICS, RATE_IMU)
    assert n == 4001 and s['samples'] >= MATCHED * n, s
    pos, ang = _errors_after(rows, 0.5)
    assert pos.max() <= 1.0 and ang.max() <= 0.3, (pos.max(), ang.max())
    truth = _truth_twists(bag)
    t0 = min(truth)
    errors = np.array([odometry[st][1] - tw for st, tw in truth.items()
                       if st in odometry and st - t0 >= 0.5e9])
    assert len(errors) >= 0.99 * (n - 500)
    assert {frame for frame, _ in odometry.values()} == {'cdpr_platform'}
    v_rms = np.sqrt(np.mean(np.sum(errors[:, :3] ** 2, axis=1)))
    w_rms = np.sqrt(np.mean(np.sum(errors[:, 3:] ** 2, axis=1)))
    assert v_rms <= 5e-3 and w_rms <= 0.01, (v_rms, w_rms)
    # compare_node's own twist score (every sample, the first 0.5 s of recovery included)
    assert s['dynamics_model'] == 'rigid_body'
    tw = s['twist_error']
    assert tw['samples'] >= MATCHED * n and tw['angular_rad_s']['rms'] <= 0.05, tw

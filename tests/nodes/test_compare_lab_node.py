"""
compare_node at topic level with a lab tracker, a twist and fk_node's diagnostics.

A motion with a closed form (P moving at constant velocity, the platform
turning at a constant rate about z) is published as fk_node would publish it
(pose, covariance, odometry with the twist in the platform frame, a
diagnostics status naming the dynamics model) and as a lab tracker would
(zero quaternions, its own frame, rate and clock, a reflector off P, a
base-frame truth twist). Today's node died on the zero quaternions
("Found zero norm quaternions"); idle_timeout counted only after a first
message.
"""
import json
import time

import numpy as np
import pytest
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from geometry_msgs.msg import PoseStamped, PoseWithCovarianceStamped, TwistStamped
from nav_msgs.msg import Odometry

from harness import ros_client, ros_environment, start_node, stop_node, wait_for

from cdpr_fk.registration import platform_rotations, predict_tracker, Registration
from cdpr_msgs_py import conversions as cv
from cdpr_msgs_py import qos

pytestmark = pytest.mark.ros

T0 = 1_700_000_000 * 10**9
V = np.array([0.1, -0.05, 0.02])        # m/s, P in the base frame
W = 0.1                                  # rad/s about z
REG = Registration([0.03, -0.02, 0.01, 0.01, -0.02, 0.05], [0.03, 0.02, -0.04], 0.002, 0.0)
LIN_ERR = np.array([0.002, 0.0, 0.0])    # m/s, added to the odometry twist (platform frame)
ANG_ERR = np.array([0.0, 0.01, 0.0])     # rad/s


def pose_at(t):
    t = np.atleast_1d(t)
    return np.column_stack([0.1 + V[0] * t, 0.2 + V[1] * t, 1.0 + V[2] * t,
                            np.full_like(t, 0.01), np.full_like(t, -0.02), W * t])


def test_position_only_tracker_twist_and_dynamics_model(tmp_path):
    n = 150
    t_fk = np.arange(n) * 0.01
    t_tr = np.arange(-0.02, 1.52, 0.004)                     # tracker clock, 250 Hz
    y, _ = predict_tracker(pose_at(t_tr - REG.clock_offset), REG)
    params = ['--ros-args', '-r', '__ns:=/cdpr', '-p', f'report_dir:={tmp_path}',
              '-p', f'expected_samples:={n}', '-p', 'idle_timeout:=20.0',
              '-p', f'registration.base_from_tracker:={REG.base_from_tracker.tolist()}',
              '-p', f'registration.target_offset:={REG.target_offset.tolist()}',
              '-p', f'registration.clock_offset:={REG.clock_offset}']
    with ros_environment() as env, ros_client() as (node, spin):
        proc = start_node('compare_node', params, env=env)
        try:
            pubs = {'pose': node.create_publisher(PoseStamped, '/cdpr/platform_pose', qos.OUTPUT),
                    'cov': node.create_publisher(PoseWithCovarianceStamped,
                                                 '/cdpr/platform_pose_with_covariance',
                                                 qos.OUTPUT),
                    'odo': node.create_publisher(Odometry, '/cdpr/platform_odometry',
                                                 qos.OUTPUT),
                    'gt': node.create_publisher(PoseStamped, '/laser_tracker/pose', qos.OUTPUT),
                    'gt_twist': node.create_publisher(TwistStamped, '/laser_tracker/twist',
                                                      qos.OUTPUT),
                    'diag': node.create_publisher(DiagnosticArray, '/diagnostics', 10)}
            assert wait_for(lambda: all(p.get_subscription_count() > 0 for p in pubs.values())
                            or proc.poll() is not None, 20.0, spin=spin), stop_node(proc)[1]
            wait_for(lambda: False, 0.3, spin=spin)
            diag = DiagnosticArray()
            diag.status = [DiagnosticStatus(name='cdpr_fk: solver', values=[
                KeyValue(key='solver', value='ufknn'),
                KeyValue(key='dynamics model', value='rigid_body')])]
            pubs['diag'].publish(diag)
            for j, ts in enumerate(t_tr):          # truth first: the tracker leads
                stamp = cv.ns_to_stamp(T0 + int(round(ts * 1e9)))
                msg = PoseStamped()
                msg.header.stamp, msg.header.frame_id = stamp, 'laser_tracker'
                msg.pose.position.x, msg.pose.position.y, msg.pose.position.z = y[j]
                msg.pose.orientation.w = 0.0            # position-only: all zeros
                pubs['gt'].publish(msg)
                tw = TwistStamped()
                tw.header.stamp = stamp
                tw.twist.linear.x, tw.twist.linear.y, tw.twist.linear.z = V
                tw.twist.angular.z = W
                pubs['gt_twist'].publish(tw)
                if j % 20 == 0:
                    spin()
            for k, t in enumerate(t_fk):
                s = pose_at(t)[0]
                stamp = cv.ns_to_stamp(T0 + int(round(t * 1e9)))
                pose = cv.pose_to_pose_stamped(s, stamp=stamp, frame_id='cdpr_base')
                pubs['pose'].publish(pose)
                cov = cv.make_pose_with_covariance_template(pose)
                cv.covariance_to_message(np.eye(6) * 1e-10, cov)
                pubs['cov'].publish(cov)
                R = platform_rotations(s[3:])[0]
                odo = Odometry()
                odo.header = pose.header
                odo.pose.pose = pose.pose
                lin, ang = R.T @ V + LIN_ERR, R.T @ [0.0, 0.0, W] + ANG_ERR
                odo.twist.twist.linear.x, odo.twist.twist.linear.y, odo.twist.twist.linear.z = lin
                odo.twist.twist.angular.x, odo.twist.twist.angular.y, \
                    odo.twist.twist.angular.z = ang
                pubs['odo'].publish(odo)
                if k % 10 == 0:
                    spin()
            assert wait_for(lambda: proc.poll() is not None, 30.0, spin=spin)
        finally:
            rc, out = stop_node(proc)
    assert rc == 0, out
    assert 'Traceback' not in out and 'zero norm' not in out
    s = json.loads((tmp_path / 'summary.json').read_text())
    assert s['samples'] == n and s['unmatched_fk'] == 0
    assert s['position_error_mm']['max'] < 1e-4         # exact registration, exact motion
    assert s['tracker']['position_only'] and s['orientation_error_deg']['roll'] is None
    assert s['tracker']['pairing'].startswith('interpolated on the truth clock')
    assert s['registration']['estimated'] == [] and s['registration']['clock_offset_s'] == {
        'value': 0.002, 'std': None}
    tw = s['twist_error']
    assert tw['samples'] == n
    assert tw['linear_mm_s']['mean'] == pytest.approx(2.0, abs=1e-6)
    assert tw['angular_rad_s']['max'] == pytest.approx(0.01, abs=1e-9)
    assert s['dynamics_model'] == 'rigid_body'
    assert s['covariance']['nees_6dof'] is None and s['covariance']['samples'] == n
    figures = s['files']['figures']
    for f in ('position_error.png', 'covariance_nees.png', 'registration_residuals.png',
              'twist_error.png'):
        assert f in figures and (tmp_path / f).is_file(), (f, figures)
    assert 'orientation_error.png' not in figures
    assert sorted(figures) == sorted(p.name for p in tmp_path.glob('*.png'))
    assert 'twist linear' in out and 'dynamics model (fk_node): rigid_body' in out


def test_idle_timeout_counts_from_the_start(tmp_path):
    """Nothing ever arrives (an empty bag, a wrong namespace): it finishes by itself."""
    with ros_environment() as env:
        start = time.monotonic()
        proc = start_node('compare_node', ['--ros-args', '-r', '__ns:=/nowhere',
                                           '-p', f'report_dir:={tmp_path}',
                                           '-p', 'idle_timeout:=1.0',
                                           '-p', 'expected_samples:=10'], env=env)
        try:
            assert wait_for(lambda: proc.poll() is not None, 20.0)
            elapsed = time.monotonic() - start
        finally:
            rc, out = stop_node(proc)
    assert rc == 2, out             # fewer than expected_samples: the report says so
    assert elapsed < 15.0
    s = json.loads((tmp_path / 'summary.json').read_text())
    assert s['samples'] == 0 and s['position_error_mm'] is None
    assert s['dynamics_model'] is None and s['twist_error'] is None
    assert 'no matched samples' in out and 'Traceback' not in out


def test_bad_lab_parameter_is_one_error_line(tmp_path):
    with ros_environment() as env:
        proc = start_node('compare_node', ['--ros-args', '-p', f'report_dir:={tmp_path}',
                                           '-p', 'registration.estimate:=[frames]'], env=env)
        assert wait_for(lambda: proc.poll() is not None, 20.0)
        rc, out = stop_node(proc)
    assert rc == 1 and 'Traceback' not in out
    errors = [ln for ln in out.splitlines() if 'error' in ln]
    assert len(errors) == 1 and 'registration.estimate' in errors[0], out
    assert not (tmp_path / 'summary.json').exists()

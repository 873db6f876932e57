"""
fk_node's platform_pose_with_covariance: FkProcessor directly, then a real node.

The published covariance must be the core's (cdpr_fk.uncertainty) at the
published solution, with the same stamp and pose as platform_pose.
"""
import re

import numpy as np
import pytest
from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import PoseStamped, PoseWithCovarianceStamped
from sensor_msgs.msg import JointState

from harness import REPO_ROOT, ros_client, ros_environment, start_node, stop_node, wait_for

from cdpr_fk.kinetostatics import KinetostaticModel
from cdpr_fk.nodes.fk_processor import ConfigError, FkProcessor
from cdpr_fk.robot import load_robot, packaged_robot_path
from cdpr_fk.simulation import simulate_path, spiral_path
from cdpr_fk.uncertainty import solution_uncertainty
from cdpr_msgs_py import conversions as cv
from cdpr_msgs_py import qos

ROBOT = load_robot(packaged_robot_path())
MODEL = KinetostaticModel(ROBOT)
PATH = simulate_path(MODEL, spiral_path(MODEL, n=8))
PARAMS = REPO_ROOT / 'cdpr_fk' / 'config' / 'fk_node.yaml'


def js(positions, stamp_ns):
    m = JointState()
    m.name = list(ROBOT.joint_names)
    m.position = [float(v) for v in positions]
    cv.ns_to_stamp(stamp_ns, m.header.stamp)
    return m


def positions(k):
    return (PATH.undeformed_lengths[k] - ROBOT.length_offset) / ROBOT.length_per_unit


def test_processor_covariance_is_the_cores_at_the_published_solution():
    p = FkProcessor(ROBOT, solver='newton')
    per_cable = [1e-4, 2e-4, 1e-4, 3e-4]
    p.configure_uncertainty(per_cable, [0.2, 0.02])
    for k in range(len(PATH)):
        out = p.handle_joint_state(js(positions(k), 1000 + k))
        assert out is not None and p.covariance_ok
        msg = p.pose_cov_msg
        assert msg.header.stamp == out[0].header.stamp and msg.header.frame_id == ROBOT.base_frame
        pose, cov = cv.pose_with_covariance_to_arrays(msg)
        np.testing.assert_array_equal(pose, cv.pose_stamped_to_array(out[0]))
        res = p.estimator.last_result
        want = solution_uncertainty(MODEL, res.pose, res.tensions, PATH.undeformed_lengths[k],
                                    None, per_cable, [0.2, 0.02])
        np.testing.assert_allclose(cov, want.pose_covariance, rtol=1e-9, atol=1e-24)
    assert p.estimator.covariances_out == len(PATH) and p.estimator.covariance_failed == 0
    # a rejected message publishes nothing (and does not touch the count)
    assert p.handle_joint_state(js([np.nan] * 4, 5000)) is None
    assert p.estimator.covariances_out == len(PATH)
    keys = {kv.key: kv.value for kv in p.diagnostic_status().values}
    assert keys['covariances out'] == str(len(PATH))
    for name in ROBOT.cable_names:
        assert float(keys[f'tension std {name} (N)']) > 0
    assert float(keys['conditioning position (m/m)']) > 0
    assert float(keys['conditioning rotation (rad/m)']) > 0


def test_processor_parameter_term_hook():
    """A parameter covariance with its Jacobian callable enters the published covariance."""
    m = ROBOT.num_cables
    F_theta = np.zeros((m + 6, m))
    F_theta[:m, :m] = np.eye(m) / MODEL.r        # theta = length offsets: same as length noise
    calls = []

    def jacobian(pose, tensions, lengths, wrench):
        calls.append(1)
        return F_theta

    p = FkProcessor(ROBOT, solver='newton')
    p.configure_uncertainty(0.0, [0.0, 0.0], parameter_covariance=1e-8 * np.eye(m),
                            parameter_jacobian=jacobian)
    out = p.handle_joint_state(js(positions(2), 1))
    assert out is not None and p.covariance_ok and calls
    res = p.estimator.last_result
    want = solution_uncertainty(MODEL, res.pose, res.tensions, PATH.undeformed_lengths[2], None,
                                1e-4, [0.0, 0.0])
    _, cov = cv.pose_with_covariance_to_arrays(p.pose_cov_msg)
    np.testing.assert_allclose(cov, want.pose_covariance, rtol=1e-9, atol=1e-22)


def test_bad_uncertainty_settings_are_one_clear_error():
    p = FkProcessor(ROBOT, solver='newton')
    with pytest.raises(ConfigError, match=r'length_std: expected 1 or 4'):
        p.configure_uncertainty([1e-4, 1e-4], [0.1, 0.01])
    with pytest.raises(ConfigError, match=r'length_std: value for cable_2'):
        p.configure_uncertainty([1e-4, -1.0, 1e-4, 1e-4], [0.1, 0.01])
    with pytest.raises(ConfigError, match=r'wrench_std: expected 2'):
        p.configure_uncertainty(1e-4, [0.1])


@pytest.mark.ros
def test_node_publishes_covariance_with_every_pose_and_rejects_bad_parameters():
    n = 6
    with ros_environment() as env:
        proc = start_node('fk_node', ['--ros-args', '-r', '__ns:=/cdpr', '--params-file',
                                      str(PARAMS), '-p', 'solver:=newton',
                                      '-p', 'diagnostics_period:=0.2',
                                      '-p',
                                      'uncertainty.length_std:=[1.0e-4, 2.0e-4, 1.0e-4, 3.0e-4]',
                                      '-p', 'uncertainty.wrench_std:=[0.0, 0.0]',
                                      '-p', 'uncertainty.include_model_parameters:=true'],
                          env=env)
        with ros_client() as (node, spin):
            poses, covs, diags = [], [], []
            node.create_subscription(PoseStamped, '/cdpr/platform_pose', poses.append,
                                     qos.OUTPUT)
            node.create_subscription(PoseWithCovarianceStamped,
                                     '/cdpr/platform_pose_with_covariance', covs.append,
                                     qos.OUTPUT)
            node.create_subscription(DiagnosticArray, '/diagnostics', diags.append,
                                     qos.DIAGNOSTICS)
            pub = node.create_publisher(JointState, '/cdpr/joint_states', qos.SENSOR_INPUT)
            assert wait_for(lambda: (pub.get_subscription_count() >= 1 and diags
                                     and node.count_publishers(
                                         '/cdpr/platform_pose_with_covariance') >= 1)
                            or proc.poll() is not None, 15, spin)
            assert proc.poll() is None
            assert wait_for(lambda: node.count_subscribers(
                '/cdpr/platform_pose_with_covariance') >= 1, 5, spin)
            for k in range(n):
                pub.publish(js(positions(k), 10_000 + k))
                assert wait_for(lambda: len(covs) > k and len(poses) > k, 5, spin)
        rc, out = stop_node(proc)
        assert rc == 0, out
        assert 'carries no calibration record' in out, out
        for k in range(n):
            assert cv.stamp_to_ns(covs[k].header.stamp) == 10_000 + k
            assert covs[k].header.stamp == poses[k].header.stamp
            pose, cov = cv.pose_with_covariance_to_arrays(covs[k])
            np.testing.assert_allclose(pose, cv.pose_stamped_to_array(poses[k]), atol=1e-12)
            want = solution_uncertainty(MODEL, PATH.poses[k], PATH.tensions[k],
                                        PATH.undeformed_lengths[k], None,
                                        [1e-4, 2e-4, 1e-4, 3e-4], [0.0, 0.0])
            np.testing.assert_allclose(cov, want.pose_covariance, rtol=1e-4,
                                       atol=1e-6 * want.pose_covariance.max())
            # 4 cables, exact wrench: rank 4
            assert np.linalg.matrix_rank(cov, tol=1e-9 * cov.max()) == 4

        proc = start_node('fk_node', ['--ros-args', '-p',
                                      'uncertainty.length_std:=[1.0e-4, 1.0e-4]'], env=env)
        out, _ = proc.communicate(timeout=30)
        assert proc.returncode != 0
        lines = [ln for ln in out.splitlines() if ln.strip()]
        assert len(lines) == 1 and re.search(r'uncertainty\.length_std.*expected 1 or 4', out), out
        assert 'Traceback' not in out

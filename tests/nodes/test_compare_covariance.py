"""
compare_node's covariance score: the Collector on known data, then a real node.

Errors are drawn from the very covariance that is published, so the NEES
must match its expected value; a covariance claimed 4x too small must not.
"""
import json

import numpy as np
import pytest
from geometry_msgs.msg import PoseStamped, PoseWithCovarianceStamped

from harness import ros_client, ros_environment, start_node, stop_node, wait_for

from cdpr_fk.nodes.compare_node import Collector
from cdpr_msgs_py import conversions as cv
from cdpr_msgs_py import qos

T0 = 1_700_000_000 * 10**9


def _case(n, seed=2, rank=6):
    """Return truth (n, 6), estimates (n, 6) with errors ~ N(0, C), C (n, 6, 6)."""
    rng = np.random.default_rng(seed)
    truth = np.column_stack([rng.uniform(-0.3, 0.3, n), rng.uniform(-0.3, 0.3, n),
                             rng.uniform(0.8, 1.4, n), rng.uniform(-0.05, 0.05, (n, 2)),
                             rng.uniform(-3, 3, n)])
    scale = np.array([1e-4, 2e-4, 1e-4, 1e-3, 2e-3, 1e-3])
    covs, est = np.empty((n, 6, 6)), np.empty((n, 6))
    from scipy.spatial.transform import Rotation
    for k in range(n):
        a = rng.standard_normal((6, rank)) * scale[:, None]
        covs[k] = a @ a.T + (np.diag(scale ** 2) * 0.1 if rank == 6 else 0.0)
        e = rng.multivariate_normal(np.zeros(6), covs[k])
        est[k, :3] = truth[k, :3] + e[:3]
        # the rotation error about the fixed axes: R_est = exp(e) R_true
        r = Rotation.from_rotvec(e[3:]) * Rotation.from_euler('xyz', truth[k, 3:])
        est[k, 3:] = r.as_euler('xyz')
    return truth, est, covs


def test_collector_scores_covariance_with_known_answer(tmp_path):
    truth, est, covs = _case(3000)
    col = Collector(1e-4)
    bad = Collector(1e-4)
    for k in range(len(truth)):
        stamp = T0 + k * 1_000_000
        for c, factor in ((col, 1.0), (bad, 0.25)):
            c.fk_pose(stamp + 10_000, est[k])
            c.fk_pose_covariance(stamp + 10_000, covs[k] * factor)
            c.gt_pose(stamp, truth[k])
    s = col.summary()
    cov = s['covariance']
    assert cov['samples'] == 3000 and cov['covariances_received'] == 3000
    assert cov['nees_6dof']['expected'] == 6.0 and cov['nees_6dof']['consistent'], cov
    assert abs(cov['nees_6dof']['mean'] - 6.0) < 0.25
    assert cov['nees_position']['consistent']
    for k, p in ((1, 0.199), (2, 0.739), (3, 0.971)):
        assert abs(cov['position_inside_sigma'][f'{k}_sigma']['fraction'] - p) < 0.03
    sb = bad.summary()['covariance']
    assert not sb['nees_6dof']['consistent'] and sb['nees_6dof']['mean'] > 20
    assert sb['position_inside_sigma']['1_sigma']['fraction'] < 0.05
    json.dumps(s, allow_nan=False)
    assert col.write_covariance_figure(tmp_path) == 'covariance_nees.png'
    assert (tmp_path / 'covariance_nees.png').stat().st_size > 10_000
    # no covariance topic: the key is null
    assert Collector(1e-4).summary()['covariance'] is None


@pytest.mark.ros
def test_compare_node_scores_published_covariances(tmp_path):
    n = 200
    truth, est, covs = _case(n, seed=5, rank=4)        # a 4-cable robot without wrench noise
    with ros_environment() as env, ros_client() as (node, spin):
        proc = start_node('compare_node', ['--ros-args', '-r', '__ns:=/cdpr',
                                           '-p', f'report_dir:={tmp_path}',
                                           '-p', f'expected_samples:={n}'], env=env)
        try:
            fk = node.create_publisher(PoseStamped, '/cdpr/platform_pose', qos.OUTPUT)
            fk_cov = node.create_publisher(PoseWithCovarianceStamped,
                                           '/cdpr/platform_pose_with_covariance', qos.OUTPUT)
            gt = node.create_publisher(PoseStamped, '/laser_tracker/pose', qos.OUTPUT)
            ok = wait_for(lambda: all(p.get_subscription_count() > 0 for p in (fk, fk_cov, gt))
                          or proc.poll() is not None, 20.0, spin=spin)
            assert ok and proc.poll() is None
            wait_for(lambda: False, 0.3, spin=spin)
            for k in range(n):
                stamp = cv.ns_to_stamp(T0 + k * 1_000_000)
                pose_msg = cv.pose_to_pose_stamped(est[k], stamp=stamp, frame_id='cdpr_base')
                msg = cv.make_pose_with_covariance_template(pose_msg)
                cv.covariance_to_message(covs[k], msg)
                fk_cov.publish(msg)       # the covariance first: it may precede its pose
                fk.publish(pose_msg)
                gt.publish(cv.pose_to_pose_stamped(truth[k], stamp=stamp, frame_id='cdpr_base'))
                if k % 20 == 0:
                    spin()
            assert wait_for(lambda: proc.poll() is not None, 30.0, spin=spin)
        finally:
            rc, out = stop_node(proc)
    assert rc == 0, out
    s = json.loads((tmp_path / 'summary.json').read_text())
    cov = s['covariance']
    assert cov['samples'] == n and cov['nees_6dof']['expected'] == 4.0
    assert cov['nees_6dof']['consistent'], cov
    assert cov['figure'] == 'covariance_nees.png' and (tmp_path / cov['figure']).is_file()

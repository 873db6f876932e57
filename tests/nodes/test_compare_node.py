"""compare_node at topic level: synthetic pairs with known errors -> summary.json."""
import json
import math

import numpy as np
import pytest
from geometry_msgs.msg import PoseStamped
from sensor_msgs.msg import JointState

from harness import ros_client, ros_environment, start_node, stop_node, wait_for

from cdpr_fk.robot import packaged_robot_path
from cdpr_msgs_py import conversions as cv
from cdpr_msgs_py import qos

pytestmark = pytest.mark.ros

NAMES = ['cable_1', 'cable_2', 'cable_3', 'cable_4']
T0 = 1_700_000_000 * 10**9


def _pose_msg(pose, stamp_ns):
    return cv.pose_to_pose_stamped(pose, stamp=cv.ns_to_stamp(stamp_ns), frame_id='cdpr_base')


def _tension_msg(names, tensions, stamp_ns):
    msg = JointState()
    msg.name = list(names)
    msg.effort = [float(v) for v in tensions]
    msg.header.stamp = cv.ns_to_stamp(stamp_ns)
    return msg


class Publishers:
    def __init__(self, node):
        self.fk_pose = node.create_publisher(PoseStamped, '/cdpr/platform_pose', qos.OUTPUT)
        self.fk_ten = node.create_publisher(JointState, '/cdpr/cable_tensions', qos.OUTPUT)
        self.gt_pose = node.create_publisher(PoseStamped, '/laser_tracker/pose', qos.OUTPUT)
        self.gt_ten = node.create_publisher(JointState, '/load_cells/tensions', qos.OUTPUT)

    def all(self, with_tensions=True):
        pubs = [self.fk_pose, self.gt_pose] + ([self.fk_ten, self.gt_ten] if with_tensions else [])
        return pubs


def _wait_matched(pubs, spin, proc):
    ok = wait_for(lambda: all(p.get_subscription_count() > 0 for p in pubs) or
                  proc.poll() is not None, 20.0, spin=spin)
    assert ok and proc.poll() is None, stop_node(proc)[1]
    wait_for(lambda: False, 0.3, spin=spin)


def test_known_errors_sigint_report_dir_created(tmp_path):
    report_dir = tmp_path / 'not' / 'yet' / 'there'
    n = 30
    rng = np.random.default_rng(1)
    with ros_environment() as env, ros_client() as (node, spin):
        proc = start_node('compare_node', [
            '--ros-args', '-r', '__ns:=/cdpr', '-p', f'report_dir:={report_dir}',
            '-p', f'robot_description:={packaged_robot_path()}'], env=env)
        try:
            pubs = Publishers(node)
            _wait_matched(pubs.all(), spin, proc)
            for k in range(n):
                stamp = T0 + k * 10_000_000
                truth = np.array([rng.uniform(-0.2, 0.2), rng.uniform(-0.2, 0.2), 1.0,
                                  0.01, -0.02, math.radians(179.9)])
                est = truth.copy()
                est[0] += 1e-3                               # +1 mm in x
                est[5] = math.radians(-179.9)                # 0.2 deg across +-180
                ten = rng.uniform(20, 50, 4)
                # FK stamp off by 20 us: inside the default 1e-4 s tolerance
                pubs.fk_pose.publish(_pose_msg(est, stamp + 20_000))
                pubs.fk_ten.publish(_tension_msg(NAMES, ten + 0.5, stamp + 20_000))
                pubs.gt_pose.publish(_pose_msg(truth, stamp))
                # load cells in another order: matched by name
                pubs.gt_ten.publish(_tension_msg(NAMES[::-1], ten[::-1], stamp))
                spin()
            for k in range(3):   # ground truth the FK never answered
                pubs.gt_pose.publish(_pose_msg(truth, T0 + 10**9 + k))
            pubs.fk_pose.publish(_pose_msg(truth, T0 + 5 * 10**9))   # FK without truth
            wait_for(lambda: False, 1.5, spin=spin)
        finally:
            rc, out = stop_node(proc, timeout=30)
    assert rc == 0, out
    assert 'Traceback' not in out
    s = json.loads((report_dir / 'summary.json').read_text())
    assert s['samples'] == n
    assert s['unmatched_ground_truth'] == 3 and s['unmatched_fk'] == 1
    assert s['position_error_mm']['mean'] == pytest.approx(1.0, abs=1e-6)
    assert s['position_error_mm']['max'] == pytest.approx(1.0, abs=1e-6)
    assert s['orientation_error_deg']['yaw']['mean'] == pytest.approx(0.2, abs=1e-6)
    assert s['orientation_error_deg']['roll']['max'] == pytest.approx(0.0, abs=1e-6)
    assert s['tension_error_N'] == {'mean': pytest.approx(0.5), 'max': pytest.approx(0.5)}
    assert set(s['tension_error_per_cable_N']) == set(NAMES)
    # 1 mm in x changes every cable length by less than 1 mm, but not by nothing
    assert 0.1 < s['cable_length_error_mm']['max'] < 1.0
    for f in ('samples.csv', 'position_error.png', 'orientation_error.png', 'tension_error.png',
              'cable_length_error.png'):
        assert (report_dir / f).is_file(), f
    assert 'position' in out and 'summary.json' in out


def test_expected_samples_exits_by_itself_tension_null(tmp_path):
    with ros_environment() as env, ros_client() as (node, spin):
        proc = start_node('compare_node', [
            '--ros-args', '-r', '__ns:=/cdpr', '-p', f'report_dir:={tmp_path}',
            '-p', 'expected_samples:=5'], env=env)
        try:
            pubs = Publishers(node)
            _wait_matched(pubs.all(with_tensions=False), spin, proc)
            pose = np.array([0.0, 0.0, 1.0, 0.0, 0.0, 0.0])
            for k in range(5):
                pubs.gt_pose.publish(_pose_msg(pose, T0 + k))
                pubs.fk_pose.publish(_pose_msg(pose + [0, 0, 2e-3, 0, 0, 0], T0 + k))
            assert wait_for(lambda: proc.poll() is not None, 20.0, spin=spin)
        finally:
            rc, out = stop_node(proc)
    assert rc == 0, out
    s = json.loads((tmp_path / 'summary.json').read_text())
    assert s['samples'] == 5 and s['tension_error_N'] is None
    assert s['position_error_mm']['mean'] == pytest.approx(2.0, abs=1e-6)
    assert s['cable_length_error_mm'] is None


def test_uncreatable_report_dir_falls_back_to_a_temp_dir(tmp_path):
    from cdpr_fk.nodes.compare_node import prepare_report_dir
    blocker = tmp_path / 'a_file'
    blocker.write_text('')
    warnings = []
    got = prepare_report_dir(str(blocker / 'reports'), warn=warnings.append)
    assert got.is_dir() and got != blocker / 'reports'
    assert len(warnings) == 1 and str(blocker / 'reports') in warnings[0] and str(got) in warnings[0]


def test_no_data_report_has_null_errors_and_a_warning(tmp_path):
    """Started and stopped with no message at all: errors null (never 0.0), a warning, exit 0."""
    with ros_environment() as env, ros_client() as (node, spin):
        proc = start_node('compare_node', ['--ros-args', '-r', '__ns:=/cdpr',
                                           '-p', f'report_dir:={tmp_path}'], env=env)
        pubs = Publishers(node)
        _wait_matched(pubs.all(), spin, proc)
        rc, out = stop_node(proc, timeout=30)
    assert rc == 0, out
    s = json.loads((tmp_path / 'summary.json').read_text())
    assert s['samples'] == 0
    for key in ('position_error_mm', 'orientation_error_deg', 'position_error_axes_mm',
                'tension_error_N', 'cable_length_error_mm'):
        assert s[key] is None, key
    warnings = [ln for ln in out.splitlines() if 'warning' in ln and 'no matched samples' in ln]
    assert len(warnings) == 1, out
    assert 'Traceback' not in out


def test_fewer_than_expected_samples_exit_nonzero_with_a_warning(tmp_path):
    """expected_samples=5, only 3 pairs (FK answered 3 of 5): report written, exit 2."""
    with ros_environment() as env, ros_client() as (node, spin):
        proc = start_node('compare_node', [
            '--ros-args', '-r', '__ns:=/cdpr', '-p', f'report_dir:={tmp_path}',
            # idle_timeout counts from the start: long enough for the publishers to match
            '-p', 'expected_samples:=5', '-p', 'idle_timeout:=4.0'], env=env)
        try:
            pubs = Publishers(node)
            _wait_matched(pubs.all(with_tensions=False), spin, proc)
            pose = np.array([0.0, 0.0, 1.0, 0.0, 0.0, 0.0])
            for k in range(5):
                pubs.gt_pose.publish(_pose_msg(pose, T0 + k))
                if k < 3:
                    pubs.fk_pose.publish(_pose_msg(pose + [1e-3, 0, 0, 0, 0, 0], T0 + k))
            assert wait_for(lambda: proc.poll() is not None, 20.0, spin=spin), 'idle_timeout'
        finally:
            rc, out = stop_node(proc)
    assert rc == 2, out
    s = json.loads((tmp_path / 'summary.json').read_text())
    assert s['samples'] == 3 and s['unmatched_ground_truth'] == 2
    assert s['position_error_mm']['mean'] == pytest.approx(1.0, abs=1e-6)
    assert 'only 3 of expected_samples=5' in out


def test_sample_count_problem_wording():
    from cdpr_fk.nodes.compare_node import sample_count_problem
    counts = {'fk_pose': 0, 'gt_pose': 7}
    assert 'no matched samples' in sample_count_problem(0, 0, counts)
    assert 'gt_pose 7' in sample_count_problem(0, 10, counts)
    assert sample_count_problem(10, 10, counts) is None
    assert sample_count_problem(3, 0, counts) is None
    assert 'only 3 of expected_samples=10' in sample_count_problem(3, 10, counts)

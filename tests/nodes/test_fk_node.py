"""fk_node at topic level: a real subprocess, a fresh ROS domain per test."""
import math
import random
import re

import numpy as np
import pytest
from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import PoseStamped, WrenchStamped
from sensor_msgs.msg import JointState

from harness import REPO_ROOT, ros_client, ros_environment, start_node, stop_node, wait_for

from cdpr_fk.kinetostatics import KinetostaticModel
from cdpr_fk.robot import load_robot, packaged_robot_path
from cdpr_fk.simulation import simulate_path, spiral_path
from cdpr_msgs_py import conversions as cv
from cdpr_msgs_py import qos

pytestmark = pytest.mark.ros

PARAMS = REPO_ROOT / 'cdpr_fk' / 'config' / 'fk_node.yaml'
NS_ARGS = ['--ros-args', '-r', '__ns:=/cdpr', '--params-file', str(PARAMS),
           '-p', 'diagnostics_period:=0.2']


@pytest.fixture(scope='module')
def truth():
    robot = load_robot(packaged_robot_path())
    model = KinetostaticModel(robot)
    path = simulate_path(model, spiral_path(model, n=25))
    assert path.valid.all()
    return robot, model, path


def positions_of(robot, lengths):
    return (np.asarray(lengths) - robot.length_offset) / robot.length_per_unit


def joint_state(names, positions, stamp_ns):
    msg = JointState()
    msg.name = list(names)
    msg.position = [float(v) for v in positions]
    cv.ns_to_stamp(stamp_ns, msg.header.stamp)
    return msg


class Client:
    """Test-side endpoints in namespace /cdpr."""

    def __init__(self, node, spin, ns='/cdpr'):
        self.node, self.spin = node, spin
        self.js_pub = node.create_publisher(JointState, ns + '/joint_states', qos.SENSOR_INPUT)
        self.w_pub = node.create_publisher(WrenchStamped, ns + '/gravity_wrench', qos.WRENCH_INPUT)
        self.poses, self.tensions, self.diags = [], [], []
        node.create_subscription(PoseStamped, ns + '/platform_pose', self.poses.append, qos.OUTPUT)
        node.create_subscription(JointState, ns + '/cable_tensions', self.tensions.append, qos.OUTPUT)
        node.create_subscription(DiagnosticArray, '/diagnostics', self.diags.append, qos.DIAGNOSTICS)

    def wait_matched(self, proc, timeout=15.0):
        ok = wait_for(lambda: (self.js_pub.get_subscription_count() >= 1
                               and self.w_pub.get_subscription_count() >= 1
                               and self.node.count_publishers('/cdpr/platform_pose') >= 1
                               and self.node.count_publishers('/cdpr/cable_tensions') >= 1
                               and len(self.diags) >= 1)
                      or proc.poll() is not None, timeout, self.spin)
        assert ok and proc.poll() is None, 'fk_node did not come up / match'
        # subscriptions of this client matched to the node's publishers
        assert wait_for(lambda: self.node.count_subscribers('/cdpr/platform_pose') >= 1, 5, self.spin)

    def send(self, msg, expect_pose: bool, timeout=5.0):
        """Publish; for a good message wait for its pose and tensions.

        Messages of one publisher arrive and are handled in order, so the
        first pose after a bad message must carry the next good stamp: a pose
        published for the bad message would show up there.
        """
        n = len(self.poses)
        if not expect_pose:
            self.js_pub.publish(msg)
            self.pending_bad = getattr(self, 'pending_bad', 0) + 1
            return None
        self.js_pub.publish(msg)
        assert wait_for(lambda: len(self.poses) > n and len(self.tensions) > n, timeout, self.spin), \
            'no pose for a good message'
        assert cv.stamp_to_ns(self.poses[n].header.stamp) == cv.stamp_to_ns(msg.header.stamp), \
            'a pose was published for a bad message'
        return self.poses[n], self.tensions[n]

    def latest_status(self):
        for arr in reversed(self.diags):
            for st in arr.status:
                if st.name == 'cdpr_fk: solver':
                    return {kv.key: kv.value for kv in st.values}
        return {}

    def wait_status(self, key, value, timeout=3.0):
        ok = wait_for(lambda: self.latest_status().get(key) == value, timeout, self.spin)
        assert ok, f'diagnostics {key!r}: {self.latest_status().get(key)!r} != {value!r}'


def _check_output(out, k, robot, path, stamp_ns):
    pose_msg, ten_msg = out
    assert pose_msg.header.frame_id == robot.base_frame
    assert cv.stamp_to_ns(pose_msg.header.stamp) == stamp_ns
    assert cv.stamp_to_ns(ten_msg.header.stamp) == stamp_ns
    s = cv.pose_stamped_to_array(pose_msg)
    assert np.abs(s[:3] - path.poses[k, :3]).max() < 1e-5, 'position error above 0.01 mm'
    R = cv.rpy_to_matrix(*s[3:])
    R_true = cv.rpy_to_matrix(*path.poses[k, 3:])
    assert np.abs(R - R_true).max() < 1e-5
    assert list(ten_msg.name) == list(robot.cable_names)
    np.testing.assert_allclose(ten_msg.effort, path.tensions[k], atol=1e-2)
    np.testing.assert_allclose(ten_msg.position, path.elongated_lengths[k], atol=1e-5)


def test_simulated_path_default_wrench_shuffled_names_namespace_params(truth):
    """Every message of a simulated spiral gives a pose within 0.01 mm of truth.

    No gravity_wrench is published (the robot's weight is used); every other
    message has its names shuffled and extra joints added; the node runs in
    /cdpr from the installed params file.
    """
    robot, model, path = truth
    rnd = random.Random(0)
    with ros_environment() as env, ros_client() as (node, spin):
        proc = start_node('fk_node', NS_ARGS, env=env)
        try:
            c = Client(node, spin)
            c.wait_matched(proc)
            c.wait_status('wrench source', 'robot weight (no gravity_wrench yet)')
            for k in range(len(path)):
                pos = positions_of(robot, path.undeformed_lengths[k])
                names, vals = list(robot.joint_names), list(pos)
                if k % 2:
                    names += ['gripper', 'camera_pan']
                    vals += [math.nan, 7.0]
                    order = list(range(len(names)))
                    rnd.shuffle(order)
                    names, vals = [names[i] for i in order], [vals[i] for i in order]
                stamp = 1_000_000_000 + k * 1_000_000
                out = c.send(joint_state(names, vals, stamp), expect_pose=True)
                _check_output(out, k, robot, path, stamp)
            assert len(c.poses) == len(path)
            c.wait_status('messages out', str(len(path)))
            st = c.latest_status()
            assert st['messages rejected'] == '0' and st['solver'] == 'ufknn'
            assert float(st['stability (min Hessian eigenvalue)']) > 0
            assert float(st['solve time p99 (ms)']) > 0
        finally:
            rc, out = stop_node(proc)
    assert rc == 0, out
    assert 'cdpr_fk ready' in out and 'Traceback' not in out


def test_published_wrench_is_used(truth):
    """fixed_tension protocol: the wrench differs from the weight; it comes on gravity_wrench."""
    robot, model, _ = truth
    wp = spiral_path(model, n=6)
    path = simulate_path(model, wp, protocol='fixed_tension')
    with ros_environment() as env, ros_client() as (node, spin):
        proc = start_node('fk_node', NS_ARGS + ['-p', 'solver:=newton'], env=env)
        try:
            c = Client(node, spin)
            c.wait_matched(proc)
            for k in range(len(path)):
                stamp = 2_000_000_000 + k * 1_000_000
                w = cv.array_to_wrench_stamped(path.wrenches[k], cv.ns_to_stamp(stamp), robot.base_frame)
                c.w_pub.publish(w)
                c.wait_status('wrenches in', str(k + 1))
                out = c.send(joint_state(robot.joint_names,
                                         positions_of(robot, path.undeformed_lengths[k]), stamp), True)
                _check_output(out, k, robot, path, stamp)
            assert c.latest_status()['wrench source'] == 'gravity_wrench topic'
        finally:
            rc, out = stop_node(proc)
    assert rc == 0, out


def test_bad_inputs_rejected_counted_and_next_good_message_solved(truth):
    robot, model, path = truth
    names = list(robot.joint_names)
    good = [positions_of(robot, path.undeformed_lengths[k]) for k in range(len(path))]
    stamp = iter(range(3_000_000_000, 4_000_000_000, 1_000_000))

    def bad_js(kind, k):
        p = list(good[k])
        if kind == 'missing_cable':
            return joint_state(names[1:], p[1:], next(stamp))
        if kind == 'non_finite_position':
            p[2] = math.nan if k % 2 else math.inf
            return joint_state(names, p, next(stamp))
        if kind == 'non_positive_length':
            p[1] = -robot.length_offset[1] / robot.length_per_unit[1] - 0.5 * np.sign(robot.length_per_unit[1])
            return joint_state(names, p, next(stamp))
        if kind == 'length_mismatch':
            return joint_state(names, p[:-1], next(stamp))
        if kind == 'empty':
            return joint_state([], [], next(stamp))
        if kind == 'duplicate_joint':
            return joint_state(names + [names[0]], p + [p[0]], next(stamp))
        raise AssertionError(kind)

    kinds = ['missing_cable', 'non_finite_position', 'non_positive_length', 'length_mismatch',
             'empty', 'duplicate_joint']
    with ros_environment() as env, ros_client() as (node, spin):
        proc = start_node('fk_node', NS_ARGS, env=env)
        try:
            c = Client(node, spin)
            c.wait_matched(proc)
            k = 0
            c.send(joint_state(names, good[k], next(stamp)), True)
            for i, kind in enumerate(kinds):
                k += 1
                c.send(bad_js(kind, k), expect_pose=False)
                s = next(stamp)
                out = c.send(joint_state(names, good[k], s), expect_pose=True)
                _check_output(out, k, robot, path, s)
                c.wait_status(f'rejected {kind}', '1')
            # a NaN wrench is rejected and the weight is still used
            w = WrenchStamped()
            w.wrench.force.z = math.nan
            c.w_pub.publish(w)
            c.wait_status('rejected non_finite_wrench', '1')
            k += 1
            s = next(stamp)
            _check_output(c.send(joint_state(names, good[k], s), True), k, robot, path, s)
            # lengths for which no taut equilibrium exists: no pose, warm start kept
            k += 1
            c.send(joint_state(names, positions_of(robot, path.undeformed_lengths[k] * 3.0),
                               next(stamp)), expect_pose=False)
            s = next(stamp)
            _check_output(c.send(joint_state(names, good[k], s), True), k, robot, path, s)
            # a stamp going backwards is accepted
            k += 1
            _check_output(c.send(joint_state(names, good[k], 5), True), k, robot, path, 5)
            c.wait_status('stamp went backwards', '1')
            st = c.latest_status()
            spin()
            assert len(c.poses) == len(kinds) + 4, 'poses only for the good messages'
            assert st['messages rejected'] == str(len(kinds) + 1)
            assert int(st['solves failed']) >= 1
            assert st['last error']
        finally:
            rc, out = stop_node(proc)
    assert rc == 0, out
    assert 'Traceback' not in out
    assert 'rejected input' in out


def test_sigint_exits_zero_and_bad_robot_file_exits_nonzero(tmp_path):
    with ros_environment() as env:
        proc = start_node('fk_node', ['--ros-args', '-p', 'solver:=newton',
                                      '-p', 'diagnostics_period:=0.1'], env=env)
        with ros_client() as (node, spin):
            diags = []
            node.create_subscription(DiagnosticArray, '/diagnostics', diags.append, qos.DIAGNOSTICS)
            # a diagnostics message means set-up is over and the node spins
            assert wait_for(lambda: diags or proc.poll() is not None, 15, spin)
            assert node.count_publishers('/platform_pose') == 1
        rc, out = stop_node(proc)
        assert rc == 0, out
        assert re.search(r'\[INFO\].*cdpr_fk ready', out), out
        assert 'Traceback' not in out

        bad = tmp_path / 'robot.yaml'
        bad.write_text('robot:\n  name: x\n  base_frame: b\n  platform_frame: p\n')
        proc = start_node('fk_node', ['--ros-args', '-p', f'robot_description:={bad}'], env=env)
        out, _ = proc.communicate(timeout=15)
        rc = proc.returncode
        assert rc != 0
        lines = [ln for ln in out.splitlines() if ln.strip()]
        assert len(lines) == 1, out
        assert str(bad) in lines[0] and 'Traceback' not in out


@pytest.mark.parametrize('executor', ['lean', 'rclpy'])
def test_both_spin_loops_serve_poses_parameter_services_and_diagnostics(truth, executor):
    """The lean loop takes joint_states itself; the node must still answer
    parameter requests (``ros2 param get``), publish diagnostics from its timer,
    take wrenches and exit 0 on SIGINT, exactly as under ``rclpy.spin``."""
    from rcl_interfaces.srv import GetParameters

    robot, model, path = truth
    names = list(robot.joint_names)
    with ros_environment() as env, ros_client() as (node, spin):
        proc = start_node('fk_node', NS_ARGS + ['-p', f'executor:={executor}'], env=env)
        try:
            c = Client(node, spin)
            c.wait_matched(proc)
            client = node.create_client(GetParameters, '/cdpr/cdpr_fk/get_parameters')
            assert wait_for(lambda: client.service_is_ready(), 10, spin)
            future = client.call_async(GetParameters.Request(names=['executor', 'solver']))
            assert wait_for(future.done, 10, spin)
            values = [v.string_value for v in future.result().values]
            assert values == [executor, 'ufknn']
            for k in range(5):
                s = 5_000_000_000 + k * 1_000_000
                _check_output(c.send(joint_state(names, positions_of(robot, path.undeformed_lengths[k]), s),
                                     True), k, robot, path, s)
            w = WrenchStamped()
            w.wrench.force.z = math.inf
            c.w_pub.publish(w)
            c.wait_status('rejected non_finite_wrench', '1')
            n_diag = len(c.diags)
            assert wait_for(lambda: len(c.diags) >= n_diag + 2, 3, spin), 'diagnostics timer stopped'
        finally:
            rc, out = stop_node(proc)
    assert rc == 0, out
    assert 'Traceback' not in out


def test_unknown_executor_is_one_error_line():
    with ros_environment() as env:
        proc = start_node('fk_node', ['--ros-args', '-p', 'executor:=events'], env=env)
        out, _ = proc.communicate(timeout=30)
    lines = [ln for ln in out.splitlines() if ln.strip()]
    assert proc.returncode != 0 and len(lines) == 1, out
    assert 'parameter executor' in lines[0] and 'lean' in lines[0]


def test_pulley_robot_round_trip_over_topics():
    """Swivel-pulley robot: poses within 0.01 mm and elongated full lengths over the topics."""
    robot = load_robot(packaged_robot_path('craft_like_4c_pulley'))
    model = KinetostaticModel(robot)
    path = simulate_path(model, spiral_path(model, n=12))
    assert path.valid.all() and robot.has_pulleys
    with ros_environment() as env, ros_client() as (node, spin):
        proc = start_node('fk_node', NS_ARGS + ['-p', f'robot_description:={robot.source}'],
                          env=env)
        try:
            c = Client(node, spin)
            c.wait_matched(proc)
            for k in range(len(path)):
                stamp = 3_000_000_000 + k * 1_000_000
                out = c.send(joint_state(robot.joint_names,
                                         positions_of(robot, path.undeformed_lengths[k]), stamp),
                             True)
                _check_output(out, k, robot, path, stamp)
            c.wait_status('messages out', str(len(path)))
            assert c.latest_status()['messages rejected'] == '0'
        finally:
            rc, out = stop_node(proc)
    assert rc == 0, out
    assert 'Traceback' not in out

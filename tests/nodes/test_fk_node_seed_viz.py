"""
fk_node's ~/reset, initialpose, cable_markers and TF over real topics and services.

For one set of cable lengths the packaged 4-cable robot has several taut
equilibria: the stable one a cold start finds (z = 1.199 m) and, among
others, an unstable one with the platform turned half a turn and lifted
(z = 2.354 m, yaw = pi, tensions 160-200 N; smallest energy-Hessian
eigenvalue -127). Both were found by Newton from random starts
(cdpr_fk.solvers.newton_solve). An initialpose chooses the branch the node
solves from; one that leads to the unstable equilibrium is refused (status
``unstable``, never published) and the node falls back to a cold start.
"""
import math
from pathlib import Path
import sys

from geometry_msgs.msg import PoseWithCovarianceStamped
import numpy as np
import pytest
from std_srvs.srv import Trigger
from visualization_msgs.msg import Marker, MarkerArray

from harness import ros_client, ros_environment, start_node, stop_node, wait_for

sys.path.insert(0, str(Path(__file__).resolve().parent))   # importlib mode: the sibling module
from test_fk_node import Client, joint_state, NS_ARGS  # noqa: E402

from cdpr_fk import solvers
from cdpr_fk.kinetostatics import KinetostaticModel
from cdpr_fk.robot import load_robot, packaged_robot_path
from cdpr_msgs_py import conversions as cv

pytestmark = pytest.mark.ros

POSE = np.array([0.3, -0.2, 1.2, 0.0, 0.0, 0.0])
STABLE_Z = 1.1987
TWISTED_Z = 2.3535
TWISTED_GUESS = [0.27, -0.17, 2.3, 0.0, 0.0, math.pi]


@pytest.fixture(scope='module')
def lengths():
    robot = load_robot(packaged_robot_path())
    model = KinetostaticModel(robot)
    la = model.undeformed_lengths(POSE, solvers.initial_tensions(model, POSE))
    return robot, model, (la - robot.length_offset) / robot.length_per_unit


def _initial_pose_msg(pose, frame_id='cdpr_base'):
    msg = PoseWithCovarianceStamped()
    msg.header.frame_id = frame_id
    p = msg.pose.pose.position
    p.x, p.y, p.z = (float(v) for v in pose[:3])
    o = msg.pose.pose.orientation
    o.x, o.y, o.z, o.w = cv.rpy_to_quaternion(*pose[3:])
    return msg


def _branch(pose_msg):
    """(z, |yaw| near pi) of a published pose: which equilibrium it is on."""
    s = cv.pose_stamped_to_array(pose_msg)
    return s[2], abs(abs(s[5]) - math.pi) < 0.1


@pytest.mark.parametrize('executor', ['lean', 'rclpy'])
def test_reset_and_initialpose_choose_the_equilibrium_branch(lengths, executor):
    robot, model, positions = lengths
    names = list(robot.joint_names)
    stamps = iter(range(7_000_000_000, 8_000_000_000, 1_000_000))
    with ros_environment() as env, ros_client() as (node, spin):
        proc = start_node('fk_node', NS_ARGS + ['-p', f'executor:={executor}'], env=env)
        try:
            c = Client(node, spin)
            c.wait_matched(proc)
            init_pub = node.create_publisher(PoseWithCovarianceStamped, '/cdpr/initialpose', 10)
            reset = node.create_client(Trigger, '/cdpr/cdpr_fk/reset')
            assert wait_for(lambda: reset.service_is_ready()
                            and init_pub.get_subscription_count() >= 1, 10, spin)

            def solve():
                return _branch(c.send(joint_state(names, positions, next(stamps)), True)[0])

            z, twisted = solve()
            assert z == pytest.approx(STABLE_Z, abs=1e-3) and not twisted
            c.wait_status('cold starts', '1')

            # initialpose near the twisted branch: it converges to the unstable
            # equilibrium, which is refused; a cold start publishes the stable one
            init_pub.publish(_initial_pose_msg(TWISTED_GUESS))
            c.wait_status('pending seed', 'initialpose')
            for _ in range(2):
                z, twisted = solve()
                assert not twisted and z == pytest.approx(STABLE_Z, abs=1e-3), (
                    f'z = {z}; nodes in this domain: {node.get_node_names_and_namespaces()}; '
                    'the node said: ' + stop_node(proc)[1])
            c.wait_status('cold starts', '2')
            assert c.latest_status()['failed unstable'] == '1'
            assert c.latest_status()['initial poses used'] == '0'

            # initialpose near the stable branch: solved from it, no cold start
            init_pub.publish(_initial_pose_msg(POSE + [0.01, -0.01, -0.02, 0.0, 0.0, 0.02]))
            c.wait_status('pending seed', 'initialpose')
            z, twisted = solve()
            assert not twisted and z == pytest.approx(STABLE_Z, abs=1e-3)
            c.wait_status('initial poses used', '1')
            assert c.latest_status()['cold starts'] == '2', 'solved from initialpose, not cold'

            # an initialpose in another frame is rejected: the warm start is kept
            init_pub.publish(_initial_pose_msg(TWISTED_GUESS, frame_id='map'))
            c.wait_status('rejected bad_initialpose', '1')
            z, twisted = solve()
            assert not twisted and c.latest_status()['pending seed'] == 'none'

            # ~/reset: the next message is solved by a cold start -> the stable branch
            future = reset.call_async(Trigger.Request())
            assert wait_for(future.done, 10, spin)
            assert future.result().success and 'cold start' in future.result().message
            c.wait_status('pending seed', 'cold start')
            z, twisted = solve()
            assert z == pytest.approx(STABLE_Z, abs=1e-3) and not twisted
            c.wait_status('cold starts', '3')
            assert c.latest_status()['resets'] == '1'
            assert c.latest_status()['pending seed'] == 'none'
        finally:
            rc, out = stop_node(proc)
    assert rc == 0, out
    assert 'Traceback' not in out
    assert '~/reset' in out and 'initialpose' in out


def test_cable_markers_from_a_timer_and_tf_unavailable_logged_once(lengths):
    """Markers come at markers_rate with the latest pose (not per message); the
    LINE_LIST joins each exit point to the anchor point of the published pose;
    without tf2_msgs (PyPI) the node says once that it publishes no TF."""
    robot, model, positions = lengths
    names = list(robot.joint_names)
    with ros_environment() as env, ros_client() as (node, spin):
        proc = start_node('fk_node', NS_ARGS + ['-p', 'markers_rate:=10'], env=env)
        try:
            c = Client(node, spin)
            c.wait_matched(proc)
            got = []
            node.create_subscription(MarkerArray, '/cdpr/cable_markers', got.append, 10)
            assert wait_for(lambda: node.count_publishers('/cdpr/cable_markers') == 1, 5, spin)
            wait_for(lambda: False, 0.5, spin)
            assert got == [], 'no markers before the first pose'
            last = None
            for k in range(40):       # 40 poses in well under a second
                last = c.send(joint_state(names, positions * (1 + 1e-5 * k), 9_000_000_000 + k),
                              True)[0]
            last_ns = cv.stamp_to_ns(last.header.stamp)
            assert wait_for(lambda: got and cv.stamp_to_ns(got[-1].markers[0].header.stamp)
                            == last_ns, 3, spin)
            n0 = len(got)
            wait_for(lambda: False, 1.0, spin)
            rate = len(got) - n0
            assert 4 <= rate <= 16, f'{rate} MarkerArrays in 1 s at markers_rate 10'
            cables = got[-1].markers[0]
            assert cables.ns == 'cables' and cables.type == Marker.LINE_LIST
            assert cables.header.frame_id == robot.base_frame
            pts = np.array([[p.x, p.y, p.z] for p in cables.points])
            pose = cv.pose_stamped_to_array(last)
            _, rb, _, _ = model.cable_geometry(pose)
            np.testing.assert_allclose(pts[0::2], robot.exit_points, atol=1e-12)
            np.testing.assert_allclose(pts[1::2], pose[:3] + rb, atol=1e-9)
            assert len(cables.colors) == len(pts)
            box = [m for m in got[-1].markers if m.ns == 'platform'][0]
            assert box.type == Marker.CUBE and box.header.frame_id == robot.base_frame
        finally:
            rc, out = stop_node(proc)
    assert rc == 0, out
    assert out.count('tf2_msgs cannot be imported') == 1, out


def test_markers_rate_zero_creates_no_publisher_and_bad_rate_is_one_error():
    with ros_environment() as env, ros_client() as (node, spin):
        proc = start_node('fk_node', NS_ARGS + ['-p', 'markers_rate:=0',
                                                '-p', 'publish_tf:=false'], env=env)
        try:
            c = Client(node, spin)
            c.wait_matched(proc)
            wait_for(lambda: False, 0.5, spin)
            assert node.count_publishers('/cdpr/cable_markers') == 0
        finally:
            rc, out = stop_node(proc)
        assert rc == 0, out
        assert 'tf2_msgs' not in out, 'publish_tf:=false: nothing to say about TF'
        proc = start_node('fk_node', ['--ros-args', '-p', 'markers_rate:=-5'], env=env)
        out, _ = proc.communicate(timeout=60)
    # one error line and no traceback (info lines of the configuration read so far may precede it)
    lines = [ln for ln in out.splitlines() if 'ERROR' in ln or 'Traceback' in ln]
    assert proc.returncode != 0 and len(lines) == 1, out
    assert 'markers_rate' in lines[0]


"""
fk_node as a managed node, over its real lifecycle services and transition_event topic.

unconfigured -> inactive -> active -> inactive -> active -> finalized, with
poses only while active (inactive: inputs counted, not solved), and a
configure that fails on a bad robot file: one error line, still unconfigured,
configurable once the file is fixed.
"""
from pathlib import Path
import sys

from lifecycle_msgs.msg import TransitionEvent
from lifecycle_msgs.srv import ChangeState, GetAvailableTransitions, GetState
import numpy as np
import pytest
from rclpy.qos import QoSProfile

from harness import ros_client, ros_environment, start_node, stop_node, wait_for

from cdpr_fk import solvers
from cdpr_fk.kinetostatics import KinetostaticModel
from cdpr_fk.robot import load_robot, packaged_robot_path

sys.path.insert(0, str(Path(__file__).resolve().parent))   # importlib mode: the sibling module
from test_fk_node import Client, joint_state, NS_ARGS  # noqa: E402

pytestmark = pytest.mark.ros
NODE = '/cdpr/cdpr_fk'


class Lifecycle:
    """Clients of fk_node's lifecycle services."""

    def __init__(self, node, spin):
        self.node, self.spin = node, spin
        self.change = node.create_client(ChangeState, NODE + '/change_state')
        self.get = node.create_client(GetState, NODE + '/get_state')
        self.available = node.create_client(GetAvailableTransitions,
                                            NODE + '/get_available_transitions')
        self.events = []
        node.create_subscription(TransitionEvent, NODE + '/transition_event',
                                 self.events.append, QoSProfile(depth=50))
        assert wait_for(lambda: all(c.service_is_ready()
                                    for c in (self.change, self.get, self.available)), 15, spin)

    def call(self, client, request):
        future = client.call_async(request)
        assert wait_for(future.done, 30, self.spin), 'no reply'
        return future.result()

    def state(self) -> str:
        return self.call(self.get, GetState.Request()).current_state.label

    def transition(self, label: str) -> bool:
        request = ChangeState.Request()
        request.transition.label = label
        return self.call(self.change, request).success


def _positions():
    robot = load_robot(packaged_robot_path())
    model = KinetostaticModel(robot)
    pose = np.array([0.3, -0.2, 1.2, 0.0, 0.0, 0.0])
    la = model.undeformed_lengths(pose, solvers.initial_tensions(model, pose))
    return robot, robot.positions_from_undeformed_lengths(la)


def test_unconfigured_inactive_active_inactive_active_finalized_poses_only_while_active():
    robot, positions = _positions()
    names = list(robot.joint_names)
    stamps = iter(range(1_000_000_000, 2_000_000_000, 1_000_000))
    with ros_environment() as env, ros_client() as (node, spin):
        proc = start_node('fk_node', NS_ARGS + ['-p', 'autostart:=false',
                                                '-p', 'solver:=newton'], env=env)
        try:
            life = Lifecycle(node, spin)
            assert life.state() == 'unconfigured'
            labels = [t.transition.label for t in
                      life.call(life.available, GetAvailableTransitions.Request())
                      .available_transitions]
            assert 'configure' in labels and 'activate' not in labels
            c = Client(node, spin)
            wait_for(lambda: False, 0.3, spin)
            assert c.js_pub.get_subscription_count() == 0, 'unconfigured: no subscription'

            assert life.transition('configure') and life.state() == 'inactive'
            c.wait_matched(proc)
            c.wait_status('lifecycle state', 'inactive')

            def inactive_message(n_inactive):
                c.send(joint_state(names, positions, next(stamps)), expect_pose=False)
                c.wait_status('messages while inactive', str(n_inactive))
                assert c.latest_status()['messages out'] == str(len(c.poses))

            inactive_message(1)
            assert c.poses == []
            assert life.transition('activate') and life.state() == 'active'
            for _ in range(2):
                c.send(joint_state(names, positions, next(stamps)), expect_pose=True)
            assert life.transition('deactivate') and life.state() == 'inactive'
            n = len(c.poses)
            inactive_message(2)
            assert len(c.poses) == n == 2
            assert life.transition('activate') and life.state() == 'active'
            c.send(joint_state(names, positions, next(stamps)), expect_pose=True)
            c.wait_status('messages out', '3')
            assert life.transition('shutdown')
            # finalized: the process ends by itself, exit code 0
            assert wait_for(lambda: proc.poll() is not None, 10, spin)
        finally:
            rc, out = stop_node(proc)
        spin()
        goals = [e.goal_state.label for e in life.events]
    assert rc == 0, out
    primary = [g for g in goals if g in ('unconfigured', 'inactive', 'active', 'finalized')]
    assert primary == ['inactive', 'active', 'inactive', 'active', 'finalized'], goals
    assert len(c.poses) == 3 and 'Traceback' not in out
    assert out.count('cdpr_fk ready') == 2 and 'cdpr_fk finalized' in out


@pytest.mark.parametrize('executor', ['lean', 'rclpy'])
def test_configure_error_stays_unconfigured_with_one_error_line(tmp_path, executor):
    robot_file = tmp_path / 'robot.yaml'
    robot_file.write_text('robot:\n  name: x\n')
    with ros_environment() as env, ros_client() as (node, spin):
        proc = start_node('fk_node', ['--ros-args', '-r', '__ns:=/cdpr', '-p', 'autostart:=false',
                                      '-p', 'solver:=newton', '-p', f'executor:={executor}',
                                      '-p', f'robot_description:={robot_file}'], env=env)
        try:
            life = Lifecycle(node, spin)
            assert not life.transition('configure')
            assert life.state() == 'unconfigured'
            robot_file.write_text(packaged_robot_path().read_text())   # fixed on disk
            assert life.transition('configure') and life.state() == 'inactive'
            assert life.transition('cleanup') and life.state() == 'unconfigured'
            assert life.transition('shutdown')
            assert wait_for(lambda: proc.poll() is not None, 10, spin)
        finally:
            rc, out = stop_node(proc)
    assert rc == 0, out
    errors = [ln for ln in out.splitlines() if 'ERROR' in ln]
    assert len(errors) == 1 and str(robot_file) in errors[0], out
    assert 'Traceback' not in out and 'robot forgotten' in out

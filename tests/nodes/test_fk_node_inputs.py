"""fk_node at topic level: imu and measured_tensions reach the processor through the lean loop."""
from pathlib import Path
import sys

import numpy as np
import pytest
import yaml
from sensor_msgs.msg import Imu, JointState

from harness import ros_client, ros_environment, start_node, stop_node, wait_for

from cdpr_fk.robot import packaged_robot_path
from cdpr_msgs_py import conversions as cv
from cdpr_msgs_py import motion, qos

sys.path.insert(0, str(Path(__file__).resolve().parent))   # importlib mode: the sibling module
from test_fk_node import Client, joint_state, NS_ARGS  # noqa: E402

pytestmark = pytest.mark.ros


def test_imu_and_load_cells_reach_the_node_and_are_counted(tmp_path):
    data = yaml.safe_load(packaged_robot_path().read_text())
    data['imu'] = {'frame_id': 'imu_link', 'position': [0.0, 0.0, 0.0],
                   'orientation': [0.0, 0.0, 0.0]}
    robot_file = tmp_path / 'robot_with_imu.yaml'
    robot_file.write_text(yaml.safe_dump(data))
    names = [c['name'] for c in data['cables']]
    joints = [c['joint'] for c in data['cables']]
    with ros_environment() as env, ros_client() as (node, spin):
        proc = start_node('fk_node', NS_ARGS + ['-p', f'robot_description:={robot_file}',
                                                '-p', 'executor:=lean'], env=env)
        try:
            c = Client(node, spin)
            imu_pub = node.create_publisher(Imu, '/cdpr/imu', qos.SENSOR_INPUT)
            ten_pub = node.create_publisher(JointState, '/cdpr/measured_tensions',
                                            qos.SENSOR_INPUT)
            c.wait_matched(proc)
            assert wait_for(lambda: imu_pub.get_subscription_count() >= 1
                            and ten_pub.get_subscription_count() >= 1, 10, spin)
            stamp = 2_000_000_000
            msg = motion.make_imu_message('imu_link', angular_velocity_variance=1e-6)
            motion.fill_imu_message(msg, (0.0, 0.0, 9.81), (0.0, 0.0, 0.0), cv.ns_to_stamp(stamp))
            imu_pub.publish(msg)
            msg.header.frame_id = 'somewhere_else'
            imu_pub.publish(msg)
            ten = JointState(name=names, effort=[20.0] * len(names))
            cv.ns_to_stamp(stamp, ten.header.stamp)
            ten_pub.publish(ten)
            c.wait_status('measured_tensions received', '1')
            c.wait_status('imu rejected wrong_frame', '1')
            st = c.latest_status()
            assert st['imu received'] == '2' and st['imu state'] == 'active'
            assert st['dynamics model'] == 'static'
            la = np.full(len(names), 2.6)
            pos = (la - np.array([cb.get('length_offset', 0.0) for cb in data['cables']])) \
                / np.array([cb.get('length_per_unit', 1.0) for cb in data['cables']])
            c.send(joint_state(joints, pos, stamp + 1_000_000), expect_pose=True)
            c.wait_status('imu used', '1')
            assert c.latest_status()['measured_tensions used'] == '1'
        finally:
            rc, out = stop_node(proc)
    assert rc == 0, out
    assert 'rejected imu' in out and 'Traceback' not in out

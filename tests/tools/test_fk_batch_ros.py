"""
cdpr_fk_batch against the real nodes: replay_node -> fk_node -> compare_node on one recording.

What fk_node publishes through DDS (poses, tensions, covariances) must equal,
as floats, what the batch writes for the same bag; and compare_node's
summary.json must equal the batch's ``--report-dir`` summary (the same
scores of the same pairs).
"""
import json
import os

import pytest
from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import PoseStamped, PoseWithCovarianceStamped
from sensor_msgs.msg import JointState

from harness import REPO_ROOT, ros_client, ros_environment, start_node, stop_node, wait_for

from cdpr_fk.tools import fk_batch
from cdpr_msgs_py import qos

pytestmark = pytest.mark.ros

BAG = REPO_ROOT / 'recordings' / 'craft_like_4c_spiral.mcap'
ROBOT = REPO_ROOT / 'cdpr_fk' / 'cdpr_fk' / 'robots' / 'craft_like_4c.yaml'
#: A namespace of this test's own: every topic of the pipeline is remapped under it, so
#: endpoints that other processes left in the same ROS domain (a leaked node of another
#: run) are neither counted nor fed.
NS = f'/batch_test_{os.getpid()}'
OUTPUTS = {'platform_pose': PoseStamped, 'cable_tensions': JointState,
           'platform_pose_with_covariance': PoseWithCovarianceStamped}
GLOBAL = ('/laser_tracker/pose', '/load_cells/tensions', '/laser_tracker/twist', '/diagnostics')
#: summary.json entries that count messages of the transport, not scores
TRANSPORT = ('messages_received',)


def _remaps(*topics):
    return [a for t in topics for a in ('-r', f'{t}:={NS}{t}')]


def _active(diagnostics) -> bool:
    return any(kv.key == 'lifecycle state' and kv.value == 'active'
               for msg in diagnostics for st in msg.status for kv in st.values)


def _pipeline(report_dir):
    """Replay BAG through fk_node and compare_node; fk_node's output messages by name."""
    received = {t: [] for t in OUTPUTS}
    diagnostics = []
    with ros_environment() as env, ros_client('batch_test') as (node, spin):
        env = dict(env, OPENBLAS_NUM_THREADS='1', OMP_NUM_THREADS='1')
        for name, cls in OUTPUTS.items():
            node.create_subscription(cls, f'{NS}/{name}', received[name].append, qos.OUTPUT)
        node.create_subscription(DiagnosticArray, f'{NS}/diagnostics', diagnostics.append,
                                 qos.DIAGNOSTICS)
        fk = start_node('fk_node', ['--ros-args', '-r', f'__ns:={NS}',
                                    '-p', f'robot_description:={ROBOT}',
                                    *_remaps('/diagnostics')], env=env)
        cmp_ = start_node('compare_node', [
            '--ros-args', '-r', f'__ns:={NS}', '-p', f'report_dir:={report_dir}',
            '-p', f'robot_description:={ROBOT}', '-p', 'expected_samples:=50',
            '-p', 'idle_timeout:=30.0', *_remaps(*GLOBAL)], env=env)
        procs = [fk, cmp_]
        try:
            # fk_node active (its status says so) and computing covariances (somebody
            # subscribes), compare_node subscribed: then the replay may start
            assert wait_for(lambda: _active(diagnostics)
                            and all(node.count_publishers(f'{NS}/{t}') for t in OUTPUTS)
                            and node.count_subscribers(f'{NS}/laser_tracker/pose')
                            and node.count_subscribers(f'{NS}/load_cells/tensions'),
                            60.0, spin)
            procs.append(start_node('replay_node', [
                '--ros-args', '-p', f'bag:={BAG}', '-p', 'rate:=2.0',
                '-p', 'wait_for_subscribers:=20.0',
                # matched (publisher side) to compare_node too, not only seen in the graph
                '-p', 'wait_for_topics:=[/cdpr/joint_states, /laser_tracker/pose, '
                '/load_cells/tensions]',
                '-r', f'/cdpr/joint_states:={NS}/joint_states',
                '-r', f'/cdpr/gravity_wrench:={NS}/gravity_wrench', *_remaps(*GLOBAL[:2])],
                env=env))
            assert wait_for(lambda: cmp_.poll() is not None, 90.0, spin)
            wait_for(lambda: len(received['platform_pose_with_covariance']) >= 50, 2.0, spin)
        finally:
            results = [stop_node(p, timeout=30) for p in reversed(procs)]
    for code, out in results:
        assert code == 0 and 'Traceback' not in out, out
    return {f'/cdpr/{name}': messages for name, messages in received.items()}


def test_batch_equals_fk_node_and_compare_node(tmp_path):
    # Seen to fail (summary key 'covariance': null in the batch's report) with the
    # report's sink not handing the covariances to compare_node's handler.
    received = _pipeline(tmp_path / 'node_report')
    out = tmp_path / 'batch'
    assert fk_batch.main(['--robot', str(ROBOT), '--bag', str(BAG), '--out', str(out),
                          '--no-progress', '--report-dir', str(tmp_path / 'batch_report')]) == 0
    from rosbags.rosbag2 import Reader
    written = {f'/cdpr/{t}': {} for t in OUTPUTS}
    with Reader(out) as r:
        from rosbags.typesys import get_typestore, Stores
        store = get_typestore(Stores.ROS2_JAZZY)
        for conn, _, data in r.messages():
            if conn.topic in written:
                msg = store.deserialize_cdr(data, conn.msgtype)
                stamp = (msg.header.stamp.sec, msg.header.stamp.nanosec)
                written[conn.topic][stamp] = msg
    for topic, messages in received.items():
        assert len(messages) == 50 or topic.endswith('covariance') and messages, topic
        for m in messages:
            w = written[topic][(m.header.stamp.sec, m.header.stamp.nanosec)]
            if topic.endswith('pose'):
                assert (m.pose.position.x, m.pose.position.y, m.pose.position.z,
                        m.pose.orientation.x, m.pose.orientation.y, m.pose.orientation.z,
                        m.pose.orientation.w) == (
                    w.pose.position.x, w.pose.position.y, w.pose.position.z,
                    w.pose.orientation.x, w.pose.orientation.y, w.pose.orientation.z,
                    w.pose.orientation.w)
            elif topic.endswith('tensions'):
                assert list(m.name) == list(w.name)
                assert list(m.effort) == list(w.effort)
                assert list(m.position) == list(w.position)
            else:
                assert list(m.pose.covariance) == list(w.pose.covariance)
    node_summary = json.loads((tmp_path / 'node_report' / 'summary.json').read_text())
    batch_summary = json.loads((tmp_path / 'batch_report' / 'summary.json').read_text())
    assert node_summary['samples'] == batch_summary['samples'] == 50
    covariances = len(received['/cdpr/platform_pose_with_covariance'])
    for key in sorted(set(node_summary) | set(batch_summary)):
        if key in TRANSPORT or key == 'covariance' and covariances < 50:
            continue
        assert node_summary.get(key) == batch_summary.get(key), key
    names = {p.name for p in (tmp_path / 'node_report').iterdir()}
    assert names == {p.name for p in (tmp_path / 'batch_report').iterdir()}
    assert ((tmp_path / 'node_report' / 'samples.csv').read_text()
            == (tmp_path / 'batch_report' / 'samples.csv').read_text())

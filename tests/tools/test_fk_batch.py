"""
cdpr_fk_batch in process: fk_node's processor over a bag, read back by rosbags (not ours).

The reference is fk_node's processor fed as the node feeds it: rclpy messages
from ``rclpy.serialization.deserialize_message``, in log-time order. The
batch must give the same poses, tensions and covariances, equal as floats,
on every bundled recording and on every bag form; ``--topic``, ``-p`` and
``--params-file`` must reach the processor; bad input is one line, exit 2
and no output directory. (The comparison with the real fk_node and
compare_node through DDS: ``tests/tools/test_fk_batch_ros.py``.)
"""
import sys
import types
from pathlib import Path

import numpy as np
import pytest
import yaml
from geometry_msgs.msg import WrenchStamped
from rclpy.serialization import deserialize_message
from rosbags.rosbag2 import CompressionMode, Reader
from rosbags.typesys import get_typestore, Stores
from sensor_msgs.msg import Imu, JointState

from harness import REPO_ROOT, write_rosbags_bag

from cdpr_fk.nodes.fk_config import config_from_arguments
from cdpr_fk.nodes.fk_processor import FkProcessor
from cdpr_fk.robot import load_robot
from cdpr_fk.tools import fk_batch
from cdpr_msgs_py import bags

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / 'cdpr_msgs_py'))
import test_bags  # noqa: E402  (its bag writers: rosbags forms, mcap library files)

STORE = get_typestore(Stores.ROS2_JAZZY)
RECORDINGS = sorted((REPO_ROOT / 'recordings').glob('*.mcap'))
SPIRAL = REPO_ROOT / 'recordings' / 'craft_like_4c_spiral.mcap'
OUT = {'pose': '/cdpr/platform_pose', 'tensions': '/cdpr/cable_tensions',
       'covariance': '/cdpr/platform_pose_with_covariance', 'odometry': '/cdpr/platform_odometry'}
INPUTS = {'/cdpr/joint_states': JointState, '/cdpr/gravity_wrench': WrenchStamped,
          '/cdpr/imu': Imu}


def robot_file(recording: Path) -> Path:
    side = yaml.safe_load(recording.with_suffix('.yaml').read_text())
    return REPO_ROOT / side['robot_file']


def reference(bag, robot_path, config=None, topics=INPUTS):
    """What fk_node's processor publishes for the bag: rows (log time, pose 7, effort, ...)."""
    processor = FkProcessor(load_robot(robot_path), config)
    handle = {JointState: processor.handle_joint_state, WrenchStamped: processor.handle_wrench,
              Imu: processor.handle_imu}
    rows = []
    with bags.open_bag(bag) as b:
        for m in b.messages(list(topics)):
            cls = topics[m.topic]
            out = handle[cls](deserialize_message(m.data, cls))
            if cls is JointState and out is not None:
                pose, ten = out[0].pose, out[1]
                stamp = out[0].header.stamp
                rows.append((m.log_time, stamp.sec, stamp.nanosec, (pose.position.x, pose.position.y, pose.position.z,
                                          pose.orientation.x, pose.orientation.y,
                                          pose.orientation.z, pose.orientation.w),
                             tuple(ten.effort), tuple(ten.position),
                             tuple(processor.pose_cov_msg.pose.covariance)
                             if processor.covariance_ok else None))
    return rows, processor


def read_output(out):
    """{topic: [(log time, rosbags message)]} of the output bag, by rosbags' Reader."""
    got = {}
    with Reader(out) as r:
        for conn, t, data in r.messages():
            got.setdefault(conn.topic, []).append((t, STORE.deserialize_cdr(data, conn.msgtype)))
        types_ = {c.topic: c.msgtype for c in r.connections}
    return got, types_


def output_rows(got):
    rows = []
    covs = dict(got.get(OUT['covariance'], []))
    for (t, ps), (t2, ten) in zip(got.get(OUT['pose'], []), got.get(OUT['tensions'], [])):
        assert t == t2 and ps.header.stamp == ten.header.stamp
        q = ps.pose
        cov = covs.get(t)
        if cov is not None:     # the same stamp, frame and pose as the PoseStamped
            assert cov.header == ps.header and cov.pose.pose == q, t
        rows.append((t, ps.header.stamp.sec, ps.header.stamp.nanosec, (q.position.x, q.position.y, q.position.z, q.orientation.x,
                         q.orientation.y, q.orientation.z, q.orientation.w),
                     tuple(ten.effort), tuple(ten.position),
                     None if cov is None else tuple(cov.pose.covariance)))
    return rows


def batch(tmp_path, bag, robot, *extra, name='out'):
    out = tmp_path / name
    code = fk_batch.main(['--robot', str(robot), '--bag', str(bag), '--out', str(out),
                          '--no-progress', *extra])
    assert code == 0
    return out


def recording_prefix(tmp_path, recording: Path) -> Path:
    """The recording itself, or its first MAX_JOINT_STATES samples (every topic) if longer."""
    with bags.open_bag(recording) as b:
        if b.topics['/cdpr/joint_states'].message_count <= MAX_JOINT_STATES:
            return recording
        messages, count = [], 0
        for m in b.messages():
            count += m.topic == '/cdpr/joint_states'
            if count > MAX_JOINT_STATES:
                break
            messages.append(tuple(m))
    return write_rosbags_bag(tmp_path / f'{recording.stem}_prefix', messages)


#: Samples of each recording compared (the test time budget; whole ones: docs/fk_batch.md).
MAX_JOINT_STATES = 300


@pytest.mark.parametrize('recording', RECORDINGS, ids=lambda p: p.stem)
def test_bit_identical_to_the_processor_on_every_recording(tmp_path, recording, capsys):
    # Seen to fail (every covariance) with the covariance encoded from the pose bytes of
    # the previous message, and (every stamp from the second on) with the JointState
    # decoder's fast path keeping the stamp of the first message.
    robot = robot_file(recording)
    recording = recording_prefix(tmp_path, recording)
    out = batch(tmp_path, recording, robot)
    want, processor = reference(recording, robot)
    got, types_ = read_output(out)
    rows = output_rows(got)
    assert len(rows) == len(want) == processor.messages_out
    assert rows == want                       # equal as floats: pose, tensions, covariance
    assert all(r[-1] is not None for r in rows)
    # every input message copied as recorded (bytes), and the output types
    with bags.open_bag(recording) as b:
        for topic, info in b.topics.items():
            assert types_[topic] == info.type_name
        recorded = [(m.topic, m.log_time, m.data) for m in b.messages()]
    with Reader(out) as r:
        copied = [(c.topic, t, bytes(d)) for c, t, d in r.messages()
                  if c.topic not in OUT.values()]
    assert copied == recorded
    assert types_[OUT['pose']] == 'geometry_msgs/msg/PoseStamped'
    assert types_[OUT['covariance']] == 'geometry_msgs/msg/PoseWithCovarianceStamped'
    line = capsys.readouterr().out.strip().splitlines()[-1]
    assert f'{len(want)} poses' in line and 'messages/s' in line and 'rejected:' in line


@pytest.fixture(scope='module')
def spiral_messages():
    """The first 12 samples of the spiral recording: (topic, type, log time, CDR)."""
    with bags.open_bag(SPIRAL) as b:
        return [tuple(m) for m in b.messages()][:48]


def _forms(tmp_path, messages):
    """The same messages in every bag form replay_node reads (writers that are not ours)."""
    forms = {}
    for storage, mode in (('mcap', None), ('mcap', CompressionMode.STORAGE),
                          ('mcap', CompressionMode.FILE), ('mcap', CompressionMode.MESSAGE),
                          ('sqlite3', None), ('sqlite3', CompressionMode.MESSAGE)):
        name = f'{storage}_{mode.name.lower() if mode else "plain"}'
        forms[name] = test_bags._rosbags_bag(tmp_path / name, messages, storage, mode)
    forms['split_mcap'] = write_rosbags_bag(tmp_path / 'split_mcap', messages, 'mcap', parts=3)
    forms['split_sqlite3'] = write_rosbags_bag(tmp_path / 'split_db3', messages, 'sqlite3',
                                               parts=2)
    single = next(test_bags._rosbags_bag(tmp_path / 'db3', messages, 'sqlite3').glob('*.db3'))
    forms['single_db3'] = single.rename(tmp_path / 'single.db3')
    forms['single_mcap_lz4'] = test_bags._mcap_lib_file(
        tmp_path / 'lib.mcap', sorted(messages, key=lambda m: m[2]),
        test_bags.CompressionType.LZ4, '')
    return forms


def test_every_bag_form(tmp_path, spiral_messages):
    robot = robot_file(SPIRAL)
    want = output_rows(read_output(batch(tmp_path, SPIRAL, robot, name='whole'))[0])[:12]
    for form, path in _forms(tmp_path / 'forms', spiral_messages).items():
        with bags.open_bag(path) as b:
            assert b.message_count == len(spiral_messages)
        rows = output_rows(read_output(batch(tmp_path, path, robot, name=form))[0])
        assert rows == reference(path, robot)[0], form
        if form != 'single_mcap_lz4':    # the library file keeps an arrival order of its own
            assert rows == want, form


def _renamed(messages, names):
    return [(names.get(t, t), ty, lt, d) for t, ty, lt, d in messages]


def test_topic_mapping(tmp_path, spiral_messages, capsys):
    robot = robot_file(SPIRAL)
    moved = write_rosbags_bag(tmp_path / 'moved', _renamed(spiral_messages, {
        '/cdpr/joint_states': '/encoders', '/cdpr/gravity_wrench': '/estimator/wrench'}))
    # the load cells are fused, so the reference reads them too
    plain = output_rows(read_output(batch(
        tmp_path, SPIRAL, robot, '--topic', 'measured_tensions:=/load_cells/tensions',
        name='plain'))[0])[:12]
    capsys.readouterr()
    out = batch(tmp_path, moved, robot, '--topic', 'joint_states:=/encoders',
                '--topic', 'gravity_wrench:=/estimator/wrench',
                '--topic', 'measured_tensions:=/load_cells/tensions')
    assert output_rows(read_output(out)[0]) == plain
    line = capsys.readouterr().out
    assert 'gravity_wrench 12' in line and 'joint_states 12' in line
    assert 'measured_tensions 12' in line     # the load cells reached handle_tensions
    # unmapped, the moved encoders are no input: one error line, no output
    assert fk_batch.main(['--robot', str(robot), '--bag', str(moved), '--out',
                          str(tmp_path / 'none'), '--no-progress']) == 2
    assert 'no /cdpr/joint_states topic' in capsys.readouterr().err
    assert not (tmp_path / 'none').exists()


def test_ros_args_reach_the_processor(tmp_path, spiral_messages):
    robot = robot_file(SPIRAL)
    bag = write_rosbags_bag(tmp_path / 'bag', spiral_messages)
    params = tmp_path / 'fk.yaml'
    params.write_text(yaml.safe_dump({'/cdpr/cdpr_fk': {'ros__parameters': {
        'uncertainty': {'length_std': 1.0e-3}, 'solver': 'lsq'}}}))
    overrides = ['solver:=newton', 'uncertainty.wrench_std:=[0.5, 0.05]']
    out = batch(tmp_path, bag, robot, '--ros-args', '--params-file', str(params),
                *[a for o in overrides for a in ('-p', o)])
    config = config_from_arguments([params], overrides, '/cdpr')
    assert config.solver == 'newton' and config.uncertainty_length_std == (1.0e-3,)
    want, _ = reference(bag, robot, config)
    rows = output_rows(read_output(out)[0])
    assert rows == want
    default, _ = reference(bag, robot)
    assert [r[3] for r in rows] != [r[3] for r in default]     # another solver: other bits
    cov, cov0 = np.array([r[-1] for r in rows]), np.array([r[-1] for r in default])
    assert np.all(cov[:, 0] > 50 * cov0[:, 0])                 # 10x the length std


class _FakeRigidBody:
    """A 'rigid_body' estimator for the test: the static one plus a twist (stamp-made)."""

    def __new__(cls, robot, config, log=None):
        from cdpr_fk.static_estimator import StaticEstimator
        est = StaticEstimator(robot, config, log)
        est.name, est.provides_twist = 'rigid_body', True
        est.twist_covariance = np.diag(np.arange(1.0, 7.0))
        add = est.add_lengths

        def add_lengths(stamp_ns, lengths, wrench, imu=None, tensions=None):
            status = add(stamp_ns, lengths, wrench, imu, tensions)
            est.twist = np.array([1.0, 2.0, 3.0, 0.1, 0.2, stamp_ns * 1e-18])
            return status
        est.add_lengths = add_lengths
        return est


def test_odometry_of_an_estimator_with_a_twist(tmp_path, spiral_messages, monkeypatch):
    from cdpr_fk import estimator
    module = types.ModuleType('fake_rigid_body_for_batch')
    module.Estimator = _FakeRigidBody
    monkeypatch.setitem(sys.modules, module.__name__, module)
    monkeypatch.setitem(estimator.ESTIMATORS, 'rigid_body', f'{module.__name__}:Estimator')
    bag = write_rosbags_bag(tmp_path / 'bag', spiral_messages)
    out = batch(tmp_path, bag, robot_file(SPIRAL), '--ros-args', '-p', 'dynamics.model:=rigid_body')
    got, types_ = read_output(out)
    assert types_['/cdpr/platform_odometry'] == 'nav_msgs/msg/Odometry'
    odometry, poses, covs = (got[t] for t in ('/cdpr/platform_odometry', OUT['pose'],
                                              OUT['covariance']))
    assert len(odometry) == len(poses) == 12
    for (t, odo), (_, ps), (_, pc) in zip(odometry, poses, covs):
        assert odo.header == ps.header and odo.child_frame_id == 'cdpr_platform'
        assert odo.pose.pose == ps.pose and list(odo.pose.covariance) == list(pc.pose.covariance)
        lin, ang = odo.twist.twist.linear, odo.twist.twist.angular
        stamp = odo.header.stamp.sec * 10**9 + odo.header.stamp.nanosec
        assert (lin.x, lin.y, lin.z, ang.x, ang.y, ang.z) == (1.0, 2.0, 3.0, 0.1, 0.2,
                                                              stamp * 1e-18)
        assert list(odo.twist.covariance) == list(np.diag(np.arange(1.0, 7.0)).ravel())


def _bad(tmp_path, capsys, *args, robot=None, bag=None):
    out = tmp_path / 'out'
    code = fk_batch.main(['--robot', str(robot or robot_file(SPIRAL)), '--bag', str(bag or SPIRAL),
                          '--out', str(out), '--no-progress', *args])
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2 and len(err) == 1 and err[0].startswith('cdpr_fk_batch: error: '), err
    assert not out.exists()
    assert [p.name for p in tmp_path.iterdir() if p.name.startswith('.out')] == []
    return err[0]


def test_bad_input_is_one_line_exit_2_no_output(tmp_path, capsys):
    # Seen to fail (exit 1, 'internal error: CdrError') with the decoding error of a
    # corrupt message not turned into a BatchError.
    robot_text = robot_file(SPIRAL).read_text()
    bad_robot = tmp_path / 'bad_robot.yaml'
    bad_robot.write_text(robot_text.replace('tension_min', 'tension_minimum'))
    not_a_bag = tmp_path / 'notes.mcap'
    not_a_bag.write_text('not a recording\n' * 20)
    truncated = tmp_path / 'cut.mcap'
    truncated.write_bytes(SPIRAL.read_bytes()[:5000])
    corrupt = write_rosbags_bag(tmp_path / 'corrupt', [
        (t, ty, lt, d[:20] if t == '/cdpr/joint_states' and lt > 1_700_000_001 * 10**9 else d)
        for t, ty, lt, d in bags.read_messages(SPIRAL)])
    # a truth message that does not decode, scored with --report-dir (rclpy decodes those)
    corrupt_truth = write_rosbags_bag(tmp_path / 'corrupt_truth', [
        (t, ty, lt, d[:10] if t == '/laser_tracker/pose' and lt > 1_700_000_001 * 10**9 else d)
        for t, ty, lt, d in bags.read_messages(SPIRAL)])
    cases = [
        (('--report-dir', str(tmp_path / 'r')), dict(bag=corrupt_truth),
         '/laser_tracker/pose message at log time'),
        ((), dict(robot=tmp_path / 'missing.yaml'), 'missing.yaml'),
        ((), dict(robot=bad_robot), 'tension_minimum'),
        ((), dict(bag=tmp_path / 'nothing.mcap'), 'not found'),
        ((), dict(bag=not_a_bag), 'not an MCAP'),
        ((), dict(bag=truncated), 'truncated'),
        ((), dict(bag=corrupt), 'does not decode'),
        (('--ros-args', '-p', 'solver:=nope'), {}, 'parameter solver'),
        (('--ros-args', '-p', 'no_such_parameter:=1'), {}, 'no_such_parameter'),
        (('--ros-args', '-p', 'uncertainty.length_std:=[1e-4, 1e-4]'), {}, 'length_std'),
        (('--ros-args', '--params-file', str(tmp_path / 'none.yaml')), {}, 'none.yaml'),
        (('--ros-args', '-r', '__ns:=/x'), {}, 'not supported'),
        (('--topic', 'encoders:=/x'), {}, 'not an fk_node input'),
        (('--topic', 'joint_states:=/cdpr/gravity_wrench'), {}, 'not sensor_msgs/msg/JointState'),
        (('--report-dir', str(tmp_path / 'r'), '--report-param', 'max_gap:=-1'), {}, 'max_gap'),
        (('--report-dir', str(tmp_path / 'r'), '--report-param', 'report_dir:=x'), {},
         'not a compare_node scoring parameter'),
        (('--no-such-option',), {}, 'unrecognized'),
    ]
    for args, kw, needle in cases:
        assert needle in _bad(tmp_path, capsys, *args, **kw), (args, kw)
    assert not (tmp_path / 'r').exists()
    (tmp_path / 'out').mkdir()
    (tmp_path / 'out' / 'mine.txt').write_text('keep')
    for args in ((), ('--overwrite',)):
        code = fk_batch.main(['--robot', str(robot_file(SPIRAL)), '--bag', str(SPIRAL), '--out',
                              str(tmp_path / 'out'), '--no-progress', *args])
        assert code == 2 and 'exists' in capsys.readouterr().err
    assert (tmp_path / 'out' / 'mine.txt').read_text() == 'keep'


def test_progress_bar_and_overwrite(tmp_path, spiral_messages, capsys):
    bag = write_rosbags_bag(tmp_path / 'bag', spiral_messages)
    out = tmp_path / 'out'
    args = ['--robot', str(robot_file(SPIRAL)), '--bag', str(bag), '--out', str(out)]
    assert fk_batch.main(args + ['--progress']) == 0
    err = capsys.readouterr().err
    assert '\r[' in err and '100.0 % 48/48 messages' in err
    assert fk_batch.main(args + ['--no-progress', '--no-covariance', '--overwrite']) == 0
    got, types_ = read_output(out)
    assert OUT['covariance'] not in types_ and len(got[OUT['pose']]) == 12
    assert '0 covariances' in capsys.readouterr().out

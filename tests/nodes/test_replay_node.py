"""replay_node at topic level: bag forms, timing, topic filter, /clock, bad bags, SIGINT."""
import signal
import subprocess
import time

import pytest
from geometry_msgs.msg import PoseStamped
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import JointState

from harness import (ros_client, ros_environment, start_node, stop_node, wait_for,
                     write_rosbags_bag, write_unknown_type_mcap)

from cdpr_msgs_py import mcap_io

pytestmark = pytest.mark.ros

T0 = 1_700_000_000 * 10**9
PERIOD = 50_000_000          # 20 Hz
N = 41                       # 2.0 s of recording


def _write(path, n=N, period=PERIOD):
    with mcap_io.McapWriter(path) as w:
        for k in range(n):
            t = T0 + k * period
            js = JointState()
            js.header.stamp.sec, js.header.stamp.nanosec = divmod(t, 10**9)
            js.name, js.position = ['winch_1'], [float(k)]
            w.add('/cdpr/joint_states', js, t)
            p = PoseStamped()
            p.header.stamp = js.header.stamp
            p.pose.position.x = float(k)
            w.add('/laser_tracker/pose', p, t)
    return path


@pytest.fixture(scope='module')
def bag(tmp_path_factory):
    return _write(tmp_path_factory.mktemp('replay') / 'small.mcap')


def _replay(bag, *params, env):
    args = ['--ros-args', '-p', f'bag:={bag}']
    for p in params:
        args += ['-p', p]
    return start_node('replay_node', args, env=env)


def _run_and_collect(bag, params, topics=('/cdpr/joint_states', '/laser_tracker/pose'),
                     clock=False):
    """Subscribe, replay, return ({topic: [(arrival monotonic, msg)]}, clocks, rc, output)."""
    got = {t: [] for t in topics}
    clocks = []
    with ros_environment() as env, ros_client() as (node, spin):
        types = {'/cdpr/joint_states': JointState, '/laser_tracker/pose': PoseStamped}
        for t in topics:
            node.create_subscription(types[t], t, lambda m, t=t: got[t].append((time.monotonic(), m)),
                                     1000)
        if clock:
            node.create_subscription(Clock, '/clock', clocks.append, 1000)
        proc = _replay(bag, *params, env=env)
        assert wait_for(lambda: proc.poll() is not None, 30.0, spin=spin)
        wait_for(lambda: False, 0.5, spin=spin)  # drain
        rc, out = stop_node(proc)
    return got, clocks, rc, out


@pytest.mark.parametrize('rate', [1.0, 2.0])
def test_rate_sets_duration_and_everything_arrives(bag, rate):
    got, _, rc, out = _run_and_collect(bag, [f'rate:={rate}', 'clock:=false'])
    assert rc == 0, out
    assert 'Traceback' not in out and 'replay finished' in out
    js = got['/cdpr/joint_states']
    assert len(js) == N and len(got['/laser_tracker/pose']) == N
    assert [m.position[0] for _, m in js] == [float(k) for k in range(N)]   # order kept
    span = js[-1][0] - js[0][0]
    expected = (N - 1) * PERIOD * 1e-9 / rate
    assert expected * 0.7 <= span <= expected * 1.3, (span, expected)


def test_rate_zero_topics_filter_and_clock(bag):
    got, clocks, rc, out = _run_and_collect(
        bag, ['rate:=0', 'topics:=[/laser_tracker/pose]', 'wait_for_subscribers:=10.0',
              'clock:=true'],   # the old form: clock is off by default now
        clock=True)
    assert rc == 0, out
    assert len(got['/laser_tracker/pose']) == N
    assert got['/cdpr/joint_states'] == []
    stamps = [c.clock.sec * 10**9 + c.clock.nanosec for c in clocks]
    assert stamps and stamps == sorted(stamps)
    assert stamps[-1] == T0 + (N - 1) * PERIOD
    assert set(stamps) <= {T0 + k * PERIOD for k in range(N)}


def _foreign_messages(n=60):
    """(topic, type, log time, CDR bytes) serialized by rosbags (not by rclpy, not by us)."""
    import numpy as np
    from rosbags.typesys import Stores, get_typestore
    store = get_typestore(Stores.ROS2_JAZZY)
    types = store.types
    out = []
    for k in range(n):
        t = T0 + k * PERIOD
        stamp = types['builtin_interfaces/msg/Time'](sec=t // 10**9, nanosec=t % 10**9)
        header = types['std_msgs/msg/Header'](stamp=stamp, frame_id='cdpr_base')
        js = types['sensor_msgs/msg/JointState'](
            header=header, name=['winch_1'], position=np.array([float(k)]),
            velocity=np.array([]), effort=np.array([]))
        out.append(('/cdpr/joint_states', 'sensor_msgs/msg/JointState', t,
                    bytes(store.serialize_cdr(js, 'sensor_msgs/msg/JointState'))))
        if k % 2 == 0:
            geo = 'geometry_msgs/msg/'
            pose = types[geo + 'PoseStamped'](header=header, pose=types[geo + 'Pose'](
                position=types[geo + 'Point'](x=float(k), y=0.0, z=1.0),
                orientation=types[geo + 'Quaternion'](x=0.0, y=0.0, z=0.0, w=1.0)))
            out.append(('/laser_tracker/pose', geo + 'PoseStamped', t,
                        bytes(store.serialize_cdr(pose, geo + 'PoseStamped'))))
    return out


@pytest.mark.parametrize('form', ['split_mcap_directory', 'db3_file', 'sqlite3_directory'])
def test_plays_every_bag_form_with_the_recorded_bytes(tmp_path, form):
    messages = _foreign_messages()
    if form == 'split_mcap_directory':
        bag = write_rosbags_bag(tmp_path / 'run', messages, 'mcap', parts=3)
    elif form == 'sqlite3_directory':
        bag = write_rosbags_bag(tmp_path / 'run', messages, 'sqlite3', parts=2)
    else:
        bag = next(write_rosbags_bag(tmp_path / 'run', messages, 'sqlite3').glob('*.db3'))
    got = {'/cdpr/joint_states': [], '/laser_tracker/pose': []}
    with ros_environment() as env, ros_client() as (node, spin):
        for topic, cls in (('/cdpr/joint_states', JointState),
                           ('/laser_tracker/pose', PoseStamped)):
            node.create_subscription(cls, topic, got[topic].append, 1000, raw=True)
        proc = _replay(bag, 'rate:=0', 'clock:=false', 'wait_for_subscribers:=20.0', env=env)
        assert wait_for(lambda: proc.poll() is not None, 60.0, spin=spin)
        wait_for(lambda: sum(map(len, got.values())) >= len(messages), 5.0, spin=spin)
        rc, out = stop_node(proc)
    assert rc == 0, out
    assert 'Traceback' not in out and f'{len(messages)}/{len(messages)} messages' in out, out
    for topic, received in got.items():
        # the recorded bytes, unchanged, in recorded order
        assert received == [m[3] for m in messages if m[0] == topic], topic


def test_bad_bags_one_error_line_exit_2(tmp_path, bag):
    truncated = tmp_path / 'truncated.mcap'
    truncated.write_bytes(bag.read_bytes()[:1500])
    text = tmp_path / 'notes.mcap'
    text.write_text('this is not MCAP\n')
    alien = write_unknown_type_mcap(tmp_path / 'alien.mcap')
    no_bag = tmp_path / 'no_bag'
    no_bag.mkdir()
    (no_bag / 'readme.txt').write_text('nothing recorded\n')
    corrupt_db3 = tmp_path / 'corrupt.db3'
    corrupt_db3.write_bytes(b'SQLite format 3\x00' + bytes(range(256)) * 8)
    cases = [(tmp_path / 'missing.mcap', 'not found'), (truncated, 'truncated'),
             (text, 'not an MCAP'), (alien, 'alien_msgs/msg/Probe'),
             (tmp_path / 'missing_dir', 'not found'), (no_bag, 'no metadata.yaml'),
             (corrupt_db3, 'corrupt')]
    with ros_environment() as env:
        for path, what in cases:
            proc = _replay(path, env=env)
            out, _ = proc.communicate(timeout=30)
            lines = [ln for ln in out.splitlines() if ln.strip()]
            assert proc.returncode == 2, out
            assert 'Traceback' not in out
            assert len(lines) == 1, out
            assert str(path) in lines[0] and what in lines[0] and 'error' in lines[0]


def test_sigint_mid_run_exits_cleanly(tmp_path):
    long_bag = _write(tmp_path / 'long.mcap', n=200, period=100_000_000)   # 20 s
    with ros_environment() as env:
        proc = _replay(long_bag, 'wait_for_subscribers:=0', env=env)
        time.sleep(2.5)
        assert proc.poll() is None
        t = time.monotonic()
        rc, out = stop_node(proc, timeout=10)
        assert time.monotonic() - t < 5.0
    assert rc == 0, out
    assert 'Traceback' not in out


def test_topics_of_unloadable_or_service_types_are_skipped(tmp_path):
    from mcap.writer import Writer

    from cdpr_msgs_py import mcap_io
    messages = [m for m in _foreign_messages(20) if m[0] == '/cdpr/joint_states']
    path = tmp_path / 'mixed.mcap'
    with open(path, 'wb') as f:
        w = Writer(f)
        w.start('ros2', 'test')
        enc, text = mcap_io.message_definition('sensor_msgs/msg/JointState')
        js = w.register_channel('/cdpr/joint_states', 'cdr', w.register_schema(
            'sensor_msgs/msg/JointState', enc, text.encode()))
        alien = w.register_channel('/alien', 'cdr', w.register_schema(
            'alien_msgs/msg/Probe', 'ros2msg', b'float64 x'))
        srv = w.register_channel('/add/_service_event', 'cdr', w.register_schema(
            'example_interfaces/srv/AddTwoInts_Event', 'ros2msg', b'int64 a'))
        for _, _, t, data in messages:
            w.add_message(js, log_time=t, data=data, publish_time=t)
            w.add_message(alien, log_time=t, data=b'\x00\x01\x00\x00' + bytes(8), publish_time=t)
            w.add_message(srv, log_time=t, data=b'\x00\x01\x00\x00' + bytes(8), publish_time=t)
        w.finish()
    got = []
    with ros_environment() as env, ros_client() as (node, spin):
        node.create_subscription(JointState, '/cdpr/joint_states', got.append, 1000, raw=True)
        proc = _replay(path, 'rate:=0', 'clock:=false', 'wait_for_subscribers:=20.0', env=env)
        assert wait_for(lambda: proc.poll() is not None, 60.0, spin=spin)
        wait_for(lambda: len(got) >= len(messages), 5.0, spin=spin)
        rc, out = stop_node(proc)
    assert rc == 0, out
    assert 'alien_msgs/msg/Probe' in out and 'AddTwoInts_Event' in out and 'Traceback' not in out
    assert got == [m[3] for m in messages]


def test_default_no_clock_and_no_wait_for_topics_nobody_subscribes_to(tmp_path):
    # the launch file's case without compare_node: fk_node subscribes the encoders, nobody
    # the truth; a recorded /clock is in the bag. Replay starts at once, sends no /clock.
    path = tmp_path / 'with_clock.mcap'
    with mcap_io.McapWriter(path) as w:
        for k in range(N):
            t = T0 + k * PERIOD
            js = JointState()
            js.name, js.position = ['winch_1'], [float(k)]
            w.add('/cdpr/joint_states', js, t)
            w.add('/laser_tracker/pose', PoseStamped(), t)
            recorded = Clock()
            recorded.clock.sec = 1234
            w.add('/clock', recorded, t)
    got, clocks = [], []
    with ros_environment() as env, ros_client() as (node, spin):
        node.create_subscription(JointState, '/cdpr/joint_states', got.append, 1000)
        node.create_subscription(Clock, '/clock', clocks.append, 10)
        start = time.monotonic()
        proc = _replay(path, 'rate:=0', 'wait_for_subscribers:=30.0', env=env)
        assert wait_for(lambda: proc.poll() is not None, 25.0, spin=spin)
        took = time.monotonic() - start
        wait_for(lambda: len(got) >= N, 2.0, spin=spin)
        rc, out = stop_node(proc)
    assert rc == 0 and 'Traceback' not in out, out
    assert took < 15.0, f'waited for the unsubscribed truth topic ({took:.1f} s)\n{out}'
    assert 'replaying anyway' not in out, out
    assert len(got) == N
    assert clocks == [], 'clock is off by default and the recorded /clock is not replayed'
    assert '/clock' in out and 'never replayed' in out


def test_empty_bag_with_loop_warns_and_exits_0(tmp_path):
    path = tmp_path / 'empty.mcap'
    with mcap_io.McapWriter(path) as w:
        w.add_channel('/cdpr/joint_states', 'sensor_msgs/msg/JointState')
    with ros_environment() as env:
        proc = _replay(path, 'loop:=true', 'wait_for_subscribers:=30.0', env=env)
        try:
            out, _ = proc.communicate(timeout=20)
        finally:
            stop_node(proc)
    assert proc.returncode == 0, out
    assert 'no messages to replay' in out and 'Traceback' not in out

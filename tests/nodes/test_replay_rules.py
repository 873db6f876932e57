"""
replay_node's rules in process, on a fake node and a fake clock (no DDS, no sleeping).

The fake clock advances only when the replayer sleeps, so every wall time below
is exact: /clock ticks, the subscriber wait and the empty-bag exit are checked
against the rule itself, not against a loaded machine's timing.
"""
import copy

import pytest
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import JointState

from cdpr_fk.nodes import replay_node
from cdpr_fk.nodes.replay_node import Replayer
from cdpr_msgs_py import mcap_io

T0 = 1_700_000_000 * 10**9
JOINTS, TRUTH = '/cdpr/joint_states', '/laser_tracker/pose'
#: log times (s from T0): 0.5 s at 20 Hz, a 1.0 s gap, 0.5 s at 20 Hz
LOG_S = [k * 0.05 for k in range(11)] + [1.5 + k * 0.05 for k in range(11)]
RECORDED_CLOCK_S = 1234.0     # a recorded /clock with this value must never go out


class FakeTime:
    def __init__(self):
        self.now = 0.0
        self.sleeps = 0

    def monotonic(self):
        return self.now

    def sleep(self, dt):
        assert dt >= 0.0
        self.sleeps += 1
        self.now += max(dt, 1e-6)


class FakeLog:
    def __init__(self):
        self.warnings, self.infos = [], []

    def warning(self, text, **_):
        self.warnings.append(text)

    def info(self, text, **_):
        self.infos.append(text)


class FakePublisher:
    def __init__(self, topic, time, matched_from):
        self.topic, self.time, self.matched_from = topic, time, matched_from
        self.sent = []

    def publish(self, data):
        # rclpy serializes at once, so the replayer reuses its Clock message: copy it
        self.sent.append((self.time.now, data if isinstance(data, bytes) else copy.deepcopy(data)))

    def get_subscription_count(self):
        return int(self.time.now >= self.matched_from)

    def wait_for_all_acked(self, _timeout):
        return True


class FakeNode:
    """``graph``: topic -> (wall time it shows in the graph, wall time it is matched)."""

    def __init__(self, time, graph=None):
        self.time, self.graph, self.log = time, dict(graph or {}), FakeLog()
        self.publishers = {}

    def get_logger(self):
        return self.log

    def create_publisher(self, _cls, topic, _qos):
        pub = FakePublisher(topic, self.time, self.graph.get(topic, (1e9, 1e9))[1])
        self.publishers[topic] = pub
        return pub

    def count_subscribers(self, topic):
        return int(self.time.now >= self.graph.get(topic, (1e9, 1e9))[0])


def _joint_state(k):
    js = JointState()
    js.name, js.position = ['winch_1'], [float(k)]
    return js


@pytest.fixture(scope='module')
def gap_bag(tmp_path_factory):
    """Joint states and truth with a 1 s gap, and a recorded /clock (to be skipped)."""
    path = tmp_path_factory.mktemp('rules') / 'gap.mcap'
    from geometry_msgs.msg import PoseStamped
    with mcap_io.McapWriter(path) as w:
        for k, s in enumerate(LOG_S):
            t = T0 + round(s * 1e9)
            recorded = Clock()
            recorded.clock.sec = int(RECORDED_CLOCK_S)
            w.add('/clock', recorded, t)
            w.add(JOINTS, _joint_state(k), t)
            w.add(TRUTH, PoseStamped(), t)
    return path


@pytest.fixture(scope='module')
def empty_bag(tmp_path_factory):
    path = tmp_path_factory.mktemp('rules') / 'empty.mcap'
    with mcap_io.McapWriter(path) as w:
        w.add_channel(JOINTS, 'sensor_msgs/msg/JointState')
    return path


def _replay(bag, graph=None, **kwargs):
    time = FakeTime()
    node = FakeNode(time, graph)
    options = dict(rate=1.0, loop=False, topics=[], clock=False, wait_for_subscribers=0.0)
    options.update(kwargs)
    r = Replayer(node, str(bag), monotonic=time.monotonic, sleep=time.sleep, **options)
    try:
        r.run(lambda: True)
    finally:
        r.close()
    return node, time


def _stamp_ns(clock_msg):
    return clock_msg.clock.sec * 10**9 + clock_msg.clock.nanosec


def test_clock_is_off_unless_asked_and_a_recorded_clock_is_never_replayed(gap_bag):
    node, _ = _replay(gap_bag)
    assert set(node.publishers) == {JOINTS, TRUTH}      # no /clock publisher at all
    assert any('/clock' in w and 'never replayed' in w for w in node.log.warnings)
    node, _ = _replay(gap_bag, clock=True)
    clocks = [m for _, m in node.publishers['/clock'].sent]
    assert clocks and all(isinstance(m, Clock) for m in clocks)   # ours, not recorded bytes
    assert all(m.clock.sec != int(RECORDED_CLOCK_S) for m in clocks)
    assert len(node.publishers[JOINTS].sent) == len(LOG_S)


@pytest.mark.parametrize('rate', [1.0, 2.0])
def test_clock_at_a_fixed_rate_from_the_log_times_and_through_gaps(gap_bag, rate):
    node, _ = _replay(gap_bag, clock=True, clock_rate=40.0, rate=rate)
    ticks = [(w, _stamp_ns(m)) for w, m in node.publishers['/clock'].sent]
    walls = [w for w, _ in ticks]
    start = node.publishers[JOINTS].sent[0][0]
    # 40 Hz of wall time over the whole replay (the first at the start, one final)
    span = (LOG_S[-1] - LOG_S[0]) / rate
    assert abs(len(ticks) - (span * 40.0 + 2)) <= 2, len(ticks)
    periods = [b - a for a, b in zip(walls[1:-1], walls[2:-1])]
    assert max(periods) <= 0.025 + 1e-4 and min(periods) >= 0.025 - 1e-4
    # the playback time: first log time + elapsed wall time x rate, never ahead of a message
    for w, t in ticks[:-1]:
        assert abs((t - T0) * 1e-9 - (w - start) * rate) < 1e-6
    assert ticks[-1][1] == T0 + round(LOG_S[-1] * 1e9)
    assert [t for _, t in ticks] == sorted(t for _, t in ticks)
    # through the 1 s gap of the recording too (0.5 s .. 1.5 s of log time)
    in_gap = [t for _, t in ticks if T0 + 0.55e9 < t < T0 + 1.45e9]
    assert len(in_gap) >= 0.9 * 40.0 * 0.9 / rate
    for w, js in node.publishers[JOINTS].sent:
        sent_before = [t for tw, t in ticks if tw <= w]
        stamp = T0 + round(LOG_S[int(js_position(js))] * 1e9)
        assert max(sent_before) <= stamp


def js_position(raw):
    from rclpy.serialization import deserialize_message
    return deserialize_message(raw, JointState).position[0]


def test_clock_with_rate_zero_goes_out_from_the_log_times(gap_bag):
    node, _ = _replay(gap_bag, clock=True, rate=0.0)
    stamps = [_stamp_ns(m) for _, m in node.publishers['/clock'].sent]
    log_times = {T0 + round(s * 1e9) for s in LOG_S}
    assert stamps[0] == min(log_times) and stamps[-1] == max(log_times)
    assert set(stamps) <= log_times and stamps == sorted(stamps)


def test_waits_for_subscribed_topics_only_not_for_unsubscribed_truth(gap_bag):
    # fk_node's input shows in the graph at 0.2 s, is matched at 0.4 s; nobody
    # subscribes to the truth topic: the replay starts at 0.4 + grace, not after 30 s
    node, _ = _replay(gap_bag, graph={JOINTS: (0.2, 0.4)}, wait_for_subscribers=30.0)
    first = node.publishers[JOINTS].sent[0][0]
    assert 0.4 + replay_node.MATCH_GRACE_S - 1e-6 <= first <= 0.4 + replay_node.MATCH_GRACE_S \
        + 2 * replay_node.MATCH_POLL_S
    assert not [w for w in node.log.warnings if "replaying anyway" in w], node.log.warnings


def test_a_subscriber_in_the_graph_is_waited_for_until_matched(gap_bag):
    # compare_node's truth subscription is in the graph at 0.1 s but matched only at 1.0 s
    node, _ = _replay(gap_bag, graph={JOINTS: (0.1, 0.2), TRUTH: (0.1, 1.0)},
                      wait_for_subscribers=30.0)
    first = min(p.sent[0][0] for p in node.publishers.values())
    assert 1.0 + replay_node.MATCH_GRACE_S - 1e-6 <= first < 1.5


@pytest.mark.parametrize('listed, expected', [
    ([JOINTS], 'listed in wait_for_topics, no subscriber'),
    ([], 'no subscriber on any replayed topic')])
def test_nobody_there_waits_the_whole_time_and_says_why(gap_bag, listed, expected):
    # only the truth topic has a subscriber, or nobody at all
    graph = {TRUTH: (0.0, 0.0)} if listed else {}
    node, _ = _replay(gap_bag, graph=graph, wait_for_subscribers=2.0, wait_for_topics=listed)
    first = min(p.sent[0][0] for p in node.publishers.values())
    assert 2.0 <= first <= 2.0 + 2 * replay_node.MATCH_POLL_S
    (warning,) = [w for w in node.log.warnings if 'replaying anyway' in w]
    assert expected in warning and (not listed or JOINTS in warning)


def test_a_listed_topic_the_bag_does_not_hold_is_ignored(gap_bag):
    node, _ = _replay(gap_bag, graph={JOINTS: (0.0, 0.0)}, wait_for_subscribers=30.0,
                      wait_for_topics=[JOINTS, '/cdpr/gravity_wrench'])
    assert node.publishers[JOINTS].sent[0][0] < 1.0


@pytest.mark.parametrize('loop', [False, True])
def test_an_empty_bag_warns_and_returns_without_spinning(empty_bag, loop):
    node, time = _replay(empty_bag, loop=loop, clock=True, wait_for_subscribers=30.0)
    assert time.sleeps == 0 and time.now == 0.0
    assert not node.publishers
    assert any('no messages to replay' in w for w in node.log.warnings)


def test_topic_list_parameter_forms():
    assert replay_node.topic_list('/a, /b', 'topics') == ['/a', '/b']
    assert replay_node.topic_list(['/a', ' '], 'topics') == ['/a']
    assert replay_node.topic_list(None, 'topics') == []
    with pytest.raises(replay_node.ReplayError, match="'wait_for_topics'"):
        replay_node.topic_list([1, 2], 'wait_for_topics')


def test_bad_clock_rate_is_refused(gap_bag):
    with pytest.raises(replay_node.ReplayError, match="'clock_rate' must be > 0"):
        _replay(gap_bag, clock=True, clock_rate=0.0)


def test_replay_yaml_holds_every_parameter_with_its_default_and_the_wait_rule():
    import yaml

    from harness import REPO_ROOT
    declared = {}

    class Declaring:
        def declare_parameter(self, name, value, descriptor):
            declared[name] = (value, descriptor.description)

    replay_node._declare_parameters(Declaring())
    text = (REPO_ROOT / 'cdpr_fk' / 'config' / 'replay_node.yaml').read_text()
    in_yaml = yaml.safe_load(text)['/**']['ros__parameters']
    assert in_yaml == {name: value for name, (value, _) in declared.items()}
    assert in_yaml['clock'] is False and in_yaml['clock_rate'] == 40.0
    rule = declared['wait_for_subscribers'][1]
    assert 'wait_for_topics' in rule and 'graph' in rule and 'nobody subscribes' in rule

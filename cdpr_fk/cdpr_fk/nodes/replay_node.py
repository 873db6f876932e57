"""
replay_node (node name ``cdpr_replay``): play a rosbag2 bag as ``ros2 bag play`` does.

``bag`` is any form :mod:`cdpr_msgs_py.bags` reads: a bag directory with
``metadata.yaml`` (split files played in order; mcap or sqlite3 storage;
any metadata version), a single ``.mcap`` (chunks compressed or not) or a
single ``.db3`` file.

Each message goes out on its recorded topic with its recorded type and CDR
bytes (no deserialization); timing follows the log times divided by ``rate``
against a monotonic clock (deadline = start + (t_log - t_first) / rate, so
sleeping errors never accumulate). ``rate: 0`` publishes without sleeping,
with reliable deep queues and periodic waits for acknowledgement, so a
reliable subscriber with a deep queue loses nothing.

Parameters (``config/replay_node.yaml``): ``bag``, ``rate`` (1.0), ``loop``
(false), ``topics`` ([] = all), ``clock`` (false, as rosbag2's ``--clock``),
``clock_rate`` (40 Hz), ``wait_for_subscribers`` (5.0 s), ``wait_for_topics``
(``[/cdpr/joint_states]``).

``/clock`` (``clock: true``), as rosbag2 publishes it: at a fixed wall rate
``clock_rate``, the playback time (``t_first + elapsed wall time x rate``;
with ``rate: 0`` the log time of the message going out), through gaps between
messages too; once before the first message and once with the last log time
after it. A recorded ``/clock`` topic is never replayed.

Waiting for subscribers (before the first message, at most
``wait_for_subscribers`` s): a replayed topic counts when a parameter lists it
(``wait_for_topics``: it must have a subscriber) or when somebody subscribes
to it in the ROS graph (that subscriber must be matched); a topic nobody
subscribes to is not waited for. With nothing listed and nobody subscribed,
it waits for a first subscriber on any replayed topic. Replay starts once
these hold for :data:`MATCH_GRACE_S`.

Exit codes: 0 after the last message (or on SIGINT, or for a bag without
messages: a warning, no replay), 2 on a bad bag / unloadable type / bad
parameter (one error line naming the file, no traceback).
"""
from __future__ import annotations

import sys
import time

from cdpr_msgs_py import bags, mcap_io, topics as cdpr_topics

NODE_NAME = 'cdpr_replay'
FALLBACK_DEPTH = 1000
#: rate 0: wait for acknowledgement after this many messages per publisher.
ACK_BATCH = 200
#: The subscriber condition must hold this long before the first message (s): the
#: subscriber side finishes matching, a node's later subscriptions show up in the graph.
MATCH_GRACE_S = 0.3
#: Poll period of the subscriber wait (s).
MATCH_POLL_S = 0.02
#: Longest single sleep while waiting for a deadline (s): SIGINT is seen within it.
MAX_SLEEP_S = 0.05
PROGRESS_PERIOD_S = 1.0
#: /clock rate of rosbag2's ``--clock`` without a value (Hz).
DEFAULT_CLOCK_RATE = 40.0
#: Topics waited for by default: fk_node's encoder input as the recordings name it.
DEFAULT_WAIT_FOR_TOPICS = (cdpr_topics.RECORDED_JOINT_STATES,)

#: Exit code of a user-facing error (bad bag, type or parameter).
EXIT_ERROR = 2


class ReplayError(Exception):
    """A fatal, user-facing problem: printed as one line, exit code EXIT_ERROR."""


def _fail(message: str) -> int:
    print(f'[{NODE_NAME}] error: {message}', file=sys.stderr, flush=True)
    return EXIT_ERROR


def _publisher_qos(topic: bags.TopicInfo):
    """Return the publisher QoS for one recorded topic (rosbag2's adaptation, deep queue)."""
    from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy
    try:
        profiles = bags.qos_profiles(topic)
    except Exception:
        profiles = []
    base = mcap_io.default_offered_qos(FALLBACK_DEPTH)
    if profiles:
        first = profiles[0]
        same = all(p.reliability == first.reliability and p.durability == first.durability
                   and p.liveliness == first.liveliness for p in profiles)
        if same:
            base = first
    reliability = base.reliability
    if reliability == ReliabilityPolicy.SYSTEM_DEFAULT:
        reliability = ReliabilityPolicy.RELIABLE
    kwargs = {'history': HistoryPolicy.KEEP_LAST,
              'depth': max(FALLBACK_DEPTH, int(base.depth or 0)),
              'reliability': reliability,
              'durability': base.durability,
              'liveliness': base.liveliness}
    for name in ('deadline', 'lifespan', 'liveliness_lease_duration'):
        d = getattr(base, name)
        if d is not None and d.nanoseconds > 0:
            kwargs[name] = d
    return QoSProfile(**kwargs)


def topic_list(value, name: str) -> list[str]:
    """Return the names of a string-list parameter given as a list or as ``'/a,/b'``."""
    raw = value or []
    if isinstance(raw, str):  # topics:=/a or topics:='/a,/b'
        raw = raw.split(',')
    if not all(isinstance(t, str) for t in raw):
        raise ReplayError(f"parameter '{name}' must be a list of topic names, not {raw!r}")
    return [t.strip() for t in raw if t.strip()]


class ClockPublisher:
    """
    ``/clock`` at a fixed wall rate (rosbag2's ``--clock``), not per message.

    ``start`` publishes at once; ``tick`` publishes when a period has passed
    and schedules the next one (never a burst of catch-up ticks after a stall).
    """

    def __init__(self, publisher, rate_hz: float):
        from rosgraph_msgs.msg import Clock
        self.publisher = publisher
        self.period = 1.0 / rate_hz
        self.next_tick = float('inf')
        self._msg = Clock()

    def publish(self, log_time_ns: int) -> None:
        c = self._msg.clock
        c.sec, c.nanosec = divmod(int(log_time_ns), 1_000_000_000)
        self.publisher.publish(self._msg)

    def start(self, wall: float, log_time_ns: int) -> None:
        self.publish(log_time_ns)
        self.next_tick = wall + self.period

    def tick(self, wall: float, log_time_ns: int) -> None:
        if wall < self.next_tick:
            return
        self.publish(log_time_ns)
        self.next_tick += self.period
        if self.next_tick <= wall:
            self.next_tick = wall + self.period


class Replayer:
    """
    Everything but the ROS parameter handling (kept testable).

    ``node`` needs ``get_logger``, ``create_publisher`` and ``count_subscribers``
    (publishers: ``publish``, ``get_subscription_count``, ``wait_for_all_acked``);
    ``monotonic`` and ``sleep`` default to the :mod:`time` functions.
    """

    def __init__(self, node, bag: str, rate: float, loop: bool, topics: list[str],
                 clock: bool, wait_for_subscribers: float, clock_rate: float = DEFAULT_CLOCK_RATE,
                 wait_for_topics=DEFAULT_WAIT_FOR_TOPICS, monotonic=time.monotonic,
                 sleep=time.sleep):
        if not bag:
            raise ReplayError("parameter 'bag' is empty: give the bag (directory, .mcap or "
                              '.db3), e.g. -p bag:=recordings/run.mcap')
        if not (rate >= 0.0) or rate == float('inf'):
            raise ReplayError(f"parameter 'rate' must be >= 0 (got {rate})")
        if clock and not (0.0 < clock_rate < float('inf')):
            raise ReplayError(f"parameter 'clock_rate' must be > 0 Hz (got {clock_rate})")
        self.node = node
        self.log = node.get_logger()
        self._now, self._sleep = monotonic, sleep
        self.rate = float(rate)
        self.loop = bool(loop)
        self.wait_for_subscribers = max(0.0, float(wait_for_subscribers))
        self.bag = bag
        self.channels, self.topics, self.publishers = [], [], {}
        self.total = 0
        self.clock = None
        self.sent = 0
        try:
            self.reader = bags.open_bag(bag)
        except bags.BagError as exc:
            raise ReplayError(str(exc)) from None
        selected = self._select(topics)
        self.total = sum(c.message_count for c in selected)
        if self.total == 0:
            return   # run() warns: nothing to replay
        classes = self._load_types(selected, explicit=bool(topics))
        self.channels = [c for c in selected if c.name in classes]
        self.topics = [c.name for c in self.channels]
        self.total = sum(c.message_count for c in self.channels)
        for c in self.channels:
            self.publishers[c.name] = node.create_publisher(
                classes[c.name], c.name, _publisher_qos(c))
        self.wait_for_topics = [t for t in dict.fromkeys(wait_for_topics) if t in self.publishers]
        if clock:
            from cdpr_msgs_py import qos as cqos
            from rosgraph_msgs.msg import Clock
            self.clock = ClockPublisher(
                node.create_publisher(Clock, cdpr_topics.CLOCK, cqos.CLOCK), clock_rate)

    # -- set-up ---------------------------------------------------------------
    def _select(self, topics: list[str]) -> list[bags.TopicInfo]:
        """Return the recorded topics to play: requested, cdr, no /clock, no service events."""
        bag, by_topic = self.bag, dict(self.reader.topics)
        recorded = ', '.join(sorted(by_topic)) or 'none'
        if topics:
            for t in topics:
                if t not in by_topic:
                    self.log.warning(f'topic {t} is not in {bag}; recorded topics: {recorded}')
            selected = [by_topic[t] for t in dict.fromkeys(topics) if t in by_topic]
            if not selected:
                raise ReplayError(f'{bag}: none of the requested topics {topics} is recorded '
                                  f'(recorded: {recorded})')
        else:
            selected = list(by_topic.values())
        usable, skipped = [], []
        for c in selected:
            if c.name == cdpr_topics.CLOCK:
                reason = 'the recorded /clock is never replayed (clock:=true publishes one)'
            elif c.serialization_format != mcap_io.MESSAGE_ENCODING:
                reason = f'serialization format {c.serialization_format!r}, not cdr'
            elif '/srv/' in c.type_name or '/action/' in c.type_name:
                # service / action introspection events: ros2 bag play skips them by default
                reason = f'records {c.type_name} events'
            else:
                usable.append(c)
                continue
            skipped.append(f'topic {c.name}: {reason}')
            self.log.warning(f'{bag}: topic {c.name}: {reason}: skipped')
        if not usable and any(c.message_count for c in selected):
            raise ReplayError(f'{bag}: no cdr message topic to replay ({"; ".join(skipped)})')
        return usable

    def _load_types(self, channels, explicit: bool) -> dict:
        classes, unloadable = {}, []
        for c in channels:
            try:
                classes[c.name] = bags.message_class(c.type_name)
            except mcap_io.McapIOError as exc:
                if explicit:  # asked for by name: that is an error
                    raise ReplayError(f'{self.bag}: topic {c.name}: {exc}') from None
                unloadable.append(f'topic {c.name}: {exc}')
        if not classes:
            raise ReplayError(f'{self.bag}: no topic with a loadable message type: '
                              + '; '.join(unloadable))
        for reason in unloadable:  # replay the others, as ros2 bag play does
            self.log.warning(f'{self.bag}: {reason}: skipped')
        return classes

    # -- waiting for subscribers ----------------------------------------------
    def subscriber_problems(self) -> list[str]:
        """Why replay may not start yet (empty: it may): the rule of the module doc."""
        problems, anyone = [], False
        for topic, pub in self.publishers.items():
            matched = pub.get_subscription_count()
            in_graph = self.node.count_subscribers(topic)
            anyone = anyone or matched > 0 or in_graph > 0
            if topic in self.wait_for_topics and matched == 0:
                problems.append(f'{topic} (listed in wait_for_topics, no subscriber)')
            elif in_graph > matched:
                problems.append(f'{topic} ({in_graph - matched} of {in_graph} subscriber(s) in '
                                'the graph not matched: QoS or type incompatible?)')
        if not anyone:
            problems.append('no subscriber on any replayed topic')
        if self.clock is not None:   # a use_sim_time node subscribes /clock: match it too
            matched = self.clock.publisher.get_subscription_count()
            in_graph = self.node.count_subscribers(cdpr_topics.CLOCK)
            if in_graph > matched:
                problems.append(f'{cdpr_topics.CLOCK} ({in_graph - matched} of {in_graph} '
                                'subscriber(s) in the graph not matched)')
        return problems

    def _wait_for_subscribers(self, ok) -> None:
        if self.wait_for_subscribers <= 0:
            return
        start = self._now()
        deadline = start + self.wait_for_subscribers
        held_since = None
        while ok():
            now = self._now()
            problems = self.subscriber_problems()
            if problems:
                held_since = None
            elif held_since is None:
                held_since = now
            elif now - held_since >= MATCH_GRACE_S:
                return
            if now >= deadline:
                self.log.warning(f'after {self.wait_for_subscribers:g} s: '
                                 f'{"; ".join(problems) or "subscribers still matching"}; '
                                 'replaying anyway')
                return
            self._sleep(MATCH_POLL_S)

    # -- main loop ------------------------------------------------------------
    def _wait_acked(self, timeout_s: float) -> None:
        from rclpy.duration import Duration
        for p in self.publishers.values():
            try:
                p.wait_for_all_acked(Duration(seconds=timeout_s))
            except Exception:
                pass

    def _progress(self, start_wall: float, log_span: float) -> None:
        self.log.info(f'{self.sent}/{self.total} messages, {self._now() - start_wall:.1f} s '
                      f'elapsed, {log_span:.1f} s of recording')

    def _sleep_until(self, deadline: float, ok, pass_start: float, t_first: int,
                     t_next: int) -> None:
        """Sleep until ``deadline`` (wall), ticking /clock with the playback time meanwhile."""
        rate, clock = self.rate, self.clock
        while ok():
            now = self._now()
            if clock is not None:
                playback = t_first + int((now - pass_start) * rate * 1e9)
                clock.tick(now, min(playback, t_next))
            if now >= deadline:
                return
            wake = min(deadline, now + MAX_SLEEP_S,
                       clock.next_tick if clock is not None else deadline)
            self._sleep(max(0.0, wake - now))

    def _play_once(self, ok, start_wall: float, next_progress: float) -> tuple[int, float]:
        """One pass over the bag; returns (messages sent in it, next progress time)."""
        rate, clock = self.rate, self.clock
        t_first = t_last = None
        pass_start = self._now()
        log_span = 0.0
        sent = 0
        since_ack = 0
        for rec in self.reader.messages(self.topics):
            if not ok():
                return sent, next_progress
            if t_first is None:
                t_first, pass_start = rec.log_time, self._now()
                if clock is not None:
                    clock.start(pass_start, t_first)
            log_span = (rec.log_time - t_first) * 1e-9
            if rate > 0:
                self._sleep_until(pass_start + log_span / rate, ok, pass_start, t_first,
                                  rec.log_time)
                if not ok():
                    return sent, next_progress
            elif clock is not None:
                clock.tick(self._now(), rec.log_time)
            self.publishers[rec.topic].publish(rec.data)
            t_last = rec.log_time
            sent += 1
            self.sent += 1
            if rate == 0:
                since_ack += 1
                if since_ack >= ACK_BATCH:
                    self._wait_acked(5.0)
                    since_ack = 0
            now = self._now()
            if now >= next_progress:
                self._progress(start_wall, log_span)
                next_progress = now + PROGRESS_PERIOD_S
        if clock is not None and t_last is not None:
            clock.publish(t_last)
        return sent, next_progress

    def run(self, ok) -> int:
        """Replay (forever if loop); returns the number of messages sent."""
        if self.total == 0:
            self.log.warning(f'{self.bag}: no messages to replay (empty bag or empty topics): '
                             'nothing to do')
            return 0
        self._wait_for_subscribers(ok)
        rate = self.rate
        tr = self.reader.time_range
        total_s = (tr[1] - tr[0]) * 1e-9 if tr is not None else None
        self.log.info(f'replaying {self.bag}: {self.total} messages on {len(self.topics)} topics'
                      + (f', {total_s:.1f} s' if total_s is not None else '')
                      + (f' at rate {rate:g}' if rate > 0 else ' as fast as possible')
                      + (' (loop)' if self.loop else ''))
        start_wall = self._now()
        next_progress = start_wall + PROGRESS_PERIOD_S
        while ok():
            sent, next_progress = self._play_once(ok, start_wall, next_progress)
            if not self.loop or not ok():
                break
            if sent == 0:   # the metadata promised messages, the files hold none
                self.log.warning(f'{self.bag}: a pass sent no message: not looping')
                break
            self.log.info('end of recording: looping')
        self._wait_acked(5.0)
        self._progress(start_wall, 0.0 if tr is None else (tr[1] - tr[0]) * 1e-9)
        self.log.info('replay finished')
        return self.sent

    def close(self) -> None:
        self.reader.close()


def _declare_parameters(node) -> None:
    from rcl_interfaces.msg import ParameterDescriptor as D
    # numbers accept both 'rate:=0' and 'rate:=0.5'
    num = {'dynamic_typing': True}
    node.declare_parameter('bag', '', D(description='The bag: a directory with metadata.yaml, '
                                        'a .mcap or a .db3 file (path; default empty)'))
    node.declare_parameter('rate', 1.0, D(description='Speed factor; 0 = as fast as the '
                                          'subscribers take the messages. Default 1.0', **num))
    node.declare_parameter('loop', False, D(description='Restart after the last message. '
                                            'Default false'))
    node.declare_parameter('topics', [], D(description='Topics to replay; empty = all (a '
                                           'recorded /clock never). Default []', **num))
    node.declare_parameter('clock', False, D(
        description='Publish /clock (rosgraph_msgs/Clock) from the log times at clock_rate, '
                    'through gaps too (bool; as rosbag2 --clock). Default false'))
    node.declare_parameter('clock_rate', DEFAULT_CLOCK_RATE, D(
        description='Rate of /clock with clock:=true (Hz, > 0; rosbag2 default). Default 40.0',
        **num))
    node.declare_parameter('wait_for_subscribers', 5.0, D(
        description='Before the first message wait up to this long (s) until every replayed '
                    'topic listed in wait_for_topics has a subscriber and every subscriber '
                    'the ROS graph shows on a replayed topic is matched (none of either: the '
                    'first subscriber on any replayed topic); topics nobody subscribes to '
                    'are not waited for; 0 = do not wait. Default 5.0', **num))
    node.declare_parameter('wait_for_topics', list(DEFAULT_WAIT_FOR_TOPICS), D(
        description='Replayed topics that must have a subscriber before the first message '
                    '(names not in the bag are ignored; see wait_for_subscribers). Default '
                    '[/cdpr/joint_states]', **num))


def main(args=None) -> int:
    import rclpy
    from rclpy.exceptions import ParameterException
    from rclpy.executors import ExternalShutdownException

    try:
        rclpy.init(args=args)
    except Exception as exc:  # bad --ros-args
        return _fail(f'cannot start: {exc}')
    node = None
    replayer = None
    code = 0
    try:
        node = rclpy.create_node(NODE_NAME)
        _declare_parameters(node)
        p = node.get_parameter
        try:
            replayer = Replayer(
                node, str(p('bag').value or ''), float(p('rate').value), bool(p('loop').value),
                topic_list(p('topics').value, 'topics'), bool(p('clock').value),
                float(p('wait_for_subscribers').value), float(p('clock_rate').value),
                topic_list(p('wait_for_topics').value, 'wait_for_topics'))
        except (TypeError, ValueError) as exc:
            raise ReplayError(f'bad parameter: {exc}') from None
        replayer.run(rclpy.ok)
    except ReplayError as exc:
        code = _fail(str(exc))
    except ParameterException as exc:
        code = _fail(f'bad parameter: {exc}')
    except (bags.BagError, mcap_io.McapIOError) as exc:
        code = _fail(str(exc))
    except (KeyboardInterrupt, ExternalShutdownException):
        code = 0
    except Exception as exc:  # a failing publish after SIGINT shut the context down
        if rclpy.ok():
            code = _fail(f'{exc.__class__.__name__}: {exc}')
    finally:
        if replayer is not None:
            replayer.close()
        try:
            if node is not None:
                node.destroy_node()
            if rclpy.ok():
                rclpy.shutdown()
        except Exception:
            pass
    return code


if __name__ == '__main__':
    sys.exit(main())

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

Parameters: ``bag``, ``rate`` (1.0), ``loop`` (false), ``topics`` ([] = all),
``clock`` (true: /clock from log time), ``wait_for_subscribers`` (5.0 s).

Exit codes: 0 after the last message (or on SIGINT), 2 on a bad bag /
unloadable type / bad parameter (one error line naming the file, no traceback).
"""
from __future__ import annotations

import sys
import time

from cdpr_msgs_py import bags, mcap_io

NODE_NAME = 'cdpr_replay'
FALLBACK_DEPTH = 1000
#: rate 0: wait for acknowledgement after this many messages per publisher.
ACK_BATCH = 200
#: After every replayed topic got a subscriber: let the other side finish matching.
MATCH_GRACE_S = 0.3
#: Minimum log-time spacing of /clock messages (ns).
CLOCK_MIN_PERIOD_NS = 1_000_000
PROGRESS_PERIOD_S = 1.0


#: Exit code of a user-facing error (bad bag, type or parameter).
EXIT_ERROR = 2


class ReplayError(Exception):
    """A fatal, user-facing problem: printed as one line, exit code EXIT_ERROR."""


def _fail(message: str) -> int:
    print(f'[{NODE_NAME}] error: {message}', file=sys.stderr, flush=True)
    return EXIT_ERROR


def _publisher_qos(topic: bags.TopicInfo, rate: float):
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


class Replayer:
    """Everything but the ROS parameter handling (kept testable)."""

    def __init__(self, node, bag: str, rate: float, loop: bool, topics: list[str],
                 clock: bool, wait_for_subscribers: float):
        if not bag:
            raise ReplayError("parameter 'bag' is empty: give the bag (directory, .mcap or "
                              '.db3), e.g. -p bag:=recordings/run.mcap')
        if not (rate >= 0.0) or rate != rate or rate == float('inf'):
            raise ReplayError(f"parameter 'rate' must be >= 0 (got {rate})")
        self.node = node
        self.log = node.get_logger()
        self.rate = float(rate)
        self.loop = bool(loop)
        self.wait_for_subscribers = max(0.0, float(wait_for_subscribers))
        try:
            self.reader = bags.open_bag(bag)
        except bags.BagError as exc:
            raise ReplayError(str(exc)) from None
        self.bag = bag
        by_topic = dict(self.reader.topics)
        if topics:
            missing = [t for t in topics if t not in by_topic]
            for t in missing:
                self.log.warning(f'topic {t} is not in {bag}; recorded topics: '
                                 f'{", ".join(sorted(by_topic)) or "none"}')
            selected = [by_topic[t] for t in dict.fromkeys(topics) if t in by_topic]
            if not selected:
                raise ReplayError(f'{bag}: none of the requested topics {topics} is recorded '
                                  f'(recorded: {", ".join(sorted(by_topic)) or "none"})')
        else:
            selected = list(by_topic.values())
        usable = []
        for c in selected:
            if c.serialization_format != mcap_io.MESSAGE_ENCODING:
                self.log.warning(f'{bag}: topic {c.name} has serialization format '
                                 f'{c.serialization_format!r}, not cdr: skipped')
                continue
            if '/srv/' in c.type_name or '/action/' in c.type_name:
                # service / action introspection events: ros2 bag play skips them by default
                self.log.warning(f'{bag}: topic {c.name} records {c.type_name} events: skipped')
                continue
            usable.append(c)
        if not usable:
            raise ReplayError(f'{bag}: no cdr message topic to replay')
        classes, unloadable = {}, []
        for c in usable:
            try:
                classes[c.name] = bags.message_class(c.type_name)
            except mcap_io.McapIOError as exc:
                if topics:  # asked for by name: that is an error
                    raise ReplayError(f'{bag}: topic {c.name}: {exc}') from None
                unloadable.append(f'topic {c.name}: {exc}')
        if not classes:
            raise ReplayError(f'{bag}: no topic with a loadable message type: '
                              + '; '.join(unloadable))
        for reason in unloadable:  # replay the others, as ros2 bag play does
            self.log.warning(f'{bag}: {reason}: skipped')
        usable = [c for c in usable if c.name in classes]
        self.channels = usable
        self.topics = [c.name for c in usable]
        self.total = sum(c.message_count for c in usable)
        self.publishers = {}
        for c in usable:
            qos = _publisher_qos(c, self.rate)
            self.publishers[c.name] = node.create_publisher(classes[c.name], c.name, qos)
        self.clock_pub = None
        if clock:
            from cdpr_msgs_py import qos as cqos
            from rosgraph_msgs.msg import Clock
            self.clock_pub = node.create_publisher(Clock, '/clock', cqos.CLOCK)
            self._clock_msg = Clock()
        self.sent = 0

    # -- helpers --------------------------------------------------------------
    def _wait_for_subscribers(self, ok) -> None:
        if self.wait_for_subscribers <= 0:
            return
        deadline = time.monotonic() + self.wait_for_subscribers
        while ok():
            waiting = [t for t, p in self.publishers.items() if p.get_subscription_count() == 0]
            if not waiting:
                time.sleep(MATCH_GRACE_S)
                return
            if time.monotonic() >= deadline:
                self.log.warning(f'no subscriber after {self.wait_for_subscribers:g} s on: '
                                 f'{", ".join(waiting)}; replaying anyway')
                return
            time.sleep(0.02)

    def _publish_clock(self, log_time: int) -> None:
        c = self._clock_msg.clock
        c.sec, c.nanosec = divmod(int(log_time), 1_000_000_000)
        self.clock_pub.publish(self._clock_msg)

    def _wait_acked(self, timeout_s: float) -> None:
        from rclpy.duration import Duration
        for p in self.publishers.values():
            try:
                p.wait_for_all_acked(Duration(seconds=timeout_s))
            except Exception:
                pass

    def _progress(self, start_wall: float, log_span: float) -> None:
        total = self.total if self.total is not None else '?'
        self.log.info(f'{self.sent}/{total} messages, {time.monotonic() - start_wall:.1f} s '
                      f'elapsed, {log_span:.1f} s of recording')

    # -- main loop ------------------------------------------------------------
    def run(self, ok) -> int:
        """Replay (forever if loop); returns the number of messages sent."""
        self._wait_for_subscribers(ok)
        rate = self.rate
        total_s = None
        tr = self.reader.time_range
        if tr is not None:
            total_s = (tr[1] - tr[0]) * 1e-9
        self.log.info(f'replaying {self.bag}: {self.total if self.total is not None else "?"} '
                      f'messages on {len(self.topics)} topics'
                      + (f', {total_s:.1f} s' if total_s is not None else '')
                      + (f' at rate {rate:g}' if rate > 0 else ' as fast as possible')
                      + (' (loop)' if self.loop else ''))
        start_wall = time.monotonic()
        next_progress = start_wall + PROGRESS_PERIOD_S
        since_ack = 0
        while True:
            t_first = None
            pass_start = time.monotonic()
            last_clock = None
            log_span = 0.0
            for rec in self.reader.messages(self.topics):
                if not ok():
                    return self.sent
                if t_first is None:
                    t_first = rec.log_time
                log_span = (rec.log_time - t_first) * 1e-9
                if rate > 0:
                    deadline = pass_start + log_span / rate
                    while True:
                        now = time.monotonic()
                        if now >= deadline or not ok():
                            break
                        time.sleep(min(deadline - now, 0.05))
                    if not ok():
                        return self.sent
                if self.clock_pub is not None and (
                        last_clock is None or rec.log_time - last_clock >= CLOCK_MIN_PERIOD_NS):
                    self._publish_clock(rec.log_time)
                    last_clock = rec.log_time
                self.publishers[rec.topic].publish(rec.data)
                self.sent += 1
                if rate == 0:
                    since_ack += 1
                    if since_ack >= ACK_BATCH:
                        self._wait_acked(5.0)
                        since_ack = 0
                now = time.monotonic()
                if now >= next_progress:
                    self._progress(start_wall, log_span)
                    next_progress = now + PROGRESS_PERIOD_S
            if not self.loop:
                break
            self.log.info('end of recording: looping')
        self._wait_acked(5.0)
        self._progress(start_wall, log_span)
        self.log.info('replay finished')
        return self.sent

    def close(self) -> None:
        self.reader.close()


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
        from rcl_interfaces.msg import ParameterDescriptor
        d = ParameterDescriptor
        node.declare_parameter('bag', '', d(description='The bag: a directory with metadata.yaml, '
                                            'a .mcap or a .db3 file (default empty)'))
        # numbers accept both 'rate:=0' and 'rate:=0.5'
        node.declare_parameter('rate', 1.0, d(description='Speed factor; 0 = as fast as possible',
                                              dynamic_typing=True))
        node.declare_parameter('loop', False, d(description='Restart after the last message'))
        node.declare_parameter('topics', [], d(description='Topics to replay; empty = all',
                                               dynamic_typing=True))
        node.declare_parameter('clock', True, d(description='Publish /clock from log time'))
        node.declare_parameter('wait_for_subscribers', 5.0,
                               d(description='Wait this long (s) for subscribers first',
                                 dynamic_typing=True))
        p = node.get_parameter
        rate = p('rate').value
        wait = p('wait_for_subscribers').value
        raw_topics = p('topics').value or []
        if isinstance(raw_topics, str):  # topics:=/a or topics:='/a,/b'
            raw_topics = raw_topics.split(',')
        if not all(isinstance(t, str) for t in raw_topics):
            raise ReplayError(
                f"parameter 'topics' must be a list of topic names, not {raw_topics!r}")
        topics = [t.strip() for t in raw_topics if t.strip()]
        try:
            replayer = Replayer(node, str(p('bag').value or ''), float(rate),
                                bool(p('loop').value), topics, bool(p('clock').value),
                                float(wait))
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

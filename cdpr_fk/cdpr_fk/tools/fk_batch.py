"""
cdpr_fk_batch: fk_node's processing over a recorded bag, offline, without DDS.

``cdpr_fk_batch --robot R.yaml --bag IN --out OUT_DIR [--topic NAME:=/recorded/topic ...]
[--no-covariance] [--overwrite] [--report-dir DIR] [--ros-args -p name:=value ...
--params-file F]``

Every message of ``IN`` (any bag form replay_node reads) goes, in log-time
order, through fk_node's own processor (:class:`~cdpr_fk.nodes.fk_processor.FkProcessor`:
the same FkConfig defaults and parameters, estimator, warm start, rejections)
and ``OUT_DIR`` gets a rosbag2 bag directory (metadata.yaml + MCAP, written by
rosbags) with every input message and what fk_node publishes for it, at the
input's log time. Same inputs in the same order: the same poses, bit for bit.
Usage, outputs, throughput and memory: ``docs/fk_batch.md``.

Fast path (the solve is ~10 us; everything else has to fit beside it): the
processor reads and fills plain ``__slots__`` messages instead of rclpy's
(:mod:`cdpr_msgs_py.fast_cdr`: CDR decoded straight into them, the encoder
positions as numpy views of the recorded bytes; outputs packed into
preallocated exact-CDR templates), the bag is streamed
(:mod:`cdpr_msgs_py.bags`) and written through rosbags' writer with the
per-message record packing done in one call (:mod:`cdpr_msgs_py.bag_writer`).

Exit 0; a bad bag, robot file, parameter or output path: one error line on
stderr, exit 2 and no output directory (the bag is built beside ``OUT_DIR``
and renamed at the end).
"""
from __future__ import annotations

import argparse
from collections import Counter
from dataclasses import dataclass, field
import os
from pathlib import Path
import sys
import time

# One core, as the throughput is measured: BLAS threads only add overhead to 6x6 solves.
os.environ.setdefault('OPENBLAS_NUM_THREADS', '1')
os.environ.setdefault('OMP_NUM_THREADS', '1')

PROG = 'cdpr_fk_batch'
EXIT_BAD_INPUT = 2
EXIT_INTERRUPTED = 130
#: fk_node's namespace in the recordings: inputs are read from, outputs written to it.
NAMESPACE = '/cdpr'
#: fk_node's inputs: name (as --topic takes it) -> message type.
INPUT_TYPES = {
    'joint_states': 'sensor_msgs/msg/JointState',
    'gravity_wrench': 'geometry_msgs/msg/WrenchStamped',
    'imu': 'sensor_msgs/msg/Imu',
    'measured_tensions': 'sensor_msgs/msg/JointState',
}
#: Messages between two looks at the clock for the progress bar (a power of two, minus 1).
PROGRESS_MASK = 4095


class BatchError(Exception):
    """Bad input (bag, robot file, parameter, output path): the one error line, exit 2."""


# ------------------------------------------------------------------ command line
def _split_ros_args(argv: list[str]) -> tuple[list[str], list[str]]:
    """Return (tool arguments, ROS arguments): ``--ros-args ...`` up to ``--`` or the end."""
    tool, ros = [], []
    inside = False
    for arg in argv:
        if arg == '--ros-args':
            inside = True
        elif inside and arg == '--':
            inside = False
        elif inside:
            ros.append(arg)
        else:
            tool.append(arg)
    return tool, ros


def parse_ros_args(ros: list[str]) -> tuple[list[str], list[str]]:
    """Return (params files, ``name:=value`` overrides) of the ROS arguments (BatchError)."""
    files, overrides = [], []
    it = iter(ros)
    for arg in it:
        if arg in ('-p', '--param', '--params-file'):
            value = next(it, None)
            if value is None:
                raise BatchError(f'--ros-args {arg}: missing its value')
            (files if arg == '--params-file' else overrides).append(value)
        else:
            raise BatchError(f'--ros-args {arg}: not supported here (only -p name:=value and '
                             '--params-file FILE)')
    return files, overrides


class _Parser(argparse.ArgumentParser):
    """Parse like argparse, with a usage error as one line (BatchError, exit 2)."""

    def error(self, message):
        raise BatchError(f'{message} (see {PROG} --help)')


def parse_args(argv=None) -> argparse.Namespace:
    """Parse the command line; ``ros_params_files`` and ``ros_overrides`` from --ros-args."""
    argv = list(sys.argv[1:] if argv is None else argv)
    tool, ros = _split_ros_args(argv)
    p = _Parser(
        prog=PROG, description="Run fk_node's processing over a bag offline (docs/fk_batch.md).")
    p.add_argument('--robot', required=True,
                   help='robot description YAML (or a packaged robot name); wins over the '
                        'robot_description parameter')
    p.add_argument('--bag', required=True, help='input bag (any form replay_node reads)')
    p.add_argument('--out', required=True, help='output bag directory (must not exist)')
    p.add_argument('--topic', action='append', default=[], metavar='NAME:=/recorded/topic',
                   help='read an fk_node input from another recorded topic (NAME: '
                        f'{", ".join(INPUT_TYPES)}); repeatable')
    p.add_argument('--no-covariance', action='store_true',
                   help='do not compute or write platform_pose_with_covariance (faster)')
    p.add_argument('--overwrite', action='store_true',
                   help='replace OUT_DIR if it is a bag directory (or empty)')
    p.add_argument('--report-dir', default=None,
                   help="score the result against the bag's truth topics as compare_node "
                        'does (summary.json, samples.csv, figures)')
    p.add_argument('--report-param', dest='report_params', action='append', default=[],
                   metavar='NAME:=VALUE',
                   help='a compare_node scoring parameter for --report-dir (stamp_tolerance, '
                        'max_gap, outlier_threshold, registration.*); repeatable')
    progress = p.add_mutually_exclusive_group()
    progress.add_argument('--progress', dest='progress', action='store_true', default=None,
                          help='draw the progress bar on stderr (default: when it is a terminal)')
    progress.add_argument('--no-progress', dest='progress', action='store_false')
    p.add_argument('--verbose', action='store_true',
                   help="print every warning of fk_node's processor (default: the first of "
                        'each kind)')
    args = p.parse_args(tool)
    args.ros_params_files, args.ros_overrides = parse_ros_args(ros)
    return args


def input_topics(mappings: list[str]) -> dict[str, str]:
    """Return {input name: recorded topic} with the ``--topic NAME:=/topic`` mappings applied."""
    topics = {name: f'{NAMESPACE}/{name}' for name in INPUT_TYPES}
    for text in mappings:
        name, sep, topic = text.partition(':=')
        name = name.strip()
        if name.startswith(NAMESPACE + '/'):
            name = name[len(NAMESPACE) + 1:]
        if not sep or not topic.strip():
            raise BatchError(f'--topic {text!r}: expected NAME:=/recorded/topic')
        if name not in INPUT_TYPES:
            raise BatchError(f'--topic {text!r}: {name!r} is not an fk_node input (one of '
                             f'{", ".join(INPUT_TYPES)})')
        topic = topic.strip()
        topics[name] = topic if topic.startswith('/') else f'{NAMESPACE}/{topic}'
    return topics


def output_topics() -> dict[str, str]:
    """Return {output name: topic} of what the batch writes (fk_node's, under /cdpr)."""
    from cdpr_msgs_py import topics
    return {name: f'{NAMESPACE}/{name}' for name in (
        topics.PLATFORM_POSE, topics.CABLE_TENSIONS, topics.PLATFORM_POSE_WITH_COVARIANCE,
        topics.PLATFORM_ODOMETRY)}


# ------------------------------------------------------------------ set-up
def load_robot_arg(text: str):
    """Return the Robot of ``--robot`` (a path, or a packaged robot name); BatchError."""
    from cdpr_fk.robot import load_robot, packaged_robot_path, RobotFileError
    path = Path(text).expanduser()
    try:
        if not path.exists() and path.suffix == '' and '/' not in text:
            path = packaged_robot_path(text)
        return load_robot(path)
    except RobotFileError as exc:
        raise BatchError(f'robot file: {exc}') from None


def make_processor(robot, args, log):
    """Return fk_node's processor with the configuration of --ros-args (BatchError)."""
    from cdpr_fk.nodes.fk_config import config_from_arguments, ConfigError
    from cdpr_fk.nodes.fk_processor import FkProcessor
    try:
        config = config_from_arguments(args.ros_params_files, args.ros_overrides, NAMESPACE)
        config = config.with_values({'robot_description': str(robot.source)})
        processor = FkProcessor(robot, config, log=log)
    except ConfigError as exc:
        raise BatchError(str(exc)) from None
    except Exception as exc:      # e.g. a solver setting out of range (fk_node's wording)
        raise BatchError(f'bad configuration: {type(exc).__name__}: {exc}') from None
    return processor


class PlainOutputs:
    """
    The processor's output messages replaced by plain ones with CDR templates (fast_cdr).

    fk_node's processor fills ``pose_msg``, ``tension_msg``, ``pose_cov_msg``
    and (rigid_body) ``odometry_msg`` in place by attribute: the plain
    messages take the same assignments, the encoders turn them into bytes.
    """

    def __init__(self, processor):
        from cdpr_msgs_py import fast_cdr
        robot = processor.robot
        self.pose = fast_cdr.PoseStampedEncoder(robot.base_frame)
        self.tensions = fast_cdr.JointStateEncoder(processor.cable_names, robot.base_frame)
        self.covariance = fast_cdr.PoseWithCovarianceStampedEncoder(self.pose.msg)
        processor.pose_msg = self.pose.msg
        processor.tension_msg = self.tensions.msg
        processor.pose_cov_msg = self.covariance.msg
        self.odometry = None
        if processor.estimator.provides_twist:
            self.odometry = fast_cdr.OdometryEncoder(self.pose.msg, robot.platform_frame)
            processor.odometry_msg = self.odometry.msg


class Log:
    """The processor's log: warnings on stderr, the first of each kind (all with verbose)."""

    def __init__(self, verbose: bool, progress: 'Progress | None' = None):
        self.verbose = verbose
        self.progress = progress
        self.counts: Counter[str] = Counter()

    def __call__(self, level: str, key: str, text: str) -> None:
        if level == 'info' and not self.verbose:
            return
        self.counts[key] += 1
        if self.verbose or self.counts[key] == 1:
            if self.progress is not None:
                self.progress.clear()
            print(f'{PROG}: {level}: {text}', file=sys.stderr, flush=True)

    def suppressed(self) -> int:
        """Return how many warnings were not printed."""
        return 0 if self.verbose else sum(n - 1 for n in self.counts.values())


class Progress:
    """A one-line progress bar on stderr (redrawn at most every ``period`` s)."""

    def __init__(self, total: int, enabled: bool, stream=None, period: float = 0.25):
        self.total = max(1, int(total))
        self.enabled = enabled
        self.stream = stream or sys.stderr
        self.period = period
        self.started = time.perf_counter()
        self._next = self.started
        self._drawn = False

    def update(self, done: int, force: bool = False) -> None:
        """Redraw for ``done`` messages read (if enabled and due)."""
        if not self.enabled:
            return
        now = time.perf_counter()
        if now < self._next and not force:
            return
        self._next = now + self.period
        frac = min(1.0, done / self.total)
        rate = done / max(now - self.started, 1e-9)
        eta = (self.total - done) / rate if rate > 0 else float('nan')
        bar = '#' * int(30 * frac)
        self.stream.write(f'\r[{bar:<30}] {100 * frac:5.1f} % {done}/{self.total} messages '
                          f'{rate:,.0f}/s ETA {max(eta, 0.0):.0f} s ')
        self.stream.flush()
        self._drawn = True

    def clear(self) -> None:
        """Erase the bar (before another line is printed)."""
        if self._drawn:
            self.stream.write('\r\x1b[2K')
            self.stream.flush()
            self._drawn = False


# ------------------------------------------------------------------ the run
@dataclass
class BatchResult:
    """What a run did (counts of the processor and of the bag; seconds of wall time)."""

    out: Path
    messages: int = 0
    inputs: Counter = field(default_factory=Counter)     # input name -> messages handled
    poses: int = 0
    covariances: int = 0
    odometry: int = 0
    rejected: Counter = field(default_factory=Counter)   # '<input> <reason>' -> count
    failed: Counter = field(default_factory=Counter)     # solve status -> count
    not_copied: tuple = ()                               # recorded topics replaced by outputs
    seconds: float = 0.0                                 # wall time of the message loop
    cpu_seconds: float = 0.0                             # CPU time of this process in it
    report: dict | None = None

    def line(self) -> str:
        """Return the last line: messages, poses, rejections by reason, messages per second."""
        def counts(c: Counter) -> str:
            return ', '.join(f'{k} {v}' for k, v in sorted(c.items())) or 'none'
        js = self.inputs.get('joint_states', 0)
        rate = self.messages / self.seconds if self.seconds > 0 else float('nan')
        js_rate = js / self.seconds if self.seconds > 0 else float('nan')
        return (f'{PROG}: {self.messages} messages ({counts(self.inputs)}), {self.poses} poses, '
                f'{self.covariances} covariances; rejected: {counts(self.rejected)}; failed: '
                f'{counts(self.failed)}; {self.seconds:.2f} s (cpu {self.cpu_seconds:.2f} s), '
                f'{rate:,.0f} messages/s ({js_rate:,.0f} joint_states/s) -> {self.out}')


def _check_input_types(bag, topics: dict[str, str]) -> None:
    js = topics['joint_states']
    if js not in bag.topics:
        raise BatchError(f'{bag.path}: no {js} topic (joint_states input; topics: '
                         f'{", ".join(sorted(bag.topics)) or "none"}; map it with --topic '
                         'joint_states:=/your/topic)')
    for name, topic in topics.items():
        info = bag.topics.get(topic)
        if info is not None and info.type_name != INPUT_TYPES[name]:
            raise BatchError(f'{bag.path}: {topic} ({name} input) is {info.type_name}, '
                             f'not {INPUT_TYPES[name]}')


def _connections(writer, bag, processor, want_covariance: bool):
    """Add the topics; return ({recorded topic: connection}, outputs' connections, replaced)."""
    from cdpr_msgs_py import qos
    outputs = output_topics()
    replaced = tuple(t for t in bag.topics if t in outputs.values())
    copies = {}
    for topic, info in bag.topics.items():
        if topic not in replaced:
            copies[topic] = writer.add_topic(topic, info.type_name, info.offered_qos or None,
                                             info.definition)
    add = writer.add_topic
    conns = {'pose': add(outputs['platform_pose'], 'geometry_msgs/msg/PoseStamped',
                         [qos.OUTPUT]),
             'tensions': add(outputs['cable_tensions'], 'sensor_msgs/msg/JointState',
                             [qos.OUTPUT])}
    if want_covariance:
        conns['covariance'] = add(outputs['platform_pose_with_covariance'],
                                  'geometry_msgs/msg/PoseWithCovarianceStamped', [qos.OUTPUT])
    if processor.estimator.provides_twist:
        conns['odometry'] = add(outputs['platform_odometry'], 'nav_msgs/msg/Odometry',
                                [qos.OUTPUT])
    return copies, conns, replaced


def process(bag, writer, processor, topics: dict[str, str], progress: Progress,
            result: BatchResult, sink=None) -> None:
    """
    Run the message loop: copy every message, feed fk_node's inputs, write the outputs.

    ``sink`` (a :class:`~cdpr_fk.tools.fk_batch_report.ReportSink`), when
    given, also receives every published output (``sink.fk``) and every
    other recorded message (``sink.recorded``).
    """
    from cdpr_msgs_py import fast_cdr
    copies, conns, result.not_copied = _connections(writer, bag, processor,
                                                    processor.want_covariance)
    outputs = PlainOutputs(processor)
    write = writer.write
    decode_js = fast_cdr.JointStateDecoder().decode
    decode_tensions = fast_cdr.JointStateDecoder().decode
    handle_js = processor.handle_joint_state
    kinds = {topics['joint_states']: 1, topics['gravity_wrench']: 2, topics['imu']: 3,
             topics['measured_tensions']: 4}
    handlers = {2: (processor.handle_wrench, fast_cdr.decode_wrench_stamped),
                3: (processor.handle_imu, fast_cdr.decode_imu),
                4: (processor.handle_tensions, decode_tensions)}
    pose_conn, tension_conn = conns['pose'], conns['tensions']
    cov_conn, odo_conn = conns.get('covariance'), conns.get('odometry')
    encode_pose, encode_tensions = outputs.pose.encode, outputs.tensions.encode
    encode_cov = outputs.covariance.encode
    encode_odo = outputs.odometry.encode if outputs.odometry is not None else None
    counts = [0, 0, 0, 0, 0]
    poses = covariances = odometry = 0
    n = 0
    topic = ''
    log_time = 0
    try:
        for topic, _, log_time, data in bag.messages():
            n += 1
            if not n & PROGRESS_MASK:
                progress.update(n)
            conn = copies.get(topic)
            if conn is not None:
                write(conn, log_time, data)
            kind = kinds.get(topic)
            if kind == 1:
                counts[1] += 1
                if handle_js(decode_js(data)) is None:
                    continue
                poses += 1
                pose_cdr = encode_pose()
                write(pose_conn, log_time, pose_cdr)
                write(tension_conn, log_time, encode_tensions())
                if cov_conn is not None and processor.covariance_ok:
                    covariances += 1
                    write(cov_conn, log_time, encode_cov(pose_cdr))
                if encode_odo is not None and processor.odometry_ok:
                    odometry += 1
                    write(odo_conn, log_time, encode_odo())
                if sink is not None:
                    sink.fk(log_time, processor)
            elif kind is not None:
                counts[kind] += 1
                handle, decode = handlers[kind]
                handle(decode(data))
            if sink is not None and kind != 1:
                sink.recorded(topic, log_time, data)
        progress.update(n, force=True)
    except fast_cdr.CdrError as exc:
        raise BatchError(f'{bag.path}: {topic} message at log time {log_time} ns: {exc}') \
            from None
    finally:
        progress.clear()
    result.messages = n
    names = list(INPUT_TYPES)
    result.inputs = Counter({names[k - 1]: counts[k] for k in range(1, 5) if counts[k]})
    result.poses, result.covariances, result.odometry = poses, covariances, odometry


def _collect_counts(processor, result: BatchResult) -> None:
    for reason, count in processor.rejected.items():
        result.rejected[reason] += count
    for counters in (processor.imu_input, processor.tension_input):
        for reason, count in counters.rejected.items():
            result.rejected[f'{counters.label} {reason}'] += count
    result.failed.update(processor.estimator.failed)


def run(args: argparse.Namespace, log: Log | None = None) -> BatchResult:
    """Run one batch (BatchError for bad input); the output bag exists when it returns."""
    from cdpr_msgs_py import bags
    from cdpr_msgs_py.bag_writer import BagWriteError, BagWriter
    from cdpr_msgs_py.mcap_io import McapIOError
    topics = input_topics(args.topic)
    robot = load_robot_arg(args.robot)
    log = log or Log(args.verbose)
    processor = make_processor(robot, args, log)
    processor.want_covariance = not args.no_covariance
    result = BatchResult(out=Path(args.out))
    try:
        with bags.open_bag(args.bag) as bag:
            _check_input_types(bag, topics)
            processor.estimator.warm_up()     # compile or load the kernels first, as fk_node
            progress = Progress(bag.message_count, sys.stderr.isatty() if args.progress is None
                                else args.progress)
            log.progress = progress
            sink = None
            if args.report_dir is not None:
                from cdpr_fk.tools.fk_batch_report import ReportSink
                sink = ReportSink(robot, args)
            started, cpu = time.perf_counter(), time.process_time()
            with BagWriter(args.out, overwrite=args.overwrite) as writer:
                process(bag, writer, processor, topics, progress, result, sink)
            result.seconds = time.perf_counter() - started
            result.cpu_seconds = time.process_time() - cpu
    except bags.BagError as exc:
        raise BatchError(str(exc)) from None
    except (BagWriteError, McapIOError) as exc:
        raise BatchError(str(exc)) from None
    _collect_counts(processor, result)
    if sink is not None:
        sink.finish(processor)
        result.report = sink.write_report(args.report_dir)
    return result


def main(argv=None) -> int:
    """Console script ``cdpr_fk_batch``; returns the exit code (0, 2 bad input, 130 SIGINT)."""
    try:
        args = parse_args(argv)
    except BatchError as exc:
        print(f'{PROG}: error: {exc}', file=sys.stderr)
        return EXIT_BAD_INPUT
    except SystemExit as exc:     # --help
        return int(exc.code or 0)
    try:
        result = run(args)
    except BatchError as exc:
        print(f'{PROG}: error: {exc}', file=sys.stderr)
        return EXIT_BAD_INPUT
    except KeyboardInterrupt:
        print(f'{PROG}: interrupted: no output written', file=sys.stderr)
        return EXIT_INTERRUPTED
    except Exception as exc:      # a bug: still one line, and no output (the bag was aborted)
        print(f'{PROG}: internal error: {type(exc).__name__}: {exc}', file=sys.stderr)
        return 1
    print(result.line(), flush=True)
    return 0


if __name__ == '__main__':
    sys.exit(main())

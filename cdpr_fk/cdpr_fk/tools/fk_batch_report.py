"""
``cdpr_fk_batch --report-dir``: compare_node's report of the batch's output, without a replay.

compare_node's own code does the scoring: its parameters are validated by
:func:`cdpr_fk.nodes.compare_node.lab_settings`, the messages go to the
handlers of :func:`~cdpr_fk.nodes.compare_node.message_handlers` (the ones
its subscriptions call) into its :class:`~cdpr_fk.report_collector.Collector`,
and :func:`~cdpr_fk.nodes.compare_node.write_report` writes ``summary.json``,
``samples.csv`` and the figures and prints the table. The FK outputs are
handed over as the processor fills them; the truth topics of the bag
(``/laser_tracker/pose``, ``/load_cells/tensions``, ``/laser_tracker/twist``)
are deserialized with rclpy, as compare_node receives them; fk_node's status
(``/diagnostics``, which tells compare_node the dynamics model) is given
once at the end.

compare_node's parameters come from the ``cdpr_compare`` sections of the
``--params-file`` files (names compare_node does not declare are ignored
there, as rclpy ignores them) and from ``--report-param name:=value``; its
``robot_description`` is ``--robot`` and ``report_dir`` is ``--report-dir``.
"""
from __future__ import annotations

from pathlib import Path
import sys

#: compare_node's parameters that the batch sets itself.
SET_BY_THE_BATCH = ('report_dir', 'robot_description', 'expected_samples', 'idle_timeout')


class _Warnings:
    """compare_node's ``log.warning`` on stderr (the throttle is ignored: one run)."""

    def __init__(self, prog: str):
        self.prog = prog
        self.seen: set[str] = set()

    def warning(self, text: str, throttle_duration_sec: float = 0.0) -> None:
        """Print ``text`` once."""
        if text not in self.seen:
            self.seen.add(text)
            print(f'{self.prog}: report: warning: {text}', file=sys.stderr, flush=True)


def compare_values(params_files, overrides) -> dict:
    """Return compare_node's parameter values of the files and ``name:=value`` overrides."""
    from cdpr_fk.nodes import compare_node
    from cdpr_fk.nodes.fk_config import parse_override, read_params_file
    from cdpr_fk.tools.fk_batch import BatchError, NAMESPACE
    values = {}
    try:
        for path in params_files:
            values.update({k: v for k, v in read_params_file(
                path, node_name=compare_node.NODE_NAME, namespace=NAMESPACE).items()
                if k in compare_node.DEFAULTS})
        for text in overrides:
            name, value = parse_override(text)
            if name not in compare_node.DEFAULTS or name in SET_BY_THE_BATCH:
                raise BatchError(f'--report-param {text!r}: {name!r} is not a compare_node '
                                 'scoring parameter (known: ' + ', '.join(
                                     n for n in compare_node.DEFAULTS
                                     if n not in SET_BY_THE_BATCH) + ')')
            values[name] = value
    except ValueError as exc:     # fk_config.ConfigError: the file or the override
        raise BatchError(str(exc)) from None
    return values


class ReportSink:
    """
    Feed compare_node's collector with the batch's outputs and the bag's truth messages.

    ``ReportSink(robot, args)`` (``args.ros_params_files``,
    ``args.report_params``): BatchError for a bad compare_node parameter.
    """

    def __init__(self, robot, args):
        from cdpr_fk.kinetostatics import KinetostaticModel
        from cdpr_fk.nodes import compare_node
        from cdpr_fk.tools.fk_batch import BatchError, PROG
        from cdpr_msgs_py import topics
        values = compare_values(args.ros_params_files, args.report_params)
        try:
            lab = compare_node.lab_settings(values)
            tolerance = float(values.get('stamp_tolerance',
                                         compare_node.DEFAULTS['stamp_tolerance']))
        except (TypeError, ValueError) as exc:
            raise BatchError(f'--report-param: bad parameter: {exc}') from None
        self.robot_path = str(robot.source)
        self.log = _Warnings(PROG)
        self.collector = compare_node.Collector(tolerance, robot.cable_names,
                                                KinetostaticModel(robot), lab)
        handlers = {topic: (cls, handler) for cls, topic, handler in
                    compare_node.message_handlers(self.collector, lambda: None, self.log)}
        self._pose = handlers[topics.PLATFORM_POSE][1]
        self._tensions = handlers[topics.CABLE_TENSIONS][1]
        self._covariance = handlers[topics.PLATFORM_POSE_WITH_COVARIANCE][1]
        self._odometry = handlers[topics.PLATFORM_ODOMETRY][1]
        self._diagnostics = handlers[topics.DIAGNOSTICS][1]
        #: recorded truth topics (absolute names) -> (message class, handler)
        self.truth = {t: h for t, h in handlers.items()
                      if t.startswith('/') and t != topics.DIAGNOSTICS}
        from rclpy.serialization import deserialize_message
        self._deserialize = deserialize_message

    def fk(self, log_time: int, processor) -> None:
        """Take what fk_node's processor just published (pose, tensions, covariance, twist)."""
        self._pose(processor.pose_msg)
        self._tensions(processor.tension_msg)
        if processor.covariance_ok and processor.want_covariance:
            self._covariance(processor.pose_cov_msg)
        if processor.odometry_ok:
            self._odometry(processor.odometry_msg)

    def recorded(self, topic: str, log_time: int, data: bytes) -> None:
        """Take a recorded message (only the truth topics are used)."""
        entry = self.truth.get(topic)
        if entry is not None:
            cls, handler = entry
            try:
                msg = self._deserialize(data, cls)
            except Exception as exc:     # rclpy raises its own types: name the message instead
                from cdpr_msgs_py.fast_cdr import CdrError
                raise CdrError(f'not a {cls.__name__} ({type(exc).__name__}: {exc})') from None
            handler(msg)

    def finish(self, processor) -> None:
        """Give fk_node's status (its dynamics model) as compare_node reads it."""
        from diagnostic_msgs.msg import DiagnosticArray
        self._diagnostics(DiagnosticArray(status=[processor.diagnostic_status()]))

    def write_report(self, report_dir) -> dict:
        """Write the report (compare_node's files and table); return summary.json's content."""
        import json
        from cdpr_fk.nodes import compare_node
        path = Path(report_dir).expanduser()
        compare_node.write_report(self.collector, path, self.robot_path, 0, self.log)
        summary = path / 'summary.json'
        return json.loads(summary.read_text()) if summary.is_file() else {}

"""
compare_node (node name ``cdpr_compare``): score FK output against ground truth.

Subscribes ``platform_pose`` / ``cable_tensions`` /
``platform_pose_with_covariance`` / ``platform_odometry`` (relative: fk_node's
output), the ground truth ``/laser_tracker/pose`` (PoseStamped),
``/laser_tracker/twist`` (TwistStamped, base frame) and
``/load_cells/tensions`` (JointState, effort by cable name), and
``/diagnostics`` (the ``dynamics model`` of fk_node's status). Each FK pose is
compared with the tracker's truth interpolated to its stamp (exact stamps
within ``stamp_tolerance`` as they are), through the ``registration.*``
parameters (tracker frame, target offset, clock), which may be estimated
(fitted on the first half, scored on the second): see
:mod:`cdpr_fk.report_collector` and docs/lab_recordings.md.

It finishes, writes ``summary.json``, ``samples.csv`` and PNG figures to
``report_dir`` and prints the error table on SIGINT, or by itself once
``expected_samples`` FK poses have a truth, or once nothing arrived for
``idle_timeout`` seconds (counted from the start: an empty bag or a wrong
namespace finishes too). Exit codes: 0 report written; 2 fewer than
``expected_samples`` matched (report written); 1 a bad parameter or robot
file (one error line, no report) or a report that could not be written.
A report without matched samples has null errors and a warning line.

The scoring is in :mod:`cdpr_fk.report_collector` and :mod:`cdpr_fk.report`
(pure numpy); this is the adapter.
"""
from __future__ import annotations

import os
from pathlib import Path
import sys
import tempfile
import time

from cdpr_fk import report
from cdpr_fk.registration import GROUPS, Registration, RegistrationError
from cdpr_fk.report_collector import Collector, LabSettings, write_extra_figures
import numpy as np

__all__ = ['Collector', 'LabSettings', 'lab_settings', 'main', 'message_handlers',
           'write_report']

NODE_NAME = 'cdpr_compare'
DEFAULTS = {
    'stamp_tolerance': 1.0e-4,
    'report_dir': 'reports/latest',
    'robot_description': '',
    'expected_samples': 0,
    'idle_timeout': 0.0,
    'max_gap': 0.05,
    'outlier_threshold': 10.0,
    'registration.base_from_tracker': [0.0] * 6,
    'registration.target_offset': [0.0] * 3,
    'registration.clock_offset': 0.0,
    'registration.clock_drift': 0.0,
    'registration.estimate': '',
}
DESCRIPTIONS = {
    'stamp_tolerance': 'Max stamp difference of an exact pair (s). Default 1.0e-4',
    'report_dir': 'Where summary.json, samples.csv, figures go (path). Default reports/latest',
    'robot_description': 'Robot YAML (path); enables the cable-length error. Default empty = '
                         'none',
    'expected_samples': '>0: finish after this many FK poses have a truth, and exit 2 if fewer '
                        'did (count). Default 0 = no expectation',
    'idle_timeout': '>0: finish after this long without messages, counted from the start (s). '
                    'Default 0.0 = never',
    'max_gap': 'Tracker readings further apart bracket no estimate: a dropout (s). Default 0.05',
    'outlier_threshold': 'A scored error above this many robust sigmas (and 0.1 mm) is an '
                         'outlier: counted, left out of the errors (sigmas; 0 = none). '
                         'Default 10.0',
    'registration.base_from_tracker': 'Pose of the tracker frame in the base frame [x, y, z, '
                                      'roll, pitch, yaw] (m, rad). Default identity',
    'registration.target_offset': 'Tracker target on the platform [x, y, z] (m, platform '
                                  'frame), or [x, y, z, roll, pitch, yaw] for a marker body. '
                                  'Default zeros',
    'registration.clock_offset': 'Truth stamp minus estimate stamp at the first estimate (s). '
                                 'Default 0.0',
    'registration.clock_drift': 'Rate error of the truth clock (ppm). Default 0.0',
    'registration.estimate': 'Estimated, fitted on the first half and scored on the second: '
                             'any of base_from_tracker, target_offset, clock_offset, '
                             'clock_drift, or all (list or comma-separated). Default none',
}
#: After the expected pose pairs: how long to wait for their tension pairs (s).
TENSION_GRACE_S = 1.0
#: How often the matched count for ``expected_samples`` is recomputed (s).
MATCH_CHECK_PERIOD_S = 0.5
QUEUE_DEPTH = 1000
#: Exit code when fewer than ``expected_samples`` pose pairs were matched.
EXIT_TOO_FEW_SAMPLES = 2


def sample_count_problem(matched: int, expected: int, counts: dict) -> str | None:
    """
    Return the warning for a report with no (or too few) matched samples; None if none is due.

    ``counts`` are the messages received per stream (``Collector.counts``).
    """
    received = ', '.join(f'{k} {v}' for k, v in counts.items())
    if matched == 0:
        return (f'no matched samples (messages received: {received}): the errors in the '
                'report are null, not measured')
    if expected > 0 and matched < expected:
        return (f'only {matched} of expected_samples={expected} pose pairs matched '
                f'(messages received: {received})')
    return None


def prepare_report_dir(path: str, warn=None) -> Path:
    """Create ``path`` (and parents); if impossible, say so and fall back to a temp dir."""
    p = Path(os.path.expanduser(path or DEFAULTS['report_dir']))
    try:
        p.mkdir(parents=True, exist_ok=True)
        probe = p / '.cdpr_compare_write_test'
        probe.write_text('')
        probe.unlink()
        return p
    except OSError as exc:
        fallback = Path(tempfile.mkdtemp(prefix='cdpr_compare_report_'))
        msg = (f"cannot use report_dir '{p}' ({exc.strerror or exc}); "
               f'writing the report to {fallback} instead')
        (warn or (lambda m: print(f'[{NODE_NAME}] warning: {m}', file=sys.stderr)))(msg)
        return fallback


def lab_settings(values: dict) -> LabSettings:
    """
    Build the LabSettings of the parameter values (name -> value, DEFAULTS for the missing).

    Raises ValueError with a message naming the parameter.
    """
    v = {**DEFAULTS, **values}

    def number(name):
        try:
            x = float(v[name])
        except (TypeError, ValueError):
            raise ValueError(f'{name} must be a number, got {v[name]!r}') from None
        if not np.isfinite(x):
            raise ValueError(f'{name} must be finite, got {x}')
        return x

    estimate = v['registration.estimate']
    if isinstance(estimate, str):
        estimate = [e for e in estimate.replace(',', ' ').split() if e]
    estimate = [str(e).strip() for e in (estimate or []) if str(e).strip()]
    if estimate == ['all']:
        estimate = list(GROUPS)
    unknown = [e for e in estimate if e not in GROUPS]
    if unknown:
        raise ValueError(f'registration.estimate: unknown {unknown} (known: '
                         f'{", ".join(GROUPS)}, or all)')
    try:
        reg = Registration(list(v['registration.base_from_tracker']),
                           list(v['registration.target_offset']),
                           number('registration.clock_offset'),
                           number('registration.clock_drift'))
    except (RegistrationError, TypeError) as exc:
        raise ValueError(f'registration.{exc}') from None
    max_gap, threshold = number('max_gap'), number('outlier_threshold')
    if max_gap <= 0:
        raise ValueError(f'max_gap must be > 0 s, got {max_gap}')
    if threshold < 0:
        raise ValueError(f'outlier_threshold must be >= 0, got {threshold}')
    return LabSettings(reg, tuple(estimate), max_gap, threshold)


def _status_value(msg, status_name: str, key: str):
    """Value of ``key`` in the status ``status_name`` of a DiagnosticArray, or None."""
    for status in msg.status:
        if status.name == status_name or status.name.endswith(status_name):
            for kv in status.values:
                if kv.key == key:
                    return kv.value
    return None


def message_handlers(col: Collector, touch, log) -> list:
    """
    Return ``[(message class, topic, handler(msg)), ...]``: what compare_node scores.

    Each handler stores its message into ``col``.

    No rclpy here (the node subscribes them; ``cdpr_fk_batch --report-dir``
    calls the same handlers with the messages of a bag). Topics as the node
    names them: relative ones resolve in its namespace; ``/diagnostics`` last.
    ``log.warning(text, throttle_duration_sec=...)`` takes the warnings.
    """
    from diagnostic_msgs.msg import DiagnosticArray
    from geometry_msgs.msg import PoseStamped, PoseWithCovarianceStamped, TwistStamped
    from nav_msgs.msg import Odometry
    from sensor_msgs.msg import JointState

    from cdpr_msgs_py import conversions as conv
    from cdpr_msgs_py import motion, topics

    def stamp(msg):
        return conv.stamp_to_ns(msg.header.stamp)

    def on_fk_pose(msg):
        touch()
        col.fk_pose(stamp(msg), conv.pose_stamped_to_array(msg))

    def on_gt_pose(msg):
        touch()
        p, o = msg.pose.position, msg.pose.orientation
        col.gt_tracker(stamp(msg), (p.x, p.y, p.z), (o.x, o.y, o.z, o.w))

    def on_fk_tensions(msg):
        touch()
        col.fk_tensions(stamp(msg), list(msg.name), list(msg.effort))

    def on_gt_tensions(msg):
        touch()
        if len(msg.effort) != len(msg.name):
            log.warning('load-cell JointState with name/effort of different lengths ignored',
                        throttle_duration_sec=5.0)
            return
        col.gt_tensions(stamp(msg), list(msg.name), list(msg.effort))

    def on_pose_covariance(msg):
        touch()
        _, cov = conv.pose_with_covariance_to_arrays(msg)
        col.fk_pose_covariance(stamp(msg), cov)

    def on_odometry(msg):
        touch()
        pose, _ = conv.pose_with_covariance_to_arrays(msg)
        col.fk_odometry(stamp(msg), pose, motion.twist_stamped_to_array(msg.twist))

    def on_gt_twist(msg):
        touch()
        col.gt_twist(stamp(msg), motion.twist_stamped_to_array(msg))

    def on_diagnostics(msg):
        value = _status_value(msg, topics.FK_DIAGNOSTIC_NAME, 'dynamics model')
        if value is not None:
            col.dynamics_model(value)

    return [(PoseStamped, topics.PLATFORM_POSE, on_fk_pose),
            (JointState, topics.CABLE_TENSIONS, on_fk_tensions),
            (PoseStamped, topics.LASER_TRACKER_POSE, on_gt_pose),
            (JointState, topics.LOAD_CELLS_TENSIONS, on_gt_tensions),
            (PoseWithCovarianceStamped, topics.PLATFORM_POSE_WITH_COVARIANCE,
             on_pose_covariance),
            (Odometry, topics.PLATFORM_ODOMETRY, on_odometry),
            (TwistStamped, topics.LASER_TRACKER_TWIST, on_gt_twist),
            (DiagnosticArray, topics.DIAGNOSTICS, on_diagnostics)]


def _subscribe(node, col: Collector, qos_profile, touch, log) -> None:
    """All subscriptions of compare_node, storing into ``col``."""
    from cdpr_msgs_py import topics
    for cls, topic, cb in message_handlers(col, touch, log):
        node.create_subscription(cls, topic, cb, 10 if topic == topics.DIAGNOSTICS
                                 else qos_profile)


def _declare(node) -> dict:
    """Declare every parameter (with description and default); return their values."""
    from rcl_interfaces.msg import ParameterDescriptor
    for name, default in DEFAULTS.items():
        node.declare_parameter(name, default, ParameterDescriptor(
            description=DESCRIPTIONS[name],
            dynamic_typing=name not in ('report_dir', 'robot_description')))
    return {name: node.get_parameter(name).value for name in DEFAULTS}


def write_report(col: Collector, report_dir: Path, robot_path: str, expected: int, log) -> int:
    """
    Write the report (falling back to a temp dir), print the table; return the exit code.

    No rclpy: ``log.warning(text)`` takes the warnings (``cdpr_fk_batch`` calls it too).
    """
    summary = col.summary({'robot_description': robot_path or None})
    if summary.get('covariance') is not None:
        summary['covariance']['figure'] = None
    try:
        report_dir.mkdir(parents=True, exist_ok=True)
        extra = write_extra_figures(col, report_dir, warn=log.warning)
        paths = report.write_report(report_dir, col.samples(), _name_covariance(summary, extra),
                                    extra)
    except OSError as exc:
        fallback = Path(tempfile.mkdtemp(prefix='cdpr_compare_report_'))
        print(f'[{NODE_NAME}] warning: writing the report to {report_dir} failed '
              f'({exc.strerror or exc}); writing it to {fallback} instead', file=sys.stderr)
        extra = write_extra_figures(col, fallback, warn=log.warning)
        paths = report.write_report(fallback, col.samples(), _name_covariance(summary, extra),
                                    extra)
    print(report.format_table(summary), flush=True)
    print(f'report: {paths["summary_json"]}', flush=True)
    if paths['figures']:
        print('figures: ' + ', '.join(str(p) for p in paths['figures']), flush=True)
    note = (summary.get('tracker') or {}).get('orientation_note')
    if note and 'while the estimated' in note:       # a constant placeholder quaternion
        print(f'[{NODE_NAME}] warning: {note}', file=sys.stderr, flush=True)
    reg = summary.get('registration') or {}
    if reg.get('error'):
        print(f"[{NODE_NAME}] warning: registration not estimated: {reg['error']}",
              file=sys.stderr, flush=True)
    for warning in reg.get('warnings') or []:
        print(f'[{NODE_NAME}] warning: registration {warning}', file=sys.stderr, flush=True)
    problem = sample_count_problem(col.samples_matched, expected, col.counts)
    if problem:
        # the context is shut down by now (SIGINT): rosout is gone, stderr is not
        print(f'[{NODE_NAME}] warning: {problem}', file=sys.stderr, flush=True)
    return EXIT_TOO_FEW_SAMPLES if expected > 0 and col.samples_matched < expected else 0


def _name_covariance(summary: dict, figures) -> dict:
    if summary.get('covariance') is not None:
        names = [Path(p).name for p in figures]
        summary['covariance']['figure'] = ('covariance_nees.png' if 'covariance_nees.png'
                                           in names else None)
    return summary


def main(args=None) -> int:
    import rclpy
    from rclpy.executors import ExternalShutdownException
    from rclpy.qos import QoSProfile

    from cdpr_msgs_py import qos as cqos
    from cdpr_msgs_py import topics

    try:
        rclpy.init(args=args)
    except Exception as exc:
        print(f'[{NODE_NAME}] error: cannot start: {exc}', file=sys.stderr)
        return 1
    node = rclpy.create_node(NODE_NAME)
    log = node.get_logger()

    def fail(message: str) -> int:
        print(f'[{NODE_NAME}] error: {message}', file=sys.stderr)
        node.destroy_node()
        rclpy.try_shutdown()
        return 1

    try:
        values = _declare(node)
        tol = float(values['stamp_tolerance'])
        expected = int(values['expected_samples'])
        idle_timeout = float(values['idle_timeout'])
        robot_path = str(values['robot_description'] or '')
        report_dir_param = str(values['report_dir'] or '')
        lab = lab_settings(values)
    except (TypeError, ValueError) as exc:
        return fail(f'bad parameter: {exc}')
    except Exception as exc:      # rclpy's parameter exceptions: one line, not a traceback
        return fail(f'bad parameter: {type(exc).__name__}: {exc}')

    model = None
    cable_names = None
    if robot_path:
        try:
            from cdpr_fk.kinetostatics import KinetostaticModel
            from cdpr_fk.robot import load_robot
            robot = load_robot(robot_path)
            model = KinetostaticModel(robot)
            cable_names = robot.cable_names
        except Exception as exc:
            return fail(f'robot_description: {exc}')
    report_dir = prepare_report_dir(report_dir_param, warn=log.warning)
    col = Collector(tol, cable_names, model, lab)
    # idle_timeout counts from the start: a bag that never plays finishes too
    state = {'last': time.monotonic(), 'reached': None, 'done': False, 'checked': None,
             'period': MATCH_CHECK_PERIOD_S}

    def touch():
        state['last'] = time.monotonic()

    q = QoSProfile(history=cqos.OUTPUT.history, depth=QUEUE_DEPTH,
                   reliability=cqos.OUTPUT.reliability, durability=cqos.OUTPUT.durability)
    _subscribe(node, col, q, touch, log)

    def check_done():
        now = time.monotonic()
        # the matched count costs O(messages): at most twice a second, and at most 10 % of
        # the time (hours of 1 kHz data)
        if expected > 0 and state['reached'] is None and (
                state['checked'] is None or now - state['checked'] >= state['period']):
            matched = col.samples_matched
            state['checked'] = time.monotonic()
            state['period'] = max(MATCH_CHECK_PERIOD_S, 10.0 * (state['checked'] - now))
            if matched >= expected:
                state['reached'] = now
        if state['reached'] is not None:
            tensions_expected = col.counts['gt_tensions'] > 0 or col.counts['fk_tensions'] > 0
            # covariances come on their own topic and may trail their poses
            covariances_pending = 0 < len(col.covariances) < expected
            if (((not tensions_expected or len(col.tension_pairs) >= expected)
                 and not covariances_pending) or now - state['reached'] >= TENSION_GRACE_S):
                log.info(f'{col.samples_matched} samples matched (expected_samples={expected})')
                state['done'] = True
        if idle_timeout > 0 and now - state['last'] >= idle_timeout:
            log.info(f'no message for {idle_timeout:g} s: finishing')
            state['done'] = True

    log.info(f'comparing {node.resolve_topic_name(topics.PLATFORM_POSE)}, '
             f'{node.resolve_topic_name(topics.CABLE_TENSIONS)} with '
             f'{topics.LASER_TRACKER_POSE}, {topics.LOAD_CELLS_TENSIONS}; '
             f'report -> {report_dir}')
    try:
        while rclpy.ok() and not state['done']:
            rclpy.spin_once(node, timeout_sec=0.05)
            check_done()
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    try:
        code = write_report(col, report_dir, robot_path, expected, log)
    except Exception as exc:
        print(f'[{NODE_NAME}] error: writing the report failed: '
              f'{exc.__class__.__name__}: {exc}', file=sys.stderr, flush=True)
        code = 1
    finally:
        try:
            node.destroy_node()
        except Exception:
            pass
        rclpy.try_shutdown()
    return code


if __name__ == '__main__':
    sys.exit(main())

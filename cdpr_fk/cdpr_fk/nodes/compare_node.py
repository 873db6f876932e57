"""
compare_node (node name ``cdpr_compare``): score FK output against ground truth.

Subscribes ``platform_pose`` / ``cable_tensions`` (relative: fk_node's
output) and the ground truth ``/laser_tracker/pose`` (PoseStamped) and
``/load_cells/tensions`` (JointState, effort by cable name); pairs them by
``header.stamp`` within ``stamp_tolerance`` seconds. On shutdown (SIGINT), or
by itself once ``expected_samples`` pose pairs are matched or nothing arrived
for ``idle_timeout`` seconds, it writes ``summary.json``, ``samples.csv`` and
PNG figures to ``report_dir`` and prints the error table. A report without
matched samples has null errors and a warning line; with ``expected_samples``
> 0 the node exits 2 when fewer pose pairs than that were matched.

The scoring is in :mod:`cdpr_fk.report` (pure numpy); this is the adapter.
"""
from __future__ import annotations

import bisect
import os
from pathlib import Path
import sys
import tempfile
import time

from cdpr_fk import report
import numpy as np

NODE_NAME = 'cdpr_compare'
DEFAULTS = {
    'stamp_tolerance': 1.0e-4,
    'report_dir': 'reports/latest',
    'robot_description': '',
    'expected_samples': 0,
    'idle_timeout': 0.0,
}
#: After the expected pose pairs: how long to wait for their tension pairs (s).
TENSION_GRACE_S = 1.0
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


class Collector:
    """Pairs and stores samples (no ROS types beyond plain numbers)."""

    def __init__(self, stamp_tolerance_s: float, cable_names=None, model=None):
        tol = int(round(max(0.0, float(stamp_tolerance_s)) * 1e9))
        self.tol_ns = tol
        self.poses = report.StampMatcher(tol)      # a = FK, b = ground truth
        self.tensions = report.StampMatcher(tol)   # a = FK, b = load cells
        self.pose_pairs: list[tuple[int, np.ndarray, np.ndarray]] = []
        self.tension_pairs: dict[int, tuple[dict, dict]] = {}
        self.cable_names = tuple(cable_names) if cable_names else None
        self.model = model
        self.counts = {'fk_pose': 0, 'fk_tensions': 0, 'gt_pose': 0, 'gt_tensions': 0}
        self.covariances: dict[int, np.ndarray] = {}   # FK stamp -> (6, 6) published covariance

    def _names(self, names) -> None:
        if self.cable_names is None and names:
            self.cable_names = tuple(names)

    def fk_pose(self, stamp_ns: int, pose: np.ndarray) -> None:
        self.counts['fk_pose'] += 1
        pair = self.poses.add_a(stamp_ns, (stamp_ns, pose))
        if pair is not None:
            self.pose_pairs.append((pair[0][0], pair[0][1], pair[1][1]))

    def gt_pose(self, stamp_ns: int, pose: np.ndarray) -> None:
        self.counts['gt_pose'] += 1
        pair = self.poses.add_b(stamp_ns, (stamp_ns, pose))
        if pair is not None:
            self.pose_pairs.append((pair[0][0], pair[0][1], pair[1][1]))

    def fk_tensions(self, stamp_ns: int, names, efforts) -> None:
        self.counts['fk_tensions'] += 1
        self._names(names)
        pair = self.tensions.add_a(stamp_ns, (stamp_ns, dict(zip(names, efforts))))
        if pair is not None:
            self.tension_pairs[pair[0][0]] = (pair[0][1], pair[1][1])

    def gt_tensions(self, stamp_ns: int, names, efforts) -> None:
        self.counts['gt_tensions'] += 1
        self._names(names)
        pair = self.tensions.add_b(stamp_ns, (stamp_ns, dict(zip(names, efforts))))
        if pair is not None:
            self.tension_pairs[pair[0][0]] = (pair[0][1], pair[1][1])

    @property
    def samples_matched(self) -> int:
        return len(self.pose_pairs)

    def samples(self) -> report.Samples:
        rows = sorted(self.pose_pairs, key=lambda r: r[0])
        names = self.cable_names or ()
        n, m = len(rows), len(names)
        stamps = np.array([r[0] for r in rows], dtype=np.float64) * 1e-9
        est = np.array([r[1] for r in rows]).reshape(n, 6)
        tru = np.array([r[2] for r in rows]).reshape(n, 6)
        est_t = np.full((n, m), np.nan)
        tru_t = np.full((n, m), np.nan)
        keys = sorted(self.tension_pairs)
        for i, r in enumerate(rows):
            k = self._find(keys, r[0])
            if k is not None:
                fk_t, gt_t = self.tension_pairs[k]
                est_t[i] = [fk_t.get(c, np.nan) for c in names]
                tru_t[i] = [gt_t.get(c, np.nan) for c in names]
        est_l = tru_l = None
        if self.model is not None and n:
            est_l = np.array([self.model.elongated_lengths(p) for p in est])
            tru_l = np.array([self.model.elongated_lengths(p) for p in tru])
        return report.Samples(stamps=stamps, est_poses=est, true_poses=tru, cable_names=names,
                              est_tensions=est_t, true_tensions=tru_t,
                              est_lengths=est_l, true_lengths=tru_l)

    # ---- platform_pose_with_covariance (issue 11): NEES against the ground truth
    def fk_pose_covariance(self, stamp_ns: int, covariance: np.ndarray) -> None:
        """Store a published covariance (6, 6); it is paired with the FK pose of its stamp."""
        self.counts['fk_pose_covariance'] = self.counts.get('fk_pose_covariance', 0) + 1
        self.covariances[int(stamp_ns)] = np.asarray(covariance, dtype=float).reshape(6, 6)

    def covariance_samples(self):
        """
        (stamps s (K,), estimates (K, 6), truths (K, 6), covariances (K, 6, 6)) of the pairs.

        Only the pose pairs whose FK stamp has a published covariance.
        """
        keys = sorted(self.covariances)
        stamps, est, tru, covs = [], [], [], []
        for stamp, e, t in sorted(self.pose_pairs, key=lambda r: r[0]):
            k = self._find(keys, stamp) if keys else None
            if k is not None:
                stamps.append(stamp * 1e-9)
                est.append(e)
                tru.append(t)
                covs.append(self.covariances[k])
        return (np.array(stamps), np.array(est).reshape(-1, 6), np.array(tru).reshape(-1, 6),
                np.array(covs).reshape(-1, 6, 6))

    def covariance_summary(self) -> dict | None:
        """NEES and sigma-ellipsoid scores (cdpr_fk.uncertainty), None without covariances."""
        if not self.covariances:
            return None
        from cdpr_fk.uncertainty import covariance_summary
        _, est, tru, covs = self.covariance_samples()
        out = covariance_summary(est, tru, covs)
        out['covariances_received'] = len(self.covariances)
        return out

    def write_covariance_figure(self, report_dir):
        """Write covariance_nees.png if covariances arrived; its file name or None."""
        if not self.covariances:
            return None
        stamps, est, tru, covs = self.covariance_samples()
        p = report.write_covariance_figure(report_dir, stamps, est, tru, covs)
        return None if p is None else p.name

    def _find(self, keys, stamp):
        i = bisect.bisect_left(keys, stamp - self.tol_ns)
        best = None
        while i < len(keys) and keys[i] <= stamp + self.tol_ns:
            if best is None or abs(keys[i] - stamp) < abs(best - stamp):
                best = keys[i]
            i += 1
        return best

    def summary(self, extra: dict | None = None) -> dict:
        s = self.samples()
        info = {
            'unmatched_fk_tensions': self.tensions.unmatched_a,
            'unmatched_ground_truth_tensions': self.tensions.unmatched_b,
            'messages_received': dict(self.counts),
            'stamp_tolerance_s': self.tol_ns * 1e-9,
        }
        info['covariance'] = self.covariance_summary()
        if extra:
            info.update(extra)
        return report.compute_summary(
            s, unmatched_fk=self.poses.unmatched_a, unmatched_ground_truth=self.poses.unmatched_b,
            load_cells_seen=self.counts['gt_tensions'] > 0, extra=info)


def _subscribe_covariance(node, col: Collector, qos_profile, touch) -> None:
    """Subscribe platform_pose_with_covariance (relative) into ``col``."""
    from geometry_msgs.msg import PoseWithCovarianceStamped

    from cdpr_msgs_py import conversions as conv
    from cdpr_msgs_py import topics

    def on_pose_covariance(msg):
        touch()
        _, cov = conv.pose_with_covariance_to_arrays(msg)
        col.fk_pose_covariance(conv.stamp_to_ns(msg.header.stamp), cov)

    node.create_subscription(PoseWithCovarianceStamped, topics.PLATFORM_POSE_WITH_COVARIANCE,
                             on_pose_covariance, qos_profile)


def _add_covariance_figure(col: Collector, report_dir, summary: dict, log) -> None:
    """Write the NEES figure into report_dir and name it in summary['covariance']."""
    if summary.get('covariance') is None:
        return
    try:
        Path(report_dir).mkdir(parents=True, exist_ok=True)
        summary['covariance']['figure'] = col.write_covariance_figure(report_dir)
    except Exception as exc:  # a figure must not cost the report
        log.warning(f'covariance figure not written: {type(exc).__name__}: {exc}')
        summary['covariance']['figure'] = None


def main(args=None) -> int:
    import rclpy
    from geometry_msgs.msg import PoseStamped
    from rclpy.executors import ExternalShutdownException
    from rcl_interfaces.msg import ParameterDescriptor
    from sensor_msgs.msg import JointState

    from cdpr_msgs_py import conversions as conv
    from cdpr_msgs_py import qos as cqos
    from cdpr_msgs_py import topics

    try:
        rclpy.init(args=args)
    except Exception as exc:
        print(f'[{NODE_NAME}] error: cannot start: {exc}', file=sys.stderr)
        return 1
    node = rclpy.create_node(NODE_NAME)
    log = node.get_logger()
    dyn = {'dynamic_typing': True}
    P = ParameterDescriptor
    node.declare_parameter('stamp_tolerance', DEFAULTS['stamp_tolerance'],
                           P(description='Max stamp difference of a pair (s). Default 1.0e-4',
                             **dyn))
    node.declare_parameter('report_dir', DEFAULTS['report_dir'],
                           P(description='Where summary.json, samples.csv, figures go (path). '
                                         'Default reports/latest'))
    node.declare_parameter('robot_description', DEFAULTS['robot_description'],
                           P(description='Robot YAML (path); enables the cable-length error. '
                                         'Default empty = none'))
    node.declare_parameter('expected_samples', DEFAULTS['expected_samples'],
                           P(description='>0: finish after this many matched pose pairs, and exit '
                                         '2 if fewer were matched (count). Default 0 = no '
                                         'expectation', **dyn))
    node.declare_parameter('idle_timeout', DEFAULTS['idle_timeout'],
                           P(description='>0: finish after this long without messages (s). '
                                         'Default 0.0 = never', **dyn))
    try:
        tol = float(node.get_parameter('stamp_tolerance').value)
        expected = int(node.get_parameter('expected_samples').value)
        idle_timeout = float(node.get_parameter('idle_timeout').value)
        robot_path = str(node.get_parameter('robot_description').value or '')
        report_dir_param = str(node.get_parameter('report_dir').value or '')
    except (TypeError, ValueError) as exc:
        print(f'[{NODE_NAME}] error: bad parameter: {exc}', file=sys.stderr)
        node.destroy_node()
        rclpy.try_shutdown()
        return 1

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
            print(f'[{NODE_NAME}] error: robot_description: {exc}', file=sys.stderr)
            node.destroy_node()
            rclpy.try_shutdown()
            return 1
    report_dir = prepare_report_dir(report_dir_param, warn=log.warning)
    col = Collector(tol, cable_names, model)
    state = {'last': None, 'reached': None, 'done': False}

    def touch():
        state['last'] = time.monotonic()

    def on_fk_pose(msg: PoseStamped):
        touch()
        col.fk_pose(conv.stamp_to_ns(msg.header.stamp), conv.pose_stamped_to_array(msg))

    def on_gt_pose(msg: PoseStamped):
        touch()
        col.gt_pose(conv.stamp_to_ns(msg.header.stamp), conv.pose_stamped_to_array(msg))

    def on_fk_tensions(msg: JointState):
        touch()
        col.fk_tensions(conv.stamp_to_ns(msg.header.stamp), list(msg.name), list(msg.effort))

    def on_gt_tensions(msg: JointState):
        touch()
        if len(msg.effort) != len(msg.name):
            log.warning('load-cell JointState with name/effort of different lengths ignored',
                        throttle_duration_sec=5.0)
            return
        col.gt_tensions(conv.stamp_to_ns(msg.header.stamp), list(msg.name), list(msg.effort))

    from rclpy.qos import QoSProfile
    q = QoSProfile(history=cqos.OUTPUT.history, depth=QUEUE_DEPTH,
                   reliability=cqos.OUTPUT.reliability, durability=cqos.OUTPUT.durability)
    node.create_subscription(PoseStamped, topics.PLATFORM_POSE, on_fk_pose, q)
    node.create_subscription(JointState, topics.CABLE_TENSIONS, on_fk_tensions, q)
    node.create_subscription(PoseStamped, topics.LASER_TRACKER_POSE, on_gt_pose, q)
    node.create_subscription(JointState, topics.LOAD_CELLS_TENSIONS, on_gt_tensions, q)
    _subscribe_covariance(node, col, q, touch)

    def check_done():
        now = time.monotonic()
        if expected > 0 and col.samples_matched >= expected:
            if state['reached'] is None:
                state['reached'] = now
            tensions_expected = col.counts['gt_tensions'] > 0 or col.counts['fk_tensions'] > 0
            # covariances come on their own topic and may trail their poses
            covariances_pending = 0 < len(col.covariances) < expected
            if (((not tensions_expected or len(col.tension_pairs) >= expected)
                 and not covariances_pending) or now - state['reached'] >= TENSION_GRACE_S):
                log.info(f'{col.samples_matched} samples matched (expected_samples={expected})')
                state['done'] = True
        if idle_timeout > 0 and state['last'] is not None and now - state['last'] >= idle_timeout:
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
    code = 0
    try:
        summary = col.summary({'robot_description': robot_path or None})
        _add_covariance_figure(col, report_dir, summary, log)
        try:
            paths = report.write_report(report_dir, col.samples(), summary)
        except OSError as exc:
            fallback = Path(tempfile.mkdtemp(prefix='cdpr_compare_report_'))
            print(f'[{NODE_NAME}] warning: writing the report to {report_dir} failed '
                  f'({exc.strerror or exc}); writing it to {fallback} instead', file=sys.stderr)
            report_dir = fallback
            paths = report.write_report(report_dir, col.samples(), summary)
        print(report.format_table(summary), flush=True)
        print(f'report: {paths["summary_json"]}', flush=True)
        if paths['figures']:
            print('figures: ' + ', '.join(str(p) for p in paths['figures']), flush=True)
        problem = sample_count_problem(col.samples_matched, expected, col.counts)
        if problem:
            # the context is shut down by now (SIGINT): rosout is gone, stderr is not
            print(f'[{NODE_NAME}] warning: {problem}', file=sys.stderr, flush=True)
        if expected > 0 and col.samples_matched < expected:
            code = EXIT_TOO_FEW_SAMPLES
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

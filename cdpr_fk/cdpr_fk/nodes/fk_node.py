"""
fk_node (node name ``cdpr_fk``): online forward kinematics of a suspended CDPR.

Subscribes ``joint_states`` (winch encoders, matched to cables by name) and
``gravity_wrench``; publishes ``platform_pose``, ``cable_tensions``,
``platform_pose_with_covariance`` (first-order covariance, docs/uncertainty.md)
and ``/diagnostics`` (status ``cdpr_fk: solver``). See INTERFACE.md.

Everything is built once at start-up (robot, model, solver, name map,
message templates); per message the work is convert -> validate -> solve ->
publish, in :class:`FkProcessor`, which has no rclpy node and is driven
directly by the tests.
"""
from __future__ import annotations

from collections import Counter
import gc
import inspect
import math
from pathlib import Path
import sys
import time
from typing import Callable

from cdpr_msgs_py import conversions as cv
from cdpr_msgs_py import qos, topics
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from geometry_msgs.msg import PoseStamped, WrenchStamped
from geometry_msgs.msg import PoseWithCovarianceStamped
import numpy as np
from sensor_msgs.msg import JointState

NODE_NAME = 'cdpr_fk'
SOLVERS = ('ufknn', 'newton', 'lsq')
OPTIMIZERS = ('lm', 'sgd')
EXECUTORS = ('lean', 'rclpy')

#: Pending seed request of ~/reset: solve the next message by a cold start.
SEED_COLD_START = 'cold_start'

#: Returned by FkProcessor._solve for an accepted fast-path solve (results in the
#: solver's buffers).
_FAST = object()

# Solve outcomes that publish nothing (counted beside the input rejections).
FAIL_NO_EQUILIBRIUM = 'no_equilibrium'
FAIL_SOLVER_ERROR = 'solver_error'

#: parameter name -> (default, description). ``robot_description`` default is
#: filled in at start-up (the packaged robot).
PARAMETERS = {
    'robot_description': ('', 'Robot description YAML (path); '
                              'empty = the packaged craft_like_4c robot'),
    'solver': ('ufknn', "Forward-kinematics solver: 'ufknn', 'newton' or 'lsq'"),
    'ufknn.hidden_nodes': (160, 'UFKNN hidden-layer width (count)'),
    'ufknn.optimizer': ('lm', "UFKNN training optimizer: 'lm' or 'sgd'"),
    'ufknn.learning_rate': (1e-4, 'UFKNN sgd learning rate (dimensionless)'),
    'ufknn.mu': (50.0, 'Weight mu of the wrench residuals in the loss, eq. 10 (dimensionless)'),
    'ufknn.loss_threshold': (0.0, 'UFKNN stops training when the loss (eq. 10) is at or below '
                                  'this (dimensionless); 0 = optimizer default '
                                  '(lm 1e-12, sgd 0.0015)'),
    'ufknn.max_iterations': (0, 'UFKNN iteration cap per message (count); 0 = optimizer default '
                                '(lm 50, sgd 20000)'),
    'diagnostics_period': (1.0, 'Period of the /diagnostics status (s)'),
    'stale_wrench_timeout': (1.0, 'Warn when the latest gravity_wrench stamp is older than the '
                                  'latest joint_states stamp by more than this (s); 0 = never'),
    'cold_start_after_failures': (5, 'Consecutive failed solves after which the warm start is '
                                     're-seeded by a cold start (count)'),
    'input_reliability': ('reliable', 'joint_states subscription reliability: '
                                      "'reliable' or 'best_effort'"),
    'executor': ('lean', "Spin loop: 'lean' (joint_states and gravity_wrench taken from one "
                         "reused wait set, everything else through rclpy's executor; lower "
                         "latency and CPU at 1 kHz) or 'rclpy' (rclpy.spin)"),
}


#: Uncertainty parameters (declared by FkNode._declare_uncertainty_parameters, dynamic
#: typing: length_std takes one value or one per cable): name -> (default, description).
UNCERTAINTY_PARAMETERS = {
    'uncertainty.length_std': ([1.0e-4], 'Standard deviation of each measured undeformed cable '
                                         'length (m): a list of one value for every cable or one '
                                         'per cable in the robot file order (a plain number is '
                                         'accepted too); default [1.0e-4]'),
    'uncertainty.wrench_std': ([0.1, 0.01], 'Standard deviation of each component of the wrench '
                                            'input: [force (N), torque (N m)] or 6 values '
                                            '[fx, fy, fz, tx, ty, tz]; default [0.1, 0.01]'),
    'uncertainty.include_model_parameters': (False, 'Add the model-parameter covariance of a '
                                                    'calibrated robot file to the covariance '
                                                    '(bool); default false'),
}
#: Messages between two evaluations of the model-parameter Jacobian (include_model_parameters).
PARAMETER_JACOBIAN_EVERY = 20


class ConfigError(ValueError):
    """A parameter value the node cannot run with (reported in one line)."""


#: Visualization parameters (name -> (default, description)); the rates take integers too.
VISUALIZATION_PARAMETERS = {
    'markers_rate': (30.0, 'Rate of the cable_markers MarkerArray, from a timer (Hz); 0 = no '
                           'markers. Default 30.0'),
    'publish_tf': (True, 'Broadcast base_frame -> platform_frame on /tf when tf2_msgs is '
                         'installed (bool). Default true'),
    'tf_rate': (30.0, 'Rate of the /tf broadcast of the latest pose, from a timer (Hz, > 0); each '
                      'pose is sent once. Default 30.0'),
}

#: Rejection reason of an initialpose message that is not a finite pose in the base frame.
REJECT_INITIAL_POSE = 'bad_initialpose'


class RingBuffer:
    """Fixed-size float ring buffer (solve times) with percentiles."""

    def __init__(self, size: int = 1000):
        self._data = np.zeros(size)
        self._n = 0

    def append(self, value: float) -> None:
        self._data[self._n % len(self._data)] = value
        self._n += 1

    def __len__(self) -> int:
        return min(self._n, len(self._data))

    def percentile(self, q: float) -> float:
        n = len(self)
        return float(np.percentile(self._data[:n], q)) if n else math.nan


def _solver_class(name: str):
    from cdpr_fk import solvers
    if name == 'newton':
        return solvers.NewtonSolver
    if name == 'lsq':
        return solvers.LeastSquaresSolver
    from cdpr_fk.ufknn import UFKNN
    return UFKNN


def solver_kwargs(name: str, settings: dict) -> dict:
    """
    Return the ``ufknn.*`` settings the chosen solver's constructor accepts.

    ``ufknn.*`` settings go to the UFKNN only (newton/lsq keep their own
    defaults, tuned for them); ``loss_threshold`` maps to ``accept_loss`` if
    the constructor names it that way.
    """
    if name != 'ufknn':
        return {}
    try:
        params = inspect.signature(_solver_class(name).__init__).parameters
    except (ImportError, AttributeError, ValueError, TypeError):
        return dict(settings)
    if any(p.kind == p.VAR_KEYWORD for p in params.values()):
        return dict(settings)
    out = {}
    for key, value in settings.items():
        if key in params:
            out[key] = value
        elif key == 'loss_threshold' and 'accept_loss' in params:
            out['accept_loss'] = value
    return out


class FkProcessor:
    """
    Message handling of fk_node without ROS spinning.

    ``handle_joint_state(msg)`` returns ``(pose_msg, tension_msg)`` for an
    accepted message or ``None``; ``handle_wrench(msg)`` stores a valid
    wrench. The returned messages are preallocated templates, refilled by the
    next call (publish them before handling the next message).

    ``log(level, key, text)`` receives the events worth logging; ``key``
    groups them for throttling (level: 'info', 'warn', 'error').
    """

    def __init__(self, robot, solver: str = 'ufknn', solver_settings: dict | None = None,
                 mu: float = 50.0, initial_pose=None, cold_start_after_failures: int = 5,
                 stale_wrench_timeout: float = 1.0,
                 log: Callable[[str, str, str], None] | None = None):
        from cdpr_fk.kinetostatics import KinetostaticModel
        from cdpr_fk.solver_base import STATUS_OK, FKResult
        from cdpr_fk.solvers import make_solver
        self._status_ok = STATUS_OK
        self._result_from_output = FKResult.from_output
        if solver not in SOLVERS:
            raise ConfigError(f"parameter solver: {solver!r} is not one of {', '.join(SOLVERS)}")
        self.robot = robot
        self.model = KinetostaticModel(robot, mu=mu)
        self.solver_name = solver
        self.solver = make_solver(solver, self.model,
                                  **solver_kwargs(solver, solver_settings or {}))
        if initial_pose is not None and len(initial_pose) > 0:
            pose = np.asarray(initial_pose, dtype=float)
            if pose.shape != (6,) or not np.isfinite(pose).all():
                raise ConfigError('parameter initial_pose: expected 6 finite numbers '
                                  '[x, y, z, roll, pitch, yaw] or [], got '
                                  f'{list(initial_pose)}')
            self.initial_pose = pose
        else:
            self.initial_pose = None
        self.cold_start_after_failures = max(1, int(cold_start_after_failures))
        self.stale_wrench_timeout = float(stale_wrench_timeout)
        self._log = log or (lambda level, key, text: None)

        self.cable_names = tuple(robot.cable_names)
        self.matcher = cv.JointNameMatcher(robot.joint_names, self.cable_names)
        self._offset = np.asarray(robot.length_offset, dtype=float)
        self._per_unit = np.asarray(robot.length_per_unit, dtype=float)
        # until a gravity_wrench arrives the solvers get wrench=None: the weight at the
        # solved pose (the torque of an off-centre centre of mass included)
        self._wrench_buf = np.empty(6)
        # None: the robot's weight (gravity at the pose)
        self.wrench: np.ndarray | None = None
        self.wrench_stamp_ns: int | None = None
        self.pose_msg = PoseStamped()
        self.pose_msg.header.frame_id = robot.base_frame
        self.tension_msg = cv.make_tension_template(self.cable_names, robot.base_frame)

        # statistics
        self.messages_in = 0
        self.messages_out = 0
        self.wrenches_in = 0
        self.rejected: Counter[str] = Counter()      # input rejections by reason
        self.failed: Counter[str] = Counter()        # solves that published nothing, by status
        self.stamp_backwards = 0
        self.cold_starts = 0
        self.consecutive_failures = 0
        self.solve_times = RingBuffer(1000)
        self._last_result = None                     # last FKResult unless the fast path's
        self._last_accepted = None                   # (FKResult, undeformed lengths, wrench)
        # The fast path (one compiled call per message, results in the solver's
        # buffers) builds no FKResult: an accepted solve's output is copied here
        # and the FKResult made only when diagnostics ask for it.
        self._fast_out = np.empty_like(self.solver.out)
        self._fast_inputs = None                     # (lengths, wrench, solve time) or None
        self._fast_result = None                     # FKResult built from _fast_out
        self._last_is_fast = False
        self.last_error = ''
        self.last_stamp_ns: int | None = None
        self._init_uncertainty()

    # ------------------------------------------------------------- inputs
    def handle_wrench(self, msg: WrenchStamped) -> bool:
        """Store the wrench of a valid WrenchStamped; reject (and count) a non-finite one."""
        self.wrenches_in += 1
        w, rej = cv.wrench_stamped_to_array(msg, self._wrench_buf)
        if rej is not None:
            self._reject(rej)
            return False
        self.wrench = w.copy()
        self.wrench_stamp_ns = cv.stamp_to_ns(msg.header.stamp)
        return True

    def handle_joint_state(self, msg: JointState):
        """Convert -> validate -> solve; ``(pose_msg, tension_msg)`` or None."""
        self.messages_in += 1
        positions, rej = self.matcher.match(msg, 'position')
        if rej is not None:
            return self._reject(rej)
        lengths = self._offset + self._per_unit * positions
        rej = cv.check_undeformed_lengths(lengths, self.cable_names)
        if rej is not None:
            return self._reject(rej)
        stamp = msg.header.stamp
        ns = cv.stamp_to_ns(stamp)
        if self.last_stamp_ns is not None and ns < self.last_stamp_ns:
            self.stamp_backwards += 1
            self._log('info', 'stamp_backwards',
                      'joint_states stamp went backwards by '
                      f'{(self.last_stamp_ns - ns) * 1e-9:.6f} s (replay restarted?); accepted')
        self.last_stamp_ns = ns

        result = self._solve(lengths, self.wrench)
        if result is None:
            return None
        if result is _FAST:
            solver = self.solver
            pose, tensions, elongated = solver.out_pose, solver.out_tensions, solver.out_elongated
        else:
            pose, tensions, elongated = result.pose, result.tensions, result.elongated_lengths
        cv.pose_to_pose_stamped(pose, stamp, out=self.pose_msg)
        cv.tensions_to_joint_state(self.cable_names, tensions, elongated, stamp,
                                   out=self.tension_msg)
        self._update_covariance(pose, tensions, lengths)
        self.messages_out += 1
        return self.pose_msg, self.tension_msg

    # ------------------------------------------------------------- solving
    def _reject(self, rej: cv.Rejection):
        self.rejected[rej.reason] += 1
        self.last_error = str(rej)
        self._log('warn', rej.reason, f'rejected input: {rej}')
        return None

    def _fail(self, status: str, text: str):
        self.failed[status] += 1
        self.last_error = f'{status}: {text}'
        self._log('warn', status, f'no pose published: {status}: {text}')

    def _seed(self, lengths, wrench, use_initial_pose: bool):
        """Initialize the solver (initial pose, else cold start); acceptable result or None."""
        from cdpr_fk.solvers import cold_start
        if use_initial_pose and self.initial_pose is not None:
            result = self.solver.initialize(self.initial_pose, None, lengths, wrench)
            self._record(result)
            if result.acceptable:
                return result
            self._log('warn', 'initial_pose', f'initial_pose did not converge ({result.message}); '
                                              'trying a cold start')
        self.cold_starts += 1
        cs = cold_start(self.model, lengths, wrench)
        self._record(cs)
        if not cs.acceptable:
            self._fail(FAIL_NO_EQUILIBRIUM if not cs.converged else cs.status,
                       f'cold start: {cs.message}')
            return None
        result = self.solver.initialize(cs.pose, cs.tensions, lengths, wrench)
        self._record(result)
        if result.acceptable:
            self._log('info', 'cold_start', f'{self.solver_name} initialized by a cold start '
                                            f'({cs.message})')
            return result
        self._log('warn', 'cold_start', f'{self.solver_name} did not reproduce the cold-start '
                                        f'pose ({result.message}); publishing the cold start')
        return cs

    def _record(self, result) -> None:
        self._last_result = result
        self._last_is_fast = False
        if math.isfinite(result.solve_time):
            self.solve_times.append(result.solve_time)

    def _fast_accepted(self):
        """Return the FKResult of the last accepted fast-path solve (built once, on demand)."""
        if self._fast_result is None:
            lengths, wrench, elapsed = self._fast_inputs
            self._fast_result = self._result_from_output(
                self.model, self._fast_out, lengths, self.solver.name, self.solver.accept_loss,
                elapsed)
        return self._fast_result

    @property
    def last_result(self):
        """Return the last solve's FKResult (any outcome), None before the first message."""
        return self._fast_accepted() if self._last_is_fast else self._last_result

    @property
    def last_accepted(self):
        """(FKResult, undeformed lengths, wrench or None) of the last published solve."""
        if self._last_accepted is None and self._fast_inputs is not None:
            lengths, wrench, _ = self._fast_inputs
            return self._fast_accepted(), lengths, wrench
        return self._last_accepted

    def _solve(self, lengths, wrench):
        try:
            with np.errstate(all='ignore'):   # bad inputs overflow; the result says so
                if self._seed_request is not None:
                    result = self._solve_seed_request(lengths, wrench)
                elif not self.solver.initialized:
                    result = self._seed(lengths, wrench, use_initial_pose=True)
                else:
                    result = self._warm_solve(lengths, wrench)
        except Exception as exc:  # a solver bug must not kill the node
            self._fail(FAIL_SOLVER_ERROR, f'{type(exc).__name__}: {exc}')
            return None
        if result is None:
            return None
        if result is _FAST:
            self.consecutive_failures = 0
            return result
        if not result.acceptable:   # converged, finite pose and tensions, taut
            self._fail(result.status, result.message)
            return None
        self.consecutive_failures = 0
        self._last_accepted = (result, lengths.copy(), None if wrench is None else wrench.copy())
        self._fast_inputs = None
        # a seed (cold start, initialpose, re-seed) may have changed branch: the
        # cached model-parameter Jacobian belongs to the old pose
        self._parameter_jacobian_value = None
        return result

    def _warm_solve(self, lengths, wrench):
        # The solvers keep their warm start unless a result is acceptable (a
        # documented guarantee of cdpr_fk.solvers), so nothing is copied here.
        # One compiled call; an FKResult is only built for a failure.
        started = time.perf_counter()
        status = self.solver.solve_into(lengths, wrench)
        elapsed = time.perf_counter() - started
        if status == self._status_ok:
            self.solve_times.append(elapsed)
            # lengths is a new array per message and a wrench is replaced, never
            # written in place, so references suffice
            np.copyto(self._fast_out, self.solver.out)
            self._fast_inputs = (lengths, wrench, elapsed)
            self._fast_result = None
            self._last_accepted = None
            self._last_is_fast = True
            return _FAST
        result = self.solver.result_from_output(lengths, wrench, elapsed)
        self._record(result)
        self.consecutive_failures += 1
        self._fail(result.status, result.message)
        if self.consecutive_failures >= self.cold_start_after_failures:
            self.consecutive_failures = 0
            self._log('warn', 're_seed', f'{self.cold_start_after_failures} consecutive failed '
                                         'solves: re-seeding by a cold start')
            reseed = self._seed(lengths, wrench, use_initial_pose=False)
            if reseed is not None:
                # the failure of this message was counted; it is solved after all
                self.failed[result.status] -= 1
                if self.failed[result.status] <= 0:
                    del self.failed[result.status]
                return reseed
        return None

    # ------------------------------------------------------------- reset and initialpose
    # Set by the ~/reset service and the initialpose topic (same thread as the
    # messages: both loops are single-threaded); read by the next _solve.
    _seed_request = None       # None, SEED_COLD_START or a (6,) pose
    resets = 0
    initial_poses_received = 0
    initial_poses_used = 0

    def request_cold_start(self) -> None:
        """Forget the warm start: the next message is solved by a cold start."""
        self.resets += 1
        self._seed_request = SEED_COLD_START

    def request_initial_pose(self, pose, frame_id: str = '') -> bool:
        """
        Solve the next message from ``pose`` [x, y, z, roll, pitch, yaw] (m, rad, base frame).

        That chooses the equilibrium branch the warm start then follows. A
        pose that is not finite, or in a frame other than the base frame
        (empty = base frame), is rejected (counted as ``bad_initialpose``).
        """
        self.initial_poses_received += 1
        pose = np.asarray(pose, dtype=float).reshape(-1)
        if frame_id and frame_id != self.robot.base_frame:
            self._reject(cv.Rejection(REJECT_INITIAL_POSE,
                                      f"initialpose in frame '{frame_id}', expected the base "
                                      f"frame '{self.robot.base_frame}' (no TF lookup)"))
            return False
        if pose.shape != (6,) or not np.isfinite(pose).all():
            self._reject(cv.Rejection(REJECT_INITIAL_POSE, 'initialpose: position and orientation '
                                                           'must be finite, quaternion non-zero'))
            return False
        self._seed_request = pose.copy()
        self._log('info', 'initialpose', f'initialpose {np.round(pose, 4).tolist()}: the next '
                                         'message is solved from it')
        return True

    def _solve_seed_request(self, lengths, wrench):
        """
        Solve from the requested initial pose, else by a cold start; result or None.

        A pose that does not converge falls back to a cold start; the request
        is cleared once a message is solved (a failed cold start leaves a cold
        start pending: the old warm start stays forgotten).
        """
        # the old warm start is never used again: initialize() replaces it
        request, self._seed_request = self._seed_request, SEED_COLD_START
        if request is not SEED_COLD_START:
            result = self.solver.initialize(request, None, lengths, wrench)
            self._record(result)
            if result.acceptable:
                self.initial_poses_used += 1
                self._seed_request = None
                self._log('info', 'initialpose', f'solved from initialpose ({result.message})')
                return result
            self._log('warn', 'initialpose', f'initialpose did not converge ({result.message}); '
                                             'trying a cold start')
        result = self._seed(lengths, wrench, use_initial_pose=False)
        if result is not None:
            self._seed_request = None
        return result

    def _seed_request_values(self) -> list:
        pending = self._seed_request
        text = 'none' if pending is None else (
            'cold start' if pending is SEED_COLD_START else 'initialpose')
        return [('resets', str(self.resets)),
                ('initial poses received', str(self.initial_poses_received)),
                ('initial poses used', str(self.initial_poses_used)),
                ('pending seed', text)]

    # ------------------------------------------------------------- diagnostics
    def wrench_is_stale(self) -> bool:
        if (self.stale_wrench_timeout <= 0 or self.wrench_stamp_ns is None
                or self.last_stamp_ns is None):
            return False
        return (self.last_stamp_ns - self.wrench_stamp_ns) * 1e-9 > self.stale_wrench_timeout

    def diagnostic_status(self, hardware_id: str = '') -> DiagnosticStatus:
        """Build the ``cdpr_fk: solver`` status (stability computed here, not per message)."""
        from cdpr_fk.solvers import stability_eigenvalue
        st = DiagnosticStatus()
        st.name = topics.FK_DIAGNOSTIC_NAME
        st.hardware_id = hardware_id or self.robot.name
        res = self.last_result
        stability = math.nan
        if self.last_accepted is not None:
            acc, la, w = self.last_accepted
            stability = acc.min_hessian_eigenvalue
            if not math.isfinite(stability):
                try:
                    stability = float(stability_eigenvalue(self.model, acc.pose, la, w))
                except Exception:  # diagnostics must never fail
                    stability = math.nan
                acc.min_hessian_eigenvalue = stability
        rejected_total = sum(self.rejected.values())
        failed_total = sum(self.failed.values())
        stale = self.wrench_is_stale()
        values = [
            ('solver', self.solver_name),
            ('robot', self.robot.name),
            ('converged', str(bool(res is not None and res.converged)).lower()),
            ('last status', res.status if res is not None else 'no message yet'),
            ('iterations', str(res.iterations) if res is not None else '0'),
            ('loss', f'{res.loss:.3e}' if res is not None else 'nan'),
            ('solve time p50 (ms)', f'{self.solve_times.percentile(50) * 1e3:.3f}'),
            ('solve time p99 (ms)', f'{self.solve_times.percentile(99) * 1e3:.3f}'),
            ('messages in', str(self.messages_in)),
            ('messages out', str(self.messages_out)),
            ('messages rejected', str(rejected_total)),
            ('solves failed', str(failed_total)),
            ('wrenches in', str(self.wrenches_in)),
            ('wrench source', 'gravity_wrench topic' if self.wrench is not None
             else 'robot weight (no gravity_wrench yet)'),
            ('stamp went backwards', str(self.stamp_backwards)),
            ('cold starts', str(self.cold_starts)),
            ('stability (min Hessian eigenvalue)', f'{stability:.6g}'),
            ('stable',
             str(bool(stability > 0)).lower() if math.isfinite(stability) else 'unknown'),
            ('last error', self.last_error),
        ]
        values += self._seed_request_values()
        for reason in cv.REJECTION_REASONS:
            values.append((f'rejected {reason}', str(self.rejected.get(reason, 0))))
        for reason, count in sorted(self.rejected.items()):
            if reason not in cv.REJECTION_REASONS:
                values.append((f'rejected {reason}', str(count)))
        for status, count in sorted(self.failed.items()):
            values.append((f'failed {status}', str(count)))
        values.append(('stale wrench', str(stale).lower()))
        values.extend(self._uncertainty_diagnostics())
        st.values = [KeyValue(key=k, value=v) for k, v in values]

        level, message = DiagnosticStatus.OK, 'ok'
        if self.messages_in == 0:
            level, message = DiagnosticStatus.OK, 'waiting for joint_states'
        elif self.messages_out == 0:
            level, message = DiagnosticStatus.WARN, 'no pose published yet'
        elif res is not None and not res.acceptable:
            level, message = DiagnosticStatus.WARN, f'last solve failed: {res.status}'
        if math.isfinite(stability) and stability <= 0:
            level, message = DiagnosticStatus.WARN, 'last pose is not a stable equilibrium'
        if stale:
            level = max(level, DiagnosticStatus.WARN)
            message = (message + '; ' if message != 'ok' else '') + 'stale gravity_wrench'
        if rejected_total and level == DiagnosticStatus.OK:
            message = f'ok ({rejected_total} inputs rejected)'
        st.level = level
        st.message = message
        return st

    # ------------------------------------------------------------- uncertainty
    # (issue 11) platform_pose_with_covariance: first-order covariance per accepted
    # message, cdpr_fk.uncertainty; the message shares pose_msg's header and pose.
    def _init_uncertainty(self) -> None:
        self.pose_cov_msg = cv.make_pose_with_covariance_template(self.pose_msg)
        self.covariance = None
        self.covariance_ok = False          # the last accepted message has a covariance
        self.covariances_out = 0
        self.covariance_failed = 0
        self._parameter_jacobian = None
        self.configure_uncertainty(UNCERTAINTY_PARAMETERS['uncertainty.length_std'][0],
                                   UNCERTAINTY_PARAMETERS['uncertainty.wrench_std'][0])

    def configure_uncertainty(self, length_std, wrench_std, parameter_covariance=None,
                              parameter_jacobian=None) -> None:
        """
        Set the input noise of the covariance (ConfigError naming the parameter if bad).

        ``length_std`` m (one value or one per cable), ``wrench_std`` [N, N m]
        (2 or 6 values). ``parameter_covariance`` (P, P) with
        ``parameter_jacobian(pose, tensions, lengths, wrench) -> (m+6, P)``
        adds the model-parameter term (cdpr_fk.uncertainty).
        """
        from cdpr_fk.uncertainty import CovarianceEstimator
        try:
            est = CovarianceEstimator(self.model, length_std, wrench_std, parameter_covariance)
        except (TypeError, ValueError) as exc:
            raise ConfigError(str(exc)) from None
        self._parameter_jacobian = parameter_jacobian if parameter_covariance is not None else None
        self._parameter_jacobian_value = None
        self._parameter_age = 0
        # the kernel writes straight into the message's 36 doubles (row-major 6x6 view)
        field = self.pose_cov_msg.pose.covariance
        view = field.reshape(6, 6) if isinstance(field, np.ndarray) else None
        self._covariance_in_message = view is not None and np.shares_memory(view, field)
        if self._covariance_in_message:
            est.pose_covariance = view
        self.covariance = est
        # compile or load the kernel for the array types of the message path now
        pose = np.zeros(6)
        pose[2] = float(np.mean(self.model.exit_points[:, 2])) - 1.0
        m = self.model.num_cables
        est.compute(pose, np.ones(m), np.ones(m), None)
        est.compute(pose, np.ones(m), np.ones(m), np.zeros(6))

    def _update_covariance(self, pose, tensions, lengths) -> None:
        est = self.covariance
        if est is None:
            self.covariance_ok = False
            return
        try:
            jac = None
            if self._parameter_jacobian is not None:
                # dF/dtheta costs ~1 ms (36 parameters): refreshed every
                # PARAMETER_JACOBIAN_EVERY messages, it moves little in between
                self._parameter_age += 1
                if self._parameter_jacobian_value is None \
                        or self._parameter_age >= PARAMETER_JACOBIAN_EVERY:
                    self._parameter_jacobian_value = self._parameter_jacobian(
                        pose, tensions, lengths, self.wrench)
                    self._parameter_age = 0
                jac = self._parameter_jacobian_value
            ok = est.compute(pose, tensions, lengths, self.wrench, jac)
        except Exception as exc:  # the covariance must never cost the pose
            ok = False
            self.last_error = f'covariance: {type(exc).__name__}: {exc}'
        self.covariance_ok = bool(ok)
        if ok:
            if not self._covariance_in_message:
                cv.covariance_to_message(est.pose_covariance, self.pose_cov_msg)
            self.covariances_out += 1
        else:
            self.covariance_failed += 1
            self._log('warn', 'covariance', 'no covariance published: the Jacobian at the '
                                            'solution is singular or not finite')

    def _uncertainty_diagnostics(self) -> list:
        """Key/value pairs: covariance counts, tension stds, FK conditioning (last pose)."""
        values = [('covariances out', str(self.covariances_out)),
                  ('covariance failed', str(self.covariance_failed))]
        est = self.covariance
        if est is None or self.last_accepted is None:
            return values
        try:
            from cdpr_fk.uncertainty import conditioning
            acc, la, w = self.last_accepted
            if self.covariance_ok:
                std = np.sqrt(np.clip(np.diag(est.tension_covariance), 0.0, None))
                pstd = np.sqrt(np.clip(np.diag(est.pose_covariance), 0.0, None))
                values.append(('position std max (mm)', f'{pstd[:3].max() * 1e3:.4g}'))
                values.append(('rotation std max (deg)', f'{math.degrees(pstd[3:].max()):.4g}'))
                for name, s in zip(self.cable_names, std):
                    values.append((f'tension std {name} (N)', f'{s:.4g}'))
            cond = conditioning(self.model, acc.pose, acc.tensions, la, w)
            values.append(('conditioning position (m/m)', f'{cond.position:.4g}'))
            values.append(('conditioning rotation (rad/m)', f'{cond.rotation:.4g}'))
            values.append(('conditioning tension (N/m)', f'{cond.tension:.4g}'))
        except Exception as exc:  # diagnostics must never fail
            values.append(('uncertainty error', f'{type(exc).__name__}: {exc}'))
        return values


# ----------------------------------------------------------------------- node
def _make_node_class():
    from rcl_interfaces.msg import ParameterDescriptor
    from rclpy.clock import Clock, ClockType
    from rclpy.exceptions import ParameterUninitializedException
    from rclpy.node import Node
    from rclpy.parameter import Parameter

    class FkNode(Node):
        def __init__(self):
            super().__init__(NODE_NAME)
            from cdpr_fk.robot import load_robot, packaged_robot_path
            self._loggers = {}
            for name, (default, text) in PARAMETERS.items():
                if name == 'robot_description':
                    default = str(packaged_robot_path())
                self.declare_parameter(name, default, ParameterDescriptor(description=text))
            self.declare_parameter(
                'initial_pose', Parameter.Type.DOUBLE_ARRAY,
                ParameterDescriptor(
                    description='Initial pose [x, y, z, roll, pitch, yaw] (m, rad); '
                                'empty = cold start'))
            p = {name: self.get_parameter(name).value for name in PARAMETERS}
            try:
                initial = self.get_parameter('initial_pose').value
            except ParameterUninitializedException:   # not set, or [] in a params file
                initial = []
            if initial is None or isinstance(initial, str) and initial.strip() in ('', '[]'):
                initial = []
            if isinstance(initial, (int, float)):
                raise ConfigError(f'parameter initial_pose: expected 6 numbers, got {initial!r}')
            path = p['robot_description'] or str(packaged_robot_path())
            if p['ufknn.optimizer'] not in OPTIMIZERS:
                raise ConfigError(f"parameter ufknn.optimizer: {p['ufknn.optimizer']!r} is not "
                                  f"one of {', '.join(OPTIMIZERS)}")
            if p['executor'] not in EXECUTORS:
                raise ConfigError(f"parameter executor: {p['executor']!r} is not one of "
                                  f"{', '.join(EXECUTORS)}")
            self.executor_mode = p['executor']
            if not (p['diagnostics_period'] > 0 and math.isfinite(p['diagnostics_period'])):
                raise ConfigError('parameter diagnostics_period must be a finite number > 0 s')
            robot = load_robot(Path(path).expanduser())
            settings = {
                'hidden_nodes': int(p['ufknn.hidden_nodes']),
                'optimizer': p['ufknn.optimizer'],
                'learning_rate': float(p['ufknn.learning_rate']),
            }
            if float(p['ufknn.loss_threshold']) > 0:
                settings['loss_threshold'] = float(p['ufknn.loss_threshold'])
            if int(p['ufknn.max_iterations']) > 0:
                settings['max_iterations'] = int(p['ufknn.max_iterations'])
            try:
                initial = [float(v) for v in initial]
            except (TypeError, ValueError):
                raise ConfigError(
                    f'parameter initial_pose: expected 6 numbers, got {initial!r}') from None
            self.processor = FkProcessor(
                robot, solver=p['solver'], solver_settings=settings, mu=float(p['ufknn.mu']),
                initial_pose=initial,
                cold_start_after_failures=int(p['cold_start_after_failures']),
                stale_wrench_timeout=float(p['stale_wrench_timeout']), log=self._log)
            self._declare_uncertainty_parameters()
            # compile or load the numba kernels now, not on the first message
            from cdpr_fk.solvers import warm_up
            self._announce_kernel_compile()
            warm_up_s = warm_up(self.processor.model)
            try:
                in_qos = qos.sensor_input(p['input_reliability'])
            except ValueError as exc:
                raise ConfigError(f'parameter input_reliability: {exc}') from None

            # No default QoS-event handlers on the per-message endpoints: each adds
            # waitables the executor rebuilds its wait set with on every wake-up
            # (measured ~13 per wait), a large share of the per-message cost at 1 kHz.
            from rclpy.event_handler import PublisherEventCallbacks, SubscriptionEventCallbacks
            pub_events = PublisherEventCallbacks(use_default_callbacks=False)
            sub_events = SubscriptionEventCallbacks(use_default_callbacks=False)
            self.pose_pub = self.create_publisher(PoseStamped, topics.PLATFORM_POSE, qos.OUTPUT,
                                                  event_callbacks=pub_events)
            self.tension_pub = self.create_publisher(JointState, topics.CABLE_TENSIONS, qos.OUTPUT,
                                                     event_callbacks=pub_events)
            self.pose_cov_pub = self.create_publisher(
                PoseWithCovarianceStamped, topics.PLATFORM_POSE_WITH_COVARIANCE, qos.OUTPUT,
                event_callbacks=pub_events)
            self.diag_pub = self.create_publisher(DiagnosticArray, topics.DIAGNOSTICS,
                                                  qos.DIAGNOSTICS)
            self._wrench_sub = self.create_subscription(WrenchStamped, topics.GRAVITY_WRENCH,
                                                        self._on_wrench, qos.WRENCH_INPUT,
                                                        event_callbacks=sub_events)
            self._joint_sub = self.create_subscription(JointState, topics.JOINT_STATES,
                                                       self._on_joint_state, in_qos,
                                                       event_callbacks=sub_events)
            self._diag_msg = DiagnosticArray()
            # steady clock: diagnostics keep coming while /clock is paused
            self.create_timer(float(p['diagnostics_period']), self._publish_diagnostics,
                              clock=Clock(clock_type=ClockType.STEADY_TIME))
            self._setup_seed_requests()
            self._setup_visualization()
            initial_txt = 'cold start' if self.processor.initial_pose is None else \
                f'initial pose {self.processor.initial_pose.tolist()}'
            self.get_logger().info(
                f"cdpr_fk ready: robot '{robot.name}' ({robot.num_cables} cables, "
                f"{robot.source}), solver {p['solver']}, {initial_txt}, "
                f'input {self.resolve_topic_name(topics.JOINT_STATES)}, '
                f'kernels ready in {warm_up_s:.2f} s')

        def _declare_uncertainty_parameters(self) -> None:
            """Declare the uncertainty.* parameters and configure the processor's covariance."""
            values = {}
            for name, (default, text) in UNCERTAINTY_PARAMETERS.items():
                self.declare_parameter(name, default, ParameterDescriptor(
                    description=text, dynamic_typing=True))
                values[name] = self.get_parameter(name).value
            include = values['uncertainty.include_model_parameters']
            if not isinstance(include, bool):
                raise ConfigError('parameter uncertainty.include_model_parameters: expected true '
                                  f'or false, got {include!r}')
            try:
                self.processor.configure_uncertainty(values['uncertainty.length_std'],
                                                     values['uncertainty.wrench_std'])
            except ConfigError as exc:
                raise ConfigError(f'parameter {exc}') from None
            est = self.processor.covariance
            self.get_logger().info(
                f'platform_pose_with_covariance: length std {est.length_std.tolist()} m, '
                f'wrench std {est.wrench_std.tolist()} [N, N m]')
            if include:
                from cdpr_fk.uncertainty import calibrated_parameter_term
                cov, jacobian, reason = calibrated_parameter_term(self.processor.model)
                if cov is None:
                    self.get_logger().info(
                        f'uncertainty.include_model_parameters is true but {reason}: the '
                        'covariance holds the length and wrench noise only')
                else:
                    try:
                        self.processor.configure_uncertainty(
                            values['uncertainty.length_std'], values['uncertainty.wrench_std'],
                            parameter_covariance=cov, parameter_jacobian=jacobian)
                    except ConfigError as exc:
                        raise ConfigError(f'robot_description calibration record: {exc}') from None
                    self.get_logger().info(
                        f'platform_pose_with_covariance includes the covariance of {len(cov)} '
                        'calibrated model parameters')

        def _log(self, level: str, key: str, text: str) -> None:
            # one logger object per key: rclpy throttles per logger and call site
            logger = self._loggers.get(key)
            if logger is None:
                from rclpy.logging import get_logger
                logger = self._loggers[key] = get_logger(self.get_logger().name)
            if level == 'info':
                logger.info(text, throttle_duration_sec=2.0)
            elif level == 'error':
                logger.error(text, throttle_duration_sec=2.0)
            else:
                logger.warning(text, throttle_duration_sec=2.0)

        def _on_wrench(self, msg: WrenchStamped) -> None:
            self.processor.handle_wrench(msg)

        def _on_joint_state(self, msg: JointState) -> None:
            self._handle_joint_state(msg)
            # Drain what else is queued: one executor wake-up (~0.2 ms of rclpy
            # overhead here) per burst instead of per message, so a node that
            # fell behind for a moment catches up at the solve rate.
            handle = self._joint_sub.handle
            for _ in range(100):
                with handle:
                    taken = handle.take_message(JointState, False)
                if taken is None:
                    break
                self._handle_joint_state(taken[0])

        def _handle_joint_state(self, msg: JointState) -> None:
            out = self.processor.handle_joint_state(msg)
            if out is not None:
                self.pose_pub.publish(out[0])
                self.tension_pub.publish(out[1])
                if self.processor.covariance_ok:
                    self.pose_cov_pub.publish(self.processor.pose_cov_msg)

        def _publish_diagnostics(self) -> None:
            msg = self._diag_msg
            msg.header.stamp = self.get_clock().now().to_msg()
            msg.status = [self.processor.diagnostic_status()]
            self.diag_pub.publish(msg)

        def _announce_kernel_compile(self) -> None:
            # say it before the silence: compiling takes ~20 s, loading the cache < 1 s
            from cdpr_fk.warmup import kernel_cache_missing
            missing = kernel_cache_missing()
            if missing:
                self.get_logger().warning(
                    f"compiling numba kernels ({', '.join(missing)} not cached: first start after "
                    'an install, ~20 s; not ready until then). Run cdpr_fk_warmup once after '
                    'colcon build / pip install so that no start waits for the compiler')
            elif missing is None:
                self.get_logger().info('loading numba kernels (cache in NUMBA_CACHE_DIR; '
                                       '~20 s if they are compiled now)')

        # ------------------------------------------------- ~/reset and initialpose
        def _setup_seed_requests(self) -> None:
            from geometry_msgs.msg import PoseWithCovarianceStamped
            from rclpy.qos import QoSProfile
            from std_srvs.srv import Trigger
            self._reset_srv = self.create_service(Trigger, topics.RESET_SERVICE, self._on_reset)
            # reliable, volatile: what RViz's "2D Pose Estimate" tool publishes with
            self._initial_pose_sub = self.create_subscription(
                PoseWithCovarianceStamped, topics.INITIAL_POSE, self._on_initial_pose,
                QoSProfile(depth=10))

        def _on_reset(self, request, response):
            self.processor.request_cold_start()
            response.success = True
            response.message = ('warm start forgotten: the next joint_states message is solved '
                                'by a cold start')
            self.get_logger().info(f'~/reset: {response.message}')
            return response

        def _on_initial_pose(self, msg) -> None:
            from cdpr_msgs_py import rviz
            self.processor.request_initial_pose(rviz.pose_with_covariance_to_array(msg),
                                                msg.header.frame_id)

        # ------------------------------------------------- cable_markers and /tf
        def _setup_visualization(self) -> None:
            """Marker and TF publishers, each driven by its own steady-clock timer."""
            from rclpy.qos import QoSProfile

            from cdpr_msgs_py import rviz
            p = {}
            for name, (default, text) in VISUALIZATION_PARAMETERS.items():
                self.declare_parameter(name, default, ParameterDescriptor(
                    description=text, dynamic_typing=isinstance(default, float)))
                p[name] = self.get_parameter(name).value
            try:
                markers_rate, tf_rate = float(p['markers_rate']), float(p['tf_rate'])
            except (TypeError, ValueError):
                raise ConfigError(f'parameters markers_rate and tf_rate must be numbers (Hz), got '
                                  f"{p['markers_rate']!r} and {p['tf_rate']!r}") from None
            if not isinstance(p['publish_tf'], bool):
                raise ConfigError('parameter publish_tf must be true or false, got '
                                  f"{p['publish_tf']!r}")
            if not (math.isfinite(markers_rate) and markers_rate >= 0):
                raise ConfigError(f'parameter markers_rate must be >= 0 Hz, got {markers_rate}')
            if not (math.isfinite(tf_rate) and tf_rate > 0):
                raise ConfigError(f'parameter tf_rate must be > 0 Hz, got {tf_rate}')
            robot, model = self.processor.robot, self.processor.model
            self._box = rviz.platform_box(model.anchor_points)
            # swivel pulleys: C_i moves with the pose; without them C_i = A_i
            self._leave_points = getattr(model, 'cable_leave_points', None)
            self._viz_failed = False
            steady = Clock(clock_type=ClockType.STEADY_TIME)
            self.markers_pub = None
            if markers_rate > 0:
                from visualization_msgs.msg import MarkerArray
                self.markers_pub = self.create_publisher(MarkerArray, topics.CABLE_MARKERS,
                                                         QoSProfile(depth=10))
                self.create_timer(1.0 / markers_rate, self._publish_markers, clock=steady)
            self.tf_pub = None
            self._tf_stamp_ns = None
            if p['publish_tf']:
                try:
                    from tf2_msgs.msg import TFMessage
                except ImportError:
                    self.get_logger().info(
                        f'publish_tf: tf2_msgs cannot be imported, so no {robot.base_frame} -> '
                        f'{robot.platform_frame} transform on {topics.TF} (install tf2_msgs, '
                        'e.g. ros-jazzy-tf2-msgs; cable_markers and platform_pose are in '
                        'the base frame and need no TF)')
                else:
                    # tf2_ros.TransformBroadcaster's QoS: reliable, volatile, depth 100
                    self.tf_pub = self.create_publisher(TFMessage, topics.TF,
                                                        QoSProfile(depth=100))
                    self._tf_msg = TFMessage(transforms=[rviz.pose_to_transform(
                        np.zeros(6), self.processor.pose_msg.header.stamp, robot.base_frame,
                        robot.platform_frame)])
                    self.create_timer(1.0 / tf_rate, self._publish_tf, clock=steady)

        def _latest_pose(self):
            """(pose (6,), tensions (m,), stamp) of the last published pose, or None."""
            accepted = self.processor.last_accepted
            if accepted is None:
                return None
            return accepted[0].pose, accepted[0].tensions, self.processor.pose_msg.header.stamp

        def _publish_markers(self) -> None:
            from cdpr_msgs_py import rviz
            latest = self._latest_pose()
            if latest is None:
                return
            pose, tensions, stamp = latest
            try:
                model, robot = self.processor.model, self.processor.robot
                leave = (model.exit_points if self._leave_points is None
                         else self._leave_points(pose))
                anchors = pose[:3] + model.cable_geometry(pose)[1]
                msg = rviz.cable_markers(leave, anchors, tensions, robot.tension_min,
                                         robot.tension_max, pose, self._box[0], self._box[1],
                                         stamp, robot.base_frame)
            except Exception as exc:  # visualization must never stop the node
                if not self._viz_failed:
                    self._viz_failed = True
                    self.get_logger().error(f'cable_markers: {type(exc).__name__}: {exc}')
                return
            self.markers_pub.publish(msg)

        def _publish_tf(self) -> None:
            from cdpr_msgs_py import rviz
            latest = self._latest_pose()
            if latest is None:
                return
            pose, _, stamp = latest
            stamp_ns = cv.stamp_to_ns(stamp)
            if stamp_ns == self._tf_stamp_ns:   # tf2 warns about repeated stamps
                return
            self._tf_stamp_ns = stamp_ns
            transform = self._tf_msg.transforms[0]
            rviz.pose_to_transform(pose, stamp, transform.header.frame_id,
                                   transform.child_frame_id, out=transform)
            self.tf_pub.publish(self._tf_msg)

    return FkNode


def main(args=None) -> int:
    import rclpy
    from rclpy.exceptions import ParameterException
    from rclpy.executors import ExternalShutdownException

    from cdpr_fk.robot import RobotFileError

    rclpy.init(args=args)
    node = None
    code = 0
    try:
        try:
            node = _make_node_class()()
        except (RobotFileError, ConfigError, ParameterException) as exc:
            code = 1
            rclpy.logging.get_logger(NODE_NAME).error(f'cdpr_fk: error: {exc}')
        except (ValueError, TypeError) as exc:   # e.g. a solver setting out of range
            code = 1
            rclpy.logging.get_logger(NODE_NAME).error(
                f'cdpr_fk: error: bad configuration: {type(exc).__name__}: {exc}')
        if node is not None:
            # Start-up leaves ~130k long-lived objects (numba, llvmlite, rclpy); a
            # full garbage collection over them takes ~35 ms, a latency spike of
            # 35 messages at 1 kHz. Freezing them keeps collections to what the
            # message loop itself allocates.
            gc.collect()
            gc.freeze()
            if node.executor_mode == 'lean':
                from cdpr_fk.nodes import lean_spin
                lean_spin.spin(node, {node._joint_sub: node._handle_joint_state,
                                      node._wrench_sub: node._on_wrench})
            else:
                # SingleThreadedExecutor: rclpy.experimental.EventsExecutor (7.1.6)
                # was tried and busy-loops at 100 % CPU without delivering messages.
                rclpy.spin(node)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        if node is not None:
            try:
                node.destroy_node()
            except Exception:
                pass
        rclpy.try_shutdown()
    if code:
        sys.exit(code)
    return 0


if __name__ == '__main__':
    main()

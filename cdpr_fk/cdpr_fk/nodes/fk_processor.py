"""
fk_node's message handling without ROS spinning: convert -> validate -> estimate -> fill.

:class:`FkProcessor` turns input messages into arrays, rejects bad ones
(counted by reason), hands the rest to the estimator
(:mod:`cdpr_fk.estimator`) and fills the preallocated output messages from
the estimator's buffers. It imports no rclpy (not even through
``cdpr_msgs_py.qos``): the node, the tests and offline tools drive it alike.
"""
from __future__ import annotations

from collections import Counter
import math
from typing import Callable

from cdpr_fk.estimator import (ConfigError, Estimator, make_estimator,
                               resolve_dynamics_model, STATUS_OK)
from cdpr_fk.nodes import fk_outputs
from cdpr_fk.nodes.fk_config import FkConfig, SPECS_BY_NAME
from cdpr_fk.sensors import tensions_from_load_cells, tilt_angles
from cdpr_msgs_py import conversions as cv
from cdpr_msgs_py import motion
from cdpr_msgs_py import sensor_inputs as si
from geometry_msgs.msg import PoseStamped, WrenchStamped
import numpy as np
from sensor_msgs.msg import JointState

#: Rejection reason of an initialpose message that is not a finite pose in the base frame.
REJECT_INITIAL_POSE = 'bad_initialpose'
#: Labels of the optional inputs in diagnostics ("<label> received", ...).
IMU_LABEL = 'imu'
TENSIONS_LABEL = 'measured_tensions'

_ATTRIBUTES = {spec.attribute: spec.name for spec in SPECS_BY_NAME.values()}


class InputCounters:
    """
    Counters and the latest accepted stamp of one optional input (imu, measured_tensions).

    ``used`` / ``stale``: joint_states solves that had a sample of this input
    within ``fusion.max_age`` of their stamp / only an older (or much newer) one.
    """

    def __init__(self, label: str, reasons: tuple[str, ...]):
        self.label = label
        self.reasons = reasons
        self.received = 0
        self.rejected: Counter[str] = Counter()
        self.used = 0
        self.stale = 0
        self.last_stamp_ns: int | None = None

    def from_the_past(self, stamp_ns: int) -> str:
        """Return why a sample stamped ``stamp_ns`` is older than the last one ('': it is not)."""
        last = self.last_stamp_ns
        if last is None or stamp_ns >= last:
            return ''
        return (f'stamp {stamp_ns * 1e-9:.6f} s is before the previous {self.label} stamp '
                f'{last * 1e-9:.6f} s')

    def fresh(self, stamp_ns: int, max_age_ns: int) -> bool:
        """Count and tell whether the latest sample may be used for a solve at ``stamp_ns``."""
        if self.last_stamp_ns is None:
            return False
        if abs(stamp_ns - self.last_stamp_ns) > max_age_ns:
            self.stale += 1
            return False
        self.used += 1
        return True

    def state(self, stamp_ns: int | None, max_age_ns: int) -> str:
        """Return 'none yet', 'active' or 'stale: last N s ago' (stamp time)."""
        if self.last_stamp_ns is None:
            return 'none yet'
        if stamp_ns is None or abs(stamp_ns - self.last_stamp_ns) <= max_age_ns:
            return 'active'
        return f'stale: last {(stamp_ns - self.last_stamp_ns) * 1e-9:.1f} s ago'

    def values(self, stamp_ns: int | None, max_age_ns: int) -> list[tuple[str, str]]:
        """Return the diagnostics key/value pairs of this input."""
        label = self.label
        out = [(f'{label} received', str(self.received)),
               (f'{label} rejected', str(sum(self.rejected.values()))),
               (f'{label} used', str(self.used)), (f'{label} stale', str(self.stale)),
               (f'{label} state', self.state(stamp_ns, max_age_ns))]
        out += [(f'{label} rejected {r}', str(self.rejected.get(r, 0))) for r in self.reasons]
        return out


class FkProcessor:
    """
    Message handling of fk_node (one robot, one estimator).

    ``FkProcessor(robot, config=None, log=None, estimator=None, **fields)``:
    ``config`` an :class:`FkConfig` (default: the defaults), ``fields``
    FkConfig field values that override it (``solver='newton'``,
    ``cold_start_after_failures=2``, ...); ``estimator`` replaces the one
    ``dynamics.model`` names (tests, offline tools).

    ``handle_joint_state(msg)`` returns ``(pose_msg, tension_msg)`` for an
    accepted message or None; the covariance message (``pose_cov_msg``,
    valid when ``covariance_ok``) and the odometry (``odometry_msg``, when
    ``odometry_ok``) share the pose message's header. Messages are
    preallocated and refilled by the next call (publish them first).
    ``handle_wrench``, ``handle_imu``, ``handle_tensions`` return whether
    the input was accepted. ``log(level, key, text)`` receives the events
    worth logging; ``key`` groups them for throttling.

    ``solving`` (False while the lifecycle node is inactive): joint_states
    are counted, not solved. ``want_covariance``: compute the covariance
    (False while nobody subscribes to it).
    """

    def __init__(self, robot, config: FkConfig | None = None,
                 log: Callable[[str, str, str], None] | None = None,
                 estimator: Estimator | None = None, **fields):
        unknown = sorted(set(fields) - set(_ATTRIBUTES))
        if unknown:
            raise TypeError(f'FkProcessor: unknown configuration field {unknown[0]!r}')
        config = (config or FkConfig()).with_values(
            {_ATTRIBUTES[k]: list(v) if isinstance(v, np.ndarray) else v
             for k, v in fields.items()})
        self.config = config
        self.robot = robot
        self._log = log or (lambda level, key, text: None)
        if estimator is None:
            self.dynamics_model, self.dynamics_reason = resolve_dynamics_model(
                config.dynamics_model, robot)
            estimator = make_estimator(self.dynamics_model, robot, config, self._log)
        else:
            self.dynamics_model, self.dynamics_reason = estimator.name, 'given'
        self.estimator = estimator
        self.model = estimator.model
        self.solving = True
        self.want_covariance = True

        self.cable_names = tuple(robot.cable_names)
        self.matcher = cv.JointNameMatcher(robot.joint_names, self.cable_names)
        self._offset = np.asarray(robot.length_offset, dtype=float)
        self._per_unit = np.asarray(robot.length_per_unit, dtype=float)
        # until a gravity_wrench arrives the estimator gets wrench=None: the weight at
        # the solved pose (the torque of an off-centre centre of mass included)
        self._wrench_buf = np.empty(6)
        self.wrench: np.ndarray | None = None
        self.wrench_stamp_ns: int | None = None
        self.pose_msg = PoseStamped()
        self.pose_msg.header.frame_id = robot.base_frame
        self.tension_msg = cv.make_tension_template(self.cable_names, robot.base_frame)
        self.pose_cov_msg = cv.make_pose_with_covariance_template(self.pose_msg)
        self.covariance_ok = False          # the last accepted message has a covariance
        self.odometry_msg = None
        self.odometry_ok = False
        self._init_optional_inputs()

        # statistics
        self.messages_in = 0
        self.messages_out = 0
        self.messages_inactive = 0
        self.wrenches_in = 0
        self.rejected: Counter[str] = Counter()      # input rejections by reason
        self.stamp_backwards = 0
        self.last_error = ''
        self.last_stamp_ns: int | None = None
        self.initial_poses_received = 0
        self.apply_config(config)

    # ------------------------------------------------------------- configuration
    def apply_config(self, config: FkConfig) -> None:
        """Apply the live parameters of ``config`` (ConfigError naming the parameter)."""
        self.estimator.configure(config)
        self.config = config
        self.stale_wrench_timeout = config.stale_wrench_timeout
        self._max_age_ns = int(round(config.fusion_max_age * 1e9))
        self._imu_reader.default_variances = (config.fusion_accel_std ** 2,
                                              config.fusion_gyro_std ** 2,
                                              config.fusion_tilt_std ** 2)
        self._load_cell_variances[:] = (config.fusion_tension_std / self._load_cell_gain) ** 2

    def configure_uncertainty(self, *args, **kwargs) -> None:
        """Set the covariance's input noise (the static estimator's configure_uncertainty)."""
        self.estimator.configure_uncertainty(*args, **kwargs)

    # ------------------------------------------------------------- encoders and wrench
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
        """Convert -> validate -> estimate; ``(pose_msg, tension_msg)`` or None."""
        self.messages_in += 1
        if not self.solving:
            self.messages_inactive += 1
            return None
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
            # the optional inputs restart with it: their next stamps are no "past"
            self.imu_input.last_stamp_ns = self.tension_input.last_stamp_ns = None
        self.last_stamp_ns = ns
        est = self.estimator
        imu = self._latest_imu if self.imu_input.fresh(ns, self._max_age_ns) else None
        tensions = (self._latest_tensions if self.tension_input.fresh(ns, self._max_age_ns)
                    else None)
        est.want_covariance = self.want_covariance
        status = est.add_lengths(ns, lengths, self.wrench, imu, tensions)
        if status != STATUS_OK:
            self.last_error = est.last_error
            self.covariance_ok = self.odometry_ok = False
            return None
        cv.pose_to_pose_stamped(est.pose, stamp, out=self.pose_msg)
        cv.tensions_to_joint_state(self.cable_names, est.tensions, est.elongated, stamp,
                                   out=self.tension_msg)
        cov = est.pose_covariance
        # a rigid_body estimate always has its covariance (the odometry carries it);
        # platform_pose_with_covariance only while somebody subscribes
        self.covariance_ok = cov is not None and self.want_covariance
        if self.covariance_ok:
            cv.covariance_to_message(cov, self.pose_cov_msg)
        elif self.want_covariance:
            self.last_error = est.last_error
        self.odometry_ok = est.twist is not None
        if self.odometry_ok:
            if self.odometry_msg is None:
                self.odometry_msg = motion.make_odometry_template(self.pose_msg,
                                                                  self.robot.platform_frame)
            motion.fill_odometry(self.odometry_msg, cov, est.twist, est.twist_covariance)
        self.messages_out += 1
        return self.pose_msg, self.tension_msg

    def _reject(self, rej: cv.Rejection):
        self.rejected[rej.reason] += 1
        self.last_error = str(rej)
        self._log('warn', rej.reason, f'rejected input: {rej}')
        return None

    # ------------------------------------------------------------- imu and load cells
    def _init_optional_inputs(self) -> None:
        robot = self.robot
        m = len(self.cable_names)
        self.imu_input = InputCounters(IMU_LABEL, si.IMU_REJECTION_REASONS)
        self.tension_input = InputCounters(TENSIONS_LABEL, si.TENSIONS_REJECTION_REASONS)
        self._imu_reader = si.ImuReader()
        self._latest_imu = si.ImuSample()       # swapped with the reader's (no copy)
        self._tension_reader = si.TensionReader(self.cable_names)
        self._latest_tensions = si.TensionSample(m)
        self._load_cell_gain = np.broadcast_to(np.asarray(robot.load_cell_gain, float), (m,))
        self._load_cell_offset = np.broadcast_to(np.asarray(robot.load_cell_offset, float), (m,))
        self._load_cell_variances = np.empty(m)
        self._up = np.empty(3)
        self._mount = None
        if robot.imu is not None:
            from cdpr_fk.sensors import mount_rotation, tilt_angles
            self._mount = np.ascontiguousarray(mount_rotation(robot.imu.orientation))
            tilt_angles(np.array([0.0, 0.0, 1.0]))      # compile/load it now, not at 1 kHz

    def _reject_input(self, counters: InputCounters, reason: str, text: str) -> bool:
        counters.rejected[reason] += 1
        self.last_error = f'{counters.label} {reason}: {text}'
        self._log('warn', f'{counters.label}_{reason}', f'rejected {counters.label}: {text}')
        return False

    def handle_imu(self, msg) -> bool:
        """Validate a sensor_msgs/Imu (robot-aware) and hand it to the estimator."""
        counters = self.imu_input
        counters.received += 1
        mount = self.robot.imu
        if mount is None:
            return self._reject_input(counters, si.IMU_NOT_CONFIGURED,
                                      'the robot file has no imu mount (key imu)')
        frame = msg.header.frame_id
        if frame and frame != mount.frame_id:
            return self._reject_input(counters, si.IMU_WRONG_FRAME,
                                      f"frame_id '{frame}', expected the robot file's imu "
                                      f"frame '{mount.frame_id}' (or empty)")
        sample, rej = self._imu_reader.read(msg)
        if rej is not None:
            return self._reject_input(counters, rej.reason, rej.detail)
        why = counters.from_the_past(sample.stamp_ns)
        if why:
            return self._reject_input(counters, si.IMU_STAMP_BACKWARDS, why)
        why = self._platform_tilt(sample)
        if why:
            return self._reject_input(counters, si.IMU_TILT, why)
        counters.last_stamp_ns = sample.stamp_ns
        self._latest_imu, self._imu_reader.sample = sample, self._latest_imu
        self.estimator.add_imu(sample.stamp_ns, sample)
        return True

    def _platform_tilt(self, sample) -> str:
        """Fill ``sample.platform_tilt`` (roll, pitch of the platform); why it is refused or ''."""
        up = self._up
        if sample.has_specific_force:       # at rest the specific force points up
            np.dot(self._mount, sample.specific_force, out=up)
        elif sample.has_orientation:        # up in the IMU frame: row 2 of R_world_imu
            up_imu = cv.quaternion_to_matrix(*sample.orientation)[2]
            np.dot(self._mount, up_imu, out=up)
        else:                               # angular rate only: no tilt to check
            sample.platform_tilt[:] = np.nan
            return ''
        if not any(up.tolist()):            # (a numpy reduction costs ~1 us more)
            return 'the specific force is zero: no direction of gravity, no tilt'
        roll, pitch = tilt_angles(up)
        sample.platform_tilt[0], sample.platform_tilt[1] = roll, pitch
        if abs(roll) <= 0.5 * math.pi:
            return ''
        return ('the platform tilt implied through the imu mount is beyond 90 deg (roll '
                f'{math.degrees(roll):.1f} deg, pitch {math.degrees(pitch):.1f} deg)')

    def handle_tensions(self, msg: JointState) -> bool:
        """Validate a measured_tensions JointState and hand the tensions to the estimator."""
        counters = self.tension_input
        counters.received += 1
        sample, rej = self._tension_reader.read(msg)
        if rej is not None:
            return self._reject_input(counters, rej.reason, rej.detail)
        why = counters.from_the_past(sample.stamp_ns)
        if why:
            return self._reject_input(counters, si.TENSIONS_STAMP_BACKWARDS, why)
        tensions_from_load_cells(sample.readings, self._load_cell_gain, self._load_cell_offset,
                                 out=sample.tensions)
        if sample.tensions.min() < 0.0:     # (the readings are finite: checked by the reader)
            i = int(np.flatnonzero(sample.tensions < 0.0)[0])
            return self._reject_input(counters, si.TENSIONS_NEGATIVE,
                                      f"tension of cable '{self.cable_names[i]}' is "
                                      f'{sample.tensions[i]:.6g} N (reading '
                                      f'{sample.readings[i]:.6g} N)')
        np.copyto(sample.variances, self._load_cell_variances)
        counters.last_stamp_ns = sample.stamp_ns
        self._latest_tensions, self._tension_reader.sample = sample, self._latest_tensions
        self.estimator.add_tensions(sample.stamp_ns, sample.tensions, sample.variances)
        return True

    # ------------------------------------------------------------- reset and initialpose
    def request_cold_start(self) -> None:
        """Forget the warm start: the next message is solved by a cold start."""
        self.estimator.request_cold_start()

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
        self.estimator.request_initial_pose(pose)
        self._log('info', 'initialpose', f'initialpose {np.round(pose, 4).tolist()}: the next '
                                         'message is solved from it')
        return True

    # ------------------------------------------------------------- diagnostics
    def wrench_is_stale(self) -> bool:
        """Tell whether the latest wrench is older than stale_wrench_timeout (stamp time)."""
        if (self.stale_wrench_timeout <= 0 or self.wrench_stamp_ns is None
                or self.last_stamp_ns is None):
            return False
        return (self.last_stamp_ns - self.wrench_stamp_ns) * 1e-9 > self.stale_wrench_timeout

    def diagnostic_values(self) -> list[tuple[str, str]]:
        """Return every key/value pair of the ``cdpr_fk: solver`` status (docs/fk_node.md)."""
        est = self.estimator
        values = [
            ('robot', self.robot.name),
            ('messages in', str(self.messages_in)),
            ('messages out', str(self.messages_out)),
            ('messages rejected', str(sum(self.rejected.values()))),
            ('messages while inactive', str(self.messages_inactive)),
            ('solves failed', str(sum(est.failed.values()))),
            ('wrenches in', str(self.wrenches_in)),
            ('wrench source', 'gravity_wrench topic' if self.wrench is not None
             else 'robot weight (no gravity_wrench yet)'),
            ('stamp went backwards', str(self.stamp_backwards)),
            ('last error', self.last_error),
            ('initial poses received', str(self.initial_poses_received)),
        ] + est.diagnostics()
        for reason in cv.REJECTION_REASONS:
            values.append((f'rejected {reason}', str(self.rejected.get(reason, 0))))
        for reason, count in sorted(self.rejected.items()):
            if reason not in cv.REJECTION_REASONS:
                values.append((f'rejected {reason}', str(count)))
        values.append(('stale wrench', str(self.wrench_is_stale()).lower()))
        for counters in (self.imu_input, self.tension_input):
            values += counters.values(self.last_stamp_ns, self._max_age_ns)
        return values

    def diagnostic_status(self, hardware_id: str = '', extra=()):
        """
        Build the ``cdpr_fk: solver`` DiagnosticStatus (stability computed here).

        ``extra``: key/value pairs put first (the node's lifecycle state).
        """
        values = list(extra) + self.diagnostic_values()
        level, message = fk_outputs.status_level(
            dict(values), self.messages_in - self.messages_inactive, self.messages_out,
            sum(self.rejected.values()), self.wrench_is_stale())
        return fk_outputs.diagnostic_status(values, level, message,
                                            hardware_id or self.robot.name)


__all__ = ['ConfigError', 'FkProcessor', 'InputCounters', 'REJECT_INITIAL_POSE']

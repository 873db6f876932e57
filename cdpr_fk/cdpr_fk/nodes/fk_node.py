"""
fk_node (node name ``cdpr_fk``): online forward kinematics of a suspended CDPR.

Subscribes ``joint_states`` (winch encoders, matched to cables by name),
``gravity_wrench``, and the optional ``imu`` and ``measured_tensions``;
publishes ``platform_pose``, ``cable_tensions``,
``platform_pose_with_covariance`` (while somebody subscribes to it),
``cable_markers``, ``/tf`` and ``/diagnostics`` (status ``cdpr_fk:
solver``). See INTERFACE.md and docs/fk_node.md.

The node is thin: its parameters are :class:`~cdpr_fk.nodes.fk_config.FkConfig`,
the per-message work is :class:`~cdpr_fk.nodes.fk_processor.FkProcessor`
(no rclpy), the pose comes from an estimator (:mod:`cdpr_fk.estimator`).
Everything is built once at configure time; the hot inputs are served by
the lean spin loop (:mod:`cdpr_fk.nodes.lean_spin`) unless ``executor:=rclpy``.
"""
from __future__ import annotations

import array
import gc
from pathlib import Path
import sys

from cdpr_fk.nodes import fk_config
from cdpr_fk.nodes.fk_config import ConfigError, FkConfig, NODE_NAME, PARAMETER_SPECS
from cdpr_fk.nodes.fk_outputs import Visualization
from cdpr_fk.nodes.fk_processor import FkProcessor
from cdpr_msgs_py import qos, topics
from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import PoseStamped, PoseWithCovarianceStamped, WrenchStamped
from rcl_interfaces.msg import FloatingPointRange, IntegerRange, ParameterDescriptor
from rclpy.clock import Clock, ClockType
from rclpy.event_handler import PublisherEventCallbacks, SubscriptionEventCallbacks
from rclpy.exceptions import ParameterUninitializedException
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.qos import QoSProfile
from sensor_msgs.msg import Imu, JointState

__all__ = ['ConfigError', 'FkNode', 'FkProcessor', 'main', 'NODE_NAME']

#: Seconds between two log lines of one kind (rclpy throttles per logger and call site).
LOG_THROTTLE = 2.0


class StartupError(RuntimeError):
    """fk_node cannot start; the one error line is already logged."""


def parameter_descriptor(spec) -> ParameterDescriptor:
    """Return the ROS descriptor of a ParameterSpec: description with unit, range, read-only."""
    d = ParameterDescriptor(description=spec.text(), additional_constraints=spec.constraints(),
                            read_only=spec.read_only)
    if spec.kind == fk_config.INTEGER:
        d.integer_range = [IntegerRange(from_value=int(spec.low), to_value=int(spec.high),
                                        step=0)]
    elif spec.kind == fk_config.DOUBLE:
        # dynamic typing: "-p markers_rate:=10" (an integer) is accepted and checked
        d.dynamic_typing = True
        d.floating_point_range = [FloatingPointRange(from_value=float(spec.low),
                                                     to_value=float(spec.high), step=0.0)]
    elif spec.kind in (fk_config.DOUBLES, fk_config.DOUBLE_ARRAY) \
            and spec.name != 'initial_pose':
        d.dynamic_typing = True
    return d


def _plain(value):
    """Return a parameter value as FkConfig takes it (rclpy's arrays as lists)."""
    if isinstance(value, (array.array, tuple, list)) or type(value).__name__ == 'ndarray':
        return [v.item() if hasattr(v, 'item') else v for v in value]
    return value


class FkNode(Node):
    """
    The fk_node ROS node: parameters, publishers, subscriptions and timers around a processor.

    ``FkNode(**node_kwargs)`` declares every parameter of :data:`PARAMETER_SPECS`,
    validates them (:class:`StartupError` after one error line), loads the
    robot file, builds the processor and its estimator, compiles the kernels
    and starts publishing. Subclasses may override :meth:`make_processor`.
    """

    def __init__(self, **node_kwargs):
        super().__init__(NODE_NAME, **node_kwargs)
        self._loggers = {}
        #: Incremented whenever entities are created or destroyed (lean_spin rebuilds).
        self.entities_revision = 0
        self.processor: FkProcessor | None = None
        try:
            self.config = self._declare_parameters()
        except ConfigError as exc:
            self._startup_error(exc)
        self.executor_mode = self.config.executor
        self._configure()
        self._activate()

    # ------------------------------------------------------------- parameters
    def _declare_parameters(self) -> FkConfig:
        from cdpr_fk.robot import packaged_robot_path
        values = {}
        for spec in PARAMETER_SPECS:
            descriptor = parameter_descriptor(spec)
            if spec.name == 'initial_pose':
                self.declare_parameter(spec.name, Parameter.Type.DOUBLE_ARRAY, descriptor)
                try:
                    value = self.get_parameter(spec.name).value
                except ParameterUninitializedException:   # not set, or [] in a params file
                    value = []
                if value is None or isinstance(value, str) and value.strip() in ('', '[]'):
                    value = []
            else:
                default = spec.default
                if spec.name == 'robot_description':
                    default = str(packaged_robot_path())
                if isinstance(default, tuple):
                    default = list(default)
                self.declare_parameter(spec.name, default, descriptor)
                value = self.get_parameter(spec.name).value
            values[spec.name] = _plain(value)
        return FkConfig.from_values(values)

    def _startup_error(self, exc) -> None:
        self.get_logger().error(f'cdpr_fk: error: {exc}')
        raise StartupError(str(exc)) from None

    # ------------------------------------------------------------- configure / activate
    def make_processor(self, robot) -> FkProcessor:
        """Return the processor of ``robot`` with this node's configuration."""
        return FkProcessor(robot, self.config, log=self._log)

    def _configure(self) -> None:
        """Load the robot, build processor and estimator, compile; create the endpoints."""
        from cdpr_fk.robot import load_robot, packaged_robot_path, RobotFileError
        path = self.config.robot_description or str(packaged_robot_path())
        try:
            robot = load_robot(Path(path).expanduser())
            self.processor = self.make_processor(robot)
        except (RobotFileError, ConfigError) as exc:
            self._startup_error(exc)
        except (ValueError, TypeError) as exc:   # e.g. a solver setting out of range
            self._startup_error(f'bad configuration: {type(exc).__name__}: {exc}')
        processor = self.processor
        self.get_logger().info(f'dynamics.model {self.config.dynamics_model}: '
                               f'{processor.dynamics_model} ({processor.dynamics_reason})')
        # compile or load the numba kernels now, not on the first message
        self._announce_kernel_compile()
        self._warm_up_s = processor.estimator.warm_up()
        self._create_endpoints()

    def _create_endpoints(self) -> None:
        in_qos = qos.sensor_input(self.config.input_reliability)
        # No default QoS-event handlers on the per-message endpoints: each adds
        # waitables the executor rebuilds its wait set with on every wake-up
        # (measured ~13 per wait), a large share of the per-message cost at 1 kHz.
        pub_events = PublisherEventCallbacks(use_default_callbacks=False)
        sub_events = SubscriptionEventCallbacks(use_default_callbacks=False)
        self.pose_pub = self.create_publisher(PoseStamped, topics.PLATFORM_POSE, qos.OUTPUT,
                                              event_callbacks=pub_events)
        self.tension_pub = self.create_publisher(JointState, topics.CABLE_TENSIONS, qos.OUTPUT,
                                                 event_callbacks=pub_events)
        # the covariance is computed only while somebody subscribes: the count is
        # kept by the publisher's matched event, not asked per message
        self.pose_cov_pub = self.create_publisher(
            PoseWithCovarianceStamped, topics.PLATFORM_POSE_WITH_COVARIANCE, qos.OUTPUT,
            event_callbacks=PublisherEventCallbacks(
                matched=self._on_covariance_matched, use_default_callbacks=False))
        self.processor.want_covariance = False
        self.odometry_pub = None
        if self.processor.estimator.provides_twist:
            from nav_msgs.msg import Odometry
            self.odometry_pub = self.create_publisher(Odometry, topics.PLATFORM_ODOMETRY,
                                                      qos.OUTPUT, event_callbacks=pub_events)
        self.diag_pub = self.create_publisher(DiagnosticArray, topics.DIAGNOSTICS,
                                              qos.DIAGNOSTICS)
        processor = self.processor
        self._wrench_sub = self.create_subscription(WrenchStamped, topics.GRAVITY_WRENCH,
                                                    processor.handle_wrench, qos.WRENCH_INPUT,
                                                    event_callbacks=sub_events)
        self._joint_sub = self.create_subscription(JointState, topics.JOINT_STATES,
                                                   self._on_joint_state, in_qos,
                                                   event_callbacks=sub_events)
        self._imu_sub = self.create_subscription(Imu, topics.IMU, processor.handle_imu, in_qos,
                                                 event_callbacks=sub_events)
        self._tension_sub = self.create_subscription(JointState, topics.MEASURED_TENSIONS,
                                                     processor.handle_tensions, in_qos,
                                                     event_callbacks=sub_events)
        self._diag_msg = DiagnosticArray()
        # steady clock: diagnostics keep coming while /clock is paused
        self._steady = Clock(clock_type=ClockType.STEADY_TIME)
        self._diag_timer = self.create_timer(self.config.diagnostics_period,
                                             self._publish_diagnostics, clock=self._steady)
        self._setup_seed_requests()
        self._setup_visualization()
        self.entities_revision += 1

    def _activate(self) -> None:
        processor = self.processor
        processor.solving = True
        initial = processor.config.initial_pose
        initial_txt = f'initial pose {list(initial)}' if len(initial) else 'cold start'
        robot = processor.robot
        self.get_logger().info(
            f"cdpr_fk ready: robot '{robot.name}' ({robot.num_cables} cables, "
            f'{robot.source}), solver {self.config.solver}, {initial_txt}, '
            f'input {self.resolve_topic_name(topics.JOINT_STATES)}, '
            f'kernels ready in {self._warm_up_s:.2f} s')

    def hot_handlers(self) -> dict:
        """Return ``{subscription: handler}`` of the per-message inputs (lean_spin)."""
        processor = self.processor
        return {self._joint_sub: self._handle_joint_state,
                self._wrench_sub: processor.handle_wrench,
                self._imu_sub: processor.handle_imu,
                self._tension_sub: processor.handle_tensions}

    # ------------------------------------------------------------- per message
    def _log(self, level: str, key: str, text: str) -> None:
        # one logger object per key: rclpy throttles per logger and call site
        logger = self._loggers.get(key)
        if logger is None:
            from rclpy.logging import get_logger
            logger = self._loggers[key] = get_logger(self.get_logger().name)
        if level == 'info':
            logger.info(text, throttle_duration_sec=LOG_THROTTLE)
        elif level == 'error':
            logger.error(text, throttle_duration_sec=LOG_THROTTLE)
        else:
            logger.warning(text, throttle_duration_sec=LOG_THROTTLE)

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
        processor = self.processor
        out = processor.handle_joint_state(msg)
        if out is not None:
            self.pose_pub.publish(out[0])
            self.tension_pub.publish(out[1])
            if processor.covariance_ok:
                self.pose_cov_pub.publish(processor.pose_cov_msg)
            if processor.odometry_ok and self.odometry_pub is not None:
                self.odometry_pub.publish(processor.odometry_msg)

    def _on_covariance_matched(self, info) -> None:
        self.processor.want_covariance = info.current_count > 0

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

    # ------------------------------------------------------------- ~/reset and initialpose
    def _setup_seed_requests(self) -> None:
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
        from cdpr_msgs_py import conversions as cv
        pose, _ = cv.pose_with_covariance_to_arrays(msg)
        self.processor.request_initial_pose(pose, msg.header.frame_id)

    # ------------------------------------------------------------- cable_markers and /tf
    def _setup_visualization(self) -> None:
        """Marker and TF publishers, each driven by its own steady-clock timer."""
        config, processor = self.config, self.processor
        robot = processor.robot
        self._viz = Visualization(robot, processor.model)
        self._viz_failed = False
        self._marker_subscribers = 0
        self.markers_pub = None
        self._markers_timer = None
        if config.markers_rate > 0:
            from visualization_msgs.msg import MarkerArray
            self.markers_pub = self.create_publisher(
                MarkerArray, topics.CABLE_MARKERS, QoSProfile(depth=10),
                event_callbacks=PublisherEventCallbacks(matched=self._on_markers_matched,
                                                        use_default_callbacks=False))
            self._markers_timer = self.create_timer(1.0 / config.markers_rate,
                                                    self._publish_markers, clock=self._steady)
        self.tf_pub = None
        self._tf_stamp_ns = None
        if config.publish_tf:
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
                self.tf_pub = self.create_publisher(TFMessage, topics.TF, QoSProfile(depth=100))
                self._tf_msg = self._viz.make_tf_message(processor.pose_msg.header.stamp)
                self._tf_timer = self.create_timer(1.0 / config.tf_rate, self._publish_tf,
                                                   clock=self._steady)

    def _on_markers_matched(self, info) -> None:
        self._marker_subscribers = info.current_count

    def _publish_markers(self) -> None:
        processor = self.processor
        if not self._marker_subscribers or processor.messages_out == 0:
            return        # nobody looks, or no pose yet: no work
        est = processor.estimator
        try:
            msg = self._viz.markers(est.pose, est.tensions, processor.pose_msg.header.stamp)
        except Exception as exc:  # visualization must never stop the node
            if not self._viz_failed:
                self._viz_failed = True
                self.get_logger().error(f'cable_markers: {type(exc).__name__}: {exc}')
            return
        self.markers_pub.publish(msg)

    def _publish_tf(self) -> None:
        from cdpr_msgs_py import conversions as cv
        processor = self.processor
        if processor.messages_out == 0:
            return
        stamp = processor.pose_msg.header.stamp
        stamp_ns = cv.stamp_to_ns(stamp)
        if stamp_ns == self._tf_stamp_ns:   # tf2 warns about repeated stamps
            return
        self._tf_stamp_ns = stamp_ns
        self._viz.fill_tf(self._tf_msg, processor.estimator.pose, stamp)
        self.tf_pub.publish(self._tf_msg)


def main(args=None) -> int:
    import rclpy
    from rclpy.exceptions import ParameterException
    from rclpy.executors import ExternalShutdownException

    rclpy.init(args=args)
    node = None
    code = 0
    try:
        try:
            node = FkNode()
        except StartupError:
            code = 1
        except ParameterException as exc:
            code = 1
            rclpy.logging.get_logger(NODE_NAME).error(f'cdpr_fk: error: {exc}')
        if node is not None:
            # Start-up leaves ~130k long-lived objects (numba, llvmlite, rclpy); a
            # full garbage collection over them takes ~35 ms, a latency spike of
            # 35 messages at 1 kHz. Freezing them keeps collections to what the
            # message loop itself allocates.
            gc.collect()
            gc.freeze()
            if node.executor_mode == 'lean':
                from cdpr_fk.nodes import lean_spin
                lean_spin.spin(node, node.hot_handlers)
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

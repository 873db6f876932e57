"""
fk_node (node name ``cdpr_fk``): online forward kinematics of a suspended CDPR, a managed node.

Subscribes ``joint_states`` (winch encoders, matched to cables by name),
``gravity_wrench``, and the optional ``imu`` and ``measured_tensions``;
publishes ``platform_pose``, ``cable_tensions``,
``platform_pose_with_covariance`` (computed only while somebody subscribes),
``cable_markers`` (likewise), ``/tf`` and ``/diagnostics`` (status
``cdpr_fk: solver``). See INTERFACE.md and docs/fk_node.md.

Lifecycle (rclpy.lifecycle): configure = load the robot file, build the
processor and its estimator, compile the kernels, create the endpoints;
activate = solve and publish; deactivate = inputs counted, not solved;
cleanup = forget the robot; shutdown = finalized, and the process exits 0.
``autostart`` (default true) configures and activates at start.

The node is thin: its parameters are :class:`~cdpr_fk.nodes.fk_config.FkConfig`
(declared by :mod:`~cdpr_fk.nodes.fk_parameters`), the per-message work is
:class:`~cdpr_fk.nodes.fk_processor.FkProcessor` (no rclpy), the pose comes
from an estimator (:mod:`cdpr_fk.estimator`). The hot inputs are served by the
lean spin loop (:mod:`cdpr_fk.nodes.lean_spin`) unless ``executor:=rclpy``.
"""
from __future__ import annotations

import gc
from pathlib import Path
import sys
import time

from cdpr_fk.nodes import fk_parameters
from cdpr_fk.nodes.fk_config import ConfigError, FkConfig, NODE_NAME
from cdpr_fk.nodes.fk_processor import FkProcessor
from cdpr_fk.nodes.fk_visualization import VisualizationMixin
from cdpr_msgs_py import qos, topics
from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import PoseStamped, PoseWithCovarianceStamped, WrenchStamped
from rclpy.clock import Clock, ClockType
from rclpy.event_handler import PublisherEventCallbacks, SubscriptionEventCallbacks
from rclpy.lifecycle import LifecycleNode, TransitionCallbackReturn
from sensor_msgs.msg import Imu, JointState

__all__ = ['ConfigError', 'FkNode', 'FkProcessor', 'main', 'NODE_NAME', 'StartupError']

#: Seconds between two log lines of one kind (rclpy throttles per logger and call site).
LOG_THROTTLE = 2.0
#: Seconds the process keeps serving after the shutdown transition (the reply goes out).
FINALIZED_LINGER = 0.5
SUCCESS = TransitionCallbackReturn.SUCCESS
FAILURE = TransitionCallbackReturn.FAILURE


class StartupError(RuntimeError):
    """fk_node cannot start; the one error line is already logged."""


class FkNode(VisualizationMixin, LifecycleNode):
    """
    The fk_node managed node: parameters, lifecycle, endpoints around a processor.

    ``FkNode(**node_kwargs)`` declares every parameter (one error line and
    :class:`StartupError` for a bad value) and, with ``autostart``,
    configures (:class:`StartupError` if that fails) and activates.
    Subclasses may override :meth:`make_processor`. Attributes:
    ``processor`` (None while unconfigured), ``config`` (FkConfig, live
    values included), ``entities_revision`` (bumped on every endpoint change,
    for lean_spin), ``finalized``.
    """

    def __init__(self, **node_kwargs):
        super().__init__(NODE_NAME, **node_kwargs)
        from cdpr_fk.robot import packaged_robot_path
        self._loggers = {}
        self.entities_revision = 0
        self.processor: FkProcessor | None = None
        self.finalized = False
        self.finalized_at = 0.0
        self._active = False
        self._endpoints = []          # (destroy function, entity) made at configure
        self._configure_error = ''
        self._steady = Clock(clock_type=ClockType.STEADY_TIME)
        try:
            self.config: FkConfig = fk_parameters.declare_parameters(
                self, str(packaged_robot_path()))
        except ConfigError as exc:
            self.get_logger().error(f'cdpr_fk: error: {exc}')
            raise StartupError(str(exc)) from None
        self.executor_mode = self.config.executor
        self.add_on_set_parameters_callback(self._on_set_parameters)
        if self.config.autostart:
            if self.trigger_configure() != SUCCESS:
                raise StartupError(self._configure_error)
            self.trigger_activate()
        else:
            self.get_logger().info('cdpr_fk unconfigured (autostart false): waiting for '
                                   f'{self.get_fully_qualified_name()}/change_state configure')

    # ------------------------------------------------------------- lifecycle
    def make_processor(self, robot) -> FkProcessor:
        """Return the processor of ``robot`` with this node's configuration."""
        return FkProcessor(robot, self.config, log=self._log)

    def on_configure(self, state) -> TransitionCallbackReturn:
        """Load the robot, build processor and estimator, compile, create the endpoints."""
        from cdpr_fk.robot import load_robot, packaged_robot_path, RobotFileError
        try:
            path = self.config.robot_description or str(packaged_robot_path())
            robot = load_robot(Path(path).expanduser())
            self.processor = self.make_processor(robot)
            self.processor.solving = False
            self.get_logger().info(f'dynamics.model {self.config.dynamics_model}: '
                                   f'{self.processor.dynamics_model} '
                                   f'({self.processor.dynamics_reason})')
            # compile or load the numba kernels now, not on the first message
            self._announce_kernel_compile()
            self._warm_up_s = self.processor.estimator.warm_up()
            self._create_endpoints()
        except Exception as exc:      # one error line, whatever it is; stay unconfigured
            if isinstance(exc, (RobotFileError, ConfigError)):
                text = str(exc)
            else:                     # e.g. a solver setting out of range
                text = f'bad configuration: {type(exc).__name__}: {exc}'
            self._forget()
            self._configure_error = text
            self.get_logger().error(f'cdpr_fk: error: {text}')
            return FAILURE
        robot = self.processor.robot
        self.get_logger().info(f"cdpr_fk configured: robot '{robot.name}'")
        return SUCCESS

    def on_activate(self, state) -> TransitionCallbackReturn:
        """Solve and publish (the lifecycle publishers are enabled)."""
        ret = super().on_activate(state)
        self._active = True
        self.processor.solving = True
        processor = self.processor
        initial = processor.config.initial_pose
        initial_txt = f'initial pose {list(initial)}' if len(initial) else 'cold start'
        robot = processor.robot
        self.get_logger().info(
            f"cdpr_fk ready: robot '{robot.name}' ({robot.num_cables} cables, "
            f'{robot.source}), solver {self.config.solver}, {initial_txt}, '
            f'input {self.resolve_topic_name(topics.JOINT_STATES)}, '
            f'kernels ready in {self._warm_up_s:.2f} s')
        return ret

    def on_deactivate(self, state) -> TransitionCallbackReturn:
        """Stop solving and publishing; inputs are still counted."""
        self._active = False
        self.processor.solving = False
        self.get_logger().info('cdpr_fk inactive: inputs counted, not solved')
        return super().on_deactivate(state)

    def on_cleanup(self, state) -> TransitionCallbackReturn:
        """Forget the robot, the processor and the endpoints."""
        self._forget()
        self.get_logger().info('cdpr_fk unconfigured: robot forgotten')
        return super().on_cleanup(state)

    def on_shutdown(self, state) -> TransitionCallbackReturn:
        """Drop everything (finalized); the process exits 0 after FINALIZED_LINGER s."""
        self._forget()
        self.finalized, self.finalized_at = True, time.monotonic()
        self.get_logger().info('cdpr_fk finalized: exiting')
        return SUCCESS

    def on_error(self, state) -> TransitionCallbackReturn:
        """Go back to unconfigured after an error in a transition."""
        self._forget()
        return SUCCESS

    def should_stop(self) -> bool:
        """Tell the spin loop to end (finalized and the last replies sent)."""
        return self.finalized and time.monotonic() > self.finalized_at + FINALIZED_LINGER

    def _forget(self) -> None:
        self._active = False
        for destroy, entity in reversed(self._endpoints):
            try:
                destroy(entity)
            except Exception:   # already gone: nothing to forget
                pass
        self._endpoints = []
        self.entities_revision += 1
        self.processor = None

    # ------------------------------------------------------------- endpoints
    def _publisher(self, msg_type, topic, profile, managed=True, **kw):
        if managed:
            pub = self.create_lifecycle_publisher(msg_type, topic, profile, **kw)
            if self._active:      # created while active (a live parameter): enabled now
                pub.on_activate(None)
            self._endpoints.append((self.destroy_lifecycle_publisher, pub))
        else:
            pub = self.create_publisher(msg_type, topic, profile, **kw)
            self._endpoints.append((self.destroy_publisher, pub))
        return pub

    def _subscription(self, msg_type, topic, callback, profile, **kw):
        sub = self.create_subscription(msg_type, topic, callback, profile, **kw)
        self._endpoints.append((self.destroy_subscription, sub))
        self.entities_revision += 1
        return sub

    def _timer(self, period, callback):
        timer = self.create_timer(period, callback, clock=self._steady)
        self._endpoints.append((self.destroy_timer, timer))
        self.entities_revision += 1
        return timer

    def _destroy(self, entity) -> None:
        for i, (destroy, e) in enumerate(self._endpoints):
            if e is entity:
                del self._endpoints[i]
                destroy(entity)
                self.entities_revision += 1
                return

    def _create_endpoints(self) -> None:
        processor = self.processor
        in_qos = qos.sensor_input(self.config.input_reliability)
        # No default QoS-event handlers on the per-message endpoints: each adds
        # waitables the executor rebuilds its wait set with on every wake-up
        # (measured ~13 per wait), a large share of the per-message cost at 1 kHz.
        pub_events = PublisherEventCallbacks(use_default_callbacks=False)
        sub_events = SubscriptionEventCallbacks(use_default_callbacks=False)
        self.pose_pub = self._publisher(PoseStamped, topics.PLATFORM_POSE, qos.OUTPUT,
                                        event_callbacks=pub_events)
        self.tension_pub = self._publisher(JointState, topics.CABLE_TENSIONS, qos.OUTPUT,
                                           event_callbacks=pub_events)
        # the covariance is computed only while somebody subscribes: the count is
        # kept by the publisher's matched event, not asked per message
        processor.want_covariance = False
        self.pose_cov_pub = self._publisher(
            PoseWithCovarianceStamped, topics.PLATFORM_POSE_WITH_COVARIANCE, qos.OUTPUT,
            event_callbacks=PublisherEventCallbacks(
                matched=self._on_covariance_matched, use_default_callbacks=False))
        self.odometry_pub = None
        if processor.estimator.provides_twist:
            from nav_msgs.msg import Odometry
            self.odometry_pub = self._publisher(Odometry, topics.PLATFORM_ODOMETRY, qos.OUTPUT,
                                                event_callbacks=pub_events)
        # diagnostics also while inactive (inputs counted)
        self.diag_pub = self._publisher(DiagnosticArray, topics.DIAGNOSTICS, qos.DIAGNOSTICS,
                                        managed=False)
        self._wrench_sub = self._subscription(WrenchStamped, topics.GRAVITY_WRENCH,
                                              processor.handle_wrench, qos.WRENCH_INPUT,
                                              event_callbacks=sub_events)
        self._joint_sub = self._subscription(JointState, topics.JOINT_STATES,
                                             self._on_joint_state, in_qos,
                                             event_callbacks=sub_events)
        self._imu_sub = self._subscription(Imu, topics.IMU, processor.handle_imu, in_qos,
                                           event_callbacks=sub_events)
        self._tension_sub = self._subscription(JointState, topics.MEASURED_TENSIONS,
                                               processor.handle_tensions, in_qos,
                                               event_callbacks=sub_events)
        self._diag_msg = DiagnosticArray()
        # steady clock: diagnostics keep coming while /clock is paused
        self._diag_timer = self._timer(self.config.diagnostics_period, self._publish_diagnostics)
        self._setup_seed_requests()
        self._setup_visualization()

    def hot_handlers(self) -> dict:
        """Return ``{subscription: handler}`` of the per-message inputs (lean_spin)."""
        processor = self.processor
        if processor is None:
            return {}
        return {self._joint_sub: self._handle_joint_state,
                self._wrench_sub: processor.handle_wrench,
                self._imu_sub: processor.handle_imu,
                self._tension_sub: processor.handle_tensions}

    # ------------------------------------------------------------- parameters
    def _on_set_parameters(self, parameters):
        """Validate (refused: the reason, the old value kept), then apply the live ones."""
        new, why = fk_parameters.check_parameters(self.config, parameters)
        if new is None:
            return fk_parameters.result(False, why)
        if new == self.config:
            return fk_parameters.result(True)
        if self.processor is not None:
            try:
                self.processor.apply_config(new)       # all or nothing
            except ConfigError as exc:
                return fk_parameters.result(False, str(exc))
            old, self.config = self.config, new
            self._apply_node_parameters(old, new)
        else:
            self.config = new
        return fk_parameters.result(True)

    def _apply_node_parameters(self, old: FkConfig, new: FkConfig) -> None:
        if new.diagnostics_period != old.diagnostics_period:
            self._diag_timer.timer_period_ns = int(round(new.diagnostics_period * 1e9))
        if (new.markers_rate, new.publish_tf, new.tf_rate) != (
                old.markers_rate, old.publish_tf, old.tf_rate):
            self._update_visualization(old, new)
        self.get_logger().info('parameters set: ' + ', '.join(
            f'{name} = {value}' for name, value in new.as_values().items()
            if value != old.as_values()[name]))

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
        if processor.estimator.provides_twist:
            self._take_fused_inputs()
        out = processor.handle_joint_state(msg)
        if out is not None:
            self.pose_pub.publish(out[0])
            self.tension_pub.publish(out[1])
            if processor.covariance_ok:
                self.pose_cov_pub.publish(processor.pose_cov_msg)
            if processor.odometry_ok and self.odometry_pub is not None:
                self.odometry_pub.publish(processor.odometry_msg)

    def _take_fused_inputs(self) -> None:
        """
        Handle the imu / measured_tensions messages already queued, before a joint_states one.

        The rigid_body estimator fuses a sample at its stamp only if it has it
        when the encoder sample of a later stamp is processed; the executor
        (and the joint_states drain above) would otherwise handle a burst of
        joint_states first and the samples in between would come too late.
        """
        processor = self.processor
        for sub, handler in ((self._imu_sub, processor.handle_imu),
                             (self._tension_sub, processor.handle_tensions)):
            handle = sub.handle
            for _ in range(100):
                with handle:
                    taken = handle.take_message(sub.msg_type, False)
                if taken is None:
                    break
                handler(taken[0])

    def _on_covariance_matched(self, info) -> None:
        if self.processor is not None:
            self.processor.want_covariance = info.current_count > 0

    def _publish_diagnostics(self) -> None:
        if self.processor is None:
            return
        msg = self._diag_msg
        msg.header.stamp = self.get_clock().now().to_msg()
        msg.status = [self.processor.diagnostic_status(
            extra=[('lifecycle state', 'active' if self._active else 'inactive')])]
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
        from rclpy.qos import QoSProfile
        from std_srvs.srv import Trigger
        srv = self.create_service(Trigger, topics.RESET_SERVICE, self._on_reset)
        self._endpoints.append((self.destroy_service, srv))
        # reliable, volatile: what RViz's "2D Pose Estimate" tool publishes with
        self._subscription(PoseWithCovarianceStamped, topics.INITIAL_POSE,
                           self._on_initial_pose, QoSProfile(depth=10))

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


def main(args=None) -> int:
    import rclpy
    from rclpy.exceptions import ParameterException
    from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor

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
                lean_spin.spin(node, node.hot_handlers, should_stop=node.should_stop)
            else:
                # SingleThreadedExecutor: rclpy.experimental.EventsExecutor (7.1.6)
                # was tried and busy-loops at 100 % CPU without delivering messages.
                executor = SingleThreadedExecutor()
                executor.add_node(node)
                while rclpy.ok() and not node.should_stop():
                    executor.spin_once(timeout_sec=0.1)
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

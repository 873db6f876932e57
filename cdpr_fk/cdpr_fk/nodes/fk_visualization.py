"""
fk_node's cable_markers and /tf: timers on the steady clock, reading the estimator's buffers.

A mixin of :class:`cdpr_fk.nodes.fk_node.FkNode` (it uses the node's
``_publisher``, ``_timer``, ``_destroy`` endpoint helpers and ``config``).
The markers are built only while somebody subscribes to them (the count is
kept by the publisher's matched event) and never before the first pose;
``markers_rate``, ``publish_tf`` and ``tf_rate`` are live parameters.
"""
from __future__ import annotations

from cdpr_fk.nodes.fk_outputs import Visualization
from cdpr_msgs_py import conversions as cv
from cdpr_msgs_py import topics
from rclpy.event_handler import PublisherEventCallbacks
from rclpy.qos import QoSProfile


class VisualizationMixin:
    """cable_markers and base -> platform TF of fk_node (see the module docstring)."""

    markers_pub = None
    tf_pub = None
    _markers_timer = None
    _tf_timer = None
    _marker_subscribers = 0

    def _setup_visualization(self) -> None:
        """Marker and TF publishers, each driven by its own steady-clock timer."""
        processor = self.processor
        self._viz = Visualization(processor.robot, processor.model)
        self._viz_failed = False
        self.markers_pub = self.tf_pub = None
        self._markers_timer = self._tf_timer = None
        self._marker_subscribers = 0
        self._tf_stamp_ns = None
        self._tf_unavailable_said = False
        self._update_visualization(None, self.config)

    def _update_visualization(self, old, new) -> None:
        """Create, retime or stop the marker and TF timers for a new configuration."""
        if new.markers_rate > 0:
            if self.markers_pub is None:
                from visualization_msgs.msg import MarkerArray
                self.markers_pub = self._publisher(
                    MarkerArray, topics.CABLE_MARKERS, QoSProfile(depth=10),
                    event_callbacks=PublisherEventCallbacks(
                        matched=self._on_markers_matched, use_default_callbacks=False))
            self._markers_timer = self._retime(self._markers_timer, new.markers_rate,
                                               self._publish_markers)
        elif self._markers_timer is not None:
            self._destroy(self._markers_timer)
            self._markers_timer = None
        if new.publish_tf and self._tf_available():
            self._tf_timer = self._retime(self._tf_timer, new.tf_rate, self._publish_tf)
        elif self._tf_timer is not None:
            self._destroy(self._tf_timer)
            self._tf_timer = None

    def _retime(self, timer, rate: float, callback):
        if timer is None:
            return self._timer(1.0 / rate, callback)
        timer.timer_period_ns = int(round(1e9 / rate))
        return timer

    def _tf_available(self) -> bool:
        if self.tf_pub is not None:
            return True
        robot = self.processor.robot
        try:
            from tf2_msgs.msg import TFMessage
        except ImportError:
            if not self._tf_unavailable_said:
                self._tf_unavailable_said = True
                self.get_logger().info(
                    f'publish_tf: tf2_msgs cannot be imported, so no {robot.base_frame} -> '
                    f'{robot.platform_frame} transform on {topics.TF} (install tf2_msgs, '
                    'e.g. ros-jazzy-tf2-msgs; cable_markers and platform_pose are in '
                    'the base frame and need no TF)')
            return False
        # tf2_ros.TransformBroadcaster's QoS: reliable, volatile, depth 100
        self.tf_pub = self._publisher(TFMessage, topics.TF, QoSProfile(depth=100))
        self._tf_msg = self._viz.make_tf_message(self.processor.pose_msg.header.stamp)
        return True

    def _on_markers_matched(self, info) -> None:
        self._marker_subscribers = info.current_count

    def _publish_markers(self) -> None:
        processor = self.processor
        if (not self._active or not self._marker_subscribers or processor is None
                or processor.messages_out == 0):
            return        # inactive, nobody looks, or no pose yet: no work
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
        processor = self.processor
        if not self._active or processor is None or processor.messages_out == 0:
            return
        stamp = processor.pose_msg.header.stamp
        stamp_ns = cv.stamp_to_ns(stamp)
        if stamp_ns == self._tf_stamp_ns:   # tf2 warns about repeated stamps
            return
        self._tf_stamp_ns = stamp_ns
        self._viz.fill_tf(self._tf_msg, processor.estimator.pose, stamp)
        self.tf_pub.publish(self._tf_msg)

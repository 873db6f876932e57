"""
fk_node's output messages beside the per-message pose: diagnostics, markers, TF.

The odometry message is built by :mod:`cdpr_msgs_py.motion`.

Pure message building from arrays and the estimator's output buffers (no
rclpy, no node): the processor and the node call it, the tests too.
"""
from __future__ import annotations

from cdpr_msgs_py import rviz, topics
from diagnostic_msgs.msg import DiagnosticStatus, KeyValue
import numpy as np


def diagnostic_status(values, level: int, message: str, hardware_id: str) -> DiagnosticStatus:
    """Return the ``cdpr_fk: solver`` status of key/value string pairs."""
    st = DiagnosticStatus()
    st.name = topics.FK_DIAGNOSTIC_NAME
    st.hardware_id = hardware_id
    st.values = [KeyValue(key=k, value=v) for k, v in values]
    st.level = level
    st.message = message
    return st


def status_level(values: dict, messages_in: int, messages_out: int, rejected_total: int,
                 stale_wrench: bool) -> tuple[int, str]:
    """
    Return (level, message) of the status from its values (docs/fk_node.md).

    OK 'waiting for joint_states'; WARN 'no pose published yet'; WARN 'last
    solve failed: <status>'; WARN 'last pose is not a stable equilibrium';
    '; stale gravity_wrench' appended (WARN); otherwise OK 'ok' or 'ok (N
    inputs rejected)'.
    """
    level, message = DiagnosticStatus.OK, 'ok'
    last = values.get('last status', 'no message yet')
    if messages_in == 0:
        level, message = DiagnosticStatus.OK, 'waiting for joint_states'
    elif messages_out == 0:
        level, message = DiagnosticStatus.WARN, 'no pose published yet'
    elif last not in ('ok', 'no message yet'):
        level, message = DiagnosticStatus.WARN, f'last solve failed: {last}'
    if values.get('stable') == 'false':
        level, message = DiagnosticStatus.WARN, 'last pose is not a stable equilibrium'
    if stale_wrench:
        level = max(level, DiagnosticStatus.WARN)
        message = (message + '; ' if message != 'ok' else '') + 'stale gravity_wrench'
    if rejected_total and level == DiagnosticStatus.OK:
        message = f'ok ({rejected_total} inputs rejected)'
    return level, message


# ----------------------------------------------------------------------- markers and TF
class Visualization:
    """
    cable_markers and the base -> platform transform of the latest estimate.

    Reads the estimator's output buffers (``pose`` (6,), ``tensions`` (m,)):
    no FKResult per tick. ``model`` is the estimator's KinetostaticModel.
    """

    def __init__(self, robot, model):
        self.robot = robot
        self.model = model
        self.box_center, self.box_size = rviz.platform_box(model.anchor_points)
        # swivel pulleys: C_i moves with the pose; without them C_i = A_i
        self._leave_points = getattr(model, 'cable_leave_points', None)

    def markers(self, pose, tensions, stamp):
        """Return the cable_markers MarkerArray of ``pose`` (base frame) with its stamp."""
        model, robot = self.model, self.robot
        leave = model.exit_points if self._leave_points is None else self._leave_points(pose)
        anchors = pose[:3] + model.cable_geometry(pose)[1]
        return rviz.cable_markers(leave, anchors, tensions, robot.tension_min, robot.tension_max,
                                  pose, self.box_center, self.box_size, stamp, robot.base_frame)

    def make_tf_message(self, stamp):
        """Return a tf2_msgs/TFMessage with one transform to refill (ImportError without it)."""
        from tf2_msgs.msg import TFMessage
        return TFMessage(transforms=[rviz.pose_to_transform(
            np.zeros(6), stamp, self.robot.base_frame, self.robot.platform_frame)])

    @staticmethod
    def fill_tf(tf_msg, pose, stamp) -> None:
        """Write ``pose`` and ``stamp`` into the TFMessage of :meth:`make_tf_message`."""
        transform = tf_msg.transforms[0]
        rviz.pose_to_transform(pose, stamp, transform.header.frame_id, transform.child_frame_id,
                               out=transform)

"""
Topic names of the cdpr_fk interface (see INTERFACE.md).

Relative names resolve inside the node's namespace (usually ``/cdpr``);
absolute names are global. ``RECORDED_*`` are the names as they appear in the
recordings (``recordings/*.mcap``), i.e. the relative names under ``/cdpr``.
"""

#: Namespace the nodes usually run in.
DEFAULT_NAMESPACE = '/cdpr'

# fk_node inputs (relative)
JOINT_STATES = 'joint_states'
GRAVITY_WRENCH = 'gravity_wrench'

# fk_node outputs (relative)
PLATFORM_POSE = 'platform_pose'
CABLE_TENSIONS = 'cable_tensions'

# global topics
DIAGNOSTICS = '/diagnostics'
LASER_TRACKER_POSE = '/laser_tracker/pose'
LOAD_CELLS_TENSIONS = '/load_cells/tensions'
CLOCK = '/clock'

# names as recorded in the MCAP files
RECORDED_JOINT_STATES = DEFAULT_NAMESPACE + '/' + JOINT_STATES
RECORDED_GRAVITY_WRENCH = DEFAULT_NAMESPACE + '/' + GRAVITY_WRENCH
RECORDED_TOPICS = (
    RECORDED_JOINT_STATES,
    RECORDED_GRAVITY_WRENCH,
    LASER_TRACKER_POSE,
    LOAD_CELLS_TENSIONS,
)

#: Message type names (``pkg/msg/Type``) of the recorded topics.
RECORDED_TYPES = {
    RECORDED_JOINT_STATES: 'sensor_msgs/msg/JointState',
    RECORDED_GRAVITY_WRENCH: 'geometry_msgs/msg/WrenchStamped',
    LASER_TRACKER_POSE: 'geometry_msgs/msg/PoseStamped',
    LOAD_CELLS_TENSIONS: 'sensor_msgs/msg/JointState',
}

#: Diagnostic status name published by fk_node.
FK_DIAGNOSTIC_NAME = 'cdpr_fk: solver'

# fk_node visualization and seeding (relative unless absolute)
CABLE_MARKERS = 'cable_markers'
TF = '/tf'
INITIAL_POSE = 'initialpose'
RESET_SERVICE = '~/reset'

# fk_node output: the pose with its first-order covariance (relative)
PLATFORM_POSE_WITH_COVARIANCE = 'platform_pose_with_covariance'

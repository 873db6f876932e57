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
IMU = 'imu'                              # sensor_msgs/Imu, REP 145, the robot file's imu frame
MEASURED_TENSIONS = 'measured_tensions'  # sensor_msgs/JointState, effort by cable name

# fk_node outputs (relative)
PLATFORM_POSE = 'platform_pose'
CABLE_TENSIONS = 'cable_tensions'

# fk_node output with dynamics.model rigid_body: pose and twist (nav_msgs/Odometry)
PLATFORM_ODOMETRY = 'platform_odometry'

# global topics
DIAGNOSTICS = '/diagnostics'
LASER_TRACKER_POSE = '/laser_tracker/pose'
LASER_TRACKER_TWIST = '/laser_tracker/twist'   # geometry_msgs/TwistStamped, base frame
LOAD_CELLS_TENSIONS = '/load_cells/tensions'
CLOCK = '/clock'

# names as recorded in the MCAP files
RECORDED_JOINT_STATES = DEFAULT_NAMESPACE + '/' + JOINT_STATES
RECORDED_GRAVITY_WRENCH = DEFAULT_NAMESPACE + '/' + GRAVITY_WRENCH
RECORDED_IMU = DEFAULT_NAMESPACE + '/' + IMU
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
#: Types of the optional recorded topics (moving platform, extra sensors).
OPTIONAL_RECORDED_TYPES = {
    RECORDED_IMU: 'sensor_msgs/msg/Imu',
    LASER_TRACKER_TWIST: 'geometry_msgs/msg/TwistStamped',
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

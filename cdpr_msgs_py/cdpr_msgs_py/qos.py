"""
QoS profiles shared by the cdpr_fk nodes.

All data topics are RELIABLE / KEEP_LAST with a deep queue so that a 1 kHz
replay (``replay_node rate:=0`` or recorded speed) loses nothing between a
publisher and a subscriber that briefly falls behind: fk_node's first message
(cold start + UFKNN training) takes ~0.1-0.5 s on a loaded 2-core machine,
i.e. up to 500 queued messages at 1 kHz, so the queues hold 1 s of data.
Publishers and subscribers use the same profiles, so they are compatible.
"""
from rclpy.qos import (DurabilityPolicy, HistoryPolicy, QoSProfile,
                       ReliabilityPolicy)

#: Queue depth of the data topics: 1 s of a 1 kHz stream.
SENSOR_DEPTH = 1000


def _volatile_keep_last(reliability: ReliabilityPolicy, depth: int = SENSOR_DEPTH) -> QoSProfile:
    return QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=depth, reliability=reliability,
                      durability=DurabilityPolicy.VOLATILE)


#: Encoder JointState input (and its publishers: replay, simulators).
SENSOR_INPUT = _volatile_keep_last(ReliabilityPolicy.RELIABLE)

#: Same as SENSOR_INPUT but best effort: matches SensorDataQoS publishers of
#: real drivers (a RELIABLE subscriber never matches a BEST_EFFORT publisher).
SENSOR_INPUT_BEST_EFFORT = _volatile_keep_last(ReliabilityPolicy.BEST_EFFORT)

#: External wrench input: only the latest one is used.
WRENCH_INPUT = _volatile_keep_last(ReliabilityPolicy.RELIABLE)

#: fk_node outputs (platform_pose, cable_tensions) and ground-truth topics.
OUTPUT = _volatile_keep_last(ReliabilityPolicy.RELIABLE)

#: /diagnostics (as diagnostic_updater publishes it).
DIAGNOSTICS = _volatile_keep_last(ReliabilityPolicy.RELIABLE, depth=10)

#: /clock published by replay_node.
CLOCK = QoSProfile(
    history=HistoryPolicy.KEEP_LAST,
    depth=10,
    reliability=ReliabilityPolicy.RELIABLE,
    durability=DurabilityPolicy.VOLATILE,
)


def sensor_input(reliability: str = 'reliable') -> QoSProfile:
    """Profile for the joint_states subscription: ``'reliable'`` or ``'best_effort'``."""
    if reliability == 'reliable':
        return SENSOR_INPUT
    if reliability == 'best_effort':
        return SENSOR_INPUT_BEST_EFFORT
    raise ValueError(f"reliability must be 'reliable' or 'best_effort', not {reliability!r}")

"""QoS profiles shared by the cdpr_fk nodes.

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

#: Encoder JointState input (and its publishers: replay, simulators).
SENSOR_INPUT = QoSProfile(
    history=HistoryPolicy.KEEP_LAST,
    depth=SENSOR_DEPTH,
    reliability=ReliabilityPolicy.RELIABLE,
    durability=DurabilityPolicy.VOLATILE,
)

#: Same as SENSOR_INPUT but best effort: matches SensorDataQoS publishers of
#: real drivers (a RELIABLE subscriber never matches a BEST_EFFORT publisher).
SENSOR_INPUT_BEST_EFFORT = QoSProfile(
    history=HistoryPolicy.KEEP_LAST,
    depth=SENSOR_DEPTH,
    reliability=ReliabilityPolicy.BEST_EFFORT,
    durability=DurabilityPolicy.VOLATILE,
)

#: External wrench input: only the latest one is used.
WRENCH_INPUT = QoSProfile(
    history=HistoryPolicy.KEEP_LAST,
    depth=SENSOR_DEPTH,
    reliability=ReliabilityPolicy.RELIABLE,
    durability=DurabilityPolicy.VOLATILE,
)

#: fk_node outputs (platform_pose, cable_tensions) and ground-truth topics.
OUTPUT = QoSProfile(
    history=HistoryPolicy.KEEP_LAST,
    depth=SENSOR_DEPTH,
    reliability=ReliabilityPolicy.RELIABLE,
    durability=DurabilityPolicy.VOLATILE,
)

#: /diagnostics (as diagnostic_updater publishes it).
DIAGNOSTICS = QoSProfile(
    history=HistoryPolicy.KEEP_LAST,
    depth=10,
    reliability=ReliabilityPolicy.RELIABLE,
    durability=DurabilityPolicy.VOLATILE,
)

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

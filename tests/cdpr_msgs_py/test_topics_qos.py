"""Topic names and QoS profiles match INTERFACE.md."""
import pytest
from rclpy.qos import HistoryPolicy, ReliabilityPolicy

from cdpr_msgs_py import qos, topics


def test_topic_names():
    assert (topics.JOINT_STATES, topics.GRAVITY_WRENCH) == ('joint_states', 'gravity_wrench')
    assert (topics.PLATFORM_POSE, topics.CABLE_TENSIONS) == ('platform_pose', 'cable_tensions')
    assert topics.DIAGNOSTICS == '/diagnostics'
    assert topics.LASER_TRACKER_POSE == '/laser_tracker/pose'
    assert topics.LOAD_CELLS_TENSIONS == '/load_cells/tensions'
    assert topics.CLOCK == '/clock'
    assert topics.RECORDED_JOINT_STATES == '/cdpr/joint_states'
    assert topics.RECORDED_GRAVITY_WRENCH == '/cdpr/gravity_wrench'
    assert set(topics.RECORDED_TYPES) == set(topics.RECORDED_TOPICS)


def test_qos_profiles():
    for p in (qos.SENSOR_INPUT, qos.WRENCH_INPUT, qos.OUTPUT):
        assert p.reliability == ReliabilityPolicy.RELIABLE
        assert p.history == HistoryPolicy.KEEP_LAST
        assert p.depth >= 100
    assert qos.sensor_input('best_effort').reliability == ReliabilityPolicy.BEST_EFFORT
    with pytest.raises(ValueError):
        qos.sensor_input('sometimes')

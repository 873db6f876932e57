"""cdpr_msgs_py: numpy <-> ROS message conversions, topic names, QoS profiles, MCAP I/O."""

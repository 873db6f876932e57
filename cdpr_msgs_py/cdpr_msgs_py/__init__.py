"""cdpr_msgs_py: message conversions, topic names, QoS profiles, bag reading and writing."""

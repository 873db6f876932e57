"""Command-line tools of cdpr_fk (no ROS node)."""

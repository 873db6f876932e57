"""
cdpr_fk: forward geometrico-static analysis of suspended under-constrained CDPRs.

The core (``robot``, ``kinetostatics``, ``solvers``, ``ufknn``, ``simulation``)
imports no rclpy; the ROS 2 adapters live in ``cdpr_fk.nodes``.
"""

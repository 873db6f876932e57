"""
cdpr_fk: forward geometrico-static analysis of suspended under-constrained CDPRs.

The core (``robot``, ``kinetostatics``, ``solvers``, ``ufknn``, ``simulation``)
imports no rclpy; the ROS 2 adapters live in ``cdpr_fk.nodes``.
"""
# numba caches each module's kernels keyed by that module's file only: importing warmup
# drops them all when any kernel source changed, before a kernel loads.
from . import warmup  # noqa: E402, F401

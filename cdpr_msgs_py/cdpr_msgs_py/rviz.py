"""
Messages for RViz and Foxglove: cable markers and the platform TF.

Pure functions of numpy arrays (no node, no model): fk_node calls them from
its visualization timer, the tests call them directly.

``cable_markers`` builds the ``cable_markers`` MarkerArray of INTERFACE.md:
ns ``cables``, id 0, one ``LINE_LIST`` with the points ``C_1, B_1, C_2, B_2,
...`` in cable order (``C_i`` where cable i leaves its exit point or pulley,
``B_i`` its anchor point, both in the base frame), coloured per vertex by the
cable's tension (:func:`tension_colors`); and ns ``platform``, id 0, a
``CUBE`` around the platform's anchor points, at the platform pose.
"""
from __future__ import annotations

from geometry_msgs.msg import Point, TransformStamped
import numpy as np
from std_msgs.msg import ColorRGBA
from visualization_msgs.msg import Marker, MarkerArray

from .conversions import rpy_to_matrix, rpy_to_quaternion

#: Marker namespaces and ids (stable: each publication replaces the last).
CABLES_NS = 'cables'
PLATFORM_NS = 'platform'
#: Width of the cable lines (m).
CABLE_LINE_WIDTH = 0.01
#: Thinnest side of the platform box (m): coplanar anchor points give a plate.
PLATFORM_MIN_SIZE = 0.02

#: RGBA of a tension below tension_min (slack or nearly so): blue.
COLOR_BELOW_MIN = (0.1, 0.3, 1.0, 1.0)
#: RGBA of a tension above tension_max: magenta.
COLOR_ABOVE_MAX = (1.0, 0.0, 1.0, 1.0)
#: RGBA of an unknown (non-finite) tension: grey.
COLOR_UNKNOWN = (0.5, 0.5, 0.5, 1.0)
#: RGBA of the platform box.
COLOR_PLATFORM = (0.8, 0.8, 0.8, 0.8)


def tension_colors(tensions, tension_min, tension_max) -> np.ndarray:
    """
    Return the RGBA colour of each cable's tension, shape (m, 4), in [0, 1].

    Inside [tension_min, tension_max] (N) the colour runs green (at
    tension_min) -> yellow (midway) -> red (at tension_max); below
    tension_min it is :data:`COLOR_BELOW_MIN`, above tension_max
    :data:`COLOR_ABOVE_MAX`, and a non-finite tension is :data:`COLOR_UNKNOWN`.
    ``tension_min`` and ``tension_max`` are scalars or shape (m,).
    """
    t = np.asarray(tensions, dtype=float)
    t_min = np.broadcast_to(np.asarray(tension_min, dtype=float), t.shape)
    t_max = np.broadcast_to(np.asarray(tension_max, dtype=float), t.shape)
    with np.errstate(all='ignore'):
        s = np.clip((t - t_min) / (t_max - t_min), 0.0, 1.0)
    out = np.empty(t.shape + (4,))
    out[..., 0] = np.minimum(1.0, 2.0 * s)
    out[..., 1] = np.minimum(1.0, 2.0 * (1.0 - s))
    out[..., 2] = 0.0
    out[..., 3] = 1.0
    out[t < t_min] = COLOR_BELOW_MIN
    out[t > t_max] = COLOR_ABOVE_MAX
    out[~np.isfinite(t)] = COLOR_UNKNOWN
    return out


def platform_box(anchor_points, min_size: float = PLATFORM_MIN_SIZE):
    """
    Return the box around the anchor points: ``(centre (3,), size (3,))``, m.

    ``anchor_points`` (m, 3) are in the platform frame; the box is axis-aligned
    in that frame, each side at least ``min_size``.
    """
    b = np.asarray(anchor_points, dtype=float).reshape(-1, 3)
    low, high = b.min(axis=0), b.max(axis=0)
    return 0.5 * (low + high), np.maximum(high - low, min_size)


def _point(xyz) -> Point:
    return Point(x=float(xyz[0]), y=float(xyz[1]), z=float(xyz[2]))


def _color(rgba) -> ColorRGBA:
    return ColorRGBA(r=float(rgba[0]), g=float(rgba[1]), b=float(rgba[2]), a=float(rgba[3]))


def cable_markers(leave_points, anchor_points, tensions, tension_min, tension_max, pose,
                  box_center, box_size, stamp, frame_id: str,
                  line_width: float = CABLE_LINE_WIDTH) -> MarkerArray:
    """
    Build the ``cable_markers`` MarkerArray of one pose.

    Parameters
    ----------
    leave_points : array, shape (m, 3)
        ``C_i``, where each cable leaves its exit point or pulley, base frame, m.
    anchor_points : array, shape (m, 3)
        ``B_i``, the anchor points at the pose, base frame, m.
    tensions : array, shape (m,)
        Cable tensions, N (colours, see :func:`tension_colors`).
    tension_min, tension_max : float or array, shape (m,)
        Tension limits, N.
    pose : array, shape (6,)
        Platform pose [x, y, z, roll, pitch, yaw], base frame, m and rad.
    box_center, box_size : array, shape (3,)
        The platform box (:func:`platform_box`), platform frame, m.
    stamp : builtin_interfaces/Time
        Header stamp of both markers (the pose's stamp).
    frame_id : str
        The base frame.
    line_width : float
        Width of the cable lines, m.

    """
    c = np.asarray(leave_points, dtype=float).reshape(-1, 3)
    b = np.asarray(anchor_points, dtype=float).reshape(-1, 3)
    if c.shape != b.shape:
        raise ValueError(f'leave_points {c.shape} and anchor_points {b.shape} differ in shape')
    colors = [_color(rgba) for rgba in tension_colors(tensions, tension_min, tension_max)]
    if len(colors) != len(c):
        raise ValueError(f'{len(colors)} tensions for {len(c)} cables')

    cables = Marker()
    cables.header.stamp = stamp
    cables.header.frame_id = frame_id
    cables.ns = CABLES_NS
    cables.id = 0
    cables.type = Marker.LINE_LIST
    cables.action = Marker.ADD
    cables.pose.orientation.w = 1.0
    cables.scale.x = float(line_width)
    cables.color = _color((1.0, 1.0, 1.0, 1.0))   # used by viewers that ignore per-vertex colours
    points, vertex_colors = [], []
    for i in range(len(c)):
        points += [_point(c[i]), _point(b[i])]
        vertex_colors += [colors[i], colors[i]]
    cables.points = points
    cables.colors = vertex_colors

    pose = np.asarray(pose, dtype=float)
    rotation = rpy_to_matrix(pose[3], pose[4], pose[5])
    platform = Marker()
    platform.header.stamp = stamp
    platform.header.frame_id = frame_id
    platform.ns = PLATFORM_NS
    platform.id = 0
    platform.type = Marker.CUBE
    platform.action = Marker.ADD
    centre = pose[:3] + rotation @ np.asarray(box_center, dtype=float)
    platform.pose.position = _point(centre)
    q = rpy_to_quaternion(pose[3], pose[4], pose[5])
    o = platform.pose.orientation
    o.x, o.y, o.z, o.w = q
    size = np.asarray(box_size, dtype=float)
    platform.scale.x, platform.scale.y, platform.scale.z = (float(v) for v in size)
    platform.color = _color(COLOR_PLATFORM)
    return MarkerArray(markers=[cables, platform])


def pose_to_transform(pose, stamp, parent_frame: str, child_frame: str,
                      out: TransformStamped | None = None) -> TransformStamped:
    """
    Return the transform base_frame -> platform_frame of a pose.

    ``pose`` is [x, y, z, roll, pitch, yaw] of P in ``parent_frame`` (m, rad);
    the TransformStamped maps platform-frame coordinates to ``parent_frame``
    (as tf2 and RViz expect for ``header.frame_id`` -> ``child_frame_id``).
    """
    msg = out if out is not None else TransformStamped()
    msg.header.stamp = stamp
    msg.header.frame_id = parent_frame
    msg.child_frame_id = child_frame
    t = msg.transform.translation
    t.x, t.y, t.z = float(pose[0]), float(pose[1]), float(pose[2])
    r = msg.transform.rotation
    r.x, r.y, r.z, r.w = rpy_to_quaternion(float(pose[3]), float(pose[4]), float(pose[5]))
    return msg

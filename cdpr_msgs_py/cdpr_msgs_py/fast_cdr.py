"""
fk_node's message types as plain objects with exact CDR both ways: the fast path of offline tools.

rclpy's generated messages check every field assignment in Python (``assert``
in each property setter), and ``deserialize_message`` builds them through
those setters: ~25 us per JointState, more than the solve. Offline tools that
process hours of 1 kHz data (``cdpr_fk_batch``) use these instead:

* **plain messages** (``__slots__`` classes with the rclpy field names:
  :class:`JointState`, :class:`WrenchStamped`, :class:`Imu`,
  :class:`PoseStamped`, ...), which fk_node's processor reads and fills like
  rclpy's (it only reads and assigns attributes);
* **decoders** (:class:`JointStateDecoder`, :func:`decode_wrench_stamped`,
  :func:`decode_imu`): CDR bytes (either byte order) -> a plain message whose
  float64 arrays are numpy views of the bytes (the recorded doubles, bit for
  bit); a JointState's ``name`` list is reused while the name block of the
  bytes does not change;
* **encoders** (:class:`PoseStampedEncoder`, :class:`JointStateEncoder`,
  :class:`PoseWithCovarianceStampedEncoder`, :class:`OdometryEncoder`): a
  preallocated plain message (``encoder.msg``) plus the byte template of its
  CDR; ``encode()`` packs the stamp and the doubles into the template and
  returns the bytes: little-endian, exact length, zero padding -- what
  ``rosbags`` serializes for the same message (the strict decoder finds no
  bytes left over). Covariances are numpy views into the template, so
  filling them in place writes the bytes.

CDR (as ROS 2 / Fast DDS write it): a 4-byte encapsulation header (``00 01``
little-endian, ``00 00`` big-endian), then the fields, each primitive aligned
to its size relative to the end of the header; strings are a uint32 length
(with the NUL) and the bytes; sequences a uint32 count and the elements (no
alignment for an empty sequence). Anything that does not decode raises
:class:`CdrError` naming the type.
"""
from __future__ import annotations

import struct
import sys
from typing import Sequence

import numpy as np

_LITTLE_HOST = sys.byteorder == 'little'
_U32 = {True: struct.Struct('<I'), False: struct.Struct('>I')}
_STAMP = {True: struct.Struct('<iI'), False: struct.Struct('>iI')}
_F8 = {True: np.dtype('<f8'), False: np.dtype('>f8')}
_STAMP_LE = _STAMP[True]
_POSE_LE = struct.Struct('<7d')
_VEC6_LE = struct.Struct('<6d')
_EMPTY = np.empty(0)
_EMPTY.flags.writeable = False


class CdrError(ValueError):
    """CDR bytes that are not a message of the expected type (one line, names the type)."""


# ------------------------------------------------------------------ plain messages
class Time:
    """builtin_interfaces/Time."""

    __slots__ = ('sec', 'nanosec')

    def __init__(self, sec: int = 0, nanosec: int = 0):
        self.sec, self.nanosec = sec, nanosec


class Header:
    """std_msgs/Header."""

    __slots__ = ('stamp', 'frame_id')

    def __init__(self, stamp: Time | None = None, frame_id: str = ''):
        self.stamp = stamp if stamp is not None else Time()
        self.frame_id = frame_id


class Vector3:
    """geometry_msgs/Vector3 (and Point)."""

    __slots__ = ('x', 'y', 'z')

    def __init__(self, x: float = 0.0, y: float = 0.0, z: float = 0.0):
        self.x, self.y, self.z = x, y, z


Point = Vector3


class Quaternion:
    """geometry_msgs/Quaternion."""

    __slots__ = ('x', 'y', 'z', 'w')

    def __init__(self, x: float = 0.0, y: float = 0.0, z: float = 0.0, w: float = 1.0):
        self.x, self.y, self.z, self.w = x, y, z, w


class _Message:
    """
    A plain message of the templates: ``__slots__`` fields, values given in field order.

    Fields not given are made by ``_defaults[field]()`` (sub-messages); the
    per-message types (Time, Header, JointState, vectors) have their own
    ``__init__``, faster.
    """

    __slots__ = ()
    _defaults: dict = {}

    def __init__(self, *values):
        for name, value in zip(self.__slots__, values):
            setattr(self, name, value)
        for name in self.__slots__[len(values):]:
            setattr(self, name, self._defaults[name]())


class Pose(_Message):
    """geometry_msgs/Pose."""

    __slots__ = ('position', 'orientation')
    _defaults = {'position': Point, 'orientation': Quaternion}


class PoseStamped(_Message):
    """geometry_msgs/PoseStamped: ``PoseStamped()``; ``PoseStamped(Header(frame_id=...))``."""

    __slots__ = ('header', 'pose')
    _defaults = {'header': Header, 'pose': Pose}


class PoseWithCovariance(_Message):
    """geometry_msgs/PoseWithCovariance (``covariance``: (36,) float64): (pose, covariance)."""

    __slots__ = ('pose', 'covariance')


class PoseWithCovarianceStamped(_Message):
    """geometry_msgs/PoseWithCovarianceStamped: (header, pose)."""

    __slots__ = ('header', 'pose')


class Twist(_Message):
    """geometry_msgs/Twist."""

    __slots__ = ('linear', 'angular')
    _defaults = {'linear': Vector3, 'angular': Vector3}


class TwistWithCovariance(_Message):
    """geometry_msgs/TwistWithCovariance (``covariance``: (36,) float64): (covariance,)."""

    __slots__ = ('covariance', 'twist')
    _defaults = {'twist': Twist}


class Odometry(_Message):
    """nav_msgs/Odometry: (header, child_frame_id, pose, twist)."""

    __slots__ = ('header', 'child_frame_id', 'pose', 'twist')


class Wrench(_Message):
    """geometry_msgs/Wrench: (force, torque)."""

    __slots__ = ('force', 'torque')


class WrenchStamped(_Message):
    """geometry_msgs/WrenchStamped: (header, wrench)."""

    __slots__ = ('header', 'wrench')


class JointState:
    """sensor_msgs/JointState (arrays: numpy views, array.array or lists)."""

    __slots__ = ('header', 'name', 'position', 'velocity', 'effort')

    def __init__(self, header: Header | None = None, name=(), position=_EMPTY,
                 velocity=_EMPTY, effort=_EMPTY):
        self.header = header if header is not None else Header()
        self.name, self.position, self.velocity, self.effort = name, position, velocity, effort


class Imu:
    """sensor_msgs/Imu (covariances: (9,) float64)."""

    __slots__ = ('header', 'orientation', 'orientation_covariance', 'angular_velocity',
                 'angular_velocity_covariance', 'linear_acceleration',
                 'linear_acceleration_covariance')


# ------------------------------------------------------------------ decoding
def _byte_order(data, type_name: str) -> bool:
    """Return True for little-endian CDR; CdrError for a bad encapsulation header."""
    if len(data) < 4 or data[0] != 0 or data[1] > 1:
        raise CdrError(f'{type_name}: not CDR (bad encapsulation header)')
    return data[1] == 1


def _header(data, little: bool) -> tuple[Header, int]:
    """Return the std_msgs/Header at the start of the body and the offset after it."""
    sec, nanosec = _STAMP[little].unpack_from(data, 4)
    n = _U32[little].unpack_from(data, 12)[0]
    if n == 0 or 16 + n > len(data):
        raise ValueError('bad frame_id length')
    return Header(Time(sec, nanosec), bytes(data[16:15 + n]).decode()), 16 + n


def _align(offset: int, size: int) -> int:
    """Return ``offset`` (in the buffer) aligned to ``size`` relative to the CDR body."""
    return offset + (-(offset - 4)) % size


def _doubles(data, offset: int, count: int, dtype) -> np.ndarray:
    """Return ``count`` float64 at ``offset`` as a read-only view (count 0: an empty array)."""
    if count == 0:
        return _EMPTY
    if offset + 8 * count > len(data):
        raise ValueError('sequence beyond the end of the message')
    return np.frombuffer(data, dtype=dtype, count=count, offset=offset)


def _double_sequence(data, offset: int, little: bool) -> tuple[np.ndarray, int]:
    """Return a float64[] sequence at ``offset`` (uint32 count, aligned) and the offset after."""
    offset = _align(offset, 4)
    count = _U32[little].unpack_from(data, offset)[0]
    offset += 4
    if count:
        offset = _align(offset, 8)
    return _doubles(data, offset, count, _F8[little]), offset + 8 * count


class _Layout:
    """Where the arrays of a JointState are, for messages of one size, name block and counts."""

    __slots__ = ('size', 'key', 'stamp', 'dtype', 'arrays', 'count_words', 'msg')

    def __init__(self, data, little: bool, msg: JointState, arrays, count_words):
        self.size, self.stamp, self.dtype, self.msg = len(data), _STAMP[little], _F8[little], msg
        self.key = bytes(data[12:count_words[0] + 4])    # frame_id, names, position count
        #: (field, offset, count) of the non-empty arrays
        self.arrays = tuple((f, off, n) for f, (off, n) in
                            zip(('position', 'velocity', 'effort'), arrays) if n)
        # the velocity and effort counts (the size alone does not tell them: bytes may
        # follow the message, as rclpy's serialize_message leaves 8 after a JointState)
        v, e = count_words[1:]
        self.count_words = (v, bytes(data[v:v + 4]), e, bytes(data[e:e + 4]))

    def matches(self, data) -> bool:
        v, v_word, e, e_word = self.count_words
        return (len(data) == self.size and data.startswith(self.key, 12)
                and data.startswith(v_word, v) and data.startswith(e_word, e))


class JointStateDecoder:
    """
    Decode sensor_msgs/JointState CDR into :class:`JointState` (one decoder per stream).

    A stream's messages usually share their size, frame_id, names and array
    lengths (a driver's constant joint order): once one is parsed, the next
    whose bytes carry the same frame_id, name block and array counts is read
    from the known offsets into the same message object (its ``name`` list
    and header reused, a new ``header.stamp`` and new array views each
    time). So the message returned is valid until the next :meth:`decode`:
    copy what you keep (the stamp object may be kept).
    """

    def __init__(self):
        self._layout: _Layout | None = None

    def decode(self, data: bytes) -> JointState:
        """Return the message of ``data`` (arrays are views of ``data``); CdrError if bad."""
        layout = self._layout
        if layout is not None and layout.matches(data):
            msg = layout.msg
            sec, nanosec = layout.stamp.unpack_from(data, 4)
            msg.header.stamp = Time(sec, nanosec)
            dtype = layout.dtype
            for name, offset, count in layout.arrays:
                setattr(msg, name, np.frombuffer(data, dtype, count, offset))
            return msg
        try:
            return self._parse(data)
        except CdrError:
            raise
        except (ValueError, struct.error, UnicodeDecodeError, IndexError) as exc:
            raise CdrError(f'sensor_msgs/msg/JointState does not decode ({exc})') from None

    def _parse(self, data) -> JointState:
        self._layout = None
        little = _byte_order(data, 'sensor_msgs/msg/JointState')
        header, offset = _header(data, little)
        names, offset = self._parse_names(data, _align(offset, 4), little)
        arrays, count_words, values = [], [], []
        for _ in range(3):
            offset = _align(offset, 4)
            count_words.append(offset)
            array, offset = _double_sequence(data, offset, little)
            arrays.append((offset - 8 * len(array), len(array)))
            values.append(array)
        msg = JointState(header, names, *values)
        self._layout = _Layout(data, little, msg, arrays, count_words)
        return msg

    @staticmethod
    def _parse_names(data, offset: int, little: bool) -> tuple[list[str], int]:
        u32 = _U32[little]
        count = u32.unpack_from(data, offset)[0]
        offset += 4
        if count > len(data):
            raise ValueError('name count beyond the end of the message')
        names = []
        for _ in range(count):
            offset = _align(offset, 4)
            n = u32.unpack_from(data, offset)[0]
            if n == 0 or offset + 4 + n > len(data):
                raise ValueError('bad name length')
            names.append(bytes(data[offset + 4:offset + 3 + n]).decode())
            offset += 4 + n
        return names, _align(offset, 4)


def _vector3(values) -> Vector3:
    return Vector3(float(values[0]), float(values[1]), float(values[2]))


def _header_and_doubles(data, type_name: str, count: int):
    """Return (Header, ``count`` float64 after it) of a fixed-layout stamped message."""
    try:
        little = _byte_order(data, type_name)
        header, offset = _header(data, little)
        return header, _doubles(data, _align(offset, 8), count, _F8[little])
    except CdrError:
        raise
    except (ValueError, struct.error, UnicodeDecodeError) as exc:
        raise CdrError(f'{type_name} does not decode ({exc})') from None


def decode_wrench_stamped(data: bytes) -> WrenchStamped:
    """Decode geometry_msgs/WrenchStamped CDR; CdrError if it does not decode."""
    header, v = _header_and_doubles(data, 'geometry_msgs/msg/WrenchStamped', 6)
    return WrenchStamped(header, Wrench(_vector3(v[0:3]), _vector3(v[3:6])))


def decode_imu(data: bytes) -> Imu:
    """Decode sensor_msgs/Imu CDR (covariances: views of ``data``); CdrError if bad."""
    header, v = _header_and_doubles(data, 'sensor_msgs/msg/Imu', 37)
    msg = Imu()
    msg.header = header
    msg.orientation = Quaternion(*(float(x) for x in v[0:4]))
    msg.orientation_covariance = v[4:13]
    msg.angular_velocity = _vector3(v[13:16])
    msg.angular_velocity_covariance = v[16:25]
    msg.linear_acceleration = _vector3(v[25:28])
    msg.linear_acceleration_covariance = v[28:37]
    return msg


# ------------------------------------------------------------------ encoding
class _Template:
    """A little-endian CDR byte template being laid out field by field."""

    def __init__(self):
        self.buf = bytearray(b'\x00\x01\x00\x00')

    def align(self, size: int) -> None:
        self.buf += bytes((-(len(self.buf) - 4)) % size)

    def uint32(self, value: int) -> None:
        self.align(4)
        self.buf += _U32[True].pack(value)

    def string(self, text: str) -> None:
        raw = text.encode() + b'\x00'
        self.uint32(len(raw))
        self.buf += raw

    def header(self, frame_id: str) -> int:
        """Lay out a Header; return the offset of its stamp."""
        self.align(4)
        offset = len(self.buf)
        self.buf += bytes(8)
        self.string(frame_id)
        return offset

    def doubles(self, count: int) -> int:
        """Lay out ``count`` float64 (aligned if count > 0); return their offset."""
        if count:
            self.align(8)
        offset = len(self.buf)
        self.buf += bytes(8 * count)
        return offset

    def double_sequence(self, count: int) -> int:
        self.uint32(count)
        return self.doubles(count)


def _covariance_view(buf: bytearray, offset: int) -> np.ndarray:
    return np.frombuffer(buf, dtype='<f8', count=36, offset=offset)


def _pack_stamp(buf: bytearray, offset: int, header: Header) -> None:
    stamp = header.stamp
    _STAMP_LE.pack_into(buf, offset, stamp.sec, stamp.nanosec)


def _pack_pose(buf: bytearray, offset: int, pose: Pose) -> None:
    p, o = pose.position, pose.orientation
    _POSE_LE.pack_into(buf, offset, p.x, p.y, p.z, o.x, o.y, o.z, o.w)


class PoseStampedEncoder:
    """geometry_msgs/PoseStamped: ``msg`` (frame_id fixed here) -> ``encode()`` bytes."""

    type_name = 'geometry_msgs/msg/PoseStamped'

    def __init__(self, frame_id: str):
        self.msg = PoseStamped(Header(frame_id=frame_id))
        t = _Template()
        self._stamp = t.header(frame_id)
        self._pose = t.doubles(7)
        self._buf = t.buf

    def encode(self) -> bytes:
        """Return the CDR of ``msg`` as it is now."""
        msg, buf = self.msg, self._buf
        _pack_stamp(buf, self._stamp, msg.header)
        _pack_pose(buf, self._pose, msg.pose)
        return bytes(buf)


class PoseWithCovarianceStampedEncoder:
    """
    geometry_msgs/PoseWithCovarianceStamped sharing the header and pose of a PoseStamped.

    ``msg.pose.covariance`` is a view of the template: fill it in place.
    """

    type_name = 'geometry_msgs/msg/PoseWithCovarianceStamped'

    def __init__(self, pose_msg: PoseStamped):
        t = _Template()
        self._stamp = t.header(pose_msg.header.frame_id)
        self._pose = t.doubles(7)
        cov = t.doubles(36)
        self._buf = t.buf
        self.msg = PoseWithCovarianceStamped(
            pose_msg.header, PoseWithCovariance(pose_msg.pose, _covariance_view(t.buf, cov)))

    def encode(self, pose_cdr: bytes | None = None) -> bytes:
        """
        Return the CDR of ``msg`` as it is now.

        ``pose_cdr``: the PoseStamped encoding of the same header and pose
        (:meth:`PoseStampedEncoder.encode` just before): its stamp, frame and
        pose bytes are the same as here and are copied instead of packed.
        """
        msg, buf = self.msg, self._buf
        end = self._pose + 56
        if pose_cdr is not None and len(pose_cdr) == end:
            buf[:end] = pose_cdr
        else:
            _pack_stamp(buf, self._stamp, msg.header)
            _pack_pose(buf, self._pose, msg.pose.pose)
        return bytes(buf)


class OdometryEncoder:
    """
    nav_msgs/Odometry sharing the header and pose of a PoseStamped; covariances are views.

    ``child_frame_id`` is fixed here.
    """

    type_name = 'nav_msgs/msg/Odometry'

    def __init__(self, pose_msg: PoseStamped, child_frame_id: str):
        t = _Template()
        self._stamp = t.header(pose_msg.header.frame_id)
        t.string(child_frame_id)
        self._pose = t.doubles(7)
        pose_cov = t.doubles(36)
        self._twist = t.doubles(6)
        twist_cov = t.doubles(36)
        self._buf = buf = t.buf
        self.msg = Odometry(pose_msg.header, child_frame_id,
                            PoseWithCovariance(pose_msg.pose, _covariance_view(buf, pose_cov)),
                            TwistWithCovariance(_covariance_view(buf, twist_cov)))

    def encode(self) -> bytes:
        """Return the CDR of ``msg`` as it is now."""
        msg, buf = self.msg, self._buf
        _pack_stamp(buf, self._stamp, msg.header)
        _pack_pose(buf, self._pose, msg.pose.pose)
        lin, ang = msg.twist.twist.linear, msg.twist.twist.angular
        _VEC6_LE.pack_into(buf, self._twist, lin.x, lin.y, lin.z, ang.x, ang.y, ang.z)
        return bytes(buf)


class JointStateEncoder:
    """
    sensor_msgs/JointState with fixed names and ``fields`` of that length, the others empty.

    ``fields``: the arrays written (default ``('position', 'effort')``: fk_node's
    cable_tensions; ``('position',)``: an encoder driver's joint_states).
    ``encode()`` raises ValueError if one of them has another length.
    """

    type_name = 'sensor_msgs/msg/JointState'

    def __init__(self, names: Sequence[str], frame_id: str = '',
                 fields: Sequence[str] = ('position', 'effort')):
        names = list(names)
        unknown = set(fields) - {'position', 'velocity', 'effort'}
        if unknown:
            raise ValueError(f'JointState has no array {sorted(unknown)[0]!r}')
        self.msg = JointState(Header(frame_id=frame_id), names)
        m = self._m = len(names)
        t = _Template()
        self._stamp = t.header(frame_id)
        t.uint32(m)
        for name in names:
            t.string(name)
        #: (field, offset) of the arrays written, in message order
        self._arrays = tuple((f, t.double_sequence(m if f in fields else 0))
                             for f in ('position', 'velocity', 'effort'))
        self._arrays = tuple(a for a in self._arrays if a[0] in fields)
        self._buf = t.buf
        self._pack = struct.Struct(f'<{m}d')

    def encode(self) -> bytes:
        """Return the CDR of ``msg`` as it is now."""
        msg, buf, m = self.msg, self._buf, self._m
        _pack_stamp(buf, self._stamp, msg.header)
        for field, offset in self._arrays:
            values = getattr(msg, field)
            if len(values) != m:
                raise ValueError(f'JointState: {len(values)} {field} values for {m} names')
            if _LITTLE_HOST and getattr(values, 'typecode', '') == 'd':
                buf[offset:offset + 8 * m] = values      # array.array('d'), as fk_node fills
            else:
                self._pack.pack_into(buf, offset, *values)
        return bytes(buf)


__all__ = ['CdrError', 'decode_imu', 'decode_wrench_stamped', 'Header', 'Imu', 'JointState',
           'JointStateDecoder', 'JointStateEncoder', 'Odometry', 'OdometryEncoder', 'Point',
           'Pose', 'PoseStamped', 'PoseStampedEncoder', 'PoseWithCovariance',
           'PoseWithCovarianceStamped', 'PoseWithCovarianceStampedEncoder', 'Quaternion',
           'Time', 'Twist', 'TwistWithCovariance', 'Vector3', 'Wrench', 'WrenchStamped']

"""The ROS 2 messages the node and the simulated robot exchange, as Cyclone DDS IDL types.

Written from the ROS 2 message definitions (``.msg`` files of ``builtin_interfaces``,
``std_msgs``, ``sensor_msgs``, ``geometry_msgs``, ``diagnostic_msgs``), field by field in their
order, with the types ROS 2's IDL generator gives them (``rosidl_generator_dds_idl``)::

    ROS 2           IDL / here                       ROS 2           IDL / here
    int32, uint32   long, unsigned long (int32...)   float64         double (float64)
    byte            octet (types.byte)               string          string (str)
    T[]             sequence<T> (types.sequence[T])  pkg/Msg         pkg::msg::dds_::Msg_

Each class's DDS type name is ROS 2's, ``<package>::msg::dds_::<Message>_`` (the name a ROS 2
node matches a topic's type by), and each serialises to ROS 2's wire format, plain CDR (XCDR1,
little-endian): ``tests/test_ros2_wire.py`` checks every type's fields against the definitions
that ``rosbags`` ships and its bytes against ``rosbags``' CDR serialiser, for random messages.
Units are the messages' own: positions [rad or m], velocities [rad/s, m/s], stamps
``sec`` + ``nanosec`` [s, ns].

``ROS_TYPES`` maps each ROS 2 type name (``sensor_msgs/msg/JointState``) to its class.
Needs the ``[ros2]`` extra (``cyclonedds``); import it through :mod:`mgddf_pin.io.ros2`.
"""

# no ``from __future__ import annotations``: cyclonedds reads the annotations as objects
import struct
from dataclasses import dataclass, field

import numpy as np
from cyclonedds.idl import Endianness, IdlStruct
from cyclonedds.idl import types as t

_NATIVE = Endianness.native()

__all__ = [
    "DiagnosticArray", "DiagnosticStatus", "Float64MultiArray", "Header", "JointState",
    "KeyValue", "MultiArrayDimension", "MultiArrayLayout", "Point", "Pose", "PoseStamped",
    "Quaternion", "ROS_TYPES", "Time", "Twist", "TwistStamped", "Vector3",
]


# ---------------------------------------------------------------------- builtin_interfaces
@dataclass
class Time(IdlStruct, typename="builtin_interfaces::msg::dds_::Time_"):
    """builtin_interfaces/msg/Time: ``int32 sec``, ``uint32 nanosec`` (0 <= nanosec < 1e9)."""

    sec: t.int32 = 0
    nanosec: t.uint32 = 0


# ---------------------------------------------------------------------- std_msgs
@dataclass
class Header(IdlStruct, typename="std_msgs::msg::dds_::Header_"):
    """std_msgs/msg/Header: ``builtin_interfaces/Time stamp``, ``string frame_id``."""

    stamp: Time = field(default_factory=Time)
    frame_id: str = ""


@dataclass
class MultiArrayDimension(IdlStruct, typename="std_msgs::msg::dds_::MultiArrayDimension_"):
    """std_msgs/msg/MultiArrayDimension: ``string label``, ``uint32 size``, ``uint32 stride``."""

    label: str = ""
    size: t.uint32 = 0
    stride: t.uint32 = 0


@dataclass
class MultiArrayLayout(IdlStruct, typename="std_msgs::msg::dds_::MultiArrayLayout_"):
    """std_msgs/msg/MultiArrayLayout: ``MultiArrayDimension[] dim``, ``uint32 data_offset``."""

    dim: t.sequence[MultiArrayDimension] = field(default_factory=list)
    data_offset: t.uint32 = 0


@dataclass
class Float64MultiArray(IdlStruct, typename="std_msgs::msg::dds_::Float64MultiArray_"):
    """std_msgs/msg/Float64MultiArray: ``MultiArrayLayout layout``, ``float64[] data``
    (what ros2_control's ``JointGroupVelocityController`` reads: one velocity per joint of its
    ``joints`` parameter, in that order [rad/s or m/s])."""

    layout: MultiArrayLayout = field(default_factory=MultiArrayLayout)
    data: t.sequence[t.float64] = field(default_factory=list)

    def serialize(self, buffer=None, endianness=None, use_version_2=None) -> bytes:
        if buffer is None and endianness in (None, _NATIVE) and not use_version_2:
            return _encode_multiarray(self)
        return super().serialize(buffer, endianness, use_version_2)

    @classmethod
    def deserialize(cls, data, has_header=True, use_version_2=None):
        if has_header and not use_version_2 and _plain_cdr(data):
            return _decode_multiarray(data)
        return super().deserialize(data, has_header, use_version_2)


# ---------------------------------------------------------------------- sensor_msgs
@dataclass
class JointState(IdlStruct, typename="sensor_msgs::msg::dds_::JointState_"):
    """sensor_msgs/msg/JointState: ``Header header``, ``string[] name``, ``float64[] position``
    [rad or m], ``float64[] velocity`` [rad/s or m/s], ``float64[] effort`` [N m or N]; the
    arrays are empty or as long as ``name``."""

    header: Header = field(default_factory=Header)
    name: t.sequence[str] = field(default_factory=list)
    position: t.sequence[t.float64] = field(default_factory=list)
    velocity: t.sequence[t.float64] = field(default_factory=list)
    effort: t.sequence[t.float64] = field(default_factory=list)

    def serialize(self, buffer=None, endianness=None, use_version_2=None) -> bytes:
        if buffer is None and endianness in (None, _NATIVE) and not use_version_2:
            return _encode_joint_state(self)
        return super().serialize(buffer, endianness, use_version_2)

    @classmethod
    def deserialize(cls, data, has_header=True, use_version_2=None):
        if has_header and not use_version_2 and _plain_cdr(data):
            return _decode_joint_state(data)
        return super().deserialize(data, has_header, use_version_2)


# ---------------------------------------------------------------------- geometry_msgs
@dataclass
class Point(IdlStruct, typename="geometry_msgs::msg::dds_::Point_"):
    """geometry_msgs/msg/Point: ``float64 x, y, z`` [m]."""

    x: t.float64 = 0.0
    y: t.float64 = 0.0
    z: t.float64 = 0.0


@dataclass
class Quaternion(IdlStruct, typename="geometry_msgs::msg::dds_::Quaternion_"):
    """geometry_msgs/msg/Quaternion: ``float64 x, y, z, w`` (default the identity, w = 1)."""

    x: t.float64 = 0.0
    y: t.float64 = 0.0
    z: t.float64 = 0.0
    w: t.float64 = 1.0


@dataclass
class Pose(IdlStruct, typename="geometry_msgs::msg::dds_::Pose_"):
    """geometry_msgs/msg/Pose: ``Point position``, ``Quaternion orientation``."""

    position: Point = field(default_factory=Point)
    orientation: Quaternion = field(default_factory=Quaternion)


@dataclass
class PoseStamped(IdlStruct, typename="geometry_msgs::msg::dds_::PoseStamped_"):
    """geometry_msgs/msg/PoseStamped: ``Header header``, ``Pose pose``."""

    header: Header = field(default_factory=Header)
    pose: Pose = field(default_factory=Pose)


@dataclass
class Vector3(IdlStruct, typename="geometry_msgs::msg::dds_::Vector3_"):
    """geometry_msgs/msg/Vector3: ``float64 x, y, z``."""

    x: t.float64 = 0.0
    y: t.float64 = 0.0
    z: t.float64 = 0.0


@dataclass
class Twist(IdlStruct, typename="geometry_msgs::msg::dds_::Twist_"):
    """geometry_msgs/msg/Twist: ``Vector3 linear`` [m/s], ``Vector3 angular`` [rad/s]."""

    linear: Vector3 = field(default_factory=Vector3)
    angular: Vector3 = field(default_factory=Vector3)


@dataclass
class TwistStamped(IdlStruct, typename="geometry_msgs::msg::dds_::TwistStamped_"):
    """geometry_msgs/msg/TwistStamped: ``Header header``, ``Twist twist``."""

    header: Header = field(default_factory=Header)
    twist: Twist = field(default_factory=Twist)


# ---------------------------------------------------------------------- diagnostic_msgs
@dataclass
class KeyValue(IdlStruct, typename="diagnostic_msgs::msg::dds_::KeyValue_"):
    """diagnostic_msgs/msg/KeyValue: ``string key``, ``string value``."""

    key: str = ""
    value: str = ""


@dataclass
class DiagnosticStatus(IdlStruct, typename="diagnostic_msgs::msg::dds_::DiagnosticStatus_"):
    """diagnostic_msgs/msg/DiagnosticStatus: ``byte level`` (OK 0, WARN 1, ERROR 2, STALE 3),
    ``string name``, ``string message``, ``string hardware_id``, ``KeyValue[] values``."""

    OK = 0
    WARN = 1
    ERROR = 2
    STALE = 3

    level: t.byte = 0
    name: str = ""
    message: str = ""
    hardware_id: str = ""
    values: t.sequence[KeyValue] = field(default_factory=list)


@dataclass
class DiagnosticArray(IdlStruct, typename="diagnostic_msgs::msg::dds_::DiagnosticArray_"):
    """diagnostic_msgs/msg/DiagnosticArray: ``Header header``, ``DiagnosticStatus[] status``."""

    header: Header = field(default_factory=Header)
    status: t.sequence[DiagnosticStatus] = field(default_factory=list)


ROS_TYPES: dict[str, type[IdlStruct]] = {
    f"{cls.__idl_typename__.split('::')[0]}/msg/{cls.__name__}": cls
    for cls in (Time, Header, MultiArrayDimension, MultiArrayLayout, Float64MultiArray,
                JointState, Point, Quaternion, Pose, PoseStamped, Vector3, Twist, TwistStamped,
                KeyValue, DiagnosticStatus, DiagnosticArray)}


# ---------------------------------------------------------------------- the hot path's codec
# JointState in and Float64MultiArray out run once per control period: cyclonedds' generic
# serialiser walks them value by value in Python (JointState of 20 joints: 135 us to write, 107
# us to read). These write and read the same plain-CDR bytes with struct and numpy (the tests
# compare them with the generic serialiser and with rosbags'); anything but plain CDR (XCDR2,
# a caller's buffer or byte order) goes to the generic one.
_CDR_LE, _CDR_BE = b"\x00\x01", b"\x00\x00"  # encapsulation: plain CDR, little / big endian
_HEAD = b"\x00\x01\x00\x00"  # what we write: plain CDR, little endian, no options
_u32 = struct.Struct("<I")
_names_cache: dict[str, tuple[bytes, list[str]]] = {}  # "in"/"out": (bytes, names) of the last
_prefix_cache: dict[tuple, bytes] = {}  # a command layout -> its bytes up to the data's count


def _plain_cdr(data: bytes) -> bool:
    head = data[:2]
    return head == _CDR_LE or head == _CDR_BE


def _pad(p: int, a: int) -> int:
    """``p`` moved up to a multiple of ``a`` (CDR aligns from the end of the 4-byte header)."""
    return p + (-(p - 4)) % a


def _string(s: str, out: list[bytes], p: int) -> int:
    """Append a CDR string at offset ``p``: padding, uint32 length with the NUL, bytes, NUL."""
    b = s.encode()
    q = _pad(p, 4)
    out.append(b"\0" * (q - p) + _u32.pack(len(b) + 1) + b + b"\0")
    return q + 5 + len(b)


def _floats(x, out: list[bytes], p: int) -> int:
    """Append a CDR sequence<double> at offset ``p`` (count, then 8-byte aligned values)."""
    a = np.ascontiguousarray(x, dtype="<f8")
    q = _pad(p, 4)
    out.append(b"\0" * (q - p) + _u32.pack(a.size))
    p = q + 4
    if a.size:
        q = _pad(p, 8)
        out.append(b"\0" * (q - p) + a.tobytes())
        p = q + 8 * a.size
    return p


def _header(h: Header, out: list[bytes]) -> int:
    out.append(_HEAD + struct.pack("<iI", h.stamp.sec, h.stamp.nanosec))
    return _string(h.frame_id, out, 12)


def _encode_joint_state(m: JointState) -> bytes:
    out: list[bytes] = []
    p = _header(m.header, out)
    names = list(m.name)
    cached = _names_cache.get(f"out{p % 4}")
    if cached is not None and cached[1] == names:
        block = cached[0]
    else:  # the names' bytes depend on p modulo 4 only (each string aligns to 4)
        parts: list[bytes] = []
        q = _pad(p, 4)
        parts.append(b"\0" * (q - p) + _u32.pack(len(names)))
        r = q + 4
        for name in names:
            r = _string(name, parts, r)
        block = b"".join(parts)
        _names_cache[f"out{p % 4}"] = (block, names)
    out.append(block)
    p += len(block)
    for x in (m.position, m.velocity, m.effort):
        p = _floats(x, out, p)
    return b"".join(out)


def _encode_multiarray(m: Float64MultiArray) -> bytes:
    lay = m.layout
    key = (tuple((d.label, d.size, d.stride) for d in lay.dim), lay.data_offset)
    prefix = _prefix_cache.get(key)
    if prefix is None:
        out = [_HEAD + _u32.pack(len(lay.dim))]
        p = 8
        for d in lay.dim:
            p = _string(d.label, out, p)
            q = _pad(p, 4)
            out.append(b"\0" * (q - p) + struct.pack("<II", d.size, d.stride))
            p = q + 8
        q = _pad(p, 4)
        out.append(b"\0" * (q - p) + _u32.pack(lay.data_offset))
        prefix = _prefix_cache[key] = b"".join(out)
        if len(_prefix_cache) > 64:  # a bound on what a caller's changing labels could keep
            _prefix_cache.clear()
    out = [prefix]
    _floats(m.data, out, len(prefix))
    return b"".join(out)


class _Reader:
    """Plain-CDR fields read from ``data`` (header included) in order; ValueError when the
    bytes end early."""

    __slots__ = ("data", "p", "e", "u32", "f8")

    def __init__(self, data: bytes) -> None:
        self.data, self.p = data, 4
        self.e = "<" if data[1:2] == b"\x01" else ">"
        self.u32, self.f8 = struct.Struct(self.e + "I"), np.dtype(self.e + "f8")

    def uint32(self) -> int:
        p = _pad(self.p, 4)
        try:
            v = self.u32.unpack_from(self.data, p)[0]
        except struct.error:
            raise ValueError("CDR data end inside an integer") from None
        self.p = p + 4
        return v

    def string(self) -> str:
        n = self.uint32()
        p = self.p
        if n < 1 or p + n > len(self.data):
            raise ValueError("CDR string runs past the data")
        self.p = p + n
        return self.data[p:p + n - 1].decode()

    def floats(self) -> np.ndarray:
        n = self.uint32()
        if n == 0:
            return np.zeros(0)
        p = _pad(self.p, 8)
        if p + 8 * n > len(self.data):
            raise ValueError("CDR sequence<double> runs past the data")
        self.p = p + 8 * n
        return np.frombuffer(self.data, self.f8, n, p).astype(np.float64)

    def header(self) -> Header:
        sec = self.uint32()
        nsec = self.uint32()
        if sec >= 1 << 31:  # int32
            sec -= 1 << 32
        return Header(Time(sec, nsec), self.string())


def _decode_joint_state(data: bytes) -> JointState:
    r = _Reader(data)
    header = r.header()
    start = _pad(r.p, 4)
    cached = _names_cache.get("in")
    n = r.uint32()
    if cached is not None and data.startswith(cached[0], start):
        names = list(cached[1])
        r.p = start + len(cached[0])
    else:
        names = [r.string() for _ in range(n)]
        _names_cache["in"] = (data[start:r.p], names)
        names = list(names)
    return JointState(header, names, r.floats(), r.floats(), r.floats())


def _decode_multiarray(data: bytes) -> Float64MultiArray:
    r = _Reader(data)
    dims = []
    for _ in range(r.uint32()):
        label = r.string()
        dims.append(MultiArrayDimension(label, r.uint32(), r.uint32()))
    return Float64MultiArray(MultiArrayLayout(dims, r.uint32()), r.floats())

"""ROS 2 on the wire without DDS traffic: the message types against ROS 2's own definitions and
CDR bytes (``rosbags``' type store and serialiser, written independently from the ``.msg``
files), the hot path's codec against cyclonedds' generic one, topic names, domain ids."""

from __future__ import annotations

import typing

import numpy as np
import pytest

pytest.importorskip("cyclonedds")
rosbags_typesys = pytest.importorskip("rosbags.typesys")

from hypothesis import given, settings  # noqa: E402
from hypothesis import strategies as st  # noqa: E402

from mgddf_pin.io.ros2 import Ros2Error, dds  # noqa: E402
from mgddf_pin.io.ros2 import messages as m  # noqa: E402

pytestmark = pytest.mark.xdist_group("dds")  # one worker: DDS traffic on lo, one test at a time

STORES = [rosbags_typesys.Stores.ROS2_HUMBLE, rosbags_typesys.Stores.ROS2_JAZZY]
BASE = {m.t.int32: "int32", m.t.uint32: "uint32", m.t.float64: "float64", m.t.byte: "byte",
        str: "string"}


def _ros_type_of(annotation) -> tuple:
    """An IDL field annotation as rosbags writes a field type: ``(kind, detail)``."""
    if annotation in BASE:
        return ("base", BASE[annotation])
    if isinstance(annotation, type) and issubclass(annotation, m.IdlStruct):
        return ("name", _ros_name(annotation))
    seq = [a for a in getattr(annotation, "__metadata__", ()) if isinstance(a, m.t.sequence)]
    assert seq, f"unexpected annotation {annotation!r}"
    return ("sequence", _ros_type_of(seq[0].subtype))


def _ros_name(cls) -> str:
    return next(name for name, c in m.ROS_TYPES.items() if c is cls)


def _rosbags_type(node) -> tuple:
    kind, detail = node
    if kind.name == "BASE":
        return ("base", detail[0])
    if kind.name == "NAME":
        return ("name", detail)
    assert kind.name == "SEQUENCE" and detail[1] == 0  # unbounded
    return ("sequence", _rosbags_type(detail[0]))


@pytest.mark.parametrize("store", STORES)
def test_every_type_has_ros2_fields_and_dds_name(store):
    ts = rosbags_typesys.get_typestore(store)
    assert len(m.ROS_TYPES) == 16
    for ros_name, cls in m.ROS_TYPES.items():
        consts, fields = ts.fielddefs[ros_name]
        hints = typing.get_type_hints(cls, include_extras=True)
        ours = [(k, _ros_type_of(v)) for k, v in hints.items() if not k.startswith("_")]
        theirs = [(k, _rosbags_type(v)) for k, v in fields]
        assert ours == theirs, ros_name
        pkg, _, name = ros_name.split("/")
        assert cls.__idl_typename__ == f"{pkg}::msg::dds_::{name}_"
        for cname, _ctype, value in consts:  # DiagnosticStatus' levels
            assert getattr(cls, cname) == value


def _time():
    return st.builds(m.Time, st.integers(-2**31, 2**31 - 1), st.integers(0, 10**9 - 1))


_text = st.text(max_size=12)
_floats = st.lists(st.floats(allow_nan=True, allow_infinity=True, width=64), max_size=9)


def _header():
    return st.builds(m.Header, _time(), _text)


def _joint_state():
    return st.integers(0, 9).flatmap(lambda n: st.builds(
        m.JointState, _header(), st.lists(_text, min_size=n, max_size=n),
        st.lists(st.floats(width=64), min_size=n, max_size=n) | st.just([]),
        _floats, _floats))


def _multiarray():
    dim = st.builds(m.MultiArrayDimension, _text, st.integers(0, 2**32 - 1),
                    st.integers(0, 2**32 - 1))
    return st.builds(m.Float64MultiArray,
                     st.builds(m.MultiArrayLayout, st.lists(dim, max_size=3),
                               st.integers(0, 2**32 - 1)), _floats)


def _diagnostics():
    kv = st.builds(m.KeyValue, _text, _text)
    status = st.builds(m.DiagnosticStatus, st.integers(0, 3), _text, _text, _text,
                       st.lists(kv, max_size=4))
    return st.builds(m.DiagnosticArray, _header(), st.lists(status, max_size=3))


def _pose():
    f = st.floats(width=64, allow_nan=False)
    return st.builds(m.PoseStamped, _header(), st.builds(
        m.Pose, st.builds(m.Point, f, f, f), st.builds(m.Quaternion, f, f, f, f)))


def _twist():
    f = st.floats(width=64, allow_nan=False)
    v = st.builds(m.Vector3, f, f, f)
    return st.builds(m.TwistStamped, _header(), st.builds(m.Twist, v, v))


def _to_rosbags(ts, obj):
    """The same message as a rosbags object (sequences of doubles as numpy arrays)."""
    cls = type(obj)
    ros_name = _ros_name(cls)
    _, fields = ts.fielddefs[ros_name]
    kw = {}
    for name, node in fields:
        v = getattr(obj, name)
        kind = _rosbags_type(node)
        if kind == ("sequence", ("base", "float64")):
            v = np.asarray(v, dtype=np.float64)
        elif kind[0] == "sequence" and kind[1][0] == "name":
            v = [_to_rosbags(ts, x) for x in v]
        elif kind[0] == "name":
            v = _to_rosbags(ts, v)
        elif kind[0] == "sequence":
            v = list(v)
        kw[name] = v
    return ts.types[ros_name](**kw)


def _same(a, b) -> bool:
    """Field-by-field equality, NaN equal to NaN, sequences of any kind."""
    if isinstance(a, m.IdlStruct):
        return type(a) is type(b) and all(_same(getattr(a, f), getattr(b, f))
                                          for f in a.__dataclass_fields__)
    if isinstance(a, list | tuple | np.ndarray):
        return len(a) == len(b) and all(_same(x, y) for x, y in zip(a, b, strict=True))
    if isinstance(a, float):
        return (a == b) or (a != a and b != b)
    return a == b


@settings(max_examples=60, deadline=None, derandomize=True)
@given(st.one_of(_joint_state(), _multiarray(), _diagnostics(), _pose(), _twist()),
       st.sampled_from(STORES))
def test_bytes_are_ros2_cdr_both_ways(msg, store):
    """What we write is byte for byte what rosbags writes for ROS 2, and what rosbags writes
    (little and big endian) reads back as the same message."""
    ts = rosbags_typesys.get_typestore(store)
    ros_name = _ros_name(type(msg))
    theirs = _to_rosbags(ts, msg)
    ours = msg.serialize()
    assert ours == bytes(ts.serialize_cdr(theirs, ros_name))
    for little in (True, False):
        raw = bytes(ts.serialize_cdr(theirs, ros_name, little_endian=little))
        assert _same(type(msg).deserialize(raw), msg)


@settings(max_examples=60, deadline=None, derandomize=True)
@given(st.one_of(_joint_state(), _multiarray()))
def test_fast_codec_equals_cyclonedds_generic(msg):
    """The hot path's struct/numpy codec and cyclonedds' generic serialiser agree both ways."""
    generic = type(msg).__idl__.serialize(msg, use_version_2=False)
    assert msg.serialize() == generic
    assert _same(type(msg).deserialize(generic), type(msg).__idl__.deserialize(generic))


def test_truncated_bytes_never_decode():
    """Every strict prefix of a joint state or a command is refused (ValueError), never
    read as a shorter message."""
    for msg in (m.JointState(m.Header(m.Time(3, 4), "base"), ["a", "bc", "def"],
                             [1.0, 2.0, 3.0], [0.5, 0.5, 0.5], []),
                m.Float64MultiArray(m.MultiArrayLayout([m.MultiArrayDimension("joints", 3, 3)]),
                                    [1.0, 2.0, 3.0])):
        raw = msg.serialize()
        assert _same(type(msg).deserialize(raw), msg)
        for k in range(4, len(raw)):
            with pytest.raises(ValueError):
                type(msg).deserialize(raw[:k])


def test_names_cache_does_not_mix_messages():
    """Two joint states with different names, one after the other, decode to their own."""
    a = m.JointState(name=["j1", "j2"], position=[1.0, 2.0]).serialize()
    b = m.JointState(name=["j1", "j3"], position=[1.0, 2.0]).serialize()
    c = m.JointState(name=["j1", "j2", "x"], position=[1.0, 2.0, 3.0]).serialize()
    for raw, names in ((a, ["j1", "j2"]), (b, ["j1", "j3"]), (a, ["j1", "j2"]),
                       (c, ["j1", "j2", "x"]), (a, ["j1", "j2"])):
        assert m.JointState.deserialize(raw).name == names


@pytest.mark.parametrize("name", ["joint_states", "/", "/1x", "/a//b", "/a/", "/a b", "/ä",
                                  "", "/a/-b"])
def test_bad_topic_names_are_refused(name):
    with pytest.raises(Ros2Error, match="topic"):
        dds.ros_topic(name)


def test_topics_and_domain_ids(monkeypatch):
    assert dds.ros_topic("/velocity_controller/commands") == "rt/velocity_controller/commands"
    topics = dds.Topics()
    assert (topics.target(0), topics.target_velocity(1), topics.status) == (
        "/mgddf/left_target", "/mgddf/right_target_velocity", "/mgddf/status")
    with pytest.raises(Ros2Error, match="--namespace"):
        dds.Topics(namespace="mgddf")
    monkeypatch.delenv("ROS_DOMAIN_ID", raising=False)
    assert dds.domain_id(None) == 0 and dds.domain_id(232) == 232
    monkeypatch.setenv("ROS_DOMAIN_ID", "17")
    assert dds.domain_id(None) == 17 and dds.domain_id(3) == 3
    for bad in (-1, 233, True, 1.5):
        with pytest.raises(Ros2Error, match="domain id"):
            dds.domain_id(bad)
    monkeypatch.setenv("ROS_DOMAIN_ID", "x")
    with pytest.raises(Ros2Error, match="ROS_DOMAIN_ID"):
        dds.domain_id(None)


def test_stamps_are_exact():
    for ns in (0, 1, 999_999_999, 1_000_000_000, 1_734_000_000_123_456_789, -1):
        assert dds.stamp_ns(m.Header(dds.time_msg(ns))) == ns
    with pytest.raises(ValueError):
        dds.stamp_ns(m.Header(m.Time(0, 10**9)))

"""ROS 2's conventions on the DDS wire: topic names, QoS, the domain, stamps.

What a ROS 2 node (``rmw_cyclonedds_cpp``) does, so that ours match it:

* **Topics.** A ROS 2 topic ``/joint_states`` is the DDS topic ``rt/joint_states`` (``rt``: ROS
  topic); its DDS type name is ``sensor_msgs::msg::dds_::JointState_``
  (:mod:`~mgddf_pin.io.ros2.messages`). :func:`ros_topic` checks a name by ROS 2's rules.
* **QoS** (:func:`qos`). ROS 2's default profile: reliable, keep last 10, volatile. ROS 2's
  sensor-data profile is best effort, keep last 5. A best-effort reader matches both a reliable
  and a best-effort writer (DDS matches a reader whose reliability is at most the writer's), so
  every input here is read best effort: joint states from ``joint_state_broadcaster`` (default
  profile) or a sensor-data publisher, targets from ``ros2 topic pub``. Commands and status are
  written with the default profile. Data representation plain CDR only (XCDR1), as
  ``rmw_cyclonedds_cpp`` allows; writers do not dispose on unregister (ROS 2's
  ``autodispose`` off).
* **Domain.** ``--domain-id`` (default: ``ROS_DOMAIN_ID`` from the environment, else 0), an
  integer in [0, 232] (DDS's port mapping ``7400 + 250 d`` stays below 65536; ROS 2 advises
  0-101 on Linux). The network is Cyclone's configuration, ``CYCLONEDDS_URI``, as for any ROS 2
  node on Cyclone (``robots/cyclonedds-loopback.xml`` keeps every packet on this machine).
* **Stamps.** ``builtin_interfaces/Time`` is ``sec`` + ``nanosec``; here a stamp is one integer
  of nanoseconds (:func:`stamp_ns`, :func:`time_msg`), exact.
"""

from __future__ import annotations

import os
import re
from dataclasses import dataclass

from cyclonedds.domain import DomainParticipant
from cyclonedds.pub import DataWriter
from cyclonedds.qos import Policy, Qos
from cyclonedds.sub import DataReader
from cyclonedds.topic import Topic
from cyclonedds.util import duration

from . import Ros2Error
from .messages import Header, Time

DEPTH = 10  # ROS 2's default history depth (keep last 10)
MAX_DOMAIN_ID = 232  # DDS: port 7400 + 250 d + offsets must stay below 65536
_SEGMENT = re.compile(r"[A-Za-z_][A-Za-z0-9_]*\Z")


def ros_topic(name: str, what: str = "topic") -> str:
    """The DDS topic of the absolute ROS 2 topic ``name``: ``"rt" + name``.

    ROS 2's rules (``rcl``'s name validation, for a fully qualified name): starts with ``/``,
    segments of letters, digits and ``_`` separated by single ``/``, no segment starting with a
    digit, no trailing ``/``. :class:`.Ros2Error` naming the rule otherwise."""
    if not isinstance(name, str) or not name.startswith("/") or name == "/":
        raise Ros2Error(f"{what} {name!r} is not an absolute ROS 2 topic name; give one that "
                        f"starts with '/', e.g. /joint_states")
    for seg in name[1:].split("/"):
        if not _SEGMENT.match(seg):
            raise Ros2Error(f"{what} {name!r} is not a valid ROS 2 topic name: segment {seg!r} "
                            f"must be letters, digits and '_', not starting with a digit "
                            f"(no '//' or trailing '/')")
    return "rt" + name


def domain_id(value: int | None) -> int:
    """``value``, or ``ROS_DOMAIN_ID`` from the environment, or 0; checked to lie in
    [0, ``MAX_DOMAIN_ID``]."""
    source = "--domain-id"
    if value is None:
        env = os.environ.get("ROS_DOMAIN_ID", "").strip()
        if not env:
            return 0
        source = "ROS_DOMAIN_ID"
        try:
            value = int(env)
        except ValueError:
            raise Ros2Error(f"ROS_DOMAIN_ID = {env!r} is not a whole number; set it to a "
                            f"domain id in [0, {MAX_DOMAIN_ID}] or unset it") from None
    if isinstance(value, bool) or not isinstance(value, int) or not 0 <= value <= MAX_DOMAIN_ID:
        raise Ros2Error(f"{source} = {value!r} is not a DDS domain id; give a whole number in "
                        f"[0, {MAX_DOMAIN_ID}] (ROS 2 advises 0-101 on Linux)")
    return value


def qos(reliable: bool, depth: int = DEPTH) -> Qos:
    """ROS 2's QoS: ``reliable`` (the default profile's) or best effort, keep last ``depth``,
    volatile, plain CDR, no autodispose (module doc)."""
    reliability = (Policy.Reliability.Reliable(max_blocking_time=duration(milliseconds=100))
                   if reliable else Policy.Reliability.BestEffort)
    return Qos(reliability, Policy.History.KeepLast(depth), Policy.Durability.Volatile,
               Policy.DataRepresentation(use_cdrv0_representation=True),
               Policy.WriterDataLifecycle(autodispose=False))


def participant(domain: int) -> DomainParticipant:
    """A DDS participant on ``domain`` (checked by :func:`domain_id`), configured by
    ``CYCLONEDDS_URI``; :class:`.Ros2Error` when Cyclone cannot start (e.g. a bad
    configuration file)."""
    try:
        return DomainParticipant(domain)
    except Exception as exc:  # cyclonedds raises DDSException with a code only
        uri = os.environ.get("CYCLONEDDS_URI", "(unset)")
        raise Ros2Error(f"Cyclone DDS cannot start on domain {domain} ({exc}); check "
                        f"CYCLONEDDS_URI = {uri}") from None


def reader(dp: DomainParticipant, name: str, msg_type: type, depth: int = DEPTH) -> DataReader:
    """A best-effort reader of ROS 2 topic ``name`` (absolute, checked) of ``msg_type``."""
    return DataReader(dp, Topic(dp, ros_topic(name), msg_type), qos=qos(False, depth))


def writer(dp: DomainParticipant, name: str, msg_type: type) -> DataWriter:
    """A writer of ROS 2 topic ``name`` with ROS 2's default QoS (reliable, keep last 10)."""
    return DataWriter(dp, Topic(dp, ros_topic(name), msg_type), qos=qos(True))


def stamp_ns(header: Header) -> int:
    """The header's stamp as nanoseconds (``sec * 1e9 + nanosec``, exact); ValueError when
    ``nanosec`` is not below 1e9 (not a ROS 2 time)."""
    s = header.stamp
    if not 0 <= s.nanosec < 1_000_000_000:
        raise ValueError(f"stamp nanosec = {s.nanosec} is not in [0, 1e9)")
    return s.sec * 1_000_000_000 + s.nanosec


def time_msg(ns: int) -> Time:
    """``builtin_interfaces/Time`` of ``ns`` nanoseconds (``sec`` rounded down)."""
    sec, nsec = divmod(int(ns), 1_000_000_000)
    return Time(sec, nsec)


@dataclass(frozen=True)
class Topics:
    """The ROS 2 topics of ``mgddf serve`` (and of ``mgddf sim --ros``, the robot's side):
    ``joint_states`` in, ``commands`` out, and under ``namespace``: ``left_target``,
    ``right_target`` (PoseStamped), ``left_target_velocity``, ``right_target_velocity``
    (TwistStamped), ``status`` (DiagnosticArray)."""

    joint_states: str = "/joint_states"
    commands: str = "/velocity_controller/commands"
    namespace: str = "/mgddf"

    def __post_init__(self) -> None:
        ros_topic(self.joint_states, "--joint-states topic")
        ros_topic(self.commands, "--commands topic")
        ros_topic(self.status, "--namespace")

    def target(self, hand: int) -> str:
        return f"{self.namespace}/{HANDS[hand]}_target"

    def target_velocity(self, hand: int) -> str:
        return f"{self.namespace}/{HANDS[hand]}_target_velocity"

    @property
    def status(self) -> str:
        return f"{self.namespace}/status"


HANDS = ("left", "right")

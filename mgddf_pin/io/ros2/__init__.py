"""ROS 2 live: the controller as a node that speaks ROS 2's own middleware, with no ROS install.

ROS 2 talks DDS; Cyclone DDS, one of ROS 2's middlewares, has a Python binding on PyPI
(``cyclonedds``, a binary wheel with the C library inside). Its modules, in import order:

* :mod:`~mgddf_pin.io.ros2.messages` -- the ROS 2 messages as IDL types with ROS 2's DDS type
  names;
* :mod:`~mgddf_pin.io.ros2.dds` -- ROS 2's conventions on the wire: topic names, QoS, domain,
  stamps;
* :mod:`~mgddf_pin.loops.ros2.live` -- the controller driven by a robot's messages: one step per
  joint state, the safe stop on a stale, out-of-order, incomplete or NaN one (no DDS in it);
* :mod:`~mgddf_pin.loops.ros2.node` -- ``mgddf serve``'s loop: DDS in, :mod:`.live`, DDS out;
* :mod:`~mgddf_pin.loops.ros2.sim_bridge` -- ``mgddf sim --ros``: the MuJoCo robot of
  :mod:`mgddf_pin.loops.sim` publishing its joint states and taking its commands over DDS;
* :mod:`~mgddf_pin.commands.serve` -- the command line (``mgddf serve``, ``mgddf sim --ros``'s
  options); it imports ``cyclonedds`` only when a command runs.

Needs the ``[ros2]`` extra: ``pip install 'mgddf_pin[ros2]'``.
"""

from __future__ import annotations

from ...exceptions import MGDDFError


class Ros2Error(MGDDFError):
    """The ROS 2 node cannot run as asked (the extra missing, a bad topic name or domain id, no
    peer answering)."""


def require_cyclonedds() -> None:
    """Import ``cyclonedds``; :class:`Ros2Error` naming the extra when it is missing."""
    try:
        import cyclonedds  # noqa: F401
    except ImportError as exc:
        raise Ros2Error("the ROS 2 node needs Cyclone DDS's Python binding, which is not "
                        "installed; install the extra: pip install 'mgddf_pin[ros2]'") from exc

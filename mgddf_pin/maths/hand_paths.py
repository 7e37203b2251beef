"""Desired hand paths ``p_d(t)``, ``pd_dot(t)`` for both hands.

A path is piecewise quintic through waypoints with zero velocity and acceleration at each
waypoint (minimum-jerk segments), so velocity is continuous everywhere. The ball-catch task of
the paper (section V.C) is such a path: both hands carry the ball up, left, down and back to the
start, each leg a quarter of the duration, relative to the hands' start positions.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..exceptions import TaskError


@dataclass(frozen=True)
class HandPath:
    """Piecewise-quintic path of both hands through waypoints.

    times: (K,) strictly increasing waypoint times [s], ``times[0] = 0``.
    points: (K, 2, 3) hand positions [m] at the waypoints; ``points[:, 0]`` left hand,
        ``points[:, 1]`` right hand, world frame.
    """

    times: np.ndarray
    points: np.ndarray

    def __post_init__(self) -> None:
        times = np.asarray(self.times, float)
        points = np.asarray(self.points, float)
        if times.ndim != 1 or times.size < 2:
            raise TaskError(f"a hand path needs at least two waypoint times, got {times.size}")
        if points.shape != (times.size, 2, 3):
            raise TaskError(f"waypoints have shape {points.shape}; expected ({times.size}, 2, 3)"
                            f" (time, hand, xyz)")
        if not np.isfinite(times).all() or not np.isfinite(points).all():
            raise TaskError("waypoint times and positions must be finite numbers (found NaN/inf)")
        if times[0] != 0:
            raise TaskError(f"the first waypoint time is {times[0]} s; it must be 0")
        back = np.flatnonzero(np.diff(times) <= 0)
        if back.size:
            i = int(back[0])
            raise TaskError(f"waypoint time {times[i + 1]} s (waypoint {i + 1}) does not come "
                            f"after {times[i]} s; waypoint times must increase")
        object.__setattr__(self, "times", times)
        object.__setattr__(self, "points", points)

    @property
    def duration(self) -> float:
        return float(self.times[-1])

    def sample(self, t: np.ndarray | float) -> tuple[np.ndarray, np.ndarray]:
        """Desired positions and velocities at times ``t``: shapes (..., 2, 3) [m], [m/s].

        Times past the end hold the last waypoint.
        """
        t = np.asarray(t, float)
        tc = np.clip(t, 0.0, self.duration)
        seg = np.clip(np.searchsorted(self.times, tc, side="right") - 1, 0, self.times.size - 2)
        t0, t1 = self.times[seg], self.times[seg + 1]
        T = t1 - t0
        s = (tc - t0) / T
        h = s * s * s * (10 - 15 * s + 6 * s * s)            # minimum-jerk blend, h(0)=0, h(1)=1
        dh = 30 * s * s * (1 - s) * (1 - s) / T               # its time derivative [1/s]
        dh = np.where(t > self.duration, 0.0, dh)
        p0, p1 = self.points[seg], self.points[seg + 1]
        p = p0 + (p1 - p0) * h[..., None, None]
        v = (p1 - p0) * dh[..., None, None]
        return p, v


def ball_catch(start: np.ndarray, amplitude: float = 0.06, duration: float = 18.0) -> HandPath:
    """The paper's ball-catch path: up, left, down, back, each leg ``duration / 4``.

    start: (2, 3) hand start positions [m]; amplitude: length of each leg [m] (world +z is up,
    +y is the robot's left); duration [s].
    """
    start = np.asarray(start, float)
    if start.shape != (2, 3) or not np.isfinite(start).all():
        raise TaskError(f"start hand positions must be a finite (2, 3) array, got {start.shape}")
    if not np.isfinite(amplitude) or amplitude < 0:
        raise TaskError(f"amplitude = {amplitude} m must be a finite number >= 0")
    if not np.isfinite(duration) or duration <= 0:
        raise TaskError(f"duration = {duration} s must be a finite time > 0")
    up, left = np.array([0, 0, amplitude]), np.array([0, amplitude, 0])
    offsets = np.array([np.zeros(3), up, up + left, left, np.zeros(3)])
    times = np.linspace(0.0, duration, 5)
    return HandPath(times, start[None, :, :] + offsets[:, None, :])

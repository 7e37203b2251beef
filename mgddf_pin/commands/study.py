"""One run of the GDDF / MGDDF comparison: its parameters and what it sends back.

Below the commands: ``mgddf compare`` (:mod:`mgddf_pin.commands.compare`) runs these in worker
processes and :mod:`mgddf_pin.commands.figures` plots their results; neither imports the other's
module for it.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from typing import Any

import numpy as np

from ..io.record import excess, summary
from ..loops.planner import run_embedded
from ..step.config import PlannerConfig

FIGURE_SAMPLES = 2000  # arrays shipped back for the figures are down-sampled to about this


@dataclass(frozen=True)
class RunSpec:
    """One run of the study: plain, picklable parameters only.

    config: planner configuration whose ``bounds`` already carry method, rho and N.
    duration: task time T_d [s] (None: the paper's 18 s). amplitude: ball-path leg [m].
    """

    config: PlannerConfig
    duration: float | None = None
    amplitude: float | None = None


@dataclass
class RunResult:
    """What a worker sends back: the summary row and down-sampled arrays for the figures."""

    rho: float
    N: float
    method: str
    summary: dict
    data: dict[str, Any]
    seconds: float
    start_outside_band: list[str]

    @property
    def row(self) -> dict:
        """``rho``, ``N``, ``method`` followed by the keys of ``mgddf run --json``."""
        return {"rho": self.rho, "N": self.N, "method": self.method, **self.summary}


def run_one(spec: RunSpec) -> RunResult:
    """Plan one run (in a worker process) and return its :class:`RunResult`."""

    t0 = time.perf_counter()
    _robot, traj = run_embedded(spec.config, spec.duration, spec.amplitude)
    seconds = time.perf_counter() - t0
    s = summary(traj)
    stride = max(1, traj.t.size // FIGURE_SAMPLES)
    idx = np.arange(0, traj.t.size, stride)
    if idx[-1] != traj.t.size - 1:
        idx = np.append(idx, traj.t.size - 1)  # the final sample, always
    data: dict[str, Any] = {
        name: np.ascontiguousarray(getattr(traj, name)[idx])
        for name in ("t", "q", "limit_lower", "limit_upper", "band_lower", "band_upper",
                     "p_des", "p_act")
    }
    # and the worst band excess of every joint at full resolution
    exc = excess(traj.q, traj.band_lower, traj.band_upper)
    worst = exc.argmax(axis=0)
    data["worst_t"] = traj.t[worst]
    data["worst_q"] = traj.q[worst, np.arange(traj.q.shape[1])]
    data["worst_excess_deg"] = np.degrees(exc.max(axis=0))
    data.update(q_min=traj.q_min, q_max=traj.q_max, joint_names=list(traj.joint_names))
    outside = [n for n, e in zip(traj.joint_names, exc[0], strict=True) if e > 0]
    b = spec.config.bounds
    return RunResult(b.rho, b.N, b.method, s, data, seconds, outside)

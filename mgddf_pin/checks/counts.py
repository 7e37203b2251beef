"""Counts derived from user numbers, each checked against a stated limit before it is used.

A number a user gives (a duration, a rate, a timestep, a range's ``num``, a worker count)
turns into a count of steps, substeps, frames, sweep runs or processes, and the count decides
the time and memory a command takes. Every such count goes through :func:`check_count` with its
limit below, before any list or array of that size is built or any loop starts:

======================  =============================  ==========================================
limit                   value                          why
======================  =============================  ==========================================
``MAX_STEPS``           1e8 control steps              about an hour of planning at 30 us a step;
                                                       the step-time record is 0.8 GB
``MAX_SUBSTEPS``        1000 physics steps per period  MuJoCo's step is ~5-20 us: <= 20 ms of
                                                       physics per control period
``MAX_PHYSICS_STEPS``   1e8 physics steps in a run     about half an hour of MuJoCo
``MAX_FRAMES``          20 000 animation frames        a page of ~200 MB; 13 min at 25 frames/s
``MAX_RUNS``            1e5 sweep runs                 their plans (~100 MB) are built at once;
                                                       ~80 CPU-hours at 3 s a run
``MAX_AXIS_VALUES``     1e5 values on one sweep axis   a range is built as an array
``MAX_WORKERS``         4 x the CPU count (>= 8)       more processes than cores only add memory
``MAX_RECORD_BYTES``    4 GiB (and half the memory     a record read by ``replay`` / ``export``
                        available)
``MAX_ROUNDS``          1000 bench rounds              every round runs every row of the bench
======================  =============================  ==========================================

A count over its limit (or NaN) is a :class:`~mgddf_pin.exceptions.ParameterError` naming the
count, the numbers it came from, the limit and the fix.
"""

from __future__ import annotations

import os

from ..exceptions import ParameterError

MAX_STEPS = 1e8
MAX_SUBSTEPS = 1000
MAX_PHYSICS_STEPS = 1e8
MAX_FRAMES = 20_000
MAX_RUNS = 100_000
MAX_AXIS_VALUES = 100_000
MAX_RECORD_BYTES = 4 << 30
MAX_ROUNDS = 1000  # mgddf bench --rounds: each round runs every row once


def max_workers() -> int:
    """The most worker processes a command starts: 4 per CPU, at least 8."""
    return max(8, 4 * (os.cpu_count() or 1))


def check_count(what: str, value: float, limit: float, fix: str,
                error: type[Exception] = ParameterError) -> int:
    """Return ``value`` as an int when it is a finite number <= ``limit``; else raise ``error``
    with ``what`` (the count and where it comes from), the limit and ``fix``."""
    if not value <= limit:  # NaN fails too
        raise error(f"{what} would be {value:.3g}, more than the limit of {limit:.3g}; {fix}")
    return int(value)


def available_memory() -> int:
    """Bytes of memory available to a new allocation (``MemAvailable``), or 8 GiB if unknown."""
    try:
        with open("/proc/meminfo") as f:
            for line in f:
                if line.startswith("MemAvailable:"):
                    return int(line.split()[1]) * 1024
    except OSError:
        pass
    try:
        return int(os.sysconf("SC_AVPHYS_PAGES") * os.sysconf("SC_PAGE_SIZE"))
    except (ValueError, OSError, AttributeError):
        return 8 << 30

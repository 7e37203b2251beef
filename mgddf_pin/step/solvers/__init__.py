"""QP solvers for the planner's step problem, selectable by name.

``proxsuite`` (default) wraps ProxQP; ``daqp`` the dual active-set solver DAQP; ``lvi`` and
``rnn`` are the paper's own reference solvers (section IV.C). Each module exposes one solver
class with the :class:`.Solver` protocol.
"""

from __future__ import annotations

import importlib

from ...exceptions import SolverError
from .base import Solver, SolverResult, StepProblem

# name -> (module, class)
_REGISTRY: dict[str, tuple[str, str]] = {
    "proxsuite": ("proxsuite_", "ProxSuiteSolver"),
    "daqp": ("daqp_", "DAQPSolver"),
    "lvi": ("lvi", "LVISolver"),
    "rnn": ("rnn", "RNNSolver"),
}


def available_solvers() -> list[str]:
    """Names of the solvers whose module imports on this installation."""
    names = []
    for name, (mod, _cls) in _REGISTRY.items():
        try:
            importlib.import_module(f"{__name__}.{mod}")
        except ImportError:
            continue
        names.append(name)
    return names


def make_solver(name: str, **options) -> Solver:
    """Build the solver called ``name`` (see :func:`available_solvers`)."""
    if name not in _REGISTRY:
        raise SolverError(
            f"unknown solver {name!r}; available solvers: {', '.join(available_solvers())}")
    mod, cls = _REGISTRY[name]
    try:
        module = importlib.import_module(f"{__name__}.{mod}")
    except ImportError as exc:
        raise SolverError(
            f"solver {name!r} cannot be imported ({exc}); available solvers: "
            f"{', '.join(available_solvers())}") from exc
    try:
        return getattr(module, cls)(**options)
    except TypeError as exc:
        raise SolverError(f"bad options {sorted(options)} for solver {name!r} ({exc})") from exc


__all__ = ["Solver", "SolverResult", "StepProblem", "available_solvers", "make_solver"]

"""Redundancy-resolution schemes: the ``(M, c)`` of the step objective ``1/2 qd^T M qd + c^T qd``.

Section III of the paper. (The paper writes the linear term as ``c^T Theta``; it is linear in
the decision variable, ``c^T Theta-dot``.)

* MVN, minimum velocity norm: ``M = I``, ``c = 0``.
* RMP, repetitive motion planning: ``M = I``, ``c = lambda (q - q0)`` with ``lambda >= 0`` [1/s]
  pulling the joints back to the start posture ``q0`` [rad].
* MKE, minimum kinetic energy: ``M`` = the arms' joint-space inertia matrix (CRBA, [kg m^2]),
  ``c = 0``; ``1/2 qd^T M qd`` is then the arms' kinetic energy [J].
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Protocol

import numpy as np

from ..exceptions import ParameterError
from ..maths.kernels import rmp_linear

if TYPE_CHECKING:
    from ..model.robot import DualArm

SCHEMES = ("mvn", "rmp", "mke")


class Scheme(Protocol):
    """The cost term of the step: writes ``(M, c)`` into the QP's preallocated ``H``, ``g``."""

    name: str

    def write(self, q: np.ndarray, H: np.ndarray, g: np.ndarray, first: bool = False
              ) -> tuple[bool, bool]:
        """Write ``M(q)`` into ``H`` (n, n) and ``c(q)`` into ``g`` (n,) where they change
        (everything when ``first``); return ``(H changed, g changed)``."""
        ...


class MVN:
    """Minimum velocity norm: ``M = I``, ``c = 0`` (constant, written once)."""

    name = "mvn"
    diagonal = True
    constant = True  # M and c never change: the controller writes them once

    def __init__(self, n: int) -> None:
        self.n = n

    def write(self, q: np.ndarray, H: np.ndarray, g: np.ndarray, first: bool = False
              ) -> tuple[bool, bool]:
        if first:
            H[...] = np.eye(self.n)
            g[...] = 0.0
        return first, first


class RMP:
    """Repetitive motion planning: ``M = I``, ``c = lam (q - q0)``, ``lam >= 0`` [1/s]."""

    name = "rmp"
    diagonal = True

    def __init__(self, q0: np.ndarray, lam: float = 1.0) -> None:
        if not np.isfinite(lam) or lam < 0:
            raise ParameterError(f"RMP lambda = {lam} must be a finite number >= 0 (1/s)")
        self.q0 = np.array(q0, float)
        self.lam = float(lam)

    def write(self, q: np.ndarray, H: np.ndarray, g: np.ndarray, first: bool = False
              ) -> tuple[bool, bool]:
        if first:
            H[...] = np.eye(self.q0.size)
        rmp_linear(q, self.q0, self.lam, g)
        return first, True


class MKE:
    """Minimum kinetic energy: ``M`` = the arm joints' CRBA inertia matrix, ``c = 0``."""

    name = "mke"
    diagonal = False

    def __init__(self, robot: DualArm) -> None:
        self.robot = robot
        self._H: np.ndarray | None = None
        self._inertia = None

    def write(self, q: np.ndarray, H: np.ndarray, g: np.ndarray, first: bool = False
              ) -> tuple[bool, bool]:
        if self._H is not H:
            self._H, self._inertia = H, self.robot.inertia_into(H)
        self._inertia(q)
        if first:
            g[...] = 0.0
        return True, first


def objective(scheme: Scheme, q: np.ndarray, n: int) -> tuple[np.ndarray, np.ndarray]:
    """``(M, c)`` of ``scheme`` at ``q`` as new arrays (for inspection and tests)."""
    H, g = np.zeros((n, n)), np.zeros(n)
    scheme.write(q, H, g, first=True)
    return H, g


def make_scheme(name: str, robot: DualArm, q0: np.ndarray, rmp_lambda: float = 1.0) -> Scheme:
    """Build the scheme called ``name`` (``mvn``, ``rmp`` or ``mke``) for ``robot``."""
    if name == "mvn":
        return MVN(robot.n)
    if name == "rmp":
        return RMP(q0, rmp_lambda)
    if name == "mke":
        return MKE(robot)
    raise ParameterError(f"unknown scheme {name!r}; choose one of: {', '.join(SCHEMES)}")

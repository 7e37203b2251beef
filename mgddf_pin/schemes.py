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

from .exceptions import ParameterError

if TYPE_CHECKING:
    from .robot import DualArm

SCHEMES = ("mvn", "rmp", "mke")


class Scheme(Protocol):
    name: str

    def objective(self, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``(M, c)`` at posture ``q``. A scheme whose M is constant returns the same array."""
        ...


class MVN:
    """Minimum velocity norm: ``M = I``, ``c = 0`` (constant arrays, returned every step)."""

    name = "mvn"

    def __init__(self, n: int) -> None:
        self._M = np.eye(n)
        self._c = np.zeros(n)

    def objective(self, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        return self._M, self._c


class RMP:
    """Repetitive motion planning: ``M = I``, ``c = lam (q - q0)``, ``lam >= 0`` [1/s]."""

    name = "rmp"

    def __init__(self, q0: np.ndarray, lam: float = 1.0) -> None:
        if not np.isfinite(lam) or lam < 0:
            raise ParameterError(f"RMP lambda = {lam} must be a finite number >= 0 (1/s)")
        self.q0 = np.array(q0, float)
        self.lam = float(lam)
        self._M = np.eye(self.q0.size)
        self._c = np.zeros(self.q0.size)

    def objective(self, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        np.subtract(q, self.q0, out=self._c)
        self._c *= self.lam
        return self._M, self._c


class MKE:
    """Minimum kinetic energy: ``M`` = the arm joints' CRBA inertia matrix, ``c = 0``.

    A fresh ``M`` array is returned each step (the solvers re-send the Hessian when the array
    object changes).
    """

    name = "mke"

    def __init__(self, robot: DualArm) -> None:
        self.robot = robot
        self._c = np.zeros(robot.n)

    def objective(self, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        return self.robot.inertia(q), self._c


def make_scheme(name: str, robot: DualArm, q0: np.ndarray, rmp_lambda: float = 1.0) -> Scheme:
    """Build the scheme called ``name`` (``mvn``, ``rmp`` or ``mke``) for ``robot``."""
    if name == "mvn":
        return MVN(robot.n)
    if name == "rmp":
        return RMP(q0, rmp_lambda)
    if name == "mke":
        return MKE(robot)
    raise ParameterError(f"unknown scheme {name!r}; choose one of: {', '.join(SCHEMES)}")

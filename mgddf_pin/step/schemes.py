"""Redundancy-resolution schemes: the ``(M, c)`` of the step objective ``1/2 qd^T M qd + c^T qd``.

Section III of the paper. (The paper writes the linear term as ``c^T Theta``; it is linear in
the decision variable, ``c^T Theta-dot``.)

* MVN, minimum velocity norm: ``M = I``, ``c = 0``.
* RMP, repetitive motion planning: ``M = I``, ``c = lambda (q - q0)`` with ``lambda >= 0`` [1/s]
  pulling the joints back to the start posture ``q0`` [rad].
* MKE, minimum kinetic energy: ``M`` = the arms' joint-space inertia matrix (CRBA, [kg m^2]),
  ``c = 0``; ``1/2 qd^T M qd`` is then the arms' kinetic energy [J]. With the torso controlled
  (``DualArm(torso=...)``) the inertia is over the torso joints too (CRBA of the reduced model:
  a torso joint carries both arms), so MKE weighs a torso motion by the mass it moves.

The torso weight ``w_t >= 0`` (``PlannerConfig.torso_weight``, ``--torso-weight``) adds
``w_t/2 |qd_torso|^2`` to every scheme's cost: ``M + w_t P_t`` with ``P_t`` the diagonal 0/1
selector of the torso joints, so the arms do more of the work as ``w_t`` grows (0: none).
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Protocol

import numpy as np

from ..exceptions import ParameterError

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

    def __init__(self, n: int, extra: np.ndarray | None = None) -> None:
        self.n = n
        self.extra = _extra(extra, n)

    def write(self, q: np.ndarray, H: np.ndarray, g: np.ndarray, first: bool = False
              ) -> tuple[bool, bool]:
        if first:
            H[...] = np.diag(1.0 + self.extra)
            g[...] = 0.0
        return first, first


class RMP:
    """Repetitive motion planning: ``M = I``, ``c = lam (q - q0)``, ``lam >= 0`` [1/s]."""

    name = "rmp"
    diagonal = True

    def __init__(self, q0: np.ndarray, lam: float = 1.0, extra: np.ndarray | None = None
                 ) -> None:
        if not np.isfinite(lam) or lam < 0:
            raise ParameterError(f"RMP lambda = {lam} must be a finite number >= 0 (1/s)")
        self.q0 = np.array(q0, float)
        self.lam = float(lam)
        self.extra = _extra(extra, self.q0.size)
        # the compiled kernel, loaded here rather than with the module: the scheme names
        # (SCHEMES) are read by the configuration's checks before numba need be loaded
        from ..maths.kernels import rmp_linear

        self._linear = rmp_linear

    def write(self, q: np.ndarray, H: np.ndarray, g: np.ndarray, first: bool = False
              ) -> tuple[bool, bool]:
        if first:
            H[...] = np.diag(1.0 + self.extra)
        self._linear(q, self.q0, self.lam, g)
        return first, True


class MKE:
    """Minimum kinetic energy: ``M`` = the arm joints' CRBA inertia matrix, ``c = 0``."""

    name = "mke"
    diagonal = False

    def __init__(self, robot: DualArm, extra: np.ndarray | None = None) -> None:
        self.robot = robot
        self.extra = _extra(extra, robot.n)
        self._weighted = bool(self.extra.any())
        self._H: np.ndarray | None = None
        self._inertia = None
        self._diag = None

    def write(self, q: np.ndarray, H: np.ndarray, g: np.ndarray, first: bool = False
              ) -> tuple[bool, bool]:
        if self._H is not H:
            self._H, self._inertia = H, self.robot.inertia_into(H)
            self._diag = np.einsum("ii->i", H)  # a view of H's diagonal
        self._inertia(q)
        if self._weighted:
            self._diag += self.extra
        if first:
            g[...] = 0.0
        return True, first


def objective(scheme: Scheme, q: np.ndarray, n: int) -> tuple[np.ndarray, np.ndarray]:
    """``(M, c)`` of ``scheme`` at ``q`` as new arrays (for inspection and tests)."""
    H, g = np.zeros((n, n)), np.zeros(n)
    scheme.write(q, H, g, first=True)
    return H, g


def _extra(extra: np.ndarray | None, n: int) -> np.ndarray:
    """The (n,) diagonal added to ``M`` (the torso weight's ``w_t P_t``; zeros if None)."""
    return np.zeros(n) if extra is None else np.array(extra, float).reshape(n)


def torso_diagonal(robot: DualArm, torso_weight: float = 0.0) -> np.ndarray:
    """``w_t P_t``'s diagonal (n,): ``torso_weight`` on the torso joints, 0 on the arms'."""
    out = np.zeros(robot.n)
    out[robot.torso_idx] = float(torso_weight)
    return out


def make_scheme(name: str, robot: DualArm, q0: np.ndarray, rmp_lambda: float = 1.0,
                torso_weight: float = 0.0) -> Scheme:
    """Build the scheme called ``name`` (``mvn``, ``rmp`` or ``mke``) for ``robot``, with the
    torso weight ``torso_weight`` (module doc) on its torso joints."""
    extra = torso_diagonal(robot, torso_weight)
    if name == "mvn":
        return MVN(robot.n, extra)
    if name == "rmp":
        return RMP(q0, rmp_lambda, extra)
    if name == "mke":
        return MKE(robot, extra)
    raise ParameterError(f"unknown scheme {name!r}; choose one of: {', '.join(SCHEMES)}")

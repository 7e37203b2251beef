"""The moving-limit box of GDDF / MGDDF / MGDDF-safe, evaluated at the step's time.

For the step at time ``t`` [s] and measured posture ``q`` [rad] (paper eqs. (18), (29)-(31),
(34))::

    L(t)  = P @ phi(t)                     the band before its margin (bounds.band_coefficients)
    L(t) <- margin and hold (mgddf only)   bounds.apply_margin
    box   = nu (L(t) - q)                  rows: lower, upper [rad/s]

and the controller projects the box onto the velocity limits, which is eq. (34)
(``bounds.velocity_bounds``). ``phi(t) = [sigma(t), sigma(t + dt) - sigma(t), 1 - sigma(t), 1]``
is four scalars computed with ``math.tanh``.

**Speed without a second formula.** GDDF's and MGDDF-safe's limits are affine in ``phi``. MGDDF's
margin and hold (:func:`~mgddf_pin.maths.bounds.apply_margin`, ``L = clip(b + s |b|, hold)`` with
``b = Theta + Delta sigma``) are piecewise affine in ``sigma``: on a stretch where the sign of
``b`` and the hold's state do not change, ``L = (1 + s sgn b)(Theta + Delta sigma)`` or the goal.
Since ``t`` never goes backwards, ``sigma`` never decreases, and each bound has at most two
breakpoints (``b = 0``; the margined bound reaching its goal). ``GestureLimit._segment``
evaluates :func:`~mgddf_pin.maths.bounds.apply_margin` itself at the current ``sigma`` to find the
stretch, and stores its affine coefficients and the next breakpoint; until ``sigma`` reaches it
the step is one matrix-vector product ``[nu P | -nu I] @ [phi | q]``. ``tests/test_controller.py``
checks the two agree to 1e-12 rad at every step of a run.

Unbounded (continuous) joints: their infinite limits are replaced by +-``BIG`` (1e300 rad)
inside this object, so the arithmetic never meets ``inf - inf``; ``nu (L - q)`` is then far
outside the velocity limits and the projection gives the plain velocity box.
"""

from __future__ import annotations

import math

import numpy as np

from ...maths.bounds import (
    BoundParams,
    apply_margin,
    band_coefficients,
    margin_terms,
    sigmoid_basis,
)
from ...maths.kernels import affine_into, moving_box_into, sigmoid_phi

BIG = 1e300  # [rad] finite stand-in for an unbounded limit


class GestureLimit:
    """Box limit ``nu (L(t) - q)`` for the moving limits ``L(t)`` of ``params.method``.

    lower, upper: URDF limits (n,) [rad]; goal_lower, goal_upper: goal band (n,) [rad];
    params: the bound parameters; duration: task time T_d [s] (tau = T_d / N); dt: control
    period [s] (MGDDF-safe's lag term).
    """

    name = "gesture"
    stateless = True  # L(t) depends on t only; no commit needed

    def __init__(self, lower: np.ndarray, upper: np.ndarray, goal_lower: np.ndarray,
                 goal_upper: np.ndarray, params: BoundParams, duration: float, dt: float
                 ) -> None:
        n = np.asarray(lower).shape[0]
        self.n = n
        self.params, self.dt = params, float(dt)
        self.tau, self.rho, self.nu = params.tau(duration), float(params.rho), float(params.nu)
        P = band_coefficients(params.method, lower, upper, goal_lower, goal_upper,
                              params.kappa, params.nu, dt)
        self._infinite = ~np.isfinite(P[..., 3])  # (2, n)
        P[..., 3] = np.clip(P[..., 3], -BIG, BIG)
        self._P = P.reshape(2 * n, 4).copy()      # the band before the margin
        self._margin = params.method == "mgddf"
        self._safe = params.method == "mgddf-safe"
        shrink, hold_lo, hold_hi = margin_terms(goal_lower, goal_upper, params.kappa)
        self._shrink = shrink.reshape(2 * n)
        self._hold_lo = np.clip(hold_lo, -BIG, BIG).reshape(2 * n)
        self._hold_hi = np.clip(hold_hi, -BIG, BIG).reshape(2 * n)
        # [phi | q] and its coefficients [nu P_segment | -nu I] for both rows
        self._x = np.zeros(4 + n)
        self._x[3] = 1.0
        self._phi, self._q = self._x[:4], self._x[4:]
        self._out: np.ndarray | None = None  # the last box buffer and its flat view
        self._out_flat = self._x
        self._G = np.zeros((2 * n, 4 + n))
        self._G[:n, 4:] = self._G[n:, 4:] = -self.nu * np.eye(n)
        self._Gl = np.zeros((2 * n, 4))           # [P_segment] alone (limits_now, limits_into)
        self._next = -math.inf                    # sigma where the segment must be recomputed
        self._box = np.empty(2 * n)

    # ------------------------------------------------------------------ time functions
    def _basis(self, t: float) -> float:
        """Write ``phi(t)`` into the buffer; return ``sigma(t)``
        (:func:`~mgddf_pin.maths.kernels.sigmoid_phi`)."""
        return sigmoid_phi(t, self.tau, 2.0 * self.rho, self.dt, self._safe, self._phi)

    def _segment(self, s: float) -> None:
        """Affine coefficients of ``L(sigma)`` on the stretch containing ``s``, and its end."""
        P = self._P
        if not self._margin:
            seg, nxt = P, math.inf
        else:
            theta, delta = P[:, 3], P[:, 0]
            shrink, n = self._shrink, self.n
            b = theta + delta * s
            m = b + shrink * np.abs(b)
            L = b.reshape(2, n).copy()  # the definition, at s
            apply_margin(L, shrink.reshape(2, n), self._hold_lo.reshape(2, n),
                         self._hold_hi.reshape(2, n), np.empty_like(L))
            L = L.reshape(-1)
            goal = np.where(shrink > 0, self._hold_hi, self._hold_lo)  # g- on row 0, g+ on 1
            held = (L != m) | (m == goal)  # once held, held for good (m is monotone in s)
            sgn = np.where(b != 0, np.sign(b), np.sign(delta))  # the sign just after s
            factor = 1.0 + shrink * sgn
            seg = np.zeros_like(P)
            seg[:, 0] = np.where(held, 0.0, factor * delta)
            seg[:, 3] = np.where(held, L, factor * theta)
            # the next breakpoint above s: b changing sign, or the margined bound its goal
            with np.errstate(divide="ignore", invalid="ignore"):
                s_sign = np.where(delta != 0, -theta / delta, np.inf)
                s_goal = np.where(seg[:, 0] != 0, (goal - seg[:, 3]) / seg[:, 0], np.inf)
            cand = np.concatenate([s_sign[~held], s_goal[~held]])
            cand = cand[cand > s]
            nxt = float(cand.min()) if cand.size else math.inf
        self._Gl[...] = seg
        np.multiply(seg, self.nu, out=self._G[:, :4])
        self._next = nxt

    # ------------------------------------------------------------------ the limit
    def reset(self, q0: np.ndarray, qd0: np.ndarray) -> None:
        self._next = -math.inf  # recompute the segment at the first step

    def box(self, t: float, q: np.ndarray, out: np.ndarray) -> None:
        s = self._basis(t)
        if s >= self._next:
            self._segment(s)
        self._q[...] = q
        if out is not self._out:  # the flat view of the caller's buffer, made once
            self._out, self._out_flat = out, out.reshape(-1)
            if not out.flags.c_contiguous:
                raise ValueError("GestureLimit.box: out must be C-contiguous (2, n)")
        moving_box_into(self._G, self._x, self._out_flat)  # (its structure: kernels)

    def limits_into(self, t: float, out: np.ndarray) -> np.ndarray:
        """``L(t)`` (2, n) [rad] into ``out`` the way ``box`` evaluates it (its segment),
        for a limit that needs the moving limits themselves (the acceleration limit)."""
        s = self._basis(t)
        if s >= self._next:
            self._segment(s)
        affine_into(self._Gl, self._phi, out.reshape(-1))
        return out

    def commit(self, qd: np.ndarray) -> None:
        pass

    def limits_at(self, t: float, out: np.ndarray | None = None) -> np.ndarray:
        """``L(t)`` (2, n) [rad] (row 0 lower, row 1 upper), unbounded limits as +-BIG.

        Evaluated from the definition (:meth:`limits_over` at the one time ``t``), for any
        ``t``; into ``out`` (2, n) when given.
        """
        L = self.limits_over(np.array([float(t)]))[0]
        if out is None:
            return L
        out[...] = L
        return out

    def limits_over(self, t: np.ndarray) -> np.ndarray:
        """``L(t_i)`` (S, 2, n) [rad] at the times ``t`` (S,) [s], from the definition:
        ``P @ phi(t_i)`` (:func:`~mgddf_pin.maths.bounds.sigmoid_basis`), then MGDDF's margin and
        hold (:func:`~mgddf_pin.maths.bounds.apply_margin`). What ``box`` steers towards at
        ``t_i`` (its piecewise-affine segment) to round-off (``tests/test_controller.py``)."""
        phi = sigmoid_basis(np.asarray(t, float), self.tau, self.rho, self.dt)  # (S, 4)
        if not self._safe:  # the columns only MGDDF-safe's coefficients use (box: zeros)
            phi[:, 1:3] = 0.0
        L = (phi @ self._P.T).reshape(-1, 2, self.n)
        if self._margin:
            apply_margin(L, self._shrink.reshape(2, self.n), self._hold_lo.reshape(2, self.n),
                         self._hold_hi.reshape(2, self.n), np.empty_like(L))
        return L

    def limits_now(self, out: np.ndarray) -> np.ndarray:
        """``L`` (2, n) [rad] the last ``box`` steered towards (its segment at its time)."""
        affine_into(self._Gl, self._phi, out.reshape(-1))
        return out

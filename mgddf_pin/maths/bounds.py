"""Gesture bounds: GDDF (eq. 18), MGDDF margins (MGDDF-1/2/3 + the hold of section V.A) and
the joint-velocity bounds the QP receives (eqs. 29-31, 34).

Pure numpy, vectorised over joints (last axis) and, where it says so, over time (first axis).
Angles are in rad (metres for prismatic joints), velocities in rad/s, times in s.

Notation (paper -> code):

* ``Theta-``, ``Theta+``  URDF position limits                      -> ``lower``, ``upper``
* ``Theta_g-``, ``Theta_g+``  goal ("gesture") band  -> ``goal_lower``, ``goal_upper``
* ``Theta_set(t)``, eq. (18)::

      Theta_set(t) = Theta + (Theta_g - Theta) / (1 + exp(-(t - tau) / rho)),   tau = T_d / N

  -> :func:`gesture_band`.  Its lower/upper pair is the *GDDF band*; it is the reference of
  the band-excess metric for every method.
* ``L-(t)``, ``L+(t)``: the moving limits the velocity bounds steer towards.
  GDDF: ``L = Theta_set``.  MGDDF: the margined band of :func:`margined_band`.
  MGDDF-safe: the band of :func:`safe_band`, whose margin is safe by construction.
* velocity bounds, eq. (34) with (29)-(31)::

      zeta-(t) = max(qd_min, nu (L-(t) - q)),   zeta+(t) = min(qd_max, nu (L+(t) - q))

  -> :func:`velocity_bounds`, which also orders them (see there).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ..exceptions import GestureError, ParameterError

# numpy's clip ufunc, ``min(max(x, lo), hi)`` into ``out`` (4th positional), without np.clip's
# Python wrapper (~1 us a call on the step's small arrays); for ``lo <= hi`` it is the
# projection of x onto ``[lo, hi]``
clip = getattr(getattr(getattr(np, "_core", None) or np.core, "umath", None), "clip", None)
if clip is None:  # pragma: no cover - older numpy
    def clip(x, lo, hi, out):
        np.maximum(x, lo, out=out)
        return np.minimum(out, hi, out=out)

METHODS = ("gddf", "mgddf", "mgddf-safe")


@dataclass(frozen=True)
class BoundParams:
    """Parameters of the gesture bounds.

    method: ``"gddf"`` (no margin), ``"mgddf"`` (the paper's sign-based margins) or
        ``"mgddf-safe"`` (the speed-based margin of :func:`safe_margin`, safe by construction).
    rho: sigmoid time constant [s], > 0 (paper: varrho).
    N: >= 1; the sigmoid's midpoint is ``tau = T_d / N`` [s].
    kappa: margin coefficient in (0, 1); the margin is ``(1 - kappa) |bound|`` (mgddf); for
        mgddf-safe ``(1 - kappa)`` is the cushion's share of the distance left to the goal.
    nu: gain of the position-to-velocity bound [1/s], > 0, with ``nu * dt <= 1``.
    """

    method: str = "mgddf"
    rho: float = 2.0
    N: float = 1.0
    kappa: float = 0.85
    nu: float = 2.0

    def validate(self, dt: float | None = None, duration: float | None = None) -> None:
        """Raise :class:`.ParameterError` naming the first bad parameter and its valid range."""
        if self.method not in METHODS:
            raise ParameterError(
                f"unknown method {self.method!r}; choose one of: {', '.join(METHODS)}")
        checks = [
            ("rho", self.rho, lambda v: v > 0, "rho must be > 0 s (the sigmoid's time constant)"),
            ("N", self.N, lambda v: v >= 1, "N must be >= 1 (tau = T_d / N)"),
            ("kappa", self.kappa, lambda v: 0 < v < 1,
             "kappa must lie in the open interval (0, 1)"),
            ("nu", self.nu, lambda v: v > 0, "nu must be > 0 1/s"),
        ]
        for name, value, ok, hint in checks:
            if not is_finite_number(value):
                raise ParameterError(f"{name} = {value!r} is not a finite number; {hint}")
            if not ok(float(value)):
                raise ParameterError(f"{name} = {value} is out of range: {hint}")
        if dt is not None:
            if not is_finite_number(dt) or dt <= 0:
                raise ParameterError(f"dt = {dt} must be a finite time step > 0 s (e.g. 0.001)")
            s0 = _step_overshoot(self.nu, dt)
            if s0:
                raise ParameterError(s0)
        if duration is not None and (not is_finite_number(duration) or duration <= 0):
            raise ParameterError(f"duration = {duration} must be a finite time > 0 s")
        if self.method == "mgddf-safe":
            s2 = _safe_disorder(self)
            if s2:
                raise ParameterError(s2)

    def tau(self, duration: float) -> float:
        """Midpoint of the sigmoid, ``tau = T_d / N`` [s]."""
        return duration / self.N


def is_finite_number(x: object) -> bool:
    """True for a real number that is not NaN or infinite (strings, bools, None are not)."""
    if isinstance(x, str | bytes | bool) or x is None:
        return False
    try:
        return math.isfinite(float(x))  # type: ignore[arg-type]
    except (TypeError, ValueError):
        return False


def validate_goal_band(
    lower: np.ndarray,
    upper: np.ndarray,
    goal_lower: np.ndarray,
    goal_upper: np.ndarray,
    names: list[str] | None = None,
) -> None:
    """Check a goal band against the URDF limits; raise :class:`.GestureError` if it is bad.

    Each goal bound must be a number (not NaN), ``goal_lower <= goal_upper``, and the band must
    lie inside ``[lower, upper]`` (touching a limit is allowed: a joint whose goal band equals its
    URDF limits is left free). A finite goal bound on an unbounded (continuous) joint is refused:
    the sigmoid of eq. (18) has no finite start there.
    """
    lower, upper = np.asarray(lower, float), np.asarray(upper, float)
    gl, gu = np.asarray(goal_lower, float), np.asarray(goal_upper, float)
    names = names or [f"joint {i + 1}" for i in range(lower.size)]
    tol = 1e-12
    for i, name in enumerate(names):
        lo, hi, a, b = lower[i], upper[i], gl[i], gu[i]
        if np.isnan(a) or np.isnan(b):
            raise GestureError(f"goal band of {name} is NaN; give finite lower/upper values")
        if a > b:
            raise GestureError(
                f"goal band of {name} has lower {math.degrees(a):.4g} deg > upper "
                f"{math.degrees(b):.4g} deg; swap them")
        for bound, lim, side in ((a, lo, "lower"), (b, hi, "upper")):
            if np.isfinite(bound) != np.isfinite(lim):
                raise GestureError(
                    f"goal {side} bound of {name} is {bound} but its URDF {side} limit is {lim}: "
                    f"an unbounded (continuous) joint takes no goal band; leave it out")
        if a < lo - tol or b > hi + tol:
            raise GestureError(
                f"goal band of {name} [{math.degrees(a):.4g}, {math.degrees(b):.4g}] deg lies "
                f"outside its URDF limits [{math.degrees(lo):.4g}, {math.degrees(hi):.4g}] deg; "
                f"choose a band inside the limits")


def goal_minus_limit(limit: np.ndarray, goal: np.ndarray) -> np.ndarray:
    """``Delta = Theta_g - Theta`` of eq. (18) per bound [rad]; 0 for an unbounded limit."""
    limit = np.asarray(limit, float)
    with np.errstate(invalid="ignore"):
        return np.where(np.isfinite(limit), np.asarray(goal, float) - limit, 0.0)


def sigmoid(t: np.ndarray | float, tau: float, rho: float) -> np.ndarray:
    """``1 / (1 + exp(-(t - tau) / rho))``, computed overflow-free as a tanh."""
    with np.errstate(over="ignore", divide="ignore"):  # a tiny rho: +-inf, tanh(+-inf) = +-1
        return 0.5 * (1.0 + np.tanh((np.asarray(t, float) - tau) / (2.0 * rho)))


def sigmoid_basis(t: np.ndarray | float, tau: float, rho: float, dt: float = 0.0) -> np.ndarray:
    """The time functions the moving limits are affine in: ``phi(t)`` (..., 4).

    ``phi = [sigma(t), sigma(t + dt) - sigma(t), 1 - sigma(t), 1]`` with the sigmoid of
    eq. (18); ``1 - sigma`` is computed as ``sigma`` of the mirrored argument (no cancellation).
    Every method's band before its nonlinear margin is ``P @ phi`` with the coefficients of
    :func:`band_coefficients`. ``dt`` [s] only matters to MGDDF-safe's lag term.
    """
    t = np.asarray(t, float)
    out = np.empty(t.shape + (4,))
    out[..., 0] = sigmoid(t, tau, rho)
    out[..., 1] = sigmoid(t + dt, tau, rho) - out[..., 0]
    out[..., 2] = sigmoid(-t, -tau, rho)
    out[..., 3] = 1.0
    return out


def band_coefficients(
    method: str,
    lower: np.ndarray,
    upper: np.ndarray,
    goal_lower: np.ndarray,
    goal_upper: np.ndarray,
    kappa: float = 0.85,
    nu: float = 1.0,
    dt: float = 1.0,
) -> np.ndarray:
    """Coefficients ``P`` (2, n, 4) of the band ``P @ phi(t)`` [rad] (:func:`sigmoid_basis`).

    Row 0 is the lower bound, row 1 the upper bound. This is the one place eq. (18) is written:

    * ``gddf`` and ``mgddf`` (before its margin, :func:`apply_margin`): the GDDF band
      ``Theta_set = Theta + Delta sigma``, i.e. ``P = [Delta, 0, 0, Theta]``;
    * ``mgddf-safe``: ``Theta_set -+ m`` with the margin of :func:`safe_margin`,
      ``m = |Delta| ((sigma(t+dt) - sigma(t)) / (nu dt) + (1 - kappa)(1 - sigma))``, i.e.
      ``P = [Delta, -+|Delta| / (nu dt), -+(1 - kappa)|Delta|, Theta]`` (inwards on each side).

    ``Delta = Theta_g - Theta`` (:func:`goal_minus_limit`); an unbounded (continuous) limit has
    ``Delta = 0`` and keeps its infinite ``Theta`` in the last column only.
    """
    out = []
    for lim, goal, inward in ((lower, goal_lower, 1.0), (upper, goal_upper, -1.0)):
        lim = np.asarray(lim, float)
        delta = goal_minus_limit(lim, goal)
        P = np.zeros(lim.shape + (4,))
        P[..., 0] = delta
        P[..., 3] = lim
        if method == "mgddf-safe":
            P[..., 1] = inward * np.abs(delta) / (nu * dt)
            P[..., 2] = inward * (1.0 - kappa) * np.abs(delta)
        out.append(P)
    return np.stack(out)


def evaluate_band(P: np.ndarray, phi: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``(lower, upper)`` of ``P @ phi``: shapes (n,) for one time, (T, n) for ``phi`` (T, 4).

    Unbounded limits stay infinite (their only coefficient multiplies ``phi[3] = 1``).
    """
    finite = np.isfinite(P[..., 3])
    Pf = np.where(finite[..., None], P, 0.0)
    band = np.einsum("snk,...k->...sn", Pf, phi)
    band = np.where(finite, band, P[..., 3])
    return band[..., 0, :], band[..., 1, :]


def gesture_band(
    t: np.ndarray | float,
    lower: np.ndarray,
    upper: np.ndarray,
    goal_lower: np.ndarray,
    goal_upper: np.ndarray,
    tau: float,
    rho: float,
) -> tuple[np.ndarray, np.ndarray]:
    """GDDF band ``Theta_set-(t), Theta_set+(t)`` of eq. (18) [rad].

    ``t`` is a scalar or an array of shape (T,); the result has shape (n,) or (T, n).
    Unbounded limits (continuous joints) stay unbounded.
    """
    P = band_coefficients("gddf", lower, upper, goal_lower, goal_upper)
    return evaluate_band(P, sigmoid_basis(t, tau, rho))


def margined_band(
    band_lower: np.ndarray,
    band_upper: np.ndarray,
    goal_lower: np.ndarray,
    goal_upper: np.ndarray,
    kappa: float,
    hold: bool = True,
) -> tuple[np.ndarray, np.ndarray]:
    """MGDDF moving limits ``L-(t), L+(t)``: the paper's margins plus the hold at the goal.

    The case of each bound is chosen from its current sign (section IV.B):

    =========  ======================  ============================  ===========================
    case       signs                   lower bound L-                upper bound L+
    =========  ======================  ============================  ===========================
    MGDDF-1    0 < Theta-, 0 < Theta+  (2 - kappa) Theta_set-        kappa Theta_set+
    MGDDF-2    Theta- < 0 < Theta+     kappa Theta_set-              kappa Theta_set+
    MGDDF-3    Theta- < 0, Theta+ < 0  kappa Theta_set-              (2 - kappa) Theta_set+
    =========  ======================  ============================  ===========================

    i.e. every bound moves inwards by ``(1 - kappa) |bound|``; a bound at 0 gets no margin.
    Departure from the printed formula: the paper prints MGDDF-3's lower bound without kappa,
    but its prose gives the critical region ``(Theta-, kappa Theta-]``; we follow the prose.

    Hold at the goal (section V.A): once the margined bound reaches the goal value it stays
    there, ``L+ = max(margined upper, Theta_g+)``, ``L- = min(margined lower, Theta_g-)``, so the
    margined band converges to the goal band instead of crossing over itself (joints 6, 7, 13,
    14 have a zero-width goal band). A consequence of the paper's rule: a joint whose goal band
    equals its URDF limits gets no margin (its limit is still guaranteed by the velocity
    bounds). With ``hold=False`` the margined band is returned as is (Fig. 5a).

    Shapes broadcast: ``band_*`` (n,) or (T, n), ``goal_*`` (n,).
    """
    bl, bu = np.broadcast_arrays(np.asarray(band_lower, float), np.asarray(band_upper, float))
    band = np.stack([bl, bu], axis=-2)  # (..., 2, n)
    finite = np.isfinite(band)
    work = np.where(finite, band, 0.0)
    shrink, hold_lo, hold_hi = margin_terms(goal_lower, goal_upper, kappa, hold)
    apply_margin(work, shrink, hold_lo, hold_hi, np.empty_like(work))
    band = np.where(finite, work, band)
    return band[..., 0, :], band[..., 1, :]


def margin_terms(goal_lower: np.ndarray, goal_upper: np.ndarray, kappa: float,
                 hold: bool = True) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Constants of :func:`apply_margin` (each (2, n), row 0 lower, row 1 upper bound).

    ``shrink = [+(1 - kappa), -(1 - kappa)]`` (inwards on each side); the hold at the goal as a
    clip: ``hold_lo = [-inf, Theta_g+]``, ``hold_hi = [Theta_g-, +inf]`` (no clip when
    ``hold`` is False).
    """
    gl, gu = np.asarray(goal_lower, float), np.asarray(goal_upper, float)
    n = gl.shape[-1]
    shrink = np.empty((2, n))
    shrink[0], shrink[1] = 1.0 - kappa, -(1.0 - kappa)
    inf = np.full(n, np.inf)
    if hold:
        hold_lo, hold_hi = np.stack([-inf, gu]), np.stack([gl, inf])
    else:
        hold_lo, hold_hi = np.stack([-inf, -inf]), np.stack([inf, inf])
    return shrink, hold_lo, hold_hi


def apply_margin(band: np.ndarray, shrink: np.ndarray, hold_lo: np.ndarray,
                 hold_hi: np.ndarray, scratch: np.ndarray) -> np.ndarray:
    """MGDDF's margin and hold on a stacked band (..., 2, n) [rad], in place (the one place).

    ``L = band + shrink |band|`` (every bound moves inwards by ``(1 - kappa) |bound|``), then
    ``L = clip(L, hold_lo, hold_hi)`` (the hold at the goal); constants from
    :func:`margin_terms`. ``band`` must be finite (callers substitute infinite limits);
    ``scratch`` has its shape. Returns ``band``.
    """
    np.abs(band, out=scratch)
    np.multiply(scratch, shrink, out=scratch)
    np.add(band, scratch, out=band)
    return np.clip(band, hold_lo, hold_hi, out=band)


def moving_limits(
    params: BoundParams,
    t: np.ndarray | float,
    lower: np.ndarray,
    upper: np.ndarray,
    goal_lower: np.ndarray,
    goal_upper: np.ndarray,
    duration: float,
    qd_max: np.ndarray | None = None,
    dt: float | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """The limits ``L-(t), L+(t)`` [rad] the velocity bounds steer towards, for ``params.method``.

    They depend on time only, so the planner evaluates them once over the whole horizon.
    ``qd_max`` (n,) [rad/s] and ``dt`` [s] are passed by the planner for methods whose margin
    depends on them; ``gddf`` and ``mgddf`` ignore them, ``mgddf-safe`` requires them and checks
    its conditions (:func:`validate_safe_margin`) before building :func:`safe_band`.
    """
    band = gesture_band(t, lower, upper, goal_lower, goal_upper,
                        params.tau(duration), params.rho)
    if params.method == "gddf":
        return band
    if params.method == "mgddf":
        return margined_band(band[0], band[1], goal_lower, goal_upper, params.kappa)
    if params.method == "mgddf-safe":
        validate_safe_margin(params, lower, upper, goal_lower, goal_upper, qd_max, dt)
        return safe_band(t, lower, upper, goal_lower, goal_upper, params.tau(duration),
                         params.rho, params.kappa, params.nu, dt)
    raise ParameterError(f"unknown method {params.method!r}; choose one of: {', '.join(METHODS)}")


def safe_margin(
    t: np.ndarray | float,
    lower: np.ndarray,
    upper: np.ndarray,
    goal_lower: np.ndarray,
    goal_upper: np.ndarray,
    tau: float,
    rho: float,
    kappa: float,
    nu: float,
    dt: float,
) -> tuple[np.ndarray, np.ndarray]:
    """Margins ``m-(t), m+(t) >= 0`` [rad] of MGDDF-safe, one per bound of the GDDF band (18).

    With ``Delta = Theta_g - Theta`` (goal minus URDF limit, per bound) and the sigmoid
    ``sigma`` of eq. (18), so that ``Theta_set(t) = Theta + Delta sigma(t)``::

        m(t) = |Theta_set(t + dt) - Theta_set(t)| / (nu dt)  +  (1 - kappa) |Theta_set(t) - Theta_g|
             = |Delta| [ (sigma(t + dt) - sigma(t)) / (nu dt)  +  (1 - kappa) (1 - sigma(t)) ]

    * the *lag term* is the band's travel during the coming Euler step [rad] divided by
      ``nu dt``: the distance a joint steered by ``nu (L - q)`` (eq. 34) trails a bound moving
      at that speed, i.e. ``speed / nu``. It is what the proof of :func:`safe_band` needs.
    * the *cushion* is the share ``1 - kappa`` of the distance the bound still has to travel to
      its goal, i.e. of the joint's range still being closed. Unlike the paper's
      ``(1 - kappa) |bound|`` it does not depend on where the joint's zero is and it vanishes
      at the goal (so no hold is needed). The proof does not need it; it is slack.

    Both terms vanish for a bound whose goal equals its URDF limit (``Delta = 0``) and for
    unbounded (continuous) joints. ``t``: scalar or (T,); result (n,) or (T, n).
    """
    bl, bu = gesture_band(t, lower, upper, goal_lower, goal_upper, tau, rho)
    ll, lu = safe_band(t, lower, upper, goal_lower, goal_upper, tau, rho, kappa, nu, dt)
    with np.errstate(invalid="ignore"):
        return np.nan_to_num(ll - bl), np.nan_to_num(bu - lu)


def safe_band(
    t: np.ndarray | float,
    lower: np.ndarray,
    upper: np.ndarray,
    goal_lower: np.ndarray,
    goal_upper: np.ndarray,
    tau: float,
    rho: float,
    kappa: float,
    nu: float,
    dt: float,
) -> tuple[np.ndarray, np.ndarray]:
    """MGDDF-safe moving limits ``L- = Theta_set- + m-``, ``L+ = Theta_set+ - m+`` [rad].

    ``Theta_set`` is the GDDF band of eq. (18), ``m`` the margin of :func:`safe_margin`.

    **Guarantee.** Let the joint follow ``q_{k+1} = q_k + dt qd_k`` with ``qd_k`` *any* value in
    the box ``[zeta-, zeta+]`` of :func:`velocity_bounds` (eq. 34) for ``L(t_k)``,
    ``qd_min = -qd_max``, ``t_k = k dt``. If, for every joint i and each bound with
    ``Delta_i != 0``,

    * (S0) ``nu dt <= 1``;
    * (S1) ``|Delta_i| / (4 rho) <= qd_max_i``: the band's top speed
      ``max_t |dTheta_set/dt| = |Delta| max sigma' = |Delta| / (4 rho)`` does not exceed the
      joint's velocity limit (the band moves no faster than the joint can follow);
    * (S2) ``kappa rho nu >= 1`` (keeps the margined band ordered, see (i));
    * (S3) ``Theta_set-(0) <= q_0 <= Theta_set+(0)`` (the joint starts inside the band),

    then ``Theta_set-(t_k) <= q_k <= Theta_set+(t_k)`` for every k: the joint never leaves the
    GDDF band, whatever the QP chooses inside the box. Moreover
    ``L- <= Theta_g- <= Theta_g+ <= L+`` at all times and ``L -> Theta_g`` as ``t -> inf``.

    *Proof* (upper bound; the lower one is its mirror image). Write ``B_k = Theta_set+(t_k)``,
    ``g = Theta_g+``, ``v_k = (B_k - B_{k+1}) / dt >= 0`` (B decreases towards g), so that
    ``m_k = v_k / nu + (1 - kappa)(B_k - g)`` and ``L_k = B_k - m_k``.

    (i) Order. On ``[t_k, t_k + dt]``, ``sigma' = sigma (1 - sigma) / rho <= (1 - sigma(t_k))
    / rho`` because sigma increases, so ``v_k <= |Delta| (1 - sigma(t_k)) / rho =
    (B_k - g) / rho`` and, by (S2), ``v_k / nu <= kappa (B_k - g)``; hence ``m_k <= B_k - g``,
    i.e. ``L+_k >= g+``. Likewise ``L-_k <= g-``, so ``L- <= L+`` and the box is ordered
    (``velocity_bounds`` clips monotonically), hence
    ``qd_k <= zeta+_k = clip(nu (L_k - q_k), -qd_max, qd_max)``.

    (ii) Induction on ``q_k <= B_k`` (true for k = 0 by (S3)).
    Case ``nu (L_k - q_k) >= -qd_max``: ``qd_k <= nu (L_k - q_k)``, so with ``0 <= nu dt <= 1``
    (S0) ``q_{k+1} <= (1 - nu dt) q_k + nu dt L_k <= (1 - nu dt) B_k + nu dt L_k =
    B_k - nu dt m_k <= B_k - dt v_k = B_{k+1}``, using ``nu m_k >= v_k``.
    Case ``nu (L_k - q_k) < -qd_max``: ``qd_k = -qd_max``, so ``q_{k+1} = q_k - dt qd_max <=
    B_k - dt v_k = B_{k+1}``, using ``v_k <= |Delta| / (4 rho) <= qd_max`` (S1).  QED

    The proof is in discrete time, so the lag term is exactly one step's band travel over
    ``nu dt``; no extra ``dt * speed`` is needed. The conditions are written once, in
    :func:`safe_margin_failures`; (S0) and (S2) are raised by :meth:`BoundParams.validate`,
    (S1) by :func:`validate_safe_margin` (called by :func:`moving_limits`), (S3) by
    :func:`validate_safe_margin` when given ``q0``.
    """
    P = band_coefficients("mgddf-safe", lower, upper, goal_lower, goal_upper, kappa, nu, dt)
    return evaluate_band(P, sigmoid_basis(t, tau, rho, dt))


def _step_overshoot(nu: float, dt: float) -> str | None:
    """Condition (S0) ``nu dt <= 1`` (the bound ``nu (L - q)`` does not overshoot in one step):
    None when it holds, else the message naming the fix."""
    if nu * dt > 1:
        return (f"nu * dt = {nu} * {dt} = {nu * dt:g} > 1: the velocity bound nu (L - q) would "
                f"overshoot the limit in one step; lower nu or dt so that nu * dt <= 1")
    return None


def _safe_disorder(params: BoundParams) -> str | None:
    """Condition (S2) of :func:`safe_band`, ``kappa rho nu >= 1``: None when it holds, else
    the message naming the fix."""
    value = params.kappa * params.rho * params.nu
    if value >= 1.0 - 1e-12:
        return None
    need_nu = 1.0 / (params.kappa * params.rho)
    need_rho = 1.0 / (params.kappa * params.nu)
    return (f"mgddf-safe needs kappa * rho * nu >= 1 so that its margined band stays ordered "
            f"(condition S2), got {params.kappa:g} * {params.rho:g} * {params.nu:g} = "
            f"{value:.4g}; raise nu to >= {need_nu:.4g} 1/s or rho to >= {need_rho:.4g} s "
            f"(or kappa)")


def safe_margin_failures(
    params: BoundParams,
    lower: np.ndarray,
    upper: np.ndarray,
    goal_lower: np.ndarray,
    goal_upper: np.ndarray,
    qd_max: np.ndarray,
    dt: float,
    names: list[str] | None = None,
    q0: np.ndarray | None = None,
    duration: float | None = None,
) -> list[tuple[str, str]]:
    """The conditions (S0)-(S3) of :func:`safe_band` that fail, as ``(name, message)`` in that
    order (``"S1"``'s and ``"S3"``'s message name their first joint; (S3) only when ``q0``
    [rad] and ``duration`` [s] are given). qd_max (n,) [rad/s], dt [s]; the one place the
    conditions are written (:func:`validate_safe_margin` raises the first one)."""
    lower, upper = np.asarray(lower, float), np.asarray(upper, float)
    qd_max = np.broadcast_to(np.asarray(qd_max, float), lower.shape)
    names = names or [f"joint {i + 1}" for i in range(lower.size)]
    failed: list[tuple[str, str]] = []
    s0 = _step_overshoot(params.nu, dt)
    if s0:
        failed.append(("S0", s0))
    for lim, goal, side in ((lower, goal_lower, "lower"), (upper, goal_upper, "upper")):
        delta = np.abs(goal_minus_limit(lim, goal))
        speed = delta / (4.0 * params.rho)
        bad = np.flatnonzero(speed > qd_max * (1 + 1e-12))
        if bad.size:
            i = bad[0]
            failed.append(("S1", (
                f"mgddf-safe: the {side} bound of {names[i]} moves at up to |Theta_g - Theta| / "
                f"(4 rho) = {speed[i]:.4g} rad/s, faster than its velocity limit "
                f"{qd_max[i]:.4g} rad/s, so the joint cannot follow (condition S1); raise rho "
                f"to >= {delta[i] / (4.0 * qd_max[i]):.4g} s or move the goal closer to the "
                f"limit")))
            break
    s2 = _safe_disorder(params)
    if s2:
        failed.append(("S2", s2))
    if q0 is not None and duration is not None:
        bl, bu = gesture_band(0.0, lower, upper, goal_lower, goal_upper,
                              params.tau(duration), params.rho)
        q0 = np.asarray(q0, float)
        bad = np.flatnonzero((q0 < bl - 1e-12) | (q0 > bu + 1e-12))
        if bad.size:
            i = bad[0]
            failed.append(("S3", (
                f"mgddf-safe: {names[i]} starts at {math.degrees(q0[i]):.4g} deg, outside the "
                f"GDDF band [{math.degrees(bl[i]):.4g}, {math.degrees(bu[i]):.4g}] deg at t = 0 "
                f"(condition S3); start it inside, or delay the band (smaller N or rho, longer "
                f"task)")))
    return failed


def validate_safe_margin(
    params: BoundParams,
    lower: np.ndarray,
    upper: np.ndarray,
    goal_lower: np.ndarray,
    goal_upper: np.ndarray,
    qd_max: np.ndarray | None,
    dt: float | None,
    names: list[str] | None = None,
    q0: np.ndarray | None = None,
    duration: float | None = None,
) -> None:
    """Check the conditions (S0)-(S3) of :func:`safe_band`; raise :class:`.ParameterError`.

    qd_max: velocity limits (n,) [rad/s]; dt: control period [s]; names: joint names (default
    ``joint 1`` ... ``joint n``, the paper's numbering). q0 (n,) [rad] and duration [s]: when
    both are given, (S3) ``q0`` inside the GDDF band at t = 0 is checked too.
    The message names the joint and says how to fix it.
    """
    if qd_max is None or dt is None:
        raise ParameterError("mgddf-safe needs the joint velocity limits qd_max and the control "
                             "period dt (the margin depends on them); pass both")
    params.validate(dt)  # (S0) nu dt <= 1 and (S2) kappa rho nu >= 1, with the other checks
    failed = safe_margin_failures(params, lower, upper, goal_lower, goal_upper, qd_max, dt,
                                  names, q0, duration)
    if failed:
        raise ParameterError(failed[0][1])


def velocity_bounds(
    q: np.ndarray,
    limit_lower: np.ndarray,
    limit_upper: np.ndarray,
    qd_min: np.ndarray,
    qd_max: np.ndarray,
    nu: float,
    out: tuple[np.ndarray, np.ndarray] | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """Velocity box ``zeta-, zeta+`` [rad/s] of eq. (34), always ordered.

    ``zeta- = max(qd_min, nu (L- - q))`` and ``zeta+ = min(qd_max, nu (L+ - q))``.
    When a joint is outside its moving band by more than one step of its velocity limit can
    repair (``nu (L+ - q) < qd_min`` or ``nu (L- - q) > qd_max``), the raw pair is crossed; it is
    replaced by the single point "move back at the velocity limit": ``[qd_min, qd_min]`` above
    the band, ``[qd_max, qd_max]`` below it. Requires ``qd_min <= 0 <= qd_max``.

    With ``nu dt <= 1`` Euler integration ``q + dt qd`` of any ``qd`` in this box never leaves
    the URDF limits when ``L`` lies inside them and ``q`` starts inside them.
    ``out``: optional preallocated ``(lo, hi)`` arrays written in place.
    """
    if out is None:
        out = (np.empty_like(q, dtype=float), np.empty_like(q, dtype=float))
    lo, hi = out
    np.subtract(limit_lower, q, out=lo)
    lo *= nu
    clip(lo, qd_min, qd_max, lo)  # max, then min: the crossed pair's replacement above
    np.subtract(limit_upper, q, out=hi)
    hi *= nu
    clip(hi, qd_min, qd_max, hi)  # = max(min(hi, qd_max), qd_min), as qd_min <= qd_max
    return lo, hi

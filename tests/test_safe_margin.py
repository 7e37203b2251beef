"""MGDDF-safe: the joint never leaves the GDDF band Theta_set(t) of eq. (18) when the conditions
(S0)-(S3) of :func:`mgddf_pin.maths.bounds.safe_band` hold, and a violated condition is refused.

Two levels: a pure-numpy simulation of the velocity-bound loop (eq. 34, Euler steps) with random
joint-velocity demands inside the box -- the QP may pick anything there -- and short planner
runs of the ball-catch task on the embedded humanoid.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import HealthCheck, assume, given, settings
from hypothesis import strategies as st

from mgddf_pin.exceptions import ParameterError
from mgddf_pin.io import humanoid
from mgddf_pin.io.record import excess
from mgddf_pin.loops.planner import PlannerConfig, run_embedded
from mgddf_pin.maths.bounds import (
    METHODS,
    BoundParams,
    gesture_band,
    moving_limits,
    safe_band,
    safe_margin,
    validate_safe_margin,
    velocity_bounds,
)

TOL_RAD = math.radians(1e-6)  # 1e-6 deg


def simulate(params: BoundParams, lo, hi, gl, gu, qd_max, dt, T, q0, demand) -> np.ndarray:
    """Euler steps ``q += dt qd`` with ``qd = clip(demand_k, zeta-, zeta+)``; returns q (K+1, n)."""
    K = int(round(T / dt))
    t = np.arange(K + 1) * dt
    Llo, Lhi = moving_limits(params, t, lo, hi, gl, gu, T, qd_max=qd_max, dt=dt)
    q = np.empty((K + 1, lo.size))
    q[0] = q0
    for k in range(K):
        zlo, zhi = velocity_bounds(q[k], Llo[k], Lhi[k], -qd_max, qd_max, params.nu)
        q[k + 1] = q[k] + dt * np.clip(demand[k], zlo, zhi)
    return q


@st.composite
def safe_case(draw):
    """Random (rho, N, kappa, nu, dt), limits, goal band, velocity limits and start posture
    that meet (S0)-(S3), plus random velocity demands (often at +-qd_max: the worst case)."""
    n = draw(st.integers(1, 4))
    rho = draw(st.floats(0.05, 4.0))
    N = draw(st.floats(1.0, 6.0))
    kappa = draw(st.floats(0.05, 0.99))
    dt = draw(st.sampled_from([0.002, 0.005, 0.01, 0.02]))
    nu_min = 1.0 / (kappa * rho)  # (S2)
    assume(nu_min * dt <= 1.0)  # (S0)
    nu = draw(st.floats(nu_min, 1.0 / dt))
    T = draw(st.floats(0.5, 3.0))
    rng = np.random.default_rng(draw(st.integers(0, 2**32 - 1)))
    lo = rng.uniform(-3.0, 1.0, n)
    hi = lo + rng.uniform(0.05, 3.0, n)
    a, b = np.sort(rng.uniform(lo, hi, (2, n)), axis=0)
    width0 = rng.random(n) < 0.4  # zero-width goal band, like joints 6, 7, 13, 14
    b = np.where(width0, a, b)
    free = rng.random(n) < 0.15  # a joint left free on one side (goal = URDF limit)
    a = np.where(free, lo, a)
    speed = np.maximum(np.abs(a - lo), np.abs(b - hi)) / (4 * rho)
    qd_max = speed * rng.uniform(1.0, 4.0, n) + 1e-9  # (S1)
    tau = T / N
    bl, bu = gesture_band(0.0, lo, hi, a, b, tau, rho)
    q0 = bl + (bu - bl) * rng.uniform(0.0, 1.0, n)  # (S3)
    K = int(round(T / dt))
    u = rng.uniform(-1.5, 1.5, (K, n))
    u = np.where(rng.random((K, n)) < 0.5, np.sign(u), u)
    hold = rng.random((K, n)) < 0.3  # sometimes "stay where you are"
    demand = np.where(hold, 0.0, u * qd_max)
    params = BoundParams("mgddf-safe", rho, N, kappa, nu)
    return params, lo, hi, a, b, qd_max, dt, T, q0, demand


@settings(max_examples=200, deadline=None, suppress_health_check=[HealthCheck.filter_too_much])
@given(safe_case())
def test_safe_margin_keeps_the_joint_inside_the_gddf_band(case):
    params, lo, hi, gl, gu, qd_max, dt, T, q0, demand = case
    validate_safe_margin(params, lo, hi, gl, gu, qd_max, dt, q0=q0, duration=T)
    q = simulate(params, lo, hi, gl, gu, qd_max, dt, T, q0, demand)
    t = np.arange(q.shape[0]) * dt
    bl, bu = gesture_band(t, lo, hi, gl, gu, params.tau(T), params.rho)
    assert excess(q, bl, bu).max() <= TOL_RAD
    assert excess(q, lo, hi).max() <= TOL_RAD
    # the margined band is ordered and never passes the goal: L- <= goal- <= goal+ <= L+
    Llo, Lhi = safe_band(t, lo, hi, gl, gu, params.tau(T), params.rho, params.kappa, params.nu,
                         dt)
    assert (Llo <= gl + 1e-12).all() and (Lhi >= gu - 1e-12).all()
    assert (Llo >= bl - 1e-12).all() and (Lhi <= bu + 1e-12).all()


def test_gddf_leaves_the_band_where_mgddf_safe_does_not():
    """The simulation is not vacuous: a joint that wants to stay still lags GDDF's band."""
    lo, hi, gl, gu = (np.array([x]) for x in (0.2, 1.9, 1.0, 1.0))
    qd_max, dt, T = np.array([3.0]), 0.001, 6.0
    q0 = np.array([0.5])
    demand = np.zeros((int(T / dt), 1))
    out = {}
    for method in ("gddf", "mgddf-safe"):
        params = BoundParams(method, rho=1.0, N=2.0, kappa=0.85, nu=2.0)
        q = simulate(params, lo, hi, gl, gu, qd_max, dt, T, q0, demand)
        t = np.arange(q.shape[0]) * dt
        out[method] = excess(q, *gesture_band(t, lo, hi, gl, gu, T / 2, 1.0)).max()
    assert out["gddf"] > math.radians(1.0)
    assert out["mgddf-safe"] <= TOL_RAD


@settings(max_examples=12, deadline=None)
@given(rho=st.floats(1.0, 4.0), N=st.floats(1.0, 2.0), kappa=st.floats(0.5, 0.95),
       nu=st.floats(1.0, 20.0), T=st.floats(1.5, 3.0))
def test_mgddf_safe_on_the_embedded_humanoid(humanoid_robot, rho, N, kappa, nu, T):
    assume(kappa * rho * nu >= 1.0)
    r = humanoid_robot
    gl, gu = humanoid.goal_band()
    params = BoundParams("mgddf-safe", rho, N, kappa, nu)
    try:
        validate_safe_margin(params, r.q_min, r.q_max, gl, gu, r.qd_max, 0.01,
                             names=r.joint_names, q0=humanoid.start_posture(), duration=T)
    except ParameterError:
        assume(False)  # (S3): the start posture is outside the band at t = 0
    _robot, traj = run_embedded(PlannerConfig(bounds=params, dt=0.01), T)
    m = traj.metrics()
    assert m.max_band_excess_deg <= 1e-6
    assert m.max_limit_excess_deg == 0.0


def test_mgddf_safe_is_a_method():
    assert "mgddf-safe" in METHODS
    BoundParams("mgddf-safe").validate(dt=0.001, duration=18.0)


@pytest.mark.parametrize("kappa, rho, nu", [(0.5, 1.0, 1.5), (0.85, 0.5, 2.0), (0.9, 0.1, 5.0)])
def test_order_condition_s2_is_checked(kappa, rho, nu):
    params = BoundParams("mgddf-safe", rho=rho, N=1.0, kappa=kappa, nu=nu)
    with pytest.raises(ParameterError, match=r"kappa \* rho \* nu >= 1"):
        params.validate(dt=0.001)
    with pytest.raises(ParameterError, match="raise nu"):
        moving_limits(params, np.zeros(1), np.array([0.0]), np.array([1.0]), np.array([0.5]),
                      np.array([0.5]), 1.0, qd_max=np.array([5.0]), dt=0.001)
    # the other methods do not need it
    BoundParams("mgddf", rho=rho, N=1.0, kappa=kappa, nu=nu).validate(dt=0.001)


def test_follow_condition_s1_names_the_joint(humanoid_robot):
    r = humanoid_robot
    gl, gu = humanoid.goal_band()
    slow = r.qd_max.copy()
    slow[13] = 0.01  # R_wrist_roll can no longer follow its band
    params = BoundParams("mgddf-safe", rho=2.0, N=1.0, kappa=0.85, nu=2.0)
    with pytest.raises(ParameterError, match="R_wrist_roll.*raise rho"):
        validate_safe_margin(params, r.q_min, r.q_max, gl, gu, slow, 0.001, names=r.joint_names)
    with pytest.raises(ParameterError, match="joint 14"):
        moving_limits(params, np.zeros(2), r.q_min, r.q_max, gl, gu, 18.0, qd_max=slow,
                      dt=0.001)


def test_start_condition_s3_and_missing_inputs(humanoid_robot):
    r = humanoid_robot
    gl, gu = humanoid.goal_band()
    params = BoundParams("mgddf-safe", rho=2.0, N=4.0, kappa=0.85, nu=2.0)
    # a 2 s task with N = 4: the band has closed past the wrists' start (30 deg) at t = 0
    with pytest.raises(ParameterError, match="L_wrist_pitch starts at 30 deg"):
        validate_safe_margin(params, r.q_min, r.q_max, gl, gu, r.qd_max, 0.001,
                             names=r.joint_names, q0=humanoid.start_posture(), duration=2.0)
    with pytest.raises(ParameterError, match="qd_max"):
        moving_limits(params, np.zeros(1), r.q_min, r.q_max, gl, gu, 18.0)


def test_continuous_joint_stays_unbounded():
    lo, hi = np.array([-np.inf, 0.0]), np.array([np.inf, 2.0])
    gl, gu = np.array([-np.inf, 1.0]), np.array([np.inf, 1.5])
    params = BoundParams("mgddf-safe", rho=2.0, N=1.0, kappa=0.85, nu=2.0)
    Llo, Lhi = moving_limits(params, np.linspace(0, 4, 5), lo, hi, gl, gu, 4.0,
                             qd_max=np.array([1.0, 1.0]), dt=0.01)
    assert np.isneginf(Llo[:, 0]).all() and np.isposinf(Lhi[:, 0]).all()
    assert np.isfinite(Llo[:, 1]).all() and (Llo[:, 1] <= Lhi[:, 1]).all()


@pytest.mark.parametrize("scale, leaves", [(1.0, False), (0.9, True)])
def test_lag_term_is_the_smallest_safe_margin(scale, leaves):
    """Without the cushion (kappa -> 1) the margin is exactly one step's lag: a joint pushed
    against the lower limit touches the band with the full margin and crosses it with 90 %."""
    lo, hi, gl, gu = (np.array([x]) for x in (0.2, 1.9, 1.0, 1.0))
    qd_max, dt, T, rho, nu = np.array([3.0]), 0.01, 6.0, 1.0, 2.0
    t = np.arange(int(T / dt) + 1) * dt
    bl, bu = gesture_band(t, lo, hi, gl, gu, T / 2, rho)
    ml, mu = safe_margin(t, lo, hi, gl, gu, T / 2, rho, 1.0 - 1e-12, nu, dt)
    Llo, Lhi = bl + scale * ml, bu - scale * mu
    q, worst = np.array([0.25]), 0.0
    for k in range(t.size - 1):
        zlo, _ = velocity_bounds(q, Llo[k], Lhi[k], -qd_max, qd_max, nu)
        q = q + dt * zlo  # as slow as the box allows
        worst = max(worst, float(bl[k + 1, 0] - q[0]))
    assert (worst > math.radians(0.1)) == leaves
    if not leaves:
        assert worst <= TOL_RAD

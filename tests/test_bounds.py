"""The bound builder against values worked out by hand, and its invariants."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from mgddf_pin.exceptions import GestureError, ParameterError
from mgddf_pin.maths.bounds import (
    BoundParams,
    gesture_band,
    margined_band,
    moving_limits,
    sigmoid,
    validate_goal_band,
    velocity_bounds,
)


def test_sigmoid_midpoint_and_ends():
    assert sigmoid(5.0, 5.0, 1.0) == pytest.approx(0.5)
    assert sigmoid(-1e6, 5.0, 1.0) == 0.0  # no overflow warning, exact limit
    assert sigmoid(1e6, 5.0, 1.0) == 1.0
    # 1 / (1 + e^{-1}) at t - tau = rho
    assert sigmoid(6.0, 5.0, 1.0) == pytest.approx(1 / (1 + math.exp(-1)))


def test_gesture_band_eq18_by_hand():
    lo, hi = gesture_band(5.0, np.array([-1.0]), np.array([2.0]), np.array([0.5]),
                          np.array([1.0]), tau=5.0, rho=1.0)
    # halfway between the URDF limit and the goal at t = tau
    assert lo[0] == pytest.approx(-0.25) and hi[0] == pytest.approx(1.5)
    t = np.array([0.0, 5.0, 100.0])
    lo, hi = gesture_band(t, np.array([-1.0]), np.array([2.0]), np.array([0.5]),
                          np.array([1.0]), tau=5.0, rho=1.0)
    assert lo.shape == (3, 1)
    assert lo[0, 0] == pytest.approx(-1 + 1.5 / (1 + math.exp(5)))
    assert lo[2, 0] == pytest.approx(0.5) and hi[2, 0] == pytest.approx(1.0)


def test_gesture_band_keeps_unbounded_joints_unbounded():
    lo, hi = gesture_band(1.0, np.array([-np.inf]), np.array([np.inf]), np.array([-np.inf]),
                          np.array([np.inf]), tau=1.0, rho=1.0)
    assert lo[0] == -np.inf and hi[0] == np.inf


@pytest.mark.parametrize(
    "band, goal, expected, case",
    [
        # MGDDF-2, lower < 0 < upper: kappa on both
        ((-0.25, 1.5), (0.5, 1.0), (-0.2, 1.2), "MGDDF-2"),
        # MGDDF-1, both > 0: (2 - kappa) on the lower, kappa on the upper
        ((0.5, 2.0), (1.0, 1.5), (0.6, 1.6), "MGDDF-1"),
        # MGDDF-3, both < 0: kappa on the lower (the prose, not the printed formula),
        # (2 - kappa) on the upper
        ((-2.0, -0.5), (-1.5, -1.0), (-1.6, -0.6), "MGDDF-3"),
        # hold at the goal: the margined bound would pass the goal value, it stops there
        ((0.9, 1.8), (1.0, 1.5), (1.0, 1.5), "MGDDF-1 hold"),
        ((-1.6, -0.9), (-1.5, -1.0), (-1.5, -1.0), "MGDDF-3 hold"),
        # a bound at zero gets no margin
        ((0.0, 1.0), (0.0, 0.5), (0.0, 0.8), "zero bound"),
    ],
)
def test_margined_band_by_hand(band, goal, expected, case):
    lo, hi = margined_band(np.array([band[0]]), np.array([band[1]]), np.array([goal[0]]),
                           np.array([goal[1]]), kappa=0.8)
    assert (lo[0], hi[0]) == pytest.approx(expected), case


def test_margined_band_without_hold_crosses_for_a_zero_width_goal():
    g = math.radians(55.0)
    lo, hi = margined_band(np.array([g]), np.array([g]), np.array([g]), np.array([g]),
                           kappa=0.85, hold=False)
    assert lo[0] == pytest.approx(1.15 * g) and hi[0] == pytest.approx(0.85 * g)
    assert lo[0] > hi[0]  # the paper's Fig. 5a problem
    lo, hi = margined_band(np.array([g]), np.array([g]), np.array([g]), np.array([g]),
                           kappa=0.85)
    assert lo[0] == pytest.approx(g) and hi[0] == pytest.approx(g)


@settings(max_examples=200, deadline=None)
@given(
    lims=st.tuples(st.floats(-3, 3), st.floats(-3, 3)).map(sorted),
    fr=st.tuples(st.floats(0, 1), st.floats(0, 1)).map(sorted),
    kappa=st.floats(0.01, 0.99),
    t=st.floats(0, 30),
    rho=st.floats(0.1, 5),
    N=st.floats(1, 5),
)
def test_margined_band_is_ordered_and_inside_the_gddf_band(lims, fr, kappa, t, rho, N):
    lower, upper = np.array([lims[0]]), np.array([lims[1] + 1e-3])
    gl = lower + fr[0] * (upper - lower)
    gu = lower + fr[1] * (upper - lower)
    p = BoundParams("mgddf", rho, N, kappa, 2.0)
    L = moving_limits(p, t, lower, upper, gl, gu, 18.0)
    B = gesture_band(t, lower, upper, gl, gu, 18.0 / N, rho)
    assert L[0][0] <= L[1][0] + 1e-12
    assert B[0][0] - 1e-12 <= L[0][0] and L[1][0] <= B[1][0] + 1e-12


def test_velocity_bounds_by_hand():
    qd = np.array([0.5])
    L = (np.array([-1.0]), np.array([1.0]))

    def vb(q):
        lo, hi = velocity_bounds(np.array([q]), L[0], L[1], -qd, qd, 2.0)
        return lo[0], hi[0]

    assert vb(0.0) == (-0.5, 0.5)                      # velocity limits bind
    assert vb(0.9) == pytest.approx((-0.5, 0.2))       # nu (L+ - q)
    assert vb(1.1) == pytest.approx((-0.5, -0.2))      # outside, one step brings it back
    assert vb(2.0) == (-0.5, -0.5)                     # far above: back at the velocity limit
    assert vb(-3.0) == (0.5, 0.5)                      # far below


@settings(max_examples=300, deadline=None)
@given(
    q=st.floats(-4, 4),
    lims=st.tuples(st.floats(-3, 3), st.floats(-3, 3)).map(sorted),
    vmax=st.floats(0.01, 10),
    nu=st.floats(0.1, 50),
    frac=st.floats(0, 1),
)
def test_velocity_bounds_always_ordered_and_within_velocity_limits(q, lims, vmax, nu, frac):
    lo, hi = velocity_bounds(np.array([q]), np.array([lims[0]]), np.array([lims[1]]),
                             np.array([-vmax]), np.array([vmax]), nu)
    assert lo[0] <= hi[0]
    assert -vmax <= lo[0] and hi[0] <= vmax


@settings(max_examples=300, deadline=None)
@given(
    urdf=st.tuples(st.floats(-3, 3), st.floats(0.01, 6)),
    inner=st.tuples(st.floats(0, 1), st.floats(0, 1)).map(sorted),
    qfrac=st.floats(0, 1),
    vmax=st.floats(0.01, 10),
    nu=st.floats(0.1, 50),
    pick=st.floats(0, 1),
)
def test_euler_step_inside_the_box_never_leaves_the_urdf_limits(urdf, inner, qfrac, vmax, nu,
                                                               pick):
    lower, upper = urdf[0], urdf[0] + urdf[1]
    dt = 1.0 / nu  # the largest step validation accepts
    L = (lower + inner[0] * (upper - lower), lower + inner[1] * (upper - lower))
    q = lower + qfrac * (upper - lower)
    lo, hi = velocity_bounds(np.array([q]), np.array([L[0]]), np.array([L[1]]),
                             np.array([-vmax]), np.array([vmax]), nu)
    qd = lo[0] + pick * (hi[0] - lo[0])
    q_next = q + dt * qd
    tol = 1e-12 * max(1.0, abs(lower), abs(upper))
    assert lower - tol <= q_next <= upper + tol


@pytest.mark.parametrize(
    "kwargs, dt, word",
    [
        (dict(kappa=1.5), 1e-3, "kappa"),
        (dict(kappa=0.0), 1e-3, "kappa"),
        (dict(kappa=1.0), 1e-3, "kappa"),
        (dict(rho=-1.0), 1e-3, "rho"),
        (dict(rho=0.0), 1e-3, "rho"),
        (dict(N=0.0), 1e-3, "N"),
        (dict(N=0.5), 1e-3, "N"),
        (dict(nu=0.0), 1e-3, "nu"),
        (dict(nu=float("nan")), 1e-3, "nu"),
        (dict(nu=2.0), 0.6, "nu * dt"),
        (dict(), float("nan"), "dt"),
        (dict(), -1e-3, "dt"),
        (dict(method="foo"), 1e-3, "method"),
    ],
)
def test_validation_errors_name_the_parameter(kwargs, dt, word):
    with pytest.raises(ParameterError, match=word.replace("*", r"\*")):
        BoundParams(**kwargs).validate(dt, 18.0)


def test_valid_parameters_pass():
    BoundParams().validate(1e-3, 18.0)
    BoundParams(nu=1000.0).validate(1e-3, 18.0)  # nu * dt = 1 is allowed


@pytest.mark.parametrize(
    "gl, gu, word",
    [
        ([-2.0, 0.0], [0.0, 0.5], "outside"),   # below the URDF lower limit
        ([0.0, 0.0], [0.0, 1.5], "outside"),    # above the URDF upper limit
        ([0.5, 0.0], [0.2, 0.5], "swap"),       # lower > upper
        ([np.nan, 0.0], [0.2, 0.5], "NaN"),
    ],
)
def test_goal_band_validation(gl, gu, word):
    with pytest.raises(GestureError, match=word) as info:
        validate_goal_band(np.array([-1.0, -1.0]), np.array([1.0, 1.0]), np.array(gl),
                           np.array(gu), ["j_a", "j_b"])
    assert "j_a" in str(info.value) or "j_b" in str(info.value)


@pytest.mark.parametrize("value", [None, "2", True, float("inf")])
def test_non_numbers_are_parameter_errors(value):
    with pytest.raises(ParameterError, match="rho"):
        BoundParams(rho=value).validate(1e-3, 18.0)

"""Acceleration limits with viable position bounds (mgddf_pin.maths.viability, issue 14).

The closed forms against brute force, then long Euler simulations (thousands of steps, real
numpy) in which *any* command inside the box is taken -- a random point or either end, per
joint and per step -- from random viable start states next to a limit, with random
acceleration / velocity limits, periods and moving limits (static, oscillating fast, jumping):
the box is never empty, the acceleration limit always holds and no URDF limit is crossed.
"""

from __future__ import annotations

import math
import tracemalloc

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from mgddf_pin.exceptions import ParameterError
from mgddf_pin.maths.bounds import velocity_bounds
from mgddf_pin.maths.viability import (
    ViableBox,
    braking_distance,
    check_viable,
    is_viable,
    max_viable_speed,
    required_a_max,
    stoppable_velocity,
    stopping_distance,
    validate_viability_params,
    viable_velocity_box,
)

POS_TOL = 1e-12  # rad: round-off allowance on the URDF limits
ACC_TOL = 1e-9  # rad/s^2, on |qd_k - qd_{k-1}| / dt - a_max
DEG = math.pi / 180

a_maxes = st.floats(1.0, 50.0)
dts = st.floats(1e-4, 1e-2)


def brute_braking(v: float, a: float, dt: float) -> float:
    """Hold max(v - j a dt, 0), j = 1, 2, ...: the distance covered until standing still."""
    delta = a * dt
    j = np.arange(1, int(v / delta) + 3)
    return float(dt * np.maximum(v - j * delta, 0.0).sum())


# ---------------------------------------------------------------- closed forms


@given(st.floats(0.0, 5.0), a_maxes, dts)
@settings(max_examples=200, deadline=None)
def test_braking_distance_is_the_sum_of_the_braking_steps(v, a, dt):
    d = float(braking_distance(v, a, dt))
    assert d == pytest.approx(brute_braking(v, a, dt), rel=1e-9, abs=1e-15)
    assert float(braking_distance(-v, a, dt)) == d  # the direction of motion does not matter
    assert d <= v * v / (2 * a) + 1e-15  # never more than the continuous-time distance
    assert d >= v * v / (2 * a) - v * dt / 2 - a * dt * dt  # and only O(dt) less


@given(st.floats(-0.05, 3.0), a_maxes, dts)
@settings(max_examples=200, deadline=None)
def test_stoppable_velocity_is_the_largest_command_whose_stop_fits(d, a, dt):
    v = float(stoppable_velocity(d, a, dt))
    scale = abs(d) + 1e-300
    assert float(stopping_distance(v, a, dt)) == pytest.approx(d, rel=1e-12, abs=1e-15)
    # a slightly faster command no longer fits (F is strictly increasing)
    faster = v + 1e-9 * max(abs(v), 1.0)
    assert float(stopping_distance(faster, a, dt)) > d
    # by bisection on the stopping distance (whose braking part is checked by brute force above)
    lo, hi = min(d / dt, 0.0) - 1.0, math.sqrt(2 * a * max(d, 0.0)) + a * dt + 1.0
    for _ in range(100):
        mid = 0.5 * (lo + hi)
        if float(stopping_distance(mid, a, dt)) <= d:
            lo = mid
        else:
            hi = mid
    assert v == pytest.approx(lo, rel=1e-7, abs=1e-9 * scale / dt + 1e-12)
    if d <= 0:
        assert v == pytest.approx(d / dt)


def test_stoppable_velocity_vectorised_and_unbounded():
    d = np.array([[0.0, 0.1, np.inf], [-0.01, 1.0, 2.0]])
    a = np.array([1.0, 5.0, 10.0])
    v = stoppable_velocity(d, a, 1e-3)
    assert v.shape == (2, 3)
    assert v[0, 0] == 0.0 and v[1, 0] == pytest.approx(-10.0)
    assert np.isfinite(v).all() and v[0, 2] > 1e10  # an unbounded joint: no braking bound
    assert stoppable_velocity(0.5, 2.0, 1e-2).shape == ()
    # continuous-time limit sqrt(2 a d) for d >> a dt^2
    assert float(stoppable_velocity(1.0, 2.0, 1e-4)) == pytest.approx(2.0, rel=1e-3)


@given(st.floats(0.0, 2.0), a_maxes, dts)
@settings(max_examples=200, deadline=None)
def test_max_viable_speed_inverts_the_braking_distance(d, a, dt):
    v = float(max_viable_speed(d, a, dt))
    assert float(braking_distance(v, a, dt)) == pytest.approx(d, rel=1e-12, abs=1e-15)
    q_max = 1.0
    assert is_viable(q_max - d, v * (1 - 1e-13), -10.0, q_max, a, dt)
    assert not is_viable(q_max - d, v * (1 + 1e-6) + 1e-9, -10.0, q_max, a, dt, tol=0.0)
    assert not is_viable(-q_max + d, -(v * (1 + 1e-6) + 1e-9), -q_max, 10.0, a, dt, tol=0.0)


@given(st.floats(0.01, 5.0), st.floats(0.0, 0.5), dts)
@settings(max_examples=200, deadline=None)
def test_required_a_max_is_the_smallest_that_stops(v, d, dt):
    a = required_a_max(v, d, dt)
    assert float(braking_distance(v, a, dt)) <= d + 1e-15
    assert float(braking_distance(v, a * (1 - 1e-6), dt)) > d or a * (1 - 1e-6) <= 0


def test_is_viable_exactly_when_the_hardest_braking_stays_inside():
    rng = np.random.default_rng(1)
    q_min, q_max, a, dt = -1.0, 1.0, 3.0, 1e-3
    for _ in range(300):
        q, v = rng.uniform(-1.05, 1.05), rng.uniform(-3.0, 3.0)
        # simulate the hardest braking from (q, v): velocity towards 0 by a dt per step
        x, w, inside = q, v, q_min <= q <= q_max
        while w != 0.0:
            w = math.copysign(max(abs(w) - a * dt, 0.0), w)
            x += dt * w
            inside &= q_min - 1e-12 <= x <= q_max + 1e-12
        assert bool(is_viable(q, v, q_min, q_max, a, dt)) == inside


# ---------------------------------------------------------------- start states reported


def test_check_viable_names_the_joint_and_what_to_do():
    q = np.array([0.0, 1.0 - 0.5 * DEG, 0.0])
    qd = np.array([0.5, 2.0, 0.0])
    with pytest.raises(ParameterError) as err:
        check_viable(q, qd, -1.0, 1.0, 5.0, 1e-3, names=["l_sho", "l_elb", "l_wri"])
    msg = str(err.value)
    assert "\n" not in msg
    assert "l_elb" in msg and "upper limit" in msg
    assert "lower its speed to <=" in msg and "raise a_max to >=" in msg
    # the two remedies work
    left = 0.5 * DEG
    v_ok = float(max_viable_speed(left, 5.0, 1e-3))
    assert is_viable(q[1], v_ok, -1.0, 1.0, 5.0, 1e-3)
    assert is_viable(q[1], 2.0, -1.0, 1.0, required_a_max(2.0, left, 1e-3), 1e-3)
    assert not is_viable(q, qd, -1.0, 1.0, 5.0, 1e-3)[1]
    # the lower side, default names
    with pytest.raises(ParameterError, match=r"joint 2 cannot stop before its lower limit"):
        check_viable(-q, -qd, -1.0, 1.0, 5.0, 1e-3)
    with pytest.raises(ParameterError, match=r"joint 1 starts at .* outside its URDF limits"):
        check_viable([1.1], [0.0], -1.0, 1.0, 5.0, 1e-3)
    check_viable(q, np.array([0.5, 0.1, 0.0]), -1.0, 1.0, 5.0, 1e-3)  # viable: no error


def test_validate_viability_params():
    validate_viability_params(-1.0, 1.0, 2.0, 10.0, 1e-3, nu=2.0)
    validate_viability_params(-np.inf, np.inf, 2.0, 10.0, 1e-3)  # a continuous joint
    for args, match in [
        ((-1.0, 1.0, 2.0, np.array([10.0, 0.0]), 1e-3), "joint 2 is 0 rad/s\\^2"),
        ((-1.0, 1.0, 2.0, np.inf, 1e-3), "acceleration limit"),
        ((-1.0, 1.0, -2.0, 10.0, 1e-3), "velocity limit"),
        ((1.0, -1.0, 2.0, 10.0, 1e-3), "not ordered"),
        ((-1.0, 1.0, 2.0, 10.0, 0.0), "dt"),
    ]:
        with pytest.raises(ParameterError, match=match):
            validate_viability_params(*args)
    with pytest.raises(ParameterError, match="nu"):
        validate_viability_params(-1.0, 1.0, 2.0, 10.0, 1e-2, nu=200.0)


# ---------------------------------------------------------------- the closed loop


def simulate(p: dict, policy: np.ndarray, K: int) -> dict:
    """K Euler steps with qd_k = lo + policy_k (hi - lo) (policy in [0, 1]: 0 the lower end,
    1 the upper end), checking the box every step. Returns the worst values seen."""
    n = p["q0"].size
    box = ViableBox(n)
    out = np.empty((2, n))
    q, v = p["q0"].copy(), p["qd0"].copy()
    q_min, q_max, qd_max, a_max, dt, nu = (p[k] for k in ("q_min", "q_max", "qd_max",
                                                          "a_max", "dt", "nu"))
    worst = {"order": np.inf, "over": -np.inf, "acc": -np.inf, "vel": -np.inf,
             "conceded": np.zeros(n, int), "band_over": -np.inf, "hard": -np.inf}
    for k in range(K):
        L_lo, L_hi = p["L"](k)
        lo, hi = box(q, v, L_lo, L_hi, q_min, q_max, qd_max, a_max, dt, nu, out=out)
        worst["order"] = min(worst["order"], float(np.min(hi - lo)))
        worst["hard"] = max(worst["hard"], float(np.max(box.hard_lo - lo)),
                            float(np.max(hi - box.hard_hi)))
        worst["conceded"] += box.band_conceded
        qd = np.clip(lo + policy[k] * (hi - lo), lo, hi)
        worst["acc"] = max(worst["acc"], float(np.max(np.abs(qd - v) / dt - a_max)))
        worst["vel"] = max(worst["vel"], float(np.max(np.abs(qd) - qd_max)))
        q = q + dt * qd
        v = qd
        worst["over"] = max(worst["over"], float(np.max(q - q_max)), float(np.max(q_min - q)))
        if "band_check" in p:
            L_lo, L_hi = p["L"](k + 1)
            worst["band_over"] = max(worst["band_over"], float(np.max(q - L_hi)),
                                     float(np.max(L_lo - q)))
    worst["q"], worst["v"] = q, v
    return worst


def random_policy(rng: np.random.Generator, K: int, n: int) -> np.ndarray:
    """Per joint one of: mixed (random point / lower end / upper end each step), always the
    upper end, always the lower end, bang-bang between the ends."""
    kind = rng.integers(0, 4, n)
    u = rng.random((K, n))
    ends = rng.integers(0, 2, (K, n)).astype(float)
    pick = rng.integers(0, 3, (K, n))
    mixed = np.where(pick == 2, u, pick.astype(float))
    return np.select([kind == 0, kind == 1, kind == 2], [mixed, np.ones((K, n)),
                                                         np.zeros((K, n))], ends)


def random_start(rng, n, q_min, q_max, qd_max, a_max, dt):
    """Viable starts next to a limit: within 1 deg of it, moving towards it as fast as still
    stoppable (or a random fraction of that); some 'racing' joints at the velocity limit,
    exactly as far from the limit as they need to stop."""
    upper = rng.random(n) < 0.5
    gap = rng.uniform(0.0, 1.0, n) * DEG
    gap[rng.random(n) < 0.2] = 0.0  # at the limit
    frac = np.where(rng.random(n) < 0.5, 1.0, rng.random(n))
    speed = np.minimum(qd_max, frac * max_viable_speed(gap, a_max, dt) * (1 - 1e-12))
    racing = rng.random(n) < 0.3
    v_race = np.minimum(qd_max, max_viable_speed(0.9 * (q_max - q_min), a_max, dt))
    gap = np.where(racing, braking_distance(v_race, a_max, dt), gap)
    speed = np.where(racing, v_race * (1 - 1e-12), speed)
    q0 = np.where(upper, q_max - gap, q_min + gap)
    qd0 = np.where(upper, speed, -speed)
    assert is_viable(q0, qd0, q_min, q_max, a_max, dt).all()
    return q0, qd0


def moving_limits(rng, n, K, q_min, q_max, qd_max, dt):
    """Per joint: static, fast oscillation (closing/opening at up to 10 qd_max), jumps to
    random bands every few steps, or any of these reaching beyond the URDF limits (the URDF
    guarantee must not lean on the band); always ordered."""
    kind = rng.integers(0, 3, n)
    width = q_max - q_min
    beyond = np.where(rng.random(n) < 0.4, rng.uniform(0.0, 1.0, n) * width, 0.0)
    lo_end, hi_end = q_min - beyond, q_max + beyond
    a, b = np.sort(rng.uniform(lo_end, hi_end, (2, n)), axis=0)
    omega = rng.uniform(0.5, 10.0, n) * qd_max / (0.5 * width)
    phase = rng.uniform(0, 2 * np.pi, n)
    n_jumps = K // 50 + 2
    jumps = np.sort(rng.uniform(lo_end, hi_end, (n_jumps, 2, n)), axis=1)
    period = rng.integers(1, 100, n)
    cols = np.arange(n)

    def L(k: int) -> tuple[np.ndarray, np.ndarray]:
        s = 0.5 * (1 + np.sin(omega * k * dt + phase))  # 0..1
        osc_lo = lo_end + 0.5 * (width + 2 * beyond) * s * 0.999
        osc_hi = hi_end - 0.5 * (width + 2 * beyond) * s * 0.999
        idx = np.minimum(k // period, n_jumps - 1)
        lo = np.select([kind == 0, kind == 1], [a, osc_lo], jumps[idx, 0, cols])
        hi = np.select([kind == 0, kind == 1], [b, osc_hi], jumps[idx, 1, cols])
        return lo, hi

    return L


@st.composite
def loop_case(draw):
    seed = draw(st.integers(0, 2**32 - 1))
    dt = draw(dts)
    nu = draw(st.floats(0.1, 1.0)) / dt if draw(st.booleans()) else draw(st.floats(0.1, 20.0))
    rng = np.random.default_rng(seed)
    n = 12
    q_min = rng.uniform(-3.0, -0.05, n)
    q_max = rng.uniform(0.05, 3.0, n)
    qd_max = rng.uniform(0.1, 6.0, n)
    a_max = rng.uniform(1.0, 50.0, n)
    q0, qd0 = random_start(rng, n, q_min, q_max, qd_max, a_max, dt)
    K = 2000
    return dict(q0=q0, qd0=qd0, q_min=q_min, q_max=q_max, qd_max=qd_max, a_max=a_max, dt=dt,
                nu=nu, L=moving_limits(rng, n, K, q_min, q_max, qd_max, dt),
                policy=random_policy(rng, K, n), K=K)


@given(loop_case())
@settings(max_examples=25, deadline=None)
def test_any_command_in_the_box_never_crosses_a_urdf_limit(p):
    w = simulate(p, p["policy"], p["K"])
    assert w["order"] >= 0.0  # never empty
    assert w["hard"] <= 0.0  # inside the hard box
    assert w["acc"] <= ACC_TOL  # acceleration limit
    assert w["vel"] <= 1e-12  # velocity limit
    assert w["over"] <= POS_TOL  # URDF limits
    assert is_viable(w["q"], w["v"], p["q_min"], p["q_max"], p["a_max"], p["dt"], 1e-9).all()


def test_racing_joint_needs_the_braking_term():
    """At its velocity limit, exactly as far from q_max as it needs to stop: with bounds
    (a)-(c) only (eq. 34 on the URDF limits, velocity and acceleration limits) it crosses;
    with the braking term it stops in time, even always taking the upper end of the box."""
    q_min, q_max, qd_max, a_max, dt, nu = -3.0, 3.0, 3.0, 1.0, 1e-3, 2.0
    d0 = float(braking_distance(qd_max, a_max, dt))  # 4.4985 rad
    q0, qd0 = np.array([q_max - d0]), np.array([qd_max])
    assert is_viable(q0, qd0, q_min, q_max, a_max, dt).all()
    assert not is_viable(q0 + 0.01, qd0, q_min, q_max, a_max, dt).any()  # only just
    K = 6000

    def run(braking: bool) -> tuple[float, float]:
        q, v, box, top = q0.copy(), qd0.copy(), ViableBox(1), -np.inf
        worst_acc = 0.0
        for _ in range(K):
            if braking:
                lo, hi = box(q, v, q_min, q_max, q_min, q_max, qd_max, a_max, dt, nu)
            else:  # (a)+(b) projected onto (c): the acceleration limit keeps priority
                _, z_hi = velocity_bounds(q, q_min, q_max, -qd_max, qd_max, nu)
                hi = np.clip(z_hi, v - a_max * dt, v + a_max * dt)
            qd = hi.copy()
            worst_acc = max(worst_acc, float(np.max(np.abs(qd - v))) / dt)
            q, v = q + dt * qd, qd
            top = max(top, float(q[0]))
        return top, worst_acc

    top, acc = run(braking=False)
    assert top > q_max + 0.5  # crosses by more than half a radian
    top, acc = run(braking=True)
    assert top <= q_max + POS_TOL and acc <= a_max + ACC_TOL
    assert top > q_max - 1e-6  # it uses the room it has


def test_without_acceleration_priority_eq34_breaks_the_acceleration_limit():
    """The other way round: keeping eq. (34) (which alone keeps q inside) demands a
    deceleration of nu |qd| near the limit, here 3 x a_max."""
    q_min, q_max, qd_max, a_max, dt, nu = -3.0, 3.0, 3.0, 2.0, 1e-3, 2.0
    q, v, worst = np.array([0.0]), np.array([qd_max]), 0.0
    for _ in range(4000):
        _, hi = velocity_bounds(q, q_min, q_max, -qd_max, qd_max, nu)
        worst = max(worst, float(abs(hi[0] - v[0])) / dt)
        q, v = q + dt * hi, hi
    assert worst > 2.9 * a_max


@given(st.integers(0, 2**32 - 1), dts, st.booleans())
@settings(max_examples=15, deadline=None)
def test_a_band_that_does_not_close_is_never_crossed(seed, dt, slow_nu):
    """Theorem (a): static or opening band, band-viable start -> the joint stays in the band,
    conceded or not; (b): with nu qd_max <= a_max and the start inside eq. (34)'s box up to
    a_max dt, the band is never conceded."""
    rng = np.random.default_rng(seed)
    n, K = 10, 1500
    q_min, q_max = rng.uniform(-3.0, -0.5, n), rng.uniform(0.5, 3.0, n)
    qd_max, a_max = rng.uniform(0.1, 6.0, n), rng.uniform(1.0, 50.0, n)
    nu = min(float(np.min(a_max / qd_max)), 1 / dt) if slow_nu else min(50.0, 1 / dt)
    g_lo = rng.uniform(q_min, 0.9 * q_min + 0.1 * q_max)
    g_hi = rng.uniform(0.1 * q_min + 0.9 * q_max, q_max)
    opening = rng.random(n) < 0.5
    rate = rng.uniform(0.0, 1.0, n) * qd_max

    def L(k: int) -> tuple[np.ndarray, np.ndarray]:
        grow = np.where(opening, rate * k * dt, 0.0)
        return np.maximum(g_lo - grow, q_min), np.minimum(g_hi + grow, q_max)

    q0, qd0 = random_start(rng, n, g_lo, g_hi, qd_max, a_max, dt)
    delta = a_max * dt
    if slow_nu:  # start inside eq. (34)'s box up to delta
        qd0 = np.clip(qd0, nu * (g_lo - q0) - delta, nu * (g_hi - q0) + delta)
    p = dict(q0=q0, qd0=qd0, q_min=q_min, q_max=q_max, qd_max=qd_max, a_max=a_max, dt=dt,
             nu=nu, L=L, band_check=True)
    w = simulate(p, random_policy(rng, K, n), K)
    assert w["order"] >= 0 and w["acc"] <= ACC_TOL and w["over"] <= POS_TOL
    assert w["band_over"] <= POS_TOL
    if slow_nu:
        assert w["conceded"].sum() == 0


def test_a_band_closing_faster_than_the_joint_can_brake_is_conceded_not_the_urdf_limit():
    """The upper band edge sweeps down past a joint racing up at 3 rad/s with a_max = 1: the
    box points as far towards the band as allowed (hardest braking), the flag is raised, and
    q_max is not crossed. It stops at 2.6 rad after 3 s of braking, then returns to the band."""
    q_min, q_max, qd_max, a_max, dt, nu = -3.0, 3.0, 3.0, 1.0, 1e-3, 2.0
    q, v = np.array([-2.0]), np.array([qd_max])  # viable: D(3) = 4.4985 rad < 5 rad
    assert is_viable(q, v, q_min, q_max, a_max, dt).all()
    box, conceded, top = ViableBox(1), 0, -np.inf
    for k in range(12000):
        L_hi = max(q_max - 10.0 * k * dt, 0.0)  # closes at 10 rad/s down to 0
        lo, hi = box(q, v, np.array([q_min]), np.array([L_hi]), q_min, q_max, qd_max, a_max,
                     dt, nu)
        if box.band_conceded[0]:
            conceded += 1
            assert lo[0] == hi[0] == pytest.approx(v[0] - a_max * dt)  # hardest braking
        assert abs(hi[0] - v[0]) <= a_max * dt * (1 + 1e-12)
        q, v = q + dt * hi, hi.copy()
        top = max(top, float(q[0]))
    assert conceded > 100
    assert top <= q_max
    assert abs(q[0]) < 1e-3 and abs(v[0]) < 1e-2  # back at the band (L+ = 0) in the end


@given(st.integers(0, 2**32 - 1), dts)
@settings(max_examples=30, deadline=None)
def test_ordered_and_acceleration_limited_for_any_state(seed, dt):
    """Outside the guarantee's conditions -- postures outside the URDF limits, non-viable or
    too fast velocities, crossed bands, unbounded joints -- the box is still ordered, inside
    [qd_prev - a_max dt, qd_prev + a_max dt], and equal to the free function's."""
    rng = np.random.default_rng(seed)
    n = 64
    q_min, q_max = rng.uniform(-3.0, 0.0, n), rng.uniform(0.0, 3.0, n)
    q_min[:4], q_max[:4] = -np.inf, np.inf
    q = rng.uniform(-4.0, 4.0, n)
    qd_max = rng.uniform(0.0, 6.0, n)
    v = rng.uniform(-10.0, 10.0, n)
    a = rng.uniform(1.0, 50.0, n)
    L = rng.uniform(-4.0, 4.0, (2, n))  # crossed half of the time
    L[:, 4:8] = [[-np.inf] * 4, [np.inf] * 4]
    box = ViableBox(n)
    lo, hi = box(q, v, L[0], L[1], q_min, q_max, qd_max, a, dt, 2.0)
    assert np.isfinite(lo).all() and np.isfinite(hi).all()
    assert (lo <= hi).all()
    assert (lo >= v - a * dt - 1e-12).all() and (hi <= v + a * dt + 1e-12).all()
    lo2, hi2 = viable_velocity_box(q, v, L[0], L[1], q_min, q_max, qd_max, a, dt, 2.0)
    assert np.array_equal(lo, lo2) and np.array_equal(hi, hi2)


def test_in_place_without_allocation():
    n = 1000
    rng = np.random.default_rng(0)
    q, v = rng.uniform(-1, 1, n), rng.uniform(-1, 1, n)
    L_lo, L_hi = np.full(n, -0.5), np.full(n, 0.5)
    q_min, q_max, qd_max, a_max = np.full(n, -1.0), np.full(n, 1.0), np.full(n, 2.0), 10.0
    box, out = ViableBox(n), np.empty((2, n))
    res = viable_velocity_box(q, v, L_lo, L_hi, q_min, q_max, qd_max, a_max, 1e-3, 2.0, out=out,
                              box=box)
    assert res[0].base is out and res[1].base is out
    tracemalloc.start()
    for _ in range(5):
        box(q, v, L_lo, L_hi, q_min, q_max, qd_max, a_max, 1e-3, 2.0, out=out)
    _, peak = tracemalloc.get_traced_memory()
    tracemalloc.stop()
    assert peak < 8 * n  # no temporary array of n floats
    # a tuple out works too, and the fresh-array form agrees
    lo, hi = np.empty(n), np.empty(n)
    box(q, v, L_lo, L_hi, q_min, q_max, qd_max, a_max, 1e-3, 2.0, out=(lo, hi))
    assert np.array_equal(lo, out[0]) and np.array_equal(hi, out[1])

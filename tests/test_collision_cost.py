"""The crossing's costly paths made cheaper without changing a command (issue 31): the relaxed
QPs solved in place on their own buffers give what DAQP's copying path gives, bit for bit, their
cost (``penalised_cost``, compiled) is the relaxed QP's, and ``verify_scan`` (the collision
limit's verdict on its candidates, compiled) is the Python loop it replaced.

Real parts: Baxter's URDF with Pinocchio and coal, real DAQP solves, no mocks. Nothing here is
timed (the speed is ``mgddf bench --collision``'s)."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from mgddf_pin.commands.bench import crossing_setup
from mgddf_pin.maths.kernels import penalised_cost
from mgddf_pin.step.compiled.collision_pairs import W_D, W_WIDTH, verify_scan
from mgddf_pin.step.controller import Controller
from mgddf_pin.step.solvers import StepProblem, make_solver


def test_relaxed_in_place_solves_equal_the_copying_path():
    """Every relaxed solve of the Baxter crossing (hundreds, with verify's re-solves), replayed
    through a fresh DAQP solver on copies of each problem (a new Hessian object when the
    Hessian changed, as ``DAQPSolver.solve`` is meant to be fed): the same ``x`` bit for bit,
    the same iterations and verdicts. Python's solves only: the fused kernel's relaxation is
    kept off here (its solves are the same calls; ``tests/test_fused.py`` compares its
    commands with these, bit for bit)."""
    s = crossing_setup("baxter")
    cfg = replace(s.config, collision=True, solver="daqp")
    ctrl = Controller(s.robot, s.goal_lower, s.goal_upper, cfg, duration=s.duration)
    ctrl._bind_relaxed = lambda fs, qps: None  # (every relaxed solve through qp.solve)
    ctrl.reset(s.q0)
    calls = []
    for qp in ctrl._relaxed_qps():
        solve, p = qp.solve, qp.solve.problem

        def record(H_new, solve=solve, p=p):
            x, converged, iterations = solve(H_new)
            copy = StepProblem(p.M.copy(), p.c.copy(), p.A.copy(), p.b.copy(), p.lb.copy(),
                               p.ub.copy(), p.C.copy(), p.l.copy(), p.u.copy())
            calls.append((H_new, copy, x.copy(), converged, iterations))
            return x, converged, iterations

        qp.solve = record
    dt, n = cfg.dt, s.robot.n
    K = int(round(s.duration / dt))
    P, V = s.path.sample(np.arange(K) * dt)
    q, qd = s.q0.copy(), np.empty(n)
    for k in range(K):
        ctrl.step(k * dt, q, P[k], V[k], out=qd)
        q += dt * qd
    assert ctrl.counters.relaxed_steps > 500
    assert len(calls) > ctrl.counters.relaxed_steps  # verify's re-solves among them
    shadow = make_solver("daqp", iter_limit=1000)
    M = None
    for H_new, p, x, converged, iterations in calls:
        if H_new or M is None:
            M = p.M
        res = shadow.solve(replace(p, M=M))  # the same Hessian object when it did not change
        assert res.converged == converged and res.iterations == iterations
        assert np.array_equal(res.x.view(np.int64), x.view(np.int64))


def _reference(count, d_s, tol, W, vdue, lower):
    """The Python loop ``verify_scan`` replaced: ``(failed rows by distance, lowest)``."""
    failed, lowest = [], math.inf
    for j in range(count):
        d = float(W[j, W_D])
        if d <= -1.0:
            continue
        target = min(d_s, lower[int(vdue[j])])
        if d < target - tol:
            failed.append((d, j))
        elif d < lowest:
            lowest = d
    failed.sort(key=lambda e: e[0])
    return [j for _d, j in failed], lowest


@settings(max_examples=300, deadline=None, derandomize=True)
@given(data=st.data(), count=st.integers(0, 12), P=st.integers(1, 8))
def test_verify_scan_is_the_loop_it_replaced(data, count, P):
    """Random candidates (ties, NaNs for coal, coal's failed -1.8e308, pairs that started
    closer than d_s): NaN rows are handed back first; then the failed rows in distance order
    (stable) and the smallest passing distance are the Python loop's."""
    d_s, tol = 0.01, 1e-9
    near = st.sampled_from([d_s - 2e-9, d_s - 1e-9, d_s - 5e-10, d_s, d_s + 1e-9, 0.005,
                            0.02, -0.001, -1.8e308])
    W = np.zeros((max(count, 1), W_WIDTH))
    for j in range(count):
        W[j, W_D] = data.draw(st.one_of(near, st.floats(-0.01, 0.05)))
    vdue = np.array([data.draw(st.integers(0, P - 1)) for _ in range(max(count, 1))],
                    np.int64)
    lower = np.array([data.draw(st.one_of(st.just(math.inf), st.floats(0.0, 0.05), near))
                      for _ in range(P)])
    nan_rows = [j for j in range(count) if data.draw(st.booleans(), label="nan") and j % 3 == 0]
    W_nan = W.copy()
    W_nan[nan_rows, W_D] = math.nan
    idx, lowest = np.zeros(max(count, 1), np.int64), np.zeros(1)
    got = verify_scan(count, d_s, tol, W_nan, vdue, lower, idx, lowest)
    if nan_rows:
        assert got == -len(nan_rows) and idx[:len(nan_rows)].tolist() == nan_rows
    got = verify_scan(count, d_s, tol, W, vdue, lower, idx, lowest)
    failed, low = _reference(count, d_s, tol, W, vdue, lower)
    assert got == len(failed) and idx[:got].tolist() == failed
    if not failed:
        assert lowest[0] == low


@settings(max_examples=60, deadline=None, derandomize=True)
@given(seed=st.integers(0, 2**31 - 1), n=st.integers(1, 16), sizes=st.lists(
    st.integers(0, 6), min_size=1, max_size=3), w=st.sampled_from([1.0, 1e3, 1e6]))
def test_penalised_cost_is_the_relaxed_qps_cost(seed, n, sizes, w):
    """``penalised_cost`` (the relaxed QP's Hessian and linear term) is ``(H + w sum A_k^T
    A_k) s`` and ``(g - w sum A_k^T b_k) s`` to rounding, on random blocks of random rows, and
    its Hessian is exactly symmetric."""
    rng = np.random.default_rng(seed)
    m = sum(sizes) + 2
    A, b = rng.normal(size=(m, n)), rng.normal(size=m)
    M = rng.normal(size=(n, n))
    H, g = M @ M.T + np.eye(n), rng.normal(size=n)
    starts = np.cumsum([1, *sizes])  # row 0 and the last row stay out
    blocks = np.array([(starts[k], starts[k] + sizes[k]) for k in range(len(sizes))],
                      np.int64).reshape(-1, 2)
    scale = 1.0 / math.sqrt(1.0 + w)
    H_out, g_out = np.zeros((n, n)), np.zeros(n)
    penalised_cost(H, g, A, b, blocks, w, scale, H_out, g_out)
    H_ref, g_ref = H.copy(), g.copy()
    for r0, r1 in blocks:
        H_ref += w * A[r0:r1].T @ A[r0:r1]
        g_ref -= w * A[r0:r1].T @ b[r0:r1]
    H_ref *= scale
    g_ref *= scale
    assert np.allclose(H_out, H_ref, rtol=1e-12, atol=1e-12 * np.abs(H_ref).max())
    assert np.allclose(g_out, g_ref, rtol=1e-12, atol=1e-12 * max(np.abs(g_ref).max(), 1.0))
    assert np.array_equal(H_out, H_out.T)

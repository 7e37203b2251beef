"""The Farkas certificate that lets a relaxed stretch skip its hard solves
(``kernels.farkas_infeasible``, ``kernels.relaxed_certificate``, ``Controller._solve_with``).

Real parts: DAQP (our workspace) decides feasibility; the crossings run the real controller.
Soundness is tried on the boundary: a system moved by bisection to where DAQP stops solving
it, and any point DAQP returns loosens the proof's tolerance by its own violation."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from mgddf_pin.maths.kernels import farkas_infeasible, relaxed_certificate
from mgddf_pin.step.controller import Controller
from mgddf_pin.step.solvers.daqp_workspace import DAQPWorkspace, equality_sense

W = 1e6  # the relaxation's penalty weight (PlannerConfig.relax_weight)
TOL = 1e-9  # DAQP's primal tolerance (DAQPSolver's default)


def _system(seed: int, by_row: bool = False):
    """A random ``A x = b(t)``, ``C x >= l``, ``lo <= x <= hi`` (n up to 8, m up to 6, k up to
    6 rows): feasible at ``t = 0`` (``b = A x0`` with ``x0`` in the box, ``l`` under ``C x0``),
    its target moved out of the box as ``t`` grows to 1. ``by_row``: ``A`` square, the box
    wide, and the first row cutting the target off instead (``C x >= l`` is what fails, as
    the dampers against the hands' task)."""
    rng = np.random.default_rng(seed)
    n = int(rng.integers(2, 9))
    m = n if by_row else int(rng.integers(1, min(n, 6) + 1))
    k = int(rng.integers(1 if by_row else 0, 7))
    A, C = rng.normal(size=(m, n)), rng.normal(size=(k, n))
    half = rng.uniform(0.5, 2.0, n)
    x0 = rng.uniform(-1.0, 1.0, n) * half
    v = rng.normal(size=n) * rng.uniform(1.0, 10.0)
    if by_row:  # the target x0 + t v inside the box; row 0 forbids going far along v
        half = half + 2.0 * np.abs(v)
        C[0] = -v / np.linalg.norm(v)
    l = C @ x0 - rng.uniform(0.0, 0.2, k)
    return A, C, l, -half, half, (lambda t: A @ (x0 + t * v))


def _solve(A, b, C, l, lo, hi, w: float | None):
    """DAQP on the hard QP (``w`` None: min 1/2 |x|^2 subject to every row) or the relaxed one
    (``A x = b`` into the penalty ``w/2 |A x - b|^2``, scaled by ``1 / sqrt(1 + w)`` as
    ``_RelaxedQP``); ``(solved, x, lam)``."""
    n, m, k = A.shape[1], A.shape[0], C.shape[0]
    if w is None:
        H, f = np.eye(n), np.zeros(n)
        rows = np.vstack([A, C])
        bu = np.concatenate([hi, b, np.full(k, 1e30)])
        bl = np.concatenate([lo, b, l])
        sense = equality_sense(n, m, k)
    else:
        s = 1.0 / math.sqrt(1.0 + w)
        H, f = (np.eye(n) + w * A.T @ A) * s, -w * (A.T @ b) * s
        rows = C
        bu, bl = np.concatenate([hi, np.full(k, 1e30)]), np.concatenate([lo, l])
        sense = equality_sense(n, 0, k)
    ws = DAQPWorkspace(H, f, rows, bu, bl, sense, primal_tol=TOL)
    flag, _ = ws.solve()
    return flag > 0, ws.x.copy(), ws.lam.copy()


def _candidate(A, b, C, l, lo, hi):
    """``relaxed_certificate`` from the relaxed QP's DAQP solve (None: not solved)."""
    n, m, k = A.shape[1], A.shape[0], C.shape[0]
    solved, x, lam = _solve(A, b, C, l, lo, hi, W)
    if not solved:
        return None
    y, mu = np.zeros(m), np.zeros(k)
    relaxed_certificate(A, b, x, lam[n:n + k], W / math.sqrt(1.0 + W), y, mu)
    return y, mu


def _violation(A, b, C, l, lo, hi, x) -> float:
    """How far ``x`` is from meeting every constraint (the largest excess)."""
    parts = [np.abs(A @ x - b), np.maximum(lo - x, 0.0), np.maximum(x - hi, 0.0)]
    if C.shape[0]:
        parts.append(np.maximum(l - C @ x, 0.0))
    return float(max(p.max() for p in parts))


@settings(max_examples=150, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), by_row=st.booleans())
def test_a_certificate_never_proves_a_solvable_system_infeasible(seed, by_row):
    """On the boundary: the target moved (bisection on ``t``) to where DAQP stops solving the
    hard QP. Wherever DAQP returns a point, the certificate made at ``t = 1`` (and the one made
    at the boundary) proves nothing with the tolerance that point's violation needs; at
    ``t = 0`` (exactly feasible) nothing either. And where a certificate proves ``t``
    infeasible, DAQP does not solve it."""
    A, C, l, lo, hi, b = _system(seed, by_row)
    cands = [c for c in (_candidate(A, b(1.0), C, l, lo, hi),) if c is not None]
    if not cands:
        return
    assert not any(farkas_infeasible(A, b(0.0), C, l, lo, hi, y, mu, 0.0) for y, mu in cands)
    solved1, _, _ = _solve(A, b(1.0), C, l, lo, hi, None)
    if solved1:
        return
    t_in, t_out = 0.0, 1.0  # solved at t_in, not at t_out
    for _ in range(40):
        t = 0.5 * (t_in + t_out)
        if _solve(A, b(t), C, l, lo, hi, None)[0]:
            t_in = t
        else:
            t_out = t
    more = _candidate(A, b(t_out), C, l, lo, hi)
    if more is not None:
        cands.append(more)
    for t in (t_in, t_out, 0.5 * (t_in + t_out), 1.0):
        bt = b(t)
        solved, x, _ = _solve(A, bt, C, l, lo, hi, None)
        for y, mu in cands:
            if solved:  # x meets the system loosened by its violation: no proof may hold
                tol = max(TOL, _violation(A, bt, C, l, lo, hi, x))
                assert not farkas_infeasible(A, bt, C, l, lo, hi, y, mu, tol), (t, tol)
            elif farkas_infeasible(A, bt, C, l, lo, hi, y, mu, TOL):
                assert not solved


@pytest.mark.parametrize("by_row", [False, True])
def test_relaxed_solves_certify_clearly_infeasible_systems(by_row):
    """Not vacuous: the relaxed solve's candidate proves most of the systems whose target is
    far out of reach (of the box, or of a row) infeasible (DAQP agrees each time)."""
    proved = tried = 0
    for seed in range(200):
        A, C, l, lo, hi, b = _system(seed, by_row)
        b1 = b(1.0)
        if _solve(A, b1, C, l, lo, hi, None)[0]:
            continue
        cand = _candidate(A, b1, C, l, lo, hi)
        tried += 1
        if cand is not None and farkas_infeasible(A, b1, C, l, lo, hi, *cand, TOL):
            proved += 1
    assert tried > 50
    assert proved >= 0.8 * tried, (proved, tried)


def test_non_finite_numbers_prove_nothing():
    A, C, l, lo, hi, b = _system(3)
    y, mu = np.ones(A.shape[0]), np.ones(C.shape[0])
    for bad in (math.nan, math.inf):
        yb = y.copy()
        yb[0] = bad
        assert not farkas_infeasible(A, b(1.0), C, l, lo, hi, yb, mu, TOL)


@pytest.mark.parametrize("name", ["baxter", "talos"])
def test_certified_crossings_give_the_same_commands(name):
    """The crossings' relaxed stretches skip their hard solves (all but the first few
    relaxed steps), kernel and interpreted alike, and every command is the one a controller
    that always makes the hard solve gives, bit for bit."""
    from mgddf_pin.commands import bench

    s = bench.crossing_setup(name)
    runs = []
    for compiled, certify in ((True, True), (False, True), (True, False)):
        cfg = replace(s.config, collision=True, solver="daqp", compiled=compiled)
        ctrl = Controller(s.robot, s.goal_lower, s.goal_upper, cfg, duration=s.duration)
        ctrl.reset(s.q0)
        if not certify:
            ctrl._cert_tol = None  # (no certificate made or tested: every hard QP solved)
        dt, q = cfg.dt, s.q0.copy()
        K = int(round(s.duration / dt))
        P, V = s.path.sample(np.arange(K) * dt)
        Q = np.empty((K, s.robot.n))
        for k in range(K):
            q = q + dt * ctrl.step(k * dt, q, P[k], V[k])
            Q[k] = q
        relaxed = ctrl.counters.relaxed_steps
        runs.append(Q)
        if certify:
            assert relaxed > 500 and ctrl.certified_steps >= 0.95 * relaxed, (
                relaxed, ctrl.certified_steps)
        else:
            assert ctrl.certified_steps == 0
    assert np.array_equal(runs[0], runs[1])
    assert np.array_equal(runs[0], runs[2])

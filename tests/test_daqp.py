"""The DAQP backend: the ProxSuite trajectory to 1e-6 rad (MVN, RMP), KKT-exact step QPs, and
its relaxation and budget paths."""

from __future__ import annotations

import numpy as np
import pytest

from mgddf_pin.planner import Planner, PlannerConfig
from mgddf_pin.solvers import StepProblem, make_solver
from mgddf_pin.tasks import HandPath


@pytest.mark.parametrize("scheme", ["mvn", "rmp"])
def test_daqp_plans_the_proxsuite_ball_catch(setup, scheme):
    robot, q0, path, gl, gu = setup
    prox = Planner(robot, gl, gu, PlannerConfig(scheme=scheme)).run(path, q0)
    daqp = Planner(robot, gl, gu, PlannerConfig(scheme=scheme, solver="daqp")).run(path, q0)
    np.testing.assert_allclose(daqp.q, prox.q, rtol=0, atol=1e-6)
    m = daqp.metrics()
    assert m.max_limit_excess_deg == 0 and m.max_band_excess_deg == 0 and m.relaxed_steps == 0


def test_daqp_solves_the_mke_step_qps_exactly(setup):
    """MKE's inertia Hessian is badly conditioned: ProxQP's answers are loose (README, Solvers);
    DAQP's active-set solutions meet the KKT conditions to round-off."""
    robot, q0, path, gl, gu = setup
    log: list[StepProblem] = []
    Planner(robot, gl, gu, PlannerConfig(scheme="mke")).run(path, q0, duration=2.0,
                                                             problem_log=log)
    solver = make_solver("daqp")
    worst = 0.0
    for p in log[::20]:
        res = solver.solve(p)
        assert res.converged
        worst = max(worst, p.kkt_residual(res.x, res.y, res.z))  # ProxSuite's signs
    assert worst < 1e-7


@pytest.mark.parametrize("layout", [True, False])
def test_daqp_bind_solves_what_solve_solves(setup, layout):
    """``bind``'s in-place solve, on the recorded ball-catch QPs written into one problem's
    buffers, against a fresh ``solve`` of each: with the controller's shared layout (rows,
    bounds) and without it (each step copied into DAQP's own buffers)."""
    robot, q0, path, gl, gu = setup
    log: list[StepProblem] = []
    Planner(robot, gl, gu, PlannerConfig(solver="daqp")).run(path, q0, duration=1.0,
                                                             problem_log=log)
    p0 = log[0]
    n, m = p0.n, p0.m
    rows, bounds = np.zeros((m, n)), np.zeros((2, n + m))
    if layout:
        A, b, lb, ub = rows, bounds[1, n:], bounds[0, :n], bounds[1, :n]
        buf = StepProblem(p0.M.copy(), p0.c.copy(), A, b, lb, ub, rows=rows, bounds=bounds)
    else:
        buf = StepProblem(p0.M.copy(), p0.c.copy(), np.zeros((m, n)), np.zeros(m),
                          np.zeros(n), np.zeros(n))
    buf.A[...], buf.b[...], buf.lb[...], buf.ub[...] = p0.A, p0.b, p0.lb, p0.ub
    solver, fresh = make_solver("daqp"), make_solver("daqp")
    solver.solve(buf)
    fast = solver.bind(buf)
    for p in log[1::25]:
        buf.A[...], buf.b[...], buf.lb[...], buf.ub[...] = p.A, p.b, p.lb, p.ub
        x, solved, _ = fast(False, False)
        assert solved
        fresh.reset()
        x_ref = fresh.solve(p).x
        np.testing.assert_allclose(x, x_ref, rtol=0, atol=1e-9)
        # a lower bound alone raised onto the solution's free side (``bind`` sends the upper
        # bounds each step and reads the lower ones through DAQP's pointer): obeyed
        j = int(np.argmax(p.ub - x_ref))
        raised = p.lb.copy()
        raised[j] = x_ref[j] + 0.5 * (p.ub[j] - x_ref[j])
        buf.lb[...] = raised
        x, solved, _ = fast(False, False)
        fresh.reset()
        ref = fresh.solve(StepProblem(p.M, p.c, p.A, p.b, raised, p.ub))
        assert solved and ref.converged and x[j] >= raised[j] - 1e-9
        np.testing.assert_allclose(x, ref.x, rtol=0, atol=1e-9)


def test_daqp_relaxes_an_unreachable_target(setup):
    robot, q0, _path, gl, gu = setup
    start = robot.hand_positions(q0)
    far = start + np.array([[1.5, 1.5, 1.5], [1.5, -1.5, 1.5]])
    path = HandPath(np.array([0.0, 0.05]), np.stack([start, far]))
    traj = Planner(robot, gl, gu, PlannerConfig(solver="daqp")).run(path, q0, duration=0.06)
    m = traj.metrics()
    assert m.relaxed_steps > 0 and m.max_limit_excess_deg == 0 and m.budget_hits == 0

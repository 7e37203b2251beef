"""The DAQP backend: the ProxSuite trajectory to 1e-6 rad (MVN, RMP), KKT-exact step QPs, and
its relaxation and budget paths."""

from __future__ import annotations

import numpy as np
import pytest

from mgddf_pin.loops.planner import Planner, PlannerConfig
from mgddf_pin.maths.hand_paths import HandPath
from mgddf_pin.step.solvers import StepProblem, make_solver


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


def _qp(rng, n=14, me=6):
    """A random strictly convex QP with ``me`` equality rows and a box around 0."""
    R = rng.standard_normal((n, n))
    H = R @ R.T + n * np.eye(n)
    f = 30.0 * rng.standard_normal(n)  # pushes the optimum onto the box
    A = rng.standard_normal((me, n))
    b = 0.1 * rng.standard_normal(me)
    lower, upper = np.concatenate([-np.ones(n), b]), np.concatenate([np.ones(n), b])
    sense = np.zeros(n + me, dtype=np.intc)
    sense[n:] = 5
    return H, f, A, upper, lower, sense


def test_daqp_workspace_solves_what_daqp_model_solves():
    """The C workspace against DAQP's own Cython interface on 40 updates of one QP (new rows,
    bounds, linear term; a new Hessian every 10th), warm-started on both sides: the same x,
    multipliers and iteration counts."""
    import daqp

    from mgddf_pin.step.solvers.daqp_workspace import (
        UPDATE_D,
        UPDATE_M,
        UPDATE_RINV,
        UPDATE_V,
        DAQPWorkspace,
    )

    rng = np.random.default_rng(3)
    H, f, A, upper, lower, sense = _qp(rng)
    ws = DAQPWorkspace(H, f, A, upper, lower, sense, primal_tol=1e-9)
    model = daqp.Model()
    model.setup(H, f, A, upper, lower, sense)
    s = model.settings
    s["primal_tol"] = 1e-9
    model.settings = s
    assert ws.setup_flag >= 0 and ws.settings.primal_tol == 1e-9
    active = 0
    for k in range(40):
        if k:
            A += 0.05 * rng.standard_normal(A.shape)
            f[...] = 30.0 * rng.standard_normal(f.size)
            lower[:14] = -0.2 - 0.1 * rng.random(14)  # tight: some bounds active
            upper[:14] = 0.2 + 0.1 * rng.random(14)
            lower[14:] = upper[14:] = 0.1 * rng.standard_normal(6)
            mask = UPDATE_D | UPDATE_M | UPDATE_V
            if k % 10 == 0:
                H += 0.1 * np.eye(14)
                mask |= UPDATE_RINV
            assert ws.update(mask) >= 0
            model.update(H if k % 10 == 0 else None, f, A, upper, lower)
        flag, iterations = ws.solve()
        x, _fval, flag_ref, info = model.solve()
        assert flag == flag_ref == 1 and iterations == info["iterations"]
        np.testing.assert_allclose(ws.x, x, rtol=0, atol=1e-12)
        np.testing.assert_allclose(ws.lam, info["lam"], rtol=0, atol=1e-12)
        active += int(np.sum(np.abs(ws.lam[:14]) > 0))
    assert active > 0  # the box was met, not only the equality rows


def test_daqp_workspace_refuses_arrays_it_cannot_read():
    from mgddf_pin.exceptions import SolverError
    from mgddf_pin.step.solvers.daqp_workspace import DAQPWorkspace

    H, f, A, upper, lower, sense = _qp(np.random.default_rng(0))
    for bad, needle in ((dict(A=np.asfortranarray(A)), "A must be a C-contiguous"),
                        (dict(f=f.astype(np.float32)), "f must be a C-contiguous float64"),
                        (dict(upper=upper[:-1]), "bupper must be"),
                        (dict(sense=sense.astype(np.int64)), "sense must be a C-contiguous int")):
        args = dict(H=H, f=f, A=A, upper=upper, lower=lower, sense=sense) | bad
        with pytest.raises(SolverError, match=needle):
            DAQPWorkspace(args["H"], args["f"], args["A"], args["upper"], args["lower"],
                          args["sense"])
    ws = DAQPWorkspace(H, f, A, upper, lower, sense)
    with pytest.raises(SolverError, match="A must be"):
        ws.point(A=A[:, :5])
    import copy
    import pickle

    with pytest.raises(SolverError, match="cannot be copied or pickled"):
        copy.deepcopy(ws)
    with pytest.raises(SolverError, match="cannot be copied or pickled"):
        pickle.dumps(ws)


def _last_step_qp(setup, duration: float) -> StepProblem:
    """The last step QP of a DAQP ball catch of ``duration`` [s]."""
    robot, q0, path, gl, gu = setup
    log: list[StepProblem] = []
    Planner(robot, gl, gu, PlannerConfig(solver="daqp")).run(path, q0, duration=duration,
                                                             problem_log=log)
    return log[-1]


def _in_controller_layout(p: StepProblem) -> StepProblem:
    """A copy of ``p`` in the controller's layout (``rows``; ``bounds`` = [[lb | b], [ub | b]]
    with b in the upper row), the one ``DAQPSolver.bind`` reads in place."""
    n, m = p.n, p.m
    rows, bounds = p.A.copy(), np.zeros((2, n + m))
    buf = StepProblem(p.M.copy(), p.c.copy(), rows, bounds[1, n:], bounds[0, :n],
                      bounds[1, :n], rows=rows, bounds=bounds)
    buf.b[...], buf.lb[...], buf.ub[...] = p.b, p.lb, p.ub
    return buf


def test_daqp_bound_solve_reports_inconsistent_bounds(setup):
    """A box with lo > hi makes DAQP's update fail: the bound solve reports it unsolved (the
    controller then relaxes or falls back), and solves again once the box is consistent."""
    p0 = _last_step_qp(setup, 0.01)
    buf = _in_controller_layout(p0)
    solver = make_solver("daqp")
    x_ref = solver.solve(buf).x.copy()
    fast = solver.bind(buf)
    buf.lb[3] = buf.ub[3] + 0.1
    _x, solved, _ = fast(False, False)
    assert not solved
    buf.lb[3] = p0.lb[3]
    x, solved, _ = fast(False, False)
    assert solved
    np.testing.assert_allclose(x, x_ref, rtol=0, atol=1e-9)


def test_daqp_refused_setup_is_not_converged():
    """A negative-definite Hessian: DAQP's setup refuses it, the solve reports not converged."""
    n = 4
    p = StepProblem(-np.eye(n), np.zeros(n), np.zeros((0, n)), np.zeros(0), -np.ones(n),
                    np.ones(n))
    res = make_solver("daqp").solve(p)
    assert not res.converged and np.isnan(res.x).all()
    from mgddf_pin.exceptions import SolverError
    from mgddf_pin.step.solvers.daqp_workspace import DAQPWorkspace

    ws = DAQPWorkspace(-np.eye(n), np.zeros(n), np.zeros((0, n)), np.ones(n), -np.ones(n),
                       np.zeros(n, np.intc))
    assert ws.setup_flag < 0 and ws.settings is None
    for call in (ws.solve, ws.calls, lambda: ws.update(8)):
        with pytest.raises(SolverError, match="set-up was refused"):
            call()


def test_daqp_workspace_settings_reach_the_solver():
    """The settings written through the located pointer are the ones DAQP uses: an iteration
    cap of 1 stops a solve that needs more, with DAQP's own flag for it (as daqp.Model's)."""
    import daqp

    from mgddf_pin.step.solvers.daqp_workspace import DAQPWorkspace

    H, f, A, upper, lower, sense = _qp(np.random.default_rng(5))
    lower[:14], upper[:14] = -0.05, 0.05  # many active bounds: several iterations
    full = DAQPWorkspace(H, f, A, upper, lower, sense)
    flag, iterations = full.solve()
    assert flag == 1 and iterations > 1
    capped = DAQPWorkspace(H, f, A, upper, lower, sense, iter_limit=1)
    model = daqp.Model()
    model.setup(H, f, A, upper, lower, sense)
    s = model.settings
    s["iter_limit"] = 1
    model.settings = s
    flag, _ = capped.solve()
    assert flag < 0 and flag == model.solve()[2]


def test_daqp_bound_solve_outlives_a_reset(setup):
    """``reset`` drops the solver's workspaces; a solve bound before it keeps its own alive
    (it calls DAQP on the workspace's addresses): still the same answers, no freed memory."""
    import gc

    p0 = _last_step_qp(setup, 0.02)
    buf = _in_controller_layout(p0)
    solver = make_solver("daqp")
    x_ref = solver.solve(buf).x.copy()
    fast = solver.bind(buf)
    solver.reset()
    gc.collect()
    np.zeros((64, 1024))  # reuse of freed memory would show here
    x, solved, _ = fast(False, False)
    assert solved
    np.testing.assert_allclose(x, x_ref, rtol=0, atol=1e-9)

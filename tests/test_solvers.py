"""Tests of the step-QP solvers: ``lvi`` and ``rnn`` against the ProxSuite reference.

The derived primal-dual form (see ``mgddf_pin/step/solvers/lvi.py``): ``d = [x; lam]``,
``Gamma = [[M, -A^T], [A, 0]]``, ``q = [c; -b]``, ``y = -lam`` in the ``base`` convention
``M x + c + A^T y + z = 0``.

The ProxSuite reference is solved cold (``reset()`` before each problem) on unrelated random
problems: warm-started from the solution of an unrelated problem, ProxQP 0.8 sometimes reports a
feasible problem primal infeasible.
"""

from __future__ import annotations

import functools
from pathlib import Path

import numpy as np
import pytest

from mgddf_pin.exceptions import SolverError
from mgddf_pin.step.solvers import SolverResult, StepProblem, available_solvers, make_solver
from mgddf_pin.step.solvers.lvi import LVISolver, lvi_system, projection_residual
from mgddf_pin.step.solvers.proxsuite_ import ProxSuiteSolver
from mgddf_pin.step.solvers.rnn import RNNSolver

N = 14
REL_TOL = 1e-6  # ||x - x_ref|| <= REL_TOL * max(1, ||x_ref||)
ITERATIVE = ("lvi", "rnn")
ALL = ("proxsuite", "daqp", "lvi", "rnn")
URDF = Path(__file__).resolve().parent.parent / "robots" / "humanoid_upper_body.urdf"


# ------------------------------------------------------------------ helpers
def _random_qp(seed: int, m: int = 6, n: int = N) -> StepProblem:
    """A strictly convex QP, feasible by construction, with several active bounds.

    ``M = G G^T / n + 0.1 I`` (condition ~30), ``A`` (m, n) Gaussian, box ``[-u1, u2]`` with
    ``u`` in [0.2, 2] rad/s, ``b = A x0`` with ``x0`` strictly inside the box, and a large
    random ``c`` that pushes the unconstrained minimiser out of the box.
    """
    rng = np.random.default_rng(seed)
    G = rng.standard_normal((n, n))
    M = G @ G.T / n + 0.1 * np.eye(n)
    A = 0.5 * rng.standard_normal((m, n))
    lb = -rng.uniform(0.2, 2.0, n)
    ub = rng.uniform(0.2, 2.0, n)
    x0 = lb + (ub - lb) * rng.uniform(0.2, 0.8, n)
    c = 3.0 * rng.standard_normal(n)
    return StepProblem(M, c, A, A @ x0, lb, ub)


def _reference(problem: StepProblem) -> SolverResult:
    ref = ProxSuiteSolver()
    res = ref.solve(problem)
    assert res.converged, "reference ProxSuite solve failed on a feasible problem"
    return res


def _rel_err(x: np.ndarray, x_ref: np.ndarray) -> float:
    return float(np.linalg.norm(x - x_ref) / max(1.0, np.linalg.norm(x_ref)))


def _n_active(p: StepProblem, x: np.ndarray, tol: float = 1e-7) -> int:
    return int(np.sum((x - p.lb <= tol) | (p.ub - x <= tol)))


def _complementarity(p: StepProblem, x: np.ndarray, z: np.ndarray, tol: float = 1e-7) -> float:
    """Largest violation of: z >= 0 at ub, z <= 0 at lb, z = 0 strictly inside."""
    at_lb = x - p.lb <= tol
    at_ub = p.ub - x <= tol
    viol = np.where(at_ub & ~at_lb, np.maximum(-z, 0.0),
                    np.where(at_lb & ~at_ub, np.maximum(z, 0.0),
                             np.where(at_lb & at_ub, 0.0, np.abs(z))))
    return float(viol.max(initial=0.0))


@functools.lru_cache(maxsize=4)
def _planner_problems() -> tuple[StepProblem, ...]:
    """Every step problem of the planner's ball-catch run on the embedded humanoid."""
    from mgddf_pin.io import humanoid
    from mgddf_pin.loops.planner import Planner
    from mgddf_pin.maths.hand_paths import ball_catch
    from mgddf_pin.model.robot import load_humanoid

    robot = load_humanoid()
    q0 = humanoid.start_posture()
    planner = Planner(robot, *humanoid.goal_band())
    path = ball_catch(robot.hand_positions(q0), humanoid.BALL_CATCH_AMPLITUDE,
                      humanoid.BALL_CATCH_DURATION)
    log: list[StepProblem] = []
    planner.run(path, q0, problem_log=log)
    return tuple(log)


def _pinocchio_problems(k: int, seed: int = 0) -> list[StepProblem]:
    """``k`` step problems of the humanoid at random postures (no planner needed).

    Pinocchio + ``robots/humanoid_upper_body.urdf``, ``torso_yaw`` and ``head_yaw`` locked at 0;
    ``A`` = the position Jacobian of ``L_hand`` (rows 0-2) and ``R_hand`` (rows 3-5) over the
    arm joints L_* then R_*; ``M = I``, ``c = 0``; postures uniform inside the limits; velocity
    boxes ``[max(-qd_max, nu (q_min - q) u-), min(qd_max, nu (q_max - q) u+)]`` (they contain
    0, ``u`` random in [0.05, 1]); ``b = A x0`` with ``x0`` inside the box (feasible).
    """
    import pinocchio as pin

    full = pin.buildModelFromUrdf(str(URDF))
    locked = [full.getJointId(name) for name in ("torso_yaw", "head_yaw")]
    model = pin.buildReducedModel(full, locked, pin.neutral(full))
    data = model.createData()
    arm = ([j for j in range(1, model.njoints) if model.names[j].startswith("L_")]
           + [j for j in range(1, model.njoints) if model.names[j].startswith("R_")])
    idx = np.array([model.joints[j].idx_v for j in arm])
    q_min, q_max = model.lowerPositionLimit[idx], model.upperPositionLimit[idx]
    qd_max = model.velocityLimit[idx]
    frames = [model.getFrameId("L_hand"), model.getFrameId("R_hand")]
    rng = np.random.default_rng(seed)
    nu = 2.0
    out = []
    for _ in range(k):
        q = q_min + (q_max - q_min) * rng.uniform(0.02, 0.98, idx.size)
        qp = pin.neutral(model)
        qp[idx] = q
        pin.computeJointJacobians(model, data, qp)
        pin.updateFramePlacements(model, data)
        J = np.vstack([pin.getFrameJacobian(model, data, f, pin.LOCAL_WORLD_ALIGNED)[:3, idx]
                       for f in frames])
        ub = np.minimum(qd_max, nu * (q_max - q) * rng.uniform(0.05, 1.0, idx.size))
        lb = np.maximum(-qd_max, nu * (q_min - q) * rng.uniform(0.05, 1.0, idx.size))
        x0 = lb + (ub - lb) * rng.uniform(0.1, 0.9, idx.size)
        out.append(StepProblem(np.eye(idx.size), np.zeros(idx.size), np.ascontiguousarray(J),
                               J @ x0, lb, ub))
    return out


def _ball_catch_problems(k: int) -> list[StepProblem]:
    """``k`` step problems sampled evenly from the ball-catch run (``Planner.run(...,
    problem_log=...)``). ``scripts/bench_solvers.py`` uses this function too."""
    log = _planner_problems()
    idx = np.linspace(0, len(log) - 1, min(k, len(log))).round().astype(int)
    return [log[i] for i in idx]


# ------------------------------------------------------------------ (a), (b) agreement
@pytest.mark.parametrize("m", [6, 0], ids=["m6", "m0"])
@pytest.mark.parametrize("name", ITERATIVE)
def test_agrees_with_proxsuite_on_random_qps(name: str, m: int) -> None:
    solver = make_solver(name)  # one warm-started instance over the whole sequence
    count, converged, active = 20, 0, []
    for seed in range(count):
        p = _random_qp(1000 * m + seed, m)
        ref = _reference(p)
        active.append(_n_active(p, ref.x))
        res = solver.solve(p)
        assert res.x.shape == (N,) and res.y.shape == (m,) and res.z.shape == (N,)
        assert np.all(p.lb <= res.x) and np.all(res.x <= p.ub)  # inside the box exactly
        if res.converged:
            converged += 1
            assert res.residual <= solver.tol
            assert _rel_err(res.x, ref.x) <= REL_TOL, (seed, _rel_err(res.x, ref.x))
    assert np.mean(active) >= 3, active  # the boxes do make several bounds active
    assert converged >= 0.9 * count


# ------------------------------------------------------------------ (c) KKT form
@pytest.mark.parametrize("m", [6, 0], ids=["m6", "m0"])
@pytest.mark.parametrize("name", ALL)
def test_kkt_residual_small_at_solution(name: str, m: int) -> None:
    for seed in range(6):
        p = _random_qp(7000 + 100 * m + seed, m)
        solver = make_solver(name)
        res = solver.solve(p)
        assert res.converged
        assert p.kkt_residual(res.x, res.y, res.z) <= 1e-7
        assert _complementarity(p, res.x, res.z) <= 1e-6


@pytest.mark.parametrize("name", ITERATIVE)
def test_multipliers_in_base_convention(name: str) -> None:
    """``y`` and ``z`` come back in ProxSuite's signs (the paper's ``lam`` is ``-y``)."""
    for seed in range(5):
        p = _random_qp(8000 + seed)
        ref = _reference(p)
        res = make_solver(name).solve(p)
        assert res.converged
        scale = max(1.0, np.linalg.norm(ref.y), np.linalg.norm(ref.z))
        assert np.linalg.norm(res.y - ref.y) <= 1e-6 * scale
        assert np.linalg.norm(res.z - ref.z) <= 1e-6 * scale


def test_lvi_system_is_the_kkt_system() -> None:
    p = _random_qp(42)
    gamma, q, lo, hi = lvi_system(p, omega=1e10)
    n, m = p.n, p.m
    np.testing.assert_array_equal(gamma[:n, :n], p.M)
    np.testing.assert_array_equal(gamma[:n, n:], -p.A.T)
    np.testing.assert_array_equal(gamma[n:, :n], p.A)
    np.testing.assert_array_equal(gamma[n:, n:], np.zeros((m, m)))
    np.testing.assert_array_equal(q, np.concatenate([p.c, -p.b]))
    np.testing.assert_array_equal(lo, np.concatenate([p.lb, -1e10 * np.ones(m)]))
    np.testing.assert_array_equal(hi, np.concatenate([p.ub, 1e10 * np.ones(m)]))
    # monotone, not symmetric: Gamma + Gamma^T = blkdiag(2 M, 0)
    sym = gamma + gamma.T
    np.testing.assert_allclose(sym[:n, :n], 2 * p.M)
    assert np.abs(sym[n:, :]).max() == 0.0 and np.abs(sym[:, n:]).max() == 0.0
    # ProxSuite's KKT point, with lam = -y, solves the projection equation ...
    ref = _reference(p)
    assert np.linalg.norm(ref.y) > 0.1
    d_star = np.concatenate([ref.x, -ref.y])
    assert np.linalg.norm(projection_residual(gamma, q, lo, hi, d_star)) <= 1e-7
    # ... and with the other multiplier sign it does not
    d_wrong = np.concatenate([ref.x, ref.y])
    assert np.linalg.norm(projection_residual(gamma, q, lo, hi, d_wrong)) > 1e-2


def _pc_distances(p: StepProblem, transpose: bool, iters: int) -> tuple[list[float], float]:
    """Distances ``||d_k - d*||`` of the plain eq. (36) iteration, and the final ``||eps||``."""
    gamma, q, lo, hi = lvi_system(p)
    ref = _reference(p)
    d_star = np.concatenate([ref.x, -ref.y])
    T = (gamma.T if transpose else gamma) + np.eye(gamma.shape[0])
    d = np.zeros(gamma.shape[0])
    dist = [float(np.linalg.norm(d - d_star))]
    for _ in range(iters):
        e = projection_residual(gamma, q, lo, hi, d)
        if np.linalg.norm(e) <= 1e-10:
            break
        s = T @ e
        d = d - (e @ e) / (s @ s) * s
        dist.append(float(np.linalg.norm(d - d_star)))
    return dist, float(np.linalg.norm(projection_residual(gamma, q, lo, hi, d)))


def test_projection_contraction_uses_gamma_transpose() -> None:
    """With ``sigma = (Gamma^T + I) eps`` the distance to d* never grows (the lemma after
    eq. (36)) and the iteration converges; the paper's printed ``(Gamma + I)`` does not."""
    p = _random_qp(3)
    dist, eps = _pc_distances(p, transpose=True, iters=20000)
    assert eps <= 1e-10
    steps = np.diff(dist)
    # Fejer monotone, up to the reference's own accuracy (~1e-9)
    assert np.all(steps <= 1e-9), steps.max()
    dist_paper, eps_paper = _pc_distances(p, transpose=False, iters=3000)
    assert eps_paper > 1e-3
    assert max(dist_paper) > 10 * dist_paper[0]


# ------------------------------------------------------------------ solver behaviour
@pytest.mark.parametrize("name", ITERATIVE)
def test_warm_start_and_reset(name: str) -> None:
    p6, p0 = _random_qp(11), _random_qp(12, m=0)
    solver = make_solver(name)
    cold = solver.solve(p6)
    assert cold.converged and not cold.extra["warm_started"] and cold.iterations > 10
    again = solver.solve(p6)
    assert again.converged and again.extra["warm_started"] and again.iterations <= 1
    solver.solve(p0)  # a problem of another shape keeps its own state
    assert solver.solve(p6).iterations <= 1
    solver.reset()
    after = solver.solve(p6)
    assert not after.extra["warm_started"] and after.iterations == cold.iterations
    # an unconverged solve (infeasible equality) does not spoil the warm start
    capped = make_solver(name, max_iter=50_000)
    assert capped.solve(p6).converged
    infeasible = StepProblem(p6.M, p6.c, p6.A, p6.b + 100.0, p6.lb, p6.ub)
    assert not capped.solve(infeasible).converged
    back = capped.solve(p6)
    assert back.converged and back.extra["warm_started"] and back.iterations <= 1
    nowarm = make_solver(name, warm_start=False)
    nowarm.solve(p6)
    second = nowarm.solve(p6)
    assert not second.extra["warm_started"] and second.iterations == cold.iterations


@pytest.mark.parametrize("name", ITERATIVE)
def test_iteration_cap_gives_not_converged(name: str) -> None:
    p = _random_qp(5)
    res = make_solver(name, max_iter=5).solve(p)
    assert not res.converged
    assert res.iterations == 5 and res.residual > 1e-10
    assert np.all(p.lb <= res.x) and np.all(res.x <= p.ub)


@pytest.mark.parametrize("name", ITERATIVE)
def test_infeasible_equality_not_converged(name: str) -> None:
    p = _random_qp(6)
    p.b = p.b + 100.0  # no x in the box meets A x = b
    assert not ProxSuiteSolver().solve(p).converged
    res = make_solver(name, max_iter=2000).solve(p)
    assert not res.converged and res.iterations == 2000


def test_rnn_inner_step_and_gain() -> None:
    p = _random_qp(9)
    gamma, *_ = lvi_system(p)
    L = np.linalg.norm(np.eye(gamma.shape[0]) + gamma.T, 2)
    a = RNNSolver(gain=1e4, beta=1.0).solve(p)
    b = RNNSolver(gain=1e2, beta=1.0).solve(p)
    assert a.converged and b.converged
    assert a.extra["dtau"] == pytest.approx(1.0 / (1e4 * L * L), rel=1e-12)
    # the gain only rescales the inner time: same iterates, 100x the inner time
    assert a.iterations == b.iterations
    np.testing.assert_array_equal(a.x, b.x)
    assert b.extra["inner_time"] == pytest.approx(100 * a.extra["inner_time"], rel=1e-12)
    # a larger stable step converges in fewer steps to the same point
    c = RNNSolver(beta=1.9).solve(p)
    assert c.converged and c.iterations < a.iterations
    assert _rel_err(c.x, a.x) <= REL_TOL


def test_equality_scale_keeps_solution() -> None:
    p = _random_qp(13)
    ref = _reference(p)
    res = LVISolver(equality_scale=4.0).solve(p)
    assert res.converged and _rel_err(res.x, ref.x) <= REL_TOL
    assert np.linalg.norm(res.y - ref.y) <= 1e-6 * max(1.0, np.linalg.norm(ref.y))


# ------------------------------------------------------------------ (d) registry, errors
def test_unknown_solver_name_lists_available() -> None:
    with pytest.raises(SolverError) as info:
        make_solver("nope")
    msg = str(info.value)
    for name in ALL:
        assert name in msg
    assert set(available_solvers()) == set(ALL)


def test_make_solver_passes_options() -> None:
    lvi = make_solver("lvi", tol=1e-8, max_iter=10, omega=1e6, warm_start=False)
    assert isinstance(lvi, LVISolver) and lvi.name == "lvi"
    assert (lvi.tol, lvi.max_iter, lvi.omega, lvi.warm_start) == (1e-8, 10, 1e6, False)
    rnn = make_solver("rnn", gain=10.0, beta=0.5)
    assert isinstance(rnn, RNNSolver) and rnn.name == "rnn"
    assert (rnn.gain, rnn.beta) == (10.0, 0.5)


@pytest.mark.parametrize("name,options", [
    ("lvi", {"tol": 0.0}), ("lvi", {"max_iter": 0}), ("lvi", {"omega": -1.0}),
    ("lvi", {"equality_scale": 0.0}), ("rnn", {"beta": 2.0}), ("rnn", {"gain": 0.0}),
    ("rnn", {"tol": float("nan")}),
])
def test_bad_options_raise(name: str, options: dict) -> None:
    with pytest.raises(SolverError):
        make_solver(name, **options)


@pytest.mark.parametrize("name", ITERATIVE)
def test_bad_problem_raises(name: str) -> None:
    solver = make_solver(name)
    p = _random_qp(1)
    bad_box = StepProblem(p.M, p.c, p.A, p.b, p.ub, p.lb)
    with pytest.raises(SolverError, match="lb"):
        solver.solve(bad_box)
    with pytest.raises(SolverError, match="shape"):
        solver.solve(StepProblem(p.M, p.c[:5], p.A, p.b, p.lb, p.ub))
    with pytest.raises(SolverError, match="NaN"):
        solver.solve(StepProblem(p.M, np.full(N, np.nan), p.A, p.b, p.lb, p.ub))


# ------------------------------------------------------------------ (e) ball-catch problems
def test_ball_catch_step_problems() -> None:
    problems = _ball_catch_problems(500)
    assert len(problems) == 500
    assert all(p.n == N and p.m in (0, 6) for p in problems)
    # a step whose equality cannot be met (the planner relaxes it) has no reference: left out
    solved = [(p, ref) for p in problems if (ref := ProxSuiteSolver().solve(p)).converged]
    assert len(solved) >= 0.9 * len(problems)
    for name in ITERATIVE:
        solver = make_solver(name)  # warm-started along the sampled sequence
        converged = 0
        for p, ref in solved:
            res = solver.solve(p)
            assert np.all(p.lb <= res.x) and np.all(res.x <= p.ub)
            if res.converged:
                converged += 1
                err = _rel_err(res.x, ref.x)
                assert err <= REL_TOL, (name, err)
                assert p.kkt_residual(res.x, res.y, res.z) <= 1e-7
        assert converged >= 0.95 * len(solved), (name, converged)


def test_pinocchio_fallback_problems() -> None:
    """The planner-free problem source: right sizes, boxes contain 0, feasible."""
    problems = _pinocchio_problems(3, seed=1)
    for p in problems:
        assert p.M.shape == (N, N) and p.A.shape == (6, N) and p.b.shape == (6,)
        assert np.all(p.lb <= 0.0) and np.all(p.ub >= 0.0)
        assert _reference(p).converged


def test_proxsuite_results_are_not_overwritten_by_the_next_solve():
    from mgddf_pin.step.solvers import StepProblem, make_solver

    rng = np.random.default_rng(7)
    s = make_solver("proxsuite")
    n, m = 5, 2
    A = rng.standard_normal((m, n))
    first = s.solve(StepProblem(np.eye(n), np.zeros(n), A, np.ones(m), -np.ones(n) * 5,
                                np.ones(n) * 5))
    x1 = first.x.copy()
    s.solve(StepProblem(np.eye(n), np.zeros(n), A, -np.ones(m), -np.ones(n) * 5, np.ones(n) * 5))
    assert np.array_equal(first.x, x1)


def test_proxsuite_in_place_rows_solve_is_the_qp_with_its_rows() -> None:
    """The bound ProxSuite solve with rows ``C x >= l`` (packed: only the rows in use, one QP
    object per count, each warm-started from its own last result and sent the H and g it
    missed): along a sequence of problems whose rows are loose, binding, free (1e30) and loose
    again, each answer is the cold solve of the QP with its rows, within the solver's
    tolerance, and meets the rows."""
    rng = np.random.default_rng(11)
    base = _random_qp(3, m=4)
    n, k = base.n, 3
    C = rng.standard_normal((k, n))
    p = StepProblem(base.M.copy(), base.c.copy(), base.A.copy(), base.b.copy(), base.lb.copy(),
                    base.ub.copy(), C=C.copy(), l=np.full(k, -1e30), u=np.full(k, 1e30))
    solver = ProxSuiteSolver()
    assert solver.solve(p).converged
    fast = solver.bind(p)
    kinds = []
    for step in range(40):
        kind = ("loose", "binding", "free", "loose")[step // 10]
        p.c[...] = base.c + 0.05 * np.sin(0.3 * step + np.arange(n))
        x_free = _reference(StepProblem(p.M, p.c, p.A, p.b, p.lb, p.ub)).x
        if kind == "free":
            p.l[...] = -1e30
        else:  # loose: the free minimiser meets every row by 0.1; binding: it misses by 0.2
            p.l[...] = C @ x_free + (-0.1 if kind == "loose" else 0.2)
        x, solved, _ = fast(False, True)
        assert solved, step
        ref = _reference(StepProblem(p.M, p.c, p.A, p.b, p.lb, p.ub, C=C, l=p.l.copy(),
                                     u=p.u))
        assert _rel_err(x, ref.x) <= REL_TOL, (step, kind)
        assert (C @ x >= p.l - 1e-7).all(), (step, kind)
        kinds.append((kind, bool(np.allclose(x, x_free, atol=1e-7))))
    assert ("binding", False) in kinds and ("loose", True) in kinds

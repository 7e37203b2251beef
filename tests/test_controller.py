"""The reactive step: the planner is a loop over it; it matches a plain formula and the saved
ball catch; bad input is refused without changing it; measured states outside the band work."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import proxsuite
import pytest

from mgddf_pin import Controller, StepInputError
from mgddf_pin.io import humanoid
from mgddf_pin.loops.planner import Planner, PlannerConfig
from mgddf_pin.maths.bounds import BoundParams, moving_limits, velocity_bounds
from mgddf_pin.maths.hand_paths import HandPath
from mgddf_pin.model.robot import DualArm
from mgddf_pin.step.config import solver_options
from mgddf_pin.step.schemes import MKE, make_scheme, objective

DATA = Path(__file__).parent / "data" / "ball_catch_v1.npz"  # saved by the planner of v0.1


def plain_loop(robot: DualArm, gl, gu, cfg: PlannerConfig, path: HandPath, q0, duration,
               steps):
    """The method written out: moving limits, eq. (34), one warm-started ProxQP, clip, Euler."""
    n, dt = robot.n, cfg.dt
    t = np.arange(steps + 1) * dt
    Llo, Lhi = moving_limits(cfg.bounds, t, robot.q_min, robot.q_max, gl, gu, duration,
                             qd_max=robot.qd_max, dt=dt)
    pd, vd = path.sample(t)
    opts = solver_options(cfg)
    scheme = make_scheme(cfg.scheme, robot, q0, cfg.rmp_lambda)
    hessian = (proxsuite.proxqp.dense.HessianType.Diagonal if opts.get("diagonal_hessian")
               else proxsuite.proxqp.dense.HessianType.Dense)
    qp = None
    Q = np.empty((steps + 1, n))
    Q[0] = q0
    for k in range(steps):
        q = Q[k]
        f, J = robot.kinematics(q)
        b = vd[k].reshape(6) + cfg.gain * (pd[k].reshape(6) - f)
        lo, hi = velocity_bounds(q, Llo[k], Lhi[k], -robot.qd_max, robot.qd_max, cfg.bounds.nu)
        M, c = objective(scheme, q, n)
        if qp is None:
            qp = proxsuite.proxqp.dense.QP(n, 6, 0, True, hessian)
            qp.settings.eps_abs, qp.settings.eps_rel, qp.settings.max_iter = 1e-9, 0.0, 100
            qp.settings.initial_guess = (
                proxsuite.proxqp.InitialGuess.WARM_START_WITH_PREVIOUS_RESULT)
            qp.settings.bcl_update = opts.get("bcl_update", True)
            qp.init(M, c, J, b, None, None, None, lo, hi)
        else:
            qp.update(H=M if cfg.scheme == "mke" else None, g=c, A=J, b=b, l_box=lo, u_box=hi,
                      update_preconditioner=False)
        qp.solve()
        assert qp.results.info.status == proxsuite.proxqp.QPSolverOutput.PROXQP_SOLVED
        Q[k + 1] = q + dt * np.clip(qp.results.x, lo, hi)
    return Q


@pytest.mark.parametrize("scheme", ["mvn", "rmp", "mke"])
def test_planner_equals_the_plain_formula(setup, scheme):
    robot, q0, path, gl, gu = setup
    cfg = PlannerConfig(scheme=scheme)
    traj = Planner(robot, gl, gu, cfg).run(path, q0, duration=humanoid.BALL_CATCH_DURATION)
    steps = 1500
    Q = plain_loop(robot, gl, gu, cfg, path, q0, humanoid.BALL_CATCH_DURATION, steps)
    np.testing.assert_allclose(traj.q[:steps + 1], Q, rtol=0, atol=1e-9)


@pytest.mark.parametrize("scheme", ["mvn", "rmp", "mke"])
def test_planner_equals_the_saved_ball_catch(setup, scheme):
    """The 18 s ball catch of v0.1 (its separate fast loop), every 50th sample, to 1e-9 rad."""
    robot, q0, path, gl, gu = setup
    saved = np.load(DATA)
    traj = Planner(robot, gl, gu, PlannerConfig(scheme=scheme)).run(path, q0)
    stride = int(saved["stride"])
    np.testing.assert_allclose(traj.q[::stride], saved[f"{scheme}_q"], rtol=0, atol=1e-9)
    m = traj.metrics()
    assert m.max_limit_excess_deg == 0 and m.max_band_excess_deg == 0
    assert m.relaxed_steps == 0 and m.budget_hits == 0 and m.max_tracking_error_m < 1e-3


@pytest.mark.parametrize("method", ["gddf", "mgddf", "mgddf-safe"])
def test_step_limits_equal_the_definition(setup, method):
    """The step's piecewise-affine L(t) is bounds.moving_limits at every step, to 1e-12 rad."""
    robot, q0, path, gl, gu = setup
    cfg = PlannerConfig(bounds=BoundParams(method=method, rho=1.0, N=4.0))
    T = 2.0
    traj = Planner(robot, gl, gu, cfg).run(path, q0, duration=T)
    L = moving_limits(cfg.bounds, traj.t, robot.q_min, robot.q_max, gl, gu, T,
                      qd_max=robot.qd_max, dt=cfg.dt)
    np.testing.assert_allclose(traj.limit_lower, L[0], rtol=0, atol=1e-12)
    np.testing.assert_allclose(traj.limit_upper, L[1], rtol=0, atol=1e-12)
    # the recorded box is eq. (34) of those limits at the recorded postures
    for k in range(0, traj.steps, 97):
        lo, hi = velocity_bounds(traj.q[k], L[0][k], L[1][k], -robot.qd_max, robot.qd_max,
                                 cfg.bounds.nu)
        np.testing.assert_allclose(traj.qd_lower[k], lo, rtol=0, atol=1e-12)
        np.testing.assert_allclose(traj.qd_upper[k], hi, rtol=0, atol=1e-12)
    # the segment each step steered towards (limits_now), itself, at every step
    ctrl = Controller(robot, gl, gu, cfg, duration=T)
    ctrl.reset(q0)
    now = np.empty((2, robot.n))
    for k in range(traj.steps):
        p, v = path.sample(traj.t[k])
        ctrl.step(float(traj.t[k]), traj.q[k], p, v)
        ctrl.gesture.limits_now(now)
        np.testing.assert_allclose(now, [L[0][k], L[1][k]], rtol=0, atol=1e-12)


def _run(ctrl: Controller, path: HandPath, q0, steps, dt, bad_at=None, bad=None):
    ctrl.reset(q0)
    q = q0.copy()
    out = []
    for k in range(steps):
        if k == bad_at:
            with pytest.raises(StepInputError) as err:
                ctrl.step(*bad(k * dt, q))
            assert "\n" not in str(err.value)
        p, v = path.sample(k * dt)
        qd = ctrl.step(k * dt, q, p, v)
        q = q + dt * qd
        out.append(q.copy())
    return np.array(out)


BAD_INPUTS = {
    "nan q": lambda t, q: (t, np.where(np.arange(q.size) == 3, np.nan, q), np.zeros((2, 3)),
                           np.zeros((2, 3))),
    "inf p_des": lambda t, q: (t, q, np.full((2, 3), np.inf), np.zeros((2, 3))),
    "nan v_des": lambda t, q: (t, q, np.zeros((2, 3)), np.full((2, 3), np.nan)),
    "short q": lambda t, q: (t, q[:5], np.zeros((2, 3)), np.zeros((2, 3))),
    "flat p_des": lambda t, q: (t, q, np.zeros(6), np.zeros((2, 3))),
    "text q": lambda t, q: (t, "q", np.zeros((2, 3)), np.zeros((2, 3))),
    "t backwards": lambda t, q: (t - 0.5, q, np.zeros((2, 3)), np.zeros((2, 3))),
    "t nan": lambda t, q: (float("nan"), q, np.zeros((2, 3)), np.zeros((2, 3))),
    "t text": lambda t, q: ("now", q, np.zeros((2, 3)), np.zeros((2, 3))),
}


@pytest.mark.parametrize("case", sorted(BAD_INPUTS))
def test_bad_input_is_refused_and_changes_nothing(setup, case):
    robot, q0, path, gl, gu = setup
    cfg = PlannerConfig(scheme="rmp")
    ctrl = Controller(robot, gl, gu, cfg, duration=2.0)
    clean = _run(ctrl, path, q0, 600, cfg.dt)
    rejected = _run(ctrl, path, q0, 600, cfg.dt, bad_at=300, bad=BAD_INPUTS[case])
    assert ctrl.counters.rejected == 1 and ctrl.counters.steps == 600
    np.testing.assert_array_equal(clean, rejected)


def test_step_before_reset_is_refused(setup):
    robot, q0, path, gl, gu = setup
    ctrl = Controller(robot, gl, gu, duration=2.0)
    p, v = path.sample(0.0)
    with pytest.raises(StepInputError, match="reset"):
        ctrl.step(0.0, q0, p, v)


def test_measured_state_outside_band_and_limits_points_back(setup):
    """Noise or overshoot: q outside its moving band, or mrad outside a URDF limit."""
    robot, q0, path, gl, gu = setup
    ctrl = Controller(robot, gl, gu, duration=18.0)
    ctrl.reset(q0)
    p, v = path.sample(0.0)
    rng = np.random.default_rng(3)
    for k in range(200):
        q = q0.copy()
        i = rng.integers(robot.n)
        side = rng.integers(2)
        q[i] = (robot.q_max[i] + rng.uniform(0, 5e-3)) if side else (
            robot.q_min[i] - rng.uniform(0, 5e-3))
        qd = ctrl.step(k * 1e-3, q, p, v)
        lo, hi = ctrl.info.lo, ctrl.info.hi
        assert (lo <= hi).all()
        assert lo[i] <= qd[i] <= hi[i]
        assert (qd[i] < 0) if side else (qd[i] > 0)  # back inside
        assert (np.abs(qd) <= robot.qd_max + 1e-12).all()


def test_unreachable_target_relaxes_and_counts(setup):
    robot, q0, _path, gl, gu = setup
    start = robot.hand_positions(q0)
    far = start + np.array([[1.5, 1.5, 1.5], [1.5, -1.5, 1.5]])
    path = HandPath(np.array([0.0, 0.05]), np.stack([start, far]))
    traj = Planner(robot, gl, gu, PlannerConfig()).run(path, q0, duration=0.06)
    m = traj.metrics()
    assert m.relaxed_steps > 0 and m.max_limit_excess_deg == 0
    assert (traj.qd >= traj.qd_lower).all() and (traj.qd <= traj.qd_upper).all()


class HalfSpeed:
    """A limit of the test's own: joint 0 at half its velocity limit."""

    name = "half speed"

    def __init__(self, robot):
        self.v = robot.qd_max[0] / 2
        self.commits = 0

    def reset(self, q0, qd0):
        self.commits = 0

    def box(self, t, q, out):
        out[0] = -np.inf
        out[1] = np.inf
        out[0, 0], out[1, 0] = -self.v, self.v

    def commit(self, qd):
        self.commits += 1


def test_a_new_limit_is_a_new_object(setup):
    robot, q0, path, gl, gu = setup
    lim = HalfSpeed(robot)
    ctrl = Controller(robot, gl, gu, duration=2.0, limits=[lim])
    ctrl.reset(q0)
    q = q0.copy()
    for k in range(50):
        p, v = path.sample(k * 1e-3)
        qd = ctrl.step(k * 1e-3, q, p, 40 * v)  # fast target: joint 0 wants to go fast
        assert abs(qd[0]) <= lim.v + 1e-15
        q += 1e-3 * qd
    assert lim.commits == 50


def test_mke_objective_is_symmetric_crba(humanoid_robot):
    M, _ = objective(MKE(humanoid_robot), humanoid.start_posture(), humanoid_robot.n)
    np.testing.assert_array_equal(M, M.T)


def _commands(ctrl: Controller, s, steps: int) -> np.ndarray:
    """The commands [rad/s] of ``steps`` closed-loop steps from ``s.q0`` after ``ctrl.reset``
    (``q <- q + dt qd``, as the planner integrates), with whether each was relaxed."""
    ctrl.reset(s.q0)
    dt = ctrl.config.dt
    P, V = s.path.sample(np.arange(steps) * dt)
    q, out = s.q0.copy(), np.empty((steps, ctrl.n + 1))
    for k in range(steps):
        qd = ctrl.step(k * dt, q, P[k], V[k])
        out[k, :-1], out[k, -1] = qd, ctrl.info.relaxed
        q = q + dt * qd
    return out


@pytest.mark.parametrize("task", ["baxter crossing", "table reach"])
def test_a_reset_controller_repeats_a_fresh_one(task):
    """``reset`` starts a run afresh: after a run, a reset controller gives bit for bit the
    commands of a new one. Nothing of the last run is carried over: not its row limits' rows
    (the limits take them all as free again: the old rows bound the next run's QPs, 8 rad/s
    apart from the second step), nor coal's warm starts (the witness points of the damper
    rows: 4e-6 rad/s apart from the first pair left to coal), nor the relaxed QPs'
    warm-started working sets (dropped too; not seen to change a bit here). The Baxter
    crossing relaxes half its steps with up to 20 damper rows; the table reach has obstacle
    rows."""
    from dataclasses import replace

    from mgddf_pin.commands.bench import crossing_setup
    from mgddf_pin.io.taskfile import load_task
    from mgddf_pin.model.robot import ROBOTS_DIR

    if task == "baxter crossing":
        s, steps = crossing_setup("baxter"), 3000
        cfg = replace(s.config, collision=True, solver="daqp")
    else:
        s, steps = load_task(ROBOTS_DIR / "table_reach.toml").setup(), 6000
        cfg = replace(s.config, solver="daqp")

    def controller() -> Controller:
        return Controller(s.robot, s.goal_lower, s.goal_upper, cfg, duration=s.duration,
                          obstacles=s.obstacles)

    reused = controller()
    first = _commands(reused, s, steps)
    if task == "baxter crossing":  # (relaxed steps: their QPs' warm starts are exercised)
        assert first[:, -1].mean() > 0.3 and reused.collision.max_active >= 10
    else:
        assert reused.obstacle_limit.active_steps > 1000
    again = _commands(reused, s, steps)
    fresh = _commands(controller(), s, steps)
    np.testing.assert_array_equal(first, fresh)
    np.testing.assert_array_equal(again, fresh)

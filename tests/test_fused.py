"""The fused step (``mgddf_pin.step.compiled.fused``) gives the interpreted step's commands bit for
bit,
on the ball catch and under faults, and hands back every case it does not cover; the compiled
kinematics equal Pinocchio's frame Jacobians."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from mgddf_pin import Controller, StepInputError
from mgddf_pin.loops.planner import PlannerConfig
from mgddf_pin.maths.bounds import BoundParams
from mgddf_pin.maths.hand_paths import HandPath
from mgddf_pin.step.compiled.fused import (
    CHECK,
    NOT_SOLVED,
    PREPARED,
    REDO,
    RELAX_CHECK,
    RELAXED,
    UPDATE_FAILED,
)

# [rad/s] fused against interpreted on runs with relaxed steps. The relaxed QPs' products
# (numpy, ProxQP) differ in the last bit with the buffers' memory alignment, fused or not, and
# ProxQP's warm-started answers after a stretch of relaxed steps then differ within its loose
# tolerance: two *interpreted* controllers on the fault run below differ by 2.8e-6 rad/s
ATOL = {"daqp": 1e-12, "proxsuite": 1e-5}


def _pair(setup, **config) -> tuple[Controller, Controller]:
    """The same controller twice: fused (compiled) and interpreted."""
    robot, q0, _path, gl, gu = setup
    made = []
    for compiled in (True, False):
        cfg = PlannerConfig(compiled=compiled, **config)
        ctrl = Controller(robot, gl, gu, cfg, duration=18.0)
        ctrl.reset(q0)
        made.append(ctrl)
    return made[0], made[1]


def _record_codes(ctrl: Controller, codes: list[int]) -> None:
    """Wrap the fused call (once built) so each step's code is kept."""
    call = ctrl._fused

    def recorded(*args):
        code = call(*args)
        codes.append(code)
        return code

    if ctrl._express is call:  # the step's express path makes the same call
        ctrl._express = recorded
    ctrl._fused = recorded


def _steps(fused: Controller, plain: Controller, inputs, atol: float
           ) -> tuple[np.ndarray, list[int]]:
    """Run both controllers on the same ``(t, q, p_des, v_des)`` inputs; every command, error,
    info and counter must agree. The commands and the fused codes."""
    codes: list[int] = []
    commands = []
    for k, (t, q, p, v) in enumerate(inputs):
        outs = []
        for ctrl in (fused, plain):
            try:
                outs.append(ctrl.step(t, q, p, v))
            except StepInputError as exc:
                outs.append(str(exc))
            if k == 0 and ctrl is fused:
                assert fused._fused_step is not None  # built by the first step
                _record_codes(fused, codes)
        a, b = outs
        if isinstance(a, str):
            assert a == b
            continue
        assert np.abs(a - b).max() <= atol, (k, np.abs(a - b).max())
        for field in ("relaxed", "relaxed_tasks", "budget_hit"):
            assert getattr(fused.info, field) == getattr(plain.info, field), (k, field)
        assert np.abs(fused.info.box - plain.info.box).max() <= atol
        # the hands' right-hand sides too (shortened alike before a relaxed solve)
        assert np.abs(fused.b - plain.b).max() <= atol, (k, "b")
        commands.append(a)
    assert fused.counters == plain.counters
    return np.array(commands), codes


def _ball_catch_inputs(setup, steps: int, every: int = 1):
    robot, q0, path, _gl, _gu = setup
    dt = 1e-3
    t = np.arange(steps) * dt * every
    P, V = path.sample(t)
    return t, P, V


# [rad/s] fused against interpreted on closed loops without ProxSuite's relaxed stretches:
# DAQP gives the same bits; ProxSuite too in every run, but its last bits may follow memory
# alignment (ATOL)
CLOSED_LOOP_ATOL = {"daqp": 0.0, "proxsuite": 1e-9}


def _closed_loop(fused: Controller, plain: Controller, q0, t, P, V, atol: float,
                 dt: float = 1e-3, after_step=None) -> np.ndarray:
    """Step both controllers on the same inputs at times ``t``, closing the loop (Euler, ``dt``)
    on the fused one's commands; each command within ``atol`` of the other's (0: bit for bit).
    ``after_step(k)`` runs after both steps. The final posture."""
    q = q0.copy()
    for k in range(len(t)):
        qd = fused.step(float(t[k]), q, P[k], V[k])
        ref = plain.step(float(t[k]), q, P[k], V[k])
        assert np.abs(qd - ref).max() <= atol, k
        if after_step is not None:
            after_step(k)
        q = q + dt * qd
    return q


@pytest.mark.parametrize("solver", ["daqp", "proxsuite"])
@pytest.mark.parametrize(("method", "scheme"), [
    ("gddf", "mvn"), ("mgddf", "mvn"), ("mgddf-safe", "mvn"), ("mgddf", "rmp"), ("mgddf", "mke")])
def test_fused_step_gives_the_interpreted_commands_on_the_ball_catch(setup, solver, method,
                                                                      scheme):
    robot, q0, _path, _gl, _gu = setup
    fused, plain = _pair(setup, solver=solver, scheme=scheme, bounds=BoundParams(method=method))
    t, P, V = _ball_catch_inputs(setup, 18000)
    codes: list[int] = []

    def after_step(k: int) -> None:
        if solver == "daqp":  # the same floats in the same order: the same iterations
            assert fused.info.iterations == plain.info.iterations
        if k == 0:
            _record_codes(fused, codes)

    _closed_loop(fused, plain, q0, t, P, V, CLOSED_LOOP_ATOL[solver], after_step=after_step)
    fast = [c for c in codes if (c >= 0 if solver == "daqp" else c == PREPARED)]
    assert len(fast) > 0.99 * len(codes)  # the fused kernel ran the steps
    redo = codes.count(REDO)
    # MGDDF's margined limits are cut into stretches: each new one is an interpreted step
    assert (redo > 0) if method == "mgddf" else (redo == 0)
    assert fused.counters == plain.counters and fused.counters.relaxed_steps == 0


def _fault_inputs(setup, stretches: bool):
    """400 steps of the ball catch's targets at the start posture, with bad inputs (NaN, inf),
    other array types (float32, lists, F-ordered, strided, read-only), and (``stretches``) 40
    steps of 1e9 m targets and 60 unreachable."""
    robot, q0, path, _gl, _gu = setup
    t, P, V = _ball_catch_inputs(setup, 400)
    q = q0.copy()
    far = P[0] + 1e9
    unreachable = P[0] + np.array([[1.5, 1.5, 1.5], [1.5, -1.5, 1.5]])
    inputs = []
    for k in range(400):
        p, v, qk = P[k], V[k], q
        if k == 50:
            qk = q.copy()
            qk[3] = math.nan
        elif k == 60:
            p = P[k].copy()
            p[1, 2] = math.inf
        elif k == 70:
            v = V[k].copy()
            v[0, 0] = math.nan
        elif stretches and 100 <= k < 140:
            p = far
        elif stretches and 200 <= k < 260:
            p = unreachable
        elif k == 300:
            p = P[k].astype(np.float32)
        elif k == 301:
            p, v, qk = P[k].tolist(), V[k].tolist(), q.tolist()
        elif k == 302:
            p = np.asfortranarray(P[k])
        elif k == 303:
            qk = np.stack([q, q], axis=1)[:, 0]  # a strided view
        elif k == 304:  # read-only arrays (np.frombuffer of a message, say)
            qk, p = q.copy(), P[k].copy()
            qk.flags.writeable = p.flags.writeable = False
        inputs.append((float(t[k]), qk, p, v))
    return inputs


@pytest.mark.parametrize("extra", [{}, {"accel_max": 50.0}, {"collision": True}])
@pytest.mark.parametrize("solver", ["daqp", "proxsuite"])
def test_fused_step_hands_faults_to_the_interpreted_step(setup, solver, extra):
    """Bad inputs, other array types and, with DAQP, absurd and unreachable targets: both
    controllers give the same error or command at every step, and the fused one returns to
    its kernel. (ProxSuite's runs through the relaxed stretches are not reproducible to its
    tolerance even between two interpreted controllers: see ATOL; the next test runs them.)"""
    fused, plain = _pair(setup, solver=solver, **extra)
    commands, codes = _steps(fused, plain, _fault_inputs(setup, solver == "daqp"),
                             ATOL[solver])
    assert len(commands) == 397  # three rejected inputs
    assert plain.counters.rejected == 3
    # the three bad inputs (the kernel checks q and the targets first) and the far targets
    assert codes.count(REDO) == 3 + (40 if solver == "daqp" else 0)
    if solver == "daqp":  # the far targets, then DAQP's infeasible QPs and the relaxation
        assert plain.counters.relaxed_steps > 0
        # (the collision rows too: the kernel writes them, solves and verifies)
        # DAQP's infeasible QPs handed back (NOT_SOLVED, UPDATE_FAILED) or relaxed in the
        # kernel: the unreachable stretch's (the relaxed QP bound by an earlier relaxation
        # in Python, the far targets'), its targets shortened first on both paths
        assert NOT_SOLVED in codes or UPDATE_FAILED in codes or RELAXED in codes
        assert codes.count(RELAXED) >= 50
        if "collision" in extra:
            assert fused.collision.verify_checks == plain.collision.verify_checks > 0
    assert codes[-1] != REDO and codes[-1] != NOT_SOLVED  # back in the kernel


def test_fused_proxsuite_step_relaxes_inside_the_box_and_returns_to_its_kernel(setup):
    robot, q0, _path, gl, gu = setup
    ctrl = Controller(robot, gl, gu, PlannerConfig(solver="proxsuite"),
                      duration=18.0)
    ctrl.reset(q0)
    codes: list[int] = []
    for k, (t, q, p, v) in enumerate(_fault_inputs(setup, True)):
        try:
            qd = ctrl.step(t, q, p, v)
        except StepInputError:
            continue
        if k == 0:
            _record_codes(ctrl, codes)
        assert (ctrl.info.lo <= qd).all() and (qd <= ctrl.info.hi).all()
        if 100 <= k < 140 or 200 <= k < 260:
            assert ctrl.info.relaxed or ctrl.info.budget_hit
    assert ctrl.counters.relaxed_steps >= 90 and ctrl.counters.rejected == 3
    assert codes.count(REDO) == 40 + 3  # the far targets and the bad inputs
    assert codes[-1] == PREPARED


def test_a_rejected_input_leaves_the_fused_controller_as_it_was(setup):
    robot, q0, path, _gl, _gu = setup
    t, P, V = _ball_catch_inputs(setup, 20)
    a, _ = _pair(setup, solver="daqp")
    b, _ = _pair(setup, solver="daqp")
    q = q0.copy()
    for k in range(10):
        a.step(float(t[k]), q, P[k], V[k])
        b.step(float(t[k]), q, P[k], V[k])
    bad = P[10].copy()
    bad[0, 0] = math.nan
    with pytest.raises(StepInputError, match="p_des"):
        a.step(float(t[10]), q, bad, V[10])
    for k in range(10, 20):
        assert np.array_equal(a.step(float(t[k]), q, P[k], V[k]), b.step(float(t[k]), q, P[k],
                                                                           V[k]))


ODD_INPUTS = {  # (what, how it is odd): each goes through the express path's call first
    "q one joint short": lambda q, p, v: (q[:-1], p, v),
    "q one joint long": lambda q, p, v: (np.append(q, 0.0), p, v),
    "q as a column": lambda q, p, v: (q[:, None], p, v),
    "q as a list": lambda q, p, v: (list(q), p, v),
    "q as float32": lambda q, p, v: (q.astype(np.float32), p, v),
    "q strided": lambda q, p, v: (np.repeat(q, 2)[::2], p, v),
    "q with inf": lambda q, p, v: (np.where(np.arange(q.size) == 3, np.inf, q), p, v),
    "p_des transposed": lambda q, p, v: (q, p.T.copy(), v),
    "p_des flat": lambda q, p, v: (q, p.ravel(), v),
    "v_des as int": lambda q, p, v: (q, p, v.astype(np.int64)),
    "v_des read-only": lambda q, p, v: (q, p, np.broadcast_to(v[:1], (2, 3))),
}


@pytest.mark.parametrize("odd", list(ODD_INPUTS))
def test_the_express_path_hands_odd_inputs_to_the_checked_step(setup, odd):
    """Whatever the express path's call refuses (a shape its kernel checks, a type numba or
    Pinocchio does not take) or takes (a strided or read-only array), the step gives what the
    interpreted step gives: the same error or the same command; a refused input leaves the
    controller as it was (its next commands are a twin's that never saw it)."""
    robot, q0, _path, _gl, _gu = setup
    t, P, V = _ball_catch_inputs(setup, 16)
    fused, plain = _pair(setup, solver="daqp")
    twin, _ = _pair(setup, solver="daqp")
    q = q0.copy()
    for k in range(8):
        for c in (fused, plain, twin):
            c.step(float(t[k]), q, P[k], V[k])
    assert fused._express is not None  # the express path is built
    args = ODD_INPUTS[odd](q, P[8], V[8])
    outs = []
    for c in (fused, plain):
        try:
            outs.append(c.step(float(t[8]), *args))
        except StepInputError as exc:
            outs.append(str(exc))
    if isinstance(outs[0], str):
        assert outs[0] == outs[1]
        start = 8
    else:
        assert np.array_equal(outs[0], outs[1])
        twin.step(float(t[8]), *args)
        start = 9
    for k in range(start, 16):
        a = fused.step(float(t[k]), q, P[k], V[k])
        assert np.array_equal(a, twin.step(float(t[k]), q, P[k], V[k]))
        assert np.array_equal(a, plain.step(float(t[k]), q, P[k], V[k]))
    assert fused.counters == plain.counters


def test_reset_rebuilds_the_fused_step_and_repeats_the_run(setup):
    robot, q0, _path, _gl, _gu = setup
    fused, _ = _pair(setup, solver="daqp")
    t, P, V = _ball_catch_inputs(setup, 300)
    runs = []
    for _ in range(2):
        fused.reset(q0)
        assert fused._fused_step is None
        q, out = q0.copy(), []
        for k in range(300):
            out.append(fused.step(float(t[k]), q, P[k], V[k]))
            q = q + 1e-3 * out[-1]
        assert fused._fused_step is not None
        runs.append(np.array(out))
    assert np.array_equal(runs[0], runs[1])


@pytest.mark.parametrize("config", [{"solver": "lvi"}, {"solver": "rnn"}, {"compiled": False}])
def test_other_compositions_run_the_interpreted_step(setup, config):
    robot, q0, path, gl, gu = setup
    ctrl = Controller(robot, gl, gu, PlannerConfig(**config), duration=18.0)
    ctrl.reset(q0)
    t, P, V = _ball_catch_inputs(setup, 3)
    for k in range(3):
        ctrl.step(float(t[k]), q0, P[k], V[k])
    assert ctrl._fused_step is None


def test_a_user_box_limit_runs_the_interpreted_step(setup):
    """A box limit of the user's (here a second, tighter velocity box) is not in the kernel."""
    from mgddf_pin.step.limits import VelocityLimit

    robot, q0, path, gl, gu = setup
    ctrl = Controller(robot, gl, gu, PlannerConfig(solver="daqp"), duration=18.0,
                      limits=[VelocityLimit(0.5 * robot.qd_max)])
    ctrl.reset(q0)
    t, P, V = _ball_catch_inputs(setup, 3)
    for k in range(3):
        qd = ctrl.step(float(t[k]), q0, P[k], V[k])
    assert ctrl._fused_step is None and (np.abs(qd) <= 0.5 * robot.qd_max + 1e-12).all()


@pytest.mark.parametrize(("solver", "extra"), [
    ("daqp", {"orientation": "soft"}), ("daqp", {"orientation": "hard"}),
    ("daqp", {"relative": "soft"}), ("daqp", {"relative": "hard"}),
    ("daqp", {"orientation": "soft", "scheme": "mke"}),
    ("proxsuite", {"orientation": "soft"}), ("proxsuite", {"relative": "hard"}),
    ("daqp", {"orientation": "soft", "accel_max": 50.0, "collision": True})])
def test_fused_step_with_other_tasks_gives_the_interpreted_commands(setup, solver, extra):
    """Tasks after the hands' positions (orientation, relative; hard or soft) write their rows
    in Python between the kernel and the solve. (Hard orientation relaxes nearly every step
    here: the ball catch's hands cannot hold their start orientations.)"""
    robot, q0, _path, _gl, _gu = setup
    fused, plain = _pair(setup, solver=solver, **extra)
    t, P, V = _ball_catch_inputs(setup, 3000)
    _closed_loop(fused, plain, q0, t, P, V, CLOSED_LOOP_ATOL[solver])
    assert fused._fused_step is not None and fused._fused_post
    assert fused.counters == plain.counters


@pytest.mark.parametrize("config", [
    {"scheme": "mvn"}, {"scheme": "rmp"}, {"scheme": "mke"}, {"collision": True},
    {"accel_max": 50.0}, {"orientation": "soft"}, {"orientation": "hard"},
    {"relative": "hard"}])
def test_the_default_composition_is_fused(setup, config):
    robot, q0, path, gl, gu = setup
    for solver in ("daqp", "proxsuite"):
        ctrl = Controller(robot, gl, gu, PlannerConfig(solver=solver, **config),
                          duration=18.0)
        ctrl.reset(q0)
        assert ctrl._fused_step is None  # built by the first step
        t, P, V = _ball_catch_inputs(setup, 2)
        ctrl.step(0.0, q0, P[0], V[0])
        assert ctrl._fused_step is not None


@settings(max_examples=40, deadline=None)
@given(st.lists(st.floats(0.0, 1.0), min_size=14, max_size=14))
def test_compiled_hand_kinematics_equal_pinocchios_frame_jacobians(humanoid_robot, u):
    """``kinematics_into`` (the compiled point Jacobians from ``data.J``) against
    :meth:`DualArm.kinematics` (Pinocchio's ``getFrameJacobian``), anywhere in the limits."""
    r = humanoid_robot
    q = r.q_min + (r.q_max - r.q_min) * np.array(u)
    p, J = np.zeros(6), np.zeros((6, r.n))
    r.kinematics_into(p, J)(q)
    p_ref, J_ref = r.kinematics(q)
    assert np.abs(p - p_ref).max() <= 1e-15
    assert np.abs(J - J_ref).max() <= 1e-14
    assert np.abs(J).max() > 0.1  # not a zero Jacobian


def test_an_unreachable_hand_path_is_relaxed_alike(setup):
    """A whole run towards unreachable targets: relaxed steps, the same commands."""
    robot, q0, _path, _gl, _gu = setup
    start = robot.hand_positions(q0)
    far = start + np.array([[1.5, 1.5, 1.5], [1.5, -1.5, 1.5]])
    path = HandPath(np.array([0.0, 0.05]), np.stack([start, far]))
    for solver in ("daqp", "proxsuite"):
        fused, plain = _pair(setup, solver=solver)
        t = np.arange(200) * 1e-3
        P, V = path.sample(t)
        q, inputs = q0.copy(), []
        for k in range(200):
            inputs.append((float(t[k]), q, P[k], V[k]))
        _steps(fused, plain, inputs, ATOL[solver])
        assert plain.counters.relaxed_steps > 0


@settings(max_examples=30, deadline=None)
@given(st.lists(st.floats(0.0, 1.0), min_size=14, max_size=14))
def test_compiled_inertia_and_rmp_cost_equal_their_numpy_formulas(humanoid_robot, u):
    """The kernels behind MKE's ``M`` (CRBA's upper triangle mirrored) and RMP's ``c``."""
    from mgddf_pin.maths.kernels import rmp_linear

    r = humanoid_robot
    q = r.q_min + (r.q_max - r.q_min) * np.array(u)
    H = np.full((r.n, r.n), np.nan)
    r.inertia_into(H)(q)
    assert np.array_equal(H, r.inertia(q)) and np.array_equal(H, H.T)  # numpy's triu formula
    assert np.linalg.eigvalsh(H).min() > 0
    c, q0 = np.empty(r.n), r.q_min + 0.5 * (r.q_max - r.q_min)
    rmp_linear(q, q0, 0.7, c)
    assert np.array_equal(c, 0.7 * (q - q0))



_FINITE = st.floats(-1e3, 1e3, allow_nan=False, allow_subnormal=False)


@settings(max_examples=200, deadline=None)
@given(n=st.integers(1, 20), nu=st.floats(0.01, 50.0), data=st.data())
def test_the_moving_box_product_is_the_full_products_value(n, nu, data):
    """``kernels.moving_box_into`` (the box's four phi terms and its one q term per row) is
    ``affine_into``'s row-by-row sum over all 4 + n terms, in value, on ``GestureLimit``'s
    structure ``[nu P | -nu I]`` with any P, phi and q (zeros and signs included); a G with
    another structure is not what it computes (so the test can fail)."""
    from mgddf_pin.maths.kernels import affine_into, moving_box_into

    G = np.zeros((2 * n, 4 + n))
    G[:n, 4:] = G[n:, 4:] = -nu * np.eye(n)
    G[:, :4] = np.array(data.draw(st.lists(_FINITE | st.just(0.0), min_size=8 * n,
                                           max_size=8 * n))).reshape(2 * n, 4) * nu
    x = np.array(data.draw(st.lists(_FINITE | st.just(0.0) | st.just(-0.0), min_size=4 + n,
                                    max_size=4 + n)))
    full, fast = np.empty(2 * n), np.empty(2 * n)
    affine_into(G, x, full)
    moving_box_into(G, x, fast)
    assert np.array_equal(full, fast)  # (== : -0.0 equals 0.0)
    if n > 1:  # an off-diagonal q coefficient is outside its structure
        G[0, 5], x[5] = 1e3, 1.0  # (a term no sum of these sizes absorbs)
        affine_into(G, x, full)
        moving_box_into(G, x, fast)
        assert not np.array_equal(full, fast)


@pytest.mark.parametrize(("name", "cross"), [("baxter", 0.55), ("talos", 0.45)])
def test_fused_step_on_other_robots_gives_the_interpreted_commands(tmp_path, name, cross):
    """example-robot-data presets (their arms reduced from the full model): the fused step
    applies and gives the interpreted step's commands on a crossing task."""
    from mgddf_pin.io.taskfile import load_task

    path = tmp_path / f"{name}.toml"
    path.write_text(f"""
[robot]
name = "{name}"
[trajectory]
kind = "waypoints"
times = [1.0]
left = [[0.1, -{cross}, 0.03]]
right = [[0.1, {cross}, -0.03]]
duration = 1.2
""")
    s = load_task(path).setup()
    assert s.robot.plain_jacobian
    q, u = s.q0.copy(), np.random.default_rng(1).random(s.robot.n)
    p_ref, J_ref = s.robot.kinematics(s.robot.q_min + (s.robot.q_max - s.robot.q_min) * u)
    p, J = np.zeros(6), np.zeros((6, s.robot.n))
    s.robot.kinematics_into(p, J)(s.robot.q_min + (s.robot.q_max - s.robot.q_min) * u)
    assert np.abs(J - J_ref).max() <= 1e-14 and np.abs(p - p_ref).max() <= 1e-15
    for solver in ("daqp", "proxsuite"):
        made = [Controller(s.robot, s.goal_lower, s.goal_upper,
                           PlannerConfig(solver=solver, compiled=c),
                           duration=s.duration) for c in (True, False)]
        for ctrl in made:
            ctrl.reset(s.q0)
        t = np.arange(1200) * 1e-3
        P, V = s.path.sample(t)
        q = _closed_loop(*made, s.q0, t, P, V, ATOL[solver])
        assert made[0]._fused_step is not None and made[1]._fused_step is None
        assert np.abs(q - s.q0).max() > 0.01  # the arms moved


@pytest.mark.parametrize("solver", ["daqp", "proxsuite"])
def test_fused_step_with_collision_rows_gives_the_interpreted_commands(setup, solver):
    """The collision dampers (a row limit: coal's distances, in Python) are written between the
    kernel and the solve; on the ball catch two shoulder-torso pairs have rows all along."""
    robot, q0, _path, _gl, _gu = setup
    fused, plain = _pair(setup, solver=solver, collision=True)
    t, P, V = _ball_catch_inputs(setup, 6000)
    _closed_loop(fused, plain, q0, t, P, V, CLOSED_LOOP_ATOL[solver])
    assert fused._fused_step is not None and np.count_nonzero(fused.l > -1e29) > 0


def test_fused_daqp_step_on_hands_cross_with_collision_relaxes_alike():
    """Hands that cross with the dampers on: ~1700 relaxed steps, the same commands bit for bit
    (DAQP; ProxSuite's run here is not reproducible to 1e-2 rad/s even between two processes
    of the interpreted step, ProxQP's loose relaxed solves)."""
    from dataclasses import replace
    from pathlib import Path

    from mgddf_pin.io.taskfile import load_task

    task = load_task(Path(__file__).parent.parent / "robots" / "hands_cross.toml")
    s = task.setup()
    made = [Controller(s.robot, s.goal_lower, s.goal_upper,
                       replace(s.config, solver="daqp", collision=True, compiled=c),
                       duration=s.duration) for c in (True, False)]
    for ctrl in made:
        ctrl.reset(s.q0)
    steps = round(s.duration / s.config.dt)
    t = np.arange(steps) * s.config.dt
    P, V = s.path.sample(t)
    _closed_loop(*made, s.q0, t, P, V, 0.0, dt=s.config.dt)
    assert made[0].counters == made[1].counters and made[0].counters.relaxed_steps > 1000


@pytest.mark.parametrize("solver", ["daqp", "proxsuite"])
@pytest.mark.parametrize("method", ["mgddf", "gddf"])
def test_fused_step_with_acceleration_limits_gives_the_interpreted_commands(setup, solver,
                                                                          method):
    """The acceleration limit's viable box (viability.viable_box_into) inside the kernel:
    the same commands and the same conceded steps and joints (MGDDF's first steps concede)."""
    robot, q0, _path, _gl, _gu = setup
    fused, plain = _pair(setup, solver=solver, accel_max=50.0, bounds=BoundParams(method=method))
    t, P, V = _ball_catch_inputs(setup, 6000)
    _closed_loop(fused, plain, q0, t, P, V, CLOSED_LOOP_ATOL[solver])
    fa, pa = fused.acceleration, plain.acceleration
    assert fused._fused_step is not None and plain._fused_step is None
    assert fa.conceded_steps == pa.conceded_steps
    assert np.array_equal(fa.conceded_joints, pa.conceded_joints)
    assert (fa.conceded_steps > 0) == (method == "mgddf")


def _scene(kind: str) -> list:
    """The obstacles of the row-limit runs below: none; the bench's 20 far ones (a third
    moving); the table under the hands with the far ones; a sphere falling between the hands
    (robots/moving_obstacle.toml's, here at t = 1.5 s)."""
    from mgddf_pin.commands.bench import far_scene
    from mgddf_pin.step.limits.obstacles import Obstacle

    if kind == "none":
        return []
    if kind == "far":
        return far_scene(table=False)
    if kind == "table":
        return far_scene()
    return [Obstacle("ball", "sphere", [0.08], [0.49, -0.04, 1.1],
                     times=[0.0, 1.0, 4.0], positions=[[0.49, -0.04, 1.1], [0.49, -0.04, 1.1],
                                                       [0.49, -0.04, -0.4]])]


def _records(ctrl: Controller) -> tuple:
    """The row limits' per-run records (what the run's metrics and --json report)."""
    out = []
    for lim in ctrl.row_limits:
        out.append((lim.name, lim.active_steps, lim.max_active, lim.min_distance,
                    lim.verify_checks, lim.verify_rejections, lim.verify_min,
                    getattr(lim, "pairs_computed", None), getattr(lim, "dropped_steps", None)))
    return tuple(out)


@pytest.mark.parametrize("solver", ["daqp", "proxsuite"])
@pytest.mark.parametrize(("collision", "scene"), [
    (True, "none"), (False, "far"), (True, "far"), (True, "table"), (False, "falling")])
def test_fused_row_limits_give_the_interpreted_commands(setup, solver, collision, scene):
    """The collision and obstacle rows written (and, with DAQP, solved and verified) inside the
    kernel: the interpreted step's commands (DAQP bit for bit), records and counters, through
    steps the kernel finishes alone, steps it leaves to Python (coal's pairs, rows held, an
    obstacle in the way) and a perception update (set_pose) of an obstacle."""
    robot, q0, _path, gl, gu = setup
    made = []
    for compiled in (True, False):
        cfg = PlannerConfig(compiled=compiled, solver=solver, collision=collision)
        ctrl = Controller(robot, gl, gu, cfg, duration=18.0, obstacles=_scene(scene))
        ctrl.reset(q0)
        made.append(ctrl)
    fused, plain = made
    steps = 3000 if scene == "falling" else 1500
    t, P, V = _ball_catch_inputs(setup, steps)
    codes: list[int] = []
    moved = False

    def after_step(k: int) -> None:
        nonlocal moved
        if k == 0:
            _record_codes(fused, codes)
        if scene == "far" and k == 700:  # perception moves one far obstacle, then holds it
            for ctrl in (fused, plain):
                ctrl.obstacles[3].set_pose(np.eye(4), velocity=[0.0, 0.0, 0.01])
            moved = True
        if solver == "daqp":
            assert fused.info.iterations == plain.info.iterations, k

    # (ProxQP's answers on the same QP data follow its buffers' memory alignment, within its
    # tolerance: measured up to 1.2e-6 rad/s with the 40 rows of collision and scene, and
    # 34 against 38 relaxed steps of 1500: its counts are not compared)
    _closed_loop(fused, plain, q0, t, P, V, CLOSED_LOOP_ATOL[solver] if solver == "daqp"
                 else ATOL[solver], after_step=after_step)
    if solver == "daqp":
        assert fused.counters == plain.counters
        assert _records(fused) == _records(plain)
    assert moved or scene != "far"
    if solver == "daqp" and scene != "table":  # the kernel solved most steps itself (the
        assert sum(c >= 0 for c in codes) > 0.5 * len(codes)  # table is always near)
    if scene in ("table", "falling"):  # an obstacle near: Python wrote its rows
        assert PREPARED in codes
        assert fused.obstacle_limit.active_steps > 0


def _crossing_pair(name: str, dt: float | None = None):
    """``mgddf bench``'s crossing of preset ``name`` with the dampers (DAQP; control period
    ``dt`` [s], default the preset's), fused and interpreted: ``(setup, fused, plain, dt, t,
    P, V)``, the path sampled at the steps' times."""
    from dataclasses import replace

    from mgddf_pin.commands.bench import crossing_setup

    s = crossing_setup(name)
    made = []
    for compiled in (True, False):
        cfg = replace(s.config, solver="daqp", collision=True, compiled=compiled,
                      dt=s.config.dt if dt is None else dt)
        ctrl = Controller(s.robot, s.goal_lower, s.goal_upper, cfg, duration=s.duration)
        ctrl.reset(s.q0)
        made.append(ctrl)
    dt = made[0].config.dt
    t = np.arange(int(round(s.duration / dt))) * dt
    P, V = s.path.sample(t)
    return s, made[0], made[1], dt, t, P, V


def _crossing_codes(name: str, dt: float | None = None):
    """``_crossing_pair``'s controllers run through the crossing side by side, and the fused
    step's kernel codes: ``(fused, plain, codes)``."""
    s, fused, plain, dt, t, P, V = _crossing_pair(name, dt)
    codes: list[int] = []

    def after_step(k: int) -> None:
        if k == 0:
            _record_codes(fused, codes)

    _closed_loop(fused, plain, s.q0, t, P, V, 0.0, dt=dt, after_step=after_step)
    return fused, plain, codes


@pytest.mark.parametrize("name", ["baxter", "talos"])
def test_fused_collision_rows_on_a_crossing(name):
    """The hands driven through each other (``mgddf bench``'s crossing, coal's meshes): the
    kernel's rows, its verify of the commands at ``q + dt qd`` (the compiled kinematics and
    distances), its relaxed steps (the first in Python, which binds the relaxed QP's solve;
    then the kernel's relaxation, accepted there, RELAXED, after the corrective rows and
    re-solves of the commands its verify refused), all bit for bit the interpreted step's."""
    fused, plain, codes = _crossing_codes(name)
    assert fused.counters == plain.counters
    assert _records(fused) == _records(plain)
    assert NOT_SOLVED in codes and any(c >= 0 for c in codes)
    # the kernel relaxed most relaxed steps; on Baxter, whose relaxed commands verify often
    # refuses, it wrote the corrective rows and re-solved itself (counted as verify counts)
    relaxed = fused.counters.relaxed_steps
    assert codes.count(RELAXED) > 0.9 * relaxed
    kernel_rejections = fused.collision.verify_rejections - fused.collision._verify_rejections
    assert kernel_rejections > 500 or name == "talos"
    assert fused.collision.verify_rejections == plain.collision.verify_rejections
    # the kernel verified most candidates itself (Python's verify: the rest)
    kernel_checks = fused.collision.verify_checks - fused.collision._verify_checks
    assert kernel_checks > 1000
    assert fused.collision.verify_checks == plain.collision.verify_checks > 1000


def test_fused_leaves_a_refused_command_to_accept():
    """The Baxter crossing at a 4 ms control period (the bench's is 1 ms): the kernel's verify
    refuses some unrelaxed commands (the linear damper rows let the distance at ``q + dt qd``
    fall under ``d_s`` over the longer step) and leaves them to ``Controller._accept`` (CHECK),
    which relaxes them with the corrective rows; the commands, counters and records are the
    interpreted step's, bit for bit. (At 1 ms it refuses none since GJK moves a cylinder's
    point to a hull edge's nearest one, changelog "GJK on a hull's edge or face against a
    cylinder's rim".)"""
    fused, plain, codes = _crossing_codes("baxter", dt=0.004)
    assert fused.counters == plain.counters
    assert _records(fused) == _records(plain)
    assert codes.count(CHECK) >= 5
    assert fused.collision.min_distance >= fused.config.security_distance - 1e-6


@pytest.mark.parametrize("kernel_attempts", [0, 1])
def test_kernel_hands_a_refused_relaxation_back_at_any_attempt(monkeypatch, kernel_attempts):
    """The kernel's relaxation stopped after ``kernel_attempts`` re-solves (of
    ``MAX_VERIFY``): a command its verify still refuses goes to ``Controller._relax`` at that
    attempt (RELAX_CHECK), which writes the corrective rows and re-solves from there; the
    Baxter crossing's commands, counters and records are the interpreted step's, bit for bit."""
    from mgddf_pin.step.compiled import fused as F

    bind = F.FusedStep.bind_relaxed
    monkeypatch.setattr(F.FusedStep, "bind_relaxed",
                        lambda self, qp, ws, speed, _m: bind(self, qp, ws, speed, kernel_attempts))
    fused, plain, codes = _crossing_codes("baxter")
    assert fused.counters == plain.counters
    assert _records(fused) == _records(plain)
    assert codes.count(RELAX_CHECK) > (500 if kernel_attempts == 0 else 10)
    assert codes.count(RELAXED) > 300


def test_verify_taking_damper_rows_on_a_crossing(monkeypatch):
    """No rows kept for verify (``VERIFY_ROWS = 0``) on Baxter's crossing: a corrective row
    must take a damper row (its pair's own, else the farthest pair's). Such a row is masked
    until the next write, so no pair's next-distance prediction (its slip) is read from a
    corrective row; the fused and interpreted steps still agree bit for bit."""
    from mgddf_pin.step.limits import collision

    monkeypatch.setattr(collision, "VERIFY_ROWS", 0)
    s, fused, plain, dt, t, P, V = _crossing_pair("baxter")
    assert fused.collision.rows == fused.collision.main_rows  # none kept for verify
    taken = {"steps": 0, "own": 0}

    def after_step(k: int) -> None:
        for ctrl in (fused, plain):
            lim = ctrl.collision
            if not lim._vtaken:
                continue
            taken["steps"] += ctrl is fused
            owner = {row: pair for pair, row in lim._slot.items()}
            for r in lim._vtaken:
                assert lim._vmask[r] == 1
                pair = owner.get(r)
                if pair is not None:  # its prediction was not read from the corrective row
                    assert np.isnan(lim._pred_d[pair]), (k, r, pair)
                    taken["own"] += 1

    _closed_loop(fused, plain, s.q0, t, P, V, 0.0, dt=dt, after_step=after_step)
    assert taken["steps"] > 0 and taken["own"] > 0  # the branch ran
    assert fused.counters == plain.counters
    assert _records(fused) == _records(plain)
    # (verify accepts a distance VERIFY_TOL under d_s: coal's noise, e.g. 4e-11 m here)
    assert fused.collision.min_distance >= fused.collision.d_s - collision.VERIFY_TOL

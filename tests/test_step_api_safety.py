"""The step's API cannot corrupt memory or be used unsafely: caller buffers are checked before
anything is written, copies and pickles are refused, concurrent steps are refused; odd but
valid inputs (numpy scalars, fractions as ``t``) work and odd invalid ones are refused."""

from __future__ import annotations

import copy
import os
import pickle
import subprocess
import sys
import textwrap
import threading
from fractions import Fraction

import numpy as np
import pytest

from mgddf_pin import Controller, ControllerUseError, StepInputError
from mgddf_pin.io import humanoid
from mgddf_pin.model.robot import DualArm, embedded_urdf
from mgddf_pin.step.config import PlannerConfig

DT = 1e-3


def _ctrl(setup, **config) -> Controller:
    robot, q0, _path, gl, gu = setup
    ctrl = Controller(robot, gl, gu, PlannerConfig(**config), duration=18.0)
    ctrl.reset(q0)
    return ctrl


def _inputs(setup, k):
    _robot, q0, path, _gl, _gu = setup
    p, v = path.sample(k * DT)
    return k * DT, q0, p, v


BAD_OUTS = {
    "too small": lambda n: np.zeros(3),
    "too large": lambda n: np.zeros(n + 1),
    "2-D": lambda n: np.zeros((1, n)),
    "float32": lambda n: np.zeros(n, np.float32),
    "int": lambda n: np.zeros(n, np.int64),
    "read-only": lambda n: np.broadcast_to(np.zeros(1), (n,)),
    "list": lambda n: [0.0] * n,
    "view of too few": lambda n: np.zeros(2 * n)[: n - 3],
}


@pytest.mark.parametrize("solver", ["daqp", "proxsuite"])
@pytest.mark.parametrize("bad", list(BAD_OUTS))
def test_a_bad_out_buffer_is_refused_before_anything_is_written(setup, solver, bad):
    robot = setup[0]
    ctrl, twin = _ctrl(setup, solver=solver), _ctrl(setup, solver=solver)
    for k in range(3):  # the fused step is built (its compiled path is the one at risk)
        np.testing.assert_array_equal(ctrl.step(*_inputs(setup, k)), twin.step(*_inputs(setup, k)))
    guard = np.full(4 * robot.n, 7.0)
    out = BAD_OUTS[bad](robot.n)
    if isinstance(out, np.ndarray) and out.base is None and out.flags.writeable:
        guard[: out.size] = 0.0
    with pytest.raises(StepInputError, match="out"):
        ctrl.step(*_inputs(setup, 3), out=out)
    assert (guard[out.size if isinstance(out, np.ndarray) else 0:] == 7.0).all()
    if isinstance(out, np.ndarray) and out.flags.writeable:
        assert not out.any()  # nothing written into it
    # the controller is as it was: the next step equals the twin's
    for k in range(3, 6):
        np.testing.assert_array_equal(ctrl.step(*_inputs(setup, k)), twin.step(*_inputs(setup, k)))
    assert ctrl.counters.rejected == 1 and ctrl.counters.steps == twin.counters.steps


def test_a_strided_or_exact_out_buffer_is_written(setup):
    robot = setup[0]
    ctrl, twin = _ctrl(setup, solver="daqp"), _ctrl(setup, solver="daqp")
    big = np.zeros(2 * robot.n)
    for k in range(5):
        view = big[::2]
        got = ctrl.step(*_inputs(setup, k), out=view)
        assert got is view
        np.testing.assert_array_equal(view, twin.step(*_inputs(setup, k)))
        assert not big[1::2].any()


def test_copy_deepcopy_and_pickle_are_refused(setup):
    ctrl = _ctrl(setup, solver="proxsuite")
    ctrl.step(*_inputs(setup, 0))
    for make in (copy.copy, copy.deepcopy, pickle.dumps):
        with pytest.raises(ControllerUseError, match="cannot be copied or pickled"):
            make(ctrl)
    ctrl.step(*_inputs(setup, 1))  # still works


def test_a_dual_arm_copy_gets_its_own_step_slot():
    robot = DualArm(embedded_urdf(), humanoid.LEFT_FRAME, humanoid.RIGHT_FRAME)
    twin = pickle.loads(pickle.dumps(robot))
    assert twin.step_slot is not robot.step_slot and twin.n == robot.n


def test_the_step_slot_is_taken_once_and_given_back():
    """The robot's slot (StepSlot): taken, a second take is refused; given back after the
    block, even when it raised; a step that raised gives it back too."""
    robot = DualArm(embedded_urdf(), humanoid.LEFT_FRAME, humanoid.RIGHT_FRAME)
    slot = robot.step_slot
    with slot:
        assert len(slot) == 0
        with pytest.raises(ControllerUseError, match="another thread"), slot:
            pass
        assert len(slot) == 0  # the refused take gave nothing back
    assert list(slot) == [True]
    with pytest.raises(KeyError), slot:
        raise KeyError("inside the block")
    assert list(slot) == [True]
    q0 = humanoid.start_posture()
    ctrl = Controller(robot, *humanoid.goal_band(), PlannerConfig(solver="daqp"), duration=1.0)
    ctrl.reset(q0)
    with pytest.raises(StepInputError):
        ctrl.step(0.0, np.full(robot.n, np.nan), np.zeros((2, 3)), np.zeros((2, 3)))
    assert list(slot) == [True]


def test_a_step_while_another_thread_steps_is_refused(setup):
    """Deterministically: the robot's step lock is held (as a step in another thread holds
    it); a step on this robot is refused and changes nothing."""
    robot = setup[0]
    ctrl, twin = _ctrl(setup, solver="daqp"), _ctrl(setup, solver="daqp")
    ctrl.step(*_inputs(setup, 0))
    twin.step(*_inputs(setup, 0))
    other = _ctrl(setup, solver="daqp")  # a second controller on the same DualArm
    held = threading.Event()
    release = threading.Event()

    def holder():
        with robot.step_slot:
            held.set()
            release.wait(5.0)

    thread = threading.Thread(target=holder)
    thread.start()
    held.wait(5.0)
    try:
        for c in (ctrl, other):
            with pytest.raises(ControllerUseError, match="another thread"):
                c.step(*_inputs(setup, 1))
    finally:
        release.set()
        thread.join()
    np.testing.assert_array_equal(ctrl.step(*_inputs(setup, 1)), twin.step(*_inputs(setup, 1)))


def test_two_threads_stepping_one_robot_never_crash(setup):
    """Two threads each stepping their own controller on one DualArm: every call either
    returns the command it would return alone or is refused; nothing else happens."""
    robot, q0, path, gl, gu = setup
    ref = _ctrl(setup, solver="daqp")
    expected = [ref.step(*_inputs(setup, k)).copy() for k in range(300)]
    results: list[list] = [[], []]

    def run(slot: int) -> None:
        ctrl = Controller(robot, gl, gu, PlannerConfig(solver="daqp"), duration=18.0)
        ctrl.reset(q0)
        k = 0
        while k < 300:
            try:
                qd = ctrl.step(*_inputs(setup, k))
            except ControllerUseError:
                results[slot].append("refused")
                continue  # retry the same step
            results[slot].append(np.array_equal(qd, expected[k]))
            k += 1

    threads = [threading.Thread(target=run, args=(i,)) for i in range(2)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    for r in results:
        assert r.count(True) == 300 and False not in r


def test_time_as_any_real_number_and_refusals(setup):
    ctrl, twin = _ctrl(setup, solver="daqp"), _ctrl(setup, solver="daqp")
    _t, q, p, v = _inputs(setup, 1)
    a = ctrl.step(np.int64(0), q, p, v)
    b = twin.step(0.0, q, p, v)
    np.testing.assert_array_equal(a, b)
    np.testing.assert_array_equal(ctrl.step(Fraction(1, 1000), q, p, v), twin.step(1e-3, q, p, v))
    np.testing.assert_array_equal(ctrl.step(np.float32(0.002), q, p, v),
                                  twin.step(float(np.float32(0.002)), q, p, v))
    for bad, why in ((1e308, "beyond"), (float("nan"), "finite"), ("1", "real number"),
                     (True, "real number"), (1 + 0j, "real number"), (10**400, "finite")):
        with pytest.raises(StepInputError, match=why):
            ctrl.step(bad, q, p, v)
    # nothing changed: real times still work
    np.testing.assert_array_equal(ctrl.step(0.003, q, p, v), twin.step(0.003, q, p, v))


@pytest.mark.parametrize("where", ["q", "p_des", "v_des"])
def test_complex_inputs_are_refused(setup, where):
    ctrl = _ctrl(setup, solver="daqp")
    t, q, p, v = _inputs(setup, 0)
    args = {"q": q, "p_des": p, "v_des": v}
    args[where] = args[where].astype(complex)
    with pytest.raises(StepInputError, match=f"{where} has complex values"):
        ctrl.step(t, args["q"], args["p_des"], args["v_des"])


ABUSE = textwrap.dedent("""
    import copy, pickle, threading
    import numpy as np
    from mgddf_pin import Controller, ControllerUseError, StepInputError, humanoid
    from mgddf_pin.step.config import PlannerConfig
    from mgddf_pin.model.robot import DualArm, embedded_urdf
    from mgddf_pin.maths.hand_paths import ball_catch

    robot = DualArm(embedded_urdf(), humanoid.LEFT_FRAME, humanoid.RIGHT_FRAME)
    q0 = humanoid.start_posture()
    gl, gu = humanoid.goal_band()
    path = ball_catch(robot.hand_positions(q0), 0.06, 18.0)
    n = robot.n
    outs = [np.zeros(3), np.zeros(n + 5)[1:4], np.zeros(n, np.float32), np.zeros((2, n)),
            np.broadcast_to(np.zeros(1), (n,)), np.zeros(n)[::-1][:3], "x", None]
    inputs = [np.zeros(3), np.zeros(n + 1), np.zeros((n, 1)), np.full(n, np.nan),
              np.zeros(n, np.float32), np.zeros(2 * n)[::2], q0.astype(complex), [0.0] * n]
    refused = 0
    for solver in ("daqp", "proxsuite"):
        for extra in ({}, {"collision": True}, {"accel_max": 5.0}):
            ctrl = Controller(robot, gl, gu, PlannerConfig(solver=solver, **extra), duration=18.0)
            for rep in range(3):
                ctrl.reset(q0)
                for k in range(60):
                    p, v = path.sample(k * 1e-3)
                    try:
                        ctrl.step(k * 1e-3, q0, p, v, out=outs[k % len(outs)])
                    except StepInputError:
                        refused += 1
                    try:
                        ctrl.step(k * 1e-3, inputs[k % len(inputs)], p, v)
                    except StepInputError:
                        refused += 1
                    for make in (copy.copy, copy.deepcopy, pickle.dumps):
                        try:
                            make(ctrl)
                        except ControllerUseError:
                            refused += 1
            errors = []

            def hammer():
                try:
                    for k in range(200):
                        p, v = path.sample(k * 1e-3)
                        try:
                            ctrl.step(1.0 + k * 1e-3, q0, p, v, out=np.zeros(n))
                        except ControllerUseError:
                            pass
                except Exception as exc:
                    errors.append(exc)

            threads = [threading.Thread(target=hammer) for _ in range(3)]
            for t in threads:
                t.start()
            for t in threads:
                t.join()
            assert not [e for e in errors if not isinstance(e, StepInputError)], errors
    print("refused", refused)
""")


def test_api_abuse_under_faulthandler_and_malloc_checks():
    """Wrong shapes, dtypes, views, read-only and too-small buffers, copies, resets and
    threads, in a process with faulthandler on and glibc's heap checks (MALLOC_CHECK_=3):
    the process ends normally (a write past a buffer would abort it)."""
    env = dict(os.environ, MALLOC_CHECK_="3", MALLOC_PERTURB_="165", PYTHONFAULTHANDLER="1")
    proc = subprocess.run([sys.executable, "-X", "faulthandler", "-c", ABUSE], env=env,
                          capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert "Fatal Python error" not in proc.stderr
    refused = int(proc.stdout.split()[-1])
    assert refused > 2000

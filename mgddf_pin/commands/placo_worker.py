"""PlaCo's row of ``mgddf bench``, run in PlaCo's own Python environment.

Usage: ``<placo-python> placo_worker.py IN.npz OUT.npz``

PlaCo 0.10.2 pins ``pin==3.8.0`` while ``mgddf_pin`` runs on Pinocchio 4, so this script runs
in another interpreter, by file path, and imports only the standard library, numpy and placo
(never ``mgddf_pin``). :mod:`mgddf_pin.commands.placo_row` writes ``IN.npz``, runs it and computes
the
metrics from the returned joint trajectory with our own code.

``IN.npz`` (lengths [m], angles [rad], times [s]):

================  =========  ===========================================================
``urdf``          ()         URDF path
``arm_joints``    (n,)       the arm joint names, left arm first (the columns of ``q``)
``masked``        (m,)       the other actuated joints (torso, head): masked, held still
``joint_names``   (J,)       every actuated joint whose start value is given ...
``joint_start``   (J,)       ... and that value [rad or m]
``left_frame``    ()         left hand frame name
``right_frame``   ()         right hand frame name
``p_des``         (K+1,2,3)  desired hand positions, world frame [m]; ``p_des[0]`` unused
``dt``            ()         control period [s] (PlaCo's ``solver.dt``)
``qd_max``        (n,)       joint velocity limits of the arm joints [rad/s]
``rounds``        ()         how many times the whole task is run
================  =========  ===========================================================

The task, the way a PlaCo user writes it: ``RobotWrapper(urdf, Flags.ignore_collisions)`` (no
self-collision pairs: the solver uses none; PlaCo adds a floating base, masked with
``mask_fbase(True)``; at its identity placement PlaCo's world is the URDF root, as in ours),
``KinematicsSolver`` with two hard position tasks, ``enable_joint_limits(True)``,
``enable_velocity_limits(True)`` (``|dq| <= dt qd_max``, limits set per joint with
``set_velocity_limit``), the torso and head masked with ``mask_dof``. Each step: set both
targets to ``p_des[k+1]``, ``solve(True)``, ``update_kinematics()``; it is timed with
``time.perf_counter_ns``. A step where PlaCo raises (an infeasible QP) is counted, the state
is left as it was.

``OUT.npz``: ``step_ns`` (rounds, K) [ns]; ``q`` (K+1, n) arm joints of the last round [rad];
``failures`` (rounds,); ``hands_q0`` (2, 3) PlaCo's hand positions at the start [m];
``qd_max_used``, ``q_min_used``, ``q_max_used`` (n,): the limits as PlaCo's model holds them;
``base_moved_m``: largest displacement of the floating base [m]; ``masked_moved``: of the
masked joints [rad or m]; ``placo_version``, ``pin_version``. On bad input it prints one line
on stderr and exits with status 2.
"""

from __future__ import annotations

import importlib.metadata
import sys
import time

import numpy as np


def _text(a: np.ndarray) -> str:
    return str(a.item() if isinstance(a, np.ndarray) else a)


def run(inp: dict) -> dict:
    """Run the task ``inp`` (the ``IN.npz`` arrays) with PlaCo; return the ``OUT.npz`` arrays."""
    import placo

    urdf = _text(inp["urdf"])
    arm = [str(s) for s in inp["arm_joints"]]
    masked = [str(s) for s in inp["masked"]]
    names = [str(s) for s in inp["joint_names"]]
    start = np.asarray(inp["joint_start"], float)
    frames = _text(inp["left_frame"]), _text(inp["right_frame"])
    p_des = np.asarray(inp["p_des"], float)
    dt = float(inp["dt"])
    qd_max = np.asarray(inp["qd_max"], float)
    rounds = int(inp["rounds"])
    if p_des.ndim != 3 or p_des.shape[1:] != (2, 3) or p_des.shape[0] < 2:
        raise ValueError(f"p_des has shape {p_des.shape}; expected (K+1, 2, 3) with K >= 1")
    if qd_max.shape != (len(arm),) or start.shape != (len(names),) or rounds < 1 or dt <= 0:
        raise ValueError("qd_max, joint_start, rounds or dt do not fit the joint lists")
    K = p_des.shape[0] - 1

    step_ns = np.empty((rounds, K), np.int64)
    failures = np.zeros(rounds, np.int64)
    q = np.empty((K + 1, len(arm)))
    base_moved = masked_moved = 0.0
    clock = time.perf_counter_ns
    for r in range(rounds):
        # a fresh robot and solver every round: each round is a whole run from the start
        robot = placo.RobotWrapper(urdf, placo.Flags.ignore_collisions)
        known = set(robot.joint_names())
        for name in [*arm, *masked, *names]:
            if name not in known:
                raise ValueError(f"joint {name!r} is not in PlaCo's model of {urdf}")
        for name, value in zip(names, start, strict=True):
            robot.set_joint(name, float(value))
        for name, v in zip(arm, qd_max, strict=True):
            robot.set_velocity_limit(name, float(v))
        robot.update_kinematics()
        base0 = robot.get_T_world_fbase()[:3, 3].copy()
        idx = np.array([robot.get_joint_offset(name) for name in arm])
        midx = np.array([robot.get_joint_offset(name) for name in masked], int)
        masked0 = robot.state.q[midx]
        if r == 0:
            hands_q0 = np.stack([robot.get_T_world_frame(f)[:3, 3] for f in frames])
            vidx = np.array([robot.get_joint_v_offset(name) for name in arm])
            qd_max_used = np.array(robot.model.velocityLimit)[vidx]
            lims = np.array([robot.get_joint_limits(name) for name in arm], float)

        solver = placo.KinematicsSolver(robot)
        solver.mask_fbase(True)
        for name in masked:
            solver.mask_dof(name)
        solver.enable_joint_limits(True)
        solver.enable_velocity_limits(True)
        solver.dt = dt
        left = solver.add_position_task(frames[0], p_des[0, 0].copy())
        left.configure("left hand", "hard", 1.0)
        right = solver.add_position_task(frames[1], p_des[0, 1].copy())
        right.configure("right hand", "hard", 1.0)

        q[0] = robot.state.q[idx]
        solve, update = solver.solve, robot.update_kinematics
        times = step_ns[r]
        for k in range(K):
            t0 = clock()
            left.target_world = p_des[k + 1, 0]
            right.target_world = p_des[k + 1, 1]
            try:
                solve(True)
            except RuntimeError:  # PlaCo's QPError: the step is counted, the state kept
                failures[r] += 1
            update()
            times[k] = clock() - t0
            q[k + 1] = robot.state.q[idx]
        base_moved = max(base_moved, float(np.linalg.norm(
            robot.get_T_world_fbase()[:3, 3] - base0)))
        masked_moved = max(masked_moved, float(np.abs(robot.state.q[midx] - masked0).max(
            initial=0.0)))

    return {"step_ns": step_ns, "q": q, "failures": failures, "hands_q0": hands_q0,
            "qd_max_used": qd_max_used, "q_min_used": lims[:, 0], "q_max_used": lims[:, 1],
            "base_moved_m": np.float64(base_moved), "masked_moved": np.float64(masked_moved),
            "placo_version": np.array(importlib.metadata.version("placo")),
            "pin_version": np.array(importlib.metadata.version("pin"))}


def main(argv: list[str]) -> int:
    """``placo_worker.py IN.npz OUT.npz``; exit status 0, or 2 with one line on stderr."""
    if len(argv) != 2:
        print("usage: placo_worker.py IN.npz OUT.npz", file=sys.stderr)
        return 2
    try:
        with np.load(argv[0]) as f:
            inp = {k: f[k] for k in f.files}
        out = run(inp)
    except ImportError as exc:
        print(f"placo_worker: error: {exc} in {sys.executable} (install placo==0.10.2 "
              f"there, or use mgddf bench --placo-setup)", file=sys.stderr)
        return 2
    except (OSError, KeyError, ValueError) as exc:
        print(f"placo_worker: error: {exc}", file=sys.stderr)
        return 2
    np.savez(argv[1], **out)
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))

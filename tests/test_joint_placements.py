"""The compiled forward kinematics (maths.joint_placements) against Pinocchio's, and the
collision check that uses it against the same check on Pinocchio's placements."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pinocchio as pin
import pytest
from test_collision_speed import ROBOTS, _postures, _setup  # tests/ is on sys.path

from mgddf_pin.maths.distances import GJK_STALL_GAP
from mgddf_pin.maths.joint_placements import (
    J_KIND,
    REVOLUTE_AXIS,
    joint_jacobians,
    joint_placements,
)
from mgddf_pin.model.kinematic_tree import KNOWN, joint_table
from mgddf_pin.step.compiled import collision_pairs as K
from mgddf_pin.step.controller import Controller


@pytest.mark.parametrize("name", list(ROBOTS))
def test_joint_placements_are_pinocchios(name):
    """Every joint's world rotation and translation at 300 random postures (and at a corner
    of the limits) of every robot a collision test uses, to 1e-12; a robot with a joint it
    does not know (PR2's continuous joints) gets no table."""
    robot = _setup(name).robot
    m = robot.model
    tree = joint_table(m)
    kinds = {j.shortname() for j in list(m.joints)[1:]}
    if tree is None:
        assert not robot._identity or kinds - KNOWN, kinds
        return
    d = m.createData()
    out = np.zeros((m.njoints, 12))
    Q = _postures(robot, 300, seed=3)
    Q = np.vstack([Q, np.clip(np.where(np.arange(robot.n) % 2, 9.0, -9.0), robot.q_min,
                              robot.q_max)])
    worst = 0.0
    for q in Q:
        config = robot.configuration(q)
        pin.forwardKinematics(m, d, config)
        joint_placements(config, tree, out)
        for j in range(m.njoints):
            M = d.oMi[j]
            worst = max(worst, np.abs(out[j, :9] - M.rotation.reshape(-1, order="F")).max(),
                        np.abs(out[j, 9:] - M.translation).max())
    assert worst < 1e-12, worst


@pytest.mark.parametrize("name", list(ROBOTS))
def test_joint_jacobians_are_pinocchios(name):
    """``joint_jacobians`` from the compiled placements: Pinocchio's ``data.J`` after
    ``computeJointJacobians`` at 100 random postures of every robot with a tree table, every
    column, to 1e-12."""
    robot = _setup(name).robot
    m = robot.model
    tree = joint_table(m)
    if tree is None:
        return
    d = m.createData()
    out = np.zeros((m.njoints, 12))
    J = np.zeros(6 * m.nv)
    worst = 0.0
    for q in _postures(robot, 100, seed=4):
        config = robot.configuration(q)
        pin.computeJointJacobians(m, d, config)
        joint_placements(config, tree, out)
        J[:] = np.nan
        joint_jacobians(out, tree, J)
        worst = max(worst, np.abs(J.reshape(m.nv, 6).T - d.J).max())
    assert worst < 1e-12, worst


def test_the_tree_table_knows_unaligned_axes_and_refuses_other_joints():
    """The embedded humanoid has a revolute joint about a tilted axis (computed by
    Rodrigues); a model with a prismatic joint gets no table (Pinocchio's kinematics)."""
    humanoid = _setup("humanoid").robot.model
    tree = joint_table(humanoid)
    assert tree is not None and (tree[:, J_KIND] == REVOLUTE_AXIS).any()
    m = pin.Model()
    j1 = m.addJoint(0, pin.JointModelRZ(), pin.SE3.Identity(), "a")
    m.addJoint(j1, pin.JointModelPX(), pin.SE3.Random(), "b")
    assert joint_table(m) is None
    m2 = pin.Model()
    m2.addJoint(0, pin.JointModelRUBZ(), pin.SE3.Identity(), "continuous")
    assert joint_table(m2) is None


def test_verify_on_compiled_placements_is_verify_on_pinocchios():
    """At the states of the Baxter crossing (every 7th step of 2000: pairs near ``d_s``),
    the check of the step's command and of three times it at ``q + dt qd`` on the compiled
    placements and on Pinocchio's (``placed`` 1, the path of a model the compiled
    kinematics does not cover), from the same GJK warm starts: the same candidates,
    distances equal to 2e-10 m (GJK's gap is 1e-11 m; one that rounding stalls returns its
    lower bound, within ``GJK_STALL_GAP`` = 1e-10 m) and the same verdict unless a distance
    is that close to its threshold. (A GJK that rounding stops on one side only leaves that
    pair to coal there: under 2 % of the pairs.)"""
    from mgddf_pin.commands.bench import crossing_setup

    s = crossing_setup("baxter")
    cfg = replace(s.config, solver="daqp", collision=True)
    ctrl = Controller(s.robot, s.goal_lower, s.goal_upper, cfg, duration=s.duration)
    ctrl.reset(s.q0)
    lim = ctrl.collision
    ip, fp, state = lim._ip, lim._fp, lim._state
    m, vdata = s.robot.model, lim._vdata
    dt = cfg.dt
    P, V = s.path.sample(np.arange(2000) * dt)
    q = s.q0.copy()
    checked = failed = rows_compared = rows_coal = 0
    worst = 0.0
    for k in range(2000):
        qd = ctrl.step(k * dt, q, P[k], V[k])
        for scale in (1.0, 3.0) if k % 7 == 0 else ():  # the command, and one too far
            cand = scale * qd
            verdicts, rows = [], []
            guess = lim._guess.copy()  # GJK's warm starts: the same for both
            for placed in (0, 1):
                state[K.S_VMEMO] = 0  # (computed again, not the kept verdict)
                lim._guess[...] = guess
                if placed:
                    pin.forwardKinematics(m, vdata, q + dt * cand)
                verdicts.append(K.verify_check(q, cand, placed, ip, fp))
                count = int(state[K.S_VCOUNT])
                rows.append((lim._vdue[:count].copy(), lim._VW[:count].copy()))
            (due0, W0), (due1, W1) = rows
            assert np.array_equal(due0, due1)
            d0, d1 = W0[:, K.W_D], W1[:, K.W_D]
            ok = ~(np.isnan(d0) | np.isnan(d1))  # (NaN: GJK stopped, coal's distance)
            rows_compared += int(ok.sum())
            rows_coal += int((~ok).sum())
            if len(due0):
                checked += 1
                worst = max(worst, float(np.abs(d0[ok] - d1[ok]).max(initial=0.0)))
                target = np.minimum(lim.d_s, lim._lower[due0]) - 1e-9
                if verdicts[0] != verdicts[1] and min(verdicts) >= 0:
                    assert np.abs(d0[ok] - target[ok]).min() < 2 * GJK_STALL_GAP
                failed += verdicts[0] > 0
        q += dt * qd
    assert worst < 2 * GJK_STALL_GAP, worst
    assert checked > 100 and failed > 0 and rows_coal < 0.02 * rows_compared


def test_a_model_without_compiled_kinematics_keeps_the_collision_guarantee():
    """The Baxter crossing with the compiled kinematics off (``NEEDS_KINEMATICS``:
    ``verify`` runs Pinocchio's ``forwardKinematics``, then the same check): every pair at
    or above ``d_s`` (to 1e-9 m), candidates rejected and cut back by corrective rows."""
    from mgddf_pin.commands.bench import crossing_setup

    s = crossing_setup("baxter")
    cfg = replace(s.config, solver="daqp", collision=True)
    ctrl = Controller(s.robot, s.goal_lower, s.goal_upper, cfg, duration=s.duration)
    ctrl.reset(s.q0)
    ctrl.collision._ip[K.I_NTREE] = 0  # as for a model with a joint it does not know
    dt = cfg.dt
    steps = int(round(s.duration / dt))
    P, V = s.path.sample(np.arange(steps) * dt)
    q = s.q0.copy()
    for k in range(steps):
        q += dt * ctrl.step(k * dt, q, P[k], V[k])
    lim = ctrl.collision
    assert lim.verify_rejections > 0 and lim._verify_checks > 1000
    assert lim.min_distance >= lim.d_s - 1e-9 and lim.verify_min >= lim.d_s - 1e-9
    assert ctrl.counters.limit_conflicts == 0
    assert min(lim.model.distances(q)) >= lim.d_s - 1e-9


@pytest.mark.parametrize("name", ["baxter", "talos"])
def test_verify_candidates_are_the_pairs_whose_bound_is_under_d_s(name):
    """``verify_check``'s candidates (``_candidates``: the pairs with ``lower - (m_a + m_b) <
    d_s``, ``m_g = R_g |dt qd|``, behind the test ``min lower - 2 max m >= d_s`` that skips the
    scan) against that definition computed here, in the same order of operations, at the
    crossing's states every 25th step, for commands scaled to put the skip test at its edge
    (``s*``: ``min lower - 2 max m = d_s``) and on either side of it."""
    from mgddf_pin.commands.bench import crossing_setup

    s = crossing_setup(name)
    cfg = replace(s.config, solver="daqp", collision=True)
    ctrl = Controller(s.robot, s.goal_lower, s.goal_upper, cfg, duration=s.duration)
    ctrl.reset(s.q0)
    lim = ctrl.collision
    ip, fp, state = lim._ip, lim._fp, lim._state
    dt, d_s, pairs, R = cfg.dt, lim.d_s, lim._pairs, lim._R
    steps = int(round(s.duration / dt))
    P, V = s.path.sample(np.arange(steps) * dt)
    q = s.q0.copy()
    seen = {"none": 0, "some": 0}
    for k in range(steps):
        qd = ctrl.step(k * dt, q, P[k], V[k])
        if k % 25 == 0 and np.abs(qd).max() > 0:
            lower = lim._lower.copy()
            unit = [sum(float(R[g, i]) * abs(dt * float(qd[i])) for i in range(len(qd)))
                    for g in range(len(R))]
            edge = (float(lower.min()) - d_s) / (2 * max(unit))
            for scale in (edge, edge * (1 + 1e-12), edge * (1 - 1e-12), 0.5 * edge, 2 * edge,
                          1.0):
                cand = scale * qd
                step = [abs(x * dt) for x in cand.tolist()]
                move = []
                for g in range(len(R)):
                    acc = 0.0
                    for i in range(len(step)):
                        acc += float(R[g, i]) * step[i]
                    move.append(acc)
                want = [j for j, (a, b) in enumerate(pairs)
                        if float(lower[j]) - (move[a] + move[b]) < d_s]
                state[K.S_VMEMO] = 0
                guess = lim._guess.copy()
                K.verify_check(q, cand, 0, ip, fp)
                lim._guess[...] = guess  # (the crossing's own warm starts, as they were)
                count = int(state[K.S_VCOUNT])
                assert lim._vdue[:count].tolist() == want, (k, scale)
                seen["some" if want else "none"] += 1
        q += dt * qd
    assert seen["none"] > 50 and seen["some"] > 50, seen

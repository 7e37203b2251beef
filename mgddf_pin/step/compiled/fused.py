"""The fused step: the control step after Pinocchio in one compiled call.

When the hands' position task (:class:`~.HandPositionTask`) comes first and
the box is the default one -- the velocity limits then the moving-limit box
(:class:`~.VelocityLimit`, :class:`~.GestureLimit`), or
the
acceleration limit's box (:class:`~.AccelerationLimit`) -- with MVN, RMP or
MKE,
on a model whose joints are the controlled joints in Pinocchio's order
(``DualArm.plain_jacobian``: the arms, or the torso then the arms, as on Talos), :class:`FusedStep`
runs what :meth:`Controller.step <mgddf_pin.step.controller.Controller.step>` would run after its
input checks, with the same compiled functions (:mod:`mgddf_pin.maths.kernels`)::

    q and the targets finite, the targets nearer than 1000 km?   else REDO (the interpreted
                                                 step: its error, or its scaled QP)
    sigma(t) still on the moving limits' stretch?  else REDO (the interpreted step re-cuts it)
    [p_d | pd_dot] -> y;  f, J from Pinocchio's joint Jacobians;  b = pd_dot + K (p_d - f)
    box = clip(nu (L(t) - q), -qd_max, qd_max)       (eq. 34)
      or, with the acceleration limit, its viable box around L(t) (viability.viable_box_into)
    RMP: c = lambda (q - q0);  MKE: M = CRBA(q)'s upper triangle, mirrored (CRBA: before),
      plus the torso weight's diagonal w_t P_t (MVN's and RMP's constant M holds it already)
      (no cost with soft tasks: the controller writes M + their rows)
    the row limits, when the step has only the collision and obstacle limits (_row_limits):
      the collision broad phase and, with no pair for coal and no braking rows, its rows
      and records (collision_pairs.due_pairs, as CollisionLimit.write runs it);
      the obstacles' bounds from the joint placements: every pair at or beyond d_i with no
      row held is an idle step (obstacle_bounds.obstacles_idle: write would add nothing)
      rows left to Python (coal's pairs, rows held, braking rows)?   PREPARED
    DAQP: daqp_update_ldp + daqp_solve, warm       (else return PREPARED: see below)
    qd = clip(x, box)                               solved: its iteration count (>= 0)
    with rows: Controller._accept's tests (_accepted: every row met to ROW_TOL, the
      collision verify at q + dt qd with the compiled kinematics and distances, the idle
      obstacles' first test) and the row limits' commit; a test that does not pass, or a
      distance left to coal, returns CHECK (_accept decides; the verify's verdict is kept
      for it: collision_pairs.verify_check)

PREPARED: the solve is ProxSuite's, or Python work is left before it -- further tasks
(orientation, relative, user tasks), the row limits' rows the kernel left (``done``: what
it did), a user's row limit, soft costs -- which the controller then does in the interpreted
step's order (``Controller._after_kernel``) before the solver's in-place solve; a ProxSuite
command on a step whose rows the kernel wrote is accepted by the same tests in one call
(:func:`accept_rows`). The kernel's order differs from the interpreted step's only in writing
the box before those rows, and neither reads the other.

What it does not cover it hands back (REDO before anything is written, NOT_SOLVED after the
solve): the controller then runs its interpreted code for that step — the error of bad input,
the scaled QP of a far target, the relaxation, the fallback — so there is one definition of
each. Only the Python of the step is removed, not a case: ``tests/test_fused.py`` runs both on
the same inputs and compares every command.

The kernel reads the controller's buffers through a table of addresses (``ip``, int64) and its
scalars from ``fp`` (float64, its address at ``ip[I_FP]``); :class:`FusedStep` keeps every
addressed array referenced, and is dropped by the controller's ``reset`` (rebuilt on the first
step of the run).
"""

from __future__ import annotations

import math

import numpy as np
import pinocchio as pin
from numba import float64, int32, int64, njit, types

from ...maths.kernels import (
    affine_into,
    farkas_infeasible,
    hand_kinematics,
    hand_rhs,
    moving_box_into,
    penalised_cost,
    relaxed_certificate,
    rmp_linear,
    rows_met,
    shorten_hands,
    sigmoid_phi,
    symmetric_from_upper,
)
from ...maths.viability import viable_box_into
from ..solvers.daqp_workspace import UPDATE_D, UPDATE_M, UPDATE_RINV, UPDATE_V
from .collision_pairs import F_ACCEL as CF_ACCEL
from .collision_pairs import F_SIZE as CF_SIZE
from .collision_pairs import I_SIZE as CI_SIZE
from .collision_pairs import I_STATE as CI_STATE
from .collision_pairs import (
    S_CHECKS,
    S_GATE,
    S_INSIDE,
    S_PRED,
    S_REJECTS,
    S_SIZE,
    commit_rows,
    corrective_rows,
    due_pairs,
    verify_check,
)
from .ffi import (
    b_view,
    call_i_ipp,
    call_v_pp,
    f64_view,
    f64_view2,
    i32_view,
    i64_view,
    i64_view2,
)
from .obstacle_bounds import (
    OF_SIZE,
    OI_QDPREV,
    OI_SIZE,
    OI_STATE,
    OS_CHECKS,
    OS_SIZE,
    obstacles_accept,
    obstacles_idle,
)

REDO, NOT_SOLVED, PREPARED, UPDATE_FAILED, CHECK = -2, -1, -3, -4, -5
# the hard QP not solved, its relaxation done here (_relaxed: Controller._relax's first solve):
# solved and accepted (the rows committed); solved, the acceptance Python's; not solved
# (and its update refused, 0 iterations, as Python's in-place solve reports it); the codes
# from RELAXED down are these
RELAXED, RELAX_CHECK, RELAX_NOT_SOLVED, RELAX_UPDATE_FAILED = -6, -7, -8, -9
# [m^2 + (m/s)^2] targets this far (|p_des|^2 + |v_des|^2) are shortened before the first
# solve (the interpreted step's scaled QP; the controller reads it from here)
FAR_TARGETS2 = 1e12

# the address table ip (int64): sizes, then addresses
(I_N, I_NB, I_Y, I_ROWS, I_BOUNDS, I_JT, I_TL, I_TR, I_SUPPORT, I_G, I_GX, I_VBOX, I_RAW, I_X,
 I_DAQP, I_UPDATE, I_SOLVE, I_WORK, I_QP, I_RES, I_FLAGS, I_MASK, I_RMP, I_C, I_Q0, I_MKE,
 I_INERTIA, I_H, I_ACC, I_GL, I_L, I_QDPREV, I_QMIN, I_QMAX, I_QDMAX, I_AMAX, I_HLO, I_HHI,
 I_SLO, I_SHI, I_CONC, I_TW, I_NIN, I_CBLK, I_LBLK, I_CIP, I_CFP, I_OIP, I_OFP, I_DONE,
 I_FP, I_RX, I_RWORK, I_RQP, I_RRES, I_RFLAGS, I_RXX, I_RH, I_RG, I_RBOUNDS, I_RROWS, I_RBLK,
 I_NBLK, I_HH, I_GG, I_RMASK, I_CERT, I_CY, I_CMU, I_RLAM, I_RSTAT, I_MAXV, I_SIZE) = range(73)
# (I_CERT, I_CY, I_CMU: the controller's Farkas candidate, Controller._cert [held, steps
# proved], _cert_y, _cert_mu; I_RLAM: the relaxed QP's rows' DAQP multipliers; I_RSTAT: the
# relaxation's [attempt, iterations] (FusedStep.relax_stats); I_MAXV: controller.MAX_VERIFY)
# the scalars fp (float64); F_W, F_SCALE, F_MAXSPEED: the relaxed QP's weight and scale, and
# the hands' speed [m/s] their b is shortened to before it (HandPositionTask.shorten);
# F_PTOL: the hard DAQP's primal_tol, which the certificate proves infeasibility to
(F_TAU, F_TWO_RHO, F_DT, F_SAFE, F_NEXT, F_GAIN, F_LAM, F_ADT, F_NU, F_ROW_TOL, F_W, F_SCALE,
 F_MAXSPEED, F_PTOL, F_SIZE) = range(15)
# what the kernel did of the row limits (ip[I_DONE], int64): the collision broad phase ran
# (due_pairs), the obstacles found idle, every row written
D_COLLISION, D_OBSTACLES, D_COMPLETE, D_SIZE = range(4)


_RV = types.Array(float64, 1, "A", readonly=True)  # inputs: any strides, read-only accepted
_RM = types.Array(float64, 2, "A", readonly=True)


@njit(cache=True, inline="always")
def _row_limits(q, ip):
    """The row limits' part of the step (module doc): the collision limit's broad phase and,
    when coal has no pair, its rows (``collision_pairs.due_pairs``, as ``CollisionLimit.write``
    runs it) unless its gate is closed; the obstacles' bounds (``obstacles_idle``). True when
    every row of the step is written (the solve may follow here)."""
    done = i64_view(ip[I_DONE], D_SIZE)
    done[D_COLLISION] = done[D_OBSTACLES] = 0
    complete = True
    if ip[I_CIP] != 0:
        cip, cfp = i64_view(ip[I_CIP], CI_SIZE), f64_view(ip[I_CFP], CF_SIZE)
        state = i64_view(cip[CI_STATE], S_SIZE)
        if state[S_GATE] == 0:
            state[S_PRED] = 0
            due_pairs(q, cip, cfp)  # (and, when complete, the step's records)
            done[D_COLLISION] = 1
            complete = state[S_INSIDE] >= 0
        else:
            complete = False
    if ip[I_OIP] != 0:
        done[D_OBSTACLES] = obstacles_idle(i64_view(ip[I_OIP], OI_SIZE),
                                           f64_view(ip[I_OFP], OF_SIZE))
        complete = complete and done[D_OBSTACLES] != 0
    done[D_COMPLETE] = 1 if complete else 0
    return complete


@njit(cache=True, inline="always")
def _accepted(q, qd, ip, fp):  # (accept_rows below: the same from Python)
    """``Controller._accept``'s tests of the clipped command ``qd`` on a step whose rows the
    kernel wrote (``_judged`` accepted it)."""
    return _judged(q, qd, ip, fp) == 0


@njit(cache=True, inline="always")
def _judged(q, qd, ip, fp):
    """``Controller._accept``'s tests of the clipped command ``qd`` on a step whose rows the
    kernel wrote: every row ``C qd >= l - ROW_TOL``, the collision limit's verify
    (``verify_check``: accepted with no distance left to coal), the idle obstacles' first
    test (``obstacles_accept``); 0 when they pass (counted as the limits' checks, the rows
    committed). Else Python's ``_accept`` decides: -1, or ``m > 0`` when the collision
    verify alone refused it, ``m`` candidates failing (no obstacle limit): the refusal the
    kernel's relaxation corrects itself (``_relaxed``)."""
    n, nin = ip[I_N], ip[I_NIN]
    if not rows_met(f64_view2(ip[I_CBLK], nin, n), f64_view(ip[I_LBLK], nin), qd,
                    fp[F_ROW_TOL]):
        return -1
    if ip[I_CIP] != 0:
        cip = i64_view(ip[I_CIP], CI_SIZE)
        v = verify_check(q, qd, 0, cip, f64_view(ip[I_CFP], CF_SIZE))
        if v != 0:
            return v if v > 0 and ip[I_OIP] == 0 else -1
    if ip[I_OIP] != 0:
        if obstacles_accept(qd, i64_view(ip[I_OIP], OI_SIZE), f64_view(ip[I_OFP], OF_SIZE)) == 0:
            return -1
    # accepted: the command is the step's, committed here as the limits' commit would
    if ip[I_OIP] != 0:
        oip = i64_view(ip[I_OIP], OI_SIZE)
        i64_view(oip[OI_STATE], OS_SIZE)[OS_CHECKS] += 1
        prev = f64_view(oip[OI_QDPREV], n)
        for i in range(n):
            prev[i] = qd[i]
    if ip[I_CIP] != 0:
        cip = i64_view(ip[I_CIP], CI_SIZE)
        i64_view(cip[CI_STATE], S_SIZE)[S_CHECKS] += 1
        commit_rows(qd, 0, cip, f64_view(ip[I_CFP], CF_SIZE))
    return 0


@njit(cache=True, inline="always")
def _clip_finite(x, lo, hi, qd):
    """``Controller._accept``'s clip of ``x`` into ``[lo, hi]``, into ``qd`` (np.maximum, then
    np.minimum, as numpy computes them: NaN kept); True when every entry is finite."""
    finite = True
    for i in range(qd.shape[0]):
        v = x[i]
        if not (v >= lo[i] or v != v):
            v = lo[i]
        if not (v <= hi[i] or v != v):
            v = hi[i]
        qd[i] = v
        if not math.isfinite(v):
            finite = False
    return finite


@njit(int64(_RV, _RV, _RV, _RV, float64[::1], int64[::1], float64[::1]), cache=True)
def accept_rows(q, x, lo, hi, qd, ip, fp):
    """The command of Python's solver ``x`` (n,) [rad/s] on a step whose rows the kernel
    wrote (``D_COMPLETE``: ProxSuite's solve after PREPARED), clipped into the box ``[lo,
    hi]`` into ``qd`` (``Controller._accept``'s clip), then ``_accepted``: 1 accepted and the
    row limits committed, else 0 (not finite, or a test failed: ``Controller._accept``
    decides; nothing counted or committed)."""
    if not _clip_finite(x, lo, hi, qd):
        return 0
    return 1 if _accepted(q, qd, ip, fp) else 0


@njit(cache=True, inline="always")
def _load_rows(ip, rb):
    """``_RelaxedQP.load_rows``: the row limits' rows ``C``, ``l`` as they are now into the
    relaxed QP's rows and the lower bounds ``rb[0, n:]`` of its bounds ``rb``."""
    n, nin = ip[I_N], ip[I_NIN]
    if nin == 0:
        return
    C, Cr = f64_view2(ip[I_CBLK], nin, n), f64_view2(ip[I_RROWS], nin, n)
    lo = f64_view(ip[I_LBLK], nin)
    for r in range(nin):
        for c in range(n):
            Cr[r, c] = C[r, c]
        rb[0, n + r] = lo[r]


@njit(cache=True, inline="always")
def _proved_infeasible(ip, fp):
    """``Controller._proved_infeasible`` on the kernel's buffers: the held Farkas candidate
    tested on this step's hard QP (``kernels.farkas_infeasible``; counted)."""
    cert = i64_view(ip[I_CERT], 2)
    if cert[0] == 0:
        return False
    n, nb, nin = ip[I_N], ip[I_NB], ip[I_NIN]
    rows = f64_view2(ip[I_ROWS], 6 + nin, n)
    bounds = f64_view2(ip[I_BOUNDS], 2, nb)
    if not farkas_infeasible(rows[:6], bounds[1, n:n + 6], rows[6:], bounds[0, n + 6:],
                             bounds[0, :n], bounds[1, :n], f64_view(ip[I_CY], 6),
                             f64_view(ip[I_CMU], nin), fp[F_PTOL]):
        return False
    cert[1] += 1
    return True


@njit(cache=True, inline="always")
def _relaxed(q, out, ip, fp):
    """``Controller._relax``'s first solve, on a step whose hard QP DAQP did not solve: its
    one relaxation level (the hands' rows into the penalty; ``controller._RelaxedQP``) loaded
    as ``_RelaxedQP.load`` loads it (``penalised_cost``, the box, the rows) into the relaxed
    QP's own buffers, solved in its bound DAQP workspace with the update of
    its in-place solve (``DAQPSolver.bind``: a new Hessian, the bounds, rows and linear term),
    the command clipped into the box and judged by ``_accepted``. The same numbers and calls
    as Python's, so the same bits; RELAXED (accepted, the rows committed), RELAX_CHECK (solved,
    ``Controller._accept`` judges it) or RELAX_NOT_SOLVED (RELAX_UPDATE_FAILED: DAQP refused
    the update). Absurd targets are shortened first, as ``Controller._shorten`` does."""
    n, nb, nin = ip[I_N], ip[I_NB], ip[I_NIN]
    bounds = f64_view2(ip[I_BOUNDS], 2, nb)
    shorten_hands(bounds[1, n:n + 6], fp[F_MAXSPEED])  # (Controller._shorten: absurd targets)
    rows = f64_view2(ip[I_ROWS], 6 + nin, n)
    penalised_cost(f64_view2(ip[I_HH], n, n), f64_view(ip[I_GG], n), rows[:6],
                   bounds[1, n:n + 6], i64_view2(ip[I_RBLK], ip[I_NBLK], 2), fp[F_W],
                   fp[F_SCALE], f64_view2(ip[I_RH], n, n), f64_view(ip[I_RG], n))
    rb = f64_view2(ip[I_RBOUNDS], 2, n + nin)
    for i in range(n):
        rb[0, i] = bounds[0, i]
        rb[1, i] = bounds[1, i]
    _load_rows(ip, rb)
    stats = i64_view(ip[I_RSTAT], 2)  # [attempt, iterations of the relaxed solves]
    stats[0] = stats[1] = 0
    if call_i_ipp(ip[I_UPDATE], int32(ip[I_RMASK]), ip[I_RWORK], ip[I_RQP]) < 0:
        return RELAX_UPDATE_FAILED  # (Python's in-place solve: not converged, 0 iterations)
    call_v_pp(ip[I_SOLVE], ip[I_RRES], ip[I_RWORK])
    rflags = i32_view(ip[I_RFLAGS], 2)
    stats[1] = rflags[1]
    if rflags[0] <= 0:
        return RELAX_NOT_SOLVED
    x = f64_view(ip[I_RXX], n)
    if ip[I_CERT] != 0:  # the next steps' Farkas candidate (Controller._certify)
        relaxed_certificate(rows[:6], bounds[1, n:n + 6], x, f64_view(ip[I_RLAM], nin),
                            fp[F_W] * fp[F_SCALE], f64_view(ip[I_CY], 6),
                            f64_view(ip[I_CMU], nin))
        i64_view(ip[I_CERT], 2)[0] = 1
    for attempt in range(ip[I_MAXV] + 1):  # Controller._relax's attempts
        stats[0] = attempt
        if not _clip_finite(x, bounds[0, :n], bounds[1, :n], out):
            return RELAX_CHECK
        if nin == 0:
            return RELAXED
        failed = _judged(q, out, ip, fp)
        if failed == 0:
            return RELAXED
        if failed < 0 or attempt == ip[I_MAXV]:
            return RELAX_CHECK
        # refused by the collision verify alone: its corrective rows (CollisionLimit.verify,
        # counted as it counts), then _relax's re-solve on the rows (_RelaxedQP.load_rows;
        # its in-place update of the bounds, the rows and the linear term)
        cip, cfp = i64_view(ip[I_CIP], CI_SIZE), f64_view(ip[I_CFP], CF_SIZE)
        if cfp[CF_ACCEL] != 0.0:  # (braking rows are Python's: not reached)
            return RELAX_CHECK
        cstate = i64_view(cip[CI_STATE], S_SIZE)
        cstate[S_CHECKS] += 1
        cstate[S_REJECTS] += 1
        corrective_rows(out, failed, 1, out, out, cip, cfp)  # (no acceleration limits)
        _load_rows(ip, rb)
        stats[0] = attempt + 1
        if call_i_ipp(ip[I_UPDATE], int32(UPDATE_D | UPDATE_M | UPDATE_V), ip[I_RWORK],
                      ip[I_RQP]) < 0:
            return RELAX_NOT_SOLVED  # (Python's in-place solve: not converged, 0 iterations)
        call_v_pp(ip[I_SOLVE], ip[I_RRES], ip[I_RWORK])
        stats[1] += rflags[1]
        if rflags[0] <= 0:
            return RELAX_NOT_SOLVED
    return RELAX_CHECK


@njit(int64(float64, _RV, _RM, _RM, float64[:], int64[::1]), cache=True)
def fused_step(t, q, p_des, v_des, out, ip):
    """One step (module docstring) for time ``t`` [s], posture ``q`` (n,) [rad], targets
    ``p_des`` [m], ``v_des`` [m/s] (2, 3); the command into ``out`` (n,) [rad/s]; the scalars
    ``fp`` at ``ip[I_FP]`` (one array argument less: each costs the call ~0.1 us). Returns the
    iteration count (solved), or REDO, NOT_SOLVED, UPDATE_FAILED or PREPARED.

    A ``q``, ``out`` or target of another shape returns REDO before anything is read or
    written (the controller's express path hands such a call to the checked one, which
    names the problem): numba's signature checks only the dtype and the dimensions."""
    n, nb = ip[I_N], ip[I_NB]
    if (q.shape[0] != n or out.shape[0] != n or p_des.shape[0] != 2 or p_des.shape[1] != 3
            or v_des.shape[0] != 2 or v_des.shape[1] != 3):
        return REDO
    fp = f64_view(ip[I_FP], F_SIZE)
    acc = 0.0
    for i in range(2):
        for j in range(3):
            acc += p_des[i, j] * p_des[i, j] + v_des[i, j] * v_des[i, j]
    if not acc < FAR_TARGETS2:  # NaN, inf or far: nothing written
        return REDO
    qq = 0.0
    for i in range(n):
        qq += q[i] * q[i]
    if not math.isfinite(qq):  # NaN or inf in q: nothing written (the interpreted step's error)
        return REDO
    gx = f64_view(ip[I_GX], 4 + n)  # [phi | q] of the moving-limit box
    s = sigmoid_phi(t, fp[F_TAU], fp[F_TWO_RHO], fp[F_DT], fp[F_SAFE] != 0.0, gx)
    if s >= fp[F_NEXT]:  # past the stretch's end: GestureLimit._segment, in Python
        return REDO
    # the hands' rows: A = J(q), b = pd_dot + K (p_d - f) (twice: DAQP's lower and upper)
    y = f64_view(ip[I_Y], 18)
    for j in range(3):
        y[j], y[3 + j] = p_des[0, j], p_des[1, j]
        y[6 + j], y[9 + j] = v_des[0, j], v_des[1, j]
    rows = f64_view2(ip[I_ROWS], 6, n)
    hand_kinematics(f64_view2(ip[I_JT], n, 6), f64_view(ip[I_TL], 3), f64_view(ip[I_TR], 3),
                    f64_view2(ip[I_SUPPORT], 2, n), y[12:], rows)
    bounds = f64_view2(ip[I_BOUNDS], 2, nb)
    hand_rhs(y, fp[F_GAIN], bounds[1, n:n + 6])
    for i in range(6):
        bounds[0, n + i] = bounds[1, n + i]
    if ip[I_ACC] == 0:  # the box: nu (L(t) - q) projected onto the velocity limits
        for i in range(n):
            gx[4 + i] = q[i]
        raw = f64_view2(ip[I_RAW], 2, n)
        moving_box_into(f64_view2(ip[I_G], 2 * n, 4 + n), gx, raw.reshape(2 * n))
        vbox = f64_view2(ip[I_VBOX], 2, n)
        for r in range(2):
            for i in range(n):
                bounds[r, i] = min(max(raw[r, i], vbox[0, i]), vbox[1, i])
    else:  # the acceleration limit's viable box, around L(t) = P_segment @ phi
        L = f64_view(ip[I_L], 2 * n)
        affine_into(f64_view2(ip[I_GL], 2 * n, 4), gx[:4], L)
        viable_box_into(q, f64_view(ip[I_QDPREV], n), L[:n], L[n:], f64_view(ip[I_QMIN], n),
                        f64_view(ip[I_QMAX], n), f64_view(ip[I_QDMAX], n),
                        f64_view(ip[I_AMAX], n), fp[F_ADT], fp[F_NU], bounds[0, :n],
                        bounds[1, :n], f64_view(ip[I_HLO], n), f64_view(ip[I_HHI], n),
                        f64_view(ip[I_SLO], n), f64_view(ip[I_SHI], n), b_view(ip[I_CONC], n))
    if ip[I_RMP] != 0:  # RMP's cost: c = lambda (q - q0)
        rmp_linear(q, f64_view(ip[I_Q0], n), fp[F_LAM], f64_view(ip[I_C], n))
    if ip[I_MKE] != 0:  # MKE's cost: M from CRBA's upper triangle (data.M, column-major)
        H = f64_view2(ip[I_H], n, n)
        symmetric_from_upper(f64_view2(ip[I_INERTIA], n, n).T, H)
        if ip[I_TW] != 0:  # the torso weight: M + w_t P_t (schemes)
            tw = f64_view(ip[I_TW], n)
            for i in range(n):
                H[i, i] += tw[i]
    nin = ip[I_NIN]
    if nin != 0 and not _row_limits(q, ip):  # rows left to Python (coal's pairs, rows held)
        return PREPARED
    if ip[I_DAQP] == 0:
        return PREPARED
    flags = i32_view(ip[I_FLAGS], 2)  # DAQPResult's exitflag, iter
    if ip[I_CERT] != 0 and _proved_infeasible(ip, fp):  # no hard solve (Controller._solve_with)
        flags[0], flags[1] = -1, 0  # (as DAQP reports an infeasible QP; no iteration)
        return _relaxed(q, out, ip, fp)
    if call_i_ipp(ip[I_UPDATE], int32(ip[I_MASK]), ip[I_WORK], ip[I_QP]) < 0:
        return UPDATE_FAILED  # inconsistent bounds (lo > hi)
    call_v_pp(ip[I_SOLVE], ip[I_RES], ip[I_WORK])
    if flags[0] <= 0:
        return NOT_SOLVED if ip[I_RX] == 0 else _relaxed(q, out, ip, fp)
    if ip[I_CERT] != 0:
        i64_view(ip[I_CERT], 2)[0] = 0  # (feasible again: no candidate until a relaxation)
    x = f64_view(ip[I_X], n)
    for i in range(n):
        out[i] = min(max(x[i], bounds[0, i]), bounds[1, i])
    if nin != 0 and not _accepted(q, out, ip, fp):
        return CHECK
    return flags[1]


def _address(a: np.ndarray, shape: tuple[int, ...], dtype: type = np.float64,
             order: str = "C") -> int:
    """The data address of ``a`` after checking it is the array the kernel reads there: of
    ``shape`` and ``dtype``, contiguous in ``order`` ("C", or "F" for Pinocchio's matrices)."""
    contiguous = a.flags.c_contiguous if order == "C" else a.flags.f_contiguous
    if a.shape != shape or a.dtype != dtype or not contiguous:
        raise ValueError(f"fused step: buffer {a.shape} {a.dtype} is not an {order}-contiguous "
                         f"{np.dtype(dtype)} array of shape {shape}")
    return a.ctypes.data


class FusedStep:
    """The fused step of controller ``ctrl`` (``Controller._fuse`` checks it applies): ``call(t, q,
    p_des, v_des, out) -> code`` runs Pinocchio's two calls and :func:`fused_step`.

    ``workspace``: the DAQP workspace the solver bound to the controller's buffers, or None
    (ProxSuite, or work left for Python before the solve: the kernel stops at PREPARED).
    ``H_new``, ``g_new``: whether the kernel's cost changes H, g each step (the solver's
    update flags); with soft tasks the kernel writes no cost. Holds every array whose address
    it passes.
    """

    def __init__(self, ctrl, workspace=None, row_tol: float | None = None) -> None:
        robot, n = ctrl.robot, ctrl.n
        gesture, position = ctrl.gesture, ctrl.position
        m, d = robot.model, robot.data
        Jt = d.J.T
        tl = d.oMf[robot.left_frame_id].translation
        tr = d.oMf[robot.right_frame_id].translation
        self._gesture = gesture
        acc = ctrl.acceleration
        first = ctrl._first_lo_hi  # the velocity box (none with the acceleration limit)
        self._vbox = (np.stack([first[0][0], first[1][0]]) if acc is None
                      else np.zeros((2, n)))
        self._support = robot.hand_support()
        nb = ctrl._bounds.shape[1]
        self._keep = [ctrl._rows, ctrl._bounds, ctrl._raw, position._y, gesture._G, gesture._x,
                      Jt, tl, tr, self._vbox, self._support, workspace]
        ip = np.zeros(I_SIZE, np.int64)
        ip[I_N], ip[I_NB] = n, nb
        ip[I_Y] = _address(position._y, (18,))
        ip[I_ROWS] = _address(ctrl._rows, ctrl._rows.shape)
        ip[I_BOUNDS] = _address(ctrl._bounds, (2, nb))
        ip[I_JT] = _address(Jt, (n, 6))
        ip[I_TL], ip[I_TR] = _address(tl, (3,)), _address(tr, (3,))
        ip[I_SUPPORT] = _address(self._support, (2, n))
        ip[I_G] = _address(gesture._G, (2 * n, 4 + n))
        ip[I_GX] = _address(gesture._x, (4 + n,))
        ip[I_VBOX] = _address(self._vbox, (2, n))
        ip[I_RAW] = _address(ctrl._raw, (2, n))
        if acc is not None:  # its box replaces the velocity and moving-limit boxes
            b = acc._box
            ip[I_ACC], ip[I_GL], ip[I_L] = 1, _address(gesture._Gl, (2 * n, 4)), _address(
                acc._L, (2, n))
            for i, a in ((I_QDPREV, acc._qd_prev), (I_QMIN, acc.q_min), (I_QMAX, acc.q_max),
                         (I_QDMAX, acc.qd_max), (I_AMAX, acc.a_max), (I_HLO, b.hard_lo),
                         (I_HHI, b.hard_hi), (I_SLO, b.soft_lo), (I_SHI, b.soft_hi)):
                ip[i] = _address(a, (n,))
            conc = b.band_conceded
            ip[I_CONC] = _address(conc, (n,), np.bool_)
            self._keep += [gesture._Gl, acc._L, acc._qd_prev, acc.q_min, acc.q_max, acc.qd_max,
                           acc.a_max, b.hard_lo, b.hard_hi, b.soft_lo, b.soft_hi, conc]
        self.result = self.x = None
        if workspace is not None:
            update, solve, work, qp, res = workspace.addresses()
            ip[I_DAQP], ip[I_UPDATE], ip[I_SOLVE] = 1, update, solve
            ip[I_WORK], ip[I_QP], ip[I_RES] = work, qp, res
            ip[I_FLAGS] = res + workspace.result_offset("exitflag")
            ip[I_MASK] = UPDATE_D | UPDATE_M  # the bounds and the rows, as DAQPSolver.bind
            ip[I_X] = _address(workspace.x, (n,))
            self.x, self.result = workspace.x, workspace.result
        fp = np.zeros(F_SIZE)
        fp[F_TAU], fp[F_TWO_RHO], fp[F_DT] = gesture.tau, 2.0 * gesture.rho, gesture.dt
        fp[F_SAFE], fp[F_GAIN] = float(gesture._safe), position.gain
        if acc is not None:
            fp[F_ADT], fp[F_NU] = acc.dt, acc.nu
        # the scheme's cost: MVN's never changes; RMP's c is written by the kernel; MKE's M
        # is Pinocchio's CRBA, called before the kernel (it leaves data.J to the next call)
        # (with soft tasks the controller writes the cost, M + their rows, in Python)
        scheme = "" if ctrl._soft else ctrl._scheme.name
        self.H_new, self.g_new = scheme == "mke", scheme == "rmp"
        if scheme == "rmp":
            q0 = ctrl._scheme.q0
            ip[I_RMP], ip[I_C], ip[I_Q0] = 1, _address(ctrl.g, (n,)), _address(q0, (n,))
            fp[F_LAM] = ctrl._scheme.lam
            self._keep += [ctrl.g, q0]
        if workspace is not None:
            ip[I_MASK] |= (UPDATE_V if self.g_new else 0) | (UPDATE_RINV if self.H_new else 0)
        self.done = np.zeros(D_SIZE, np.int64)
        if row_tol is not None:  # the collision and obstacle limits' rows (Controller._fuse)
            C, lo = ctrl.C, ctrl.l
            ip[I_NIN] = C.shape[0]
            ip[I_CBLK], ip[I_LBLK] = _address(C, C.shape), _address(lo, lo.shape)
            ip[I_DONE] = _address(self.done, (D_SIZE,), np.int64)
            fp[F_ROW_TOL] = row_tol
            self._keep += [C, lo]
            for lim, i_ip, i_fp in ((ctrl.collision, I_CIP, I_CFP),
                                    (ctrl.obstacle_limit, I_OIP, I_OFP)):
                if lim is not None:
                    ip[i_ip], ip[i_fp] = lim._ip.ctypes.data, lim._fp.ctypes.data
                    self._keep += [lim._ip, lim._fp]
        ip[I_FP] = _address(fp, (F_SIZE,))
        self.ip, self.fp = ip, fp
        self.accept = accept_rows  # (row limits only: accept(q, x, lo, hi, qd, ip, fp))
        self.sync()
        cjj, ufp, kernel = pin.computeJointJacobians, pin.updateFramePlacements, fused_step

        # the obstacles at their poses of time t, before the kernel bounds the pairs
        move = ctrl.obstacle_limit.move if ip[I_OIP] != 0 else None

        def call(t: float, q: np.ndarray, p_des: np.ndarray, v_des: np.ndarray,
                 out: np.ndarray) -> int:
            cjj(m, d, q)
            ufp(m, d)
            return kernel(t, q, p_des, v_des, out, ip)

        if move is not None:
            plain = call

            def call(t: float, q: np.ndarray, p_des: np.ndarray, v_des: np.ndarray,
                     out: np.ndarray) -> int:
                move(t)
                return plain(t, q, p_des, v_des, out)

        if scheme == "mke":
            crba, M = pin.crba, d.M  # d.M: a view, refreshed in place by crba
            ip[I_MKE], ip[I_INERTIA] = 1, _address(M, (n, n), order="F")
            ip[I_H] = _address(ctrl.H, (n, n))
            self._keep += [M, ctrl.H]
            extra = ctrl._scheme.extra
            if extra.any():  # the torso weight's diagonal, added to M(q)
                ip[I_TW] = _address(extra, (n,))
                self._keep.append(extra)

            def call_mke(t: float, q: np.ndarray, p_des: np.ndarray, v_des: np.ndarray,
                         out: np.ndarray) -> int:
                crba(m, d, q)  # M(q) into data.M: before the joint Jacobians the kernel reads
                return call(t, q, p_des, v_des, out)

            self.call = call_mke
        else:
            self.call = call

    def sync(self) -> None:
        """Read the moving limits' stretch end after the interpreted step re-cut it."""
        self.fp[F_NEXT] = self._gesture._next

    def iterations(self) -> int:
        """The last DAQP solve's iteration count (after NOT_SOLVED)."""
        return int(self.result.iter) if self.result is not None else 0

    def bind_relaxed(self, qp, workspace, max_speed: float, max_verify: int) -> None:
        """Let the kernel make ``Controller._relax``'s first solve (``_relaxed``) on the
        relaxed QP ``qp`` (the controller's one relaxation level, a ``_RelaxedQP`` with no
        kept rows) in its bound DAQP ``workspace``; ``max_speed`` [m/s] the hands' speed their
        ``b`` is shortened to (``HandPositionTask.max_speed``); ``max_verify``: the re-solves
        after a refused command (``controller.MAX_VERIFY``), which the kernel makes while the
        collision verify alone refuses (``_relaxed``). Only for a kernel that solves with
        DAQP."""
        ip, fp, n = self.ip, self.fp, int(self.ip[I_N])
        nin = int(ip[I_NIN])
        if ip[I_DAQP] == 0 or qp.rows.shape != (nin, n) or qp.bounds.shape != (2, n + nin):
            raise ValueError("fused step: the relaxed QP must keep no task's rows, and the "
                             "kernel must solve with DAQP")
        ctrl_H, ctrl_g = qp.ctrl.H, qp.ctrl.g
        _update, _solve, work, qpp, res = workspace.addresses()
        ip[I_RWORK], ip[I_RQP], ip[I_RRES] = work, qpp, res
        ip[I_RFLAGS] = res + workspace.result_offset("exitflag")
        ip[I_RXX] = _address(workspace.x, (n,))
        ip[I_RH], ip[I_RG] = _address(qp.H, (n, n)), _address(qp.g, (n,))
        ip[I_RBOUNDS] = _address(qp.bounds, (2, n + nin))
        ip[I_RROWS] = _address(qp.rows, (nin, n)) if nin else 0
        ip[I_RBLK] = _address(qp.blocks, qp.blocks.shape, np.int64)
        ip[I_NBLK] = qp.blocks.shape[0]
        ip[I_HH], ip[I_GG] = _address(ctrl_H, (n, n)), _address(ctrl_g, (n,))
        # DAQPSolver.bind's in-place update on a first attempt: a new Hessian, the bounds,
        # the rows (when there are any) and the linear term
        ip[I_RMASK] = UPDATE_D | (UPDATE_M if nin else 0) | UPDATE_RINV | UPDATE_V
        fp[F_W], fp[F_SCALE] = qp.w, qp.scale
        fp[F_MAXSPEED] = max_speed
        self._keep += [qp, workspace, ctrl_H, ctrl_g]
        ctrl = qp.ctrl
        if ctrl._cert_tol is not None:  # the Farkas candidate (Controller._certify)
            ip[I_CERT] = _address(ctrl._cert, (2,), np.int64)
            ip[I_CY] = _address(ctrl._cert_y, (6,))
            ip[I_CMU] = _address(ctrl._cert_mu, (nin,)) if nin else ip[I_CY]
            ip[I_RLAM] = _address(workspace.lam, (n + nin,)) + 8 * n
            fp[F_PTOL] = ctrl._cert_tol
            self._keep += [ctrl._cert, ctrl._cert_y, ctrl._cert_mu, workspace.lam]
        self.relaxed_result = workspace.result
        self.relaxed_x = workspace.x
        # the relaxation's [attempt, iterations]: Controller._relax goes on from that attempt
        self.relax_stats = np.zeros(2, np.int64)
        ip[I_RSTAT] = _address(self.relax_stats, (2,), np.int64)
        ip[I_MAXV] = int(max_verify)
        ip[I_RX] = 1


@njit(int64(int64[::1]), cache=True)
def daqp_core(ip):
    """DAQP's two C calls of a step and nothing else, for the bench's core floor
    (``mgddf bench``): ``daqp_update_ldp(mask, work, qp)`` then ``daqp_solve(res, work)`` with
    ``ip = [update, mask, work, qp, solve, res, flags]`` (addresses:
    :meth:`.DAQPWorkspace.addresses`); returns DAQP's exit flag (< -100: the update failed)."""
    if call_i_ipp(ip[0], int32(ip[1]), ip[2], ip[3]) < 0:
        return -101
    call_v_pp(ip[4], ip[5], ip[2])
    return i32_view(ip[6], 2)[0]


__all__ = ["FusedStep", "fused_step", "accept_rows", "daqp_core", "REDO", "NOT_SOLVED", "PREPARED",
           "UPDATE_FAILED", "RELAXED", "RELAX_CHECK", "RELAX_NOT_SOLVED", "RELAX_UPDATE_FAILED"]

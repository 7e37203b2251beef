"""The collision limit's per-step arithmetic in compiled calls: the broad phase, the
primitive pairs' exact distances and the rows' gradients (:mod:`mgddf_pin.step.limits.collision`
keeps the rows' logic, the slots and coal's calls for the other shapes).

Each kernel reads the limit's buffers through a table of addresses (``ip``, int64, built and
kept alive by :class:`~mgddf_pin.step.limits.collision.CollisionLimit`; the same pattern as
:mod:`mgddf_pin.step.compiled.fused`) and Pinocchio's joint placements ``data.oMi`` and joint
Jacobians ``data.J`` in place (their addresses: a ``pin.Data`` never reallocates them).

* :func:`due_pairs` -- the broad phase of one step at posture ``q`` [rad]: the pairs'
  slack (a lower bound of ``d - d_i`` [m]) lowered by how far each geometry can have moved
  since the last step (``m_g = R_g |q - q_prev|``, ``R_g`` its reach (G, n),
  :meth:`.CollisionModel.reach`, a bound for every posture; where that would bring the
  slack under the threshold, the smaller of it and the geometry's own motion between its
  two poses, :func:`~mgddf_pin.maths.distances.rigid_motion_bound`, when the last step had
  more due pairs than damper rows: on the Baxter crossing a third fewer pairs are computed
  while the hands press),
  then, for a pair whose slack is below its threshold (0, or with acceleration limits the
  braking reach ``extra``), raised to the bounding spheres' bound ``|c_a - c_b| - r_a - r_b -
  d_i`` (:func:`~mgddf_pin.maths.distances.sphere_lower_bounds`, the spheres about the
  geometries' origins of ``CollisionModel.radius``); a pair still below it is *due*:
  its distance and witness points are computed, in closed form for the primitive pairs
  (:func:`~mgddf_pin.maths.distances.shape_distance`), else marked NaN for coal.
* :func:`classify` -- after coal: each due pair's slack, lower bound, slip, and whether it is
  *inside* (needs a row), the inside pairs sorted by distance (stable) and their gradients.
* :func:`verify_check` -- :meth:`.CollisionLimit.verify`'s candidates at ``q + dt qd``, the
  joints' placements there (compiled), their closed-form distances there and
  :func:`verify_scan`'s verdict on them (which fail).
* :func:`corrective_rows` -- :meth:`.CollisionLimit.verify`'s rows for a refused command: each
  failing candidate's secant row, its gradient ``g = n^T (J_b(p_b) - J_a(p_a))`` (n,) [m/rad]
  from ``data.J`` at ``q + dt qd``.

*Claim (conservative broad phase):* a pair that is not due has ``d - d_i >= slack >= thr``
(``thr = 0``: it needs no damper row; with acceleration limits ``thr = extra``: it is out of
braking reach too), so skipping it changes no row. *Proof:* by induction over the steps, the
slack is a lower bound of ``d - d_i`` at the current posture: after an exact distance it is
``d - d_i`` (or lower); from ``q_prev`` to ``q`` every point of geometry ``g`` moves at most
``m_g`` (the reach bound, or the rigid motion bound of its poses at ``q_prev`` and ``q``:
each holds, so the smaller does), so a pair's distance falls by at most ``m_a + m_b`` and
the lowered slack still bounds it; the spheres' bound is a lower bound of ``d`` at ``q`` (triangle
inequality) and the larger of two lower bounds is one. ``tests/test_collision_speed.py`` tries
to break it (random postures and jumps; every skipped pair's coal distance checked).
"""

from __future__ import annotations

import math

from numba import float64, int64, njit, types, void

from ...maths.distances import GUESS_WIDTH, OTHER, _shape_distance_inline, rigid_motion_bound
from ...maths.joint_placements import JOINT_WIDTH, joint_jacobians, joint_placements
from .ffi import f64_view, f64_view2, i64_view, i64_view2

# the address table ip (int64): sizes, then addresses
(I_N, I_G, I_P, I_NJ, I_NV, I_QPREV, I_GEOM, I_WORLD, I_STAMP, I_JOINT, I_VJOINT, I_REACH,
 I_MOVE, I_PAIRS, I_SLACK, I_LOWER, I_DUE, I_W, I_EXTRA, I_PRED, I_SLIP, I_INSIDE, I_GRAD,
 I_SUPPORT, I_IDXV, I_J, I_VJ, I_VWORLD, I_VSTAMP, I_VDUE, I_VW, I_STEP, I_VERTS, I_NVERT,
 I_GUESS, I_C, I_L, I_ROWS, I_MAIN, I_STATE, I_SLOT, I_SLOTTED, I_FREE, I_STARTED, I_PREDK,
 I_PREDD, I_PREDR, I_VMASK, I_KEEP, I_COAL, I_QPLUS, I_NPTR, I_NNPTR, I_NIDX, I_NNIDX,
 I_QDPREV, I_TREE, I_NTREE, I_VFK, I_VIDX, I_VLOWEST, I_VMQ, I_VMQD, I_WLOC, I_UB, I_TOP,
 I_SKIP, I_TSTAMP, I_PREVW, I_TMOVE, I_VFREE, I_VUSED, I_VTAKEN, I_SIZE) = range(74)
# the state ip[I_STATE] (int64): pairs with a damper row, free rows, predictions, keep stamp,
# coal's pairs, the inside pairs (-1: not classified yet), whether pairs went without a row;
# the fused step's gate (1: Python writes the rows: the acceleration limits' braking rows,
# rows not bound yet; verify's corrective rows are cleared by due_pairs) and its accepted checks
# and the run's records (CollisionLimit's properties): steps with a row, most pairs inside at
# once, steps that left pairs without a row; the last step's due and inside pairs; whether
# verify_check's last verdict is kept for its (q, qd), that verdict and its candidates' number;
# the pairs the broad phase left uncomputed because they cannot get a row (due_pairs), and
# whether one of them may be inside d_i
(S_SLOTTED, S_FREE, S_PRED, S_STAMP, S_COAL, S_INSIDE, S_DROPPED, S_GATE, S_CHECKS, S_ACTIVE,
 S_MAX_ACTIVE, S_DROPPED_STEPS, S_DUE, S_M_IN, S_VMEMO, S_VVERDICT, S_VCOUNT, S_SKIPPED,
 S_SKIPIN, S_NVFREE, S_NVUSED, S_NVTAKEN, S_REJECTS, S_SIZE) = range(24)
# (S_NVFREE, S_NVUSED, S_NVTAKEN: the numbers in verify's stacks at ip[I_VFREE] (its reserved
# rows still free), ip[I_VUSED] (the rows its corrective rows took this step, in that order)
# and ip[I_VTAKEN] (the damper rows among them); _clear_corrective empties the last two;
# S_REJECTS: the commands the fused step's kernel refused and corrected itself, as verify does)
# a pair whose lower bound is this far [m] above the main-th smallest upper bound is not
# computed (due_pairs: the upper bounds' rounding, ~1e-16 m, is far below it)
ROW_RANK_MARGIN = 1e-9
ROW_MARGIN = 1e-6  # [m] the rows aim this far above d_s (room for the distance's curvature)
# the scalars fp (float64), the run's smallest inside distance [m] and smallest distance of an
# accepted candidate [m] (records), verify's tolerance [m]
(F_DI, F_DS, F_FRESH, F_ACCEL, F_DT, F_DECAY, F_XI, F_AIM, F_MIN_D, F_VMIN, F_VTOL,
 F_SIZE) = range(12)
# verify_check: the candidates need the joints' placements at q + dt qd, which the compiled
# kinematics does not compute for this model (a joint it does not know): Pinocchio's
NEEDS_KINEMATICS = -(1 << 40)
INACTIVE = -1e30  # lower bound of a row that constrains nothing
# a geometry's row of the table at ip[I_GEOM] (G, GEOM_WIDTH)
# (G_V0, G_V1: a hull's rows in the packed vertex table at ip[I_VERTS], (V, 3) [m, its frame])
# (G_P0, G_I0, G_I1: its edge graph's offsets (V + 1 of them from G_P0 in ip[I_NPTR]) into
# its neighbours (G_I0:G_I1 of ip[I_NIDX]))
G_KIND, G_JOINT, G_S, G_RADIUS, G_R, G_T, G_V0, G_V1, G_P0, G_I0, G_I1 = (0, 1, 2, 5, 6, 15, 18,
                                                                       19, 20, 21, 22)
GEOM_WIDTH = 23
# a due pair's row at ip[I_W] (P, W_WIDTH): distance (NaN: coal's), p_a, p_b, coal's normal
W_D, W_PA, W_PB, W_N, W_WIDTH = 0, 1, 4, 7, 10
FAILED = -math.inf  # W_D of a pair whose coal EPA failed (no figure, no row)

_RV = types.Array(float64, 1, "A", readonly=True)


@njit(cache=True, inline="always")
def _pose(ip, joint_table, world_addr, stamp_addr, g):
    """Geometry ``g``'s world pose (row of the world table: R row-major (9), t (3)), from its
    parent joint's ``oMi`` (column-major rotation at the table's address, translation 72 bytes
    after) and its placement; computed once per stamp."""
    G = ip[I_G]
    stamp = i64_view(stamp_addr, G + 1)
    world = f64_view2(world_addr, G, 12)
    if stamp[g] == stamp[G]:
        return world[g]
    geom = f64_view2(ip[I_GEOM], G, GEOM_WIDTH)[g]
    j = int(geom[G_JOINT])
    Rj = f64_view(i64_view(joint_table, ip[I_NJ])[j], 12)  # [R col-major | t]
    w = world[g]
    for r in range(3):
        for c in range(3):
            w[3 * r + c] = (Rj[r] * geom[G_R + c] + Rj[3 + r] * geom[G_R + 3 + c]
                            + Rj[6 + r] * geom[G_R + 6 + c])
        w[9 + r] = (Rj[r] * geom[G_T] + Rj[3 + r] * geom[G_T + 1] + Rj[6 + r] * geom[G_T + 2]
                    + Rj[9 + r])
    stamp[g] = stamp[G]
    return w


@njit(cache=True, inline="always")
def _tight_move(ip, move, g):
    """Geometry ``g``'s motion [m] since the last :func:`due_pairs`: its reach bound
    ``move[g]``, lowered to :func:`~mgddf_pin.maths.distances.rigid_motion_bound` of its two
    poses when the last one is still in the world table (computed at the last step: its
    stamp is the last one); once per step (kept at ``ip[I_TMOVE]``), its pose at this step
    computed either way. Both bounds hold, so their smaller one does."""
    G = ip[I_G]
    stamp = i64_view(ip[I_STAMP], G + 1)
    tstamp = i64_view(ip[I_TSTAMP], G)
    tight = f64_view(ip[I_TMOVE], G)
    if tstamp[g] == stamp[G]:
        return tight[g]
    tstamp[g] = stamp[G]
    tight[g] = move[g]
    if stamp[g] == stamp[G] - 1:  # its pose at q_prev, kept before it is overwritten
        old = f64_view2(ip[I_PREVW], G, 12)[g]
        w = f64_view2(ip[I_WORLD], G, 12)[g]
        for i in range(12):
            old[i] = w[i]
        w = _pose(ip, ip[I_JOINT], ip[I_WORLD], ip[I_STAMP], g)
        m = rigid_motion_bound(old, w, f64_view2(ip[I_GEOM], G, GEOM_WIDTH)[g, G_RADIUS])
        if m < tight[g]:
            tight[g] = m
    else:
        _pose(ip, ip[I_JOINT], ip[I_WORLD], ip[I_STAMP], g)
    return tight[g]


@njit(void(int64[::1], int64, int64, int64, int64, int64, int64, float64[::1]), cache=True)
def _narrow(ip, joint_table, world_addr, stamp_addr, k, a, b, out):
    """The distance of pair ``k`` (geometries ``a``, ``b``; closed form, or GJK warm-started
    from the pair's last direction) and witness points into ``out`` (a W row); NaN in
    ``out[W_D]`` when it is coal's."""
    G = ip[I_G]
    geom = f64_view2(ip[I_GEOM], G, GEOM_WIDTH)
    ka, kb = int(geom[a, G_KIND]), int(geom[b, G_KIND])
    if ka == OTHER or kb == OTHER:
        out[W_D] = math.nan
        return
    wa = _pose(ip, joint_table, world_addr, stamp_addr, a)
    wb = _pose(ip, joint_table, world_addr, stamp_addr, b)
    V = f64_view2(ip[I_VERTS], ip[I_NVERT], 3)
    Np, Ni = i64_view(ip[I_NPTR], ip[I_NNPTR]), i64_view(ip[I_NIDX], ip[I_NNIDX])
    va0, va1, vb0, vb1 = int(geom[a, G_V0]), int(geom[a, G_V1]), int(geom[b, G_V0]), int(
        geom[b, G_V1])
    pa0, pb0 = int(geom[a, G_P0]), int(geom[b, G_P0])
    na = va1 - va0 + 1 if pa0 >= 0 and va1 > va0 else 0  # (no edge graph: every vertex)
    nb = vb1 - vb0 + 1 if pb0 >= 0 and vb1 > vb0 else 0
    Ra, Rb = f64_view2(world_addr + 96 * a, 3, 3), f64_view2(world_addr + 96 * b, 3, 3)
    out[W_D] = _shape_distance_inline(  # (R: no reshape call)
        ka, geom[a, G_S:G_S + 3], Ra, wa[9:12], V[va0:va1], Np[max(pa0, 0):max(pa0, 0) + na],
        Ni[int(geom[a, G_I0]):int(geom[a, G_I1])], kb, geom[b, G_S:G_S + 3], Rb, wb[9:12],
        V[vb0:vb1], Np[max(pb0, 0):max(pb0, 0) + nb], Ni[int(geom[b, G_I0]):int(geom[b, G_I1])],
        out[W_PA:W_PA + 3], out[W_PB:W_PB + 3], f64_view2(ip[I_GUESS], ip[I_P], GUESS_WIDTH)[k])


@njit(cache=True, inline="always")
def _gradient(ip, J_addr, a, b, w, out):
    """``out = n^T (J_b(p_b) - J_a(p_a))`` (n,) for geometries ``a``, ``b`` and the W row
    ``w``: for each controlled joint ``i`` (column ``c = idx_v[i]`` of ``data.J``, whose
    column is the joint's twist ``[v; w]`` at the world origin) that moves body ``x``,
    ``n^T (v + w x p_x) = n . v + (p_x x n) . w``, with the sign of the body (``-`` for
    ``a``)."""
    n, G, nj, nv = ip[I_N], ip[I_G], ip[I_NJ], ip[I_NV]
    geom = f64_view2(ip[I_GEOM], G, GEOM_WIDTH)
    Jt = f64_view2(J_addr, nv, 6)  # data.J (6, nv), column-major
    support = f64_view2(ip[I_SUPPORT], nj, n)
    idx = i64_view(ip[I_IDXV], n)
    d = w[W_D]
    ax, ay, az = w[W_PA], w[W_PA + 1], w[W_PA + 2]
    bx, by, bz = w[W_PB], w[W_PB + 1], w[W_PB + 2]
    if d > 1e-6 or d < -1e-6:
        n0, n1, n2 = (bx - ax) / d, (by - ay) / d, (bz - az) / d
    else:
        n0, n1, n2 = w[W_N], w[W_N + 1], w[W_N + 2]
    ja, jb = int(geom[a, G_JOINT]), int(geom[b, G_JOINT])
    # p x n of each body
    ca0, ca1, ca2 = ay * n2 - az * n1, az * n0 - ax * n2, ax * n1 - ay * n0
    cb0, cb1, cb2 = by * n2 - bz * n1, bz * n0 - bx * n2, bx * n1 - by * n0
    for i in range(n):
        c = idx[i]
        v0, v1, v2, w0, w1, w2 = Jt[c, 0], Jt[c, 1], Jt[c, 2], Jt[c, 3], Jt[c, 4], Jt[c, 5]
        s = 0.0
        if jb != 0 and support[jb, i] != 0.0:
            s += n0 * v0 + n1 * v1 + n2 * v2 + cb0 * w0 + cb1 * w1 + cb2 * w2
        if ja != 0 and support[ja, i] != 0.0:
            s -= n0 * v0 + n1 * v1 + n2 * v2 + ca0 * w0 + ca1 * w1 + ca2 * w2
        out[i] = s


@njit(int64(int64, int64[::1], float64[::1]), cache=True)
def classify(count, ip, fp):
    """After coal filled the due pairs' NaN rows: each due pair's lower bound, slack and slip
    (module doc of the collision limit), the *inside* ones (a row wanted: ``d < d_i``, or
    with acceleration limits within braking reach) sorted by distance, stably, into
    ``ip[I_INSIDE]`` (indices into the due list) with their gradients at ``ip[I_GRAD]``
    (rows of (P, n)). Clears the last step's predictions. Returns the number inside."""
    n, G, P = ip[I_N], ip[I_G], ip[I_P]
    slack, lower = f64_view(ip[I_SLACK], P), f64_view(ip[I_LOWER], P)
    pred, slip = f64_view(ip[I_PRED], P), f64_view(ip[I_SLIP], P)
    extra = f64_view(ip[I_EXTRA], G)
    pairs = i64_view2(ip[I_PAIRS], P, 2)
    due = i64_view(ip[I_DUE], P)
    W = f64_view2(ip[I_W], P, W_WIDTH)
    inside = i64_view(ip[I_INSIDE], P)
    d_i, d_s, accel, dt, decay = fp[F_DI], fp[F_DS], fp[F_ACCEL] != 0.0, fp[F_DT], fp[F_DECAY]
    m = 0
    for j in range(count):
        k = due[j]
        d = W[j, W_D]
        if d <= -1.0:  # (coal reports -1.8e308 when its EPA fails: no row)
            slack[k] = -1.0
            continue
        lower[k] = d
        p = pred[k]
        if p == p:  # the last step's first-order prediction against d
            e = (p - d) / dt
            slip[k] = e if e > decay * slip[k] else decay * slip[k]
        reach = (extra[pairs[k, 0]] + extra[pairs[k, 1]]) if accel else 0.0
        if d < d_i or (accel and d - d_s < reach):
            inside[m] = j
            m += 1
            slack[k] = min(d - d_i, -1e-12) if d < d_i else d - d_i
        else:
            slack[k] = d - d_i
    for k in range(P):
        pred[k] = math.nan
    # insertion sort by distance (stable; a handful of pairs)
    for i in range(1, m):
        x = inside[i]
        dx = W[x, W_D]
        r = i - 1
        while r >= 0 and W[inside[r], W_D] > dx:
            inside[r + 1] = inside[r]
            r -= 1
        inside[r + 1] = x
    grad = f64_view2(ip[I_GRAD], P, n)
    for i in range(m):
        j = inside[i]
        _gradient(ip, ip[I_J], pairs[due[j], 0], pairs[due[j], 1], W[j], grad[i])
    return m


@njit(cache=True, inline="always")
def _verify_row(ip):
    """``CollisionLimit._corrective_row``: one of verify's reserved rows, else a free damper
    row (taken from the free stack), listed as used this step; -1 when none is left."""
    state = i64_view(ip[I_STATE], S_SIZE)
    rows = ip[I_ROWS]
    if state[S_NVFREE] != 0:
        state[S_NVFREE] -= 1
        r = i64_view(ip[I_VFREE], rows)[state[S_NVFREE]]
    elif state[S_FREE] != 0:
        state[S_FREE] -= 1
        r = i64_view(ip[I_FREE], ip[I_MAIN])[state[S_FREE]]
    else:
        return -1
    i64_view(ip[I_VUSED], rows)[state[S_NVUSED]] = r
    state[S_NVUSED] += 1
    i64_view(ip[I_VMASK], rows)[r] = 1
    return r


@njit(cache=True, inline="always")
def _row_taken(ip, r):
    """Whether verify's corrective rows took row ``r`` this step (used or taken over)."""
    state = i64_view(ip[I_STATE], S_SIZE)
    rows = ip[I_ROWS]
    used, taken = i64_view(ip[I_VUSED], rows), i64_view(ip[I_VTAKEN], rows)
    for i in range(state[S_NVUSED]):
        if used[i] == r:
            return True
    for i in range(state[S_NVTAKEN]):
        if taken[i] == r:
            return True
    return False


@njit(int64(_RV, int64, int64, _RV, _RV, int64[::1], float64[::1]), cache=True)
def corrective_rows(qd, failed, jacobians, qd_prev, delta, ip, fp):
    """:meth:`.CollisionLimit.verify`'s rows for a refused command ``qd`` (n,) [rad/s]: for
    each of the ``failed`` candidates (``verify_scan``'s rows, nearest first) the secant row
    of its distance at ``q + dt qd`` (module doc of the collision limit) into a row of the
    limit's ``C``, ``l``: a reserved row, a free damper row, else the pair's own damper row
    or the farthest pair's (their next step's write rewrites them); none left, the rest go
    without. ``jacobians`` 1: verify's ``data.J`` at ``q + dt qd`` is first computed from the
    compiled placements (``joint_jacobians``; 0: the caller put Pinocchio's there).
    ``qd_prev``, ``delta`` (n,) [rad/s]: with acceleration limits (``F_ACCEL``) the last
    command and the most a command changes in a step (each row then asks at most half of
    what the acceleration box can push the pair apart). Returns the rows written."""
    n, P, rows = ip[I_N], ip[I_P], ip[I_ROWS]
    state = i64_view(ip[I_STATE], S_SIZE)
    if jacobians != 0:
        nt = ip[I_NTREE]
        joint_jacobians(f64_view2(ip[I_VFK], nt, 12), f64_view2(ip[I_TREE], nt, JOINT_WIDTH),
                        f64_view(ip[I_VJ], 6 * ip[I_NV]))
    C, lo = f64_view2(ip[I_C], rows, n), f64_view(ip[I_L], rows)
    W = f64_view2(ip[I_VW], P, W_WIDTH)
    vdue, idx = i64_view(ip[I_VDUE], P), i64_view(ip[I_VIDX], P if P > 0 else 1)
    lower = f64_view(ip[I_LOWER], P)
    slot, slotted = i64_view(ip[I_SLOT], P), i64_view(ip[I_SLOTTED], P)
    pairs = i64_view2(ip[I_PAIRS], P, 2)
    g = f64_view2(ip[I_GRAD], P + 1, n)[P]
    d_s, accel = fp[F_DS], fp[F_ACCEL] != 0.0
    written = 0
    for i in range(failed):  # nearest first
        jw = idx[i]
        k = vdue[jw]
        d = W[jw, W_D]
        target = lower[k] if lower[k] < d_s else d_s  # (Python's min(d_s, lower[k]))
        r = _verify_row(ip)
        if r < 0:  # no row left: the pair's own damper row gives way, else the farthest's
            r = slot[k]
            if r < 0 or _row_taken(ip, r):
                r = -1
                best = -math.inf
                for m in range(state[S_SLOTTED]):  # (Python's max over (lower, row))
                    j = slotted[m]
                    row = slot[j]
                    if _row_taken(ip, row):
                        continue
                    lj = lower[j]
                    if r < 0 or lj > best or (lj == best and row > r):
                        best, r = lj, row
                if r < 0:
                    break
            i64_view(ip[I_VTAKEN], rows)[state[S_NVTAKEN]] = r
            state[S_NVTAKEN] += 1
            i64_view(ip[I_VMASK], rows)[r] = 1  # (its pair's prediction is not read here)
        _gradient(ip, ip[I_VJ], pairs[k, 0], pairs[k, 1], W[jw], g)
        # the secant along the candidate: d(q + s dt qd) >= d0 + s (d - d0) on [0, 1] where
        # d is concave (the kinks of convex polytopes are); it meets the target at s*, so
        # the row lets the pair come that far along g (at q + dt qd)
        d0 = lower[k]
        s = (d0 - target - ROW_MARGIN) / (d0 - d)
        if 0.0 > s:
            s = 0.0
        if 1.0 < s:
            s = 1.0
        gq = 0.0
        for c in range(n):
            gq += g[c] * qd[c]
        if gq < 0.0:
            for c in range(n):
                C[r, c] = g[c]
            lb = s * gq
        else:  # g sees no approach (a kink): the candidate's own direction, shortened
            norm = 0.0
            for c in range(n):
                norm += qd[c] * qd[c]
            norm = math.sqrt(norm)
            f = -1.0 / norm
            for c in range(n):
                C[r, c] = qd[c] * f
            lb = -s * norm
        if accel:  # at most half of what the acceleration box can push the pair apart
            rate = 0.0
            for c in range(n):
                rate += C[r, c] * qd_prev[c]
            half = 0.0
            for c in range(n):
                half += abs(C[r, c]) * delta[c]
            rate = rate + 0.5 * half
            if rate < lb:
                lb = rate
        lo[r] = lb
        written += 1
    return written


@njit(int64(int64, float64, float64, float64[:, ::1], int64[::1], float64[::1], int64[::1],
            float64[::1]), cache=True)
def verify_scan(count, d_s, tol, W, vdue, lower, idx, lowest):
    """:meth:`.CollisionLimit.verify`'s verdict on its ``count`` candidates (W rows ``W``
    (P, W_WIDTH), at ``q + dt qd``; pair indices ``vdue``; their distances' lower bounds at
    ``q``, ``lower`` (P,) [m]). A candidate *fails* when its distance ``d < min(d_s,
    lower[k]) - tol`` (``d <= -1``: coal's EPA failed, no figure: skipped). Returns ``-m``
    when ``m > 0`` distances are NaN (coal's to compute: their rows' indices in ``idx[:m]``);
    else the number of failed candidates, their row indices in ``idx`` sorted by distance
    (stably: ties in row order), and in ``lowest[0]`` the smallest distance of the others
    [m] (``inf`` when none)."""
    m = 0
    for j in range(count):
        if W[j, W_D] != W[j, W_D]:
            idx[m] = j
            m += 1
    if m:
        return -m
    low = math.inf
    for j in range(count):
        d = W[j, W_D]
        if d <= -1.0:
            continue
        lk = lower[vdue[j]]
        target = lk if lk < d_s else d_s  # (Python's min(d_s, lk))
        if d < target - tol:
            # insertion in distance order after any equal distance (a stable sort)
            r = m
            while r > 0 and W[idx[r - 1], W_D] > d:
                idx[r] = idx[r - 1]
                r -= 1
            idx[r] = j
            m += 1
        elif d < low:
            low = d
    lowest[0] = low
    return m


@njit(cache=True, inline="always")
def _candidates(q, qd, ip, fp):
    """:func:`verify_check`'s first part: ``q + dt qd`` into ``ip[I_QPLUS]`` and the pairs
    whose lower bound ``lower - (m_a + m_b)`` (the motions ``m_g = R_g |dt qd|``) is under
    ``d_s`` into ``ip[I_VDUE]``; returns their number.

    When ``min lower - 2 max_g m_g >= d_s`` there is none, and the pairs are not scanned: for
    every pair ``m_a + m_b <= 2 max m`` and ``lower >= min lower``, and rounding is monotone,
    so each pair's computed bound is ``>= d_s`` (the same answer, 0, as the scan's).

    Without acceleration limits, when ``d_i - 2 max_g m_g >= d_s``, only this step's due and
    skipped pairs (:func:`due_pairs`' lists, each in increasing pair order) are scanned,
    merged in that order: the same candidates in the same order as the full scan. *Proof:*
    every other pair left the broad phase with ``slack >= 0``, so ``lower = slack + d_i >=
    d_i`` (rounding is monotone), and its bound ``lower - (m_a + m_b) >= d_i - (max m + max
    m) >= d_s``: never a candidate. (The due list is the one ``verify_check`` follows: the
    step's ``due_pairs`` ran before any command of the step is checked.)"""
    n, G, P = ip[I_N], ip[I_G], ip[I_P]
    pairs = i64_view2(ip[I_PAIRS], P, 2)
    vdue = i64_view(ip[I_VDUE], P)
    step, qplus = f64_view(ip[I_STEP], n), f64_view(ip[I_QPLUS], n)
    dt = fp[F_DT]
    for i in range(n):
        x = qd[i] * dt
        qplus[i] = q[i] + x
        step[i] = abs(x)
    R = f64_view2(ip[I_REACH], G, n)
    move = f64_view(ip[I_MOVE], G)
    lower = f64_view(ip[I_LOWER], P)
    most = 0.0
    for g in range(G):
        s = 0.0
        for i in range(n):
            s += R[g, i] * step[i]
        move[g] = s
        if s > most:
            most = s
    d_s = fp[F_DS]
    count = 0
    if fp[F_ACCEL] == 0.0 and fp[F_DI] - (most + most) >= d_s:  # the listed pairs (docstring)
        state = i64_view(ip[I_STATE], S_SIZE)
        due, nd = i64_view(ip[I_DUE], P), state[S_DUE]
        skip, ns = i64_view(ip[I_SKIP], P), state[S_SKIPPED]
        i = j = 0
        while i < nd or j < ns:
            if j >= ns or (i < nd and due[i] < skip[j]):
                k = due[i]
                i += 1
            else:
                k = skip[j]
                j += 1
            if lower[k] - (move[pairs[k, 0]] + move[pairs[k, 1]]) < d_s:
                vdue[count] = k
                count += 1
        return count
    lowest = math.inf
    for k in range(P):
        if lower[k] < lowest:
            lowest = lower[k]
    if lowest - (most + most) >= d_s:  # no pair can be a candidate (docstring)
        return 0
    for k in range(P):
        if lower[k] - (move[pairs[k, 0]] + move[pairs[k, 1]]) < d_s:
            vdue[count] = k
            count += 1
    return count


@njit(int64(_RV, _RV, int64, int64[::1], float64[::1]), cache=True)
def verify_check(q, qd, placed, ip, fp):
    """:meth:`.CollisionLimit.verify`'s computation for the command ``qd`` (n,) [rad/s] at
    ``q`` (n,) [rad]: the candidates (``_candidates``), the joints' placements at ``q + dt
    qd`` (the compiled kinematics, :func:`~mgddf_pin.maths.joint_placements.joint_placements`,
    into verify's ``pin.Data.oMi`` in place, so that coal reads them too; ``placed`` 1: the
    caller has put Pinocchio's there), their closed-form distances there (W rows at
    ``ip[I_VW]``) and :func:`verify_scan`'s verdict, returned: 0 accepted (``F_VMIN``
    lowered to the smallest candidate distance), ``m > 0`` failed candidates, ``-m`` coal's
    distances to compute, or ``NEEDS_KINEMATICS`` (candidates, no compiled kinematics for
    this model, ``placed`` 0).

    The verdict is kept with its ``(q, qd)`` until the next step's broad phase
    (:func:`due_pairs`): asked again for the same ``(q, qd)`` (the fused step's kernel, then
    ``Controller._accept`` on a step it left to Python) it is returned without computing
    again, so the distances -- and the GJK warm starts they update -- are computed once per
    candidate on either path, and the two paths give the same bits (``tests/test_fused.py``)."""
    n, G, P = ip[I_N], ip[I_G], ip[I_P]
    state = i64_view(ip[I_STATE], S_SIZE)
    mq, mqd = f64_view(ip[I_VMQ], n), f64_view(ip[I_VMQD], n)
    if state[S_VMEMO] != 0:
        same = True
        for i in range(n):
            if q[i] != mq[i] or qd[i] != mqd[i]:
                same = False
                break
        if same:
            return state[S_VVERDICT]
    count = _candidates(q, qd, ip, fp)
    state[S_VCOUNT] = count
    if count == 0:
        return 0
    if placed == 0:
        nt = ip[I_NTREE]
        if nt == 0:
            return NEEDS_KINEMATICS
        fk = f64_view2(ip[I_VFK], nt, 12)
        joint_placements(f64_view(ip[I_QPLUS], n), f64_view2(ip[I_TREE], nt, JOINT_WIDTH), fk)
        table = i64_view(ip[I_VJOINT], nt)
        for j in range(nt):
            o = f64_view(table[j], 12)
            for i in range(12):
                o[i] = fk[j, i]
    pairs = i64_view2(ip[I_PAIRS], P, 2)
    vdue = i64_view(ip[I_VDUE], P)
    stamp = i64_view(ip[I_VSTAMP], G + 1)
    stamp[G] += 1
    W = f64_view2(ip[I_VW], P, W_WIDTH)
    for j in range(count):
        k = vdue[j]
        _narrow(ip, ip[I_VJOINT], ip[I_VWORLD], ip[I_VSTAMP], k, pairs[k, 0], pairs[k, 1], W[j])
    lowest = f64_view(ip[I_VLOWEST], 1)
    verdict = verify_scan(count, fp[F_DS], fp[F_VTOL], W, vdue, f64_view(ip[I_LOWER], P),
                          i64_view(ip[I_VIDX], P if P > 0 else 1), lowest)
    if verdict == 0 and lowest[0] < fp[F_VMIN]:
        fp[F_VMIN] = lowest[0]
    for i in range(n):
        mq[i] = q[i]
        mqd[i] = qd[i]
    state[S_VMEMO] = 1
    state[S_VVERDICT] = verdict
    return verdict


@njit(cache=True, inline="always")
def _blank_row(ip, r):
    """Row ``r`` of the limit's rows made a zero row with an inactive bound (constrains
    nothing)."""
    n, rows = ip[I_N], ip[I_ROWS]
    C, lo = f64_view2(ip[I_C], rows, n), f64_view(ip[I_L], rows)
    for c in range(n):
        C[r, c] = 0.0
    lo[r] = INACTIVE


@njit(cache=True, inline="always")
def _release(ip, k):
    """Free pair ``k``'s damper row: a zero row with an inactive bound, back on the stack."""
    P = ip[I_P]
    slot, slotted = i64_view(ip[I_SLOT], P), i64_view(ip[I_SLOTTED], P)
    free, state = i64_view(ip[I_FREE], ip[I_MAIN]), i64_view(ip[I_STATE], S_SIZE)
    r = slot[k]
    _blank_row(ip, r)
    free[state[S_FREE]] = r
    state[S_FREE] += 1
    slot[k] = -1
    m = state[S_SLOTTED]
    i = 0
    while slotted[i] != k:
        i += 1
    for x in range(i, m - 1):
        slotted[x] = slotted[x + 1]
    state[S_SLOTTED] = m - 1


@njit(cache=True, inline="always")
def _damper(ip, fp, k, d, g, cap):
    """The damper row of pair ``k`` at distance ``d`` [m] with gradient ``g`` (n,): its row
    (taken from the free stack when it has none), ``l = -xi (d - d_s - aim) / (d_i - d_s)``,
    or 0 for a pair that started closer than d_s and still is, at most ``cap`` [m/s]; the
    prediction ``(k, d, r)`` kept for commit."""
    n, P = ip[I_N], ip[I_P]
    rows = ip[I_ROWS]
    C, lo = f64_view2(ip[I_C], rows, n), f64_view(ip[I_L], rows)
    slot, slotted = i64_view(ip[I_SLOT], P), i64_view(ip[I_SLOTTED], P)
    free, state = i64_view(ip[I_FREE], ip[I_MAIN]), i64_view(ip[I_STATE], S_SIZE)
    started = f64_view(ip[I_STARTED], P)
    r = slot[k]
    if r < 0:
        state[S_FREE] -= 1
        r = free[state[S_FREE]]
        slot[k] = r
        slotted[state[S_SLOTTED]] = k
        state[S_SLOTTED] += 1
    for c in range(n):
        C[r, c] = g[c]
    d_s = fp[F_DS]
    if d < d_s and started[k] != 0.0:
        lb = 0.0
    else:
        lb = -fp[F_XI] / (fp[F_DI] - d_s) * (d - d_s - fp[F_AIM])
        if d >= d_s:
            started[k] = 0.0
    lo[r] = min(lb, cap)
    m = state[S_PRED]
    if m < ip[I_MAIN]:  # (one per damper row and step; the guard keeps a misuse in bounds)
        i64_view(ip[I_PREDK], ip[I_MAIN])[m] = k
        f64_view(ip[I_PREDD], ip[I_MAIN])[m] = d
        i64_view(ip[I_PREDR], ip[I_MAIN])[m] = r
        state[S_PRED] = m + 1


@njit(int64(int64, float64, int64, float64, int64[::1], float64[::1]), cache=True)
def write_damper(k, d, i, cap, ip, fp):
    """``_damper`` of pair ``k`` at ``d`` [m] with the gradient in row ``i`` of
    ``ip[I_GRAD]``, its bound at most ``cap`` [m/s] (the acceleration limits' braking
    command: ``CollisionLimit._write_braking``). Returns the row."""
    n, P = ip[I_N], ip[I_P]
    grad = f64_view2(ip[I_GRAD], P + 1, n)
    _damper(ip, fp, k, d, grad[i], cap)
    return i64_view(ip[I_SLOT], P)[k]


@njit(int64(int64, int64[::1], float64[::1]), cache=True)
def write_dampers(m_in, ip, fp):
    """Without acceleration limits: the damper rows of the nearest ``min(m_in, main rows)``
    inside pairs (:func:`classify`'s order), the rows of the pairs that no longer need one
    freed first (in the order they were taken). Returns 1 when pairs were, or may have been,
    left without a row (more inside than rows; as many as rows and a pair :func:`due_pairs`
    did not compute whose lower bound is under ``d_i``), else 0."""
    n, P = ip[I_N], ip[I_P]
    main = ip[I_MAIN]
    take = m_in if m_in < main else main
    due, inside = i64_view(ip[I_DUE], P), i64_view(ip[I_INSIDE], P)
    W = f64_view2(ip[I_W], P, W_WIDTH)
    slotted, state = i64_view(ip[I_SLOTTED], P), i64_view(ip[I_STATE], S_SIZE)
    keep = i64_view(ip[I_KEEP], P)
    state[S_STAMP] += 1
    stamp = state[S_STAMP]
    for i in range(take):
        keep[due[inside[i]]] = stamp
    i = 0
    while i < state[S_SLOTTED]:
        k = slotted[i]
        if keep[k] != stamp:
            _release(ip, k)
        else:
            i += 1
    grad = f64_view2(ip[I_GRAD], P + 1, n)
    for i in range(take):
        j = inside[i]
        _damper(ip, fp, due[j], W[j, W_D], grad[i], math.inf)
    if m_in > main or (m_in == main and state[S_SKIPIN] != 0):  # (an uncomputed pair that
        return 1  # may be inside d_i: due_pairs)
    return 0


@njit(cache=True, inline="always")
def _predictions(qd, ip, fp):
    """Each damper row's first-order prediction of its pair's next distance, ``d + dt C_r
    qd`` [m] (skipped where verify wrote a corrective row over it), for the next step's
    slip; the list cleared. Returns how many were kept."""
    n, P = ip[I_N], ip[I_P]
    rows = ip[I_ROWS]
    C = f64_view2(ip[I_C], rows, n)
    state = i64_view(ip[I_STATE], S_SIZE)
    pk, pd = i64_view(ip[I_PREDK], ip[I_MAIN]), f64_view(ip[I_PREDD], ip[I_MAIN])
    pr, vmask = i64_view(ip[I_PREDR], ip[I_MAIN]), i64_view(ip[I_VMASK], rows)
    pred = f64_view(ip[I_PRED], P)
    dt = fp[F_DT]
    m = state[S_PRED]
    for i in range(m):
        r = pr[i]
        if vmask[r] == 0:
            s = 0.0
            for c in range(n):
                s += C[r, c] * qd[c]
            pred[pk[i]] = pd[i] + dt * s
    state[S_PRED] = 0
    return m


@njit(cache=True, inline="always")
def _record(ip, fp, m_in, dropped):
    """A step's rows into the run's records: the ``m_in`` inside pairs (the most at once, the
    nearest one's distance: ``classify``'s first), a step that left pairs without a row
    (``dropped``)."""
    state = i64_view(ip[I_STATE], S_SIZE)
    state[S_M_IN] = m_in
    if m_in > state[S_MAX_ACTIVE]:
        state[S_MAX_ACTIVE] = m_in
    if m_in > 0:
        P = ip[I_P]
        d = f64_view2(ip[I_W], P, W_WIDTH)[i64_view(ip[I_INSIDE], P)[0], W_D]
        if d < fp[F_MIN_D]:
            fp[F_MIN_D] = d
        state[S_DROPPED_STEPS] += dropped


@njit(int64(int64, int64, int64[::1], float64[::1]), cache=True)
def record_rows(m_in, dropped, ip, fp):
    """``_record`` (the rows written in Python: after coal, or braking rows). Returns 0."""
    _record(ip, fp, m_in, dropped)
    return 0


@njit(cache=True, inline="always")
def _commit(qd, held, ip, fp):
    """The step's command ``qd`` (n,) [rad/s] kept (the next step's ``qd_prev``), each damper
    row's prediction of its pair's next distance (``_predictions``), the step counted
    active when a pair holds a row (or ``held``: a braking row)."""
    n = ip[I_N]
    prev = f64_view(ip[I_QDPREV], n)
    for i in range(n):
        prev[i] = qd[i]
    state = i64_view(ip[I_STATE], S_SIZE)
    if state[S_PRED] != 0:
        _predictions(qd, ip, fp)
    if state[S_SLOTTED] > 0 or held != 0:
        state[S_ACTIVE] += 1


@njit(int64(_RV, int64, int64[::1], float64[::1]), cache=True)
def commit_rows(qd, held, ip, fp):
    """``_commit`` (``CollisionLimit.commit``; the fused step commits in its kernel).
    Returns 0."""
    _commit(qd, held, ip, fp)
    return 0


@njit(int64(int64, int64[::1]), cache=True)
def release(k, ip):
    """``_release`` of pair ``k`` (which has a damper row). Returns 0."""
    _release(ip, k)
    return 0


@njit(cache=True, inline="always")
def _upper_bound(local, wa, wb):
    """An upper bound [m] of a pair's distance: the distance between two points of its solids,
    the witness points of its last exact distance (``local``: in each geometry's frame, as
    ``_keep_witness`` kept them) placed at the geometries' poses ``wa``, ``wb`` (world table
    rows: R row-major, t); ``inf`` before the first."""
    if local[0] != local[0]:
        return math.inf
    s = 0.0
    for r in range(3):
        pa = (wa[3 * r] * local[0] + wa[3 * r + 1] * local[1] + wa[3 * r + 2] * local[2]
              + wa[9 + r])
        pb = (wb[3 * r] * local[3] + wb[3 * r + 1] * local[4] + wb[3 * r + 2] * local[5]
              + wb[9 + r])
        s += (pa - pb) * (pa - pb)
    return math.sqrt(s)


@njit(cache=True, inline="always")
def _keep_witness(local, w, wa, wb):
    """The witness points of the W row ``w`` in the two geometries' frames (``R^T (p - t)``
    for the poses ``wa``, ``wb``) into ``local`` (6,): points of the two solids at any
    posture, for ``_upper_bound``."""
    for c in range(3):
        sa = sb = 0.0
        for r in range(3):
            sa += wa[3 * r + c] * (w[W_PA + r] - wa[9 + r])
            sb += wb[3 * r + c] * (w[W_PB + r] - wb[9 + r])
        local[c] = sa
        local[3 + c] = sb


@njit(cache=True, inline="always")
def _smallest(values, count, top, m):
    """The ``m``-th smallest of ``values[:count]`` (``count > m``), by insertion into the
    sorted scratch ``top`` (m,)."""
    for i in range(m):
        top[i] = math.inf
    for j in range(count):
        v = values[j]
        if v < top[m - 1]:
            r = m - 1
            while r > 0 and top[r - 1] > v:
                top[r] = top[r - 1]
                r -= 1
            top[r] = v
    return top[m - 1]


@njit(cache=True, inline="always")
def _clear_corrective(ip):
    """The last step's corrective rows (:meth:`.CollisionLimit.verify`'s) cleared before
    this step's rows: each a zero row with an inactive bound, unmasked and back on its stack
    (a reserved row on verify's, a damper row on the free rows'), in the order verify took
    them; the damper rows verify wrote over unmasked (this step's write rewrites them)."""
    state = i64_view(ip[I_STATE], S_SIZE)
    nused, ntaken = state[S_NVUSED], state[S_NVTAKEN]
    if nused == 0 and ntaken == 0:
        return
    rows, main = ip[I_ROWS], ip[I_MAIN]
    vmask = i64_view(ip[I_VMASK], rows)
    used, taken = i64_view(ip[I_VUSED], rows), i64_view(ip[I_VTAKEN], rows)
    vfree, free = i64_view(ip[I_VFREE], rows), i64_view(ip[I_FREE], main)
    for j in range(nused):
        r = used[j]
        _blank_row(ip, r)
        vmask[r] = 0
        if r >= main:
            vfree[state[S_NVFREE]] = r
            state[S_NVFREE] += 1
        else:
            free[state[S_FREE]] = r
            state[S_FREE] += 1
    for j in range(ntaken):
        vmask[taken[j]] = 0
    state[S_NVUSED] = 0
    state[S_NVTAKEN] = 0


@njit(int64(_RV, int64[::1], float64[::1]), cache=True)
def due_pairs(q, ip, fp):
    """The broad phase at posture ``q`` (n,) [rad] (module doc); returns the number of due
    pairs, their indices at ``ip[I_DUE]`` and, per due pair, a W row (closed-form distance
    and witness points, or NaN: coal's). Keeps ``q`` as the next step's ``q_prev``.

    *Pairs that cannot get a row.* Without acceleration limits, when more pairs are due than
    there are damper rows (``main``), a due pair whose lower bound ``L_k`` is above ``U* +
    ROW_RANK_MARGIN`` is not computed (listed at ``ip[I_SKIP]``, ``S_SKIPPED`` of them;
    ``S_SKIPIN`` when one of them has ``L_k < d_i``): ``U*`` is the ``main``-th smallest of
    the due pairs' upper bounds ``U_j`` (``_upper_bound``: the distance between the pair's
    last witness points, which lie on the two solids, at the current poses). *Claim:* such a
    pair gets no row with or without computing it, so the rows are the same. *Proof:* at least
    ``main`` due pairs have ``d_j <= U_j <= U*``, and the skipped pair has ``d_k >= L_k >
    U*``; the rows go to the ``main`` nearest inside pairs (:func:`write_dampers`), sorted by
    distance, and every one of those ``main`` pairs is nearer, so the skipped pair ranks after
    them, whether it is inside ``d_i`` or not. Its lower bound stays a lower bound (the
    broad phase's), so ``verify`` and the next step use it as before.
    ``tests/test_collision_speed.py`` tries to break it with coal's distances."""
    n, G, P = ip[I_N], ip[I_G], ip[I_P]
    _clear_corrective(ip)
    qprev = f64_view(ip[I_QPREV], n)
    slack, lower = f64_view(ip[I_SLACK], P), f64_view(ip[I_LOWER], P)
    move = f64_view(ip[I_MOVE], G)
    extra = f64_view(ip[I_EXTRA], G)
    pairs = i64_view2(ip[I_PAIRS], P, 2)
    geom = f64_view2(ip[I_GEOM], G, GEOM_WIDTH)
    d_i, accel = fp[F_DI], fp[F_ACCEL] != 0.0
    reach_gap = fp[F_DI] - fp[F_DS]
    fresh = fp[F_FRESH] != 0.0
    if fresh:
        for k in range(P):
            slack[k] = -1.0
        fp[F_FRESH] = 0.0
    else:
        R = f64_view2(ip[I_REACH], G, n)
        for g in range(G):
            s = 0.0
            for i in range(n):
                s += R[g, i] * abs(q[i] - qprev[i])
            move[g] = s
        for k in range(P):
            slack[k] -= move[pairs[k, 0]] + move[pairs[k, 1]]
    for i in range(n):
        qprev[i] = q[i]
    state = i64_view(ip[I_STATE], S_SIZE)
    state[S_VMEMO] = 0  # (verify's bounds change with this step's)
    # the geometries' own motions where the last step had more due pairs than rows: there a
    # tighter lower bound lets the pairs that cannot get a row go uncomputed (below); fewer
    # due pairs than rows, every due pair is computed whatever its bound
    tighten = not fresh and not accel and state[S_DUE] + state[S_SKIPPED] > ip[I_MAIN]
    stamp = i64_view(ip[I_STAMP], G + 1)
    stamp[G] += 1
    due = i64_view(ip[I_DUE], P)
    W = f64_view2(ip[I_W], P, W_WIDTH)
    coal = i64_view(ip[I_COAL], P)
    ncoal = 0
    count = 0
    wloc = f64_view2(ip[I_WLOC], P, 6)
    ub = f64_view(ip[I_UB], P)
    for k in range(P):
        a, b = pairs[k, 0], pairs[k, 1]
        thr = (extra[a] + extra[b] - reach_gap) if accel else 0.0
        if slack[k] < thr:
            if tighten:  # the reach bound's decrement undone, the geometries' own motions
                # taken off instead (the undone sum rounds within ~1e-17 m of the slack)
                s = (slack[k] + (move[a] + move[b])) - (_tight_move(ip, move, a)
                                                        + _tight_move(ip, move, b))
                if s > slack[k]:
                    slack[k] = s
            wa = _pose(ip, ip[I_JOINT], ip[I_WORLD], ip[I_STAMP], a)
            wb = _pose(ip, ip[I_JOINT], ip[I_WORLD], ip[I_STAMP], b)
            ex, ey, ez = wa[9] - wb[9], wa[10] - wb[10], wa[11] - wb[11]
            bound = (math.sqrt(ex * ex + ey * ey + ez * ez) - geom[a, G_RADIUS]
                     - geom[b, G_RADIUS] - d_i)
            if bound > slack[k]:
                slack[k] = bound
            if slack[k] < thr:
                due[count] = k
                ub[count] = _upper_bound(wloc[k], wa, wb)
                count += 1
        lower[k] = slack[k] + d_i
    main = ip[I_MAIN]
    skipped = 0
    state[S_SKIPIN] = 0
    if not accel and count > main:  # pairs that cannot be among the main nearest: no row
        cut = _smallest(ub, count, f64_view(ip[I_TOP], main), main) + ROW_RANK_MARGIN
        skip = i64_view(ip[I_SKIP], P)
        kept = 0
        for j in range(count):
            k = due[j]
            if lower[k] > cut:
                skip[skipped] = k
                skipped += 1
                if lower[k] < d_i:
                    state[S_SKIPIN] = 1
            else:
                due[kept] = k
                kept += 1
        count = kept
    state[S_SKIPPED] = skipped
    for j in range(count):
        k = due[j]
        a, b = pairs[k, 0], pairs[k, 1]
        _narrow(ip, ip[I_JOINT], ip[I_WORLD], ip[I_STAMP], k, a, b, W[j])
        if W[j, W_D] != W[j, W_D]:
            coal[ncoal] = j
            ncoal += 1
        else:
            _keep_witness(wloc[k], W[j], f64_view2(ip[I_WORLD], G, 12)[a],
                          f64_view2(ip[I_WORLD], G, 12)[b])
    state[S_COAL] = ncoal
    state[S_INSIDE] = -1
    state[S_DUE] = count
    if ncoal == 0 and not accel:  # nothing for coal: the rows at once
        m_in = classify(count, ip, fp) if count else 0
        if not count:
            pred = f64_view(ip[I_PRED], P)
            for k in range(P):
                pred[k] = math.nan
        state[S_INSIDE] = m_in
        state[S_DROPPED] = write_dampers(m_in, ip, fp)
        _record(ip, fp, m_in, state[S_DROPPED])
    return count


__all__ = ["due_pairs", "classify", "verify_check", "verify_scan", "corrective_rows",
           "write_dampers", "write_damper", "release", "record_rows", "commit_rows"]

"""The step's arithmetic as compiled (numba) functions on arrays: pure, no allocation.

Each is the one implementation of its formula. The interpreted step calls them from the task
and limit objects (:class:`~.HandPositionTask`, :class:`~.GestureLimit`,
:meth:`~.DualArm.kinematics_into`); the fused step
(:mod:`mgddf_pin.step.compiled.fused`) calls the same functions inside one compiled call. Compiled
once, at import, for arrays of any strides, and cached on disk (numba ``cache=True``): a
control loop never waits for the compiler.
"""

from __future__ import annotations

import math

from numba import boolean, float64, int64, njit, types, void

# explicit signatures (any strides; inputs read-only, so a read-only array is accepted too):
# compiled (or read from the cache) at import, never again in a control loop, whatever arrays
# a caller passes
_V, _M = float64[:], float64[:, :]
_RV, _RM = types.Array(float64, 1, "A", readonly=True), types.Array(float64, 2, "A", readonly=True)


@njit(void(_RM, _RV, _RV, _RM, _V, _M), cache=True)
def hand_kinematics(Jt, p_left, p_right, support, p_out, J_out):
    """Both hands' positions and LOCAL_WORLD_ALIGNED translation Jacobians from Pinocchio's
    joint Jacobians.

    Jt (n, 6): ``data.J`` transposed (column k of ``data.J``: joint k's spatial velocity
    ``[v; w]`` at the world origin per rad/s); p_left, p_right (3,) [m]: the hand frames'
    positions (``data.oMf[...].translation``); support (2, n): 1 where joint k moves that hand,
    else 0. Writes ``p_out`` (6,) = [p_left | p_right] and ``J_out`` (6, n) [m/rad], three rows
    per hand::

        J_out[3h:3h+3, k] = support[h, k] (v_k + w_k x p_h)

    (the velocity of the point p_h moved with the body: ``v + w x p`` for a twist at the
    origin), which is Pinocchio's ``getFrameJacobian(..., LOCAL_WORLD_ALIGNED)[:3]``.
    """
    n = Jt.shape[0]
    for h in range(2):
        p = p_left if h == 0 else p_right
        px, py, pz = p[0], p[1], p[2]
        r = 3 * h
        p_out[r], p_out[r + 1], p_out[r + 2] = px, py, pz
        for k in range(n):
            if support[h, k] != 0.0:
                vx, vy, vz, wx, wy, wz = Jt[k, 0], Jt[k, 1], Jt[k, 2], Jt[k, 3], Jt[k, 4], Jt[k, 5]
                J_out[r, k] = vx + (wy * pz - wz * py)
                J_out[r + 1, k] = vy + (wz * px - wx * pz)
                J_out[r + 2, k] = vz + (wx * py - wy * px)
            else:
                J_out[r, k] = J_out[r + 1, k] = J_out[r + 2, k] = 0.0


@njit(void(_RV, float64, _V), cache=True)
def hand_rhs(y, gain, b):
    """The hands' right-hand side of eq. (32): ``b = pd_dot + K (p_d - f)`` (6,) [m/s], from
    ``y = [p_d | pd_dot | f]`` (18,) [m, m/s, m] and the gain ``K`` [1/s]."""
    for i in range(6):
        b[i] = y[6 + i] + gain * (y[i] - y[12 + i])


@njit(void(_V, float64), cache=True)
def shorten_hands(b, max_speed):
    """Each hand's part of ``b`` (6,) [m/s], left then right, shortened along itself to at
    most ``max_speed`` [m/s] when ``|b|^2 > max_speed^2`` (before a relaxed solve: a finite,
    well-scaled relaxed QP for absurd targets); sums in index order."""
    bb = 0.0
    for i in range(6):
        bb += b[i] * b[i]
    if not bb > max_speed * max_speed:
        return
    for h in range(0, 6, 3):
        norm = math.sqrt(b[h] * b[h] + b[h + 1] * b[h + 1] + b[h + 2] * b[h + 2])
        if norm > max_speed:
            f = max_speed / norm
            for i in range(h, h + 3):
                b[i] *= f


@njit(float64(float64, float64, float64, float64, boolean, _V), cache=True)
def sigmoid_phi(t, tau, two_rho, dt, safe, phi):
    """``phi(t)`` into ``phi`` (4,) and ``sigma(t)`` returned, for GDDF's sigmoid
    ``sigma(t) = 1 / (1 + exp(-(t - tau) / rho)) = (1 + tanh((t - tau) / (2 rho))) / 2``::

        phi = [sigma(t), sigma(t + dt) - sigma(t), 1 - sigma(t), 1]

    ``t``, ``tau``, ``dt`` [s], ``two_rho`` = 2 rho [s]. Only MGDDF-safe (``safe``) reads the
    middle two (the lag term and the cushion); otherwise they are left as they are (zeros).
    """
    x = (t - tau) / two_rho  # +-inf for a tiny rho: tanh is then +-1, no NaN
    s = 0.5 * (1.0 + math.tanh(x))
    phi[0] = s
    if safe:
        phi[1] = 0.5 * (1.0 + math.tanh((t + dt - tau) / two_rho)) - s
        phi[2] = 0.5 * (1.0 - math.tanh(x))
    return s


@njit(void(_RM, _RV, _V), cache=True)
def affine_into(G, x, out):
    """``out = G @ x``: (r, c) by (c,) into (r,)."""
    r, c = G.shape
    for i in range(r):
        v = 0.0
        for j in range(c):
            v += G[i, j] * x[j]
        out[i] = v


@njit(void(_RM, _RV, _V), cache=True)
def moving_box_into(G, x, out):
    """The moving-limit box's product ``out = G @ x`` (2n,) for ``x = [phi | q]`` (4 + n,)
    and ``G = [[nu P_lo, -nu I], [nu P_hi, -nu I]]`` (2n, 4 + n) (``GestureLimit``: eq. 34's
    ``nu (L(t) - q)`` on both rows), using its structure: row ``i`` is its four ``phi`` terms
    in order, then its one ``q`` term ``G[i, 4 + j] q[j]`` (``j = i mod n``)::

        out[i] = (((G[i,0] x[0] + G[i,1] x[1]) + G[i,2] x[2]) + G[i,3] x[3]) + G[i,4+j] x[4+j]

    This is the full row sum in index order (``affine_into``) without its off-diagonal
    ``q`` terms, each a product with a zero coefficient (``+-0``): adding ``+-0`` leaves a
    non-zero sum as it is, so the two agree in value and can differ only in the sign of a zero.
    28 x 5 products for the humanoid instead of 28 x 18 (0.59 -> 0.21 us of the step).
    """
    r = G.shape[0]
    n = r // 2
    for i in range(r):
        j = i - n if i >= n else i
        out[i] = ((((G[i, 0] * x[0] + G[i, 1] * x[1]) + G[i, 2] * x[2]) + G[i, 3] * x[3])
                  + G[i, 4 + j] * x[4 + j])


@njit(void(_RV, _RV, float64, _V), cache=True)
def rmp_linear(q, q0, lam, c):
    """RMP's linear term ``c = lambda (q - q0)`` (n,) [rad/s] for posture ``q``, start ``q0``
    [rad] and ``lambda`` [1/s]."""
    for i in range(q.shape[0]):
        c[i] = lam * (q[i] - q0[i])


@njit(void(_RM, _M), cache=True)
def symmetric_from_upper(M, H):
    """``H = triu(M) + triu(M, 1)^T`` (n, n): the symmetric matrix of ``M``'s upper triangle
    (Pinocchio's CRBA fills the upper triangle of the joint-space inertia [kg m^2])."""
    n = M.shape[0]
    for j in range(n):
        for i in range(j + 1):
            v = M[i, j]
            H[i, j] = v
            H[j, i] = v


@njit(boolean(_RM, _RV, _RV, float64), cache=True)
def rows_met(C, l, x, tol):
    """Whether ``C x >= l - tol`` row by row (``C`` (m, n), ``l`` (m,), ``x`` (n,); each
    product summed in index order: the same rounding wherever the arrays lie)."""
    for r in range(C.shape[0]):
        s = 0.0
        for c in range(C.shape[1]):
            s += C[r, c] * x[c]
        if not s >= l[r] - tol:
            return False
    return True


@njit(void(_RM, _RV, _RM, _RV, types.Array(types.int64, 2, "A", readonly=True), float64,
           float64, _M, _V), cache=True)
def penalised_cost(H, g, A, b, blocks, w, scale, H_out, g_out):
    """The relaxed QP's cost: ``H_out = (H + w sum_k A_k^T A_k) scale``, ``g_out = (g - w
    sum_k A_k^T b_k) scale`` (``H`` (n, n), ``g`` (n,); ``A`` (m, n), ``b`` (m,) the equality
    rows, ``A_k``, ``b_k`` the row blocks ``blocks[k] = (first, stop)`` that are relaxed into
    the penalty ``w/2 ||A_k x - b_k||^2``). Sums in index order (the same rounding wherever
    the arrays lie in memory); ``H_out`` is symmetric when ``H`` is (each entry's sum is the
    same products in the same order as its mirror's)."""
    n = H.shape[0]
    for i in range(n):
        for j in range(i, n):
            s = 0.0
            for k in range(blocks.shape[0]):
                for r in range(blocks[k, 0], blocks[k, 1]):
                    s += A[r, i] * A[r, j]
            H_out[i, j] = (H[i, j] + w * s) * scale
            H_out[j, i] = (H[j, i] + w * s) * scale
        t = 0.0
        for k in range(blocks.shape[0]):
            for r in range(blocks[k, 0], blocks[k, 1]):
                t += A[r, i] * b[r]
        g_out[i] = (g[i] - w * t) * scale


@njit(boolean(_RM, _RV, _RM, _RV, _RV, _RV, _RV, _RV, float64), cache=True)
def farkas_infeasible(A, b, C, l, lo, hi, y, mu, delta):
    """True when ``(y, mu)`` proves that no ``x`` (n,) meets ``A x = b`` (m rows), ``C x >=
    l`` (k rows) and ``lo <= x <= hi``, each loosened by ``delta`` >= 0 (DAQP's
    ``primal_tol``: no solver that meets its constraints to ``delta`` can solve the system);
    ``y`` (m,) any, ``mu`` (k,) its entries below 0 taken as 0. False proves nothing.

    *Proof* (Farkas). Let ``h = A^T y + C^T mu`` (``mu >= 0``). Every ``x`` of the loosened
    system has ``h.x = y.(A x) + mu.(C x) >= y.b - delta |y|_1 + mu.l - delta |mu|_1``, and
    ``h.x <= max_box h.x' + delta |h|_1`` over ``lo <= x' <= hi`` (``max_box h.x' = sum_i
    max(h_i lo_i, h_i hi_i)``). So when ``max_box h.x' + delta (|h|_1 + |y|_1 + |mu|_1) <
    y.b + mu.l``, there is no such ``x``. The sums are computed in floating point: each of
    them is off by at most ~60 unit roundoffs (1.3e-14) of the sum of its terms' magnitudes
    ``T``, so the test asks for a further margin of ``1e-12 T``. Non-finite numbers prove
    nothing."""
    m, n = A.shape[0], A.shape[1]
    k = C.shape[0]
    lhs = 0.0   # max_box h.x'
    rhs = 0.0   # y.b + mu.l
    mag = 0.0   # T: the magnitudes of every product summed
    norm = 0.0  # |h|_1 + |y|_1 + |mu|_1
    for j in range(m):
        rhs += y[j] * b[j]
        mag += abs(y[j] * b[j])
        norm += abs(y[j])
    for r in range(k):
        w = mu[r] if mu[r] > 0.0 else 0.0
        if w != 0.0:
            rhs += w * l[r]
            mag += abs(w * l[r])
            norm += w
    for i in range(n):
        h = 0.0
        hm = 0.0
        for j in range(m):
            h += A[j, i] * y[j]
            hm += abs(A[j, i] * y[j])
        for r in range(k):
            w = mu[r] if mu[r] > 0.0 else 0.0
            h += C[r, i] * w
            hm += abs(C[r, i] * w)
        top = h * hi[i] if h * hi[i] > h * lo[i] else h * lo[i]
        lhs += top
        mag += (hm + abs(h)) * max(abs(lo[i]), abs(hi[i]))
        norm += abs(h)
    margin = delta * norm + 1e-12 * mag
    if not (math.isfinite(lhs) and math.isfinite(rhs) and math.isfinite(margin)):
        return False
    return lhs + margin < rhs


@njit(void(_RM, _RV, _RV, _RV, float64, _V, _V), cache=True)
def relaxed_certificate(A, b, x, lam_rows, w_scale, y, mu):
    """A Farkas candidate for :func:`farkas_infeasible` from a relaxed QP's solution ``x``
    (n,) and its rows' DAQP multipliers ``lam_rows`` (k,) (DAQP's sign: ``lam <= 0`` on a row
    held at its lower bound): ``y = -w_scale (A x - b)``, ``mu = -lam_rows`` (``w_scale``:
    the penalty's weight times the relaxed QP's cost scale, ``_RelaxedQP``'s ``w scale``).

    *Why it is one.* The relaxed QP minimises ``scale (1/2 x^T H x + g.x + w/2 |A x - b|^2)``
    over the box and the rows; its KKT conditions give ``A^T y + C^T mu = scale (H x + g) +
    nu`` (``nu``: the box's multipliers, pointing out of the box) and, with complementarity,
    ``y.b + mu.l - h.x = w_scale |A x - b|^2``. So the test of ``farkas_infeasible`` passes
    when that exceeds ``max_box (scale (H x + g)).(x' - x)``, the most the cost's gradient
    varies over the box: when the hands' residual is not small. It is only a candidate: the
    test decides (next step, on that step's QP)."""
    m, n = A.shape[0], A.shape[1]
    for j in range(m):
        s = -b[j]
        for i in range(n):
            s += A[j, i] * x[i]
        y[j] = -w_scale * s
    for r in range(lam_rows.shape[0]):
        mu[r] = -lam_rows[r]


@njit(int64(_RM, _RV, _RV, float64, _M, _V, _V), cache=True)
def pack_rows(C, lo, hi, bound, C_out, lo_out, hi_out):
    """The rows ``lo <= C x <= hi`` that constrain something (a bound within ``bound``) to the
    front of ``C_out``, ``lo_out``, ``hi_out``, in order; returns their number."""
    k = 0
    for r in range(C.shape[0]):
        if lo[r] > -bound or hi[r] < bound:
            for c in range(C.shape[1]):
                C_out[k, c] = C[r, c]
            lo_out[k], hi_out[k] = lo[r], hi[r]
            k += 1
    return k

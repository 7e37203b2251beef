"""Exact distances between primitive shapes, and a bounding-sphere broad phase, compiled.

Pure functions on arrays (numba, explicit signatures, compiled at import, cached on disk: a
control loop never waits for the compiler). Units: metres. A shape is described by its kind
(``SPHERE``, ``CAPSULE``, ``CYLINDER``, ``BOX``; coal's conventions: the
capsule's and the cylinder's axis is the local ``z`` axis), its sizes ``s`` (3,) and its world
pose ``(R, t)`` (``R`` (3, 3) row-major rotation, ``t`` (3,) [m]): ``x_world = R x_local + t``.

======================  ==========================================
kind                    sizes ``s``
======================  ==========================================
``SPHERE``              ``(radius, 0, 0)``
``CAPSULE``             ``(radius, half length, 0)``
``CYLINDER``            ``(radius, half length, 0)``
``BOX``                 ``(half side x, half side y, half side z)``
======================  ==========================================

:func:`shape_distance` gives the distance ``d = min |x_a - x_b|`` over the two solids and the
witness points (``x_a`` on ``a``, ``x_b`` on ``b``, world frame) for the pairs it computes in
closed form: a sphere against any of the four kinds, two capsules, and a capsule or a cylinder
against a box (``_segment_box``: the segment's piecewise-quadratic distance to the box,
and for a cylinder nearest at an end the cap that a face of the box decides,
``_disk_box``). The other pairs (cylinder-cylinder, box-box, capsule-cylinder, a
cylinder's cap nearest a box's edge or corner, hulls) are GJK's (below). It returns NaN (and
leaves the witness points undefined) where it does not give the unique answer, so that the
caller asks coal instead: any pair closer than ``NEAR`` (contact, penetration: a signed depth
and its normal are coal's), two capsules whose axes are parallel within ``PARALLEL`` (their
witness points are not unique), GJK not converged.

*Why it is exact.* Each solid is convex, so ``d = max(dist(c, B) - r, 0)`` for a sphere of
centre ``c``, radius ``r`` against a solid ``B`` and ``d = dist(S_a, S_b) - r_a - r_b`` for two
capsules (segments ``S`` inflated by ``r``); ``dist(c, B)`` is the distance of a point to a box
(clamp each local coordinate to its half side) or to a cylinder (clamp the axial coordinate to
``[-h, h]`` and the radial one to ``[0, r]``), both exact projections; the segments' closest
points are the clamped minimiser of a 2-variable convex quadratic (Ericson, *Real-Time
Collision Detection*, 5.1.9), unique when the segments are not parallel. The witness points
are the projections, moved by the radii along the unit normal ``(x_b - x_a) / |x_b - x_a|``.

:func:`sphere_lower_bounds` is the broad phase: for pairs of bounding spheres (centres ``c``,
radii ``r``) it writes ``|c_a - c_b| - r_a - r_b``, a lower bound of the distance of any two
solids inside them (the triangle inequality: for ``x_a`` in ball ``a``, ``x_b`` in ball ``b``,
``|x_a - x_b| >= |c_a - c_b| - |x_a - c_a| - |x_b - c_b|``).
"""

from __future__ import annotations

import math

from llvmlite import ir
from numba import carray, float64, int64, njit, types, void
from numba.core import cgutils
from numba.extending import intrinsic

SPHERE, CAPSULE, CYLINDER, BOX, HULL = 0, 1, 2, 3, 4
OTHER = -1  # a shape these kernels do not compute (a mesh that is not a convex hull): coal's
NEAR = 1e-6  # [m] closer than this, the pair is coal's (a contact's normal, a depth)
PARALLEL = 1e-10  # |u_a x u_b|^2 of unit axes under this: parallel capsules (coal's)

_RV = types.Array(float64, 1, "A", readonly=True)
_RM = types.Array(float64, 2, "A", readonly=True)
_V = float64[:]
_RI2 = types.Array(int64, 2, "A", readonly=True)
_RI = types.Array(int64, 1, "A", readonly=True)


@intrinsic
def _stack_f64(typingctx, size):
    """A pointer to ``size`` (a literal int) float64 zeros on the calling function's stack
    (allocated once in its entry block, zeroed here at each use). Views of it (``carray``)
    have no memory record, so numba keeps no reference count for them: a heap scratch array
    cost GJK an atomic increment and decrement per use of each of its views (a third of a
    cylinder pair's time)."""
    if not isinstance(size, types.IntegerLiteral):
        return None
    count = size.literal_value

    def codegen(context, builder, signature, args):
        return cgutils.alloca_once(builder, ir.DoubleType(), size=count, zfill=True)

    return types.CPointer(types.float64)(size), codegen


@njit(cache=True, inline="always")
def _unit_and_offset(cx, cy, cz, qx, qy, qz, r_first, r_second, p_first, p_second):
    """From the cores' closest points ``c`` (first) and ``q`` (second) and the radii, the
    witness points and the distance (NaN when closer than NEAR)."""
    ex, ey, ez = qx - cx, qy - cy, qz - cz
    core = math.sqrt(ex * ex + ey * ey + ez * ez)
    d = core - r_first - r_second
    if not d > NEAR:
        return math.nan
    ux, uy, uz = ex / core, ey / core, ez / core
    p_first[0], p_first[1], p_first[2] = cx + r_first * ux, cy + r_first * uy, cz + r_first * uz
    p_second[0] = qx - r_second * ux
    p_second[1] = qy - r_second * uy
    p_second[2] = qz - r_second * uz
    return d


@njit(cache=True, inline="always")
def _sphere_first(kind_a, s_a, R_a, t_a, kind_b, s_b, R_b, t_b, p_a, p_b):
    """A sphere ``a`` against a shape ``b`` of any of the four kinds."""
    r = s_a[0]
    cx, cy, cz = t_a[0], t_a[1], t_a[2]
    if kind_b == SPHERE:
        return _unit_and_offset(cx, cy, cz, t_b[0], t_b[1], t_b[2], r, s_b[0], p_a, p_b)
    if kind_b == CAPSULE:
        h = s_b[1]
        ax, ay, az = R_b[0, 2], R_b[1, 2], R_b[2, 2]  # the axis (local z) in the world
        u = (cx - t_b[0]) * ax + (cy - t_b[1]) * ay + (cz - t_b[2]) * az
        u = min(max(u, -h), h)
        return _unit_and_offset(cx, cy, cz, t_b[0] + u * ax, t_b[1] + u * ay, t_b[2] + u * az,
                                r, s_b[0], p_a, p_b)
    if kind_b == BOX or kind_b == CYLINDER:
        # the nearest point of the solid b, with s[2] = -1 marking the cylinder
        sb0, sb1, sb2 = s_b[0], s_b[1], (s_b[2] if kind_b == BOX else -1.0)
        core = _point_solid(cx, cy, cz, sb0, sb1, sb2, R_b, t_b, p_b)
        if not core - r > NEAR:
            return math.nan
        qx, qy, qz = p_b[0], p_b[1], p_b[2]
        f = r / core
        p_a[0], p_a[1], p_a[2] = cx + f * (qx - cx), cy + f * (qy - cy), cz + f * (qz - cz)
        return core - r
    return math.nan


@njit(cache=True, inline="always")
def _point_solid(px, py, pz, s0, s1, s2, R, t, out):
    """:func:`point_to_solid` on scalars (``s2 < 0``: a cylinder of radius s0, half length
    s1)."""
    d0, d1, d2 = px - t[0], py - t[1], pz - t[2]
    x = R[0, 0] * d0 + R[1, 0] * d1 + R[2, 0] * d2
    y = R[0, 1] * d0 + R[1, 1] * d1 + R[2, 1] * d2
    z = R[0, 2] * d0 + R[1, 2] * d1 + R[2, 2] * d2
    if s2 < 0.0:
        cz = min(max(z, -s1), s1)
        rho = math.sqrt(x * x + y * y)
        if rho > s0:
            f = s0 / rho
            cx, cy = x * f, y * f
        else:
            cx, cy = x, y
    else:
        cx = min(max(x, -s0), s0)
        cy = min(max(y, -s1), s1)
        cz = min(max(z, -s2), s2)
    out[0] = R[0, 0] * cx + R[0, 1] * cy + R[0, 2] * cz + t[0]
    out[1] = R[1, 0] * cx + R[1, 1] * cy + R[1, 2] * cz + t[1]
    out[2] = R[2, 0] * cx + R[2, 1] * cy + R[2, 2] * cz + t[2]
    ex, ey, ez = x - cx, y - cy, z - cz
    return math.sqrt(ex * ex + ey * ey + ez * ez)


@njit(cache=True, inline="always")
def _capsules(s_a, R_a, t_a, s_b, R_b, t_b, p_a, p_b):
    """Two capsules: the closest points of their segments (Ericson 5.1.9), then the radii."""
    ha, hb = s_a[1], s_b[1]
    ux, uy, uz = R_a[0, 2], R_a[1, 2], R_a[2, 2]
    vx, vy, vz = R_b[0, 2], R_b[1, 2], R_b[2, 2]
    cx, cy, cz = uy * vz - uz * vy, uz * vx - ux * vz, ux * vy - uy * vx
    if cx * cx + cy * cy + cz * cz < PARALLEL:
        return math.nan
    # segments a(s) = t_a + s u, s in [-ha, ha]; b(w) = t_b + w v, w in [-hb, hb]
    rx, ry, rz = t_a[0] - t_b[0], t_a[1] - t_b[1], t_a[2] - t_b[2]
    b = ux * vx + uy * vy + uz * vz
    c = ux * rx + uy * ry + uz * rz
    f = vx * rx + vy * ry + vz * rz
    den = 1.0 - b * b
    s = min(max((b * f - c) / den, -ha), ha)
    w = b * s + f
    if w < -hb or w > hb:
        w = min(max(w, -hb), hb)
        s = min(max(b * w - c, -ha), ha)
    return _unit_and_offset(t_a[0] + s * ux, t_a[1] + s * uy, t_a[2] + s * uz,
                            t_b[0] + w * vx, t_b[1] + w * vy, t_b[2] + w * vz,
                            s_a[0], s_b[0], p_a, p_b)


@njit(cache=True, inline="always")
def _box_excess(x, y, z, a0, a1, a2):
    """The squared distance [m^2] of the point ``(x, y, z)`` (box frame) to the box of half
    sides ``a``."""
    ex = max(abs(x) - a0, 0.0)
    ey = max(abs(y) - a1, 0.0)
    ez = max(abs(z) - a2, 0.0)
    return ex * ex + ey * ey + ez * ez


@njit(cache=True, inline="always")
def _disk_box(ex, ey, ez, ux, uy, uz, r, a0, a1, a2, w):
    """The distance [m] of the disk (centre ``e``, unit normal ``u``, radius ``r``; box frame)
    to the box of half sides ``a`` when a face of the box decides it, else NaN; its nearest
    point into ``w[0:3]`` (box frame).

    *Why it is exact.* The box is the intersection of its six half-spaces ``sigma x_i <= a_i``,
    so ``d(D, B) >= max`` of the disk's separations from them, ``sigma e_i - a_i - r sqrt(1 -
    u_i^2)`` (the disk's lowest point along the face normal, attained at its rim point ``x``
    towards the face). When ``x`` lies within that face's other half sides, ``d(x, B)`` equals
    that separation: a point of the disk at the lower bound."""
    best, bi, bs = -math.inf, 0, 1.0
    for i in range(3):
        e = ex if i == 0 else (ey if i == 1 else ez)
        u = ux if i == 0 else (uy if i == 1 else uz)
        a = a0 if i == 0 else (a1 if i == 1 else a2)
        rim = r * math.sqrt(max(1.0 - u * u, 0.0))
        for sg in (-1.0, 1.0):
            sep = sg * e - a - rim
            if sep > best:
                best, bi, bs = sep, i, sg
    u_i = ux if bi == 0 else (uy if bi == 1 else uz)
    norm = math.sqrt(max(1.0 - u_i * u_i, 0.0))
    x, y, z = ex, ey, ez
    if norm > 1e-12:  # the rim point towards the face: e - r sg (e_i - u_i u) / norm
        f = r * bs / norm
        x += f * u_i * ux
        y += f * u_i * uy
        z += f * u_i * uz
        if bi == 0:
            x -= f
        elif bi == 1:
            y -= f
        else:
            z -= f
    w[0], w[1], w[2] = x, y, z
    if not best > 0.0:
        return math.nan
    d = math.sqrt(_box_excess(x, y, z, a0, a1, a2))
    if d > best + 1e-12:  # x is not over the face: an edge or a corner decides (GJK's)
        return math.nan
    return d


@njit(cache=True, inline="always")
def _segment_box(kind, s_a, R_a, t_a, s_b, R_b, t_b, p_a, p_b):
    """A capsule or cylinder ``a`` (radius ``s_a[0]``, half length ``s_a[1]`` along its local
    z) against a box ``b`` (half sides ``s_b``): the distance [m] and the witness points, or
    NaN (closer than ``NEAR``; a cylinder nearest the box at a cap's edge or corner: GJK's).

    *Why it is exact.* In the box's frame the segment is ``x(s) = p + s u``, ``s`` in ``[-h,
    h]``, and its squared distance to the box ``f(s)^2 = sum_i max(|x_i(s)| - a_i, 0)^2`` is
    convex and, between the breakpoints ``x_i(s) = +-a_i``, one quadratic: its minimiser on
    each piece is the clamped vertex, and the least of those is the global minimum ``f*`` at
    ``s*`` (convexity). The capsule is the segment inflated by ``r``: ``d = f* - r``.

    A cylinder lies in that capsule, so ``d_cyl >= f* - r``. When ``s*`` is inside ``(-h, h)``
    the direction ``n`` from ``x(s*)`` to the box is orthogonal to ``u`` (``d f^2 / ds = 0``
    there), so ``x(s*) + r n`` is a point of the cylinder's side at ``f* - r``: ``d_cyl = f* -
    r``. When ``s*`` is an end, the cylinder's nearest point is on a cap (its rim included):
    were it inside the side, at axial ``s_c``, the segment's point ``x(s_c)`` would project
    onto the box where that nearest point does (it lies on the same normal ray), so
    ``f'(s_c) = 0`` and ``s_c`` would minimise the convex ``f`` too -- then ``f`` is flat from
    ``s_c`` to the end and the end's rim point along ``n`` is as near. So ``d_cyl`` is the
    nearer cap's distance (``_disk_box``, each cap no nearer than ``f(end) - r``)."""
    r, h = s_a[0], s_a[1]
    a0, a1, a2 = s_b[0], s_b[1], s_b[2]
    d0, d1, d2 = t_a[0] - t_b[0], t_a[1] - t_b[1], t_a[2] - t_b[2]
    # R_b^T (t_a - t_b) and R_b^T (the axis R_a e_z): the segment in the box's frame
    px = R_b[0, 0] * d0 + R_b[1, 0] * d1 + R_b[2, 0] * d2
    py = R_b[0, 1] * d0 + R_b[1, 1] * d1 + R_b[2, 1] * d2
    pz = R_b[0, 2] * d0 + R_b[1, 2] * d1 + R_b[2, 2] * d2
    ux = R_b[0, 0] * R_a[0, 2] + R_b[1, 0] * R_a[1, 2] + R_b[2, 0] * R_a[2, 2]
    uy = R_b[0, 1] * R_a[0, 2] + R_b[1, 1] * R_a[1, 2] + R_b[2, 1] * R_a[2, 2]
    uz = R_b[0, 2] * R_a[0, 2] + R_b[1, 2] * R_a[1, 2] + R_b[2, 2] * R_a[2, 2]
    cuts = carray(_stack_f64(8), (8,))  # (scratch on the stack: no reference counts)
    cuts[0], m = -h, 1
    for i in range(3):
        pi = px if i == 0 else (py if i == 1 else pz)
        ui = ux if i == 0 else (uy if i == 1 else uz)
        ai = a0 if i == 0 else (a1 if i == 1 else a2)
        if ui != 0.0:
            for sign in (-1.0, 1.0):
                c = (sign * ai - pi) / ui
                if -h < c < h:
                    cuts[m] = c
                    m += 1
    cuts[m] = h
    m += 1
    for i in range(2, m - 1):  # insertion sort of the cuts (at most 8; numba's sort would
        c = cuts[i]  # allocate its partition stack on the heap at each call)
        j = i
        while cuts[j - 1] > c:
            cuts[j] = cuts[j - 1]
            j -= 1
        cuts[j] = c
    best, s_best = math.inf, 0.0
    for k in range(m - 1):
        lo, hi = cuts[k], cuts[k + 1]
        mid = 0.5 * (lo + hi)
        qa = qb = 0.0  # the piece's quadratic: qa s^2 + qb s + const
        for i in range(3):
            pi = px if i == 0 else (py if i == 1 else pz)
            ui = ux if i == 0 else (uy if i == 1 else uz)
            ai = a0 if i == 0 else (a1 if i == 1 else a2)
            x = pi + mid * ui
            if x > ai:
                qa += ui * ui
                qb += 2.0 * ui * (pi - ai)
            elif x < -ai:
                qa += ui * ui
                qb += 2.0 * ui * (pi + ai)
        sk = min(max(-qb / (2.0 * qa), lo), hi) if qa > 1e-300 else mid
        ff = _box_excess(px + sk * ux, py + sk * uy, pz + sk * uz, a0, a1, a2)
        if ff < best:
            best, s_best = ff, sk
    f = math.sqrt(best)
    if not f - r > NEAR:
        return math.nan
    w = carray(_stack_f64(3), (3,))
    if kind == CYLINDER and not abs(s_best) < h:  # nearest at an end: the caps
        e = 1.0 if s_best > 0.0 else -1.0
        d = math.inf
        x = y = z = 0.0
        for cap in range(2):  # the nearer end's cap, then the other one (one call site:
            if cap == 1:  # the disk's code compiled once), unless its centre's bound
                e = -e  # f(-end) - r already rules it out
                fo = math.sqrt(_box_excess(px + e * h * ux, py + e * h * uy, pz + e * h * uz,
                                           a0, a1, a2))
                if not fo - r < d:
                    break
            dc = _disk_box(px + e * h * ux, py + e * h * uy, pz + e * h * uz, ux, uy, uz, r,
                           a0, a1, a2, w)
            if not dc == dc:
                return math.nan
            if dc < d:
                d, x, y, z = dc, w[0], w[1], w[2]
        if not d > NEAR:
            return math.nan
    else:  # x(s*) moved by r towards its projection b* onto the box
        x, y, z = px + s_best * ux, py + s_best * uy, pz + s_best * uz
        bx, by, bz = min(max(x, -a0), a0), min(max(y, -a1), a1), min(max(z, -a2), a2)
        g = r / f
        x, y, z = x - g * (x - bx), y - g * (y - by), z - g * (z - bz)
        d = f - r
    bx, by, bz = min(max(x, -a0), a0), min(max(y, -a1), a1), min(max(z, -a2), a2)
    for c in range(3):
        p_a[c] = R_b[c, 0] * x + R_b[c, 1] * y + R_b[c, 2] * z + t_b[c]
        p_b[c] = R_b[c, 0] * bx + R_b[c, 1] * by + R_b[c, 2] * bz + t_b[c]
    return d


# ------------------------------------------------------------------------------ GJK
GJK_MAX_ITER = 128   # a pair not converged by then is coal's
# a pair's GJK warm start (``guess``): the last direction v (3), the hulls' last support vertices
# (2), then the last simplex: its size, and its points in a's frame, then in b's (4 x 3 each)
G_SIMPLEX, G_LOCAL_A, G_LOCAL_B = 5, 6, 18
GUESS_WIDTH = 30
GJK_GAP = 1e-11      # [m] stop when the distance is known to within this (duality gap)
# [m] where rounding stops the progress first (a support point already in the simplex, a full
# simplex, |v| no longer falling) the distance is kept when known to within this, a tenth of
# coal's 1e-9 m, and it is then the lower bound (else the pair is coal's): a cylinder's
# curved side against a hull's face converges slowly (~25 iterations on Baxter's torso) and
# stalls at ~1e-11 to 1e-10 m
GJK_STALL_GAP = 1e-10
HILL_CLIMB = 32      # hulls with more vertices (and their edge graph) are climbed


@njit(cache=True, inline="always")
def _support(kind, s, R, t, V, Np, Ni, dx, dy, dz, out, o, guess, h, loc):
    """The point of the shape (its *core* for a sphere, a capsule: the centre, the segment)
    farthest along the world direction ``(dx, dy, dz)`` into ``out[o:o+3]`` (world frame)
    and ``loc[0:3]`` (the shape's frame). A hull with its
    vertices' neighbours (``Np`` (V + 1,) offsets into ``Ni``: the hull's edge graph) is
    climbed from vertex ``guess[h]`` (the last support; written back): on a convex polytope a
    vertex no neighbour of which is farther along a direction is a farthest one."""
    lx = R[0, 0] * dx + R[1, 0] * dy + R[2, 0] * dz  # R^T d
    ly = R[0, 1] * dx + R[1, 1] * dy + R[2, 1] * dz
    lz = R[0, 2] * dx + R[1, 2] * dy + R[2, 2] * dz
    x = y = z = 0.0
    if kind == CAPSULE:
        z = s[1] if lz >= 0.0 else -s[1]
    elif kind == BOX:
        x = s[0] if lx >= 0.0 else -s[0]
        y = s[1] if ly >= 0.0 else -s[1]
        z = s[2] if lz >= 0.0 else -s[2]
    elif kind == CYLINDER:
        z = s[1] if lz >= 0.0 else -s[1]
        rho = math.sqrt(lx * lx + ly * ly)
        if rho > 0.0:
            x, y = s[0] * lx / rho, s[0] * ly / rho
    elif kind == HULL:
        nv = V.shape[0]
        if Np.shape[0] == nv + 1 and nv > HILL_CLIMB:
            ib = int(guess[h])
            if ib < 0 or ib >= nv:
                ib = 0
            best = V[ib, 0] * lx + V[ib, 1] * ly + V[ib, 2] * lz
            moved = True
            while moved:
                moved = False
                at = ib
                for e in range(Np[at], Np[at + 1]):
                    i = Ni[e]
                    v = V[i, 0] * lx + V[i, 1] * ly + V[i, 2] * lz
                    if v > best:
                        best, ib, moved = v, i, True
            guess[h] = ib
        else:
            best, ib = -math.inf, 0
            for i in range(nv):
                v = V[i, 0] * lx + V[i, 1] * ly + V[i, 2] * lz
                if v > best:
                    best, ib = v, i
        x, y, z = V[ib, 0], V[ib, 1], V[ib, 2]
    loc[0], loc[1], loc[2] = x, y, z
    out[o] = R[0, 0] * x + R[0, 1] * y + R[0, 2] * z + t[0]
    out[o + 1] = R[1, 0] * x + R[1, 1] * y + R[1, 2] * z + t[1]
    out[o + 2] = R[2, 0] * x + R[2, 1] * y + R[2, 2] * z + t[2]


@njit(cache=True, inline="always")
def _closest_on_simplex(S, m, lam, tmp):
    """The point of the simplex ``S[:m]`` (rows: points of A - B) nearest the origin: its
    barycentric weights into ``lam`` (a vertex not in the nearest face gets 0); returns
    ``m`` or -1 when the origin is inside the tetrahedron (or it is degenerate)."""
    if m == 1:
        lam[0] = 1.0
        return 1
    if m == 2:
        ax, ay, az = S[0, 0], S[0, 1], S[0, 2]
        ex, ey, ez = S[1, 0] - ax, S[1, 1] - ay, S[1, 2] - az
        ee = ex * ex + ey * ey + ez * ez
        u = -(ax * ex + ay * ey + az * ez) / ee if ee > 0.0 else 0.0
        u = min(max(u, 0.0), 1.0)
        lam[0], lam[1] = 1.0 - u, u
        return 2
    # a triangle: its own nearest point; a tetrahedron: the nearest of the faces whose plane
    # has the origin outside (one call site of _triangle: its code compiled once)
    best = math.inf
    out = False
    for f in range(1 if m == 3 else 4):
        if m == 3:
            i0, i1, i2 = 0, 1, 2
            face = True
        else:
            i0, i1, i2 = (f + 1) % 4, (f + 2) % 4, (f + 3) % 4
            # the plane of (i0, i1, i2); the origin and vertex f on opposite sides?
            ux, uy, uz = S[i1, 0] - S[i0, 0], S[i1, 1] - S[i0, 1], S[i1, 2] - S[i0, 2]
            vx, vy, vz = S[i2, 0] - S[i0, 0], S[i2, 1] - S[i0, 1], S[i2, 2] - S[i0, 2]
            nx, ny, nz = uy * vz - uz * vy, uz * vx - ux * vz, ux * vy - uy * vx
            so = -(nx * S[i0, 0] + ny * S[i0, 1] + nz * S[i0, 2])
            sf = (nx * (S[f, 0] - S[i0, 0]) + ny * (S[f, 1] - S[i0, 1])
                  + nz * (S[f, 2] - S[i0, 2]))
            face = so * sf < 0.0
        if face:
            out = True
            tmp[:] = 0.0
            _triangle(S, i0, i1, i2, tmp)
            px = tmp[i0] * S[i0, 0] + tmp[i1] * S[i1, 0] + tmp[i2] * S[i2, 0]
            py = tmp[i0] * S[i0, 1] + tmp[i1] * S[i1, 1] + tmp[i2] * S[i2, 1]
            pz = tmp[i0] * S[i0, 2] + tmp[i1] * S[i1, 2] + tmp[i2] * S[i2, 2]
            dd = px * px + py * py + pz * pz
            if dd < best or m == 3:  # (a triangle's weights even when NaN)
                best = dd
                for i in range(4):
                    lam[i] = tmp[i]
    if m == 3:
        return 3
    return 4 if out else -1


@njit(cache=True, inline="always")
def _triangle(S, ia, ib, ic, lam):
    """Barycentric weights of the point of triangle ``S[ia], S[ib], S[ic]`` nearest the
    origin into ``lam[ia], lam[ib], lam[ic]`` (Ericson 5.1.5, with ``p = 0``)."""
    ax, ay, az = S[ia, 0], S[ia, 1], S[ia, 2]
    abx, aby, abz = S[ib, 0] - ax, S[ib, 1] - ay, S[ib, 2] - az
    acx, acy, acz = S[ic, 0] - ax, S[ic, 1] - ay, S[ic, 2] - az
    d1 = -(abx * ax + aby * ay + abz * az)
    d2 = -(acx * ax + acy * ay + acz * az)
    lam[ia] = lam[ib] = lam[ic] = 0.0
    if d1 <= 0.0 and d2 <= 0.0:
        lam[ia] = 1.0
        return
    bx, by, bz = S[ib, 0], S[ib, 1], S[ib, 2]
    d3 = -(abx * bx + aby * by + abz * bz)
    d4 = -(acx * bx + acy * by + acz * bz)
    if d3 >= 0.0 and d4 <= d3:
        lam[ib] = 1.0
        return
    vc = d1 * d4 - d3 * d2
    if vc <= 0.0 and d1 >= 0.0 and d3 <= 0.0:
        u = d1 / (d1 - d3)
        lam[ia], lam[ib] = 1.0 - u, u
        return
    cx, cy, cz = S[ic, 0], S[ic, 1], S[ic, 2]
    d5 = -(abx * cx + aby * cy + abz * cz)
    d6 = -(acx * cx + acy * cy + acz * cz)
    if d6 >= 0.0 and d5 <= d6:
        lam[ic] = 1.0
        return
    vb = d5 * d2 - d1 * d6
    if vb <= 0.0 and d2 >= 0.0 and d6 <= 0.0:
        w = d2 / (d2 - d6)
        lam[ia], lam[ic] = 1.0 - w, w
        return
    va = d3 * d6 - d5 * d4
    if va <= 0.0 and (d4 - d3) >= 0.0 and (d5 - d6) >= 0.0:
        w = (d4 - d3) / ((d4 - d3) + (d5 - d6))
        lam[ib], lam[ic] = 1.0 - w, w
        return
    den = 1.0 / (va + vb + vc)
    v = vb * den
    w = vc * den
    lam[ia], lam[ib], lam[ic] = 1.0 - v - w, v, w


@njit(cache=True, inline="always")
def _keep_weighted(S, SA, SB, LA, LB, lam, m):
    """The simplex's vertices with weight (``lam > 0``) moved to the front, in order, with
    their points on A and B (world and local) and weights; returns their number."""
    k = 0
    for i in range(m):
        if lam[i] > 0.0:
            if k != i:
                for c in range(3):
                    S[k, c], SA[k, c], SB[k, c] = S[i, c], SA[i, c], SB[i, c]
                    LA[k, c], LB[k, c] = LA[i, c], LB[i, c]
                lam[k] = lam[i]
            k += 1
    return k


@njit(cache=True, inline="always")
def _among(L, m, p):
    """Whether the point ``p`` (3,) is one of the rows ``L[:m]`` (exactly)."""
    for i in range(m):
        if L[i, 0] == p[0] and L[i, 1] == p[1] and L[i, 2] == p[2]:
            return True
    return False


@njit(cache=True, inline="always")
def _one_point_side(LA, LB, la, lb, m):
    """The side of a GJK simplex of ``m >= 2`` points to make one point: 1 (B) when A's new
    support ``la`` is one of the simplex's A points (``LA``, in A's frame) and B's ``lb`` is
    not one of its B points, 2 (A) for the mirror case, else 0.

    Then A's feature (its distinct points: a vertex, an edge, a face) still supports A along
    the search direction, and B's support moved (on a curved side, GJK's B points creep
    along it, one per iteration): ``_gjk`` tries the simplex ``{a_i - w_b}`` (each distinct
    ``a_i`` once) before appending ``w``. Its points are points of A - B like any other, so
    it is a valid simplex whatever it gives; it is taken when its nearest point is nearer
    than ``|v|``. Where the feature is a face whose normal the search direction is (the
    nearest point inside it), that nearest point is the exact one: a cylinder's rim against
    a hull's face converges in one iteration instead of 5-6."""
    if m < 2:
        return 0
    in_a, in_b = _among(LA, m, la), _among(LB, m, lb)
    if in_a and not in_b:
        return 1
    if in_b and not in_a:
        return 2
    return 0


@njit(cache=True, inline="always")
def _edge_to_solid(E, kind, s, R, t, out):
    """The point of the segment ``E[0] E[1]`` (world, [m]) nearest a box or a cylinder
    (``kind``, sizes ``s``, pose ``R``, ``t``): its parameter ``u`` in [0, 1] returned, the
    solid's nearest point into ``out`` (3,); -1 when the two touch (closer than ``NEAR``).

    ``f(u) = |e(u) - P(e(u))|`` (``P``: the solid's nearest point, ``_point_solid``) is the
    distance of a convex set to the points of a segment, a convex function of ``u``; its
    derivative ``f'(u) = n(u) . (E[1] - E[0])`` (``n``: the unit vector from ``P`` to
    ``e``) is nondecreasing, so its root is bracketed by the ends' signs and found by the
    Illinois variant of regula falsi (superlinear; bisection's halving as the fallback),
    to ``|f'| <= 1e-15`` m or a bracket of ``1e-13``. ``_gjk`` uses it where a simplex is
    an edge of one shape and a point of a curved one, on which GJK creeps (its rate
    ``r / (r + d)`` per iteration for a rim of radius ``r`` at distance ``d``)."""
    ux, uy, uz = E[1, 0] - E[0, 0], E[1, 1] - E[0, 1], E[1, 2] - E[0, 2]
    s2 = -1.0 if kind == CYLINDER else s[2]
    lo, hi, glo, ghi = 0.0, 1.0, 0.0, 0.0
    u = 0.0
    side = 0  # Illinois: the end kept twice in a row gets its value halved
    for k in range(64):
        if k == 1:
            u = 1.0
        elif k >= 2:
            u = (lo * ghi - hi * glo) / (ghi - glo)
            if not lo < u < hi:
                u = 0.5 * (lo + hi)
        ex, ey, ez = E[0, 0] + u * ux, E[0, 1] + u * uy, E[0, 2] + u * uz
        d = _point_solid(ex, ey, ez, s[0], s[1], s2, R, t, out)
        if not d >= NEAR:
            return -1.0
        g = ((ex - out[0]) * ux + (ey - out[1]) * uy + (ez - out[2]) * uz) / d
        if k == 0:
            if g >= 0.0:
                return 0.0
            glo = g
            continue
        if k == 1:
            if g <= 0.0:
                return 1.0
            ghi = g
            continue
        if abs(g) <= 1e-15 or hi - lo <= 1e-13:
            return u
        if g < 0.0:
            lo, glo = u, g
            if side == -1:
                ghi *= 0.5
            side = -1
        else:
            hi, ghi = u, g
            if side == 1:
                glo *= 0.5
            side = 1
    return u


@njit(cache=True, inline="always")
def _gjk(ka, sa, Ra, ta, Va, Na, Ia, kb, sb, Rb, tb, Vb, Nb, Ib, p_a, p_b, guess):
    """GJK (Gilbert, Johnson, Keerthi 1988) on the two shapes' cores: their distance and
    nearest points into ``p_a``, ``p_b``; NaN when they touch (closer than ``NEAR``), when
    the simplex degenerates, after ``GJK_MAX_ITER`` iterations, or when rounding stops the
    progress with the distance known to worse than ``GJK_STALL_GAP``. It stops when the upper
    bound ``|v|`` and the best lower bound ``v.w / |v|`` seen so far are within ``GJK_GAP``
    (and returns ``|v|``); after a stall within ``GJK_STALL_GAP``, it returns that lower
    bound, so the distance is never overstated. ``guess`` (5,): the search
    direction to start from (the last call's ``v = p_a - p_b`` of the same pair: temporal
    coherence; zeros: the centres' line) and the hulls' last support vertices, written
    back. A ``guess`` of ``GUESS_WIDTH`` also keeps the last call's simplex (its support
    points in the two shapes' frames, ``G_SIMPLEX`` of them): the next call starts from those
    points at the new poses (points of the two cores, so a valid simplex of ``A - B``),
    and where the nearest features did not change the first support already closes the gap
    (1 iteration instead of 4-6 on the presets' hulls). The stopping rule is the same (the
    duality gap under ``GJK_GAP``), so the result is as exact; a simplex that degenerated
    at the new poses (weights not a partition of 1) falls back to the cold start, and so does
    a warm start that gave no distance (a large motion can leave the last simplex a poor
    start): a warm start never hands coal a pair the cold start computes.

    Where A's feature still supports it and B's point moved (a curved side's), the simplex
    with B's point moved for all of A's points is tried before appending (``_one_point_side``;
    B's point the solid's nearest to an edge of A's for a box or a cylinder,
    ``_edge_to_solid``), and kept only when it is nearer: every simplex is made of points of
    A - B, ``|v|`` falls at every iteration, and a new ``|v|`` within ``GJK_GAP`` of the best
    lower bound stops it, so the result is as exact."""
    # the scratch arrays, zeros on the stack (_stack_f64: no reference counts, no allocation)
    S = carray(_stack_f64(12), (4, 3))   # the simplex, points of A - B
    SA = carray(_stack_f64(12), (4, 3))  # their points on A
    SB = carray(_stack_f64(12), (4, 3))  # and on B
    lam = carray(_stack_f64(4), (4,))
    tmp = carray(_stack_f64(4), (4,))
    wa = carray(_stack_f64(3), (3,))
    wb = carray(_stack_f64(3), (3,))
    LA = carray(_stack_f64(12), (4, 3))  # the simplex's points in a's frame
    LB = carray(_stack_f64(12), (4, 3))  # and in b's
    la = carray(_stack_f64(3), (3,))
    lb = carray(_stack_f64(3), (3,))
    pe = carray(_stack_f64(3), (3,))  # an edge's nearest point of a solid, world
    pl = carray(_stack_f64(3), (3,))  # and in its frame
    K = carray(_stack_f64(60), (5, 4, 3))  # a copy of the simplex's rows (S, SA, SB, LA, LB)
    warm = guess.shape[0] >= GUESS_WIDTH
    converged = False
    vx = vy = vz = vv = 0.0
    m = 0
    for attempt in range(2):
        m = int(guess[G_SIMPLEX]) if warm and attempt == 0 else 0
        started_warm = False
        vv = 0.0
        if 0 < m <= 3:  # the last simplex at the new poses: usually converged at once
            for i in range(m):
                for c in range(3):
                    LA[i, c] = guess[G_LOCAL_A + 3 * i + c]
                    LB[i, c] = guess[G_LOCAL_B + 3 * i + c]
                for r in range(3):
                    SA[i, r] = (Ra[r, 0] * LA[i, 0] + Ra[r, 1] * LA[i, 1] + Ra[r, 2] * LA[i, 2]
                                + ta[r])
                    SB[i, r] = (Rb[r, 0] * LB[i, 0] + Rb[r, 1] * LB[i, 1] + Rb[r, 2] * LB[i, 2]
                                + tb[r])
                    S[i, r] = SA[i, r] - SB[i, r]
            for i in range(4):
                lam[i] = 0.0
            m = _closest_on_simplex(S, m, lam, tmp)
            total = 0.0
            for i in range(m):
                if not lam[i] >= 0.0:  # (NaN: a degenerate simplex)
                    m = -1
                else:
                    total += lam[i]
            if m > 0 and abs(total - 1.0) < 1e-9:
                m = _keep_weighted(S, SA, SB, LA, LB, lam, m)
                vx = vy = vz = 0.0
                for i in range(m):
                    vx += lam[i] * S[i, 0]
                    vy += lam[i] * S[i, 1]
                    vz += lam[i] * S[i, 2]
                vv = vx * vx + vy * vy + vz * vz
            started_warm = vv > 0.0
        cold = not started_warm
        if cold:  # cold: the difference of the support points along the last direction,
            for i in range(4):  # or the centres' line (the loop's first pass)
                lam[i] = 0.0
            vx, vy, vz = guess[0], guess[1], guess[2]
            if not vx * vx + vy * vy + vz * vz > 0.0:
                vx, vy, vz = ta[0] - tb[0], ta[1] - tb[1], ta[2] - tb[2]
            if vx * vx + vy * vy + vz * vz == 0.0:
                vx = 1.0
        touch = False  # closer than NEAR, or the origin inside the simplex: coal's
        low = -math.inf  # the best lower bound of the distance so far
        stalled = False  # rounding stopped the progress first
        iterations = 0
        while iterations < GJK_MAX_ITER:
            if not cold and vv < NEAR * NEAR:
                touch = True
                break
            # (the only two call sites of _support: its code compiled twice, not four times)
            _support(ka, sa, Ra, ta, Va, Na, Ia, -vx, -vy, -vz, wa, 0, guess, 3, la)
            _support(kb, sb, Rb, tb, Vb, Nb, Ib, vx, vy, vz, wb, 0, guess, 4, lb)
            if cold:  # the simplex's first point
                for c in range(3):
                    SA[0, c], SB[0, c] = wa[c], wb[c]
                    LA[0, c], LB[0, c] = la[c], lb[c]
                    S[0, c] = wa[c] - wb[c]
                m = 1
                vx, vy, vz = S[0, 0], S[0, 1], S[0, 2]
                vv = vx * vx + vy * vy + vz * vz
                lam[0] = 1.0
                cold = False
                continue
            iterations += 1
            wx, wy, wz = wa[0] - wb[0], wa[1] - wb[1], wa[2] - wb[2]
            # |v| is an upper bound of the distance, v.w / |v| a lower one (the plane normal
            # to v through w separates the shapes' cores), and so is the best of those seen:
            # stop when |v| and the best lower bound meet
            nv = math.sqrt(vv)
            below = (vx * wx + vy * wy + vz * wz) / nv
            if below > low:
                low = below
            if nv - low <= GJK_GAP:
                converged = True
                break
            repeat = False
            for i in range(m):
                if S[i, 0] == wx and S[i, 1] == wy and S[i, 2] == wz:
                    repeat = True
            if repeat or m == 4:  # (no progress to rounding, with the gap still open)
                stalled = True
                converged = nv - low <= GJK_STALL_GAP
                break
            # the simplex before this iteration (its first m rows and weights), kept for a way
            # back; one side's point replaced (``_one_point_side``) or w appended
            m_old = m
            l0, l1, l2, l3 = lam[0], lam[1], lam[2], lam[3]
            side = _one_point_side(LA, LB, la, lb, m)
            if side != 0:
                for i in range(m):
                    for c in range(3):
                        K[0, i, c], K[1, i, c], K[2, i, c] = S[i, c], SA[i, c], SB[i, c]
                        K[3, i, c], K[4, i, c] = LA[i, c], LB[i, c]
            progress = False
            for trial in range(2 if side != 0 else 1):  # (one call site of _closest_on_simplex)
                if trial == 0 and side != 0:  # the lone side's point moved to its support,
                    # the other side's points once each (their feature)
                    lo, wo = (3, 1) if side == 1 else (4, 2)  # the other side's rows in K
                    mt = 0
                    for i in range(m_old):
                        if _among(K[lo], i, K[lo, i]):  # (its point is kept once)
                            continue
                        for c in range(3):
                            if side == 1:
                                SA[mt, c], LA[mt, c] = K[wo, i, c], K[lo, i, c]
                                SB[mt, c], LB[mt, c] = wb[c], lb[c]
                            else:
                                SB[mt, c], LB[mt, c] = K[wo, i, c], K[lo, i, c]
                                SA[mt, c], LA[mt, c] = wa[c], la[c]
                            S[mt, c] = SA[mt, c] - SB[mt, c]
                        mt += 1
                    # an edge against a box's or cylinder's point: that point the solid's
                    # nearest to the edge (``_edge_to_solid``), not the support along v
                    kl = kb if side == 1 else ka
                    if mt == 2 and (kl == CYLINDER or kl == BOX):
                        E = SA if side == 1 else SB
                        Rl, tl = (Rb, tb) if side == 1 else (Ra, ta)
                        if _edge_to_solid(E, kl, sb if side == 1 else sa, Rl, tl, pe) >= 0.0:
                            for r in range(3):  # its point in the solid's frame, R^T (p - t)
                                pl[r] = (Rl[0, r] * (pe[0] - tl[0]) + Rl[1, r] * (pe[1] - tl[1])
                                         + Rl[2, r] * (pe[2] - tl[2]))
                            for i in range(2):
                                for c in range(3):
                                    if side == 1:
                                        SB[i, c], LB[i, c] = pe[c], pl[c]
                                    else:
                                        SA[i, c], LA[i, c] = pe[c], pl[c]
                                    S[i, c] = SA[i, c] - SB[i, c]
                else:
                    if side != 0:  # the replacement made no progress: the rows back, w appended
                        for i in range(m_old):
                            for c in range(3):
                                S[i, c], SA[i, c], SB[i, c] = K[0, i, c], K[1, i, c], K[2, i, c]
                                LA[i, c], LB[i, c] = K[3, i, c], K[4, i, c]
                    S[m_old, 0], S[m_old, 1], S[m_old, 2] = wx, wy, wz
                    for c in range(3):
                        SA[m_old, c], SB[m_old, c] = wa[c], wb[c]
                        LA[m_old, c], LB[m_old, c] = la[c], lb[c]
                    mt = m_old + 1
                for i in range(4):
                    lam[i] = 0.0
                if _closest_on_simplex(S, mt, lam, tmp) < 0:
                    touch = True
                    break
                nx = ny = nz = 0.0
                for i in range(mt):
                    nx += lam[i] * S[i, 0]
                    ny += lam[i] * S[i, 1]
                    nz += lam[i] * S[i, 2]
                nn = nx * nx + ny * ny + nz * nz
                if nn < vv:
                    progress = True
                    m = mt
                    break
                lam[0], lam[1], lam[2], lam[3] = l0, l1, l2, l3
            if touch:
                break
            if not progress:  # no progress (rounding, or a degenerate simplex): back to the
                # simplex before w, whose point |v| is the nearer one and which the witness
                # points are then of (its rows are intact: w went after them); kept when |v|
                # is within GJK_STALL_GAP of the bound
                stalled = True
                m = m_old
                converged = nv - low <= GJK_STALL_GAP
                break
            m = _keep_weighted(S, SA, SB, LA, LB, lam, m)  # (in order)
            vx, vy, vz, vv = nx, ny, nz, nn
            if math.sqrt(vv) - low <= GJK_GAP:  # the new |v| already meets the lower bound
                converged = True
                break
        if converged or not started_warm:
            if touch:
                return math.nan
            break
        for i in range(5):  # a warm start that gave no distance: once more, cold (from the
            guess[i] = 0.0  # centres' line, as a pair's first call)
    if not converged:
        guess[0] = guess[1] = guess[2] = 0.0
        if warm:
            guess[G_SIMPLEX] = 0.0
        return math.nan
    guess[0], guess[1], guess[2] = vx, vy, vz
    if warm:  # the simplex, in the shapes' frames, for the pair's next call
        guess[G_SIMPLEX] = m if m <= 3 else 0
        for i in range(min(m, 3)):
            for c in range(3):
                guess[G_LOCAL_A + 3 * i + c] = LA[i, c]
                guess[G_LOCAL_B + 3 * i + c] = LB[i, c]
    for c in range(3):
        x = y = 0.0
        for i in range(m):
            x += lam[i] * SA[i, c]
            y += lam[i] * SB[i, c]
        p_a[c], p_b[c] = x, y
    return low if stalled else math.sqrt(vv)  # (a stall: its lower bound, never above d)


@njit(float64(_RV, _RV, _RM, _RV, _V), cache=True)
def point_to_solid(p, s, R, t, out):
    """Distance [m] of the world point ``p`` (3,) to the solid box (``s``: its half sides) or
    cylinder (``s = (radius, half length, -1)``: ``s[2] < 0`` marks the cylinder) posed at
    ``(R, t)``; its nearest point into ``out`` (3,). 0 (and ``out = p``) when ``p`` is inside."""
    return _point_solid(p[0], p[1], p[2], s[0], s[1], s[2], R, t, out)


@njit(cache=True, inline="always")
def _swap_guess(guess):
    """A pair's warm start for the pair taken the other way round (b first): the direction
    negated, the hulls' support vertices and the simplex's two frames exchanged."""
    g0, g1, g2, g3, g4 = guess[0], guess[1], guess[2], guess[3], guess[4]
    guess[0], guess[1], guess[2], guess[3], guess[4] = -g0, -g1, -g2, g4, g3
    if guess.shape[0] >= GUESS_WIDTH:
        for i in range(12):
            x = guess[G_LOCAL_A + i]
            guess[G_LOCAL_A + i] = guess[G_LOCAL_B + i]
            guess[G_LOCAL_B + i] = x


@njit(cache=True, inline="always")
def _ordered_inline(kind_a, s_a, R_a, t_a, V_a, N_a, I_a, kind_b, s_b, R_b, t_b, V_b, N_b, I_b,
                    p_a, p_b, guess):
    """:func:`shape_distance` with a sphere, if any, first (``_ordered``'s body: inlined into
    the one compiled unit that computes the collision kernels' pairs,
    ``collision_pairs.narrow_pair``, whose call passes 8 arguments instead of 17)."""
    if kind_a == SPHERE and kind_b != HULL:
        return _sphere_first(kind_a, s_a, R_a, t_a, kind_b, s_b, R_b, t_b, p_a, p_b)
    if kind_a == CAPSULE and kind_b == CAPSULE:
        return _capsules(s_a, R_a, t_a, s_b, R_b, t_b, p_a, p_b)
    swap = kind_a == BOX and (kind_b == CAPSULE or kind_b == CYLINDER)
    if swap or ((kind_a == CAPSULE or kind_a == CYLINDER) and kind_b == BOX):
        k1, s1, R1, t1, s2, R2, t2, q1, q2 = kind_a, s_a, R_a, t_a, s_b, R_b, t_b, p_a, p_b
        if swap:  # the box second (one call site: the code compiled once)
            k1, s1, R1, t1, s2, R2, t2, q1, q2 = kind_b, s_b, R_b, t_b, s_a, R_a, t_a, p_b, p_a
        d = _segment_box(k1, s1, R1, t1, s2, R2, t2, q1, q2)
        if d == d:
            return d
    # GJK on the cores (a sphere's centre, a capsule's segment), then the radii
    ra = s_a[0] if kind_a == SPHERE or kind_a == CAPSULE else 0.0
    rb = s_b[0] if kind_b == SPHERE or kind_b == CAPSULE else 0.0
    core = _gjk(kind_a, s_a, R_a, t_a, V_a, N_a, I_a, kind_b, s_b, R_b, t_b, V_b, N_b, I_b,
                p_a, p_b, guess)
    if not core - ra - rb > NEAR:
        return math.nan
    if ra == 0.0 and rb == 0.0:
        return core
    return _unit_and_offset(p_a[0], p_a[1], p_a[2], p_b[0], p_b[1], p_b[2], ra, rb, p_a, p_b)


@njit(cache=True, inline="always")
def _shape_distance_inline(kind_a, s_a, R_a, t_a, V_a, N_a, I_a, kind_b, s_b, R_b, t_b, V_b,
                           N_b, I_b, p_a, p_b, guess):
    """``_shape_distance`` with ``_ordered``'s body inlined once (one call site: the pair
    taken the other way round when ``b`` is the sphere, the outputs swapped back)."""
    if kind_a == OTHER or kind_b == OTHER:
        return math.nan
    swap = kind_b == SPHERE and kind_a != SPHERE  # the sphere first
    k1, s1, R1, t1, V1, N1, I1, q1 = kind_a, s_a, R_a, t_a, V_a, N_a, I_a, p_a
    k2, s2, R2, t2, V2, N2, I2, q2 = kind_b, s_b, R_b, t_b, V_b, N_b, I_b, p_b
    if swap:
        k1, s1, R1, t1, V1, N1, I1, q1 = kind_b, s_b, R_b, t_b, V_b, N_b, I_b, p_b
        k2, s2, R2, t2, V2, N2, I2, q2 = kind_a, s_a, R_a, t_a, V_a, N_a, I_a, p_a
        _swap_guess(guess)
    d = _ordered_inline(k1, s1, R1, t1, V1, N1, I1, k2, s2, R2, t2, V2, N2, I2, q1, q2, guess)
    if swap:
        _swap_guess(guess)
    return d


def _shape_distance_body(kind_a, s_a, R_a, t_a, V_a, N_a, I_a, kind_b, s_b, R_b, t_b, V_b,
                         N_b, I_b, p_a, p_b, guess):
    """:func:`shape_distance`'s compiled body."""
    return _shape_distance_inline(kind_a, s_a, R_a, t_a, V_a, N_a, I_a, kind_b, s_b, R_b, t_b,
                                  V_b, N_b, I_b, p_a, p_b, guess)


_SHAPE_DISTANCE_SIGNATURE = float64(int64, _RV, _RM, _RV, _RM, _RI, _RI, int64, _RV, _RM, _RV,
                                    _RM, _RI, _RI, _V, _V, _V)
_shape_distance_compiled = None


def shape_distance(kind_a: int, s_a, R_a, t_a, V_a, N_a, I_a, kind_b: int, s_b, R_b, t_b, V_b,
                   N_b, I_b, p_a, p_b, guess) -> float:
    """Distance [m] between shape ``a`` (kind, sizes (3,), pose ``R`` (3, 3), ``t`` (3,);
    for a ``HULL`` its vertices ``V`` (V, 3) [m, in its frame] and optionally its edge graph:
    ``N`` (V + 1,) offsets into ``I``, the vertices' neighbours (else empty arrays: every
    vertex is tried)) and shape ``b``; the witness points into ``p_a``, ``p_b`` (3,) [m,
    world]. NaN where the module doc says coal answers (a kind it does not know, closer than
    ``NEAR``, parallel capsules, GJK not converged). ``guess`` (5,) or (``GUESS_WIDTH``,): GJK's
    warm start for the pair (the last direction and support vertices, and with the wider one
    the last simplex; read and written; zeros: none).

    The same computation as the collision kernels' (``collision_pairs._narrow``, where GJK is
    inlined into the one compiled unit that computes their pairs: a call with 17 arguments
    there cost a pressed crossing step a fifth of its time). This entry point for Python
    (the tests, a user's script) is compiled at its first call, with one signature for arrays
    of any strides, and cached on disk: compiled at import it would be a second copy of GJK
    for every run, 85 s of CPU on the first import."""
    global _shape_distance_compiled
    if _shape_distance_compiled is None:
        _shape_distance_compiled = njit(_SHAPE_DISTANCE_SIGNATURE, cache=True)(
            _shape_distance_body)
    return _shape_distance_compiled(kind_a, s_a, R_a, t_a, V_a, N_a, I_a, kind_b, s_b, R_b, t_b,
                                    V_b, N_b, I_b, p_a, p_b, guess)


@njit(void(_RM, _RV, _RI2, _V), cache=True)
def sphere_lower_bounds(centres, radii, pairs, out):
    """The broad phase (module doc): ``out[k] = |c_a - c_b| - r_a - r_b`` [m] for each pair
    ``k`` of ``pairs`` (P, 2) (indices into ``centres`` (G, 3) [m] and ``radii`` (G,) [m]),
    a lower bound of the distance between any two solids held by the two spheres."""
    for k in range(pairs.shape[0]):
        a, b = pairs[k, 0], pairs[k, 1]
        ex = centres[a, 0] - centres[b, 0]
        ey = centres[a, 1] - centres[b, 1]
        ez = centres[a, 2] - centres[b, 2]
        out[k] = math.sqrt(ex * ex + ey * ey + ez * ez) - radii[a] - radii[b]


@njit(cache=True, inline="always")
def rigid_motion_bound(w0, w1, r):
    """How far [m] any point within ``r`` [m] of a frame's origin moves when the frame goes
    from pose ``w0`` to pose ``w1`` (each (12,): the rotation ``R`` row-major, then the
    translation ``t`` [m]): ``|t1 - t0| + r ||R1 - R0||_F``.

    *Proof.* A point fixed in the frame, ``x = R p + t`` with ``|p| <= r``, moves by
    ``(R1 - R0) p + (t1 - t0)``, whose norm is at most ``||R1 - R0||_2 |p| + |t1 - t0|``, and
    the spectral norm is at most the Frobenius norm. It holds for any two matrices, so the
    rotations' rounding (``~1e-16``) does not break it; the differences are formed entry by
    entry (no cancellation of a trace). For two rotations apart by the angle ``theta`` it is
    ``sqrt(2)`` times the exact ``2 sin(theta / 2) r`` in its rotation term. On the Baxter
    crossing's pressed steps it is a fifteenth of the reach bound ``R_g |q - q_prev|`` (which
    must hold for every posture) at the median, 0.2 % to 62 % from the 10th to the 90th
    percentile."""
    ex, ey, ez = w1[9] - w0[9], w1[10] - w0[10], w1[11] - w0[11]
    f = 0.0
    for i in range(9):
        e = w1[i] - w0[i]
        f += e * e
    return math.sqrt(ex * ex + ey * ey + ez * ez) + r * math.sqrt(f)


__all__ = ["SPHERE", "CAPSULE", "CYLINDER", "BOX", "HULL", "OTHER", "NEAR", "PARALLEL",
           "GUESS_WIDTH", "shape_distance", "point_to_solid", "sphere_lower_bounds",
           "rigid_motion_bound"]

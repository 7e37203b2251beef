"""The collision rows' compiled path (issue 31): the primitive and convex-hull distances of
``mgddf_pin.maths.distances`` against coal's on every shipped robot's collision model, the
rows' gradients against Pinocchio's joint Jacobians, and the broad phase's skip (it never
skips a pair inside ``d_i``), tried on random postures and jumps (hypothesis).

Real parts: the presets' URDFs with Pinocchio and coal, no mocks. Nothing here is timed (the
speed is ``mgddf bench --collision``'s)."""

from __future__ import annotations

import math
from functools import cache

import numpy as np
import pinocchio as pin
import pytest
from hypothesis import HealthCheck, example, given, settings
from hypothesis import strategies as st

from mgddf_pin.io.taskfile import load_task, parse_task
from mgddf_pin.maths import distances as D
from mgddf_pin.model.robot import ROBOTS_DIR
from mgddf_pin.step.compiled import collision_pairs as K
from mgddf_pin.step.limits.collision import CollisionLimit, CollisionModel

# every robot a collision test uses (test_collision_guarantee.ROBOTS): capsules, spheres,
# cylinders, boxes, convex hulls
ROBOTS = {
    "humanoid": None,
    "baxter": {"name": "baxter"},
    "talos": {"name": "talos"},
    "romeo": {"name": "romeo"},
    "pr2": {"name": "pr2", "left_frame": "l_gripper_palm_link",
            "right_frame": "r_gripper_palm_link"},
    "icub_reduced": {"name": "icub_reduced", "left_frame": "l_hand", "right_frame": "r_hand"},
}
TIGHT = 1e-12  # [m] coal's GJK tolerance for the reference distances
TOL = 1e-9     # [m] the distances agree to this


@cache
def _setup(name: str):
    if ROBOTS[name] is None:
        return load_task(ROBOTS_DIR / "hands_cross.toml").setup()
    return parse_task({"robot": dict(ROBOTS[name]), "trajectory": {
        "kind": "waypoints", "times": [1.0], "left": [[0.0, 0.0, 0.0]],
        "right": [[0.0, 0.0, 0.0]]}}, ROBOTS_DIR).setup()


def _postures(robot, count: int, seed: int) -> np.ndarray:
    rng = np.random.default_rng(seed)
    lo, hi = np.maximum(robot.q_min, -np.pi), np.minimum(robot.q_max, np.pi)  # (continuous)
    return lo + (hi - lo) * rng.random((count, robot.n))


def _ours(cm: CollisionModel, gd, p: int, guess: np.ndarray | None = None):
    """Our distance and witness points of geometry pair ``p`` at the placements of ``gd``
    (GJK warm-started from ``guess``, read and written; default: a cold start)."""
    T, V = cm.shapes, cm.hull_vertices
    a, b = (int(x) for x in cm.all_pairs[p])
    pa, pb = np.zeros(3), np.zeros(3)
    args = []
    for g in (a, b):
        M, row = gd.oMg[g], T[g]
        v0, v1, p0 = int(row[K.G_V0]), int(row[K.G_V1]), int(row[K.G_P0])
        ptr = cm.hull_offsets[p0:p0 + v1 - v0 + 1] if p0 >= 0 and v1 > v0 else np.zeros(0, int)
        args += [int(row[K.G_KIND]), row[K.G_S:K.G_S + 3], np.ascontiguousarray(M.rotation),
                 M.translation, V[v0:v1], ptr,
                 cm.hull_neighbours[int(row[K.G_I0]):int(row[K.G_I1])]]
    d = D.shape_distance(*args, pa, pb, np.zeros(5) if guess is None else guess)
    return d, pa, pb


@pytest.mark.parametrize("name", list(ROBOTS))
def test_distances_are_coals(name):
    """On random postures, every pair the compiled kernels compute has coal's distance to
    1e-9 m (coal with its GJK tightened to 1e-12 m, where coal's result at the controller's
    1e-9 m agrees with it to 1e-8 m: coal converged), and every pair it hands back (NaN) is
    one it says it hands back; at least 60% of the far pairs are the kernels'."""
    s = _setup(name)
    robot = s.robot
    cm = CollisionModel(robot)
    gm = cm.geom_model
    gd_loose = pin.GeometryData(gm)
    for req in gd_loose.distanceRequests:
        req.gjk_tolerance = 1e-9
    gd = pin.GeometryData(gm)
    for req in gd.distanceRequests:
        req.gjk_tolerance = TIGHT
    data = robot.model.createData()
    ours = coal = far = 0
    worst = 0.0
    for q in _postures(robot, 8, 1):
        pin.forwardKinematics(robot.model, data, robot.configuration(q))
        pin.updateGeometryPlacements(robot.model, data, gm, gd)
        pin.updateGeometryPlacements(robot.model, data, gm, gd_loose)
        for p in range(len(cm.all_pairs)):
            d, pa, pb = _ours(cm, gd, p)
            ref = pin.computeDistance(gm, gd, p)
            if ref.min_distance > 1e-3:
                far += 1
            if np.isnan(d):
                coal += 1
                continue
            ours += 1
            assert d > D.NEAR
            # the witness points are d apart; after a GJK stall (D.GJK_STALL_GAP) d is the
            # lower bound, at most that much closer
            assert -1e-12 <= np.linalg.norm(pb - pa) - d <= D.GJK_STALL_GAP
            loose = pin.computeDistance(gm, gd_loose, p).min_distance
            if abs(loose - ref.min_distance) > 1e-8 or ref.min_distance <= -1.0:
                continue  # coal's tight GJK did not converge here: no reference
            err = abs(d - ref.min_distance)
            worst = max(worst, err)
            assert err <= TOL, (cm.geometry_names[int(cm.all_pairs[p][0])],
                                cm.geometry_names[int(cm.all_pairs[p][1])], d,
                                ref.min_distance)
    assert ours >= 0.6 * far, (ours, coal, far)


# two postures of the Baxter crossing (``mgddf bench --collision``) where the damper holds an
# upper elbow's cylinder at d_s = 10 mm from the torso's hull
CROSSING_POSTURES = np.array([
    [-4.4457359200542867e-01, -4.3215686130962666e-01, -3.4313226480175024e-01,
     1.7815905378724319e+00, -5.8055259709408807e-02, 2.9349370421778870e-01, 0.0,
     4.6271269522229941e-01, -3.5862745931925144e-01, 3.2573191407404706e-01,
     1.7363550324417811e+00, 5.1206054271494848e-02, 2.5236213869240520e-01, 0.0],
    [-4.2800286381091923e-01, -4.7944191841977762e-01, -2.3536672111224377e-01,
     1.8094226366683346e+00, -4.0078989584397443e-02, 3.1305889910533158e-01, 0.0,
     4.4151451537412739e-01, -4.2811166149520224e-01, 2.2370432872194454e-01,
     1.7788551871629061e+00, 3.6184134878898669e-02, 2.8394912451550780e-01, 0.0]])


# a PR2 posture (``_postures(robot, 60, 7)[34]``) where GJK between the torso lift link's hull
# and the left upper arm's (two hulls) stalls by rounding 9e-11 m below coal's distance
PR2_STALL_POSTURE = np.array([
    1.31841306, 0.59685028, 0.8579494, -1.89537931, -1.30286852, -1.48062096, -0.43514247,
    0.7117781, 0.15326447, -1.37820576, -1.45864094, 0.51162558, -0.10910037, 2.44461709])


@pytest.mark.parametrize("name, postures, stalling", [
    ("baxter", CROSSING_POSTURES, set()),
    ("pr2", PR2_STALL_POSTURE[None], {"torso_lift_link_0", "l_upper_arm_link_0"})])
def test_gjk_stalled_by_rounding_gives_a_lower_bound_not_nan(name, postures, stalling):
    """Where rounding stops GJK's progress with its gap above ``GJK_GAP`` but within
    ``GJK_STALL_GAP``, the distance is its lower bound, not NaN (coal's). At the Baxter
    crossing's postures, an upper elbow's cylinder against the torso hull stalled so (1223
    pairs handed to coal in the crossing's 3000 steps, before ``GJK_STALL_GAP``); since
    ``_edge_to_solid`` moves the cylinder's point to the hull edge's nearest one, they
    converge, and every pair is the kernels' but those in contact. The PR2's two hulls still
    stall at ``PR2_STALL_POSTURE``: the stalled pair's distance (witness points further apart
    than it) is within 1e-10 m of coal's tight distance and never above it."""
    s = _setup(name)
    robot = s.robot
    cm = CollisionModel(robot)
    gm = cm.geom_model
    gd = pin.GeometryData(gm)
    for req in gd.distanceRequests:
        req.gjk_tolerance = TIGHT
    data = robot.model.createData()
    names = cm.geometry_names
    for q in postures:
        pin.forwardKinematics(robot.model, data, robot.configuration(q))
        pin.updateGeometryPlacements(robot.model, data, gm, gd)
        stalled = set()
        for p in range(len(cm.all_pairs)):
            d, pa, pb = _ours(cm, gd, p)
            if d != d:  # coal's: only pairs in contact (structural ones: torso|lower_shoulder)
                assert pin.computeDistance(gm, gd, p).min_distance <= D.NEAR, p
            elif np.linalg.norm(pb - pa) - d > 1e-13:
                ref = pin.computeDistance(gm, gd, p).min_distance
                assert ref - D.GJK_STALL_GAP <= d <= ref, (d, ref)
                stalled |= {names[int(i)] for i in cm.all_pairs[p]}
        assert stalling <= stalled, stalled


@settings(max_examples=18, deadline=None, derandomize=True,
          suppress_health_check=list(HealthCheck))
@given(name=st.sampled_from(["humanoid", "baxter", "talos", "pr2"]),
       seed=st.integers(0, 2**31 - 1), step=st.sampled_from([1e-4, 1e-3, 1e-2, 0.1, 1.0]))
# a stall whose new simplex point had grown 5e-9 m past the lower bound: its witness points
# were kept with it (found by CI)
@example(name="baxter", seed=152, step=1e-4)
def test_warm_started_distances_are_coals(name, seed, step):
    """GJK warm-started from each pair's last call (its direction, support vertices and
    simplex, ``GUESS_WIDTH``: what the collision limit keeps) along a random walk of postures
    (steps of ``step`` rad, from a control period's to arbitrary jumps): every distance the
    kernels compute is coal's to 1e-9 m, as cold-started ones are, and as many pairs are the
    kernels' as with a cold start (a warm start hands none more to coal)."""
    s = _setup(name)
    robot = s.robot
    cm = CollisionModel(robot)
    gm = cm.geom_model
    gd, gd_loose = pin.GeometryData(gm), pin.GeometryData(gm)
    for req in gd.distanceRequests:
        req.gjk_tolerance = TIGHT
    for req in gd_loose.distanceRequests:
        req.gjk_tolerance = 1e-9
    data = robot.model.createData()
    rng = np.random.default_rng(seed)
    guesses = np.zeros((len(cm.all_pairs), D.GUESS_WIDTH))
    q = _postures(robot, 1, seed % 1000)[0]
    warm_nan = cold_nan = checked = 0
    for _ in range(5):
        q = np.clip(q + step * rng.normal(0.0, 1.0, robot.n), robot.q_min, robot.q_max)
        pin.forwardKinematics(robot.model, data, robot.configuration(q))
        pin.updateGeometryPlacements(robot.model, data, gm, gd)
        pin.updateGeometryPlacements(robot.model, data, gm, gd_loose)
        for p in range(len(cm.all_pairs)):
            d, pa, pb = _ours(cm, gd, p, guesses[p])
            cold = _ours(cm, gd, p)[0]
            warm_nan += bool(np.isnan(d))
            cold_nan += bool(np.isnan(cold))
            if np.isnan(d):
                continue
            assert -1e-12 <= np.linalg.norm(pb - pa) - d <= D.GJK_STALL_GAP  # (a stall: d below)
            ref = pin.computeDistance(gm, gd, p).min_distance
            loose = pin.computeDistance(gm, gd_loose, p).min_distance
            if abs(loose - ref) > 1e-8 or ref <= -1.0:
                continue  # coal's tight GJK did not converge here: no reference
            assert abs(d - ref) <= TOL, (cm.geometry_names[int(cm.all_pairs[p][0])],
                                         cm.geometry_names[int(cm.all_pairs[p][1])], d, ref)
            checked += 1
    assert checked > 0
    assert warm_nan <= cold_nan


def test_closed_forms_have_coals_witness_points():
    """Spheres against spheres, cylinders and boxes (unique nearest points): coal's witness
    points to 1e-9 m."""
    s = _setup("humanoid")
    robot = s.robot
    cm = CollisionModel(robot)
    gm, gd = cm.geom_model, pin.GeometryData(cm.geom_model)
    data = robot.model.createData()
    kinds = cm.shapes[:, K.G_KIND].astype(int)
    checked = 0
    for q in _postures(robot, 10, 2):
        pin.forwardKinematics(robot.model, data, robot.configuration(q))
        pin.updateGeometryPlacements(robot.model, data, gm, gd)
        for p, (a, b) in enumerate(cm.all_pairs):
            if D.SPHERE not in (kinds[a], kinds[b]):
                continue
            d, pa, pb = _ours(cm, gd, p)
            if np.isnan(d):
                continue
            ref = pin.computeDistance(gm, gd, p)
            assert abs(d - ref.min_distance) <= TOL
            assert np.abs(pa - ref.getNearestPoint1()).max() <= TOL
            assert np.abs(pb - ref.getNearestPoint2()).max() <= TOL
            checked += 1
    assert checked > 200


@pytest.mark.parametrize("name", ["humanoid", "baxter", "talos"])
def test_rows_are_the_distance_gradients_of_pinocchios_jacobians(name):
    """Each damper row the limit writes is ``n^T (J_b(p_b) - J_a(p_a))`` with Pinocchio's
    LOCAL_WORLD_ALIGNED joint Jacobians shifted to the witness points (the former coal
    path's formula) to 1e-12 m/rad, and its bound is the damper's of the pair's distance."""
    s = _setup(name)
    robot = s.robot
    lim = CollisionLimit(CollisionModel(robot), influence=0.3, gain=1.0)
    lim.reset(s.q0, np.zeros(robot.n))
    m = robot.model
    checked = 0
    for q in s.q0 + np.random.default_rng(3).normal(0.0, 0.15, (4, robot.n)):
        robot.kinematics(q)
        C, lo = np.zeros((lim.rows, robot.n)), np.full(lim.rows, -1e30)
        lim.write(0.0, q, C, lo)
        due = lim._due_list
        for i in range(lim._m_in):
            j = int(lim._inside[i])
            k = int(due[j])
            r = lim._slot.get(k)
            if r is None:
                continue
            w = lim._W[j]
            d = w[K.W_D]
            pa, pb = w[K.W_PA:K.W_PA + 3], w[K.W_PB:K.W_PB + 3]
            n = (pb - pa) / d
            g = np.zeros(m.nv)
            for joint, sign, p in ((lim.model.joints[k][0], -1.0, pa),
                                   (lim.model.joints[k][1], 1.0, pb)):
                if joint == 0:
                    continue
                J = pin.getJointJacobian(m, robot.data, int(joint), pin.LOCAL_WORLD_ALIGNED)
                rr = p - robot.data.oMi[int(joint)].translation
                g += sign * (n @ J[:3] + np.cross(rr, n) @ J[3:])
            assert np.abs(C[r] - g).max() <= 1e-12 * max(1.0, np.abs(g).max())
            assert lo[r] == pytest.approx(-(d - 0.01 - 1e-6) / (0.3 - 0.01), abs=1e-12)
            checked += 1
    assert checked >= 4


@settings(max_examples=25, deadline=None, suppress_health_check=list(HealthCheck))
@given(name=st.sampled_from(["humanoid", "baxter"]), seed=st.integers(0, 2**31 - 1),
       jump=st.sampled_from([1e-4, 1e-3, 1e-2, 0.1, 1.0]))
def test_broad_phase_never_skips_a_pair_inside_the_influence_distance(name, seed, jump):
    """After a step at ``q`` and one at ``q + jump * noise`` (any motion: the bound uses the
    measured postures), every pair the broad phase skipped (not due) has coal's distance
    ``>= d_i`` and ``>= its lower bound``, up to coal's 1e-9 m (the claim of
    :mod:`mgddf_pin.step.compiled.collision_pairs`); every due pair it did not compute
    (more due pairs than rows) has at least as many computed pairs nearer than it as there
    are damper rows, so it could not have had a row (``due_pairs``' claim)."""
    s = _setup(name)
    robot = s.robot
    lim = _limit(name)
    rng = np.random.default_rng(seed)
    q1 = np.clip(s.q0 + rng.normal(0.0, 0.3, robot.n), robot.q_min, robot.q_max)
    q2 = np.clip(q1 + jump * rng.normal(0.0, 1.0, robot.n), robot.q_min, robot.q_max)
    lim.reset(s.q0, np.zeros(robot.n))
    C, lo = np.zeros((lim.rows, robot.n)), np.full(lim.rows, -1e30)
    for q in (q1, q2):
        robot.kinematics(q)
        lim.write(0.0, q, C, lo)
    cm = lim.model
    d = cm.distances(q2)  # coal, every kept pair
    due = set(lim._due_list[:lim._due_count].tolist())
    ranked = lim._skip[:int(lim._state[K.S_SKIPPED])]  # due, not computed: no row possible
    far = np.array([k for k in range(len(d)) if k not in due and k not in set(ranked)], int)
    if far.size:
        assert (d[far] >= lim.d_i - 1e-9).all()
        assert (d[far] >= lim._lower[far] - 1e-9).all()
    computed = np.array(sorted(due), int)
    for k in ranked.tolist():
        assert d[k] >= lim._lower[k] - 1e-9
        assert (d[computed] < d[k] + 1e-9).sum() >= lim.main_rows
    # every pair's lower bound is one (coal: 1e-9 m apart; a penetration depth: its EPA's
    # 1e-6 m, which two calls on one posture do not repeat to better than that)
    assert (d >= lim._lower - np.where(d > 0.0, 1e-8, 2e-6)).all()


@cache
def _limit(name: str) -> CollisionLimit:
    s = _setup(name)
    return CollisionLimit(CollisionModel(s.robot))


def test_sphere_lower_bounds_bound_the_distance():
    """The bounding spheres' bound is below every pair's distance (random postures)."""
    s = _setup("baxter")
    robot = s.robot
    cm = CollisionModel(robot)
    data = robot.model.createData()
    out = np.zeros(len(cm.all_pairs))
    for q in _postures(robot, 5, 4):
        pin.forwardKinematics(robot.model, data, robot.configuration(q))
        cm.placements(data)
        centres = np.array([cm.geom_data.oMg[g].translation for g in range(len(cm.radius))])
        D.sphere_lower_bounds(centres, cm.radius, cm.all_pairs.astype(np.int64), out)
        d = cm.distances(q, pairs=np.arange(len(cm.all_pairs)))
        assert (out <= d + 1e-12).all()


def _random_pose(rng, spread: float):
    """A pose (R, t) with a uniform random rotation and ``t`` in a ball of ``spread`` m."""
    quat = rng.normal(size=4)
    R = pin.Quaternion(*(quat / np.linalg.norm(quat))).toRotationMatrix()
    return np.ascontiguousarray(R), rng.normal(size=3) * spread


def _box_corners(half: np.ndarray) -> np.ndarray:
    signs = np.array([[x, y, z] for x in (-1, 1) for y in (-1, 1) for z in (-1, 1)], float)
    return np.ascontiguousarray(signs * half)


@settings(max_examples=150, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), cylinder=st.booleans(), hull_first=st.booleans(),
       step=st.sampled_from([1e-3, 1e-2, 0.1]))
def test_hull_edges_against_curved_and_boxed_solids_are_exact(seed, cylinder, hull_first, step):
    """GJK between a convex hull (a box's 8 corners, kind ``HULL``) and a cylinder or a box
    (kinds ``CYLINDER``, ``BOX``), warm-started along a random walk of poses (steps of
    ``step`` rad and ``step / 10`` m): where the hull's nearest feature is an edge or a face
    and the other's a point, ``_gjk`` moves the simplex's point to the solid's nearest one
    (``_edge_to_solid``, ``_one_point_side``). Each distance is the reference's to 1e-9 m:
    the cylinder's the closed form's against the same box as a ``BOX`` (``_segment_box``,
    itself coal's: ``test_segment_shapes_against_boxes_are_coals``), the box's coal's; the
    witness points lie ``d`` apart, on the two solids."""
    import coal

    rng = np.random.default_rng(seed)
    half = rng.uniform(0.02, 0.3, 3)
    corners = _box_corners(half)
    nidx = np.zeros(0, np.int64)
    none = np.zeros((0, 3))
    if cylinder:
        r, h = rng.uniform(0.01, 0.1), rng.uniform(0.01, 0.3)
        kind, size = D.CYLINDER, np.array([r, h, 0.0])
    else:
        kind, size = D.BOX, rng.uniform(0.02, 0.3, 3)
    Rh, th = _random_pose(rng, 0.05)
    Rs, ts = _random_pose(rng, 0.5)
    guess = np.zeros(D.GUESS_WIDTH)
    for _ in range(6):
        w = rng.normal(size=3) * step
        Rs = np.ascontiguousarray(pin.exp3(w) @ Rs)
        ts = ts + rng.normal(size=3) * step / 10
        hull = (D.HULL, np.zeros(3), Rh, th, corners, nidx, nidx)
        solid = (kind, size, Rs, ts, none, nidx, nidx)
        ph, ps = np.zeros(3), np.zeros(3)
        if hull_first:
            d = D.shape_distance(*hull, *solid, ph, ps, guess)
        else:
            d = D.shape_distance(*solid, *hull, ps, ph, guess)
        if cylinder:
            qa, qb, g0 = np.zeros(3), np.zeros(3), np.zeros(5)
            ref = D.shape_distance(kind, size, Rs, ts, none, nidx, nidx, D.BOX, half, Rh, th,
                                   none, nidx, nidx, qa, qb, g0)
            if g0.any() or np.isnan(ref):
                continue  # (the closed form handed this pose to GJK: no reference)
        else:
            req, res = coal.DistanceRequest(), coal.DistanceResult()
            req.gjk_tolerance = TIGHT
            coal.distance(coal.Box(*(2 * size)), coal.Transform3s(Rs, ts),
                          coal.Box(*(2 * half)), coal.Transform3s(Rh, th), req, res)
            ref = res.min_distance
        if ref <= D.NEAR + TOL:
            continue  # (in contact: coal's)
        assert not np.isnan(d), ref
        assert abs(d - ref) <= TOL, (d, ref)
        assert -1e-12 <= np.linalg.norm(ph - ps) - d <= D.GJK_STALL_GAP
        uh = Rh.T @ (ph - th)
        assert (np.abs(uh) <= half + 1e-12).all()
        us = Rs.T @ (ps - ts)
        if cylinder:
            assert np.hypot(us[0], us[1]) <= size[0] + 1e-12 and abs(us[2]) <= size[1] + 1e-12
        else:
            assert (np.abs(us) <= size + 1e-12).all()


@settings(max_examples=300, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), cylinder=st.booleans(), box_first=st.booleans())
def test_segment_shapes_against_boxes_are_coals(seed, cylinder, box_first):
    """Capsules and cylinders against boxes, in closed form (``distances._segment_box``): on
    random shapes and poses, coal's distance to 1e-9 m, witness points on the two solids
    ``d`` apart; a cylinder handed back (NaN) only when its segment is nearest the box at an
    end at a cap's edge or corner (GJK's) or closer than NEAR."""
    import coal

    rng = np.random.default_rng(seed)
    half = rng.uniform(0.02, 0.3, 3)
    r, h = rng.uniform(0.01, 0.1), rng.uniform(0.01, 0.3)
    Rb, tb = _random_pose(rng, 0.05)
    Ra, ta = _random_pose(rng, 0.5)
    kind = D.CYLINDER if cylinder else D.CAPSULE
    sa, sb = np.array([r, h, 0.0]), half.copy()
    none, nidx = np.zeros((0, 3)), np.zeros(0, np.int64)
    pa, pb, guess = np.zeros(3), np.zeros(3), np.zeros(5)
    A = (kind, sa, Ra, ta, none, nidx, nidx)
    B = (D.BOX, sb, Rb, tb, none, nidx, nidx)
    if box_first:
        d = D.shape_distance(*B, *A, pb, pa, guess)
    else:
        d = D.shape_distance(*A, *B, pa, pb, guess)
    if guess.any():  # GJK's answer (a cap's edge or corner): test_distances_are_coals' (coal's
        return  # own cylinders are off by up to 2e-7 m on some of these: measured)
    shape = coal.Cylinder(r, 2 * h) if cylinder else coal.Capsule(r, 2 * h)
    req, res = coal.DistanceRequest(), coal.DistanceResult()
    req.gjk_tolerance = TIGHT
    coal.distance(shape, coal.Transform3s(Ra, ta), coal.Box(*(2 * half)),
                  coal.Transform3s(Rb, tb), req, res)
    ref = res.min_distance
    if np.isnan(d):  # a capsule only in contact; a cylinder also at its segment's ends
        assert cylinder or ref <= D.NEAR + TOL, ref
        return
    assert abs(d - ref) <= TOL, (d, ref)
    assert abs(np.linalg.norm(pa - pb) - d) <= 1e-12
    # the witnesses lie on the solids: in the box's frame within its half sides, in the
    # shape's frame within its radius of the axis and its half length (+ the capsule's cap)
    ub = Rb.T @ (pb - tb)
    assert (np.abs(ub) <= half + 1e-12).all()
    ua = Ra.T @ (pa - ta)
    radial = np.hypot(ua[0], ua[1])
    if cylinder:
        assert radial <= r + 1e-12 and abs(ua[2]) <= h + 1e-12
    else:
        z = np.clip(ua[2], -h, h)
        assert np.linalg.norm(ua - np.array([0.0, 0.0, z])) <= r + 1e-12


def test_pairs_that_cannot_get_a_row_are_not_computed():
    """On the Baxter crossing (30-45 pairs due at once for 20 damper rows) the broad phase
    leaves uncomputed the due pairs that cannot get a row: at every 10th such step, coal's
    distance of each is above its lower bound and above the distances of at least as many
    computed pairs as there are rows (``due_pairs``' claim), and the pairs that got a row
    are the nearest of all the pairs by coal's distances."""
    from dataclasses import replace

    from mgddf_pin.commands.bench import crossing_setup
    from mgddf_pin.step.controller import Controller

    s = crossing_setup("baxter")
    cfg = replace(s.config, solver="daqp", collision=True)
    ctrl = Controller(s.robot, s.goal_lower, s.goal_upper, cfg, duration=s.duration)
    ctrl.reset(s.q0)
    lim = ctrl.collision
    dt = cfg.dt
    K_steps = int(round(s.duration / dt))
    P, V = s.path.sample(np.arange(K_steps) * dt)
    q = s.q0.copy()
    steps_skipping = checked = tightened = 0
    for k in range(K_steps):
        qd = ctrl.step(k * dt, q, P[k], V[k])
        skipped = lim._skip[:int(lim._state[K.S_SKIPPED])].copy()
        now = lim._tstamp == lim._stamp[-1]  # geometries whose own motion was taken this step
        tightened += bool((lim._tmove[now] < lim._move[now]).any())
        if skipped.size:
            steps_skipping += 1
            if steps_skipping % 10 == 1:
                checked += 1
                d = lim.model.distances(q)  # coal, every kept pair, at this step's posture
                # every pair's lower bound is one, those lowered by the geometries' own
                # motions (rigid_motion_bound) included
                assert (d >= lim._lower - 1e-9).all()
                due = lim._due_list[:lim._due_count]
                for j in skipped.tolist():
                    assert d[j] >= lim._lower[j] - 1e-9
                    assert (d[due] < d[j] + 1e-9).sum() >= lim.main_rows
                held = np.array(list(lim._slot), int)  # the pairs with a damper row
                if held.size == lim.main_rows:  # every row taken: the nearest pairs hold them
                    assert d[held].max() <= np.sort(d)[lim.main_rows - 1] + 1e-9
        q += dt * qd
    assert steps_skipping > 500 and checked > 50 and tightened > 500


@pytest.mark.parametrize("name", ["baxter", "talos"])
def test_verify_candidates_are_the_full_scans(name):
    """``collision_pairs._candidates`` scans only the step's due and skipped pairs when the
    motion bound lets no other pair be a candidate: after every step of a crossing, for the
    step's command, three times it and a jump that takes the full scan, its candidates and
    their order are those of the full scan ``lower - (m_a + m_b) < d_s`` over every pair."""
    from dataclasses import replace

    from mgddf_pin.commands.bench import crossing_setup
    from mgddf_pin.step.controller import Controller

    s = crossing_setup(name)
    cfg = replace(s.config, solver="daqp", collision=True)
    ctrl = Controller(s.robot, s.goal_lower, s.goal_upper, cfg, duration=s.duration)
    ctrl.reset(s.q0)
    lim = ctrl.collision
    ip, fp, pairs = lim._ip, lim._fp, lim._pairs
    dt = cfg.dt
    K_steps = int(round(s.duration / dt))
    P, V = s.path.sample(np.arange(K_steps) * dt)
    q = s.q0.copy()
    rng = np.random.default_rng(0)
    listed = full = found = 0
    for k in range(K_steps):
        qd = ctrl.step(k * dt, q, P[k], V[k])
        if k % 3 == 0:
            for cand in (qd, 3.0 * qd, rng.normal(size=qd.size) * 20.0):
                count = K._candidates(q, cand, ip, fp)
                move = lim._move  # (the candidates' motion bounds, as the kernel summed them)
                most = move.max()
                ref = np.flatnonzero(lim._lower - (move[pairs[:, 0]] + move[pairs[:, 1]])
                                     < lim.d_s)
                if lim.d_i - (most + most) >= lim.d_s:
                    listed += 1
                else:
                    full += 1
                assert np.array_equal(lim._vdue[:count], ref), (k, count, ref)
                found += count
        q += dt * qd
    assert listed > 1000 and full > 500 and found > 500, (listed, full, found)


@settings(max_examples=200, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), angle=st.sampled_from([1e-9, 1e-6, 1e-3, 0.1, 3.1]),
       shift=st.sampled_from([0.0, 1e-6, 1e-3, 0.1]))
def test_rigid_motion_bound_holds_for_every_point_and_is_near_the_largest_motion(seed, angle,
                                                                               shift):
    """``distances.rigid_motion_bound``: a frame moved by a random rotation of ``angle`` rad
    about a random axis and a translation of ``shift`` m; every point within ``r`` of its
    origin (on that sphere, the farthest, and inside) moves at most the bound, and the bound
    is at most sqrt(2) times the largest motion's own bound ``|dt| + 2 sin(angle / 2) r``."""
    rng = np.random.default_rng(seed)
    R0, t0 = _random_pose(rng, 0.5)
    axis = rng.normal(size=3)
    dR = pin.exp3(axis / np.linalg.norm(axis) * angle)
    R1 = R0 @ dR
    u = rng.normal(size=3)
    t1 = t0 + shift * u / np.linalg.norm(u)
    r = rng.uniform(0.01, 0.5)
    w0 = np.concatenate([R0.ravel(), t0])
    w1 = np.concatenate([R1.ravel(), t1])
    bound = D.rigid_motion_bound(w0, w1, r)
    p = rng.normal(size=(400, 3))
    p *= (r * rng.uniform(0.0, 1.0, (400, 1)) ** (1 / 3)) / np.linalg.norm(p, axis=1)[:, None]
    p[:200] *= r / np.linalg.norm(p[:200], axis=1)[:, None]  # (on the sphere)
    motion = np.linalg.norm(p @ R1.T + t1 - (p @ R0.T + t0), axis=1)
    assert motion.max() <= bound * (1 + 1e-12) + 1e-15
    assert bound <= math.sqrt(2) * (np.linalg.norm(t1 - t0) + 2 * math.sin(angle / 2) * r
                                    ) * (1 + 1e-9) + 1e-15


@pytest.mark.parametrize("name", list(ROBOTS))
def test_nearest_pair_is_the_full_scans(name, monkeypatch):
    """The run's collision figures (``CollisionModel._nearest``: coal on the pairs whose
    bounding-sphere bound can hold the minimum, in increasing bound) give what coal's scan of
    every kept pair gives, on random postures of every shipped robot: the smallest distance to
    coal's tolerances (EPA's 1e-6 m), on a pair whose scanned distance is that minimum; on the
    meshes' robots often with coal on under half the pairs and no scan (else the pruning did
    nothing). The scan
    runs on its own GeometryData (coal warm-starts each pair from its own last call)."""
    s = _setup(name)
    robot = s.robot
    cm = CollisionModel(robot)
    cm._prune = True  # the bounds' path on every robot, primitives too
    gm, gd_scan = cm.geom_model, pin.GeometryData(cm.geom_model)
    for req in gd_scan.distanceRequests:
        req.gjk_tolerance = cm.geom_data.distanceRequests[0].gjk_tolerance
    data, data_scan = robot.model.createData(), robot.model.createData()
    calls, compute, scan = [0, 0], pin.computeDistance, pin.computeDistances

    def counted(*args):  # coal on one pair
        calls[0] += 1
        return compute(*args)

    def counted_scan(*args):  # coal on every pair
        calls[1] += 1
        return scan(*args)

    monkeypatch.setattr(pin, "computeDistance", counted)
    monkeypatch.setattr(pin, "computeDistances", counted_scan)
    pruned = 0
    for q in _postures(robot, 30, 7):
        scan(robot.model, data_scan, gm, gd_scan, robot.configuration(q))
        d_all = np.array([gd_scan.distanceResults[int(p)].min_distance for p in cm.index])
        sane = d_all > -1.0
        calls[:] = [0, 0]
        k, res = cm._nearest(q, data)
        if not sane.any():
            assert k == -1 and res is None
            continue
        best = d_all[sane].min()
        assert abs(res.min_distance - best) <= 2e-6, (k, res.min_distance, best)
        i = int(np.searchsorted(cm.index, k))
        assert cm.index[i] == k and abs(d_all[i] - best) <= 2e-6
        pruned += calls[1] == 0 and 0 < calls[0] < len(cm.index) // 2
    if name in ("talos", "romeo", "baxter"):  # meshes: in a third of these postures at least,
        assert pruned >= 10, pruned  # the bounds leave half the pairs out (Baxter: 17 of 30)

"""The world's sensors (world/sensors.py): range fan against analytic distances and pymunk, wide and
accurate FOV detection against hand-made cases and a brute-force reference without any culling."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pymunk
import pytest

from hysense.runtime import fov as fovmod
from hysense.runtime import geometry as geo
from hysense.runtime.mapgen import generate_map
from hysense.runtime.scenario import Scenario, load_scenario
from hysense.runtime.sections import GenerateCfg, Obstacle, Target
from hysense.world.physics import SOLID, Physics
from hysense.world.sensors import Geometry, fan_angles, pymunk_range_fan, sample_points
from tests.helpers import REPO

BASE = load_scenario(REPO / "scenarios" / "paper.toml")
GROUND = (0.0, 1.0)
AIR = (2.5, 3.5)


def scene(starts, obstacles=(), targets=(), size=(20.0, 20.0), rays=16, fov=math.pi) -> Scenario:
    return dataclasses.replace(
        BASE, world=dataclasses.replace(BASE.world, size=size), obstacles=tuple(obstacles),
        targets=tuple(targets), starts=tuple(starts), robots=dataclasses.replace(BASE.robots, count=len(starts)),
        wide=dataclasses.replace(BASE.wide, rays=rays, fov=fov))


def square(cx: float, cy: float, half: float = 0.5) -> tuple[tuple[float, float], ...]:
    return ((cx - half, cy - half), (cx + half, cy - half), (cx + half, cy + half), (cx - half, cy + half))


def sense(sc: Scenario, robots=None):
    ph = Physics(sc)
    g = Geometry(sc)
    poses = ph.poses()
    idx = np.arange(len(poses)) if robots is None else np.asarray(robots)
    return ph, g, poses, g.sense(poses, idx)


def box_distance(x: float, y: float, gam: np.ndarray, w: float, h: float) -> np.ndarray:
    c, s = np.cos(gam), np.sin(gam)
    with np.errstate(divide="ignore"):
        tx = np.where(c > 0, (w - x) / c, np.where(c < 0, -x / c, np.inf))
        ty = np.where(s > 0, (h - y) / s, np.where(s < 0, -y / s, np.inf))
    return np.minimum(tx, ty)


# ------------------------------------------------------------------ range fan

@pytest.mark.parametrize("pose", [(5.0, 8.0, 0.4), (1.0, 1.0, -2.5), (19.0, 10.0, 0.0), (10.0, 13.0, 1.3)])
def test_ray_ranges_equal_analytic_distances_to_the_walls(pose):
    sc = scene([pose])
    _, g, poses, res = sense(sc)
    gam = pose[2] + fan_angles(sc.wide)
    expect = np.minimum(box_distance(pose[0], pose[1], gam, 20.0, 20.0), sc.wide.range)
    assert np.allclose(res.ranges[0], expect, atol=1e-9)
    assert np.any(res.ranges[0] < sc.wide.range) and res.rays == len(gam)


def test_ray_ranges_equal_analytic_distances_to_an_obstacle_face():
    wall = Obstacle(0, ((12.0, 2.0), (14.0, 2.0), (14.0, 18.0), (12.0, 18.0)))
    pose = (6.0, 10.0, 0.1)
    sc = scene([pose], obstacles=[wall])
    _, _, _, res = sense(sc)
    gam = pose[2] + fan_angles(sc.wide)
    hit_y = pose[1] + (12.0 - pose[0]) * np.tan(gam)
    face = np.where((np.cos(gam) > 0) & (hit_y >= 2) & (hit_y <= 18), (12.0 - pose[0]) / np.cos(gam), np.inf)
    expect = np.minimum(np.minimum(face, box_distance(pose[0], pose[1], gam, 20, 20)), sc.wide.range)
    assert np.allclose(res.ranges[0], expect, atol=1e-9)
    assert np.sum(np.isfinite(face) & (face < 10)) >= 6  # most rays do end on the face


def test_no_ray_ever_reports_a_sensor_shape():
    kite = Target(0, ((8.0, 4.0), (10.0, 4.0), (10.0, 16.0), (8.0, 16.0)), AIR, 1)  # airborne: a sensor shape
    pose = (4.0, 10.0, 0.0)
    sc = scene([pose], targets=[kite])
    ph, g, _, res = sense(sc)
    gam = pose[2] + fan_angles(sc.wide)
    expect = np.minimum(box_distance(pose[0], pose[1], gam, 20, 20), sc.wide.range)
    assert np.allclose(res.ranges[0], expect, atol=1e-9)
    assert np.allclose(pymunk_range_fan(ph.space, np.array(pose), 0, g.angles, sc.wide.range), expect, atol=1e-9)
    # the kite is in the space as a sensor shape: an unmasked query would report it
    info = ph.space.segment_query_first((4.0, 10.0), (14.0, 10.0), 0.0, pymunk.ShapeFilter(group=1))
    assert info is not None and info.shape.sensor
    assert ph.space.segment_query_first((4.0, 10.0), (14.0, 10.0), 0.0,
                                        pymunk.ShapeFilter(group=1, mask=SOLID)) is None


def test_other_robots_block_rays_and_the_robot_itself_never_does():
    a, b = (5.0, 10.0, 0.0), (8.0, 10.0, math.pi)
    sc = scene([a, b], rays=17)  # an odd count: the middle ray is on the axis
    _, _, _, res = sense(sc)
    r = sc.robots.radius
    assert res.ranges[0, 8] == pytest.approx(3.0 - r, abs=1e-9)
    assert res.ranges[1, 8] == pytest.approx(3.0 - r, abs=1e-9)
    assert np.all(res.ranges >= 3.0 - r - 1e-9)  # nothing closer: not the robot's own disc


def random_scene(seed: int, n_robots: int = 8, size: float = 40.0, rays: int = 24) -> Scenario:
    rng = np.random.default_rng(seed)
    gen = GenerateCfg(obstacles=10, targets=16, airborne=0.4, obstacle_size=(1.5, 4.0), target_size=(0.4, 1.0),
                      clearance=1.5, grounded_z=GROUND, airborne_z=AIR)
    obstacles, targets = generate_map(gen, (size, size), rng)
    # a third band, lower airborne targets: more distinct reduced FOVs
    targets = tuple(dataclasses.replace(t, z_range=(1.4, 2.0)) if t.id % 5 == 0 else t for t in targets)
    polys = [geo.as_poly(o.polygon) for o in obstacles] + [geo.as_poly(t.polygon) for t in targets if t.grounded]
    starts: list[tuple[float, float, float]] = []
    while len(starts) < n_robots:
        p = rng.uniform(1.0, size - 1.0, 2)
        if all(geo.point_polygon_distance(q, p[None])[0] > 0.5 for q in polys) and \
                all(math.hypot(p[0] - s[0], p[1] - s[1]) > 0.8 for s in starts):
            starts.append((float(p[0]), float(p[1]), float(rng.uniform(-math.pi, math.pi))))
    sc = scene(starts, obstacles, targets, size=(size, size), rays=rays)
    return dataclasses.replace(sc, targets=tuple(dataclasses.replace(t, true_class=0) for t in sc.targets))


@pytest.mark.parametrize("seed", range(4))
def test_range_fan_matches_pymunk_segment_queries(seed):
    sc = random_scene(seed)
    ph, g, poses, res = sense(sc)
    for i in range(len(poses)):
        ref = pymunk_range_fan(ph.space, poses[i], i, g.angles, sc.wide.range)
        assert np.allclose(res.ranges[i], ref, atol=1e-7), i


# ------------------------------------------------------------------ brute-force references

def _blocked(sc: Scenario, o: np.ndarray, q: np.ndarray, own: int) -> bool:
    occluders = [geo.as_poly(x.polygon) for x in sc.obstacles] + \
        [geo.as_poly(t.polygon) if t.grounded else None for t in sc.targets]
    for j, p in enumerate(occluders):
        if p is None or j == own:
            continue
        if geo.segment_intersects_convex(p, o, q):
            return True
    return False


def brute_detected(sc: Scenario, ph: Physics, g: Geometry, pose: np.ndarray, i: int) -> set[int]:
    """Objects with a sample point in G in sight, or hit first by a ray (pymunk), with no culling."""
    o = pose[:2]
    out = set()
    objs = [geo.as_poly(x.polygon) for x in sc.obstacles] + [geo.as_poly(t.polygon) for t in sc.targets]
    for j, poly in enumerate(objs):
        for q in sample_points(poly, midpoints=j >= len(sc.obstacles)):
            v = q - o
            ang = math.atan2(v[1], v[0]) - pose[2]
            ang = (ang + math.pi) % (2 * math.pi) - math.pi
            if math.hypot(*v) <= sc.wide.range and abs(ang) <= sc.wide.fov / 2 and not _blocked(sc, o, q, j):
                out.add(j)
                break
    filt = pymunk.ShapeFilter(group=i + 1, mask=SOLID)
    for a in g.angles:
        end = o + sc.wide.range * np.array([math.cos(pose[2] + a), math.sin(pose[2] + a)])
        info = ph.space.segment_query_first(tuple(o), tuple(end), 0.0, filt)
        if info is None:
            continue
        pt = np.array(info.point)
        for j, poly in enumerate(objs):
            if geo.point_polygon_distance(poly, pt[None])[0] < 1e-7:
                out.add(j)
    return out


def brute_measurable(sc: Scenario, pose: np.ndarray) -> set[int]:
    o = pose[:2]
    n_o = len(sc.obstacles)
    out = set()
    for ti, t in enumerate(sc.targets):
        j = n_o + ti
        poly = geo.as_poly(t.polygon)
        rf = fovmod.reduced_fov(sc.accurate, t.z_range)
        pts = list(sample_points(poly, midpoints=True))
        inside = fovmod.in_reduced_fov(sc.accurate, t.z_range, fovmod.to_local(pose, np.array(pts)))
        cand = [p for p, ok in zip(pts, inside, strict=True) if ok]
        if not rf.empty:
            cand += [v for v in fovmod.fov_polygon_world(rf, pose) if geo.point_in_convex(poly, v)]
        if any(not _blocked(sc, o, q, j) for q in cand):
            out.add(j)
    return out


@pytest.mark.parametrize("seed", range(6))
def test_detection_and_measurability_match_a_brute_force_reference(seed):
    sc = random_scene(seed + 10, n_robots=10)
    ph, g, poses, res = sense(sc)
    det_total = mes_total = 0
    for i in range(len(poses)):
        assert set(res.detected[i].tolist()) == brute_detected(sc, ph, g, poses[i], i), i
        assert set(res.measurable[i].tolist()) == brute_measurable(sc, poses[i]), i
        det_total += len(res.detected[i])
        mes_total += len(res.measurable[i])
        near = {j for j in range(len(poses)) if j != i and math.hypot(*(poses[j, :2] - poses[i, :2])) <= 10.0}
        assert set(res.neighbors[i].tolist()) == near
    assert det_total > 0


def test_brute_force_agreement_covers_measurements():
    """Robots placed to face targets from inside their reduced FOV: the comparison above is not
    vacuous for S."""
    sc = random_scene(3)
    poses = []
    for t in sc.targets[:6]:
        c = geo.centroid(geo.as_poly(t.polygon))
        rf = fovmod.reduced_fov(sc.accurate, t.z_range)
        d = (rf.axis_interval[0] + rf.axis_interval[1]) / 2
        poses.append((float(c[0] - d), float(c[1]), 0.0))
    sc2 = dataclasses.replace(sc, starts=tuple(poses), robots=dataclasses.replace(sc.robots, count=len(poses)))
    g = Geometry(sc2)
    res = g.sense(np.array(poses), np.arange(len(poses)))
    for i, p in enumerate(poses):
        assert set(res.measurable[i].tolist()) == brute_measurable(sc2, np.array(p))
    assert sum(len(m) for m in res.measurable) >= 3


# ------------------------------------------------------------------ hand-made cases

def test_wide_fov_detects_ahead_in_range_in_sight_only():
    wall = Obstacle(0, ((29.0, 13.0), (30.0, 13.0), (30.0, 17.0), (29.0, 17.0)))
    targets = [
        Target(0, square(8.0, 5.0), GROUND),  # ahead, 4 m: detected
        Target(1, square(1.5, 5.0), GROUND),  # behind: not
        Target(2, square(16.0, 5.0), GROUND),  # 12 m ahead, beyond R_G = 10: not
        Target(3, square(33.0, 15.0), GROUND),  # behind the wall: not
        Target(4, square(7.0, 8.0), AIR),  # airborne, ahead: detected
    ]
    sc = scene([(4.0, 5.0, 0.0), (24.0, 15.0, 0.0)], obstacles=[wall], targets=targets, size=(40.0, 20.0))
    _, g, _, res = sense(sc)
    ids = lambda row: {int(g.ids[j]) for j in res.detected[row] if g.is_target[j]}  # noqa: E731
    assert ids(0) == {0, 4}
    assert ids(1) == set()  # its only candidate, target 3, is hidden by the wall
    assert {int(g.ids[j]) for j in res.detected[1] if not g.is_target[j]} == {0}  # the wall itself is seen


def test_accurate_fov_has_a_near_blind_zone_for_airborne_targets():
    rf = fovmod.reduced_fov(BASE.accurate, AIR)
    mid = (rf.r_near + rf.r_far) / 2
    targets = [Target(0, square(2.0 + mid, 3.0, 0.3), AIR),  # on the axis, mid reach: measurable
               Target(1, square(2.0 + rf.r_near - 1.0, 17.0, 0.3), AIR),  # inside the blind zone: not
               Target(2, square(5.0, 31.0, 0.3), GROUND)]  # grounded, 3 m ahead: measurable
    starts = [(2.0, 3.0, 0.0), (2.0, 17.0, 0.0), (2.0, 31.0, 0.0)]  # 14 m apart: each sees its own
    sc = scene(starts, targets=targets, size=(40.0, 40.0))
    _, g, _, res = sense(sc)
    got = [{int(g.ids[j]) for j in m} for m in res.measurable]
    assert got == [{0}, set(), {2}]
    seen = [{int(g.ids[j]) for j in d if g.is_target[j]} for d in res.detected]
    assert seen == [{0}, {1}, {2}]  # the wide FOV still detects the one in the blind zone


def test_accurate_fov_is_blocked_by_an_obstacle():
    wall = Obstacle(0, ((4.0, 1.0), (4.5, 1.0), (4.5, 5.0), (4.0, 5.0)))
    sc = scene([(2.0, 3.0, 0.0)], obstacles=[wall], targets=[Target(0, square(6.0, 3.0, 0.3), GROUND)])
    _, _, _, res = sense(sc)
    assert len(res.measurable[0]) == 0
    sc = scene([(2.0, 3.0, 0.0)], targets=[Target(0, square(6.0, 3.0, 0.3), GROUND)])
    _, _, _, res = sense(sc)
    assert len(res.measurable[0]) == 1


def test_sensing_a_subset_of_robots():
    sc = random_scene(1, n_robots=5)
    ph, g, poses, full = sense(sc)
    part = g.sense(poses, np.array([1, 3]))
    assert np.array_equal(part.ranges, full.ranges[[1, 3]])
    for row, i in enumerate((1, 3)):
        assert np.array_equal(part.detected[row], full.detected[i])
        assert np.array_equal(part.neighbors[row], full.neighbors[i])


def test_a_long_oblique_wall_hides_a_target_nearer_than_the_wall_centre():
    # the wall crosses the line of sight at x ≈ 5 while its centre is about 7 m away
    wall = Obstacle(0, ((4.0, 9.0), (12.0, 17.0), (11.8, 17.2), (3.8, 9.2)))
    target = Target(0, square(6.0, 10.0), GROUND)
    sc = scene([(2.0, 10.0, 0.0)], obstacles=[wall], targets=[target])
    _, g, _, res = sense(sc)
    assert not any(g.is_target[j] for j in res.detected[0])
    assert len(res.measurable[0]) == 0
    clear = scene([(2.0, 10.0, 0.0)], targets=[target])
    _, _, _, res = sense(clear)
    assert len(res.detected[0]) == 1 and len(res.measurable[0]) == 1


def test_pairs_by_numpy_are_the_k_d_trees_pairs_to_the_bit():
    from scipy.spatial import cKDTree

    from hysense.world.sensors import close_pairs, cross_pairs

    rng = np.random.default_rng(5)
    for n, m in ((2, 3), (16, 23), (40, 60), (200, 150)):  # the last is above BRUTE_PAIRS: the trees' path
        a = rng.uniform(0, 50, (n, 2))
        b = rng.uniform(0, 50, (m, 2))
        want = {tuple(p) for p in cKDTree(a).query_pairs(10.3, output_type="ndarray").tolist()}
        got = {tuple(p) for p in close_pairs(a, 10.3).tolist()}
        assert got == want and (n < 3 or want)
        sdm = cKDTree(a).sparse_distance_matrix(cKDTree(b), 12.0, output_type="ndarray")
        want_d = {(int(i), int(j)): float(v) for i, j, v in zip(sdm["i"], sdm["j"], sdm["v"], strict=True)}
        i, j, d = cross_pairs(a, b, 12.0)
        assert {(int(x), int(y)): float(v) for x, y, v in zip(i, j, d, strict=True)} == want_d
        assert want_d or n * m < 10


# ------------------------------------------------------------------ the compiled pass (world/kernels.py)

@pytest.mark.parametrize("seed", range(3))
def test_brute_force_and_k_d_tree_candidates_give_the_same_sensing(seed, monkeypatch):
    """The two ways of finding candidate pairs (brute force in the kernel, k-d trees for large
    scenes) give the same CSR lists, and so the same sensing, to the bit; also for a subset of robots."""
    import hysense.world.sensors as sensors
    from hysense.world import kernels

    sc = random_scene(seed + 20, n_robots=12)
    ph = Physics(sc)
    g = Geometry(sc)
    poses = ph.poses()
    pts = np.ascontiguousarray(poses[:, :2])
    for robots in (np.arange(len(poses)), np.array([1, 4, 5, 11])):
        o = pts[robots]
        reach = sc.wide.range + sc.robots.radius
        cut_b, idx_b = kernels.robot_pairs(pts, robots, reach)
        cut_t, idx_t = g._robot_pairs_tree(pts, robots, reach)
        assert cut_b.tolist() == cut_t.tolist() and idx_b.tolist() == idx_t.tolist() and len(idx_b) > 0
        ob = kernels.object_pairs(o, g.centroid, g.radius, g.search, g.rmax)
        ot = g._object_pairs_tree(o)
        assert all(x.tolist() == y.tolist() for x, y in zip(ob, ot, strict=True)) and len(ob[1]) > 0
        brute = g.sense(poses, robots)
        monkeypatch.setattr(sensors, "BRUTE_PAIRS", 0)
        trees = g.sense(poses, robots)
        monkeypatch.setattr(sensors, "BRUTE_PAIRS", 1 << 14)
        for f in dataclasses.fields(brute):
            assert np.array_equal(getattr(brute, f.name), getattr(trees, f.name)), f.name


@pytest.mark.parametrize("elevation,apex_forward", [(0.0, 0.0), (-0.3, 0.4), (0.25, -0.2)])
def test_compiled_cone_test_is_fov_cone_cos_max_to_the_bit(elevation, apex_forward):
    from hysense.world import kernels

    acc = dataclasses.replace(BASE.accurate, elevation=elevation, apex_forward=apex_forward)
    pts = np.random.default_rng(3).uniform(-9.0, 9.0, (4000, 2))
    pts[:10] = [[apex_forward, 0.0], [0.0, 0.0], [acc.range, 0.0], [0.5, 0.5], [-1, 0], [3, 0], [7, 0.1],
                [apex_forward + 1e-9, 0.0], [2.0, -2.0], [0.0, 7.0]]
    seen = unseen = 0
    for band in (GROUND, AIR, (0.9, 1.1)):
        want = fovmod.cone_cos_max(acc, band, pts)
        got = [kernels.cone_cos_max(x, y, band[0], band[1], acc.apex_forward, acc.apex_height, acc.range,
                                    math.cos(acc.elevation), math.sin(acc.elevation)) for x, y in pts.tolist()]
        assert np.array_equal(np.array(got), want)
        seen += int((want >= math.cos(acc.half_angle)).sum())
        unseen += int((want == -2.0).sum())
    assert seen and unseen  # both branches taken

"""Ordering of milestones: (16), (17)–(19), the C-target distance and the refinements for far targets."""

from __future__ import annotations

import math

import numpy as np

from hysense.agents.value import (
    convex_distance_batch,
    ctarget_distance,
    ctarget_overlap,
    exploit_key,
    exploit_value_paper,
    explore_value,
    influence_distance,
)
from hysense.runtime import geometry as geo
from hysense.runtime.fov import reduced_fov
from hysense.runtime.sections import AccurateCfg

K = dict(k1=1.0, k2=0.3, e=25.0, f=16.0)


def test_explore_value_is_the_distance_16() -> None:
    r = explore_value(np.array([[3.0, 4.0], [1.0, 1.0]]), (0.0, 0.0, 2.0))
    np.testing.assert_allclose(r, [5.0, math.sqrt(2)])


def test_batched_polygon_distance_matches_brute_force() -> None:
    rng = np.random.default_rng(4)
    p = geo.regular_polygon(0.0, 0.0, 2.0, 9, 0.3)
    qs = np.stack([geo.regular_polygon(*rng.uniform(-6, 6, 2), rng.uniform(0.3, 1.5), 4, rng.uniform(0, 3))
                   for _ in range(200)])
    got = convex_distance_batch(p, qs)
    want = np.array([geo.polygon_distance(p, geo.as_poly(q)) for q in qs])
    np.testing.assert_allclose(got, want, atol=1e-9)
    assert (want == 0).any() and (want > 0).any()


def test_ctarget_distance_uses_the_reduced_fov_at_the_sample() -> None:
    acc = AccurateCfg()
    target = geo.rect(9.5, -0.5, 10.5, 0.5)
    grounded = reduced_fov(acc, (0.0, 1.0), 24)
    airborne = reduced_fov(acc, (2.5, 3.5), 24)
    poses = np.array([[5.0, 0.0, 0.0],  # facing the target from 4.5 m: seen
                      [5.0, 0.0, math.pi],  # facing away: not seen
                      [9.0, 0.0, 0.0],  # on top of it
                      [0.0, 0.0, 0.0]])  # 9.5 m away, beyond the 7 m reach
    g = ctarget_distance(grounded.polygon_local, target, poses)
    assert g[0] == 0.0 and g[1] > 0.0 and g[3] > 2.0
    a = ctarget_distance(airborne.polygon_local, target, poses)
    # an airborne target right above the robot is in the near blind zone: it must stand off
    assert a[2] > 0.0 and a[0] == 0.0
    for d, rf in ((g, grounded), (a, airborne)):
        for pose, di in zip(poses, d, strict=True):
            fov_w = geo.as_poly(rf.polygon_local @ np.array([[math.cos(pose[2]), math.sin(pose[2])],
                                                             [-math.sin(pose[2]), math.cos(pose[2])]]) + pose[:2])
            assert abs(di - geo.polygon_distance(fov_w, target)) < 1e-9


def test_influence_distance_is_the_inflection_19() -> None:
    for e, v in ((25.0, 0.8), (9.0, 1.3)):
        rho = np.linspace(0.01, 20, 200_001)
        term = np.exp(-rho ** 2 / (2 * e * v * v))
        second = np.gradient(np.gradient(term, rho), rho)  # (18)
        i = np.flatnonzero(np.diff(np.sign(second)))[0]
        assert abs(rho[i] - influence_distance(e, v)) < 1e-3


def test_exploit_prefers_samples_near_high_value_targets() -> None:
    # two targets far apart; a sample 1 m from either: the one near the higher V ranks higher
    rho_i = np.array([3.0, 3.0])
    rho_t = np.array([[1.0, 15.0],  # target A: near sample 0
                      [15.0, 1.0]])  # target B: near sample 1
    for va, vb, best in ((1.2, 0.4, 0), (0.3, 0.9, 1)):
        r = exploit_value_paper(rho_i, rho_t, np.array([va, vb]), **K)
        assert int(np.argmax(r)) == best
        key = exploit_key(rho_i, rho_t, np.array([va, vb]), **K)
        assert int(np.argmax(key)) == best
    # R grows with V and shrinks with ρ^t; with equal ρ^t, the farther sample wins (the k2 term)
    r = exploit_value_paper(np.array([1.0, 4.0]), np.array([[2.0, 2.0]]), np.array([1.0]), **K)
    assert r[1] > r[0]
    v = np.linspace(0.1, 1.5, 20)
    rv = [exploit_value_paper(np.array([2.0]), np.array([[3.0]]), np.array([x]), **K)[0] for x in v]
    assert np.all(np.diff(rv) > 0)


def test_exploit_key_orders_as_17_within_influence_and_still_ranks_far_targets() -> None:
    rng = np.random.default_rng(2)
    rho_i = rng.uniform(1, 5, 50)
    rho_t = rng.uniform(0, 3, (2, 50))
    vals = np.array([0.9, 0.6])
    rho_t[0, 7] = 0.0  # one sample sees target 0: s = 1
    paper = exploit_value_paper(rho_i, rho_t, vals, **K)
    key = exploit_key(rho_i, rho_t, vals, **K)
    assert np.array_equal(np.argsort(paper), np.argsort(key))
    # a target 20–30 m away: (17) as written is flat (the k2 term decides), the key follows the target
    far_t = np.array([[25.0, 22.0, 27.0]])
    far_i = np.array([4.0, 1.5, 4.5])
    lit = exploit_value_paper(far_i, far_t, np.array([0.7]), **K)
    assert int(np.argmax(lit)) == 2  # the farthest sample, wherever it goes
    key = exploit_key(far_i, far_t, np.array([0.7]), **K)
    assert int(np.argmax(key)) == 1 and np.all(np.isfinite(key))
    # ... and so it does 60–70 m away, where every term of (17) underflows to 0
    key = exploit_key(far_i, far_t + 45.0, np.array([0.7]), **K)
    assert int(np.argmax(key)) == 1


def test_behind_a_wall_the_way_around_ranks_higher_whatever_the_heading() -> None:
    from hysense.agents.geodesic import DetourCache
    from hysense.agents.known_map import KnownMap
    from hysense.agents.value import exploit_rho_t

    km = KnownMap((30.0, 30.0), 0.3)
    km.add_obstacle(0, geo.rect(0.0, 14.0, 22.0, 15.0))  # a wall with its open end at x > 22
    target = geo.rect(4.0, 20.0, 5.0, 21.0)  # beyond the wall
    rf = reduced_fov(AccurateCfg(), (0.0, 1.0), 24)
    field = DetourCache().get(km, "t", target)
    spec = [(rf.polygon_local, target, field, rf.r_far)]
    poses = np.array([[6.0, 12.0, math.pi / 2],  # below the target, facing it through the wall
                      [21.0, 12.0, 0.0],  # toward the wall's end, facing away from the target
                      [6.0, 18.0, math.pi / 2],  # beyond the wall, facing it: clear line, the paper's ρ^t
                      [6.0, 18.0, -math.pi / 2]])  # same place facing away
    r = exploit_rho_t(spec, poses)[0]
    assert r[1] < r[0]  # the way around wins over the dead end
    np.testing.assert_allclose(r[2:], ctarget_distance(rf.polygon_local, target, poses[2:]))
    assert r[2] == 0.0 and r[3] > 0.0


def test_ctarget_overlap_is_ctarget_distance_zero() -> None:
    rng = np.random.default_rng(11)
    fov = reduced_fov(AccurateCfg(), (0.0, 1.0), 24).polygon_local
    target = geo.rect(9.5, -0.5, 10.5, 0.5)
    poses = np.column_stack([rng.uniform(0, 16, 400), rng.uniform(-6, 6, 400), rng.uniform(-math.pi, math.pi, 400)])
    d = ctarget_distance(fov, target, poses)
    got = np.array([ctarget_overlap(fov, target, p) for p in poses])
    np.testing.assert_array_equal(got, d == 0.0)
    assert got.any() and (~got).any()
    assert not ctarget_overlap(None, target, poses[0])


def _field_reference(grid, goal: np.ndarray, reach: float):  # noqa: ANN001, ANN202 - test helper
    """Grid.field as it was before the bounding-box cut and the shared empty-grid distances: every
    cell's exact distance to the goal, both Dijkstras run afresh."""
    g = np.asarray(goal, dtype=float).reshape(-1, 2)
    d_src = geo.point_polygon_distance(geo.as_poly(g), grid.centres) if len(g) >= 3 else \
        np.linalg.norm(grid.centres - g[0], axis=1)
    reach = max(reach, grid.cell * math.sqrt(2.0))
    src = np.flatnonzero(d_src <= reach)
    if len(src) == 0:
        src = np.array([int(np.argmin(d_src))])
    dist = grid._from_sources(grid._graph, src, d_src, grid.free)
    dist0 = grid._from_sources(grid._build(np.ones_like(grid.free)), src, d_src, np.ones_like(grid.free))
    return dist, dist0


def test_detour_fields_equal_the_uncut_computation_across_map_changes() -> None:
    from hysense.agents.geodesic import DetourCache
    from hysense.agents.known_map import KnownMap

    rng = np.random.default_rng(7)
    km = KnownMap((20.0, 14.0), 0.3, margin=0.1)
    cache = DetourCache(cell=0.5)
    goals = {"a": np.array([[12.0, 3.0], [13.5, 3.2], [12.8, 4.6]]),  # a triangle
             "far": np.array([[25.0, 25.0], [26.0, 25.0], [26.0, 26.0], [25.0, 26.0]]),  # off the grid
             "pt": np.array([[3.3, 11.1]])}  # a waypoint
    for step in range(4):
        if step:  # the map changes: new obstacles, so the grid is rebuilt and the fields too
            c = rng.uniform([2, 2], [18, 12])
            km.add_obstacle(100 + step, [tuple(c + d) for d in ((0, 0), (1.5, 0), (1.5, 1.0), (0, 1.0))])
        for key, goal in goals.items():
            for reach in (0.1, 1.0):
                f = cache.get(km, (key, reach), goal, reach=reach)
                dist, dist0 = _field_reference(f.grid, goal, reach)
                np.testing.assert_array_equal(f.dist, dist)
                np.testing.assert_array_equal(f.dist0, dist0)
        assert cache._grid is not None and cache._grid.version == km.version

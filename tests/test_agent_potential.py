"""The potential field (5)–(11) and its controls (9)–(10)."""

from __future__ import annotations

import math

import numpy as np

from hysense.agents.potential import (
    Neighbour,
    field_controls,
    field_force,
    neighbours_in_range,
    potential,
    total_potential,
)
from hysense.runtime import geometry as geo

R = 0.3
ETA, RHO0 = 1.0, 2.0


def test_force_is_minus_the_gradient_of_the_potential_6_8() -> None:
    nbs = [Neighbour((1.6, 0.4), True), Neighbour((-0.5, 1.7), False)]
    obst = [geo.rect(-2.5, -2.0, -1.2, -0.6)]
    for xy in ((0.0, 0.0), (0.3, -0.2), (-0.4, 0.3)):
        f = field_force(xy, nbs, obst, R, ETA, RHO0)
        h = 1e-6
        grad = np.array([
            (total_potential((xy[0] + h, xy[1]), nbs, obst, R, ETA, RHO0)
             - total_potential((xy[0] - h, xy[1]), nbs, obst, R, ETA, RHO0)) / (2 * h),
            (total_potential((xy[0], xy[1] + h), nbs, obst, R, ETA, RHO0)
             - total_potential((xy[0], xy[1] - h), nbs, obst, R, ETA, RHO0)) / (2 * h)])
        np.testing.assert_allclose(f, -grad, rtol=1e-5, atol=1e-7)
    assert potential(RHO0 + 0.01, ETA, RHO0) == 0.0 and potential(RHO0, ETA, RHO0) == 0.0
    assert potential(0.5, ETA, RHO0) == 0.5 * ETA * (1 / 0.5 - 1 / RHO0) ** 2


def test_explorers_yield_to_exploiters_7_11() -> None:
    nbs = [Neighbour((1.5, 0.0), True), Neighbour((0.0, 1.5), False), Neighbour((9.0, 0.0), True)]
    explorer = neighbours_in_range((0.0, 0.0), nbs, R, RHO0, exploiting=False)
    exploiter = neighbours_in_range((0.0, 0.0), nbs, R, RHO0, exploiting=True)
    assert [n.xy for n in explorer] == [(1.5, 0.0), (0.0, 1.5)]  # (7): every neighbour within ρ0
    assert [n.xy for n in exploiter] == [(1.5, 0.0)]  # (11): exploiting neighbours only


def test_controls_turn_the_shorter_way_and_speed_follows_the_force_9_10() -> None:
    dt, w_max, v_max, k = 0.1, 1.5, 1.0, 0.3
    v, w = field_controls(0.0, 0.5, np.array([0.0, 2.0]), dt, w_max, v_max, k)
    assert w == w_max  # +90° is the shorter way: left, saturated (9)
    v, w = field_controls(0.0, 0.5, np.array([math.cos(-0.05), math.sin(-0.05)]), dt, w_max, v_max, k)
    assert abs(w - (-0.05 / dt)) < 1e-9  # within w_max: (∠F − θ)/Δt
    assert abs(v - (0.5 + k * math.cos(0.05))) < 1e-12  # (10), projected on the heading
    v, _ = field_controls(0.0, 0.5, np.array([-3.0, 0.0]), dt, w_max, v_max, k)
    assert v == 0.0  # the force points back: brake instead of accelerating into the neighbour
    v, _ = field_controls(0.0, 0.9, np.array([5.0, 0.0]), dt, w_max, v_max, k)
    assert v == v_max  # pruned to v_max


def test_head_on_repulsion_has_a_sideways_share() -> None:
    # exactly head on, the pure field pushes straight back; with kappa both veer to their right
    a = field_force((0.0, 0.0), [Neighbour((1.5, 0.0), False)], [], R, ETA, RHO0, kappa=0.5)
    b = field_force((1.5, 0.0), [Neighbour((0.0, 0.0), False)], [], R, ETA, RHO0, kappa=0.5)
    assert a[0] < 0 and a[1] < 0  # robot a heads +x: its right is −y
    assert b[0] > 0 and b[1] > 0  # robot b heads −x: its right is +y
    pure = field_force((0.0, 0.0), [Neighbour((1.5, 0.0), False)], [], R, ETA, RHO0, kappa=0.0)
    assert pure[1] == 0.0


def test_polygons_near_equals_the_exact_distance_filter() -> None:
    """The obstacles the field sees: the bounding-box shortcut keeps exactly the polygons (and their
    order) that the exact distance test keeps, then the boundary walls within reach, on random maps
    and points."""
    from hysense.agents.known_map import KnownMap

    rng = np.random.default_rng(7)
    for trial in range(40):
        km = KnownMap((30.0, 20.0), radius=0.3)
        for oid in range(int(rng.integers(0, 25))):
            c = rng.uniform([1, 1], [29, 19])
            ang = np.sort(rng.uniform(0, 2 * np.pi, int(rng.integers(3, 7))))
            r = rng.uniform(0.2, 2.0)
            km.add_obstacle(oid, c + r * np.stack([np.cos(ang), np.sin(ang)], axis=1))
        for _ in range(20):
            xy = (float(rng.uniform(0, 30)), float(rng.uniform(0, 20)))
            reach = float(rng.uniform(0.0, 3.0))
            want = [p for p in [*km.polygons.values(), *km.walls]
                    if geo.point_polygon_distance(p, np.asarray([xy]))[0] - km.radius <= reach]
            got = km.polygons_near(xy, km.radius, reach)
            assert len(got) == len(want) and all(a is b for a, b in zip(got, want, strict=True)), (trial, xy)


def test_the_field_sees_the_boundary_walls_and_pushes_away_from_them() -> None:
    """A robot 0.5 m from the right wall with a neighbour on its inner side: the walls within ρ0 are
    among the field's obstacles, and the force points back into the workspace (without the walls it
    points through the boundary)."""
    from hysense.agents.known_map import KnownMap

    km = KnownMap((50.0, 50.0), radius=R)
    xy = (49.5, 25.0)
    walls = km.polygons_near(xy, R, RHO0)
    assert len(walls) == 1 and walls[0] is km.walls[3]  # the right wall only
    assert len(km.polygons_near((49.5, 49.5), R, RHO0)) == 2  # a corner: two walls
    assert km.polygons_near((25.0, 25.0), R, RHO0) == []
    nb = [Neighbour((48.0, 25.0), False)]
    assert field_force(xy, nb, [], R, ETA, RHO0)[0] > 0  # the neighbour alone: into the wall
    f = field_force(xy, nb, walls, R, ETA, RHO0)
    assert f[0] < 0
    # every wall pushes along its inward normal, and only within ρ0 of the C-obstacle
    for wall, inward in zip(km.walls, [(0, 1), (0, -1), (1, 0), (-1, 0)], strict=True):
        for d in (0.35, 0.8, 1.5, 2.2):  # centre distances to the wall
            p = np.array([25.0, 25.0]) - 25.0 * np.asarray(inward) + d * np.asarray(inward)
            got = field_force(tuple(p), [], [wall], R, ETA, RHO0)
            mag = 0.0 if d - R > RHO0 else ETA * (1 / (d - R) - 1 / RHO0) / (d - R) ** 2
            assert np.allclose(got, mag * np.asarray(inward)), (inward, d, got)

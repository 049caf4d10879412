"""The accurate FOV reduced to a height band (runtime/fov.py, the paper's Fig. 4), on hand-computed cases
and against brute force over the 3-D cone."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from hysense.runtime import fov
from hysense.runtime import geometry as geo
from hysense.runtime.sections import AccurateCfg

ACC = AccurateCfg(apex_height=1.0, apex_forward=0.0, elevation=0.0, half_angle=0.45, range=7.0)
TILTED = AccurateCfg(apex_height=0.8, apex_forward=0.2, elevation=0.35, half_angle=0.4, range=8.0)
DOWN = AccurateCfg(apex_height=2.0, apex_forward=0.1, elevation=-0.6, half_angle=0.5, range=6.0)


def brute_member(acc: AccurateCfg, band: tuple[float, float], pts: np.ndarray, nz: int = 2001) -> np.ndarray:
    """Is some height z of the band inside cone ∩ ball? By sampling z densely (3-D, no reduction)."""
    z = np.linspace(band[0], band[1], nz)
    axis = np.array([math.cos(acc.elevation), 0.0, math.sin(acc.elevation)])
    v = np.stack(np.broadcast_arrays(pts[:, None, 0] - acc.apex_forward, pts[:, None, 1],
                                     z[None, :] - acc.apex_height), axis=-1)
    n = np.linalg.norm(v, axis=-1)
    cos = (v @ axis) / np.where(n > 0, n, 1.0)
    return np.any((cos >= math.cos(acc.half_angle)) & (n <= acc.range) & (n > 0), axis=1)


def test_on_axis_target_is_seen_and_far_one_is_not():
    # grounded band [0, 1] around the apex height 1: the horizontal axis itself is inside the band
    assert fov.in_reduced_fov(ACC, (0.0, 1.0), np.array([[3.0, 0.0], [6.9, 0.0]])).all()
    assert not fov.in_reduced_fov(ACC, (0.0, 1.0), np.array([[7.1, 0.0], [-3.0, 0.0], [3.0, 3.0]])).any()


def test_horizontal_cone_matches_the_hand_computed_region():
    """Horizontal axis, band at height offset m ≥ 0 from the apex: F = {x tanα ≥ sqrt(y² + m²),
    x² + y² ≤ R² − m²}; near blind zone m / tanα, reach sqrt(R² − m²)."""
    m = 1.5  # band [2.5, 3.5] with the apex at 1.0
    rf = fov.reduced_fov(ACC, (2.5, 3.5))
    assert not rf.empty
    assert rf.r_near == pytest.approx(m / math.tan(0.45), abs=1e-7)
    assert rf.r_far == pytest.approx(math.sqrt(49 - m * m), abs=1e-7)
    rng = np.random.default_rng(1)
    pts = rng.uniform([-1, -7], [8, 7], size=(20000, 2))
    x, y = pts[:, 0], pts[:, 1]
    hand = (x * math.tan(0.45) >= np.sqrt(y * y + m * m)) & (x * x + y * y <= 49 - m * m)
    exact = fov.in_reduced_fov(ACC, (2.5, 3.5), pts)
    # away from the boundary (floating point ties) the two agree everywhere
    slack = np.abs(x * math.tan(0.45) - np.sqrt(y * y + m * m)) > 1e-9
    assert np.array_equal(exact[slack], hand[slack])
    assert hand.sum() > 500


def test_a_target_beyond_the_cone_height_reach_is_never_seen():
    # highest reachable offset above a horizontal cone: R·sin(α) ≈ 3.045 m above the apex at 1 m
    reach = 7.0 * math.sin(0.45)
    far = fov.reduced_fov(ACC, (1.0 + reach + 0.01, 1.0 + reach + 1.0))
    assert far.empty and len(far.polygon_local) == 0
    grid = np.stack(np.meshgrid(np.linspace(-8, 8, 161), np.linspace(-8, 8, 161)), axis=-1).reshape(-1, 2)
    assert not fov.in_reduced_fov(ACC, far.z_range, grid).any()
    near = fov.reduced_fov(ACC, (1.0 + reach - 0.05, 1.0 + reach + 1.0))
    assert not near.empty


def test_near_blind_zone_grows_with_the_height_difference():
    nears = [fov.reduced_fov(ACC, (1.0 + dz, 1.0 + dz + 0.5)).r_near for dz in (0.0, 0.5, 1.0, 2.0, 2.8)]
    assert nears[0] == pytest.approx(0.0, abs=1e-9)
    assert all(b > a for a, b in zip(nears, nears[1:], strict=False))
    assert nears[2] == pytest.approx(1.0 / math.tan(0.45), abs=1e-7)
    # symmetric below the apex: a band 1 m under it has the same blind zone as one 1 m above
    below = fov.reduced_fov(dataclasses.replace(ACC, apex_height=3.0), (1.5, 2.0))
    assert below.r_near == pytest.approx(1.0 / math.tan(0.45), abs=1e-7)


@pytest.mark.parametrize("acc, band", [(ACC, (0.0, 1.0)), (ACC, (2.5, 3.5)), (TILTED, (2.0, 3.0)),
                                       (TILTED, (0.0, 0.3)), (DOWN, (0.0, 0.5)), (DOWN, (1.0, 1.5)),
                                       (DOWN, (2.5, 3.0))])
def test_exact_test_agrees_with_brute_force_over_heights(acc, band):
    rng = np.random.default_rng(7)
    pts = rng.uniform(-acc.range, acc.range, size=(3000, 2)) + [acc.apex_forward, 0.0]
    exact = fov.in_reduced_fov(acc, band, pts)
    brute = brute_member(acc, band, pts)
    # sampling z can only miss points (it under-approximates); a miss must be a boundary graze
    assert not np.any(brute & ~exact)
    missed = exact & ~brute
    assert missed.sum() <= 0.01 * max(exact.sum(), 1)


@pytest.mark.parametrize("acc, band", [(ACC, (0.0, 1.0)), (ACC, (2.5, 3.5)), (TILTED, (2.0, 3.0)),
                                       (DOWN, (0.0, 0.5)), (DOWN, (1.0, 1.5))])
def test_polygon_is_convex_and_inscribed_in_the_exact_region(acc, band):
    rf = fov.reduced_fov(acc, band)
    poly = rf.polygon_local
    assert geo.polygon_problem(poly) is None  # convex, counter-clockwise, not degenerate
    # vertices on the exact boundary: just inside when pulled to the interior, outside when pushed out
    c = np.array(rf.center)
    assert fov.in_reduced_fov(acc, band, c + (poly - c) * (1 - 1e-6)).all()
    assert not fov.in_reduced_fov(acc, band, c + (poly - c) * (1 + 1e-6)).any()
    # Monte Carlo: the polygon covers the exact region up to thin slivers between vertices
    rng = np.random.default_rng(3)
    pts = rng.uniform(-acc.range, acc.range, size=(40000, 2)) + [acc.apex_forward, 0.0]
    exact = fov.in_reduced_fov(acc, band, pts)
    in_poly = np.array([geo.point_in_convex(poly, p) for p in pts[np.abs(pts[:, 1]) < acc.range]])
    exact = exact[np.abs(pts[:, 1]) < acc.range]
    assert not np.any(in_poly & ~exact)  # inscribed
    assert (exact & ~in_poly).sum() <= 0.01 * exact.sum()
    # the culling disc contains the region, and r_near/r_far bound every member's distance
    inside = pts[np.abs(pts[:, 1]) < acc.range][exact]
    assert np.all(np.hypot(*(inside - c).T) <= rf.radius)
    d = np.hypot(inside[:, 0], inside[:, 1])
    assert d.min() >= rf.r_near - 1e-9 and d.max() <= rf.r_far + 0.01


def test_looking_down_from_high_covers_the_ground_under_the_apex():
    steep = AccurateCfg(apex_height=2.0, elevation=-1.3, half_angle=0.45, range=5.0)
    rf = fov.reduced_fov(steep, (0.0, 0.2))
    assert rf.r_near == 0.0
    assert fov.in_reduced_fov(steep, (0.0, 0.2), np.array([[0.05, 0.0]])).all()


def test_world_polygon_follows_the_pose():
    rf = fov.reduced_fov(ACC, (2.5, 3.5))
    pose = (10.0, 5.0, math.pi / 2)
    world = fov.fov_polygon_world(rf, pose)
    # heading +y: the local x axis maps to +y
    assert np.allclose(world[0], [10.0, 5.0 + rf.polygon_local[0, 0]])
    assert np.allclose(fov.to_local(pose, world), rf.polygon_local)
    assert fov.reduced_fov(ACC, (2.5, 3.5)) is rf  # cached per band


@pytest.mark.parametrize("shape,axis", [((5, 2), 0), ((7,), 0), ((3, 6, 2), -2), ((6, 2), -2), ((4, 5, 2), 1),
                                        ((1, 2), 0), ((2, 3, 2), 2)])
def test_nxt_is_np_roll_by_minus_one(shape: tuple[int, ...], axis: int) -> None:
    """geo.nxt (the next vertex of every vertex) is np.roll(a, -1, axis), value for value."""
    a = np.random.default_rng(len(shape) * 10 + axis).normal(size=shape)
    assert np.array_equal(geo.nxt(a, axis), np.roll(a, -1, axis=axis))

"""bridge/grid.py: the rasterisation of obstacles for /map, against brute force and Monte Carlo."""

from __future__ import annotations

import numpy as np
import pytest

from hysense.bridge import grid
from hysense.runtime import geometry as geo


def _polys(rng: np.random.Generator, n: int, size: float) -> list[np.ndarray]:
    out = []
    for _ in range(n):
        cx, cy = rng.uniform(0, size, 2)
        out.append(geo.regular_polygon(cx, cy, rng.uniform(0.2, 3.0), int(rng.integers(3, 8)), rng.uniform(0, 6.3)))
    return out


def _cell(i: int, j: int, res: float) -> np.ndarray:
    return geo.rect(i * res, j * res, (i + 1) * res, (j + 1) * res)


@pytest.mark.parametrize("seed", range(6))
def test_rasterise_marks_exactly_the_cells_a_convex_obstacle_meets(seed: int) -> None:
    """Brute force: a cell (square) is occupied iff it overlaps a polygon by the separating-axis test
    (runtime/geometry.py convex_overlap), apart from cells that only touch a polygon along a line or
    at a point, which either answer may count."""
    rng = np.random.default_rng(seed)
    size, res = (12.0, 9.0), float(rng.choice([0.25, 0.5, 0.7]))
    polys = _polys(rng, 5, 9.0)
    occ = grid.rasterise(polys, size, res)
    ny, nx = grid.shape(size, res)
    assert occ.shape == (ny, nx) == (int(np.ceil(9 / res - 1e-9)), int(np.ceil(12 / res - 1e-9)))
    for j in range(ny):
        for i in range(nx):
            sq = _cell(i, j, res)
            overlaps = any(geo.convex_overlap(p, sq) for p in polys)
            clear = not any(geo.convex_overlap(p, sq, margin=1e-6) for p in polys)  # (margin: closer than that)
            if overlaps and not clear:
                assert occ[j, i], (i, j)
            if clear:
                assert not occ[j, i], (i, j)


def test_every_point_of_an_obstacle_lies_in_an_occupied_cell_monte_carlo() -> None:
    rng = np.random.default_rng(7)
    size, res = (20.0, 20.0), 0.25
    polys = _polys(rng, 8, 20.0)
    occ = grid.rasterise(polys, size, res)
    for p in polys:
        lo, hi = p.min(axis=0), p.max(axis=0)
        pts = rng.uniform(lo, hi, (4000, 2))
        pts = pts[[geo.point_in_convex(p, q) for q in pts]]
        pts = pts[(pts[:, 0] < 20) & (pts[:, 1] < 20) & (pts >= 0).all(axis=1)]
        assert len(pts) > 100
        assert occ[(pts[:, 1] // res).astype(int), (pts[:, 0] // res).astype(int)].all()
    # vertices and points on the edges too
    for p in polys:
        for a, b in zip(p, np.roll(p, -1, axis=0), strict=True):
            for s in np.linspace(0, 1, 50):
                x, y = a + s * (b - a)
                if 0 <= x < 20 and 0 <= y < 20:
                    assert occ[int(y // res), int(x // res)]


def test_analytic_square_and_grid_edges() -> None:
    # a 1 × 1 m square at (2, 3) on 0.5 m cells: exactly the 2 × 2 cells inside, plus the row and column
    # its closed top and right edges lie on (points of the obstacle on x = 3 and y = 4 are in those cells)
    occ = grid.rasterise([geo.rect(2.0, 3.0, 3.0, 4.0)], (10.0, 10.0), 0.5)
    assert {(int(i), int(j)) for j, i in zip(*np.nonzero(occ), strict=True)} == \
        {(i, j) for i in (4, 5, 6) for j in (6, 7, 8)}
    # an obstacle past the workspace's edge is clipped, not an error
    assert grid.rasterise([geo.rect(9.0, 9.0, 12.0, 12.0)], (10.0, 10.0), 1.0)[9, 9]
    with pytest.raises(ValueError):
        grid.shape((10.0, 10.0), 0.0)


def test_occupancy_values_known_and_unknown_space() -> None:
    polys = [geo.rect(1.0, 1.0, 2.0, 2.0)]
    known = grid.occupancy(polys, (4.0, 4.0), 1.0, all_known=True)
    assert known.dtype == np.int8 and known[1, 1] == 100 and (known[known != 100] == 0).all()
    seen = np.zeros((2, 2), dtype=bool)  # coverage cells of 2 m, indexed [i, j]
    seen[1, 0] = True  # x in [2, 4), y in [0, 2)
    m = grid.occupancy(polys, (4.0, 4.0), 1.0, all_known=False, seen=seen, seen_cell=2.0)
    assert m[1, 1] == 100  # an obstacle known is occupied whether seen or not
    assert m[0, 2] == m[0, 3] == m[1, 3] == 0 and m[1, 2] == 100  # seen: free, but for the obstacle's edge x = 2
    assert m[3, 0] == -1 and m[0, 0] == -1 and m[3, 3] == -1  # not seen yet: unknown
    cov = grid.coverage_grid(seen)
    assert cov.shape == (2, 2) and cov[0, 1] == 0 and cov[1, 0] == -1 and cov[0, 0] == -1

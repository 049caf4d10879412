"""Occupancy grids of the workspace for ``/map`` and ``/hysense/coverage`` (nav_msgs/OccupancyGrid), pure numpy.

A grid has square cells of side ``resolution`` over the workspace ``[0, W] × [0, H]`` (frame ``world``,
origin at (0, 0), no rotation): ``nx = ceil(W / resolution)`` columns and ``ny = ceil(H / resolution)``
rows, and OccupancyGrid's ``data`` is row-major from (0, 0), x fastest (``grid[j, i]``: row j is y index j).

- :func:`rasterise`: the cells a set of polygons touch. A cell is occupied when it holds a point of a polygon
  (conservative: every point of every obstacle lies in an occupied cell). A cell holds a point of a
  polygon exactly when its centre is inside the polygon or the polygon's boundary passes through the
  cell (a cell the boundary misses lies wholly inside or wholly outside), so this marks the cells whose
  centre is inside (even-odd rule) and the cells every edge passes through (per column of cells, the
  rows the edge spans over that column's x interval).
- :func:`occupancy`: ``/map``'s values: 100 on the known obstacles' cells, 0 (free) elsewhere when every
  obstacle is known a priori (``prior.obstacles = "all"``), otherwise 0 only where the team's wide FOV
  has looked (the coverage grid) and −1 (unknown) where nothing has been seen yet.
- :func:`coverage_grid`: ``/hysense/coverage``'s values from the coordinator's grid: 0 on seen cells,
  −1 on unseen ones (in its own cells, ``coordinator.coverage_cell``).
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

OCCUPIED, FREE, UNKNOWN = 100, 0, -1
RESOLUTION = 0.25  # m, /map's cell: a tenth of the paper's smallest obstacle side, 40 000 cells on 50 × 50 m


def shape(size: Sequence[float], resolution: float) -> tuple[int, int]:
    """(ny, nx) of a grid of ``resolution`` cells over a ``size`` workspace."""
    if not (resolution > 0 and math.isfinite(resolution)):
        raise ValueError(f"grid resolution: expected a positive size, got {resolution}")
    ny = max(1, math.ceil(float(size[1]) / resolution - 1e-9))
    return ny, max(1, math.ceil(float(size[0]) / resolution - 1e-9))


def _inside(poly: np.ndarray, pts: np.ndarray) -> np.ndarray:
    """Even-odd point-in-polygon of (m, 2) points."""
    x, y = pts[:, 0:1], pts[:, 1:2]
    a, b = poly, np.roll(poly, -1, axis=0)
    ay, by = a[:, 1][None, :], b[:, 1][None, :]
    crosses = (ay > y) != (by > y)
    with np.errstate(divide="ignore", invalid="ignore"):
        xc = a[:, 0][None, :] + (y - ay) * (b[:, 0] - a[:, 0])[None, :] / (by - ay)
    return (np.count_nonzero(crosses & (x < xc), axis=1) % 2) == 1


def _edge_cells(grid: np.ndarray, a: np.ndarray, b: np.ndarray, res: float) -> None:
    """Mark every cell holding a point of the segment a-b (cells are half-open, [i·res, (i+1)·res);
    over a column the rows spanned are taken over the closed x interval, which can only add cells)."""
    ny, nx = grid.shape
    (x0, y0), (x1, y1) = a, b
    if x0 > x1:
        x0, y0, x1, y1 = x1, y1, x0, y0
    c0, c1 = int(math.floor(x0 / res)), int(math.floor(x1 / res))
    for c in range(max(c0, 0), min(c1, nx - 1) + 1):
        if x1 > x0:  # the segment's y over this column's x interval (clipped to the segment)
            lo, hi = max(x0, c * res), min(x1, (c + 1) * res)
            ya, yb = y0 + (lo - x0) * (y1 - y0) / (x1 - x0), y0 + (hi - x0) * (y1 - y0) / (x1 - x0)
        else:
            ya, yb = y0, y1
        r0, r1 = int(math.floor(min(ya, yb) / res)), int(math.floor(max(ya, yb) / res))
        if r1 >= 0 and r0 < ny:
            grid[max(r0, 0):min(r1, ny - 1) + 1, c] = True


def rasterise(polygons: Sequence[Sequence[Sequence[float]]], size: Sequence[float],
              resolution: float = RESOLUTION) -> np.ndarray:
    """(ny, nx) booleans: the cells that meet any of ``polygons`` (module docstring)."""
    ny, nx = shape(size, resolution)
    grid = np.zeros((ny, nx), dtype=bool)
    for p in polygons:
        poly = np.asarray(p, dtype=np.float64).reshape(-1, 2)
        if len(poly) < 2:
            continue
        lo, hi = poly.min(axis=0), poly.max(axis=0)
        i0, i1 = max(int(lo[0] // resolution), 0), min(int(hi[0] // resolution), nx - 1)
        j0, j1 = max(int(lo[1] // resolution), 0), min(int(hi[1] // resolution), ny - 1)
        if i0 <= i1 and j0 <= j1 and len(poly) >= 3:
            ii, jj = np.meshgrid(np.arange(i0, i1 + 1), np.arange(j0, j1 + 1))
            centres = np.stack([(ii.ravel() + 0.5) * resolution, (jj.ravel() + 0.5) * resolution], axis=1)
            grid[jj.ravel()[_inside(poly, centres)], ii.ravel()[_inside(poly, centres)]] = True
        for a, b in zip(poly, np.roll(poly, -1, axis=0), strict=True):
            _edge_cells(grid, a, b, resolution)
    return grid


def occupancy(polygons: Sequence[Sequence[Sequence[float]]], size: Sequence[float], resolution: float = RESOLUTION,
              all_known: bool = True, seen: np.ndarray | None = None, seen_cell: float = 0.0) -> np.ndarray:
    """``/map``'s int8 (ny, nx) values (module docstring). ``seen``: the coverage grid, (nx_c, ny_c)
    booleans indexed [i, j] as runtime/coverage.py keeps it, in cells of ``seen_cell`` m; a map cell is
    free when the coverage cell holding its centre is seen."""
    ny, nx = shape(size, resolution)
    out = np.full((ny, nx), FREE if all_known else UNKNOWN, dtype=np.int8)
    if not all_known and seen is not None and seen.size and seen_cell > 0:
        ci = np.minimum(((np.arange(nx) + 0.5) * resolution / seen_cell).astype(int), seen.shape[0] - 1)
        cj = np.minimum(((np.arange(ny) + 0.5) * resolution / seen_cell).astype(int), seen.shape[1] - 1)
        out[seen[np.ix_(ci, cj)].T] = FREE
    out[rasterise(polygons, size, resolution)] = OCCUPIED
    return out


def coverage_grid(seen: np.ndarray) -> np.ndarray:
    """``/hysense/coverage``'s int8 (ny, nx) values from the coverage grid ``seen`` [i, j]: 0 seen, −1 not."""
    return np.where(np.asarray(seen, dtype=bool).T, FREE, UNKNOWN).astype(np.int8)

"""Path distances on the known map (a coarse occupancy grid, 8-connected, Dijkstra by scipy).

Used by the EXPLOIT ordering (agents.value, refinement 2) and by the lawnmower baseline to measure how
much farther than the straight line a goal is once the known obstacles are walked around. The detour
at a point p is D(p) − D0(p): D the grid path distance to the goal through free cells, D0 the same
distance on an empty grid. Both carry the same grid-metric error, so the detour is exactly 0 wherever
the known map does not get in the way, and it is the extra length of the way around otherwise.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np
from scipy.sparse import coo_matrix, csr_matrix
from scipy.sparse.csgraph import dijkstra

from hysense.agents.known_map import KnownMap
from hysense.runtime import geometry as geo

_SQ2 = math.sqrt(2.0)
_EMPTY: dict[tuple[int, int, float], csr_matrix] = {}  # the graph of the empty grid, per grid shape


def _near_box(centres: np.ndarray, poly: np.ndarray, reach: float) -> np.ndarray:
    """Indices of the centres in poly's bounding box grown by ``reach`` (a superset of those within
    ``reach`` of poly)."""
    lo = poly.min(axis=0) - reach
    hi = poly.max(axis=0) + reach
    x, y = centres[:, 0], centres[:, 1]
    return np.flatnonzero((x >= lo[0]) & (x <= hi[0]) & (y >= lo[1]) & (y <= hi[1]))


class Grid:
    """The known map's free space at resolution ``cell`` (a cell is free when its centre has clearance)."""

    def __init__(self, km: KnownMap, cell: float = 0.5):
        self.cell = cell
        w, h = km.size
        self.nx = max(1, int(math.ceil(w / cell)))
        self.ny = max(1, int(math.ceil(h / cell)))
        xs = (np.arange(self.nx) + 0.5) * cell
        ys = (np.arange(self.ny) + 0.5) * cell
        cx, cy = np.meshgrid(xs, ys, indexing="ij")
        self.centres = np.stack([cx.ravel(), cy.ravel()], axis=1)
        fine = km._grid(self.centres) - km.inflation  # clearance at the cell centres
        self.free = fine > 0.0
        self.version = km.version
        self._graph = self._build(self.free)
        shape = (self.nx, self.ny, float(cell))
        if shape not in _EMPTY:  # the same for every map of this size: built once per process
            _EMPTY[shape] = self._build(np.ones_like(self.free))
        self._graph0 = _EMPTY[shape]

    def _build(self, free: np.ndarray) -> csr_matrix:
        idx = np.arange(self.nx * self.ny).reshape(self.nx, self.ny)
        fr = free.reshape(self.nx, self.ny)
        rows, cols, wts = [], [], []
        for di, dj, wt in ((1, 0, 1.0), (0, 1, 1.0), (1, 1, _SQ2), (1, -1, _SQ2)):
            j0, j1 = max(0, -dj), self.ny - max(0, dj)
            a = idx[0: self.nx - di, j0: j1]
            b = idx[di: self.nx, j0 + dj: j1 + dj]
            ok = fr.ravel()[a.ravel()] & fr.ravel()[b.ravel()]
            rows.append(a.ravel()[ok])
            cols.append(b.ravel()[ok])
            wts.append(np.full(int(ok.sum()), wt * self.cell))
        n = self.nx * self.ny + 1  # the last node is the virtual source
        r = np.concatenate(rows)
        c = np.concatenate(cols)
        w = np.concatenate(wts)
        return (coo_matrix((np.concatenate([w, w]), (np.concatenate([r, c]), np.concatenate([c, r]))),
                           shape=(n, n))).tocsr()

    def index(self, pts: np.ndarray) -> np.ndarray:
        pts = np.asarray(pts, dtype=float).reshape(-1, 2)
        i = np.clip((pts[:, 0] / self.cell).astype(int), 0, self.nx - 1)
        j = np.clip((pts[:, 1] / self.cell).astype(int), 0, self.ny - 1)
        return i * self.ny + j

    def sources(self, goal: np.ndarray, reach: float) -> tuple[np.ndarray, np.ndarray]:
        """The source cells of a field to ``goal`` (those within ``reach``, else the nearest one) and
        the straight distance from goal to each cell (exact at the sources; elsewhere it may be inf)."""
        g = np.asarray(goal, dtype=float).reshape(-1, 2)
        reach = max(reach, self.cell * _SQ2)
        if len(g) >= 3:
            poly = geo.as_poly(g)
            near = _near_box(self.centres, poly, reach)  # farther cells cannot be sources
            d_src = np.full(len(self.centres), math.inf)
            d_src[near] = geo.point_polygon_distance(poly, self.centres[near])
            src = near[d_src[near] <= reach]
            if len(src) == 0:  # no cell that near: the nearest of all is the source
                d_src = geo.point_polygon_distance(poly, self.centres)
        else:
            d_src = np.linalg.norm(self.centres - g[0], axis=1)
            src = np.flatnonzero(d_src <= reach)
        if len(src) == 0:
            src = np.array([int(np.argmin(d_src))])
        return src, d_src

    def field(self, goal: np.ndarray, reach: float, dist0: np.ndarray | None = None) -> DetourField:
        """Path distance to the goal polygon (or point, shape (1, 2)) from every cell; cells within
        ``reach`` of the goal are the sources, each starting at its straight distance. ``dist0``, the
        same on the empty grid, depends on the goal only: pass the one of an earlier field to the same
        goal on a grid of the same shape to skip computing it again."""
        src, d_src = self.sources(goal, reach)
        dist = self._from_sources(self._graph, src, d_src, self.free)
        if dist0 is None:
            dist0 = self._from_sources(self._graph0, src, d_src, np.ones_like(self.free))
        return DetourField(self, dist, dist0)

    def _from_sources(self, graph: csr_matrix, src: np.ndarray, d_src: np.ndarray, free: np.ndarray) -> np.ndarray:
        n = self.nx * self.ny
        src = src[free[src]] if free[src].any() else src
        extra = coo_matrix((np.maximum(d_src[src], 1e-9), (np.full(len(src), n), src)), shape=graph.shape)
        d = dijkstra((graph + extra).tocsr(), directed=True, indices=n)
        return d[:n]


class DetourField:
    """Callable: points (m, 2) → detour D − D0 (m, capped at ``cap``)."""

    def __init__(self, grid: Grid, dist: np.ndarray, dist0: np.ndarray, cap: float = 60.0):
        self.grid = grid
        self.dist = dist
        self.dist0 = dist0
        self.cap = cap

    def __call__(self, pts: np.ndarray) -> np.ndarray:
        i = self.grid.index(pts)
        d = self.dist[i] - self.dist0[i]
        return np.clip(np.where(np.isfinite(d), d, self.cap), 0.0, self.cap)


class DetourCache:
    """Fields per goal key, rebuilt when the known map's version changes."""

    def __init__(self, cell: float = 0.5):
        self.cell = cell
        self._grid: Grid | None = None
        self._fields: dict[object, DetourField] = {}
        # the empty-grid distances per (goal, reach), kept across map changes (they do not depend on
        # the map): a map change then costs one Dijkstra per goal instead of two
        self._dist0: dict[tuple[tuple[int, ...], bytes, float], np.ndarray] = {}

    def prepare(self, km: KnownMap) -> None:
        """Build the grid of ``km`` now (a robot does it before its mission starts)."""
        if self._grid is None or self._grid.version != km.version:
            self._grid = Grid(km, self.cell)
            self._fields.clear()

    def get(self, km: KnownMap, key: object, goal: Sequence[Sequence[float]] | np.ndarray,
            reach: float = 1.0) -> DetourField:
        self.prepare(km)
        grid = self._grid
        assert grid is not None
        f = self._fields.get(key)
        if f is None:
            g = np.ascontiguousarray(goal, dtype=float)
            k0 = ((grid.nx, grid.ny, *g.shape), g.tobytes(), float(reach))
            f = self._fields[key] = grid.field(g, reach, self._dist0.get(k0))
            if len(self._dist0) > 256:
                self._dist0.clear()
            self._dist0[k0] = f.dist0
        return f

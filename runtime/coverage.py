"""Where the wide FOV G has looked: a grid over the workspace, pure numpy.

A cell is *seen* from a pose when its centre lies in G placed at that pose (a sector of radius R_G and
full angle ``fov`` ahead of the robot: the paper's half disc when fov = π) and the segment
from the robot to the centre crosses no known obstacle. A cell whose centre lies inside an obstacle is
never seen (every segment to it crosses the obstacle's boundary). The coordinator keeps the team's
grid (``coordinator.coverage``); agents value milestones by it (``agents.frontier``); the launcher
scores the share seen at the end. Both sides use these functions, so they agree cell for cell.

On the wire (``Coverage.rows``) a grid is run-length coded row by row: row j (the cells of y index j,
x from 0 to nx−1) is a list of run lengths alternating unseen, seen, unseen, …, starting with unseen
(so a row that starts seen begins with a 0); the lengths add up to nx.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Sequence

import numpy as np

from hysense.runtime import geometry as geo


@dataclasses.dataclass(frozen=True)
class GridSpec:
    """A grid of square cells of side ``cell`` over a ``size`` workspace, indexed [i (x), j (y)]."""

    size: tuple[float, float]
    cell: float

    def __post_init__(self) -> None:
        if not (self.cell > 0 and math.isfinite(self.cell)):
            raise ValueError(f"coverage cell: expected a positive size, got {self.cell}")

    @property
    def nx(self) -> int:
        return max(1, int(math.ceil(self.size[0] / self.cell - 1e-9)))

    @property
    def ny(self) -> int:
        return max(1, int(math.ceil(self.size[1] / self.cell - 1e-9)))

    @property
    def shape(self) -> tuple[int, int]:
        return self.nx, self.ny

    def centres(self) -> np.ndarray:
        """(nx, ny, 2) cell centres."""
        xs = (np.arange(self.nx) + 0.5) * self.cell
        ys = (np.arange(self.ny) + 0.5) * self.cell
        cx, cy = np.meshgrid(xs, ys, indexing="ij")
        return np.stack([cx, cy], axis=-1)

    def empty(self) -> np.ndarray:
        return np.zeros(self.shape, dtype=bool)


def in_sector(pts: np.ndarray, pose: Sequence[float], radius: float, fov: float) -> np.ndarray:
    """Points (..., 2) inside G at ``pose``: within ``radius`` and within fov/2 of the heading (the
    robot's own position counts as inside)."""
    pts = np.asarray(pts, dtype=float)
    dx = pts[..., 0] - float(pose[0])
    dy = pts[..., 1] - float(pose[1])
    r = np.hypot(dx, dy)
    ang = np.arctan2(dy, dx) - float(pose[2])
    ang = (ang + np.pi) % (2 * np.pi) - np.pi
    return (r <= radius) & ((np.abs(ang) <= 0.5 * fov + 1e-12) | (r < 1e-9))


@dataclasses.dataclass(frozen=True)
class Occluders:
    """The edges of the polygons that block G's view, gathered once for many poses."""

    a: np.ndarray  # (E, 2) edge starts
    b: np.ndarray  # (E, 2) edge ends
    first: np.ndarray  # (P,) index of each polygon's first edge
    lo: np.ndarray  # (P, 2) bounding boxes
    hi: np.ndarray

    @classmethod
    def of(cls, polygons: Sequence[np.ndarray] | Occluders) -> Occluders:
        if isinstance(polygons, Occluders):
            return polygons
        ps = [np.asarray(p, dtype=float).reshape(-1, 2) for p in polygons]
        if not ps:
            z = np.zeros((0, 2))
            return cls(z, z, np.zeros(0, dtype=int), z, z)
        return cls(np.concatenate(ps), np.concatenate([np.roll(p, -1, axis=0) for p in ps]),
                   np.cumsum([0] + [len(p) for p in ps[:-1]]), np.array([p.min(axis=0) for p in ps]),
                   np.array([p.max(axis=0) for p in ps]))

    def __len__(self) -> int:
        return len(self.first)

    def contains(self, pt: Sequence[float]) -> bool:
        """Is ``pt`` inside some polygon (even-odd crossings of a ray toward +x, per polygon)?"""
        x, y = float(pt[0]), float(pt[1])
        if not len(self) or not ((self.lo[:, 0] <= x) & (x <= self.hi[:, 0])
                                 & (self.lo[:, 1] <= y) & (y <= self.hi[:, 1])).any():
            return False
        a, b = self.a, self.b
        straddle = (a[:, 1] > y) != (b[:, 1] > y)
        with np.errstate(divide="ignore", invalid="ignore"):
            xc = a[:, 0] + (y - a[:, 1]) * (b[:, 0] - a[:, 0]) / (b[:, 1] - a[:, 1])
        cross = (straddle & (xc > x)).astype(int)
        return bool((np.add.reduceat(cross, self.first) % 2).any())


def segments_blocked(origin: Sequence[float], ends: np.ndarray,
                     polygons: Sequence[np.ndarray] | Occluders) -> np.ndarray:
    """(m,) for segments origin → ends[i] (m, 2): does the segment touch an edge of any polygon?
    (A segment that ends inside a polygon crosses its boundary, so it is blocked too.)"""
    ends = np.asarray(ends, dtype=float).reshape(-1, 2)
    occ = Occluders.of(polygons)
    a, b = occ.a, occ.b
    if len(a) == 0 or len(ends) == 0:
        return np.zeros(len(ends), dtype=bool)
    o = np.asarray(origin, dtype=float)[:2]
    d = ends - o  # (m, 2)
    e = b - a  # (E, 2)
    # solve o + t d = a + u e for every (segment, edge) pair
    den = d[:, None, 0] * e[None, :, 1] - d[:, None, 1] * e[None, :, 0]  # (m, E)
    ao = a[None, :, :] - o[None, None, :]  # (1, E, 2)
    t_num = ao[..., 0] * e[None, :, 1] - ao[..., 1] * e[None, :, 0]
    u_num = ao[..., 0] * d[:, None, 1] - ao[..., 1] * d[:, None, 0]
    with np.errstate(divide="ignore", invalid="ignore"):
        t = t_num / den
        u = u_num / den
    hit = (np.abs(den) > 1e-12) & (t >= 0.0) & (t <= 1.0) & (u >= 0.0) & (u <= 1.0)
    return hit.any(axis=1)


def seen_cells(spec: GridSpec, pose: Sequence[float], radius: float, fov: float,
               obstacles: Sequence[np.ndarray] | Occluders, centres: np.ndarray | None = None) -> np.ndarray:
    """(nx, ny) bool: the cells seen from ``pose`` (module doc), line of sight past ``obstacles``
    (from a pose inside an obstacle, none: every segment from there meets it)."""
    c = spec.centres() if centres is None else centres
    out = in_sector(c, pose, radius, fov)
    occ = Occluders.of(obstacles)
    if len(occ) and occ.contains(pose):
        return np.zeros_like(out)
    idx = np.flatnonzero(out.ravel())
    if len(idx) and len(occ):
        blocked = segments_blocked(pose, c.reshape(-1, 2)[idx], occ)
        flat = out.ravel()
        flat[idx[blocked]] = False
        out = flat.reshape(out.shape)
    return out


def free_cells(spec: GridSpec, obstacles: Sequence[geo.Points]) -> np.ndarray:
    """(nx, ny) bool: the cells whose centre lies inside no obstacle (the ones that can be seen)."""
    c = spec.centres().reshape(-1, 2)
    inside = np.zeros(len(c), dtype=bool)
    for p in obstacles:
        poly = geo.as_poly(p)
        inside |= geo.point_polygon_distance(poly, c) <= 0.0
    return ~inside.reshape(spec.shape)


def encode_rows(grid: np.ndarray) -> list[list[int]]:
    """Run-length rows of a (nx, ny) grid (module doc)."""
    g = np.asarray(grid, dtype=bool)
    rows = []
    for j in range(g.shape[1]):
        row = g[:, j]
        change = np.flatnonzero(row[1:] != row[:-1]) + 1
        bounds = np.concatenate([[0], change, [len(row)]])
        runs = np.diff(bounds).tolist()
        if len(row) and row[0]:
            runs = [0, *runs]
        rows.append([int(r) for r in runs])
    return rows


def decode_rows(rows: Sequence[Sequence[int]], nx: int, ny: int) -> np.ndarray:
    """The (nx, ny) grid of run-length rows; ValueError when they do not fit the shape."""
    if len(rows) != ny:
        raise ValueError(f"coverage: {len(rows)} rows for a grid of {ny}")
    g = np.zeros((nx, ny), dtype=bool)
    for j, runs in enumerate(rows):
        if any(int(r) < 0 for r in runs) or sum(int(r) for r in runs) != nx:
            raise ValueError(f"coverage: row {j} does not add up to {nx} cells")
        x = 0
        for n, r in enumerate(runs):
            if n % 2:
                g[x:x + int(r), j] = True
            x += int(r)
    return g

"""The robot's own known map: prior and detected obstacles, grounded targets and the workspace
boundary, in a pymunk space of its own, inflated by the robot's radius (plus a margin).

The boundary is an obstacle like any other for every query: the collision checks and the clearance
grid hold it, and the potential field (7)/(11) sees it through ``polygons_near`` as four walls (boxes
of thickness ``WALL`` just outside the workspace, as the world models it). ``polygons`` holds only
the obstacles and targets themselves (what blocks a line of sight or covers a cell).

Never the world's truth: only what the scenario's public view, the coordinator's map and the robot's
own detections say. Collision checks are exact pymunk segment queries (the robot's radius as the
query radius, the margin as the shapes' radius: together the Minkowski sum of each polygon with a disc
of radius r + margin). A precomputed clearance grid answers most queries at once: a segment whose
midpoint lies far enough from every obstacle (the grid value at the nearest cell centre, less the
cell's half diagonal and half the segment) is free without asking pymunk; only the rest go to the
exact query.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Sequence

import numpy as np
import pymunk

from hysense.runtime import geometry as geo

WALL = 1.0  # m, thickness of the boundary walls (as world.physics.WALL)
GROUND_CLEARANCE = 0.5  # m, as runtime.scenario.GROUND_CLEARANCE: a lower band below it collides
_CAT = 0x1
_FILTER = pymunk.ShapeFilter(categories=_CAT, mask=_CAT)


class KnownMap:
    """Obstacles known to one robot. ``version`` grows with every change."""

    def __init__(self, size: tuple[float, float], radius: float, margin: float = 0.1, cell: float = 0.1,
                 cap: float = 3.0):
        self.size = (float(size[0]), float(size[1]))
        self.radius = float(radius)
        self.margin = float(margin)
        self.inflation = self.radius + self.margin
        self.cell = float(cell)
        self.cap = float(cap)
        self.version = 0
        self.polygons: dict[tuple[str, int], np.ndarray] = {}
        self._bbox: dict[tuple[str, int], tuple[float, float, float, float]] = {}
        self.space = pymunk.Space()
        self._shapes: dict[tuple[str, int], pymunk.Shape] = {}
        w, h = self.size
        self.nx = int(math.ceil(w / self.cell))
        self.ny = int(math.ceil(h / self.cell))
        xs = (np.arange(self.nx) + 0.5) * self.cell
        ys = (np.arange(self.ny) + 0.5) * self.cell
        self._cx, self._cy = np.meshgrid(xs, ys, indexing="ij")
        # distance of each cell centre to the nearest obstacle or boundary, capped
        bound = np.minimum(np.minimum(self._cx, w - self._cx), np.minimum(self._cy, h - self._cy))
        self.dist = np.minimum(bound, self.cap)
        body = self.space.static_body
        corners = [(0.0, 0.0), (w, 0.0), (w, h), (0.0, h)]
        for i in range(4):
            seg = pymunk.Segment(body, corners[i], corners[(i + 1) % 4], self.margin)
            seg.filter = _FILTER
            self.space.add(seg)
        self._slack = self.cell * math.sqrt(0.5)
        t = WALL
        self.walls: list[np.ndarray] = [geo.rect(-t, -t, w + t, 0.0), geo.rect(-t, h, w + t, h + t),
                                        geo.rect(-t, 0.0, 0.0, h), geo.rect(w, 0.0, w + t, h)]

    # ------------------------------------------------------------------ contents

    def has(self, kind: str, oid: int) -> bool:
        return (kind, int(oid)) in self.polygons

    def add_obstacle(self, oid: int, polygon: Sequence[Sequence[float]]) -> bool:
        """Add (or ignore a repeat of) obstacle ``oid``. True if the map changed."""
        return self._add(("obstacle", int(oid)), polygon)

    def add_target(self, tid: int, polygon: Sequence[Sequence[float]], z_range: Sequence[float]) -> bool:
        """A grounded target (lower band below the platform) is an obstacle; an airborne one is not."""
        if float(z_range[0]) >= GROUND_CLEARANCE:
            return False
        return self._add(("target", int(tid)), polygon)

    def add_many(self, obstacles: Iterable[tuple[int, Sequence[Sequence[float]]]] = (),
                 targets: Iterable[tuple[int, Sequence[Sequence[float]], Sequence[float]]] = ()) -> bool:
        changed = False
        for oid, poly in obstacles:
            changed |= self.add_obstacle(oid, poly)
        for tid, poly, z in targets:
            changed |= self.add_target(tid, poly, z)
        return changed

    def _add(self, key: tuple[str, int], polygon: Sequence[Sequence[float]]) -> bool:
        if key in self.polygons:
            return False
        p = geo.as_poly(polygon)
        self.polygons[key] = p
        self._bbox[key] = (float(p[:, 0].min()), float(p[:, 1].min()), float(p[:, 0].max()), float(p[:, 1].max()))
        shape = pymunk.Poly(self.space.static_body, [(float(q[0]), float(q[1])) for q in p], radius=self.margin)
        shape.filter = _FILTER
        self.space.add(shape)
        self._shapes[key] = shape
        self._update_grid(p)
        self.version += 1
        return True

    def polygons_near(self, xy: Sequence[float], radius: float, reach: float) -> list[np.ndarray]:
        """The known polygons p with ``point_polygon_distance(p, xy) - radius <= reach``, in the order
        of ``polygons``, then the boundary walls within that reach: the obstacles the potential field
        (7)/(11) sees. Without the walls the field would push a robot straight through the boundary
        (away from a neighbour near a corner, say). A polygon whose bounding box is already farther
        than that is skipped without the exact distance (the box holds the polygon, so the box's
        distance is never larger); a wall's distance is its box's."""
        x, y = float(xy[0]), float(xy[1])
        pt = np.asarray([(x, y)])
        out = []
        for key, p in self.polygons.items():
            x0, y0, x1, y1 = self._bbox[key]
            dx = max(x0 - x, 0.0, x - x1)
            dy = max(y0 - y, 0.0, y - y1)
            if math.hypot(dx, dy) - radius > reach + 1e-9:
                continue
            if geo.point_polygon_distance(p, pt)[0] - radius <= reach:
                out.append(p)
        for p in self.walls:
            if geo.point_polygon_distance(p, pt)[0] - radius <= reach:
                out.append(p)
        return out

    def _update_grid(self, p: np.ndarray) -> None:
        lo = p.min(axis=0) - self.cap
        hi = p.max(axis=0) + self.cap
        i0 = max(0, int(lo[0] / self.cell))
        i1 = min(self.nx, int(math.ceil(hi[0] / self.cell)) + 1)
        j0 = max(0, int(lo[1] / self.cell))
        j1 = min(self.ny, int(math.ceil(hi[1] / self.cell)) + 1)
        if i0 >= i1 or j0 >= j1:
            return
        cx = self._cx[i0:i1, j0:j1]
        cy = self._cy[i0:i1, j0:j1]
        pts = np.stack([cx.ravel(), cy.ravel()], axis=1)
        d = geo.point_polygon_distance(p, pts).reshape(cx.shape)
        self.dist[i0:i1, j0:j1] = np.minimum(self.dist[i0:i1, j0:j1], d)

    # ------------------------------------------------------------------ queries

    def _grid(self, pts: np.ndarray) -> np.ndarray:
        i = np.clip((pts[..., 0] / self.cell).astype(int), 0, self.nx - 1)
        j = np.clip((pts[..., 1] / self.cell).astype(int), 0, self.ny - 1)
        return self.dist[i, j]

    def clearance_lower(self, pts: np.ndarray) -> np.ndarray:
        """A lower bound of each point's clearance (distance to the nearest obstacle less r + margin)."""
        pts = np.asarray(pts, dtype=float)
        d = self._grid(pts) - self._slack - self.inflation
        w, h = self.size
        outside = (pts[..., 0] < 0) | (pts[..., 1] < 0) | (pts[..., 0] > w) | (pts[..., 1] > h)
        return np.where(outside, -self.inflation, d)

    def clearance(self, pt: geo.Point) -> float:
        """Exact clearance of one point: distance to the nearest obstacle or boundary less r + margin."""
        x, y = float(pt[0]), float(pt[1])
        w, h = self.size
        best = min(x, y, w - x, h - y)
        q = np.array([[x, y]])
        for key, p in self.polygons.items():
            x0, y0, x1, y1 = self._bbox[key]
            if math.hypot(max(x0 - x, 0.0, x - x1), max(y0 - y, 0.0, y - y1)) >= best:
                continue  # its bounding box is already farther than the nearest so far
            best = min(best, float(geo.point_polygon_distance(p, q)[0]))
            if best <= 0:
                break
        return best - self.inflation

    def segment_free(self, a: Sequence[float], b: Sequence[float]) -> bool:
        """Exact: the disc of radius r swept from a to b touches no inflated obstacle."""
        hit = self.space.segment_query_first((float(a[0]), float(a[1])), (float(b[0]), float(b[1])),
                                             self.radius, _FILTER)
        return hit is None

    def line_of_sight(self, a: Sequence[float], polygon: np.ndarray, ignore: tuple[str, int] | None = None) -> bool:
        """Is some point of ``polygon`` (its centroid, or a vertex pulled slightly inward) visible from
        ``a`` past every known obstacle but ``ignore`` (the target itself, if it is on the map)?"""
        skip = self._shapes.get(ignore) if ignore is not None else None
        p = np.asarray(polygon, dtype=float)
        c = geo.centroid(p)
        pa = (float(a[0]), float(a[1]))
        for q in (c, *(c + 0.9 * (p - c))):
            hits = self.space.segment_query(pa, (float(q[0]), float(q[1])), 0.0, _FILTER)
            if all(h.shape is skip or isinstance(h.shape, pymunk.Segment) for h in hits):
                return True
        return False

    def segments_free(self, a: np.ndarray, b: np.ndarray) -> np.ndarray:
        """(M,) for segments a[i]→b[i]: grid screening, then exact queries for the doubtful ones."""
        a = np.asarray(a, dtype=float).reshape(-1, 2)
        b = np.asarray(b, dtype=float).reshape(-1, 2)
        mid = 0.5 * (a + b)
        half = 0.5 * np.hypot(*(b - a).T)
        ok = self.clearance_lower(mid) - half > 0.0
        for i in np.flatnonzero(~ok):
            ok[i] = self.segment_free(a[i], b[i])
        return ok

    def polyline_free(self, pts: np.ndarray) -> bool:
        """The disc swept along the polyline pts (k, 2) touches no inflated obstacle."""
        pts = np.asarray(pts, dtype=float)
        if len(pts) < 2:
            return bool(self.clearance(pts[0]) >= 0) if len(pts) else True
        return bool(self.segments_free(pts[:-1], pts[1:]).all())

    def paths_free(self, xy: np.ndarray, steps: np.ndarray) -> np.ndarray:
        """For a batch of paths xy (S+1, N, 2), valid up to index steps[i]: is each collision free?

        Segments are screened all at once on the grid; doubtful ones go to pymunk. A path that starts
        inside the inflation zone (the robot was pushed closer than r + margin) is allowed to leave it:
        its first segments count as free while the clearance strictly grows and the disc does not touch
        the obstacle itself."""
        xy = np.asarray(xy, dtype=float)
        s1, n = xy.shape[0], xy.shape[1]
        if s1 < 2:
            return np.array([self.clearance(xy[0, i]) >= 0 for i in range(n)], dtype=bool)
        a = xy[:-1]
        b = xy[1:]
        valid = np.arange(s1 - 1)[:, None] < steps[None, :]
        mid = 0.5 * (a + b)
        half = 0.5 * np.linalg.norm(b - a, axis=-1)
        ok = (self.clearance_lower(mid) - half > 0.0) | ~valid
        free = ok.all(axis=0)
        if free.all():
            return free
        start_c = 0.0 if self.clearance_lower(xy[0, 0]) >= 0 else self.clearance(xy[0, 0])
        for i in np.flatnonzero(~free):
            bad = np.flatnonzero(~ok[:, i])
            good = True
            c_prev = start_c
            escaping = start_c < 0
            for s in range(int(bad[0]) if not escaping else 0, int(steps[i])):
                if escaping:
                    c = self.clearance(xy[s + 1, i])
                    if c >= 0:
                        escaping = False
                        continue
                    if c <= c_prev + 1e-6 or c <= -self.margin:
                        good = False
                        break
                    c_prev = c
                    continue
                if ok[s, i]:
                    continue
                if not self.segment_free(xy[s, i], xy[s + 1, i]):
                    good = False
                    break
            free[i] = good
        return free

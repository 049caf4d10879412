"""Plane geometry on convex polygons (numpy arrays of shape (n, 2), counter-clockwise).

Pure functions shared by the scenario checks, the world, the agents and the coordinator.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

Poly = np.ndarray
Point = Sequence[float] | np.ndarray  # an (x, y) pair, as a list or tuple or array
Points = Sequence[Sequence[float]] | np.ndarray  # vertices or points, (n, 2)


def nxt(a: np.ndarray, axis: int = 0) -> np.ndarray:
    """``a`` shifted by one along ``axis``, wrapping: element i holds a[i + 1] (the next vertex).

    The same array as ``np.roll(a, -1, axis)``, which goes through Python-level bookkeeping that
    costs more than the copy on a polygon's handful of vertices."""
    if axis == 0:
        return np.concatenate((a[1:], a[:1]))
    head = (slice(None),) * (axis % a.ndim)
    return np.concatenate((a[(*head, slice(1, None))], a[(*head, slice(0, 1))]), axis=axis)


def as_poly(points: Points) -> Poly:
    """Array of shape (n, 2), made counter-clockwise."""
    p = np.asarray(points, dtype=float).reshape(-1, 2)
    if signed_area(p) < 0:
        p = p[::-1].copy()
    return p


def signed_area(p: Poly) -> float:
    x, y = p[:, 0], p[:, 1]
    return 0.5 * float(np.dot(x, nxt(y)) - np.dot(nxt(x), y))


def centroid(p: Poly) -> np.ndarray:
    x, y = p[:, 0], p[:, 1]
    cross = x * nxt(y) - nxt(x) * y
    a = cross.sum() / 2.0
    if abs(a) < 1e-12:
        return p.mean(axis=0)
    cx = ((x + nxt(x)) * cross).sum() / (6 * a)
    cy = ((y + nxt(y)) * cross).sum() / (6 * a)
    return np.array([cx, cy])


def polygon_problem(points: Points, min_area: float = 1e-6) -> str | None:
    """Why ``points`` is not a usable convex polygon, or None if it is."""
    try:
        p = np.asarray(points, dtype=float)
    except (TypeError, ValueError):
        return "expected a list of [x, y] pairs"
    if p.ndim != 2 or p.shape[1] != 2:
        return "expected a list of [x, y] pairs"
    if len(p) < 3:
        return f"a polygon needs at least 3 vertices, got {len(p)}"
    if not np.all(np.isfinite(p)):
        return "vertices must be finite numbers"
    if abs(signed_area(p)) < min_area:
        return "degenerate polygon (zero area)"
    q = as_poly(p)
    e = nxt(q) - q
    if np.any(np.hypot(e[:, 0], e[:, 1]) < 1e-9):
        return "repeated vertex"
    cross = e[:, 0] * nxt(e[:, 1]) - e[:, 1] * nxt(e[:, 0])
    if np.any(cross < -1e-9):
        return "polygon is not convex"
    # a star-shaped self-intersecting polygon can have all-positive turns: total turning must be 2π
    ang = np.arctan2(e[:, 1], e[:, 0])
    turn = np.mod(np.diff(np.append(ang, ang[0])) + math.pi, 2 * math.pi) - math.pi
    if abs(turn.sum() - 2 * math.pi) > 1e-6:
        return "polygon is self-intersecting"
    return None


def _axes(p: Poly) -> np.ndarray:
    e = nxt(p) - p
    n = np.stack([-e[:, 1], e[:, 0]], axis=1)
    return n / np.linalg.norm(n, axis=1, keepdims=True)


def convex_overlap(a: Poly, b: Poly, margin: float = 0.0) -> bool:
    """True if convex polygons a and b come closer than ``margin`` (separating axis theorem when
    margin = 0; with margin > 0, exact via the polygon distance)."""
    if margin > 0:
        return polygon_distance(a, b) < margin
    for axes in (_axes(a), _axes(b)):
        pa = a @ axes.T
        pb = b @ axes.T
        if np.any((pa.max(axis=0) < pb.min(axis=0)) | (pb.max(axis=0) < pa.min(axis=0))):
            return False
    return True


def point_in_convex(p: Poly, pt: Point) -> bool:
    e = nxt(p) - p
    d = np.asarray(pt, dtype=float) - p
    return bool(np.all(e[:, 0] * d[:, 1] - e[:, 1] * d[:, 0] >= -1e-12))


def point_polygon_distance(p: Poly, pts: np.ndarray) -> np.ndarray:
    """Distance from each point in ``pts`` (m, 2) to convex polygon p (0 inside)."""
    pts = np.atleast_2d(np.asarray(pts, dtype=float))
    a = p
    b = nxt(p)
    ab = b - a  # (n, 2)
    ap = pts[:, None, :] - a[None, :, :]  # (m, n, 2)
    denom = np.einsum("nk,nk->n", ab, ab)
    t = np.clip(np.einsum("mnk,nk->mn", ap, ab) / denom, 0.0, 1.0)
    proj = a[None] + t[..., None] * ab[None]
    d = np.linalg.norm(pts[:, None, :] - proj, axis=2).min(axis=1)
    cross = ab[None, :, 0] * ap[..., 1] - ab[None, :, 1] * ap[..., 0]
    inside = np.all(cross >= -1e-12, axis=1)
    return np.where(inside, 0.0, d)


def nearest_point_on_polygon(p: Poly, pt: Point) -> np.ndarray:
    """The point of convex polygon p's boundary (or pt itself if inside) nearest to pt."""
    q = np.asarray(pt, dtype=float)
    if point_in_convex(p, q):
        return q.copy()
    a = p
    ab = nxt(p) - a
    t = np.clip(np.einsum("nk,nk->n", q - a, ab) / np.einsum("nk,nk->n", ab, ab), 0, 1)
    proj = a + t[:, None] * ab
    i = int(np.argmin(np.linalg.norm(proj - q, axis=1)))
    return proj[i]


def polygon_distance(a: Poly, b: Poly) -> float:
    """Euclidean distance between convex polygons (0 if they overlap)."""
    if convex_overlap(a, b):
        return 0.0
    return float(min(point_polygon_distance(a, b).min(), point_polygon_distance(b, a).min()))


def segment_intersects_convex(p: Poly, a: Point, b: Point) -> bool:
    """True if segment ab meets convex polygon p (Cyrus–Beck clipping)."""
    pa = np.asarray(a, dtype=float)
    d = np.asarray(b, dtype=float) - pa
    t0, t1 = 0.0, 1.0
    e = nxt(p) - p
    n = np.stack([e[:, 1], -e[:, 0]], axis=1)  # outward normals for a CCW polygon
    num = np.einsum("nk,nk->n", n, p - pa)
    den = n @ d
    for nu, de in zip(num, den, strict=True):
        if abs(de) < 1e-15:
            if nu < 0:
                return False
            continue
        t = nu / de
        if de < 0:
            t0 = max(t0, t)
        else:
            t1 = min(t1, t)
        if t0 > t1:
            return False
    return True


def regular_polygon(cx: float, cy: float, r: float, n: int, phase: float = 0.0) -> Poly:
    ang = phase + np.arange(n) * 2 * math.pi / n
    return np.stack([cx + r * np.cos(ang), cy + r * np.sin(ang)], axis=1)


def rect(x0: float, y0: float, x1: float, y1: float) -> Poly:
    return np.array([[x0, y0], [x1, y0], [x1, y1], [x0, y1]], dtype=float)


def wrap_angle(a: float | np.ndarray) -> float | np.ndarray:
    """Angle in (-π, π]."""
    return -((-np.asarray(a) + math.pi) % (2 * math.pi) - math.pi) if np.ndim(a) else \
        -((-a + math.pi) % (2 * math.pi) - math.pi)

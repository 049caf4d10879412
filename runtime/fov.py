"""The accurate FOV S reduced to a target's height band (the paper's Fig. 4), shared by world and agents.

S is a 3-D cone: apex ``apex_height`` above the ground and ``apex_forward`` ahead of the robot's
centre, axis along the heading tilted ``elevation`` above the horizontal, half angle ``half_angle``,
reach ``range`` (slant distance from the apex). A target is a vertical prism over its footprint with
height band [z0, z1]. The part of the ground plane from which the cone can see some height of the
band is the *reduced FOV*

    F(z0, z1) = { (x, y) : ∃ z ∈ [z0, z1] with (x, y, z) ∈ cone ∩ ball }

in the robot frame (x ahead, y left). F is the projection onto the plane of the convex set
cone ∩ ball ∩ slab, hence convex, and symmetric about the x axis. The paper reduces S to this
2-D polygon "that varies based on the target geometry and location" (§VI, Fig. 4); the agents use
it for the distance from a sample configuration to the C-target, ρ^t_j in (17).

Exact membership (``in_reduced_fov``): for a point at horizontal offset (dx, dy) from the apex,
ρ = |(dx, dy)|, and height offset u = z − apex_height, the cosine of the angle to the axis is

    f(u) = (dx·cos e + u·sin e) / sqrt(ρ² + u²),

whose derivative has the sign of (ρ²·sin e − u·dx·cos e): for dx·cos e > 0 it is unimodal with its
peak at u* = ρ²·tan e / dx, otherwise its maximum over an interval is at an end. So the point is in F
iff the admissible heights U = [z0 − h, z1 − h] ∩ [−sqrt(R² − ρ²), sqrt(R² − ρ²)] are not empty and
max(f(lo), f(hi), f(clamp(u*, lo, hi))) ≥ cos(half_angle).

The polygon (``reduced_fov``) is built from that test: the x-axis slice of F (an interval, since F
is convex and symmetric) gives an interior point c; the boundary is found by bisection along rays
from c. Every vertex lies on the exact boundary, so the polygon is inscribed in F (it misses at most
a sliver of the order R·(π/n)² between vertices).
"""

from __future__ import annotations

import dataclasses
import functools
import math

import numpy as np

from hysense.runtime.sections import AccurateCfg

N_VERTICES = 64  # polygon vertices of a reduced FOV
_BISECT = 60  # bisection steps (far below 1e-9 m)


@dataclasses.dataclass(frozen=True)
class ReducedFov:
    """The accurate FOV reduced to one height band, in the robot frame (x ahead, y left).

    ``polygon_local`` is convex and counter-clockwise, shape (n, 2) (``(0, 2)`` when ``empty``).
    ``r_near``/``r_far``: smallest and largest distance from the robot's centre to the region (the
    near blind zone and the reach); ``center``/``radius``: a disc that contains the whole region
    (for culling); ``axis_interval``: the region's slice of the x axis, [x_a, x_b].
    """

    z_range: tuple[float, float]
    polygon_local: np.ndarray
    r_near: float
    r_far: float
    center: tuple[float, float]
    radius: float
    axis_interval: tuple[float, float]
    empty: bool


def cone_cos_max(acc: AccurateCfg, z_range: tuple[float, float], pts_local: np.ndarray) -> np.ndarray:
    """max over admissible heights z ∈ band (within the cone's reach) of cos(angle to the cone axis),
    for each point (…, 2) in the robot frame; −2 where no height of the band is within reach.

    The exact test of ``in_reduced_fov``: a point is in the reduced FOV iff this is ≥ cos(half_angle).
    """
    p = np.asarray(pts_local, dtype=float)
    dx = p[..., 0] - acc.apex_forward
    dy = p[..., 1]
    rho2 = dx * dx + dy * dy
    reach2 = acc.range * acc.range - rho2
    ok = reach2 >= 0.0
    reach = np.sqrt(np.where(ok, reach2, 0.0))
    lo = np.maximum(z_range[0] - acc.apex_height, -reach)
    hi = np.minimum(z_range[1] - acc.apex_height, reach)
    ok &= lo <= hi
    ce, se = math.cos(acc.elevation), math.sin(acc.elevation)
    a = dx * ce
    # (no errstate needed: nothing below divides by zero or takes the root of a negative number)
    u_star = np.where(a > 0.0, rho2 * se / np.where(a > 0.0, a, 1.0), lo)
    u_star = np.clip(u_star, lo, hi)

    def f(u: np.ndarray) -> np.ndarray:
        n2 = rho2 + u * u
        pos = n2 > 0.0
        val = (a + u * se) / np.sqrt(np.where(pos, n2, 1.0))
        return np.where(pos, val, -2.0)  # the apex itself sees nothing

    best = np.maximum(np.maximum(f(lo), f(hi)), f(u_star))
    return np.where(ok, best, -2.0)


def in_reduced_fov(acc: AccurateCfg, z_range: tuple[float, float], pts_local: np.ndarray) -> np.ndarray:
    """Exact membership of points (…, 2) in the robot frame in the FOV reduced to ``z_range``."""
    return cone_cos_max(acc, z_range, pts_local) >= math.cos(acc.half_angle)


def _margin(acc: AccurateCfg, z_range: tuple[float, float], pts: np.ndarray) -> np.ndarray:
    return cone_cos_max(acc, z_range, pts) - math.cos(acc.half_angle)


def _axis_slice(acc: AccurateCfg, z_range: tuple[float, float]) -> tuple[float, float] | None:
    """[x_a, x_b]: the reduced FOV's slice of the robot's x axis, or None if the region is empty."""
    x0, x1 = acc.apex_forward - acc.range, acc.apex_forward + acc.range
    xs = np.linspace(x0, x1, 4001)
    m = _margin(acc, z_range, np.stack([xs, np.zeros_like(xs)], axis=1))
    i = int(np.argmax(m))
    # the margin is quasi-concave along the axis: refine its peak by golden-section search
    a, b = xs[max(i - 1, 0)], xs[min(i + 1, len(xs) - 1)]
    g = (math.sqrt(5) - 1) / 2

    def mf(x: float) -> float:
        return float(_margin(acc, z_range, np.array([[x, 0.0]]))[0])

    for _ in range(80):
        c, d = b - g * (b - a), a + g * (b - a)
        if mf(c) >= mf(d):
            b = d
        else:
            a = c
    xm = (a + b) / 2
    if mf(xm) < 0.0 and m[i] < 0.0:
        return None
    if mf(xm) < 0.0:
        xm = float(xs[i])

    def edge(inside: float, outside: float) -> float:
        for _ in range(_BISECT):
            mid = (inside + outside) / 2
            if mf(mid) >= 0.0:
                inside = mid
            else:
                outside = mid
        return inside

    return edge(xm, x0 - 1.0), edge(xm, x1 + 1.0)


def _hull(pts: np.ndarray) -> np.ndarray:
    """Convex hull, counter-clockwise (Andrew's monotone chain), collinear points dropped."""
    p = np.unique(np.round(pts, 12), axis=0)
    if len(p) < 3:
        return p

    def cross(o: np.ndarray, a: np.ndarray, b: np.ndarray) -> float:
        return float((a[0] - o[0]) * (b[1] - o[1]) - (a[1] - o[1]) * (b[0] - o[0]))

    lower: list[np.ndarray] = []
    for q in p:
        while len(lower) >= 2 and cross(lower[-2], lower[-1], q) <= 1e-14:
            lower.pop()
        lower.append(q)
    upper: list[np.ndarray] = []
    for q in p[::-1]:
        while len(upper) >= 2 and cross(upper[-2], upper[-1], q) <= 1e-14:
            upper.pop()
        upper.append(q)
    return np.array(lower[:-1] + upper[:-1])


def _unit(n: int) -> np.ndarray:
    phi = np.arange(n) * (2 * math.pi / n)
    d = np.stack([np.cos(phi), np.sin(phi)], axis=1)
    d[np.abs(d) < 1e-15] = 0.0
    return d


def _boundary(acc: AccurateCfg, z_range: tuple[float, float], c: np.ndarray, n: int) -> np.ndarray:
    """Distance from the interior point c to the region's boundary along n uniform directions."""
    d = _unit(n)
    inside = np.zeros(n)
    outside = np.full(n, 2.0 * acc.range + abs(acc.apex_forward) + 1.0)
    for _ in range(_BISECT):
        mid = (inside + outside) / 2
        ok = _margin(acc, z_range, c + mid[:, None] * d) >= 0.0
        inside = np.where(ok, mid, inside)
        outside = np.where(ok, outside, mid)
    return inside


@functools.lru_cache(maxsize=256)
def _reduced_fov_cached(acc: AccurateCfg, z0: float, z1: float, n: int) -> ReducedFov:
    z_range = (z0, z1)
    sl = _axis_slice(acc, z_range)
    if sl is None:
        none = np.zeros((0, 2))
        none.setflags(write=False)
        return ReducedFov(z_range, none, math.inf, 0.0, (0.0, 0.0), 0.0, (math.nan, math.nan), True)
    xa, xb = sl
    c = np.array([(xa + xb) / 2, 0.0])
    bound = _boundary(acc, z_range, c, 2048)  # dense: for the reach and the culling disc
    phi = np.arange(n) * (2 * math.pi / n)  # includes 0 and π: the axis points are vertices
    pts = c + _boundary(acc, z_range, c, n)[:, None] * np.stack([np.cos(phi), np.sin(phi)], axis=1)
    pts[0] = (xb, 0.0)
    if n % 2 == 0:
        pts[n // 2] = (xa, 0.0)
    poly = _hull(pts)
    poly.setflags(write=False)
    if xa <= 0.0 <= xb:
        r_near = 0.0
    else:
        r_near = xa if xa > 0.0 else -xb
    dense = c + bound[:, None] * _unit(2048)
    r_far = float(max(np.hypot(dense[:, 0], dense[:, 1]).max(), np.hypot(poly[:, 0], poly[:, 1]).max()))
    # a disc that surely holds the region: corners can fall between the dense directions
    rad = float(bound.max()) * 1.02 + 0.05
    return ReducedFov(z_range, poly, float(r_near), r_far, (float(c[0]), 0.0), rad, (float(xa), float(xb)), False)


def reduced_fov(acc: AccurateCfg, z_range: tuple[float, float], n: int = N_VERTICES) -> ReducedFov:
    """The accurate FOV ``acc`` reduced to the height band ``z_range`` (Fig. 4); cached per band."""
    return _reduced_fov_cached(acc, float(z_range[0]), float(z_range[1]), int(n))


def to_local(pose: tuple[float, float, float] | np.ndarray, pts_world: np.ndarray) -> np.ndarray:
    """World points (…, 2) in the frame of a robot at ``pose`` = (x, y, θ)."""
    x, y, th = float(pose[0]), float(pose[1]), float(pose[2])
    c, s = math.cos(th), math.sin(th)
    p = np.asarray(pts_world, dtype=float)
    dx, dy = p[..., 0] - x, p[..., 1] - y
    return np.stack([c * dx + s * dy, -s * dx + c * dy], axis=-1)


def to_world(pose: tuple[float, float, float] | np.ndarray, pts_local: np.ndarray) -> np.ndarray:
    """Robot-frame points (…, 2) of a robot at ``pose`` in the world frame."""
    x, y, th = float(pose[0]), float(pose[1]), float(pose[2])
    c, s = math.cos(th), math.sin(th)
    p = np.asarray(pts_local, dtype=float)
    return np.stack([x + c * p[..., 0] - s * p[..., 1], y + s * p[..., 0] + c * p[..., 1]], axis=-1)


def fov_polygon_world(rf: ReducedFov, pose: tuple[float, float, float] | np.ndarray) -> np.ndarray:
    """The reduced FOV polygon (n, 2) of a robot at ``pose`` in the world frame."""
    return to_world(pose, rf.polygon_local)


def wide_fov_outline(radius: float, fov: float, n_arc: int = 24) -> np.ndarray:
    """Outline (n, 2) of the wide FOV G in the robot frame: a sector of ``radius`` and full angle
    ``fov`` ahead (the paper's half disc for fov = π), starting and ending at the robot's centre."""
    a = np.linspace(-fov / 2, fov / 2, n_arc + 1)
    arc = np.stack([radius * np.cos(a), radius * np.sin(a)], axis=1)
    if fov >= 2 * math.pi - 1e-9:
        return arc
    return np.vstack([[0.0, 0.0], arc, [0.0, 0.0]])

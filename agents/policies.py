"""How an agent weighs its targets in (17) by its policy's ordering, declared in runtime/policies.py's
registry ("value": the plan's V(j); "flat": V(j) ≡ 1; "lawnmower": no targets), and the lanes of
``lawnmower``: boustrophedon coverage, the workspace split into one vertical strip per robot, lanes
spaced by the accurate FOV's width, lane ends as waypoints followed with the same tree and feasibility
machinery, R(q) = −(path distance to the next waypoint) on the known map.
"""

from __future__ import annotations

import math

import numpy as np

from hysense.runtime import policies


def ordering(policy: str) -> str:
    """The agent's ordering of this policy (runtime/policies.py): "value", "flat" or "lawnmower"."""
    return policies.get(policy).ordering


def uses_information(policy: str) -> bool:
    """Whether the agent weighs its targets by the plan's V(j) in (17)."""
    return ordering(policy) == "value"


def target_value(policy: str, value: float) -> float:
    """V(j) used in (17): the plan's value with the "value" ordering, 1 with the others."""
    return float(value) if uses_information(policy) else 1.0


def fov_width(polygon_local: np.ndarray) -> float:
    """Width of a reduced FOV across the heading (robot frame, y left): its lane spacing."""
    p = np.asarray(polygon_local, dtype=float)
    if len(p) == 0:
        return 0.0
    return float(p[:, 1].max() - p[:, 1].min())


def lawnmower_waypoints(size: tuple[float, float], n_robots: int, robot: int, spacing: float,
                        margin: float = 1.0) -> np.ndarray:
    """Waypoints (k, 2) of robot ``robot``'s strip: the strip is [i·W/n, (i+1)·W/n] × [0, H]; lanes
    run along y at x = x0 + s/2, x0 + 3s/2, … (s = spacing, at least one lane), alternately up and
    down, ``margin`` from the boundary; the waypoints are the lane ends."""
    w, h = float(size[0]), float(size[1])
    n_robots = max(1, int(n_robots))
    x0 = w * robot / n_robots
    x1 = w * (robot + 1) / n_robots
    s = max(float(spacing), 1e-3)
    n_lanes = max(1, int(math.ceil((x1 - x0) / s - 1e-9)))
    step = (x1 - x0) / n_lanes
    xs = x0 + step * (np.arange(n_lanes) + 0.5)
    lo, hi = margin, h - margin
    pts = []
    for k, x in enumerate(xs):
        ys = (lo, hi) if k % 2 == 0 else (hi, lo)
        pts.append((x, ys[0]))
        pts.append((x, ys[1]))
    return np.asarray(pts, dtype=float)


def lawnmower_start(waypoints: np.ndarray, xy: tuple[float, float]) -> tuple[np.ndarray, int]:
    """Order the sweep from the end of the strip nearer to the robot: (waypoints, first index)."""
    wp = np.asarray(waypoints, dtype=float)
    if len(wp) == 0:
        return wp, 0
    d_first = math.hypot(wp[0, 0] - xy[0], wp[0, 1] - xy[1])
    d_last = math.hypot(wp[-1, 0] - xy[0], wp[-1, 1] - xy[1])
    if d_last < d_first:
        wp = wp[::-1].copy()
    return wp, 0

"""Policies (scenario ``mission.policy``): how an agent values its targets and where it goes. Each
policy's ordering ("value", "flat" or "lawnmower") is declared in runtime/policies.py's registry; this
module reads it and holds the lawnmower's lanes.

- ``info``: the paper's method: V(j) is the target's information value from the plan, in (17).
- ``info-flat``: the paper's row 3 ("the expected information value was not considered"): the same
  method with V(j) ≡ 1 wherever V enters: the coordinator's rule (every target to its nearest robot)
  and the agent's ordering (17).
- ``explore-only``: the other reading of "random search": no assignment, every robot explores by (16)
  for the whole mission and its accurate FOV measures whatever it meets.
- ``random-assignment`` (formerly ``random``): the coordinator assigns a random unclassified target
  anywhere on the map; the agent uses V(j) = 1. Not the paper's row 3: it discards distance too.
- ``greedy-nearest``: the coordinator assigns the nearest unclassified target; the agent uses V(j) = 1.
- ``info-tau`` (ours): the coordinator assigns by the expected rise of the score per metre
  (coordinator/tau.py), and the plan's V(j), used in (17), is the best expected score rise per
  accurate reading of the target (not the paper's V).

The two baselines without information value (``random-assignment``, ``greedy-nearest``) draw from the
targets the stopping rule still needs: with ``mission.stop = "measured"`` the unmeasured ones while
any remain (a strong reading of a distance race: no trip to a target that already counts).
- ``lawnmower``: boustrophedon coverage: the workspace split into one vertical strip per robot, lanes
  spaced by the accurate FOV's width, lane ends as waypoints followed with the same tree and
  feasibility machinery, R(q) = −(path distance to the next waypoint) on the known map.
"""

from __future__ import annotations

import math

import numpy as np

from runtime import policies


def ordering(policy: str) -> str:
    """The agent's ordering of this policy (runtime/policies.py): "value", "flat" or "lawnmower"."""
    return policies.get(policy).ordering


def uses_information(policy: str) -> bool:
    """Whether the agent weighs its targets by the plan's V(j) in (17)."""
    return ordering(policy) == "value"


def target_value(policy: str, value: float) -> float:
    """V(j) used in (17): the plan's information value for ``info``, 1 for the baselines."""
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

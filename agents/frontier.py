"""The EXPLORE value of a milestone under ``planner.explore = "frontier"`` (the sampler (12)–(15) and the
tree are unchanged; only the value of a sample changes, in place of (16)).

The team's coverage grid (``runtime.coverage``, published by the coordinator) says which cells the
wide FOV G has seen. A cell is *open* when it is unseen, lies outside every known obstacle, and is
not *claimed*: within R_G of another robot's current goal, so that robot's G will see it from there
(its heading is unknown, hence the whole disc). The value of a milestone q reached with pose p(q):

    gain(q) = cell² · #{open cells seen from p(q) or from the midpoint of the way, line of sight past
              the known obstacles}
    R(q)    = gain(q) / max(ρ_i(q), ε)                                  (area per metre of travel)

i.e. the unexplored area G would see from there and along the way, less what the others' goals will
see, divided by the distance to it: a robot moves to where each metre uncovers most. When no sample
of the batch sees an open cell (the robot stands in explored ground), the robot heads for the
nearest open cell instead: R(q) = −(|q − f| + detour_f(q)), f the centre of the open cell nearest to
the robot (the caller supplies the detour on its known map, ``agents.geodesic``). When no open cell
is left anywhere, R(q) = ρ_i(q), (16).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence
from typing import TYPE_CHECKING

import numpy as np

from hysense.runtime import coverage as cov

if TYPE_CHECKING:
    from hysense.runtime.messages import Coverage


@dataclasses.dataclass(frozen=True)
class CoverageView:
    """What an agent knows of the team's coverage: the grid and the other robots' goals."""

    spec: cov.GridSpec
    seen: np.ndarray  # (nx, ny) bool
    goals: dict[int, tuple[float, float]]
    version: int = 0


def open_cells(view: CoverageView, me: int, radius: float, free: np.ndarray) -> np.ndarray:
    """(nx, ny) bool: unseen, free, and not claimed by another robot's goal (module doc)."""
    out = ~view.seen & free
    c = view.spec.centres()
    for rid, g in view.goals.items():
        if rid == me:
            continue
        out &= np.hypot(c[..., 0] - g[0], c[..., 1] - g[1]) > radius
    return out


def gains(view: CoverageView, open_: np.ndarray, pose: Sequence[float], ends: np.ndarray, radius: float,
          fov: float, obstacles: Sequence[np.ndarray] | cov.Occluders) -> np.ndarray:
    """gain(q) (m²) for each end pose (n, 3): the open cells G sees from it or from the midpoint of
    the straight way from ``pose`` to it (heading along the way), line of sight past ``obstacles``."""
    ends = np.asarray(ends, dtype=float).reshape(-1, 3)
    spec = view.spec
    centres = spec.centres()
    area = spec.cell * spec.cell
    out = np.zeros(len(ends))
    if not open_.any():
        return out
    x0, y0 = float(pose[0]), float(pose[1])
    obstacles = cov.Occluders.of(obstacles)
    for i, (x, y, th) in enumerate(ends):
        seen = cov.seen_cells(spec, (x, y, th), radius, fov, obstacles, centres)
        dx, dy = x - x0, y - y0
        if dx * dx + dy * dy > 1e-12:
            mid = (0.5 * (x0 + x), 0.5 * (y0 + y), float(np.arctan2(dy, dx)))
            seen |= cov.seen_cells(spec, mid, radius, fov, obstacles, centres)
        out[i] = area * float((seen & open_).sum())
    return out


def frontier_value(gain: np.ndarray, xy: np.ndarray, pose: Sequence[float], epsilon: float) -> np.ndarray:
    """R(q) = gain(q) / max(ρ_i(q), ε) (module doc)."""
    xy = np.asarray(xy, dtype=float).reshape(-1, 2)
    rho = np.hypot(xy[:, 0] - float(pose[0]), xy[:, 1] - float(pose[1]))
    return np.asarray(gain, dtype=float) / np.maximum(rho, float(epsilon))


def nearest_open(view: CoverageView, open_: np.ndarray, xy: Sequence[float]) -> tuple[int, int] | None:
    """The (i, j) of the open cell whose centre is nearest to ``xy``, or None when none is open."""
    idx = np.argwhere(open_)
    if len(idx) == 0:
        return None
    c = view.spec.centres()[idx[:, 0], idx[:, 1]]
    d = np.hypot(c[:, 0] - float(xy[0]), c[:, 1] - float(xy[1]))
    i, j = idx[int(np.argmin(d))]
    return int(i), int(j)


def view_of(msg: Coverage) -> CoverageView:
    """The CoverageView of a Coverage message."""
    spec = cov.GridSpec((msg.nx * msg.cell, msg.ny * msg.cell), msg.cell)
    seen = cov.decode_rows(msg.rows, msg.nx, msg.ny)
    return CoverageView(spec, seen, dict(msg.goals), int(msg.version))

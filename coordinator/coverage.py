"""The team's coverage grid: every cell the wide FOV G of some robot has seen (``runtime.coverage``),
kept by the coordinator from the robots' reported poses and published latched on ``coord/coverage``.

The grid is, at every plan, exactly the union over every pose reported so far of the cells seen from
it with line of sight past the obstacles known *now*: a newly detected obstacle takes back the cells
it hid (each pose's cells are kept, and the poses within its reach are drawn again). The grid thus
depends only on the set of poses and the set of known obstacles, not on the order they came in, so
a restarted coordinator that draws every pose of the agents' logs (``AgentLog.poses``) against the
obstacles of those logs ends with the grid it had, cell for cell. Poses are drawn when a plan is
made (``flush``), after every report of that tick has been merged, and only those up to that tick:
the grid of plan k is that of the poses up to tick k, also for a restarted coordinator whose pulled
logs hold later ones. A robot whose first report after a restart leaves a hole after its newest pose
here (``missing``) has its log pulled again.

Besides the grid, the message carries each robot's current goal (the milestone it approaches): the
frontier it chose, which the other robots' frontier values discount (``agents.frontier``).
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Literal

import numpy as np

from hysense.runtime import coverage as cov
from hysense.runtime import geometry as geo
from hysense.runtime.messages import Coverage


class CoverageMap:
    """The coverage grid, its version (bumped on every change of grid or goals) and the goals."""

    def __init__(self, spec: cov.GridSpec, radius: float, fov: float):
        self.spec = spec
        self.radius = float(radius)
        self.fov = float(fov)
        self.grid = spec.empty()
        self.version = 0
        self.goals: dict[int, tuple[float, float]] = {}
        self._centres = spec.centres()
        self._pending: list[tuple[int, tuple[float, float, float]]] = []  # (k, pose)
        self._drawn: set[tuple[int, int]] = set()  # (robot, k) of every pose drawn or pending
        self._newest: dict[int, int] = {}  # robot → the newest k of its poses here
        self._last: dict[int, tuple[float, float, float]] = {}  # robot → its latest pose queued
        self._poses: list[tuple[float, float, float]] = []  # every distinct pose drawn …
        self._masks: list[np.ndarray] = []  # … and the cells seen from it, as of the obstacles known
        self._obstacles: set[bytes] = set()  # the obstacles the masks were drawn with
        self._goals_changed = False

    def observe(self, robot: int, k: int, pose: Sequence[float],
                goal: Sequence[float] | None | Literal[False] = False) -> None:
        """Queue robot's pose of tick k (drawn at the next ``flush``; a (robot, k) seen before, or the
        same pose as the robot's previous one, is skipped). ``goal``: its current goal, None for none,
        False to leave the goal as it is."""
        key = (int(robot), int(k))
        p = (float(pose[0]), float(pose[1]), float(pose[2]))
        self._newest[key[0]] = max(self._newest.get(key[0], key[1]), key[1])
        if key not in self._drawn:
            self._drawn.add(key)
            if self._last.get(int(robot)) != p:
                self._last[int(robot)] = p
                self._pending.append((key[1], p))
        if goal is not False:
            g = None if goal is None else (float(goal[0]), float(goal[1]))
            if self.goals.get(int(robot)) != g:
                if g is None:
                    self.goals.pop(int(robot), None)
                else:
                    self.goals[int(robot)] = g
                self._goals_changed = True

    def missing(self, robot: int, k: int) -> tuple[int, int] | None:
        """The ticks (first, last) of robot's poses the grid lacks before its pose of tick k: after
        its newest pose here, before k (None when there are none, or no pose of it is here yet). A
        restarted coordinator that pulled a robot's log and then missed its reports published while
        it started has such a hole: the caller pulls the log again."""
        n = self._newest.get(int(robot))
        return (n + 1, int(k) - 1) if n is not None and int(k) > n + 1 else None

    def forget_goal(self, robot: int) -> None:
        """A robot that is gone claims nothing."""
        if self.goals.pop(int(robot), None) is not None:
            self._goals_changed = True

    def _draw(self, pose: tuple[float, float, float], obstacles: cov.Occluders) -> np.ndarray:
        return cov.seen_cells(self.spec, pose, self.radius, self.fov, obstacles, self._centres)

    def flush(self, obstacles: Sequence[np.ndarray], k: int | None = None) -> bool:
        """Draw the queued poses of ticks up to ``k`` (all of them without a k; later ones stay queued:
        the grid of plan k is that of the poses up to tick k, even when logs brought later ones), and
        again the poses a newly known obstacle may hide cells from, with line of sight past
        ``obstacles`` (all the known ones). True if anything changed."""
        changed = self._goals_changed
        self._goals_changed = False
        polys = [np.asarray(p, dtype=float) for p in obstacles]
        keys = [p.tobytes() for p in polys]
        new = [p for p, key in zip(polys, keys, strict=True) if key not in self._obstacles]
        grid = self.grid
        occ = cov.Occluders.of(polys)
        if new:
            self._obstacles = set(keys)
            xy = np.array([p[:2] for p in self._poses]).reshape(-1, 2)
            near = np.zeros(len(xy), dtype=bool)
            for p in new if len(xy) else ():  # a pose farther than R_G from it: nothing it could hide
                near |= geo.point_polygon_distance(geo.as_poly(p), xy) <= self.radius
            for i in np.flatnonzero(near):
                self._masks[i] = self._draw(self._poses[i], occ)
            grid = np.logical_or.reduce(self._masks) if self._masks else self.spec.empty()
        pending = [p for pk, p in self._pending if k is None or pk <= k]
        self._pending = [(pk, p) for pk, p in self._pending if k is not None and pk > k]
        for pose in pending:
            m = self._draw(pose, occ)
            self._poses.append(pose)
            self._masks.append(m)
            grid = grid | m
        if not np.array_equal(grid, self.grid):
            self.grid = grid
            changed = True
        if changed:
            self.version += 1
        return changed

    def share(self, free: np.ndarray | None = None) -> float:
        """The share of the cells (of the ``free`` ones, if given) seen so far."""
        if free is None:
            return float(self.grid.mean())
        n = int(free.sum())
        return float((self.grid & free).sum() / n) if n else 1.0

    def message(self, k: int) -> Coverage:
        return Coverage(version=self.version, k=int(k), cell=float(self.spec.cell), nx=self.spec.nx,
                        ny=self.spec.ny, rows=cov.encode_rows(self.grid),
                        goals={r: g for r, g in sorted(self.goals.items())})


def rebuild(spec: cov.GridSpec, radius: float, fov: float, poses: Sequence[Sequence[float]],
            obstacles: Sequence[np.ndarray]) -> np.ndarray:
    """The grid drawn from scratch from ``poses`` (x, y, θ) with line of sight past ``obstacles``."""
    grid = spec.empty()
    centres = spec.centres()
    occ = cov.Occluders.of(obstacles)
    for pose in poses:
        grid |= cov.seen_cells(spec, pose, radius, fov, occ, centres)
    return grid

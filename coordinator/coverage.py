"""The team's coverage grid: every cell the wide FOV G of some robot has seen (``runtime.coverage``),
kept by the coordinator from the robots' reported poses and published latched on ``coord/coverage``.

Poses are rasterised when a plan is made (``flush``), after every report of that tick has been merged,
so the obstacles a tick's reports bring are known before that tick's poses are drawn, whatever the
order the reports came in. Seeing is monotone (a cell once seen stays seen) and a pose drawn twice
changes nothing, so a restarted coordinator that draws every pose of the agents' logs
(``AgentLog.poses``) ends with the grid it had, up to cells seen through an obstacle that was not
known yet when the pose was first drawn (a blocker of G's view lies inside G and is normally
detected by that very observation, so this does not arise in practice; the e2e test compares cell
by cell).

Besides the grid, the message carries each robot's current goal (the milestone it approaches): the
frontier it chose, which the other robots' frontier values discount (``agents.frontier``).
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from runtime import coverage as cov
from runtime.messages import Coverage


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
        self._pending: list[tuple[float, float, float]] = []
        self._drawn: set[tuple[int, int]] = set()  # (robot, k) of every pose drawn or pending
        self._goals_changed = False

    def observe(self, robot: int, k: int, pose: Sequence[float],
                goal: Sequence[float] | None | bool = False) -> None:
        """Queue robot's pose of tick k (drawn at the next ``flush``; a (robot, k) seen before is
        skipped). ``goal``: its current goal, None for none, False to leave the goal as it is."""
        key = (int(robot), int(k))
        if key not in self._drawn:
            self._drawn.add(key)
            self._pending.append((float(pose[0]), float(pose[1]), float(pose[2])))
        if goal is not False:
            g = None if goal is None else (float(goal[0]), float(goal[1]))  # type: ignore[index]
            if self.goals.get(int(robot)) != g:
                if g is None:
                    self.goals.pop(int(robot), None)
                else:
                    self.goals[int(robot)] = g
                self._goals_changed = True

    def forget_goal(self, robot: int) -> None:
        """A robot that is gone claims nothing."""
        if self.goals.pop(int(robot), None) is not None:
            self._goals_changed = True

    def flush(self, obstacles: Sequence[np.ndarray]) -> bool:
        """Draw the queued poses with line of sight past ``obstacles``. True if anything changed."""
        changed = self._goals_changed
        self._goals_changed = False
        pending, self._pending = self._pending, []
        for pose in pending:
            seen = cov.seen_cells(self.spec, pose, self.radius, self.fov, obstacles, self._centres)
            if (seen & ~self.grid).any():
                self.grid |= seen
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
    for pose in poses:
        grid |= cov.seen_cells(spec, pose, radius, fov, obstacles, centres)
    return grid

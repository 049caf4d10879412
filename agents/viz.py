"""What one agent records (runtime/records.py); the recorder draws it under ``robots/{id}/…``.

- a :class:`ModeChange` when the shown mode changes ("avoid" while avoiding) or the automaton
  reports events, written at once;
- a :class:`TreeUpdate` on every tree update (milestones with R, the predicted paths, the committed
  path), written at once;
- an :class:`AgentPose` every ``every`` ticks and a :class:`Trajectory` (decimated) every
  4·``every`` ticks, buffered and written with the trajectory.

The trajectory is kept in a float32 array (a list of tuples converts several times slower). Nothing
is recorded per tick except on a tree update or every few ticks.
"""

from __future__ import annotations

import logging
from typing import Any

import numpy as np

from hysense.agents.automaton import Decision
from hysense.agents.tree import Expansion, LocalTree
from hysense.runtime.messages import Message
from hysense.runtime.records import AgentPose, ModeChange, Trajectory, TreeUpdate

log = logging.getLogger("hysense.agent.viz")

MAX_TRAJ = 1000


def _pts(a: np.ndarray) -> list[tuple[float, float]]:
    return [(x, y) for x, y in np.asarray(a, dtype=float)[:, :2].tolist()]


class AgentViz:
    def __init__(self, rec: Any, robot: int, every: int = 5):
        self.rec = rec
        self.robot = int(robot)
        self.every = max(1, every)
        self._traj = np.empty((2 * MAX_TRAJ + 1, 2), dtype=np.float32)
        self._n = 0
        self._last_mode: str | None = None
        self._ticks = 0
        self.calls = 0
        self._pos: list[Message] = []

    @property
    def traj(self) -> np.ndarray:
        """The trajectory so far (decimated by 2 whenever it exceeds 2·MAX_TRAJ points), (n, 2) float32."""
        return self._traj[:self._n]

    def tick(self, pose: tuple[float, float, float], dec: Decision, tree: LocalTree,
             exp: Expansion | None, k: int | None = None, t: float | None = None) -> None:
        """Record what this tick changed (cheap unless the tree updated) at tick ``k``, sim time ``t``."""
        self._ticks += 1
        x, y = float(pose[0]), float(pose[1])
        self._traj[self._n] = (x, y)
        self._n += 1
        if self._n > 2 * MAX_TRAJ:
            kept = self._traj[:self._n:2].copy()
            self._n = len(kept)
            self._traj[:self._n] = kept
        if not self.rec:
            return
        k, t = int(k or 0), float(t or 0.0)
        shown = "avoid" if dec.avoiding else dec.mode
        if shown != self._last_mode or dec.events:
            self.rec.write(ModeChange(k, t, self.robot, shown, [str(e) for e in dec.events]))
            self.calls += 1
            self._last_mode = shown
        if dec.tree_updated and exp is not None:
            self.rec.write(self._tree(k, t, shown, tree, exp))
            self.calls += 1
        if self._ticks % self.every == 0:
            self._pos.append(AgentPose(k, t, self.robot, x, y, shown))
        if self._ticks % (4 * self.every) == 0:
            self._pos.append(Trajectory(k, t, self.robot, [(a, b) for a, b in self.traj.tolist()]))
            self.flush()

    def flush(self) -> None:
        """Write the buffered positions (and trajectory) with one write."""
        pos, self._pos = self._pos, []
        if pos and self.rec:
            self.rec.write_all(pos)
            self.calls += 1

    def _tree(self, k: int, t: float, mode: str, tree: LocalTree, exp: Expansion) -> TreeUpdate:
        ms = exp.milestones
        n = len(ms)
        values = [float(v) if np.isfinite(v) else None for v in exp.value.tolist()] if n else []
        p = tree.committed_path
        return TreeUpdate(
            k, t, self.robot, mode,
            milestones=_pts(ms.xy) if n else [], values=values,
            feasible=[bool(f) for f in exp.feasible.tolist()] if n else [],
            branches=[_pts(nd.path) for nd in tree.nodes[1:] if len(nd.path) >= 2],
            path=_pts(p) if p is not None and len(p) >= 2 else [])
